//! The descriptive statistics of Tandem's tables (`tandem eval`'s and the
//! study report's): a metric's mean, standard
//! deviation and standard error over trials; the paired difference of two
//! systems run on the same trials; the difference of two independent
//! subsets (Welch); and the quartiles of a per-trial distribution.
//!
//! Convention: the paper's "±" are standard deviations (HIT-IT's energy,
//! 13.39 ± 10.10 J over 59 trials, cannot be a standard error), so tables
//! print mean ± SD, and SE beside it where a comparison needs it.

use serde::Serialize;

/// Mean, sample standard deviation and standard error of one metric.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Stat {
    pub mean: f64,
    /// Sample standard deviation (n - 1); 0 for a single value.
    pub sd: f64,
    /// Standard error of the mean: sd / √n.
    pub se: f64,
    pub n: usize,
}

impl Stat {
    pub fn of(values: &[f64]) -> Option<Stat> {
        let n = values.len();
        if n == 0 {
            return None;
        }
        let mean = values.iter().sum::<f64>() / n as f64;
        let var = if n > 1 { values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64 } else { 0.0 };
        let sd = var.sqrt();
        Some(Stat { mean, sd, se: sd / (n as f64).sqrt(), n })
    }
}

/// A difference between two systems, `a - b`, with its standard error and
/// its ratio to that error (Student's t for paired data, Welch's for
/// independent subsets).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Difference {
    pub mean: f64,
    pub se: f64,
    /// `mean / se` (infinite when the difference has no spread).
    pub t: f64,
    pub n: usize,
}

impl Difference {
    /// Paired by trial: `a[i] - b[i]` for the trials both have.
    pub fn paired(a: &[f64], b: &[f64]) -> Option<Difference> {
        let diffs: Vec<f64> = a.iter().zip(b).map(|(a, b)| a - b).collect();
        let s = Stat::of(&diffs)?;
        Some(Difference { mean: s.mean, se: s.se, t: ratio(s.mean, s.se), n: s.n })
    }

    /// Two independent samples (Welch): the difference of the means, with
    /// the standard error `√(se_a² + se_b²)`.
    pub fn welch(a: &Stat, b: &Stat) -> Difference {
        let se = (a.se.powi(2) + b.se.powi(2)).sqrt();
        let mean = a.mean - b.mean;
        Difference { mean, se, t: ratio(mean, se), n: a.n.min(b.n) }
    }
}

fn ratio(mean: f64, se: f64) -> f64 {
    if se > 0.0 {
        mean / se
    } else if mean == 0.0 {
        0.0
    } else {
        f64::INFINITY.copysign(mean)
    }
}

/// The shape of a per-trial distribution: median, quartiles, 90th percentile.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Spread {
    pub median: f64,
    pub q1: f64,
    pub q3: f64,
    pub p90: f64,
    pub min: f64,
    pub max: f64,
    pub n: usize,
}

impl Spread {
    pub fn of(values: &[f64]) -> Option<Spread> {
        let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
        if v.is_empty() {
            return None;
        }
        v.sort_by(f64::total_cmp);
        Some(Spread {
            median: quantile(&v, 0.5),
            q1: quantile(&v, 0.25),
            q3: quantile(&v, 0.75),
            p90: quantile(&v, 0.9),
            min: v[0],
            max: v[v.len() - 1],
            n: v.len(),
        })
    }
}

/// The `p` quantile of sorted values, interpolated linearly between order
/// statistics (Hyndman and Fan's type 7, the default of R and NumPy).
fn quantile(sorted: &[f64], p: f64) -> f64 {
    let h = (sorted.len() - 1) as f64 * p;
    let (lo, hi) = (h.floor() as usize, h.ceil() as usize);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (h - lo as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mean_sd_and_se_of_a_small_sample() {
        let s = Stat::of(&[2.0, 4.0, 4.0, 4.0, 5.0, 5.0, 7.0, 9.0]).unwrap();
        assert_eq!(s.mean, 5.0);
        assert!((s.sd - (32.0f64 / 7.0).sqrt()).abs() < 1e-12);
        assert!((s.se - s.sd / 8f64.sqrt()).abs() < 1e-12);
        assert_eq!(Stat::of(&[3.0]).unwrap().sd, 0.0);
        assert!(Stat::of(&[]).is_none());
    }

    #[test]
    fn a_paired_difference_ignores_what_the_pairs_share() {
        // Large spread between trials, a constant 1.0 between systems.
        let a = [10.0, 30.0, 50.0, 70.0];
        let b = [9.0, 29.0, 49.0, 69.0];
        let d = Difference::paired(&a, &b).unwrap();
        assert_eq!((d.mean, d.se, d.n), (1.0, 0.0, 4));
        assert!(d.t.is_infinite());
        let w = Difference::welch(&Stat::of(&a).unwrap(), &Stat::of(&b).unwrap());
        assert_eq!(w.mean, 1.0);
        assert!(w.t < 0.1, "unpaired, the spread between trials swamps it: t = {}", w.t);
    }

    #[test]
    fn quantiles_interpolate_between_order_statistics() {
        let s = Spread::of(&[4.0, 1.0, 3.0, 2.0, 5.0]).unwrap();
        assert_eq!((s.median, s.q1, s.q3, s.min, s.max), (3.0, 2.0, 4.0, 1.0, 5.0));
        assert!((s.p90 - 4.6).abs() < 1e-12);
    }
}
