//! The statistics against independent oracles on the same data, to 1e-6:
//! R's lme4 and lmerTest for the mixed model (`tests/peers/lmm_oracle.R`),
//! scipy for the paired tests (`tests/peers/paired_oracle.py`, in the test
//! rig's `target/venv`). The test command installs both (`scripts/lib.sh`,
//! `ensure_stats_oracles`); a missing oracle fails these tests.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use nalgebra::{DMatrix, DVector};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::lmm::{LmmData, LmmFit, fit_random_intercept};
use crate::{Pair, WilcoxonMethod, paired_t, wilcoxon};

const SYSTEMS: [&str; 4] = ["coexistence", "cooperation", "hit-it", "hit-itvt"];

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// Two independent standard normal draws (Box–Muller).
fn normal(rng: &mut ChaCha8Rng) -> f64 {
    let (u, v): (f64, f64) = (rng.random_range(f64::EPSILON..1.0), rng.random());
    (-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()
}

/// One trial-level observation.
struct Row {
    participant: usize,
    system: usize,
    y: f64,
}

/// A study's worth of trials: `participants` × 4 systems × `trials`, each
/// participant with an offset of SD `participant_sd`, the systems 0, −4,
/// −9 and −11 s apart, residual SD 6 s; `drop` trials left out (excluded).
fn study(seed: u64, participants: usize, trials: usize, participant_sd: f64, drop: &[usize]) -> Vec<Row> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let effects = [0.0, -4.0, -9.0, -11.0];
    let mut rows = Vec::new();
    for participant in 0..participants {
        let offset = participant_sd * normal(&mut rng);
        for (system, effect) in effects.iter().enumerate() {
            for _ in 0..trials {
                rows.push(Row { participant, system, y: 60.0 + offset + effect + 6.0 * normal(&mut rng) });
            }
        }
    }
    rows.into_iter().enumerate().filter(|(i, _)| !drop.contains(i)).map(|(_, r)| r).collect()
}

/// The systems `rows` are observed under: 0 to the highest.
fn systems_of(rows: &[Row]) -> usize {
    rows.iter().map(|r| r.system).max().map_or(0, |s| s + 1)
}

fn fit(rows: &[Row]) -> LmmFit {
    let p = systems_of(rows);
    let x = DMatrix::from_fn(rows.len(), p, |i, j| if j == 0 || rows[i].system == j { 1.0 } else { 0.0 });
    let columns: Vec<String> =
        ["(Intercept)".to_owned()].into_iter().chain(SYSTEMS[1..p].iter().map(|s| format!("system{s}"))).collect();
    let y: Vec<f64> = rows.iter().map(|r| r.y).collect();
    let groups: Vec<usize> = rows.iter().map(|r| r.participant).collect();
    fit_random_intercept(&LmmData { y: &y, x: &x, columns: &columns, groups: &groups }).unwrap()
}

/// lmer's figures for `rows`, by name.
fn lmer(rows: &[Row]) -> BTreeMap<String, f64> {
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("data.csv");
    let mut text = String::from("participant,system,y\n");
    for r in rows {
        text.push_str(&format!("P{:02},{},{:?}\n", r.participant, SYSTEMS[r.system], r.y));
    }
    std::fs::write(&csv, text).unwrap();
    let output = Command::new("Rscript")
        .arg(repo().join("tests/peers/lmm_oracle.R"))
        .arg(&csv)
        .output()
        .expect("Rscript runs (the test command installs R, lme4 and lmerTest: scripts/lib.sh)");
    assert!(output.status.success(), "the R oracle failed: {}", String::from_utf8_lossy(&output.stderr));
    String::from_utf8(output.stdout)
        .unwrap()
        .lines()
        .filter_map(|line| {
            let mut words = line.split_whitespace();
            Some((words.next()?.to_owned(), words.next()?.parse().ok()?))
        })
        .collect()
}

/// Within 1e-6, relative to the oracle's magnitude where it exceeds 1.
fn close(what: &str, ours: f64, oracle: f64) {
    let tolerance = 1e-6 * oracle.abs().max(1.0);
    assert!((ours - oracle).abs() <= tolerance, "{what}: ours {ours:.12e}, the oracle's {oracle:.12e}");
}

/// A p-value within 1e-6 of the oracle's, and a small one of the same
/// order too (its logarithm within 1e-3): a p of 1e-12 must not pass as 0.
/// A relative 1e-6 would be too strict far out in the tail, where the
/// t-distribution amplifies the last digits of t and df (at t ≈ 10, a
/// relative 1e-7 in t moves p by about 1e-5 of itself).
fn close_p(what: &str, ours: f64, oracle: f64) {
    let same_order = (ours / oracle).ln().abs() <= 1e-3;
    assert!(
        (ours - oracle).abs() <= 1e-6 && (oracle == ours || same_order),
        "{what}: ours {ours:.12e}, the oracle's {oracle:.12e}"
    );
}

fn compare_with_lmer(rows: &[Row]) -> LmmFit {
    let ours = fit(rows);
    let oracle = lmer(rows);
    close("theta", ours.theta, oracle["theta"]);
    close("sigma", ours.sigma, oracle["sigma"]);
    close("REML criterion", ours.reml_criterion, oracle["reml_criterion"]);
    assert_eq!(ours.singular, oracle["singular"] == 1.0, "singular: θ = {}", ours.theta);
    for (j, (name, test)) in ours.coefficients().iter().enumerate() {
        close(&format!("{name} estimate"), test.estimate, oracle[&format!("coef{j}_estimate")]);
        close(&format!("{name} SE"), test.se, oracle[&format!("coef{j}_se")]);
        close(&format!("{name} t"), test.t, oracle[&format!("coef{j}_t")]);
        close(&format!("{name} Satterthwaite df"), test.df, oracle[&format!("coef{j}_df")]);
        close_p(&format!("{name} p"), test.p, oracle[&format!("coef{j}_p")]);
    }
    let mut l = DVector::zeros(systems_of(rows));
    (l[1], l[2]) = (1.0, -1.0);
    let contrast = ours.contrast(&l);
    close("contrast estimate", contrast.estimate, oracle["contrast_estimate"]);
    close("contrast SE", contrast.se, oracle["contrast_se"]);
    close("contrast df", contrast.df, oracle["contrast_df"]);
    close("contrast t", contrast.t, oracle["contrast_t"]);
    close_p("contrast p", contrast.p, oracle["contrast_p"]);
    ours
}

#[test]
fn the_mixed_model_matches_lme4_and_lmertest() {
    // The paper's shape: 10 participants, 4 systems, 6 trials, with 3
    // trials excluded (the paper kept 60, 60, 59 and 57).
    let fit = compare_with_lmer(&study(7, 10, 6, 5.0, &[70, 150, 151]));
    assert!(!fit.singular);
    // A small study, where the degrees of freedom matter most.
    compare_with_lmer(&study(11, 4, 2, 3.0, &[]));
}

#[test]
fn a_fit_with_no_participant_variance_is_singular_in_both() {
    // Every participant has the same residuals under each system, in
    // another order: their means do not differ, and lme4 puts θ on its bound.
    let first = study(3, 1, 3, 0.0, &[]);
    let rows: Vec<Row> = (0..6)
        .flat_map(|participant| {
            first.chunks(3).flat_map(move |trials| {
                (0..3).map(move |k| Row { participant, system: trials[0].system, y: trials[(k + participant) % 3].y })
            })
        })
        .collect();
    let fit = compare_with_lmer(&rows);
    assert!(fit.singular, "θ = {}", fit.theta);
}

#[test]
fn a_criterion_flat_to_rounding_at_its_bound_is_a_singular_fit_in_both() {
    // Likert scores of 3 participants under 3 systems, one missing: the
    // REML criterion rises as θ⁴ from 0, and lme4's optimiser stops short
    // of the bound (at θ ≈ 1.6e-4), where the oracle refits.
    let scores =
        [(0, 0, 2.0), (1, 0, 1.0), (2, 0, 2.0), (0, 1, 2.0), (1, 1, 3.0), (2, 1, 4.0), (0, 2, 3.0), (1, 2, 1.0)];
    let rows: Vec<Row> = scores.iter().map(|&(participant, system, y)| Row { participant, system, y }).collect();
    let fit = compare_with_lmer(&rows);
    assert!(fit.singular && fit.theta == 0.0, "θ = {}", fit.theta);
    let n_minus_p = (rows.len() - 3) as f64;
    for (name, test) in fit.coefficients() {
        assert!((test.df - n_minus_p).abs() < 1e-9, "{name}: df {} on the bound", test.df);
    }
}

/// scipy's figures for `pairs`, its Wilcoxon with `method`.
fn scipy(pairs: &[Pair], method: WilcoxonMethod) -> serde_json::Value {
    let python = repo().join("target/venv/bin/python");
    let mut child = Command::new(&python)
        .arg(repo().join("tests/peers/paired_oracle.py"))
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("{} runs (the test rig's venv, with scipy): {e}", python.display()));
    let case = serde_json::json!({
        "a": pairs.iter().map(|p| p.a).collect::<Vec<_>>(),
        "b": pairs.iter().map(|p| p.b).collect::<Vec<_>>(),
        "method": match method { WilcoxonMethod::Exact => "exact", WilcoxonMethod::Normal => "asymptotic" },
    });
    child.stdin.take().unwrap().write_all(case.to_string().as_bytes()).unwrap();
    let output = child.wait_with_output().unwrap();
    assert!(output.status.success(), "the scipy oracle failed: {}", String::from_utf8_lossy(&output.stderr));
    serde_json::from_slice(&output.stdout).unwrap()
}

fn compare_with_scipy(pairs: &[Pair], method: WilcoxonMethod) {
    let t = paired_t(pairs).unwrap();
    let w = wilcoxon(pairs).unwrap();
    assert_eq!(w.method, method, "the variant this data calls for");
    let oracle = scipy(pairs, method);
    let get = |k: &str| oracle[k].as_f64().unwrap();
    close("t", t.t, get("t"));
    close("t df", t.df, get("t_df"));
    close_p("t p", t.p, get("t_p"));
    close("Wilcoxon statistic", w.statistic, get("w"));
    close_p("Wilcoxon p", w.p, get("w_p"));
}

#[test]
fn the_paired_tests_match_scipy_exact_and_with_ties() {
    // Untied means of 10 participants: the exact test.
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let means: Vec<Pair> = (0..10)
        .map(|_| {
            let base = 60.0 + 5.0 * normal(&mut rng);
            Pair { a: base + 2.0 * normal(&mut rng), b: base - 3.0 + 2.0 * normal(&mut rng) }
        })
        .collect();
    compare_with_scipy(&means, WilcoxonMethod::Exact);
    // Likert answers: ties and zeros, so the normal approximation.
    let a = [4.0, 5.0, 3.0, 4.0, 4.0, 5.0, 2.0, 4.0, 3.0, 5.0];
    let b = [3.0, 3.0, 3.0, 2.0, 4.0, 4.0, 3.0, 2.0, 2.0, 3.0];
    let likert: Vec<Pair> = a.iter().zip(&b).map(|(&a, &b)| Pair { a, b }).collect();
    compare_with_scipy(&likert, WilcoxonMethod::Normal);
}
