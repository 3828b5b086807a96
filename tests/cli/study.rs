//! `tandem study`: a study's plan.

use crate::support::{self, assert_fails_clearly, tandem};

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
    assert!(bad_order.stderr.contains("balanced-latin"), "{}", bad_order.stderr);
}
