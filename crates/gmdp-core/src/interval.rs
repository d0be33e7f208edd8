//! Closed intervals of reals with outward rounding: a sound enclosure arithmetic.
//!
//! Every operation returns an interval that contains the exact real result for every choice
//! of arguments inside the operand intervals. Rust has no directed rounding modes, so each
//! bound is computed in round-to-nearest and then moved one ulp outwards unless an
//! error-free transformation shows the rounded value is exact (sums through two-sum,
//! products and quotients through a fused multiply-add residual).
//!
//! # Assumptions and soundness
//! - `+`, `−`, `×`, `÷` and `√` are correctly rounded (IEEE 754), so one ulp suffices.
//! - `cos` and `sin` come from `libm` (musl's implementations, error below one ulp); their
//!   bounds are widened by two ulps and clamped to `[−1, 1]`. `exp`, `ln`, `tanh` and `tan`
//!   (monotone on their domains or branches) come from the standard library (libm, error
//!   below one ulp); their bounds are widened by four ulps (clamped to their ranges).
//! - Extrema of `cos` and `sin` inside an interval are found by testing every multiple of
//!   `π/2` near it with a tolerance that covers the rounding of `k·π/2`; a doubtful
//!   extremum is included, which only widens the enclosure.
//!
//! Intervals never hold NaN. An operation whose result is undefined on part of its
//! argument (`1/x` with `0 ∈ x`) returns `None` from its checked form.

use std::fmt;
use std::ops::{Add, Mul, Neg, Sub};

/// A closed interval `[lo, hi]` with `lo ≤ hi` (bounds may be infinite).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Interval {
    lo: f64,
    hi: f64,
}

#[inline]
fn down(x: f64) -> f64 {
    if x.is_finite() { x.next_down() } else { x }
}

#[inline]
fn up(x: f64) -> f64 {
    if x.is_finite() { x.next_up() } else { x }
}

/// `a + b` rounded to nearest, and whether that is the exact sum (two-sum).
#[inline]
pub fn sum_is_exact(a: f64, b: f64) -> (f64, bool) {
    let s = a + b;
    if !s.is_finite() {
        return (s, false);
    }
    let bb = s - a;
    let err = (a - (s - bb)) + (b - bb);
    (s, err == 0.0)
}

/// `a · b` rounded to nearest, and whether that is the exact product (FMA residual).
///
/// Products in the subnormal range are reported inexact (the residual is not exact there).
#[inline]
pub fn product_is_exact(a: f64, b: f64) -> (f64, bool) {
    let p = a * b;
    if !p.is_finite() {
        return (p, false);
    }
    if a == 0.0 || b == 0.0 {
        return (p, true);
    }
    if p.abs() < 1e-290 {
        return (p, false);
    }
    (p, a.mul_add(b, -p) == 0.0)
}

impl Interval {
    /// `[lo, hi]`.
    ///
    /// # Panics
    /// If a bound is NaN or `lo > hi` (caller bug).
    pub fn new(lo: f64, hi: f64) -> Self {
        assert!(!lo.is_nan() && !hi.is_nan(), "interval bound is NaN");
        assert!(lo <= hi, "inverted interval [{lo}, {hi}]");
        Self { lo, hi }
    }

    /// The degenerate interval `[x, x]`.
    pub fn point(x: f64) -> Self {
        Self::new(x, x)
    }

    /// `(−∞, ∞)`.
    pub fn entire() -> Self {
        Self { lo: f64::NEG_INFINITY, hi: f64::INFINITY }
    }

    /// Lower bound.
    #[inline]
    pub fn lo(self) -> f64 {
        self.lo
    }

    /// Upper bound.
    #[inline]
    pub fn hi(self) -> f64 {
        self.hi
    }

    /// Midpoint (rounded to nearest).
    pub fn mid(self) -> f64 {
        if self.lo.is_finite() && self.hi.is_finite() {
            0.5 * self.lo + 0.5 * self.hi
        } else if self.lo == self.hi {
            self.lo
        } else {
            0.0
        }
    }

    /// Width `hi − lo` (rounded to nearest).
    pub fn width(self) -> f64 {
        self.hi - self.lo
    }

    /// The largest absolute value `max(|lo|, |hi|)`.
    pub fn mag(self) -> f64 {
        self.lo.abs().max(self.hi.abs())
    }

    /// The smallest absolute value over the interval (0 if it contains 0).
    pub fn mig(self) -> f64 {
        if self.contains(0.0) { 0.0 } else { self.lo.abs().min(self.hi.abs()) }
    }

    /// Whether `x ∈ [lo, hi]`.
    pub fn contains(self, x: f64) -> bool {
        self.lo <= x && x <= self.hi
    }

    /// Whether the interval contains 0.
    pub fn contains_zero(self) -> bool {
        self.contains(0.0)
    }

    /// Whether `self ⊆ other`.
    pub fn is_subset_of(self, other: Interval) -> bool {
        other.lo <= self.lo && self.hi <= other.hi
    }

    /// The smallest interval containing both.
    pub fn hull(self, other: Interval) -> Interval {
        Interval { lo: self.lo.min(other.lo), hi: self.hi.max(other.hi) }
    }

    /// The two halves `[lo, m]`, `[m, hi]`.
    pub fn bisect(self) -> (Interval, Interval) {
        let m = self.mid();
        (Interval::new(self.lo, m), Interval::new(m, self.hi))
    }

    /// `x²` (tighter than `x · x` when `0 ∈ x`).
    pub fn sqr(self) -> Interval {
        let a = self.mig();
        let b = self.mag();
        let (lo, lo_exact) = product_is_exact(a, a);
        let (hi, hi_exact) = product_is_exact(b, b);
        Interval {
            lo: if lo_exact { lo } else { down(lo).max(0.0) },
            hi: if hi_exact { hi } else { up(hi) },
        }
    }

    /// `xⁿ` for `n ≥ 0`.
    pub fn powi(self, n: u32) -> Interval {
        match n {
            0 => Interval::point(1.0),
            1 => self,
            _ if n.is_multiple_of(2) => self.sqr().powi(n / 2),
            _ => self * self.powi(n - 1),
        }
    }

    /// `√x` for `x ⊆ [0, ∞)`; `None` if `lo < 0`.
    pub fn sqrt(self) -> Option<Interval> {
        if self.lo < 0.0 {
            return None;
        }
        let lo = self.lo.sqrt();
        let hi = self.hi.sqrt();
        let lo_exact = lo * lo == self.lo && lo.mul_add(lo, -self.lo) == 0.0;
        let hi_exact = hi * hi == self.hi && hi.mul_add(hi, -self.hi) == 0.0;
        Some(Interval {
            lo: if lo_exact { lo } else { down(lo).max(0.0) },
            hi: if hi_exact { hi } else { up(hi) },
        })
    }

    /// `1/x`; `None` when `0 ∈ x`.
    pub fn recip(self) -> Option<Interval> {
        if self.contains_zero() {
            return None;
        }
        let q = |d: f64, round: fn(f64) -> f64| -> f64 {
            if d.is_infinite() {
                return 0.0;
            }
            let r = 1.0 / d;
            if r.is_finite() && r.mul_add(d, -1.0) == 0.0 { r } else { round(r) }
        };
        Some(Interval { lo: q(self.hi, down), hi: q(self.lo, up) })
    }

    /// `cos x`.
    pub fn cos(self) -> Interval {
        trig_enclosure(self, f64::cos, |k| {
            if k.rem_euclid(4) == 0 {
                Some(1.0)
            } else if k.rem_euclid(4) == 2 {
                Some(-1.0)
            } else {
                None
            }
        })
    }

    /// `sin x`.
    pub fn sin(self) -> Interval {
        trig_enclosure(self, f64::sin, |k| {
            if k.rem_euclid(4) == 1 {
                Some(1.0)
            } else if k.rem_euclid(4) == 3 {
                Some(-1.0)
            } else {
                None
            }
        })
    }
}

/// `v` moved `n` ulps down / up (infinities stay).
fn down_n(mut v: f64, n: usize) -> f64 {
    for _ in 0..n {
        v = down(v);
    }
    v
}

fn up_n(mut v: f64, n: usize) -> f64 {
    for _ in 0..n {
        v = up(v);
    }
    v
}

impl Interval {
    /// `eˣ`.
    pub fn exp(self) -> Interval {
        Interval {
            lo: if self.lo == f64::NEG_INFINITY { 0.0 } else { down_n(self.lo.exp(), 4).max(0.0) },
            hi: up_n(self.hi.exp(), 4),
        }
    }

    /// `ln x`; `None` unless `x ⊆ (0, ∞)`.
    pub fn ln(self) -> Option<Interval> {
        if !(self.lo > 0.0) {
            return None;
        }
        Some(Interval { lo: down_n(self.lo.ln(), 4), hi: up_n(self.hi.ln(), 4) })
    }

    /// `tanh x`.
    pub fn tanh(self) -> Interval {
        Interval { lo: down_n(self.lo.tanh(), 4).max(-1.0), hi: up_n(self.hi.tanh(), 4).min(1.0) }
    }

    /// `tan x`; `None` when the interval may contain a pole `π/2 + kπ` (tested with a
    /// tolerance that covers the rounding of `k·π`) or is unbounded.
    pub fn tan(self) -> Option<Interval> {
        if !self.lo.is_finite() || !self.hi.is_finite() {
            return None;
        }
        let pi = std::f64::consts::PI;
        let half = std::f64::consts::FRAC_PI_2;
        let k_lo = ((self.lo - half) / pi).floor() as i64 - 1;
        let k_hi = ((self.hi - half) / pi).ceil() as i64 + 1;
        for k in k_lo..=k_hi {
            let t = half + k as f64 * pi;
            let tol = 4e-16 * t.abs() + 1e-300;
            if self.lo - tol <= t && t <= self.hi + tol {
                return None;
            }
        }
        Some(Interval { lo: down_n(self.lo.tan(), 4), hi: up_n(self.hi.tan(), 4) })
    }

    /// `|x|` (exact).
    pub fn abs(self) -> Interval {
        if self.lo >= 0.0 {
            self
        } else if self.hi <= 0.0 {
            Interval { lo: -self.hi, hi: -self.lo }
        } else {
            Interval { lo: 0.0, hi: self.hi.max(-self.lo) }
        }
    }

    /// `min(x, y)` (exact).
    pub fn min(self, other: Interval) -> Interval {
        Interval { lo: self.lo.min(other.lo), hi: self.hi.min(other.hi) }
    }

    /// `max(x, y)` (exact).
    pub fn max(self, other: Interval) -> Interval {
        Interval { lo: self.lo.max(other.lo), hi: self.hi.max(other.hi) }
    }

    /// `xʸ`: for a point exponent that is an integer `n` (|n| ≤ 64), `xⁿ` (`1/x^|n|` for
    /// `n < 0`, `None` when `0 ∈ x`); otherwise `exp(y · ln x)`, defined for `x ⊆ (0, ∞)`
    /// (and `[0, ∞)` with `y ⊆ (0, ∞)`, where `0ʸ = 0`).
    pub fn pow(self, y: Interval) -> Option<Interval> {
        if y.lo == y.hi && y.lo.fract() == 0.0 && y.lo.abs() <= 64.0 {
            let n = y.lo as i64;
            let p = self.powi(n.unsigned_abs() as u32);
            return if n >= 0 { Some(p) } else { p.recip() };
        }
        if self.lo > 0.0 {
            return Some((y * self.ln()?).exp());
        }
        if self.lo == 0.0 && y.lo > 0.0 {
            // x^y is increasing in x ≥ 0 for y > 0; at the top, the general enclosure.
            let top =
                if self.hi > 0.0 { (y * Interval::point(self.hi).ln()?).exp().hi } else { 0.0 };
            return Some(Interval { lo: 0.0, hi: top.max(0.0) });
        }
        None
    }
}

/// The enclosure of `cos` or `sin` over `x`: endpoint values widened, plus every extremum
/// `±1` at a multiple `k·π/2` that may lie inside (`extremum(k)` says which, if any).
fn trig_enclosure(x: Interval, f: fn(f64) -> f64, extremum: fn(i64) -> Option<f64>) -> Interval {
    if !x.lo.is_finite() || !x.hi.is_finite() || x.width() >= 2.0 * std::f64::consts::TAU {
        return Interval::new(-1.0, 1.0);
    }
    let widen = |v: f64| (down(down(v)).max(-1.0), up(up(v)).min(1.0));
    let (a_lo, a_hi) = widen(f(x.lo));
    let (b_lo, b_hi) = widen(f(x.hi));
    let mut lo = a_lo.min(b_lo);
    let mut hi = a_hi.max(b_hi);
    let half_pi = std::f64::consts::FRAC_PI_2;
    let k_lo = (x.lo / half_pi).floor() as i64 - 1;
    let k_hi = (x.hi / half_pi).ceil() as i64 + 1;
    for k in k_lo..=k_hi {
        let Some(value) = extremum(k) else { continue };
        let t = k as f64 * half_pi;
        // |t − k·π/2| ≤ |k|·(error of the constant π/2 + one rounding) ≤ 4e-16·|k|·π/2.
        let tol = 4e-16 * t.abs() + 1e-300;
        if x.lo - tol <= t && t <= x.hi + tol {
            lo = lo.min(value);
            hi = hi.max(value);
        }
    }
    Interval::new(lo, hi)
}

impl Add for Interval {
    type Output = Interval;
    fn add(self, rhs: Interval) -> Interval {
        let (lo, lo_exact) = sum_is_exact(self.lo, rhs.lo);
        let (hi, hi_exact) = sum_is_exact(self.hi, rhs.hi);
        let lo = if lo.is_nan() { f64::NEG_INFINITY } else { lo };
        let hi = if hi.is_nan() { f64::INFINITY } else { hi };
        Interval {
            lo: if lo_exact { lo } else { down(lo) },
            hi: if hi_exact { hi } else { up(hi) },
        }
    }
}

impl Neg for Interval {
    type Output = Interval;
    fn neg(self) -> Interval {
        Interval { lo: -self.hi, hi: -self.lo }
    }
}

impl Sub for Interval {
    type Output = Interval;
    fn sub(self, rhs: Interval) -> Interval {
        self + (-rhs)
    }
}

impl Mul for Interval {
    type Output = Interval;
    fn mul(self, rhs: Interval) -> Interval {
        let mut lo = f64::INFINITY;
        let mut hi = f64::NEG_INFINITY;
        for a in [self.lo, self.hi] {
            for b in [rhs.lo, rhs.hi] {
                // 0 · ∞ = 0 here: the factor 0 is attained, the infinite bound is not.
                let (p, exact) =
                    if a == 0.0 || b == 0.0 { (0.0, true) } else { product_is_exact(a, b) };
                let (p_lo, p_hi) = if exact { (p, p) } else { (down(p), up(p)) };
                lo = lo.min(p_lo);
                hi = hi.max(p_hi);
            }
        }
        Interval { lo, hi }
    }
}

impl Mul<f64> for Interval {
    type Output = Interval;
    fn mul(self, rhs: f64) -> Interval {
        self * Interval::point(rhs)
    }
}

impl Add<f64> for Interval {
    type Output = Interval;
    fn add(self, rhs: f64) -> Interval {
        self + Interval::point(rhs)
    }
}

impl fmt::Display for Interval {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "[{}, {}]", self.lo, self.hi)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn iv(a: f64, b: f64) -> Interval {
        Interval::new(a.min(b), a.max(b))
    }

    #[test]
    fn exact_operations_do_not_widen() {
        let x = Interval::point(0.5) * Interval::point(3.0);
        assert_eq!(x, Interval::point(1.5));
        let y = Interval::point(0.1) + Interval::point(0.2);
        assert!(y.lo() < 0.30000000000000004 && y.hi() >= 0.30000000000000004);
        assert!(y.lo() <= 0.3 && 0.3 <= y.hi(), "the real 0.1 + 0.2 in binary is enclosed");
        assert_eq!(Interval::point(4.0).recip().unwrap(), Interval::point(0.25));
        assert!(Interval::new(-1.0, 1.0).recip().is_none());
    }

    #[test]
    fn trig_extrema_are_found() {
        let c = Interval::new(-0.1, 0.1).cos();
        assert_eq!(c.hi(), 1.0);
        assert!(c.lo() <= 0.1f64.cos() && c.lo() > 0.99);
        let s = Interval::new(1.0, 2.0).sin();
        assert_eq!(s.hi(), 1.0);
        assert!(s.lo() <= 1.0f64.sin());
        let c = Interval::new(3.0, 3.5).cos();
        assert_eq!(c.lo(), -1.0);
        assert_eq!(Interval::new(0.0, 100.0).cos(), Interval::new(-1.0, 1.0));
    }

    proptest! {
        /// Enclosure: for points inside the operands, the rounded-to-nearest result lies
        /// inside the interval result (which contains the exact result by construction).
        #[test]
        fn operations_enclose_point_results(
            a in -10.0f64..10.0, b in -10.0f64..10.0, c in -10.0f64..10.0, d in -10.0f64..10.0,
            s in 0.0f64..1.0, t in 0.0f64..1.0,
        ) {
            let x = iv(a, b);
            let y = iv(c, d);
            let px = x.lo() + s * x.width();
            let py = y.lo() + t * y.width();
            let px = px.clamp(x.lo(), x.hi());
            let py = py.clamp(y.lo(), y.hi());
            prop_assert!((x + y).contains(px + py));
            prop_assert!((x - y).contains(px - py));
            prop_assert!((x * y).contains(px * py));
            prop_assert!(x.sqr().contains(px * px));
            prop_assert!(x.powi(3).contains(px * px * px));
            prop_assert!(x.cos().contains(px.cos()));
            prop_assert!(x.sin().contains(px.sin()));
            if let Some(r) = y.recip() {
                prop_assert!(r.contains(1.0 / py));
            }
            if let Some(r) = x.sqr().sqrt() {
                prop_assert!(r.contains(px.abs()));
            }
        }
    }
}

#[cfg(test)]
mod function_tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        /// Every new function's enclosure contains the function at sampled points.
        #[test]
        fn enclosures_contain_the_sampled_values(a in -3.0f64..3.0, w in 0.0f64..2.0, t in 0.0f64..1.0, b in -2.0f64..2.0) {
            let x = Interval::new(a, a + w);
            let p = a + t * w;
            prop_assert!(x.exp().contains(p.exp()));
            prop_assert!(x.tanh().contains(p.tanh()));
            prop_assert!(x.abs().contains(p.abs()));
            let y = Interval::new(b, b + 0.5);
            prop_assert!(x.min(y).contains(p.min(b + 0.25)));
            prop_assert!(x.max(y).contains(p.max(b + 0.25)));
            if let Some(l) = x.ln() { prop_assert!(l.contains(p.ln())); }
            if let Some(tn) = x.tan() { prop_assert!(tn.contains(p.tan())); }
            if let Some(pw) = x.pow(Interval::point(3.0)) { prop_assert!(pw.contains(p.powi(3))); }
            if let Some(pw) = x.pow(Interval::new(0.5, 1.5)) { prop_assert!(pw.contains(p.powf(1.0))); }
        }
    }

    #[test]
    fn undefined_ranges_are_refused() {
        assert!(Interval::new(-1.0, 1.0).ln().is_none());
        assert!(Interval::new(1.0, 2.0).tan().is_none(), "π/2 lies in [1, 2]");
        assert!(Interval::new(-1.0, 1.0).tan().is_some());
        assert!(Interval::new(-1.0, 1.0).pow(Interval::point(-2.0)).is_none());
        assert!(Interval::new(-1.0, 1.0).pow(Interval::point(0.5)).is_none());
        assert_eq!(Interval::new(0.0, 4.0).pow(Interval::point(0.5)).unwrap().lo(), 0.0);
    }
}
