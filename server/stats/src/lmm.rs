//! A linear mixed model with one random intercept per group (paper Sec.
//! V-C: trials, or Likert answers, within participants), fitted by REML as
//! lme4 fits it, with lmerTest's Satterthwaite degrees of freedom.
//!
//! The model is `y = Xβ + Zu + e`, `u ~ N(0, σ²θ²)` one per group,
//! `e ~ N(0, σ²)`. With `V = I + θ²ZZ'` (block diagonal: group i's block
//! is `I + θ²11'`, whose inverse is `I − a_i 11'` with
//! `a_i = θ²/(1 + n_iθ²)`), REML profiles out β and σ and leaves one
//! parameter:
//!
//! ```text
//! d(θ) = log|V| + log|X'V⁻¹X| + (n − p)(1 + log(2π r²/(n − p)))
//! r²(θ) = (y − Xβ̂)'V⁻¹(y − Xβ̂),   β̂ = (X'V⁻¹X)⁻¹X'V⁻¹y,   σ̂² = r²/(n − p)
//! ```
//!
//! which is lme4's profiled REML criterion for this model (its `log|L_θ|²`
//! is `log|V|`, its `log|R_X|²` is `log|X'V⁻¹X|`). θ is found on a
//! logarithmic grid and refined by golden-section search to 1e-12. A fit
//! with θ̂ below [`SINGULAR_THETA`] (lme4's `isSingular` tolerance) is a
//! singular fit: the participants' intercepts do not vary beyond the
//! residual noise, and [`LmmFit::singular`] says so.
//!
//! **The boundary.** A singular fit is reported at θ̂ = 0, the bound lme4
//! reaches when its optimiser converges. Near the bound the criterion can
//! be flat to rounding (Likert scores, whose integers tie, make it so): a
//! search then stops anywhere below 1e-4, and there the derivatives below
//! are 0/0. At θ̂ = 0, θ is held fixed, as a parameter on its bound is:
//! `∂C/∂θ` is 0 there, and the degrees of freedom are σ's alone, `n − p`,
//! which is what lmerTest's numerical derivatives give at and near the
//! bound.
//!
//! **Satterthwaite** (lmerTest): for a contrast `L'β`, with
//! `C(θ, σ) = σ²(X'V⁻¹X)⁻¹` and `A = 2H⁻¹` the asymptotic covariance of
//! (θ, σ) from the Hessian `H` of the REML deviance
//! `D(θ, σ) = log|V| + log|X'V⁻¹X| + r²/σ² + (n − p)log(2πσ²)`,
//!
//! ```text
//! df = 2 (L'CL)² / (g'Ag),   g = (L' ∂C/∂θ L, L' ∂C/∂σ L)
//! ```
//!
//! lmerTest takes H and ∂C numerically (numDeriv); here they are analytic
//! (the derivatives of `a_i` carry through), and a unit test checks them
//! against finite differences.

use nalgebra::{DMatrix, DVector};

use super::{StatsError, t_two_sided};

/// Below this θ̂ (σ_u/σ) a fit is singular, as lme4's `isSingular(tol = 1e-4)`.
pub const SINGULAR_THETA: f64 = 1e-4;

/// The data of one model: the response, the fixed effects' design (one
/// row per observation, named columns) and each observation's group.
#[derive(Debug, Clone)]
pub struct LmmData<'a> {
    pub y: &'a [f64],
    pub x: &'a DMatrix<f64>,
    pub columns: &'a [String],
    /// The group (participant) of each observation, any ids.
    pub groups: &'a [usize],
}

/// A fitted model.
#[derive(Debug, Clone)]
pub struct LmmFit {
    pub columns: Vec<String>,
    pub beta: DVector<f64>,
    /// σ_u/σ, lme4's θ.
    pub theta: f64,
    /// The residual standard deviation σ.
    pub sigma: f64,
    pub singular: bool,
    /// The REML criterion at the optimum (lme4's `REMLcrit`).
    pub reml_criterion: f64,
    pub observations: usize,
    pub groups: usize,
    /// C = σ²(X'V⁻¹X)⁻¹ and its derivatives in θ and σ.
    covariance: DMatrix<f64>,
    d_covariance: [DMatrix<f64>; 2],
    /// The asymptotic covariance of (θ, σ), 2H⁻¹.
    varpar_covariance: nalgebra::Matrix2<f64>,
}

/// A test of one contrast `L'β` with Satterthwaite's degrees of freedom.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct ContrastTest {
    pub estimate: f64,
    pub se: f64,
    pub df: f64,
    pub t: f64,
    /// Two-sided.
    pub p: f64,
}

impl LmmFit {
    pub fn residual_variance(&self) -> f64 {
        self.sigma * self.sigma
    }

    /// The variance of the groups' intercepts, σ²θ².
    pub fn intercept_variance(&self) -> f64 {
        (self.sigma * self.theta).powi(2)
    }

    /// The test of `L'β`.
    pub fn contrast(&self, l: &DVector<f64>) -> ContrastTest {
        let estimate = l.dot(&self.beta);
        let variance = (l.transpose() * &self.covariance * l)[(0, 0)];
        let g = nalgebra::Vector2::new(
            (l.transpose() * &self.d_covariance[0] * l)[(0, 0)],
            (l.transpose() * &self.d_covariance[1] * l)[(0, 0)],
        );
        let df = 2.0 * variance * variance / (g.transpose() * self.varpar_covariance * g)[(0, 0)];
        let se = variance.sqrt();
        let t = estimate / se;
        ContrastTest { estimate, se, df, t, p: t_two_sided(t, df) }
    }

    /// Each coefficient's test, as lmerTest's `summary` gives them.
    pub fn coefficients(&self) -> Vec<(String, ContrastTest)> {
        (0..self.beta.len())
            .map(|j| {
                let mut l = DVector::zeros(self.beta.len());
                l[j] = 1.0;
                (self.columns[j].clone(), self.contrast(&l))
            })
            .collect()
    }
}

/// What one group contributes: its size, X_i'1, X_i'X_i, X_i'y_i, 1'y_i
/// and y_i'y_i.
struct Group {
    n: f64,
    x_sum: DVector<f64>,
    xtx: DMatrix<f64>,
    xty: DVector<f64>,
    y_sum: f64,
    yty: f64,
}

/// The sufficient statistics of the data, by group.
struct Sums {
    groups: Vec<Group>,
    observations: usize,
    columns: usize,
}

/// a_i(θ) = θ²/(1 + nθ²) and its first two derivatives in θ.
fn a_and_derivatives(n: f64, theta: f64) -> [f64; 3] {
    let w = 1.0 + n * theta * theta;
    [theta * theta / w, 2.0 * theta / (w * w), (2.0 - 6.0 * n * theta * theta) / (w * w * w)]
}

/// Everything the criterion and its derivatives need at one θ.
struct AtTheta {
    /// X'V⁻¹X and its derivatives in θ.
    m: [DMatrix<f64>; 3],
    /// X'V⁻¹y and its derivatives.
    b: [DVector<f64>; 3],
    /// y'V⁻¹y and its derivatives.
    q: [f64; 3],
    /// log|V| and its derivatives.
    log_det_v: [f64; 3],
}

impl Sums {
    fn new(data: &LmmData) -> Result<Sums, StatsError> {
        let (n, p) = data.x.shape();
        if data.y.len() != n || data.groups.len() != n || data.columns.len() != p {
            return Err(StatsError::Shape(format!(
                "{} responses, {} groups and {} column names for a {n}×{p} design",
                data.y.len(),
                data.groups.len(),
                data.columns.len()
            )));
        }
        if let Some(&value) = data.y.iter().chain(data.x.iter()).find(|v| !v.is_finite()) {
            return Err(StatsError::NotFinite { test: "the mixed model", value });
        }
        let mut ids: Vec<usize> = data.groups.to_vec();
        ids.sort_unstable();
        ids.dedup();
        let mut groups: Vec<Group> = ids
            .iter()
            .map(|_| Group {
                n: 0.0,
                x_sum: DVector::zeros(p),
                xtx: DMatrix::zeros(p, p),
                xty: DVector::zeros(p),
                y_sum: 0.0,
                yty: 0.0,
            })
            .collect();
        for (row, (&y, id)) in data.y.iter().zip(data.groups).enumerate() {
            let g = &mut groups[ids.binary_search(id).expect("every id was collected")];
            let x = data.x.row(row).transpose();
            g.n += 1.0;
            g.x_sum += &x;
            g.xtx += &x * x.transpose();
            g.xty += &x * y;
            g.y_sum += y;
            g.yty += y * y;
        }
        if n <= p {
            return Err(StatsError::TooFew { test: "the mixed model", what: "observations", needed: p + 1, got: n });
        }
        if groups.len() < 2 {
            return Err(StatsError::TooFew { test: "the mixed model", what: "groups", needed: 2, got: groups.len() });
        }
        Ok(Sums { groups, observations: n, columns: p })
    }

    fn at(&self, theta: f64) -> AtTheta {
        let p = self.columns;
        let mut m = [DMatrix::zeros(p, p), DMatrix::zeros(p, p), DMatrix::zeros(p, p)];
        let mut b = [DVector::zeros(p), DVector::zeros(p), DVector::zeros(p)];
        let mut q = [0.0; 3];
        let mut log_det_v = [0.0; 3];
        for g in &self.groups {
            let a = a_and_derivatives(g.n, theta);
            let outer = &g.x_sum * g.x_sum.transpose();
            m[0] += &g.xtx;
            b[0] += &g.xty;
            q[0] += g.yty;
            for k in 0..3 {
                m[k] -= &outer * a[k];
                b[k] -= &g.x_sum * (a[k] * g.y_sum);
                q[k] -= a[k] * g.y_sum * g.y_sum;
            }
            let w = 1.0 + g.n * theta * theta;
            log_det_v[0] += w.ln();
            log_det_v[1] += 2.0 * g.n * theta / w;
            log_det_v[2] += 2.0 * g.n * (1.0 - g.n * theta * theta) / (w * w);
        }
        AtTheta { m, b, q, log_det_v }
    }
}

/// The profiled REML criterion at θ, and what it was made of.
struct Profile {
    theta: f64,
    criterion: f64,
    beta: DVector<f64>,
    r2: f64,
    m_inverse: DMatrix<f64>,
    at: AtTheta,
}

fn profile(sums: &Sums, theta: f64) -> Result<Profile, StatsError> {
    let at = sums.at(theta);
    let cholesky = at.m[0].clone().cholesky().ok_or(StatsError::RankDeficient { columns: sums.columns })?;
    let log_det_m = 2.0 * cholesky.l().diagonal().iter().map(|d| d.ln()).sum::<f64>();
    let beta = cholesky.solve(&at.b[0]);
    let r2 = at.q[0] - at.b[0].dot(&beta);
    let dof = (sums.observations - sums.columns) as f64;
    let criterion = at.log_det_v[0] + log_det_m + dof * (1.0 + (2.0 * std::f64::consts::PI * r2 / dof).ln());
    let m_inverse = cholesky.inverse();
    Ok(Profile { theta, criterion, beta, r2, m_inverse, at })
}

/// Fits the model by REML.
pub fn fit_random_intercept(data: &LmmData) -> Result<LmmFit, StatsError> {
    if let Some(&value) = data.y.first()
        && data.y.iter().all(|&y| y == value)
    {
        return Err(StatsError::Constant { test: "the mixed model", value });
    }
    let sums = Sums::new(data)?;
    let theta = minimise_theta(&sums)?;
    let fit = profile(&sums, theta)?;
    let dof = (sums.observations - sums.columns) as f64;
    let sigma2 = fit.r2 / dof;
    let sigma = sigma2.sqrt();
    let (covariance, d_covariance, varpar_covariance) = satterthwaite_parts(&fit, sigma, dof)?;
    Ok(LmmFit {
        columns: data.columns.to_vec(),
        beta: fit.beta,
        theta,
        sigma,
        singular: theta < SINGULAR_THETA,
        reml_criterion: fit.criterion,
        observations: sums.observations,
        groups: sums.groups.len(),
        covariance,
        d_covariance,
        varpar_covariance,
    })
}

/// θ̂ ≥ 0: the best point of a logarithmic grid (and 0), then golden-section
/// search between its neighbours.
fn minimise_theta(sums: &Sums) -> Result<f64, StatsError> {
    let criterion = |theta: f64| profile(sums, theta).map(|p| p.criterion);
    // grid[0] = 0, the boundary.
    let mut grid = vec![0.0];
    grid.extend((-24..=16).map(|k| 10f64.powf(k as f64 / 4.0)));
    let values = grid.iter().map(|&t| criterion(t)).collect::<Result<Vec<_>, _>>()?;
    let best = values.iter().enumerate().min_by(|a, b| a.1.total_cmp(b.1)).map_or(0, |(i, _)| i);
    let (mut lo, mut hi) = (grid[best.saturating_sub(1)], grid[(best + 1).min(grid.len() - 1)]);
    let ratio = (5f64.sqrt() - 1.0) / 2.0;
    let mut x1 = hi - ratio * (hi - lo);
    let mut x2 = lo + ratio * (hi - lo);
    let (mut f1, mut f2) = (criterion(x1)?, criterion(x2)?);
    while hi - lo > 1e-12 * (1.0 + lo.abs()) {
        if f1 <= f2 {
            hi = x2;
            x2 = x1;
            f2 = f1;
            x1 = hi - ratio * (hi - lo);
            f1 = criterion(x1)?;
        } else {
            lo = x1;
            x1 = x2;
            f1 = f2;
            x2 = lo + ratio * (hi - lo);
            f2 = criterion(x2)?;
        }
    }
    let inside = (lo + hi) / 2.0;
    // The boundary wins when it is at least as good, or when the best
    // inside point is a singular fit anyway (the module doc's convention).
    Ok(if inside < SINGULAR_THETA || values[0] <= criterion(inside)? { 0.0 } else { inside })
}

/// The derivatives in θ that the Hessian needs, of r² (first and second)
/// and of log|V| + log|X'V⁻¹X| (second), at a profile's θ.
#[derive(Debug, Clone, Copy, PartialEq)]
struct ThetaDerivatives {
    r2_1: f64,
    r2_2: f64,
    log_det_2: f64,
}

impl Profile {
    fn theta_derivatives(&self) -> ThetaDerivatives {
        let [_, m1, m2] = &self.at.m;
        let [_, b1, b2] = &self.at.b;
        let [_, q1, q2] = self.at.q;
        let mi = &self.m_inverse;
        let beta = &self.beta;
        // r² = q − b'M⁻¹b, differentiated twice in θ.
        let beta1 = mi * (b1 - m1 * beta);
        let r2_1 = q1 - 2.0 * b1.dot(beta) + beta.dot(&(m1 * beta));
        let f2 = 2.0 * b2.dot(beta) + 2.0 * b1.dot(&beta1) - 2.0 * beta1.dot(&(m1 * beta)) - beta.dot(&(m2 * beta));
        // log|M| twice in θ.
        let mi_m1 = mi * m1;
        let log_det_m_2 = (mi * m2).trace() - (&mi_m1 * &mi_m1).trace();
        ThetaDerivatives { r2_1, r2_2: q2 - f2, log_det_2: self.at.log_det_v[2] + log_det_m_2 }
    }
}

type CovarianceParts = (DMatrix<f64>, [DMatrix<f64>; 2], nalgebra::Matrix2<f64>);

/// C, ∂C/∂θ, ∂C/∂σ and 2H⁻¹ at the optimum (the module doc's formulas).
fn satterthwaite_parts(fit: &Profile, sigma: f64, dof: f64) -> Result<CovarianceParts, StatsError> {
    let [m, m1, _] = &fit.at.m;
    let mi = &fit.m_inverse;
    let d = fit.theta_derivatives();
    let s2 = sigma * sigma;
    let d_theta_theta = d.log_det_2 + d.r2_2 / s2;
    let d_theta_sigma = -2.0 * d.r2_1 / (s2 * sigma);
    let d_sigma_sigma = 6.0 * fit.r2 / (s2 * s2) - 2.0 * dof / s2;
    let varpar_covariance = if fit.theta == 0.0 {
        // On the boundary θ is held at 0 (the module doc).
        nalgebra::Matrix2::new(0.0, 0.0, 0.0, 2.0 / d_sigma_sigma)
    } else {
        let hessian = nalgebra::Matrix2::new(d_theta_theta, d_theta_sigma, d_theta_sigma, d_sigma_sigma);
        hessian.try_inverse().ok_or(StatsError::RankDeficient { columns: m.ncols() })? * 2.0
    };
    let covariance = mi * s2;
    let d_theta = -(mi * m1 * mi) * s2;
    let d_sigma = mi * (2.0 * sigma);
    Ok((covariance, [d_theta, d_sigma], varpar_covariance))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 6 groups of 4 with a two-level factor and group offsets.
    fn example() -> (Vec<f64>, DMatrix<f64>, Vec<String>, Vec<usize>) {
        let offsets = [-1.0, 0.5, 1.5, -0.5, 0.0, 2.0];
        let noise = [0.3, -0.2, 0.1, -0.4, 0.25, -0.1, 0.05, 0.35, -0.3, 0.2, -0.15, 0.1];
        let (mut y, mut rows, mut groups) = (vec![], vec![], vec![]);
        for (g, offset) in offsets.iter().enumerate() {
            for k in 0..4 {
                let treated = (k % 2) as f64;
                y.push(10.0 + offset + 1.2 * treated + noise[(g * 4 + k) % noise.len()]);
                rows.extend([1.0, treated]);
                groups.push(g);
            }
        }
        let x = DMatrix::from_row_slice(y.len(), 2, &rows);
        (y, x, vec!["(Intercept)".into(), "treated".into()], groups)
    }

    #[test]
    fn the_analytic_derivatives_match_finite_differences() {
        let (y, x, columns, groups) = example();
        let sums = Sums::new(&LmmData { y: &y, x: &x, columns: &columns, groups: &groups }).unwrap();
        let theta = 0.8;
        let h = 1e-5;
        let r2 = |t: f64| profile(&sums, t).unwrap().r2;
        let log_det = |t: f64| {
            let p = profile(&sums, t).unwrap();
            p.at.log_det_v[0] + p.at.m[0].determinant().ln()
        };
        let d = profile(&sums, theta).unwrap().theta_derivatives();
        let numeric_1 = (r2(theta + h) - r2(theta - h)) / (2.0 * h);
        assert!((d.r2_1 - numeric_1).abs() < 1e-6 * (1.0 + d.r2_1.abs()), "{} vs {numeric_1}", d.r2_1);
        // Second differences take a wider step: r² = q − b'β cancels, and
        // its rounding over h² would swamp the comparison.
        let h2 = 1e-3;
        let numeric_2 = (r2(theta + h2) - 2.0 * r2(theta) + r2(theta - h2)) / (h2 * h2);
        assert!((d.r2_2 - numeric_2).abs() < 1e-4 * (1.0 + d.r2_2.abs()), "{} vs {numeric_2}", d.r2_2);
        let numeric = (log_det(theta + h2) - 2.0 * log_det(theta) + log_det(theta - h2)) / (h2 * h2);
        assert!((d.log_det_2 - numeric).abs() < 1e-4 * (1.0 + d.log_det_2.abs()), "{} vs {numeric}", d.log_det_2);
    }

    #[test]
    fn groups_that_do_not_differ_give_a_singular_fit() {
        let (_, x, columns, groups) = example();
        // Every group has the same residuals, in another order: the group
        // means do not differ at all.
        let y: Vec<f64> = (0..24)
            .map(|i| {
                let (group, k) = (i / 4, i % 4);
                let sign = if (group + k / 2) % 2 == 0 { 1.0 } else { -1.0 };
                10.0 + 1.2 * (k % 2) as f64 + sign * [0.3, 0.2][k % 2]
            })
            .collect();
        let fit = fit_random_intercept(&LmmData { y: &y, x: &x, columns: &columns, groups: &groups }).unwrap();
        assert!(fit.singular, "θ = {}", fit.theta);
        let (y, ..) = example();
        let fit = fit_random_intercept(&LmmData { y: &y, x: &x, columns: &columns, groups: &groups }).unwrap();
        assert!(!fit.singular && fit.theta > 1.0, "θ = {}", fit.theta);
    }

    #[test]
    fn a_design_that_cannot_be_estimated_is_refused() {
        let (y, _, _, groups) = example();
        let x = DMatrix::from_fn(24, 2, |_, _| 1.0);
        let columns = vec!["a".to_owned(), "b".to_owned()];
        let refused = fit_random_intercept(&LmmData { y: &y, x: &x, columns: &columns, groups: &groups });
        assert_eq!(refused.unwrap_err(), StatsError::RankDeficient { columns: 2 });
    }

    #[test]
    fn a_constant_response_is_refused() {
        // lme4 cannot fit it either: the residual variance is 0.
        let (y, x, columns, groups) = example();
        let constant = vec![0.0; y.len()];
        let refused = fit_random_intercept(&LmmData { y: &constant, x: &x, columns: &columns, groups: &groups });
        let e = refused.unwrap_err();
        assert_eq!(e, StatsError::Constant { test: "the mixed model", value: 0.0 });
        assert_eq!(e.to_string(), "the mixed model: every value is the same (0), so there is no variance to model");
    }
}
