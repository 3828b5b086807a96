//! The offline tools' outputs, byte for byte, as they were before the
//! restructuring into one cell core and one-way layers (issue 16): the
//! restructuring changed no behaviour, and these files hold it to that.
//!
//! They are regenerated only for an intended change of behaviour, never to
//! make this test pass: `TANDEM_BLESS=1 cargo test -p tandem-server --test cli golden` rewrites
//! them, and the diff then shows what changed.

use crate::support::{Scratch, example, repo, tandem};

fn golden(name: &str, actual: &str) {
    let path = repo().join("tests/golden/before_restructure").join(name);
    if std::env::var_os("TANDEM_BLESS").is_some() {
        std::fs::write(&path, actual).unwrap();
        return;
    }
    let expected = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    if actual != expected {
        let line = actual.lines().zip(expected.lines()).position(|(a, b)| a != b);
        panic!(
            "{name} differs from its golden file (first differing line: {line:?}; {} lines now, {} before)",
            actual.lines().count(),
            expected.lines().count()
        );
    }
}

#[test]
fn eval_json_for_every_system_and_seeds_one_to_three_is_unchanged() {
    let scratch = Scratch::new();
    for seed in 1..=3 {
        let json = scratch.file("eval.json", "");
        let out = tandem(&[&"eval", &"--seed", &seed.to_string(), &"--json", &json]);
        assert_eq!(out.code, 0, "{}", out.stderr);
        golden(&format!("eval_seed{seed}.json"), &std::fs::read_to_string(&json).unwrap());
    }
}

#[test]
fn itvt_events_and_frames_on_the_example_trial_are_unchanged() {
    let trial =
        [&"itvt" as &dyn AsRef<std::ffi::OsStr>, &"--cell", &example("cell.toml"), &"--input", &example("trial.csv")];
    let out = tandem(&trial);
    assert_eq!(out.code, 0, "{}", out.stderr);
    golden("itvt.jsonl", &out.stdout);
    let mut with_frames = trial.to_vec();
    with_frames.push(&"--frames");
    let out = tandem(&with_frames);
    assert_eq!(out.code, 0, "{}", out.stderr);
    golden("itvt_frames.jsonl", &out.stdout);
}

#[test]
fn track_of_each_example_tree_is_unchanged() {
    for tree in ["it_tree", "vt_tree", "deep_tree"] {
        let out = tandem(&[&"track", &"--tree", &example(&format!("{tree}.json")), &"--input", &example("trial.csv")]);
        assert_eq!(out.code, 0, "{}", out.stderr);
        golden(&format!("track_{tree}.csv"), &out.stdout);
    }
}
