//! Conservative rounding of the probabilities that enter guarantees.
//!
//! Each helper states its direction: a δ (probability of losing the coupling) is rounded
//! *up*, a probability of keeping it *down*. Normal masses carry libm's relative error, bounded
//! by [`NORMAL_MASS_REL_ERR`].

use gmdp_core::normal::{NORMAL_MASS_REL_ERR, normal_interval, tv_shifted_unit_gaussians};

/// An upper bound of the total-variation distance `1 − 2Φ(−r/2)` between `N(0, I)` and
/// `N(γ, I)` for every shift with `‖γ‖ ≤ r_upper` (the distance increases with `‖γ‖`).
pub fn tv_upper(r_upper: f64) -> f64 {
    assert!(r_upper >= 0.0 && !r_upper.is_nan(), "shift bound must be ≥ 0, got {r_upper}");
    if r_upper == 0.0 {
        return 0.0;
    }
    if !r_upper.is_finite() {
        return 1.0;
    }
    let tv = tv_shifted_unit_gaussians(r_upper);
    (tv * (1.0 + NORMAL_MASS_REL_ERR)).next_up().min(1.0)
}

/// A lower bound of `P(lo ≤ X ≤ hi)` for `X ~ N(mean, std_dev²)`.
pub fn normal_mass_lower(mean: f64, std_dev: f64, lo: f64, hi: f64) -> f64 {
    let p = normal_interval(mean, std_dev, lo, hi);
    if p <= 0.0 { 0.0 } else { (p * (1.0 - NORMAL_MASS_REL_ERR)).next_down().max(0.0) }
}

/// An upper bound of `P(X ∉ [lo, hi])` for `X ~ N(0, std_dev²)`, never 0 for finite bounds
/// (the exact tail is positive even where it underflows).
pub fn normal_tail_upper(std_dev: f64, lo: f64, hi: f64) -> f64 {
    normal_leave_upper(0.0, std_dev, lo, hi)
}

/// libm's erfc keeps its relative accuracy down to about Φ(−37) ≈ 5.7·10⁻³⁰¹; below, results
/// are subnormal and lose it. Any tail computed below this floor is replaced by the floor,
/// which bounds every tail whose computed value is that small.
const TAIL_FLOOR: f64 = 1e-299;

fn tail_up(t: f64) -> f64 {
    if t < TAIL_FLOOR { TAIL_FLOOR } else { (t * (1.0 + NORMAL_MASS_REL_ERR)).next_up().min(1.0) }
}

/// An upper bound of `P(X ∉ [lo, hi])` for `X ~ N(mean, std_dev²)`, computed from the two
/// tails directly (accurate when the mass inside is close to 1); never below `10⁻²⁹⁹` for
/// finite bounds.
pub fn normal_leave_upper(mean: f64, std_dev: f64, lo: f64, hi: f64) -> f64 {
    use gmdp_core::normal::{std_normal_cdf, std_normal_sf};
    let below = if lo.is_finite() { std_normal_cdf((lo - mean) / std_dev) } else { 0.0 };
    let above = if hi.is_finite() { std_normal_sf((hi - mean) / std_dev) } else { 0.0 };
    // The standardisation (x − m)/σ rounds by a relative 2⁻⁵³, which moves a tail near
    // Φ(−40) by a relative 40²·2⁻⁵³ < 10⁻¹²: covered by the relative margin.
    if lo.is_finite() || hi.is_finite() { tail_up(below + above) } else { 0.0 }
}

/// An upper bound of `1 − Πᵢ (1 − lossᵢ)` for independent losses given as upper bounds:
/// the smaller of the union bound `Σ lossᵢ` and the product form (the union bound keeps tiny
/// losses from being swallowed by rounding `1 − loss` to 1).
pub fn independent_loss_upper(losses: &[f64]) -> f64 {
    let mut sum = 0.0;
    for &l in losses {
        sum = add_up(sum, l);
    }
    let keeps: Vec<f64> = losses.iter().map(|l| keep_lower(l.clamp(0.0, 1.0))).collect();
    sum.min(loss_upper(&keeps))
}

/// An upper bound of `1 − Πᵢ keepᵢ` for keep probabilities given as lower bounds in [0, 1].
pub fn loss_upper(keep_lower: &[f64]) -> f64 {
    let mut prod = 1.0f64;
    for &k in keep_lower {
        assert!((0.0..=1.0).contains(&k), "keep probability {k} outside [0, 1]");
        let p = prod * k;
        // Round the product down unless it is exact.
        prod = if p == 0.0 || prod.mul_add(k, -p) == 0.0 { p } else { p.next_down().max(0.0) };
    }
    let loss = 1.0 - prod;
    // 1 − prod is exact for prod ≥ ½ (Sterbenz); otherwise round up.
    if prod >= 0.5 { loss } else { loss.next_up().min(1.0) }
}

/// A lower bound of `1 − δ` for δ ∈ [0, 1].
pub fn keep_lower(delta: f64) -> f64 {
    assert!((0.0..=1.0).contains(&delta), "δ = {delta} outside [0, 1]");
    let k = 1.0 - delta;
    let (s, exact) = gmdp_core::interval::sum_is_exact(k, delta);
    if exact && s == 1.0 { k } else { k.next_down().max(0.0) }
}

/// An upper bound of `a + b` for δs, capped at 1.
pub fn add_up(a: f64, b: f64) -> f64 {
    let s = a + b;
    let exact = {
        let bb = s - a;
        (a - (s - bb)) + (b - bb) == 0.0
    };
    (if exact { s } else { s.next_up() }).min(1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn directions_are_conservative() {
        let r = 0.3;
        let exact = 1.0 - 2.0 * gmdp_core::normal::std_normal_cdf(-r / 2.0);
        assert!(tv_upper(r) >= exact && tv_upper(r) - exact < 1e-12);
        assert_eq!(tv_upper(0.0), 0.0);
        let m = normal_mass_lower(0.015, 0.001f64.sqrt(), -0.05, 0.05);
        assert!(m < gmdp_core::normal::normal_interval(0.015, 0.001f64.sqrt(), -0.05, 0.05));
        assert!(normal_tail_upper(0.2, -1e3, 1e3) > 0.0);
        assert_eq!(normal_tail_upper(0.2, f64::NEG_INFINITY, f64::INFINITY), 0.0);
        assert!(loss_upper(&[0.9, 0.8]) >= 1.0 - 0.9 * 0.8);
        assert_eq!(loss_upper(&[1.0, 1.0]), 0.0);
        assert!(add_up(0.1, 0.2) >= 0.30000000000000004);
        assert_eq!(add_up(0.7, 0.6), 1.0);
        assert_eq!(keep_lower(0.25), 0.75);
        let leave = normal_leave_upper(0.015, 1e-3, -0.05, 0.05);
        assert!(leave > 0.0 && leave < 1e-200);
        assert!(independent_loss_upper(&[1e-300, 0.0]) < 1e-299);
        assert!(
            independent_loss_upper(&[0.5, 0.5]) >= 0.75
                && independent_loss_upper(&[0.5, 0.5]) < 0.75 + 1e-15
        );
        assert!(keep_lower(1e-20) < 1.0);
    }
}
