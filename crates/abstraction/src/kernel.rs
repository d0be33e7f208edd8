//! One-dimensional transition kernels of a grid axis, rounded so that lower bounds stay lower.
//!
//! - **exact**: the Gaussian mass of each successor cell around the un-snapped mean,
//!   `k(j | m) = Φ((e_{j+1} − m)/σ) − Φ((e_j − m)/σ)` (grid error ±h/2 in the relation);
//! - **compatible** (reference toolbox): the mean is snapped to the lattice cell `k` that
//!   contains it and spread with the discretised Gaussian
//!   `c(d) = Φ((d + ½) h/σ) − Φ((d − ½) h/σ)`, `d = |j − k|`, entries below a tolerance set to
//!   zero (grid error ±h). When the snapped mean lies outside the grid the whole row is lost,
//!   exactly as the toolbox drops such transitions.
//!
//! Every entry of an axis with `n` cells is multiplied by [`round_down_factor`]`(n)`
//! `= min(1 − 2·NORMAL_MASS_REL_ERR, 1 − NORMAL_MASS_REL_ERR − γ(n + 4))` with
//! `γ(k) = k u / (1 − k u)`, `u = 2⁻⁵³`: one `NORMAL_MASS_REL_ERR` covers the error of the
//! Gaussian interval mass, the rest the rounding of the contraction along the axis (a sum of
//! at most `n` non-negative products, computed with FMAs or not: relative error ≤ `γ(n)`) and
//! of the entry itself, with room for the final subtraction of δ. Up to about 9000 cells per
//! axis the factor is `1 − 2·10⁻¹²` (the second term only takes over beyond). So the computed
//! expectation of a non-negative W never exceeds the true one; zeroed entries only remove
//! mass. With the shift `W − w_outside` used by the operators this keeps lower bounds lower
//! (and upper bounds upper, up to one rounding of the final `+ w_outside`). The argument is
//! written out in docs/soundness.md ("rounding").

use gmdp_core::normal::{NORMAL_MASS_REL_ERR, normal_interval, std_normal_interval};

use crate::grid::Grid;

/// How the grid kernel is formed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum GriddingMode {
    /// Cell integrals around the un-snapped mean (error ±h/2).
    Exact,
    /// Snapped mean and truncated Toeplitz discretised Gaussian (error ±h), as the reference
    /// toolbox; `tolerance` is its truncation (1e-6 in its linear tutorials).
    Compatible {
        /// Entries of `c(d)` below this are set to zero.
        tolerance: f64,
    },
}

impl GriddingMode {
    /// The compatible mode with the reference tutorials' tolerance 1e-6.
    pub const COMPATIBLE_DEFAULT: GriddingMode = GriddingMode::Compatible { tolerance: 1e-6 };

    /// The half-width of the gridding error box per axis: `h/2` (exact) or `h` (compatible).
    pub fn error_half_widths(&self, grid: &Grid) -> Vec<f64> {
        match self {
            GriddingMode::Exact => grid.widths().iter().map(|h| 0.5 * h).collect(),
            GriddingMode::Compatible { .. } => grid.widths().to_vec(),
        }
    }

    /// A short name (`exact`, `compatible`).
    pub fn name(&self) -> &'static str {
        match self {
            GriddingMode::Exact => "exact",
            GriddingMode::Compatible { .. } => "compatible",
        }
    }
}

/// Factor applied to every kernel entry of an axis with at most about 9000 cells (rounds
/// Gaussian masses down; see the module docs and [`round_down_factor`]).
pub const ROUND_DOWN: f64 = 1.0 - 2.0 * NORMAL_MASS_REL_ERR;

/// `γ(k) = k u / (1 − k u)` with the unit roundoff `u = 2⁻⁵³`: the relative error bound of a
/// floating-point sum of `k` non-negative terms (Higham, Accuracy and Stability of Numerical
/// Algorithms, §3.1), 1 when `k u ≥ 1`.
pub fn gamma(k: usize) -> f64 {
    let ku = k as f64 * (f64::EPSILON / 2.0);
    if ku >= 1.0 { 1.0 } else { ku / (1.0 - ku) }
}

/// The factor every kernel entry of an axis with `n` cells is multiplied by (module docs):
/// [`ROUND_DOWN`] up to about 9000 cells, smaller beyond.
pub fn round_down_factor(n: usize) -> f64 {
    ROUND_DOWN.min(1.0 - NORMAL_MASS_REL_ERR - gamma(n + 4))
}

/// The factor every (f64, already rounded-down) kernel entry of an axis with `n` cells is
/// multiplied by before it is rounded down to f32 (docs/soundness.md §8, "Single
/// precision"): `1 − γ₃₂(n + 2) − 2⁻⁴⁰`, with `γ₃₂(k) = k u/(1 − k u)`, `u = 2⁻²⁴`. The
/// `γ₃₂(n + 2)` pays for the f32 contraction along the axis (at most `n` terms) with a
/// relative `2u` left over for the subtraction of δ; the `2⁻⁴⁰` covers the rounding of the
/// f64 product itself.
pub fn f32_round_down_factor(n: usize) -> f64 {
    1.0 - gmdp_core::real::gamma(n + 2, <f32 as gmdp_core::Real>::UNIT_ROUNDOFF) - 2f64.powi(-40)
}

/// Exact masses `k(j | mean)` of every cell `j` of `axis`, rounded down.
pub fn exact_row(grid: &Grid, axis: usize, mean: f64, std_dev: f64, out: &mut [f64]) {
    let n = grid.counts()[axis];
    assert_eq!(out.len(), n, "row length");
    let factor = round_down_factor(n);
    for (j, o) in out.iter_mut().enumerate() {
        let lo = grid.axis_edge(axis, j as i64);
        let hi = grid.axis_edge(axis, j as i64 + 1);
        *o = normal_interval(mean, std_dev, lo, hi) * factor;
    }
}

/// The discretised Gaussian `c(d)` for `d = 0 … n−1` (entries below `tolerance` zeroed),
/// rounded down.
pub fn toeplitz_coefficients(width: f64, std_dev: f64, n: usize, tolerance: f64) -> Vec<f64> {
    let factor = round_down_factor(n);
    (0..n)
        .map(|d| {
            let z = width / std_dev;
            let c = std_normal_interval((d as f64 - 0.5) * z, (d as f64 + 0.5) * z);
            if c < tolerance { 0.0 } else { c * factor }
        })
        .collect()
}

/// The compatible row for a snapped lattice index `k` (may lie outside the grid): `c(|j − k|)`
/// for every cell `j` when `0 ≤ k < n`, all zero otherwise (the toolbox drops the transition).
pub fn compatible_row(coeffs: &[f64], k: i64, out: &mut [f64]) {
    let n = out.len();
    if k < 0 || k >= n as i64 {
        out.fill(0.0);
        return;
    }
    for (j, o) in out.iter_mut().enumerate() {
        *o = coeffs[(j as i64 - k).unsigned_abs() as usize];
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use gmdp_core::AxisBox;
    use proptest::prelude::*;

    #[test]
    fn round_down_factor_is_the_constant_below_nine_thousand_cells() {
        assert_eq!(round_down_factor(200), ROUND_DOWN);
        assert_eq!(round_down_factor(9000), ROUND_DOWN);
        assert!(round_down_factor(20_000) < ROUND_DOWN);
        assert!(gamma(100) > 100.0 * f64::EPSILON / 2.0 && gamma(usize::MAX) == 1.0);
    }

    proptest! {
        /// The argument of the module docs on one contraction: kernel entries up to
        /// `NORMAL_MASS_REL_ERR` above the exact masses (the worst case of the Gaussian mass
        /// routine), scaled by the factor, summed against non-negative values in floating
        /// point (with FMAs, as the GEMM does) never exceed the exact sum of the exact masses
        /// (computed with compensated summation).
        #[test]
        fn a_contraction_never_exceeds_the_exact_sum(
            n in 1usize..12_000,
            seed in any::<u64>(),
        ) {
            use rand::{RngExt, SeedableRng};
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let factor = round_down_factor(n);
            let (mut computed, mut exact, mut comp) = (0.0f64, 0.0f64, 0.0f64);
            for _ in 0..n {
                let k: f64 = rng.random::<f64>() / n as f64;
                let x: f64 = rng.random::<f64>();
                let entry = (k * (1.0 + NORMAL_MASS_REL_ERR)) * factor;
                computed = entry.mul_add(x, computed);
                // exact += k·x, compensated (Neumaier) with the product's error term.
                let p = k * x;
                let perr = k.mul_add(x, -p);
                for term in [p, perr] {
                    let t = exact + term;
                    comp += if exact.abs() >= term.abs() { (exact - t) + term } else { (term - t) + exact };
                    exact = t;
                }
            }
            prop_assert!(computed <= exact + comp, "n = {n}: {computed} > {}", exact + comp);
        }
    }

    proptest! {
        /// Rows are sub-probabilities and equal the interval mass minus what leaves the grid.
        #[test]
        fn exact_rows_sum_to_mass_in_grid(mean in -2.0f64..5.0, sd in 0.05f64..2.0, n in 1usize..40) {
            let g = Grid::new(AxisBox::new(vec![0.0], vec![3.0]).unwrap(), vec![n]).unwrap();
            let mut row = vec![0.0; n];
            exact_row(&g, 0, mean, sd, &mut row);
            let s: f64 = row.iter().sum();
            let inside = normal_interval(mean, sd, 0.0, 3.0);
            prop_assert!(s <= inside + 1e-15);
            prop_assert!((s - inside).abs() <= 3e-12 * (1.0 + n as f64 * 1e-3));
            prop_assert!(row.iter().all(|p| *p >= 0.0));
        }
    }

    #[test]
    fn toeplitz_matches_reference_formula_and_truncates() {
        let c = toeplitz_coefficients(0.1, 0.2, 20, 1e-6);
        let z = 0.5;
        let c0 = std_normal_interval(-0.5 * z, 0.5 * z);
        assert!((c[0] - c0 * ROUND_DOWN).abs() < 1e-16 && c[0] < c0);
        assert!(c.iter().all(|v| *v == 0.0 || *v >= 1e-6));
        assert!(c[19] == 0.0 && c[5] > 0.0);
        let mut row = vec![0.0; 6];
        compatible_row(&c[..6], 2, &mut row);
        assert_eq!(row, vec![c[2], c[1], c[0], c[1], c[2], c[3]]);
        compatible_row(&c[..6], -1, &mut row);
        assert!(row.iter().all(|v| *v == 0.0));
    }
}
