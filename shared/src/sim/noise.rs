//! Gaussian noise for the simulator, bit-identical on every platform.
//!
//! `rand_distr::Normal` would do, but it draws through `num_traits::Float`,
//! which uses the platform's `exp`/`ln` as soon as any crate in the build
//! enables num-traits' `std` (nalgebra does). The browser and the server must
//! simulate the same trial from the same seed, so the transform here uses
//! `libm`: the Box-Muller transform of two uniform draws.

use rand::Rng;

/// One draw from N(0, sigma²); 0 for a sigma that is not positive.
pub fn gauss(rng: &mut impl Rng, sigma: f64) -> f64 {
    if sigma.is_nan() || sigma <= 0.0 {
        return 0.0;
    }
    // u1 in (0, 1]: ln(u1) stays finite.
    let u1 = 1.0 - rng.random::<f64>();
    let u2 = rng.random::<f64>();
    sigma * libm::sqrt(-2.0 * libm::log(u1)) * libm::cos(std::f64::consts::TAU * u2)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn mean_and_spread_are_right() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let n = 200_000;
        let draws: Vec<f64> = (0..n).map(|_| gauss(&mut rng, 2.0)).collect();
        let mean = draws.iter().sum::<f64>() / n as f64;
        let var = draws.iter().map(|d| (d - mean) * (d - mean)).sum::<f64>() / n as f64;
        assert!(mean.abs() < 0.02, "{mean}");
        assert!((var - 4.0).abs() < 0.05, "{var}");
        let within_one_sigma = draws.iter().filter(|d| d.abs() < 2.0).count() as f64 / n as f64;
        assert!((within_one_sigma - 0.6827).abs() < 0.005, "{within_one_sigma}");
    }

    #[test]
    fn no_sigma_no_noise() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        assert_eq!(gauss(&mut rng, 0.0), 0.0);
        assert_eq!(gauss(&mut rng, f64::NAN), 0.0);
    }
}
