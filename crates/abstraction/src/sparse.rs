//! Explicit (CSR) abstractions: one sparse row per (cell, input), for small models and as the
//! oracle of the tensor-structured operators.
//!
//! Rows are built cell by cell as the Kronecker product of per-axis rows (never stored as a
//! Kronecker product for the large operators; here the product is the point). Works for any
//! mean map `f(x̂, û)` with diagonal Gaussian noise ([`build_sparse_from_fn`]); the factored
//! models of [`crate::model`] use [`build_sparse`].

use gmdp_core::{FiniteMdp, InputId, StateId};

use crate::error::{AbstractionError, Result};
use crate::grid::Grid;
use crate::kernel::{GriddingMode, compatible_row, exact_row, toeplitz_coefficients};
use crate::memory::{MemoryEstimate, MemoryLimit, bytes_of};
use crate::model::FactoredModel;

/// Per-axis rows of one (cell, input): `rows[a][j]` = mass of cell `j` on axis `a`.
pub(crate) struct AxisRows {
    mode: GriddingMode,
    coeffs: Vec<Vec<f64>>,
    std_devs: Vec<f64>,
}

impl AxisRows {
    pub(crate) fn new(grid: &Grid, std_devs: &[f64], mode: GriddingMode) -> Self {
        let coeffs = match mode {
            GriddingMode::Exact => Vec::new(),
            GriddingMode::Compatible { tolerance } => (0..grid.dim())
                .map(|a| {
                    toeplitz_coefficients(
                        grid.widths()[a],
                        std_devs[a],
                        grid.counts()[a],
                        tolerance,
                    )
                })
                .collect(),
        };
        Self { mode, coeffs, std_devs: std_devs.to_vec() }
    }

    /// Fills `rows[a]` for the successor mean `mean` (un-snapped).
    pub(crate) fn fill(&self, grid: &Grid, mean: &[f64], rows: &mut [Vec<f64>]) {
        for a in 0..grid.dim() {
            let row = &mut rows[a];
            row.resize(grid.counts()[a], 0.0);
            match self.mode {
                GriddingMode::Exact => exact_row(grid, a, mean[a], self.std_devs[a], row),
                GriddingMode::Compatible { .. } => {
                    compatible_row(&self.coeffs[a], grid.axis_lattice_index(a, mean[a]), row)
                }
            }
        }
    }
}

/// Upper bound on the non-zeros per axis row (for memory estimates).
fn axis_nnz_bound(grid: &Grid, std_devs: &[f64], mode: GriddingMode, min_entry: f64) -> Vec<u128> {
    (0..grid.dim())
        .map(|a| {
            let n = grid.counts()[a] as u128;
            let h = grid.widths()[a];
            let reach = match mode {
                GriddingMode::Exact if min_entry > 0.0 && min_entry < 0.5 => {
                    // A cell at distance > zσ from the mean has mass ≤ Φ(−z) ≤ ½e^{−z²/2}.
                    let z = (2.0 * (1.0 / (2.0 * min_entry)).ln()).sqrt();
                    2.0 * (z * std_devs[a] / h + 2.0) + 1.0
                }
                GriddingMode::Exact => f64::INFINITY,
                GriddingMode::Compatible { tolerance } => {
                    let c = toeplitz_coefficients(h, std_devs[a], grid.counts()[a], tolerance);
                    let last = c.iter().rposition(|v| *v > 0.0).map_or(0, |k| k + 1) as f64;
                    2.0 * last + 1.0
                }
            };
            if reach.is_finite() { n.min(reach as u128) } else { n }
        })
        .collect()
}

/// Memory of [`build_sparse`]: an upper bound on the CSR arrays.
pub fn sparse_memory_estimate(
    grid: &Grid,
    n_inputs: usize,
    std_devs: &[f64],
    mode: GriddingMode,
    min_entry: f64,
) -> MemoryEstimate {
    let rows = grid.n_cells() as u128 * n_inputs as u128;
    let nnz: u128 = axis_nnz_bound(grid, std_devs, mode, min_entry).iter().product::<u128>() * rows;
    let mut e = MemoryEstimate::new();
    e.add("CSR row pointers (u64)", bytes_of(rows + 1, 8));
    e.add("CSR entries (u32 column + f64 probability)", bytes_of(nnz, 12));
    e
}

/// The explicit abstraction of a factored model (see [`build_sparse_from_fn`]).
pub fn build_sparse(
    model: &FactoredModel,
    mode: GriddingMode,
    min_entry: f64,
    limit: MemoryLimit,
) -> Result<FiniteMdp> {
    let std_devs: Vec<f64> = model.axes().iter().map(|a| a.std_dev).collect();
    build_sparse_from_fn(
        model.grid(),
        model.n_inputs(),
        &std_devs,
        mode,
        min_entry,
        limit,
        |multi, input, out| model.mean(multi, input, out),
    )
}

/// The explicit abstraction of `x⁺ = f(x̂, û) + w`, `w ~ N(0, diag(std_devs²))`, on `grid`.
///
/// Row (cell, input) is the product of per-axis rows around `f` at the cell centre
/// ([`GriddingMode::Exact`]: cell integrals; [`GriddingMode::Compatible`]: snapped mean,
/// truncated Toeplitz). Product entries below `min_entry` are dropped (this only removes
/// mass: the lower bound stays a lower bound), and every entry of a row with `k` entries is
/// multiplied by `1 − γ(k + 2)` ([`crate::kernel::gamma`]) for the rounding of the row's sum. `mean(multi, input, out)` receives the cell's
/// multi-index and the input index.
///
/// Complexity: O(cells × inputs × row non-zeros); refuses before allocating when
/// [`sparse_memory_estimate`] exceeds `limit`.
pub fn build_sparse_from_fn(
    grid: &Grid,
    n_inputs: usize,
    std_devs: &[f64],
    mode: GriddingMode,
    min_entry: f64,
    limit: MemoryLimit,
    mut mean: impl FnMut(&[usize], usize, &mut [f64]),
) -> Result<FiniteMdp> {
    if std_devs.len() != grid.dim() || std_devs.iter().any(|s| !(*s > 0.0)) {
        return Err(crate::error::invalid(
            "std_devs",
            format!("{std_devs:?} for a {}-D grid", grid.dim()),
        ));
    }
    sparse_memory_estimate(grid, n_inputs, std_devs, mode, min_entry)
        .check("sparse abstraction", limit)?;
    let rows_builder = AxisRows::new(grid, std_devs, mode);
    let d = grid.dim();
    let mut multi = vec![0usize; d];
    let mut m = vec![0.0; d];
    let mut rows: Vec<Vec<f64>> = vec![Vec::new(); d];
    let mut nz: Vec<Vec<(usize, f64)>> = vec![Vec::new(); d];
    FiniteMdp::from_rows(grid.n_cells(), n_inputs, |s, u| {
        grid.multi_index(s, &mut multi);
        mean(&multi, u.index(), &mut m);
        rows_builder.fill(grid, &m, &mut rows);
        for a in 0..d {
            nz[a].clear();
            nz[a].extend(
                rows[a].iter().enumerate().filter(|(_, p)| **p > 0.0).map(|(j, p)| (j, *p)),
            );
        }
        let mut out = Vec::new();
        product_rows(grid, &nz, min_entry, &mut out);
        // The per-axis factors cover each axis's Gaussian error and its own sum; the row's
        // dot product sums `out.len()` terms at once: one more γ for it (docs/soundness.md).
        let row_factor = 1.0 - crate::kernel::gamma(out.len() + 2);
        for (_, p) in out.iter_mut() {
            *p *= row_factor;
        }
        out
    })
    .map_err(AbstractionError::from)
}

/// Appends the Kronecker product of the per-axis non-zeros (entries ≥ `min_entry`).
pub(crate) fn product_rows(
    grid: &Grid,
    nz: &[Vec<(usize, f64)>],
    min_entry: f64,
    out: &mut Vec<(StateId, f64)>,
) {
    let d = grid.dim();
    if nz.iter().any(|v| v.is_empty()) {
        return;
    }
    let strides = grid.strides();
    let mut pos = vec![0usize; d];
    loop {
        let mut p = 1.0;
        let mut idx = 0usize;
        for a in 0..d {
            let (j, q) = nz[a][pos[a]];
            p *= q;
            idx += j * strides[a];
        }
        if p >= min_entry && p > 0.0 {
            out.push((StateId::new(idx), p));
        }
        let mut a = d;
        loop {
            if a == 0 {
                return;
            }
            a -= 1;
            pos[a] += 1;
            if pos[a] < nz[a].len() {
                break;
            }
            pos[a] = 0;
        }
    }
}

/// `Σ_{s'} P(s'|s,u) W(s') + (1 − Σ P) w_outside` by brute force over the whole grid.
pub(crate) fn brute_force_expectation(
    model: &FactoredModel,
    mode: GriddingMode,
    w: &[f64],
    w_outside: f64,
    state: StateId,
    input: InputId,
) -> f64 {
    let grid = model.grid();
    let d = grid.dim();
    let std_devs: Vec<f64> = model.axes().iter().map(|a| a.std_dev).collect();
    let rb = AxisRows::new(grid, &std_devs, mode);
    let mut multi = vec![0usize; d];
    grid.multi_index(state, &mut multi);
    let mut m = vec![0.0; d];
    model.mean(&multi, input.index(), &mut m);
    let mut rows: Vec<Vec<f64>> = vec![Vec::new(); d];
    rb.fill(grid, &m, &mut rows);
    let nz: Vec<Vec<(usize, f64)>> = rows
        .iter()
        .map(|r| r.iter().enumerate().filter(|(_, p)| **p > 0.0).map(|(j, p)| (j, *p)).collect())
        .collect();
    let mut entries = Vec::new();
    product_rows(grid, &nz, 0.0, &mut entries);
    let mut e = 0.0;
    let mut mass = 0.0;
    for (s, p) in entries {
        e += p * w[s.index()];
        mass += p;
    }
    e + (1.0 - mass).max(0.0) * w_outside
}
