//! `tandem eval` end to end: the paper's experiment on the simulated
//! workcell, through the real binary.

use crate::support::{Scratch, assert_fails_clearly, example, tandem};
use tandem_shared::robot::workcell::Workcell;

#[test]
fn the_shipped_workcell_file_is_the_default() {
    let text = std::fs::read_to_string(example("workcell.toml")).unwrap();
    let shipped: Workcell = toml::from_str(&text).unwrap();
    assert_eq!(shipped, Workcell::default(), "examples/workcell.toml and Workcell::default() disagree");
}

fn eval_json(dir: &Scratch, name: &str, extra: &[&str]) -> String {
    let json = dir.file(name, "");
    let mut args: Vec<&dyn AsRef<std::ffi::OsStr>> =
        vec![&"eval", &"--system", &"all", &"--trials", &"2", &"--json", &json];
    for a in extra {
        args.push(a);
    }
    let out = tandem(&args);
    assert_eq!(out.code, 0, "{}", out.stderr);
    std::fs::read_to_string(&json).unwrap()
}

#[test]
fn the_same_seed_gives_byte_identical_json_whatever_the_thread_count() {
    let dir = Scratch::new();
    let one = eval_json(&dir, "a.json", &["--seed", "7", "--jobs", "1"]);
    let two = eval_json(&dir, "b.json", &["--seed", "7", "--jobs", "2"]);
    assert_eq!(one, two);
    let other = eval_json(&dir, "c.json", &["--seed", "8"]);
    assert_ne!(one, other, "another seed, other trials");
    let report: serde_json::Value = serde_json::from_str(&one).unwrap();
    let systems: Vec<&str> =
        report["systems"].as_array().unwrap().iter().map(|s| s["system"].as_str().unwrap()).collect();
    assert_eq!(systems, ["coexistence", "cooperation", "hit-it", "hit-itvt"]);
    for s in report["systems"].as_array().unwrap() {
        assert_eq!(s["trials"].as_array().unwrap().len(), 2);
        assert_eq!(s["summary"]["completion_s"]["n"], 2);
    }
}

#[test]
fn prints_table_one_with_n_a_where_a_system_has_no_such_measure() {
    let out = tandem(&[&"eval", &"--system", &"all", &"--trials", &"1", &"--seed", &"3"]);
    assert_eq!(out.code, 0, "{}", out.stderr);
    let table = out.stdout;
    for heading in ["coexistence", "cooperation", "hit-it", "hit-itvt", "completion time (s)", "human energy (J)"] {
        assert!(table.contains(heading), "{heading} missing:\n{table}");
    }
    let recoveries = table.lines().find(|l| l.starts_with("failure recoveries")).unwrap();
    assert_eq!(recoveries.matches("N/A").count(), 2, "baselines have no recoveries: {recoveries}");
}

/// The done-when checks 1-4 of issue 15 on a seeded run of 60 trials per
/// system (about 10 s): the verification tree's function, the human work it
/// saves, the HIT systems' reliability, and Table I's ordering.
#[test]
fn the_simulated_study_shows_the_papers_mechanism() {
    let dir = Scratch::new();
    let json = dir.file("study.json", "");
    let out = tandem(&[&"eval", &"--trials", &"60", &"--seed", &"11", &"--json", &json]);
    assert_eq!(out.code, 0, "{}", out.stderr);
    let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let system =
        |name: &str| report["systems"].as_array().unwrap().iter().find(|s| s["system"] == name).unwrap().clone();
    let total = |s: &serde_json::Value, field: &str| -> u64 {
        s["trials"].as_array().unwrap().iter().map(|t| t[field].as_u64().unwrap()).sum()
    };
    let mean = |s: &serde_json::Value, field: &str| s["summary"][field]["mean"].as_f64().unwrap();
    let se = |s: &serde_json::Value, field: &str| s["summary"][field]["se"].as_f64().unwrap();
    let (it, itvt) = (system("hit-it"), system("hit-itvt"));

    // 1. The VT tree ends at least half of the false cooperations before
    //    any contact; without it there is nothing to end them.
    let (abnormal, caught) = (total(&itvt, "abnormal"), total(&itvt, "abnormal_caught"));
    assert!(abnormal > 0, "the run has false cooperations to catch");
    assert!(2 * caught >= abnormal, "VT caught {caught} of {abnormal} false cooperations");
    assert_eq!(total(&it, "abnormal_caught"), 0);
    assert!(total(&it, "abnormal") > 0, "HIT-IT meets false cooperations too");

    // 2. HIT-ITVT saves human energy and force: by more than 2 SE, paired
    //    by trial and over Table II's subsets.
    let comparison = &report["hit_it_minus_hit_itvt"];
    for metric in ["human_energy_j", "human_force_n"] {
        for kind in ["paired", "abnormal_trials"] {
            let d = &comparison[kind][metric];
            let (diff, se) = (d["mean"].as_f64().unwrap(), d["se"].as_f64().unwrap());
            assert!(diff > 2.0 * se, "{kind} {metric}: HIT-IT - HIT-ITVT = {diff:.3} ± {se:.3}");
        }
    }

    // 3. Every HIT trial finishes with every part assembled; at least 95 %
    //    of the guided recovery pushes assemble their part; recoveries are
    //    as many as the Coexistence baseline's failures, within 2 SE.
    let coexistence = system("coexistence");
    for s in [&it, &itvt] {
        let name = s["system"].as_str().unwrap();
        for t in s["trials"].as_array().unwrap() {
            assert_eq!(t["finished"], true, "{name}: a trial hit the cap");
            assert_eq!(t["failures"], 0, "{name}: a part left unassembled");
        }
        let (recoveries, assembled) = (total(s, "failure_recoveries"), total(s, "recoveries_assembled"));
        assert!(
            assembled as f64 >= 0.95 * recoveries as f64,
            "{name}: {assembled} of {recoveries} recoveries assembled"
        );
        let gap = (mean(s, "failure_recoveries") - mean(&coexistence, "failures")).abs();
        let se = (se(s, "failure_recoveries").powi(2) + se(&coexistence, "failures").powi(2)).sqrt();
        assert!(gap <= 2.0 * se, "{name}: recoveries and Coexistence failures differ by {gap:.2} (SE {se:.2})");
    }

    // 4. Table I's ordering: Cooperation needs the most human energy,
    //    Coexistence leaves the most failures.
    let all = ["coexistence", "cooperation", "hit-it", "hit-itvt"].map(system);
    let most =
        |field: &str| all.iter().max_by(|a, b| mean(a, field).total_cmp(&mean(b, field))).unwrap()["system"].clone();
    assert_eq!(most("human_energy_j"), "cooperation");
    assert_eq!(most("failures"), "coexistence");
}

#[test]
fn table_prints_tables_one_and_two_beside_the_papers_numbers() {
    let out = tandem(&[&"eval", &"--trials", &"2", &"--seed", &"5", &"--table"]);
    assert_eq!(out.code, 0, "{}", out.stderr);
    let text = out.stdout;
    for expected in ["Table I", "Table II", "171.12 ± 45.41", "8.88 ± 7.21", "paper (33)", "simulated"] {
        assert!(text.contains(expected), "{expected} missing:\n{text}");
    }
    // Each system: a simulated row and a paper row, with every column.
    let simulated = text.lines().filter(|l| l.trim_start().starts_with("simulated")).count();
    assert_eq!(simulated, 4 + 2, "four systems in Table I, two in Table II:\n{text}");
}

#[test]
fn plots_are_written_as_svg_for_each_system() {
    let dir = tempfile::tempdir().unwrap();
    let plots = dir.path().join("figures");
    let out = tandem(&[&"eval", &"--system", &"hit-itvt", &"--trials", &"1", &"--plots", &plots]);
    assert_eq!(out.code, 0, "{}", out.stderr);
    for kind in ["trajectory", "force", "ribbon"] {
        let svg = std::fs::read_to_string(plots.join(format!("hit-itvt_{kind}.svg"))).unwrap();
        assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"), "{kind} is an SVG document");
        assert!(svg.matches("<polyline").count() + svg.matches("<rect").count() > 20, "{kind} has drawn content");
    }
}

#[test]
fn bad_arguments_fail_clearly() {
    let out = tandem(&[&"eval", &"--trials", &"0"]);
    assert_fails_clearly(&out, "--trials", &["at least 1"]);
    let dir = Scratch::new();
    let cell = dir
        .file("cell.toml", "[[region]]\nname = \"0\"\ncenter = [0.5, 0, 0.05]\n[robot.limit]\nspeed_fraction = 2.0\n");
    let out = tandem(&[&"eval", &"--cell", &cell, &"--trials", &"1"]);
    assert_fails_clearly(&out, "cell.toml", &["robot.limit.speed_fraction = 2", "(0, 1]"]);
    let out = tandem(&[&"eval", &"--system", &"optimal"]);
    assert_eq!(out.code, 2, "clap rejects an unknown system: {}", out.stderr);
}

/// A camera pose as `tandem-detector calibrate` writes it (position,
/// orientation, and a look_at on its axis) is read; an orientation that
/// disagrees with look_at is refused, naming the camera.
#[test]
fn a_calibrated_camera_pose_is_read_and_one_off_its_look_at_refused() {
    let shipped = std::fs::read_to_string(example("workcell.toml")).unwrap();
    let side = "[[camera]]\nname = \"side\"\nposition = [0.55, 1.3, 0.45]\nlook_at = [0.55, 0.0, 0.1]\n";
    assert!(shipped.contains(side), "the shipped side camera");
    let dir = Scratch::new();
    // The shipped side camera rolled 20 degrees about its view.
    let calibrated = "[[camera]]\nname = \"side\"\nposition = [0.55, 1.3, 0.45]\nlook_at = [0.55, 0.0, 0.1]\n\
        orientation = [0.137828, 0.781659, -0.599046, 0.105628]\n";
    let cell = dir.file("calibrated.toml", &shipped.replace(side, calibrated));
    let out = tandem(&[&"eval", &"--cell", &cell, &"--trials", &"1"]);
    assert_eq!(out.code, 0, "{}", out.stderr);
    let off_axis = calibrated.replace("look_at = [0.55, 0.0, 0.1]", "look_at = [0.55, 0.0, 0.6]");
    let cell = dir.file("off.toml", &shipped.replace(side, &off_axis));
    let out = tandem(&[&"eval", &"--cell", &cell, &"--trials", &"1"]);
    assert_fails_clearly(&out, "off.toml", &["camera 'side'", "off the optical axis of orientation"]);
}
