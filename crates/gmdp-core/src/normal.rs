//! The standard normal distribution: CDF, interval masses, and truncated sampling.
//!
//! `Φ(x) = ½ erfc(−x/√2)` through `libm` (relative error ≤ 1e-13 down to Φ(−37)).
//! Interval masses `Φ(b) − Φ(a)` are taken on the side of the distribution where both
//! terms are small, so that tail masses keep their relative precision.

use rand::Rng;
use rand::RngExt;

const FRAC_1_SQRT_2: f64 = std::f64::consts::FRAC_1_SQRT_2;
const FRAC_1_SQRT_2PI: f64 = 0.398_942_280_401_432_7;

/// Relative error bound of [`std_normal_interval`] (a generous multiple of `libm`'s erfc bound).
///
/// Code that needs a *lower* bound on a Gaussian mass multiplies by `1 − NORMAL_MASS_REL_ERR`.
pub const NORMAL_MASS_REL_ERR: f64 = 1e-12;

/// Standard normal density `φ(x)`.
#[inline]
pub fn std_normal_pdf(x: f64) -> f64 {
    FRAC_1_SQRT_2PI * (-0.5 * x * x).exp()
}

/// Standard normal CDF `Φ(x)`.
#[inline]
pub fn std_normal_cdf(x: f64) -> f64 {
    0.5 * libm::erfc(-x * FRAC_1_SQRT_2)
}

/// Standard normal survival function `1 − Φ(x)`, accurate in the upper tail.
#[inline]
pub fn std_normal_sf(x: f64) -> f64 {
    0.5 * libm::erfc(x * FRAC_1_SQRT_2)
}

/// `P(a ≤ Z ≤ b)` for `Z ~ N(0, 1)`; zero when `b ≤ a`. Infinite bounds are allowed.
#[inline]
pub fn std_normal_interval(a: f64, b: f64) -> f64 {
    if b <= a {
        return 0.0;
    }
    let m = if a >= 0.0 {
        std_normal_sf(a) - std_normal_sf(b)
    } else if b <= 0.0 {
        std_normal_cdf(b) - std_normal_cdf(a)
    } else {
        1.0 - std_normal_cdf(a) - std_normal_sf(b)
    };
    m.max(0.0)
}

/// `P(lo ≤ X ≤ hi)` for `X ~ N(mean, std_dev²)`.
#[inline]
pub fn normal_interval(mean: f64, std_dev: f64, lo: f64, hi: f64) -> f64 {
    std_normal_interval((lo - mean) / std_dev, (hi - mean) / std_dev)
}

/// Total-variation distance `1 − 2Φ(−r/2)` between `N(0, I)` and `N(γ, I)` with `‖γ‖ = r`.
///
/// This is the δ of every shifted-Gaussian (maximal) coupling in this project.
#[inline]
pub fn tv_shifted_unit_gaussians(r: f64) -> f64 {
    assert!(r >= 0.0 && !r.is_nan(), "shift norm must be ≥ 0");
    // 1 − 2Φ(−r/2) = P(|Z| ≤ r/2), computed without cancellation.
    std_normal_interval(-0.5 * r, 0.5 * r)
}

/// Mean and variance of `Z ~ N(0, 1)` truncated to `[a, b]` (infinite bounds allowed).
pub fn truncated_std_normal_moments(a: f64, b: f64) -> (f64, f64) {
    let z = std_normal_interval(a, b);
    let pa = if a.is_finite() { std_normal_pdf(a) } else { 0.0 };
    let pb = if b.is_finite() { std_normal_pdf(b) } else { 0.0 };
    let apa = if a.is_finite() { a * pa } else { 0.0 };
    let bpb = if b.is_finite() { b * pb } else { 0.0 };
    let mean = (pa - pb) / z;
    let var = 1.0 + (apa - bpb) / z - mean * mean;
    (mean, var)
}

/// A draw from `N(0, 1)` (polar Box–Muller; one value per call, deterministic per stream).
pub fn sample_std_normal<R: Rng + ?Sized>(rng: &mut R) -> f64 {
    loop {
        let u: f64 = 2.0 * rng.random::<f64>() - 1.0;
        let v: f64 = 2.0 * rng.random::<f64>() - 1.0;
        let s = u * u + v * v;
        if s > 0.0 && s < 1.0 {
            return u * (-2.0 * s.ln() / s).sqrt();
        }
    }
}

/// A draw from `N(0, 1)` truncated to `[a, b]` (Robert 1995: normal, uniform or
/// exponential proposals, whichever accepts well). Requires `a < b`; infinite bounds allowed.
pub fn sample_truncated_std_normal<R: Rng + ?Sized>(rng: &mut R, a: f64, b: f64) -> f64 {
    assert!(a < b, "truncation interval must be non-empty");
    if b <= 0.0 {
        return -sample_truncated_std_normal(rng, -b, -a);
    }
    if a < 0.0 {
        // The interval contains 0.
        if b - a >= 2.5066282746310002 {
            loop {
                let z = sample_std_normal(rng);
                if a <= z && z <= b {
                    return z;
                }
            }
        }
        loop {
            let z = a + (b - a) * rng.random::<f64>();
            if rng.random::<f64>() <= (-0.5 * z * z).exp() {
                return z;
            }
        }
    }
    // 0 ≤ a < b: one-sided tail.
    let lambda = 0.5 * (a + (a * a + 4.0).sqrt());
    let uniform_threshold = (2.0 * 0.5f64.exp().sqrt() / (a + (a * a + 4.0).sqrt()))
        * ((a * a - a * (a * a + 4.0).sqrt()) / 4.0).exp();
    if b - a <= uniform_threshold {
        loop {
            let z = a + (b - a) * rng.random::<f64>();
            if rng.random::<f64>() <= (0.5 * (a * a - z * z)).exp() {
                return z;
            }
        }
    }
    if a < 0.3 {
        loop {
            let z = sample_std_normal(rng).abs();
            if a <= z && z <= b {
                return z;
            }
        }
    }
    loop {
        let e: f64 = -(1.0 - rng.random::<f64>()).ln() / lambda;
        let z = a + e;
        if z > b {
            continue;
        }
        if rng.random::<f64>() <= (-0.5 * (z - lambda) * (z - lambda)).exp() {
            return z;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn cdf_values() {
        assert!((std_normal_cdf(0.0) - 0.5).abs() < 1e-16);
        assert!((std_normal_cdf(1.959963984540054) - 0.975).abs() < 1e-15);
        // Φ(−10) = 7.619853024160527e-24
        assert!((std_normal_cdf(-10.0) / 7.619853024160527e-24 - 1.0).abs() < 1e-12);
        assert!(
            (std_normal_interval(8.0, 9.0) / (std_normal_sf(8.0) - std_normal_sf(9.0)) - 1.0).abs()
                < 1e-12
        );
        assert_eq!(std_normal_interval(1.0, 1.0), 0.0);
        assert!((std_normal_interval(f64::NEG_INFINITY, f64::INFINITY) - 1.0).abs() < 1e-16);
    }

    #[test]
    fn tv_matches_formula() {
        for r in [0.0, 0.1, 1.0, 3.0] {
            let direct = 1.0 - 2.0 * std_normal_cdf(-r / 2.0);
            assert!((tv_shifted_unit_gaussians(r) - direct).abs() < 1e-15);
        }
    }

    /// Truncated samples stay in the support and match mean and variance within CLT bounds.
    #[test]
    fn truncated_sampler_moments() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for &(a, b) in &[
            (-0.5, 0.5),
            (-3.0, 3.0),
            (0.2, 0.4),
            (1.0, f64::INFINITY),
            (3.0, 3.5),
            (-5.0, -4.0),
            (-1.0, 10.0),
        ] {
            let n = 40_000;
            let (mu, var) = truncated_std_normal_moments(a, b);
            let mut s1 = 0.0;
            let mut s2 = 0.0;
            for _ in 0..n {
                let z = sample_truncated_std_normal(&mut rng, a, b);
                assert!(a <= z && z <= b, "sample {z} outside [{a}, {b}]");
                s1 += z;
                s2 += (z - mu) * (z - mu);
            }
            let mean = s1 / n as f64;
            let v = s2 / n as f64;
            // 5 standard errors of the mean; variance within 5 standard errors (4th moment ≤ 3σ⁴).
            assert!(
                (mean - mu).abs() <= 5.0 * (var / n as f64).sqrt(),
                "mean {mean} vs {mu} on [{a},{b}]"
            );
            assert!(
                (v - var).abs() <= 5.0 * var * (2.0 / n as f64).sqrt() + 1e-12,
                "var {v} vs {var} on [{a},{b}]"
            );
        }
    }
}
