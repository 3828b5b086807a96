//! `tandem track` end to end: the real binary on real files.

use crate::support::{Scratch, assert_fails_clearly, example, tandem};
use nalgebra::Point3;
use tandem_shared::{IntentionTree, Observation, Tracker};

fn parse_csv(text: &str) -> (Vec<String>, Vec<Vec<f64>>) {
    let mut lines = text.lines();
    let header = lines.next().unwrap().split(',').map(str::to_owned).collect();
    let rows = lines.map(|l| l.split(',').map(|v| v.parse().unwrap()).collect()).collect();
    (header, rows)
}

#[test]
fn prints_every_node_in_preorder_one_row_per_input_row() {
    let out = tandem(&[&"track", &"--tree", &example("it_tree.json"), &"--input", &example("trial.csv")]);
    assert_eq!(out.code, 0, "{}", out.stderr);
    let (header, rows) = parse_csv(&out.stdout);
    assert_eq!(header, ["t", "coexistence", "0", "1", "2", "3", "prep", "cooperation", "failure_recovery"]);
    let input_rows = std::fs::read_to_string(example("trial.csv")).unwrap().lines().count() - 1;
    assert_eq!(rows.len(), input_rows);
    // Row 0 is the prior: uniform inside every group.
    assert_eq!(rows[0][1..], [0.5, 0.1, 0.1, 0.1, 0.1, 0.1, 0.5, 0.5]);
    // Every posterior shows at least 9 significant digits.
    for line in out.stdout.lines().skip(1).take(50) {
        for field in line.split(',').skip(1) {
            let digits = field.split('e').next().unwrap().replace('.', "");
            let digits = digits.trim_start_matches('0');
            assert!(digits.len() >= 9, "{field} in {line}");
        }
    }
    for row in &rows {
        let leaves: f64 = row[2..7].iter().sum();
        assert!((row[1] - leaves).abs() < 1e-9, "coexistence is the sum of its leaves: {row:?}");
        assert!((row[1] + row[7] - 1.0).abs() < 1e-9);
        assert!((row[7] - row[8]).abs() < 1e-9);
    }
}

#[test]
fn output_matches_the_library_to_1e_11() {
    let tree_path = example("deep_tree.json");
    let out = tandem(&[&"track", &"--tree", &tree_path, &"--input", &example("trial.csv")]);
    assert_eq!(out.code, 0, "{}", out.stderr);
    let (header, rows) = parse_csv(&out.stdout);

    let tree = IntentionTree::from_json(&std::fs::read_to_string(&tree_path).unwrap()).unwrap();
    let ids: Vec<_> = header[1..].iter().map(|n| tree.find(n).unwrap()).collect();
    let mut tracker = Tracker::new(tree, Default::default());
    let trial = std::fs::read_to_string(example("trial.csv")).unwrap();
    for (line, row) in trial.lines().skip(1).zip(&rows) {
        let v: Vec<f64> = line.split(',').map(|x| x.parse().unwrap()).collect();
        let obs = Observation {
            t: v[0],
            wrist: Point3::new(v[1], v[2], v[3]),
            end_effector: Some(Point3::new(v[4], v[5], v[6])),
        };
        tracker.observe(&obs).unwrap();
        assert_eq!(row[0], v[0]);
        for (&id, &printed) in ids.iter().zip(&row[1..]) {
            let exact = tracker.filter().marginal(id);
            assert!((printed - exact).abs() <= 1e-11 * exact.max(1e-300), "{printed} vs {exact}");
        }
    }
}

#[test]
fn params_file_changes_the_model() {
    let dir = Scratch::new();
    let params = dir.file("params.toml", "wrist_var_m2 = 0.01\nslow_speed_mps = 0.5\n");
    let run = |extra: &[&dyn AsRef<std::ffi::OsStr>]| {
        let mut args: Vec<&dyn AsRef<std::ffi::OsStr>> =
            vec![&"track", &"--tree", &"../examples/it_tree.json", &"--input", &"../examples/trial.csv"];
        args.extend_from_slice(extra);
        tandem(&args)
    };
    let default = run(&[]);
    let changed = run(&[&"--params", &params]);
    assert_eq!(changed.code, 0, "{}", changed.stderr);
    assert_ne!(default.stdout, changed.stdout);
}

const TRAJ_HEADER: &str = "t,wrist_x,wrist_y,wrist_z\n";
const ONE_LEAF_TREE: &str =
    r#"{"name": "r", "children": [{"name": "a", "goal": [0, 0, 0]}, {"name": "b", "goal": [1, 0, 0]}]}"#;

/// Runs `track` on a tree and a trajectory given as text.
fn track_texts(tree: &str, traj: &str) -> crate::support::Output {
    let dir = Scratch::new();
    let tree = dir.file("tree.json", tree);
    let traj = dir.file("traj.csv", traj);
    tandem(&[&"track", &"--tree", &tree, &"--input", &traj])
}

#[test]
fn bad_trajectories_fail_with_file_line_and_column() {
    let out = track_texts(ONE_LEAF_TREE, "t,wrist_x,wrist_z\n0,0,0\n");
    assert_fails_clearly(&out, "traj.csv", &["missing column 'wrist_y'"]);
    let out = track_texts(ONE_LEAF_TREE, &format!("{TRAJ_HEADER}0,0,0,0\n0.1,0,x,0\n"));
    assert_fails_clearly(&out, "traj.csv:3", &["column 'wrist_y'", "'x' is not a number"]);
    let out = track_texts(ONE_LEAF_TREE, &format!("{TRAJ_HEADER}0,0,0,nan\n"));
    assert_fails_clearly(&out, "traj.csv:2", &["wrist_z", "not a finite number"]);
    let out = track_texts(ONE_LEAF_TREE, &format!("{TRAJ_HEADER}0,0,0,0\n0.2,0,0,0\n0.1,0,0,0\n"));
    assert_fails_clearly(&out, "traj.csv:4", &["t = 0.1", "strictly increase"]);
    let out = track_texts(ONE_LEAF_TREE, TRAJ_HEADER);
    assert_fails_clearly(&out, "traj.csv", &["no data rows"]);
    let ee_tree = r#"{"name": "r", "children": [{"name": "robot", "goal": "end_effector"}]}"#;
    let out = track_texts(ee_tree, &format!("{TRAJ_HEADER}0,0,0,0\n"));
    assert_fails_clearly(&out, "traj.csv", &["missing column 'ee_x'"]);
}

#[test]
fn bad_trees_fail_naming_the_node() {
    let traj = format!("{TRAJ_HEADER}0,0,0,0\n");
    let out = track_texts(r#"{"name": "r", "children": []}"#, &traj);
    assert_fails_clearly(&out, "tree.json", &["at least one leaf"]);
    let dup = r#"{"name": "r", "children": [{"name": "a", "goal": [0,0,0]}, {"name": "a", "goal": [1,0,0]}]}"#;
    assert_fails_clearly(&track_texts(dup, &traj), "tree.json", &["'a' appears twice"]);
    let kappa = r#"{"name": "r", "kappa": -0.1, "children": [{"name": "a", "goal": [0,0,0]}]}"#;
    assert_fails_clearly(&track_texts(kappa, &traj), "tree.json", &["kappa = -0.1", "[0, 1]"]);
    let goal = r#"{"name": "r", "children": [{"name": "a", "goal": "wrist"}]}"#;
    assert_fails_clearly(&track_texts(goal, &traj), "tree.json", &["r > a", "\"wrist\"", "end_effector"]);
    assert_fails_clearly(&track_texts("{not json", &traj), "tree.json", &["line 1"]);
}

#[test]
fn bad_params_and_missing_files_fail_clearly() {
    let dir = Scratch::new();
    let track = |params: &std::path::Path| {
        tandem(&[
            &"track",
            &"--tree",
            &example("it_tree.json"),
            &"--input",
            &example("trial.csv"),
            &"--params",
            &params,
        ])
    };
    let params = dir.file("params.toml", "goal_var_m2 = -1\n");
    let out = track(&params);
    assert_fails_clearly(&out, "params.toml", &["goal_var_m2 = -1", "> 0"]);
    let params = dir.file("typo.toml", "goal_var = 0.1\n");
    let out = track(&params);
    assert_fails_clearly(&out, "typo.toml:1:1", &["unknown field `goal_var`", "goal_var_m2"]);
    let out = tandem(&[&"track", &"--tree", &"/nonexistent/tree.json", &"--input", &example("trial.csv")]);
    assert_fails_clearly(&out, "/nonexistent/tree.json", &["cannot read"]);
}

#[test]
fn example_trees_are_the_trees_of_the_example_cell() {
    #[derive(serde::Deserialize)]
    struct Cell {
        region: Vec<tandem_shared::Region>,
    }
    let cell: Cell = toml::from_str(&std::fs::read_to_string(example("cell.toml")).unwrap()).unwrap();
    let kappa = tandem_shared::flow::cell::ITVT_KAPPA;
    for (file, built) in [
        ("it_tree.json", tandem_shared::flow::cell::build_it_tree(&cell.region, kappa).unwrap()),
        ("vt_tree.json", tandem_shared::flow::cell::build_vt_tree(&cell.region, kappa).unwrap()),
    ] {
        let shipped = IntentionTree::from_json(&std::fs::read_to_string(example(file)).unwrap()).unwrap();
        assert_eq!(shipped, built, "{file} differs from the trees of cell.toml");
    }
    assert_eq!(cell.region, tandem_shared::flow::cell::default_regions(), "cell.toml is the default layout");
}
