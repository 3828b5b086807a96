//! `tandem study simulate DIR --repeat R`: how often each of the report's
//! paired comparisons comes out significant when the same plan is run
//! with R different seeds, a simulated power analysis before anyone is
//! recruited.
//!
//! - **Each repeat** is a study folder of its own, `DIR/repeats/seed-S`,
//!   holding a copy of `DIR/study.toml` (hand edits included), simulated
//!   with seed S (the seed given, then each next one) through
//!   [`super::simulate::run`], the same server path as a live study, and
//!   reported by [`crate::study::report::report`], the same report. `DIR`'s
//!   own sessions are not touched. A repeat's folder is removed once it is
//!   reported, unless `--keep`; one that exists already is never
//!   overwritten.
//! - **Significant** is `p < α` (two-sided, α = 0.05 unless `--alpha`).
//!   A test that could not run in a repeat (every difference zero, a
//!   constant metric) is counted as not significant and said, as "not
//!   computed".
//! - The simulated human never learns which system it works with, so what
//!   the counts show is the systems' effect on the simulated people, at
//!   the plan's size: the questionnaires are not simulated (no answers, no
//!   Table III).

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use serde::Serialize;
use tandem_shared::robot::controller::System;

use crate::study::report::{Comparison, METRICS, Report, Tested};

/// How often one test came out significant.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct Count {
    pub significant: u32,
    /// Repeats where the test could not run.
    pub not_computed: u32,
}

impl Count {
    fn add<T>(&mut self, tested: &Tested<T>, p: impl Fn(&T) -> f64, alpha: f64) {
        match tested {
            Tested::Ran(t) if p(t) < alpha => self.significant += 1,
            Tested::Ran(_) => {}
            Tested::Not { .. } => self.not_computed += 1,
        }
    }
}

/// One comparison's counts over the repeats.
#[derive(Debug, Clone, Serialize)]
pub struct Power {
    pub metric: String,
    pub a: System,
    pub b: System,
    pub paired_t: Count,
    pub wilcoxon: Count,
    pub mixed_model: Count,
}

/// What `--repeat` asks for.
pub struct Repeats<'a> {
    pub dir: &'a Path,
    pub seed: u64,
    pub repeats: u32,
    pub alpha: f64,
    pub keep: bool,
    /// Each trial held open this long (s of simulated time), if asked.
    pub trial_s: Option<f64>,
}

/// Runs the repeats, prints a line per repeat and the counts as Markdown.
pub fn run(repeats: &Repeats, out: &mut impl Write) -> Result<Vec<Power>> {
    if !(repeats.alpha > 0.0 && repeats.alpha < 1.0) {
        bail!("--alpha {} is no significance level: it lies between 0 and 1", repeats.alpha);
    }
    let plan_text = std::fs::read_to_string(repeats.dir.join(crate::study::PLAN_FILE))
        .with_context(|| format!("cannot read {}", repeats.dir.join(crate::study::PLAN_FILE).display()))?;
    let plan = crate::study::load_plan(repeats.dir)?;
    let mut powers: Vec<Power> = Vec::new();
    for r in 0..repeats.repeats {
        let seed = repeats.seed + u64::from(r);
        let folder = repeat_folder(repeats.dir, seed, &plan_text)?;
        let started = std::time::Instant::now();
        super::simulate::run(&folder, seed, repeats.trial_s, &mut std::io::sink())?;
        let report = crate::study::report::report(&folder)?;
        add(&mut powers, &report, repeats.alpha);
        writeln!(
            out,
            "repeat {} of {} (seed {seed}): {} trials in {:.1} s",
            r + 1,
            repeats.repeats,
            report.trials.len(),
            started.elapsed().as_secs_f64()
        )?;
        if !repeats.keep {
            std::fs::remove_dir_all(&folder).with_context(|| format!("cannot remove {}", folder.display()))?;
        }
    }
    if !repeats.keep {
        // The folder of the repeats, if nothing else is in it.
        let _ = std::fs::remove_dir(repeats.dir.join("repeats"));
    }
    writeln!(
        out,
        "\nstudy {}: how often each comparison had p < {} in {} simulated studies (seeds {} to {})\n",
        plan.study,
        repeats.alpha,
        repeats.repeats,
        repeats.seed,
        repeats.seed + u64::from(repeats.repeats.saturating_sub(1))
    )?;
    writeln!(out, "| metric | a − b | paired t | Wilcoxon | mixed model |")?;
    writeln!(out, "|---|---|---|---|---|")?;
    let cell = |c: &Count| {
        let mut text = format!("{} of {}", c.significant, repeats.repeats);
        if c.not_computed > 0 {
            text += &format!(" ({} not computed)", c.not_computed);
        }
        text
    };
    for p in &powers {
        let label = METRICS.iter().find(|m| m.column == p.metric).map_or(p.metric.as_str(), |m| m.label);
        writeln!(
            out,
            "| {label} | {} − {} | {} | {} | {} |",
            p.a.label(),
            p.b.label(),
            cell(&p.paired_t),
            cell(&p.wilcoxon),
            cell(&p.mixed_model)
        )?;
    }
    Ok(powers)
}

/// `dir/repeats/seed-S`, made afresh with the plan's text.
fn repeat_folder(dir: &Path, seed: u64, plan_text: &str) -> Result<PathBuf> {
    let folder = dir.join("repeats").join(format!("seed-{seed}"));
    if folder.exists() {
        bail!(
            "{} exists: a repeat's folder is never overwritten (remove it, or start at another --seed)",
            folder.display()
        );
    }
    std::fs::create_dir_all(&folder).with_context(|| format!("cannot make {}", folder.display()))?;
    std::fs::write(folder.join(crate::study::PLAN_FILE), plan_text)
        .with_context(|| format!("cannot write {}", folder.display()))?;
    Ok(folder)
}

/// Adds one repeat's comparisons of Table I's metrics, in the order they
/// first came.
fn add(powers: &mut Vec<Power>, report: &Report, alpha: f64) {
    for c in &report.comparisons {
        let Comparison { metric, a, b, .. } = c;
        let at = match powers.iter().position(|p| p.metric == *metric && p.a == *a && p.b == *b) {
            Some(at) => at,
            None => {
                powers.push(Power {
                    metric: metric.clone(),
                    a: *a,
                    b: *b,
                    paired_t: Count::default(),
                    wilcoxon: Count::default(),
                    mixed_model: Count::default(),
                });
                powers.len() - 1
            }
        };
        let power = &mut powers[at];
        power.paired_t.add(&c.paired_t, |t| t.p, alpha);
        power.wilcoxon.add(&c.wilcoxon, |w| w.p, alpha);
        power.mixed_model.add(&c.mixed_model, |m| m.test.p, alpha);
    }
}
