//! The statistics of Tandem's reports: [`descriptive`], the tables' mean,
//! SD, SE and quartiles (`tandem eval`'s); and the study's inference (paper
//! Sec. V-C): paired comparisons of two systems over participants, and a
//! linear mixed model with a random intercept per participant ([`lmm`]).
//!
//! Each test is pinned to one named variant, and `oracle_tests` checks it
//! against an independent implementation called with that same variant,
//! on the same data, to 1e-6:
//!
//! - [`paired_t`]: Student's paired t-test, two-sided; scipy's
//!   `ttest_rel(a, b)`.
//! - [`wilcoxon`]: the Wilcoxon signed-rank test of `a − b`, two-sided.
//!   Zero differences are dropped (Wilcoxon's zero method); tied absolute
//!   differences take their mean rank. With no ties and no zeros and at
//!   most [`EXACT_MAX_N`] pairs the p-value is exact (the null distribution
//!   of W+ counted over all 2^n sign patterns); otherwise it is the normal
//!   approximation with the tie correction of the variance and no
//!   continuity correction. Tools differ on this (scipy, R and pingouin
//!   each default differently), so [`Wilcoxon::method`] says which one was
//!   used, and the oracle is scipy's `wilcoxon(a, b, zero_method="wilcox",
//!   correction=False, method=…)` with that method.
//! - [`lmm::fit_random_intercept`]: REML, Satterthwaite's degrees of
//!   freedom as lmerTest computes them; R's lme4 and lmerTest.
//!
//! This crate is not part of `tandem-shared`: the p-values come from
//! statrs' special functions on the platform's `exp` and `ln`, which need
//! not give the same last bit natively and in wasm, and the shared crate
//! promises the same bits. It is the engine of the study report
//! (`tandem study report`, `server/src/study/report.rs`) and of `tandem
//! eval`'s tables.

pub mod descriptive;
pub mod lmm;
#[cfg(test)]
mod oracle_tests;

use statrs::distribution::{ContinuousCDF, Normal, StudentsT};
use thiserror::Error;

use crate::descriptive::Stat;

/// The largest number of non-zero differences whose Wilcoxon p-value is
/// computed exactly (2^n sign patterns, counted in u64; scipy's bound).
pub const EXACT_MAX_N: usize = 50;

/// One participant's value under each of two systems (for example its
/// mean completion time under A and under B).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pair {
    pub a: f64,
    pub b: f64,
}

impl Pair {
    fn difference(self) -> f64 {
        self.a - self.b
    }
}

/// Why a statistic could not be computed.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum StatsError {
    #[error("{test} needs at least {needed} {what}, got {got}")]
    TooFew { test: &'static str, what: &'static str, needed: usize, got: usize },
    #[error("{test}: every difference is the same ({value}), so the test has no variance")]
    NoVariance { test: &'static str, value: f64 },
    #[error("{test}: every value is the same ({value}), so there is no variance to model")]
    Constant { test: &'static str, value: f64 },
    #[error("{test}: a value is not finite ({value})")]
    NotFinite { test: &'static str, value: f64 },
    #[error("the mixed model's fixed effects are not estimable: the design has rank below its {columns} columns")]
    RankDeficient { columns: usize },
    #[error("the mixed model's data do not match: {0}")]
    Shape(String),
}

/// A paired t-test of `a − b`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct PairedT {
    pub n: usize,
    pub mean_difference: f64,
    /// The sample standard deviation of the differences (n − 1).
    pub sd_difference: f64,
    pub t: f64,
    pub df: f64,
    /// Two-sided.
    pub p: f64,
}

/// Student's paired t-test, two-sided (scipy's `ttest_rel(a, b)`).
pub fn paired_t(pairs: &[Pair]) -> Result<PairedT, StatsError> {
    const TEST: &str = "the paired t-test";
    let d = differences(TEST, pairs)?;
    let stat = Stat::of(&d).filter(|s| s.n >= 2).ok_or(StatsError::TooFew {
        test: TEST,
        what: "pairs",
        needed: 2,
        got: d.len(),
    })?;
    if stat.sd == 0.0 {
        return Err(StatsError::NoVariance { test: TEST, value: stat.mean });
    }
    let t = stat.mean / stat.se;
    let df = (stat.n - 1) as f64;
    Ok(PairedT { n: stat.n, mean_difference: stat.mean, sd_difference: stat.sd, t, df, p: t_two_sided(t, df) })
}

/// How a Wilcoxon p-value was computed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum WilcoxonMethod {
    /// The exact null distribution: no ties, no zeros, n ≤ [`EXACT_MAX_N`].
    Exact,
    /// The normal approximation, tie-corrected, no continuity correction.
    Normal,
}

/// A Wilcoxon signed-rank test of `a − b`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Wilcoxon {
    /// Non-zero differences, the ones ranked.
    pub n: usize,
    /// Zero differences, dropped.
    pub zeros: usize,
    /// The rank sums of the positive and the negative differences.
    pub r_plus: f64,
    pub r_minus: f64,
    /// min(W+, W−), as scipy reports it for a two-sided test.
    pub statistic: f64,
    /// The standardised W+ (normal approximation only).
    pub z: Option<f64>,
    /// Two-sided.
    pub p: f64,
    pub method: WilcoxonMethod,
}

/// The Wilcoxon signed-rank test, two-sided, in the variant the module
/// doc pins.
pub fn wilcoxon(pairs: &[Pair]) -> Result<Wilcoxon, StatsError> {
    const TEST: &str = "the Wilcoxon signed-rank test";
    let all = differences(TEST, pairs)?;
    let d: Vec<f64> = all.iter().copied().filter(|x| *x != 0.0).collect();
    let zeros = all.len() - d.len();
    if d.is_empty() {
        return Err(StatsError::TooFew { test: TEST, what: "non-zero differences", needed: 1, got: 0 });
    }
    let (ranks, tie_groups) = mean_ranks(&d);
    let r_plus: f64 = d.iter().zip(&ranks).filter(|(x, _)| **x > 0.0).map(|(_, r)| r).sum();
    let r_minus: f64 = d.iter().zip(&ranks).filter(|(x, _)| **x < 0.0).map(|(_, r)| r).sum();
    let n = d.len();
    let ties = tie_groups.iter().any(|&t| t > 1);
    let statistic = r_plus.min(r_minus);
    if !ties && zeros == 0 && n <= EXACT_MAX_N {
        let p = exact_two_sided(n, r_plus.round() as usize);
        return Ok(Wilcoxon { n, zeros, r_plus, r_minus, statistic, z: None, p, method: WilcoxonMethod::Exact });
    }
    let nf = n as f64;
    let mean = nf * (nf + 1.0) / 4.0;
    let tie_term: f64 = tie_groups.iter().map(|&t| (t as f64).powi(3) - t as f64).sum::<f64>() / 48.0;
    let variance = nf * (nf + 1.0) * (2.0 * nf + 1.0) / 24.0 - tie_term;
    if variance <= 0.0 {
        return Err(StatsError::NoVariance { test: TEST, value: d[0] });
    }
    let z = (r_plus - mean) / variance.sqrt();
    let p = (2.0 * standard_normal().sf(z.abs())).min(1.0);
    Ok(Wilcoxon { n, zeros, r_plus, r_minus, statistic, z: Some(z), p, method: WilcoxonMethod::Normal })
}

fn differences(test: &'static str, pairs: &[Pair]) -> Result<Vec<f64>, StatsError> {
    pairs
        .iter()
        .map(|p| {
            let d = p.difference();
            if d.is_finite() { Ok(d) } else { Err(StatsError::NotFinite { test, value: d }) }
        })
        .collect()
}

/// The ranks of |d| (1-based, ties at their mean rank), and the size of
/// each group of tied values.
fn mean_ranks(d: &[f64]) -> (Vec<f64>, Vec<usize>) {
    let mut order: Vec<usize> = (0..d.len()).collect();
    order.sort_by(|&i, &j| d[i].abs().total_cmp(&d[j].abs()));
    let mut ranks = vec![0.0; d.len()];
    let mut groups = Vec::new();
    let mut start = 0;
    while start < order.len() {
        let value = d[order[start]].abs();
        let end = order[start..].iter().position(|&i| d[i].abs() != value).map_or(order.len(), |k| start + k);
        // Ranks start + 1 ..= end share their mean.
        let rank = (start + 1 + end) as f64 / 2.0;
        for &i in &order[start..end] {
            ranks[i] = rank;
        }
        groups.push(end - start);
        start = end;
    }
    (ranks, groups)
}

/// The exact two-sided p-value of W+ = `r_plus` among `n` untied, non-zero
/// differences: twice the smaller tail, at most 1.
fn exact_two_sided(n: usize, r_plus: usize) -> f64 {
    // counts[k]: how many of the 2^n sign patterns give W+ = k.
    let max = n * (n + 1) / 2;
    let mut counts = vec![0u64; max + 1];
    counts[0] = 1;
    for rank in 1..=n {
        for k in (rank..=max).rev() {
            counts[k] += counts[k - rank];
        }
    }
    let total = 2f64.powi(n as i32);
    let lower: u64 = counts[..=r_plus].iter().sum();
    let upper: u64 = counts[r_plus..].iter().sum();
    (2.0 * lower.min(upper) as f64 / total).min(1.0)
}

fn standard_normal() -> Normal {
    Normal::new(0.0, 1.0).expect("the standard normal's parameters are valid")
}

/// The two-sided p-value of Student's t with `df` degrees of freedom.
pub(crate) fn t_two_sided(t: f64, df: f64) -> f64 {
    match StudentsT::new(0.0, 1.0, df) {
        Ok(dist) => (2.0 * dist.sf(t.abs())).min(1.0),
        Err(_) => f64::NAN,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pairs(a: &[f64], b: &[f64]) -> Vec<Pair> {
        a.iter().zip(b).map(|(&a, &b)| Pair { a, b }).collect()
    }

    #[test]
    fn the_exact_null_distribution_counts_every_sign_pattern() {
        // n = 3: W+ takes 0, 1, 2, 3, 3, 4, 5, 6 over the 8 patterns.
        assert_eq!(exact_two_sided(3, 0), 2.0 / 8.0);
        assert_eq!(exact_two_sided(3, 6), 2.0 / 8.0);
        assert_eq!(exact_two_sided(3, 3), 1.0, "the centre is capped at 1");
        assert_eq!(exact_two_sided(3, 1), 4.0 / 8.0);
    }

    #[test]
    fn ties_share_their_mean_rank_and_zeros_are_dropped() {
        let (ranks, groups) = mean_ranks(&[1.0, -2.0, 2.0, 3.0]);
        assert_eq!(ranks, [1.0, 2.5, 2.5, 4.0]);
        assert_eq!(groups, [1, 2, 1]);
        let w = wilcoxon(&pairs(&[1.0, 2.0, 5.0, 4.0], &[1.0, 4.0, 3.0, 1.0])).unwrap();
        assert_eq!((w.n, w.zeros), (3, 1));
        assert_eq!(w.method, WilcoxonMethod::Normal, "a zero rules the exact test out");
        assert_eq!((w.r_plus, w.r_minus), (4.5, 1.5));
    }

    #[test]
    fn equal_differences_have_no_t_test_and_no_pairs_no_wilcoxon() {
        let same = pairs(&[3.0, 4.0, 5.0], &[1.0, 2.0, 3.0]);
        assert_eq!(paired_t(&same), Err(StatsError::NoVariance { test: "the paired t-test", value: 2.0 }));
        let none = pairs(&[1.0, 2.0], &[1.0, 2.0]);
        assert!(matches!(wilcoxon(&none), Err(StatsError::TooFew { got: 0, .. })));
        let nan = pairs(&[f64::NAN, 1.0], &[1.0, 2.0]);
        assert!(matches!(paired_t(&nan), Err(StatsError::NotFinite { .. })));
    }
}
