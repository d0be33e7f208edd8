//! The two floating-point precisions value iteration runs in, and the rounding that keeps a
//! bound a bound in each.
//!
//! [`Real`] is implemented by `f64` (the default everywhere) and `f32` (half the bytes per
//! value, twice the vector width). Conversions from the f64 quantities that enter a backup
//! are *directed*: kernel entries and δ are rounded the safe way for the bound being
//! computed ([`Real::from_f64_down`], [`Real::from_f64_up`], [`Real::backup_delta`]); for
//! `f64` every conversion is the identity, so the f64 route keeps its bits. The argument
//! that a single-precision lower bound stays below the exact one is in docs/soundness.md,
//! §8 ("Single precision").

use std::fmt::Debug;
use std::ops::{Add, Mul, Sub};

use crate::epsdelta::CellDelta;
use crate::ids::{InputId, StateId};

/// The precision of a value iteration (`--precision f64|f32`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
pub enum Precision {
    /// Double precision (the default).
    #[default]
    F64,
    /// Single precision: kernels and values in f32, every rounding accounted for.
    F32,
}

impl Precision {
    /// `f64` or `f32`.
    pub fn as_str(self) -> &'static str {
        match self {
            Precision::F64 => "f64",
            Precision::F32 => "f32",
        }
    }

    /// Bytes of one value.
    pub fn bytes(self) -> u64 {
        match self {
            Precision::F64 => 8,
            Precision::F32 => 4,
        }
    }

    /// `f64` or `f32` (exactly), else `None`.
    pub fn parse(text: &str) -> Option<Self> {
        match text {
            "f64" => Some(Precision::F64),
            "f32" => Some(Precision::F32),
            _ => None,
        }
    }
}

/// A floating-point type value iteration runs in: `f64` or `f32`.
pub trait Real:
    Copy
    + Default
    + Debug
    + PartialEq
    + PartialOrd
    + Send
    + Sync
    + 'static
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
{
    /// Which precision this is.
    const PRECISION: Precision;
    /// 0.
    const ZERO: Self;
    /// 1.
    const ONE: Self;
    /// −∞ (the start of a maximum).
    const NEG_INFINITY: Self;
    /// +∞ (the start of a minimum).
    const INFINITY: Self;
    /// The unit roundoff `u` (2⁻⁵³ or 2⁻²⁴): round to nearest errs by at most `u` relative.
    const UNIT_ROUNDOFF: f64;

    /// The value as f64 (exact).
    fn to_f64(self) -> f64;
    /// The values as f64 (exact; borrowed for f64).
    fn slice_to_f64(x: &[Self]) -> std::borrow::Cow<'_, [f64]>;
    /// The largest value of this type not above `x` (NaN stays NaN).
    fn from_f64_down(x: f64) -> Self;
    /// The smallest value of this type not below `x` (NaN stays NaN).
    fn from_f64_up(x: f64) -> Self;
    /// `self · a + b` with one rounding.
    fn mul_add(self, a: Self, b: Self) -> Self;
    /// The larger of the two, the non-NaN one when one is NaN.
    fn max(self, other: Self) -> Self;
    /// The smaller of the two, the non-NaN one when one is NaN.
    fn min(self, other: Self) -> Self;
    /// `|self|`.
    fn abs(self) -> Self;
    /// Whether this is NaN.
    fn is_nan(self) -> bool;

    /// δ as a backup of this precision subtracts it: for a lower bound (`upper = false`)
    /// rounded up; for an upper bound rounded down, and in f32 lowered further by
    /// [`F32_UPPER_SLACK`], which covers the three roundings of magnitude ≤ 1 an f32
    /// upper-bound backup makes outside its contractions (docs/soundness.md §8). In f64 it
    /// is δ itself.
    fn backup_delta(delta: f64, upper: bool) -> Self;

    /// `out[k] = backup_delta(δ(first + k, input), upper)`, through `scratch` when the
    /// type is not f64.
    fn fill_backup_delta(
        delta: &dyn CellDelta,
        input: InputId,
        first: StateId,
        out: &mut [Self],
        scratch: &mut Vec<f64>,
        upper: bool,
    );
}

/// What an f32 upper-bound backup takes off δ: 2⁻²², more than the three half-ulps
/// (`3 · 2⁻²⁵`) by which `W − 1`, `e + 1` and `− δ` can round below the exact values.
pub const F32_UPPER_SLACK: f64 = 1.0 / (1u64 << 22) as f64;

impl Real for f64 {
    const PRECISION: Precision = Precision::F64;
    const ZERO: Self = 0.0;
    const ONE: Self = 1.0;
    const NEG_INFINITY: Self = f64::NEG_INFINITY;
    const INFINITY: Self = f64::INFINITY;
    const UNIT_ROUNDOFF: f64 = f64::EPSILON / 2.0;

    #[inline]
    fn to_f64(self) -> f64 {
        self
    }
    fn slice_to_f64(x: &[Self]) -> std::borrow::Cow<'_, [f64]> {
        std::borrow::Cow::Borrowed(x)
    }
    #[inline]
    fn from_f64_down(x: f64) -> Self {
        x
    }
    #[inline]
    fn from_f64_up(x: f64) -> Self {
        x
    }
    #[inline]
    fn mul_add(self, a: Self, b: Self) -> Self {
        f64::mul_add(self, a, b)
    }
    #[inline]
    fn max(self, other: Self) -> Self {
        f64::max(self, other)
    }
    #[inline]
    fn min(self, other: Self) -> Self {
        f64::min(self, other)
    }
    #[inline]
    fn abs(self) -> Self {
        f64::abs(self)
    }
    #[inline]
    fn is_nan(self) -> bool {
        f64::is_nan(self)
    }
    #[inline]
    fn backup_delta(delta: f64, _upper: bool) -> Self {
        delta
    }
    #[inline]
    fn fill_backup_delta(
        delta: &dyn CellDelta,
        input: InputId,
        first: StateId,
        out: &mut [Self],
        _scratch: &mut Vec<f64>,
        _upper: bool,
    ) {
        delta.fill(input, first, out);
    }
}

impl Real for f32 {
    const PRECISION: Precision = Precision::F32;
    const ZERO: Self = 0.0;
    const ONE: Self = 1.0;
    const NEG_INFINITY: Self = f32::NEG_INFINITY;
    const INFINITY: Self = f32::INFINITY;
    const UNIT_ROUNDOFF: f64 = f32::EPSILON as f64 / 2.0;

    #[inline]
    fn to_f64(self) -> f64 {
        f64::from(self)
    }
    fn slice_to_f64(x: &[Self]) -> std::borrow::Cow<'_, [f64]> {
        std::borrow::Cow::Owned(x.iter().map(|&v| f64::from(v)).collect())
    }
    #[inline]
    fn from_f64_down(x: f64) -> Self {
        let y = x as f32;
        if f64::from(y) > x { y.next_down() } else { y }
    }
    #[inline]
    fn from_f64_up(x: f64) -> Self {
        let y = x as f32;
        if f64::from(y) < x { y.next_up() } else { y }
    }
    #[inline]
    fn mul_add(self, a: Self, b: Self) -> Self {
        f32::mul_add(self, a, b)
    }
    #[inline]
    fn max(self, other: Self) -> Self {
        f32::max(self, other)
    }
    #[inline]
    fn min(self, other: Self) -> Self {
        f32::min(self, other)
    }
    #[inline]
    fn abs(self) -> Self {
        f32::abs(self)
    }
    #[inline]
    fn is_nan(self) -> bool {
        f32::is_nan(self)
    }
    #[inline]
    fn backup_delta(delta: f64, upper: bool) -> Self {
        if upper { Self::from_f64_down(delta - F32_UPPER_SLACK) } else { Self::from_f64_up(delta) }
    }
    fn fill_backup_delta(
        delta: &dyn CellDelta,
        input: InputId,
        first: StateId,
        out: &mut [Self],
        scratch: &mut Vec<f64>,
        upper: bool,
    ) {
        if !upper && delta.fill_f32_up(input, first, out) {
            return;
        }
        scratch.resize(out.len(), 0.0);
        delta.fill(input, first, scratch);
        if upper {
            for (o, &d) in out.iter_mut().zip(scratch.iter()) {
                *o = Self::backup_delta(d, true);
            }
            return;
        }
        // The lower bound's δ rounded up without branches where `0 ≤ δ ≤ f32::MAX` (the
        // hot case: `from_f64_up` bit for bit there), `from_f64_up` elsewhere.
        for (o, &d) in out.iter_mut().zip(scratch.iter()) {
            *o = if (0.0..=f64::from(f32::MAX)).contains(&d) {
                up_non_negative(d)
            } else {
                Self::from_f64_up(d)
            };
        }
    }
}

/// [`Real::from_f64_up`] for f32 on `0 ≤ x ≤ f32::MAX` without branches: round to nearest,
/// then one step up (the next bit pattern of a non-negative float) when that fell below.
/// Outside that range the result is unspecified (use [`Real::from_f64_up`]).
#[inline]
pub fn up_non_negative(x: f64) -> f32 {
    let y = x as f32;
    f32::from_bits(y.to_bits() + u32::from(f64::from(y) < x))
}

/// `γ(k) = k u / (1 − k u)` of precision `P`, rounded up (the relative error bound of a sum
/// of `k` non-negative products, Higham §3.1); +∞ when `k u ≥ 1`.
pub fn gamma(k: usize, unit_roundoff: f64) -> f64 {
    let ku = k as f64 * unit_roundoff;
    if ku >= 1.0 {
        return f64::INFINITY;
    }
    // Two roundings of at most 2⁻⁵³ relative each: one step up covers both at this size.
    (ku / (1.0 - ku)).next_up().next_up()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn directed_conversions_bracket_the_value() {
        let xs = [0.1, 1.0 / 3.0, 1.0 - 1e-12, 2.5e-40, 1e-50, 0.0, 1.0, 0.75, 7e-9];
        for &x in &xs {
            let (d, u) = (f32::from_f64_down(x), f32::from_f64_up(x));
            assert!(f64::from(d) <= x && x <= f64::from(u), "{x}: {d} {u}");
            if f64::from(d) == x {
                assert_eq!(d, u, "{x} is exact");
            } else {
                assert_eq!(d.next_up(), u, "{x}: adjacent");
            }
            assert_eq!(f64::from_f64_down(x), x);
            assert!(f32::from_f64_down(-x) <= -(x as f32) || x == 0.0);
        }
        assert!(f32::from_f64_up(f64::NAN).is_nan());
    }

    #[test]
    fn the_branch_free_rounding_up_is_from_f64_up() {
        let xs = [0.0, -0.0, 1e-50, 2.5e-40, 1e-45, 0.1, 1.0 / 3.0, 0.5, 1.0, 7e-9, 3.4e38];
        for &x in &xs {
            assert_eq!(up_non_negative(x).to_bits(), f32::from_f64_up(x).to_bits(), "{x}");
        }
        let mut v = 0x9E37_79B9_7F4A_7C15u64;
        for _ in 0..10_000 {
            v ^= v << 13;
            v ^= v >> 7;
            v ^= v << 17;
            let x = (v >> 11) as f64 / (1u64 << 53) as f64;
            assert_eq!(up_non_negative(x).to_bits(), f32::from_f64_up(x).to_bits(), "{x}");
        }
    }

    #[test]
    fn backup_delta_goes_the_safe_way() {
        for &d in &[0.0, 0.0123456789, 0.5, 1.0, 1e-30] {
            assert!(f64::from(f32::backup_delta(d, false)) >= d);
            assert!(f64::from(f32::backup_delta(d, true)) <= d - F32_UPPER_SLACK);
            assert_eq!(f64::backup_delta(d, true), d);
            assert_eq!(f64::backup_delta(d, false), d);
        }
    }

    #[test]
    fn gamma_bounds_k_u() {
        let u = f32::UNIT_ROUNDOFF;
        assert!(gamma(200, u) >= 200.0 * u / (1.0 - 200.0 * u));
        assert!(gamma(200, u) < 1.3e-5);
        assert_eq!(gamma(1 << 25, u), f64::INFINITY);
        assert_eq!(Precision::parse("f32"), Some(Precision::F32));
        assert_eq!(Precision::parse("F32"), None);
    }
}
