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
//! Every entry is multiplied by `1 − 2·NORMAL_MASS_REL_ERR`: one `NORMAL_MASS_REL_ERR` covers
//! the error of the Gaussian interval mass, the other the rounding of the non-negative sums of
//! the contractions (below `4 (n + 1) u ≈ 10⁻¹³` relative for the grids used here), so the
//! computed expectation of a non-negative W never exceeds the true one; zeroed entries only
//! remove mass. With the shift `W − w_outside` used by the operators this keeps lower bounds
//! lower (and upper bounds upper, up to one rounding of the final `+ w_outside`).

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

/// Factor applied to every kernel entry (rounds Gaussian masses down; see the module docs).
pub const ROUND_DOWN: f64 = 1.0 - 2.0 * NORMAL_MASS_REL_ERR;

/// Exact masses `k(j | mean)` of every cell `j` of `axis`, rounded down.
pub fn exact_row(grid: &Grid, axis: usize, mean: f64, std_dev: f64, out: &mut [f64]) {
    let n = grid.counts()[axis];
    assert_eq!(out.len(), n, "row length");
    for (j, o) in out.iter_mut().enumerate() {
        let lo = grid.axis_edge(axis, j as i64);
        let hi = grid.axis_edge(axis, j as i64 + 1);
        *o = normal_interval(mean, std_dev, lo, hi) * ROUND_DOWN;
    }
}

/// The discretised Gaussian `c(d)` for `d = 0 … n−1` (entries below `tolerance` zeroed),
/// rounded down.
pub fn toeplitz_coefficients(width: f64, std_dev: f64, n: usize, tolerance: f64) -> Vec<f64> {
    (0..n)
        .map(|d| {
            let z = width / std_dev;
            let c = std_normal_interval((d as f64 - 0.5) * z, (d as f64 + 0.5) * z);
            if c < tolerance { 0.0 } else { c * ROUND_DOWN }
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
