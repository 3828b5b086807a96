//! `tandem study`: a study's plan.

use tandem_shared::Thresholds;
use tandem_shared::robot::controller::System;
use tandem_shared::robot::workcell::Workcell;
use tandem_shared::sim::participant::SimParticipant;
use tandem_shared::sim::trial::TrialSpec;
use tandem_shared::sim::world::run_trial;

use crate::support::{self, NewStudy, assert_fails_clearly, tandem};

/// `tandem study new` writes a plan once; `show` reads it back; a plan
/// damaged by hand is one line naming the file, the line and the field.
#[test]
fn a_study_plan_is_written_once_and_a_damaged_one_names_its_field() {
    let scratch = support::Scratch::new();
    let dir = scratch.path().join("dry-run");
    let new =
        |order: &str| tandem(&[&"study", &"new", &dir, &"--participants", &"4", &"--trials", &"2", &"--order", &order]);
    let out = new("balanced-latin");
    assert_eq!(out.code, 0, "{}", out.stderr);
    assert!(out.stdout.contains("4 participants × 4 systems × 2 trials (32 trials)"), "{}", out.stdout);
    let path = dir.join("study.toml");
    let written = std::fs::read_to_string(&path).unwrap();
    assert_fails_clearly(&new("paper"), "study.toml", &["never overwritten"]);
    assert_eq!(std::fs::read_to_string(&path).unwrap(), written, "the plan is as it was");
    let shown = tandem(&[&"study", &"show", &dir]);
    assert_eq!(shown.code, 0, "{}", shown.stderr);
    let plan: serde_json::Value = serde_json::from_str(&shown.stdout).unwrap();
    let sequences: Vec<u64> =
        plan["participant"].as_array().unwrap().iter().map(|p| p["sequence"].as_u64().unwrap()).collect();
    assert_eq!(sequences, [1, 2, 3, 4], "the participants take the sequences in turn");
    std::fs::write(&path, written.replacen("system = \"hit-it\"", "system = \"hit-itv\"", 1)).unwrap();
    assert_fails_clearly(&tandem(&[&"study", &"show", &dir]), "study.toml:", &[".system: ", "hit-itv"]);
    let bad_order = tandem(&[
        &"study",
        &"new",
        &scratch.path().join("x"),
        &"--participants",
        &"2",
        &"--trials",
        &"1",
        &"--order",
        &"random",
    ]);
    assert_eq!(bad_order.code, 2, "a command line that does not parse: {}", bad_order.stderr);
    let unnamed =
        tandem(&[&"study", &"new", &scratch.path().join(".tmp x"), &"--participants", &"2", &"--trials", &"1"]);
    assert_fails_clearly(&unnamed, "the folder's name \".tmp x\" is no study id", &["give one with --id"]);
    assert!(bad_order.stderr.contains("balanced-latin"), "{}", bad_order.stderr);
}

/// `tandem study simulate` runs a plan through `tandem serve --study`
/// driven as the UI drives it: every planned trial ends, with the plan's
/// system and participant (no deviation), every end recorded (the status
/// reads them from the recordings), the same seed gives the same trials and
/// another seed others, and a plan with nothing left runs nothing.
#[test]
fn a_simulated_study_runs_its_whole_plan_through_the_server_the_same_for_the_same_seed() {
    let scratch = support::Scratch::new();
    let run = |name: &str, seed: &str| {
        let dir = scratch.path().join(name);
        let plan = NewStudy {
            id: "dry-run",
            participants: 2,
            trials: 2,
            systems: "coexistence,hit-itvt",
            order: "balanced-latin",
        };
        support::new_study(&dir, plan);
        let out = tandem(&[&"study", &"simulate", &dir, &"--seed", &seed]);
        assert_eq!(out.code, 0, "{}", out.stderr);
        let trials: Vec<String> = out.stdout.lines().filter(|l| l.starts_with('P')).map(str::to_owned).collect();
        (dir, trials, out.stdout)
    };
    let (dir, first, out) = run("a", "5");
    assert_eq!(first.len(), 8, "{out}");
    assert!(first[0].starts_with("P01 · 1st of 2 systems: Coexistence · trial 1 of 2: "), "{out}");
    assert!(first[4].starts_with("P02 · 1st of 2 systems: HIT-ITVT · trial 1 of 2: "), "{out}");
    assert!(out.contains("study dry-run: 8 trials simulated in "), "{out}");
    let status = tandem(&[&"study", &"status", &dir]);
    assert_eq!(status.code, 0, "{}", status.stderr);
    assert_eq!(status.stdout, "study dry-run: 8 of 8 trials ended\nnext: none, every planned trial has ended\n");
    let (_, again, _) = run("b", "5");
    assert_eq!(again, first, "the same seed, the same trials");
    let (_, other, _) = run("c", "6");
    assert_ne!(other, first, "another seed, other people");
    // Two participants are two people: the same system's first trial differs.
    let time = |line: &str| line.rsplit(": ").next().unwrap().to_owned();
    let p01_itvt = first.iter().find(|l| l.starts_with("P01 · 2nd of 2 systems: HIT-ITVT · trial 1")).unwrap();
    assert_ne!(time(p01_itvt), time(&first[4]), "{first:?}");
    let nothing_left = tandem(&[&"study", &"simulate", &dir, &"--seed", &"5"]);
    assert_eq!(nothing_left.code, 0, "{}", nothing_left.stderr);
    assert!(nothing_left.stdout.starts_with("study dry-run: 0 trials simulated"), "{}", nothing_left.stdout);
    assert_fails_clearly(
        &tandem(&[&"study", &"simulate", &scratch.path().join("none")]),
        "study.toml",
        &["cannot read"],
    );
}

/// `--trial-s`: every trial held open to that much of its time, the
/// recordings a study's real size; the report's completion times say so,
/// and each trial's end began a part of the session of its own.
#[test]
fn trial_s_holds_each_simulated_trial_open_to_its_length() {
    let scratch = support::Scratch::new();
    let dir = scratch.path().join("long");
    let plan = NewStudy { id: "long", participants: 1, trials: 2, systems: "cooperation", order: "fixed" };
    support::new_study(&dir, plan);
    let out = tandem(&[&"study", &"simulate", &dir, &"--trial-s", &"150"]);
    assert_eq!(out.code, 0, "{}", out.stderr);
    let trials: Vec<&str> = out.stdout.lines().filter(|l| l.starts_with('P')).collect();
    assert_eq!(
        trials,
        [
            "P01 · 1st of 1 systems: Cooperation · trial 1 of 2: 150.0 s",
            "P01 · 1st of 1 systems: Cooperation · trial 2 of 2: 150.0 s"
        ],
        "{}",
        out.stdout
    );
    let report = tandem(&[&"study", &"report", &dir, &"--format", &"json"]);
    assert_eq!(report.code, 0, "{}", report.stderr);
    let report: serde_json::Value = serde_json::from_str(&report.stdout).unwrap();
    for trial in report["trials"].as_array().unwrap() {
        let completion = trial["metrics"]["completion_s"].as_f64().unwrap();
        assert!((150.0..150.1).contains(&completion), "{trial}");
    }
    let files = std::fs::read_dir(&dir)
        .unwrap()
        .filter(|e| e.as_ref().unwrap().path().extension().is_some_and(|x| x == "mcap"))
        .count();
    assert_eq!(files, 3, "a part after each trial's end, and the one the server stopped in");
    let refused = tandem(&[&"study", &"simulate", &dir, &"--trial-s", &"0.5"]);
    assert!(refused.code == 2 && refused.stderr.contains("outside 1..=900 s"), "{}", refused.stderr);
}

/// `--repeat`: each repeat a study folder of its own with the next seed,
/// the counts of significant comparisons equal to those of the repeats'
/// own reports, the study's own folder untouched, and no repeat's folder
/// overwritten.
#[test]
fn a_repeated_simulated_study_counts_the_significant_comparisons_of_its_repeats_reports() {
    let scratch = support::Scratch::new();
    let dir = scratch.path().join("power");
    let plan = NewStudy { id: "power", participants: 3, trials: 1, systems: "coexistence,hit-itvt", order: "fixed" };
    support::new_study(&dir, plan);
    let repeat = |seed: &str| tandem(&[&"study", &"simulate", &dir, &"--repeat", &"2", &"--seed", &seed, &"--keep"]);
    let out = repeat("5");
    assert_eq!(out.code, 0, "{}", out.stderr);
    assert!(out.stdout.contains("repeat 1 of 2 (seed 5): 6 trials in "), "{}", out.stdout);
    assert!(out.stdout.contains("repeat 2 of 2 (seed 6): 6 trials in "), "{}", out.stdout);
    let reports: Vec<serde_json::Value> = ["seed-5", "seed-6"]
        .iter()
        .map(|seed| {
            let report = tandem(&[&"study", &"report", &dir.join("repeats").join(seed), &"--format", &"json"]);
            assert_eq!(report.code, 0, "{}", report.stderr);
            serde_json::from_str(&report.stdout).unwrap()
        })
        .collect();
    let rows: Vec<Vec<String>> = out
        .stdout
        .lines()
        .skip_while(|l| !l.starts_with("|---"))
        .skip(1)
        .map(|l| l.trim_matches('|').split(" | ").map(|c| c.trim().to_owned()).collect())
        .collect();
    let comparisons = reports[0]["comparisons"].as_array().unwrap();
    assert_eq!(rows.len(), comparisons.len(), "{}", out.stdout);
    for (row, c) in rows.iter().zip(comparisons) {
        for (cell, test) in row[2..].iter().zip(["paired_t", "wilcoxon", "mixed_model"]) {
            let mut significant = 0;
            let mut not_computed = 0;
            for report in &reports {
                let same = report["comparisons"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .find(|x| (&x["metric"], &x["a"], &x["b"]) == (&c["metric"], &c["a"], &c["b"]));
                match same.unwrap()[test]["p"].as_f64() {
                    Some(p) if p < 0.05 => significant += 1,
                    Some(_) => {}
                    None => not_computed += 1,
                }
            }
            let mut expected = format!("{significant} of 2");
            if not_computed > 0 {
                expected += &format!(" ({not_computed} not computed)");
            }
            assert_eq!(cell, &expected, "{} {test}: {}", c["metric"], out.stdout);
        }
    }
    let status = tandem(&[&"study", &"status", &dir]);
    assert!(status.stdout.starts_with("study power: 0 of 6 trials ended"), "the study's own folder: {}", status.stdout);
    assert_fails_clearly(&repeat("6"), "seed-6", &["never overwritten"]);
}

/// How far a frame-wise accuracy from a recording may lie from the
/// simulator's own (`tandem_shared::session::metrics` says why).
const ACCURACY_TOLERANCE: f64 = 0.02;

/// Table I from the recordings of a simulated study, against `tandem
/// eval`'s own figures for the same trials (the same participant's seed and
/// person, the trial's index within its block), within the tolerances
/// `tandem_shared::session::metrics` documents; and the report's tables.
#[test]
fn a_simulated_studys_recorded_metrics_agree_with_the_simulators_own() {
    let scratch = support::Scratch::new();
    let dir = scratch.path().join("agree");
    let systems = "coexistence,cooperation,hit-it,hit-itvt";
    support::new_study(&dir, NewStudy { id: "agree", participants: 2, trials: 1, systems, order: "balanced-latin" });
    let seed = 3_u64;
    let out = tandem(&[&"study", &"simulate", &dir, &"--seed", &seed.to_string()]);
    assert_eq!(out.code, 0, "{}", out.stderr);
    let report = tandem(&[&"study", &"report", &dir, &"--format", &"json"]);
    assert_eq!(report.code, 0, "{}", report.stderr);
    let report: serde_json::Value = serde_json::from_str(&report.stdout).unwrap();
    let rows = report["trials"].as_array().unwrap();
    assert_eq!(rows.len(), 8);
    let cell = Workcell::default();
    let mut abnormal = 0;
    for row in rows {
        let participant = SimParticipant::of(seed, row["participant"].as_str().unwrap());
        let system: System = serde_json::from_value(row["system"].clone()).unwrap();
        let index = row["trial_in_system"].as_u64().unwrap() - 1;
        let spec = TrialSpec { system, seed: participant.seed, index, record: false };
        let eval = run_trial(&participant.cell(&cell), &Thresholds::default(), &spec).unwrap().metrics;
        let m = &row["metrics"];
        let f = |name: &str| m[name].as_f64().unwrap();
        let trial = format!("{} {system:?}: {m} against {eval:?}", row["participant"]);
        let late = f("completion_s") - eval.completion_s;
        assert!((0.0..=0.036).contains(&late), "completion {late} s late; {trial}");
        let within = |recorded: f64, eval: f64, relative: f64| (recorded - eval).abs() <= relative * eval.abs() + 1e-9;
        assert!(within(f("robot_path_m"), eval.robot_path_m, 0.005), "robot path; {trial}");
        assert!(f("robot_path_m") > 1.0, "the robot moved; {trial}");
        assert!(within(f("human_path_m"), eval.human_path_m, 0.0), "human path; {trial}");
        assert!(within(f("human_force_n"), eval.human_force_n, 0.01), "human force; {trial}");
        assert!(within(f("human_energy_j"), eval.human_energy_j, 0.01), "human energy; {trial}");
        assert_eq!(m["failures"].as_u64(), Some(u64::from(eval.failures)), "{trial}");
        let count = |name: &str| m[name].as_u64().map(|v| v as u32);
        assert_eq!(count("failure_recoveries"), eval.failure_recoveries, "{trial}");
        assert_eq!(count("abnormal"), eval.abnormal, "{trial}");
        assert_eq!(count("abnormal_detected"), eval.abnormal_detected, "{trial}");
        assert_eq!(m["truth"], true, "a simulated recording carries the truth; {trial}");
        // The frame-wise accuracies: the recording's 30 Hz frames against
        // the simulator's 30 Hz ticks (`tandem_shared::session::metrics`).
        for (name, eval) in [
            ("task_accuracy", eval.task_accuracy),
            ("task_accuracy_reach", eval.task_accuracy_reach),
            ("interaction_accuracy", eval.interaction_accuracy),
            ("verification_accuracy", eval.verification_accuracy),
        ] {
            let recorded = m[name].as_f64();
            assert_eq!(recorded.is_some(), eval.is_some(), "{name}; {trial}");
            if let (Some(recorded), Some(eval)) = (recorded, eval) {
                eprintln!("ACCURACY {name} {system:?}: {recorded:.4} against {eval:.4}, {:+.4}", recorded - eval);
                assert!((recorded - eval).abs() <= ACCURACY_TOLERANCE, "{name} {recorded} against {eval}; {trial}");
            }
        }
        abnormal += eval.abnormal.unwrap_or(0);
        if system == System::Cooperation {
            assert!(eval.human_force_n > 1.0, "the hand guides every push; {trial}");
        }
    }
    assert!(abnormal > 0, "the counts were tested on trials with abnormal events");
    // The tables: every valid trial, per system.
    let table_i = report["table_i"].as_array().unwrap();
    assert_eq!(table_i.len(), 4);
    for column in table_i {
        assert_eq!(column["n"], 2, "{column}");
        let system = &column["system"];
        let mine: Vec<f64> = rows
            .iter()
            .filter(|r| &r["system"] == system)
            .map(|r| r["metrics"]["completion_s"].as_f64().unwrap())
            .collect();
        let mean = column["metrics"]["completion_s"]["mean"].as_f64().unwrap();
        assert!((mean - (mine[0] + mine[1]) / 2.0).abs() < 1e-9, "{column}");
    }
}
