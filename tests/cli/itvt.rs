//! `tandem itvt` end to end: the real binary on the example trial, whose
//! script (`examples/make_trial.py`) exercises every event of the flow.

use crate::support::{Scratch, assert_fails_clearly, example, tandem};
use serde_json::Value;

fn lines(stdout: &str) -> Vec<Value> {
    stdout.lines().map(|l| serde_json::from_str(l).unwrap()).collect()
}

fn label(v: &Value) -> String {
    let event = v["event"].as_str().unwrap();
    match v["region"].as_str() {
        Some(r) => format!("{event}:{r}"),
        None => event.to_owned(),
    }
}

fn run_example(extra: &[&dyn AsRef<std::ffi::OsStr>]) -> crate::support::Output {
    let (cell, trial) = (example("cell.toml"), example("trial.csv"));
    let mut args: Vec<&dyn AsRef<std::ffi::OsStr>> = vec![&"itvt", &"--cell", &cell, &"--input", &trial];
    args.extend_from_slice(extra);
    tandem(&args)
}

#[test]
fn the_example_trial_goes_through_the_whole_flow() {
    let out = run_example(&[]);
    assert_eq!(out.code, 0, "{}", out.stderr);
    let events = lines(&out.stdout);
    let labels: Vec<String> = events.iter().map(label).collect();
    assert_eq!(
        labels,
        [
            "alignment_started:prep",
            "alignment_ended:prep",
            "alignment_started:1",
            "alignment_ended:1",
            "task_queued:1",
            "alignment_started:2",
            "alignment_ended:2",
            "task_queued:2",
            // The human asks for help: IT sees cooperation, VT confirms by contact.
            "cooperation_detected",
            "contact",
            "release:1",
            "alignment_started:prep",
            "alignment_ended:prep",
            // The hand passes the robot on its way to 3: VT flags it.
            "cooperation_detected",
            "abnormal_detected",
            "alignment_started:3",
            "alignment_ended:3",
            "task_queued:3",
            "alignment_started:prep",
            "alignment_ended:prep",
            "alignment_started:0",
            "alignment_ended:0",
            "task_queued:0",
        ]
    );
    let times: Vec<f64> = events.iter().map(|e| e["t"].as_f64().unwrap()).collect();
    assert!(times.windows(2).all(|w| w[0] <= w[1]), "events in time order");
    // The script holds each region from its arrival; the dwell is 2 s.
    let started_1 = events.iter().find(|e| label(e) == "alignment_started:1").unwrap();
    assert!(started_1["t"].as_f64().unwrap() >= 4.0 + 2.0);
    assert_eq!(events[9]["force_n"], 25.0);
}

#[test]
fn frames_give_one_line_per_sample_with_every_posterior() {
    let out = run_example(&[&"--frames"]);
    assert_eq!(out.code, 0, "{}", out.stderr);
    let all = lines(&out.stdout);
    let frames: Vec<&Value> = all.iter().filter(|v| v["event"] == "frame").collect();
    let samples = std::fs::read_to_string(example("trial.csv")).unwrap().lines().count() - 1;
    assert_eq!(frames.len(), samples);
    let modes: std::collections::BTreeSet<&str> = frames.iter().map(|f| f["mode"].as_str().unwrap()).collect();
    assert_eq!(modes, ["approach", "coexistence", "guidance"].into());
    for f in &frames {
        let p = f["posteriors"].as_object().unwrap();
        let (a, b) = match f["tree"].as_str().unwrap() {
            "it" => ("coexistence", "cooperation"),
            "vt" => ("normal", "abnormal"),
            other => panic!("tree {other}"),
        };
        let top = p[a].as_f64().unwrap() + p[b].as_f64().unwrap();
        assert!((top - 1.0).abs() < 1e-9, "{f}");
        assert_eq!(p.len(), 8, "every node but the root");
    }
    // The events are the same with or without frames.
    let events: Vec<&Value> = all.iter().filter(|v| v["event"] != "frame").collect();
    assert_eq!(events.len(), lines(&run_example(&[]).stdout).len());
}

#[test]
fn thresholds_file_changes_the_decisions() {
    let dir = Scratch::new();
    // Holds in the trial last at most 4 s: a 5 s dwell registers no alignment.
    let t = dir.file("t.toml", "align_dwell_s = 5.0\n");
    let out = run_example(&[&"--thresholds", &t]);
    assert_eq!(out.code, 0, "{}", out.stderr);
    let labels: Vec<String> = lines(&out.stdout).iter().map(label).collect();
    assert!(!labels.iter().any(|l| l.starts_with("alignment")), "{labels:?}");
    assert!(labels.contains(&"cooperation_detected".to_owned()), "{labels:?}");
}

#[test]
fn bad_thresholds_name_the_field_and_range() {
    let dir = Scratch::new();
    let t = dir.file("t.toml", "coop_enter = 1.5\n");
    assert_fails_clearly(&run_example(&[&"--thresholds", &t]), "t.toml", &["coop_enter = 1.5", "(0, 1]"]);
    let t = dir.file("t2.toml", "release_force_n = 30\n");
    assert_fails_clearly(&run_example(&[&"--thresholds", &t]), "t2.toml", &["release_force_n", "contact_force_n = 20"]);
    let t = dir.file("t3.toml", "align_dwel_s = 1\n");
    assert_fails_clearly(&run_example(&[&"--thresholds", &t]), "t3.toml:1:1", &["unknown field `align_dwel_s`"]);
}

#[test]
fn bad_cells_and_trials_fail_clearly() {
    let dir = Scratch::new();
    let trial = example("trial.csv");
    let cell = dir.file("empty.toml", "# no regions\n");
    assert_fails_clearly(&tandem(&[&"itvt", &"--cell", &cell, &"--input", &trial]), "empty.toml", &["no regions"]);
    let cell = dir.file("reserved.toml", "[[region]]\nname = \"normal\"\ncenter = [0, 0, 0]\n");
    assert_fails_clearly(&tandem(&[&"itvt", &"--cell", &cell, &"--input", &trial]), "reserved.toml", &["reserved"]);
    let cell = dir.file("short.toml", "[[region]]\nname = \"a\"\ncenter = [0, 0]\n");
    let out = tandem(&[&"itvt", &"--cell", &cell, &"--input", &trial]);
    assert_fails_clearly(&out, "short.toml:3:10", &["expected an array of length 3"]);
    let no_force = dir.file("no_force.csv", "t,wrist_x,wrist_y,wrist_z,ee_x,ee_y,ee_z\n0,0,0,0,0,0,0\n");
    let out = tandem(&[&"itvt", &"--cell", &example("cell.toml"), &"--input", &no_force]);
    assert_fails_clearly(&out, "no_force.csv", &["missing column 'force'"]);
    let bad_force = dir.file("bad_force.csv", "t,wrist_x,wrist_y,wrist_z,ee_x,ee_y,ee_z,force\n0,0,0,0,0,0,0,inf\n");
    let out = tandem(&[&"itvt", &"--cell", &example("cell.toml"), &"--input", &bad_force]);
    assert_fails_clearly(&out, "bad_force.csv:2", &["force", "not a finite number"]);
}

#[test]
fn the_full_workcell_file_serves_as_a_cell_too() {
    let out = tandem(&[&"itvt", &"--cell", &example("workcell.toml"), &"--input", &example("trial.csv")]);
    assert_eq!(out.code, 0, "{}", out.stderr);
    assert_eq!(out.stdout, run_example(&[]).stdout, "the same regions, the same decisions");
}
