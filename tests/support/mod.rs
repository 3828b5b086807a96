//! Helpers for the end-to-end tests: run the real `tandem` binary on files,
//! as a user would, and read what it printed.

#![allow(dead_code)] // each test binary uses a different part

pub mod browser;
pub mod ros;
pub mod server;

use std::path::{Path, PathBuf};
use std::process::Command;

/// Held for reading by the tests that measure how late the control loop
/// runs under an attack (`tests/serve/hostile.rs`), and for writing by a test
/// that loads the CPU outside any server for seconds (Node and Python
/// decoding and checking thousands of messages), so that the two never
/// share this machine's two cores: the lateness measured is the attack's.
pub static TIMING: tokio::sync::RwLock<()> = tokio::sync::RwLock::const_new(());

/// The repository's root (the tests run from `server/`).
pub fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap().to_owned()
}

pub fn example(name: &str) -> PathBuf {
    repo().join("examples").join(name)
}

/// What one run printed.
pub struct Output {
    pub code: i32,
    pub stdout: String,
    pub stderr: String,
}

pub fn tandem(args: &[&dyn AsRef<std::ffi::OsStr>]) -> Output {
    let out = Command::new(env!("CARGO_BIN_EXE_tandem"))
        .args(args.iter().map(|a| a.as_ref()))
        .output()
        .expect("the tandem binary runs");
    Output {
        code: out.status.code().unwrap_or(-1),
        stdout: String::from_utf8(out.stdout).unwrap(),
        stderr: String::from_utf8(out.stderr).unwrap(),
    }
}

/// What `tandem study new` is asked for, in the tests.
pub struct NewStudy<'a> {
    pub id: &'a str,
    pub participants: u32,
    pub trials: u32,
    /// Comma-separated, as on the command line.
    pub systems: &'a str,
    pub order: &'a str,
}

/// `tandem study new dir`, which must succeed.
pub fn new_study(dir: &Path, study: NewStudy) {
    let (participants, trials) = (study.participants.to_string(), study.trials.to_string());
    let out = tandem(&[
        &"study",
        &"new",
        &dir,
        &"--id",
        &study.id,
        &"--participants",
        &participants,
        &"--trials",
        &trials,
        &"--systems",
        &study.systems,
        &"--order",
        &study.order,
    ]);
    assert_eq!(out.code, 0, "{}", out.stderr);
}

/// A scratch directory that is removed at the end of the test.
pub struct Scratch(tempfile::TempDir);

impl Scratch {
    pub fn new() -> Self {
        Scratch(tempfile::tempdir().unwrap())
    }

    pub fn path(&self) -> &Path {
        self.0.path()
    }

    pub fn file(&self, name: &str, text: &str) -> PathBuf {
        let path = self.0.path().join(name);
        std::fs::write(&path, text).unwrap();
        path
    }
}

/// Asserts a clean failure: exit code 1, one `error:` line naming `file`
/// and containing each of `fragments`, and no panic.
pub fn assert_fails_clearly(out: &Output, file: &str, fragments: &[&str]) {
    assert_eq!(out.code, 1, "exit code; stderr: {}", out.stderr);
    assert!(!out.stderr.contains("panicked"), "{}", out.stderr);
    let line = out.stderr.trim_end();
    assert_eq!(line.lines().count(), 1, "one line: {line}");
    assert!(line.starts_with("error: "), "{line}");
    assert!(line.contains(file), "names {file}: {line}");
    for fragment in fragments {
        assert!(line.contains(fragment), "says '{fragment}': {line}");
    }
}

/// The median of some values (the upper one of an even count).
pub fn median(values: &[f64]) -> f64 {
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    sorted[sorted.len() / 2]
}

/// Pearson's correlation of the pairs' two values.
pub fn correlation(pairs: &[(f64, f64)]) -> f64 {
    let n = pairs.len() as f64;
    let (mx, my) = (pairs.iter().map(|p| p.0).sum::<f64>() / n, pairs.iter().map(|p| p.1).sum::<f64>() / n);
    let cov: f64 = pairs.iter().map(|(x, y)| (x - mx) * (y - my)).sum();
    let (vx, vy): (f64, f64) =
        (pairs.iter().map(|(x, _)| (x - mx).powi(2)).sum(), pairs.iter().map(|(_, y)| (y - my).powi(2)).sum());
    cov / (vx * vy).sqrt()
}
