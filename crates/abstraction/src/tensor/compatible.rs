//! The reference toolbox's operator (snapped mean, truncated Toeplitz kernels): see the
//! module docs of [`crate::tensor`].
//!
//! With the separable gather ([`GatherPlan`]) a backup runs in place in three passes:
//! the convolution, the column part of the gather row by row, the row part and the maximum
//! column block by column block; without it, the convolution and a gather cell by cell
//! into a separate output.

use gmdp_core::{ArgmaxIndex, BellmanOperator, CellDelta, InputId, Par, StateId};
use rayon::prelude::*;

use super::kernels::{BlockBuffers, Lane, fold_max, fold_max_const, gather, gather_fold_max_const};
use super::{OperatorConfig, PAR_MIN_CELLS, input_group, subtract_outside, workers};
use crate::contract::{AxisKernel, contract_axis};
use crate::error::Result;
use crate::kernel::{GriddingMode, toeplitz_coefficients};
use crate::memory::{MemoryEstimate, bytes_of};
use crate::model::FactoredModel;
use crate::shared::{ArgOut, ColumnBlock, ColumnBlocks};
use crate::sparse::brute_force_expectation;

/// The reference toolbox's operator (snapped mean, truncated Toeplitz) in precision `T`
/// (f64 unless named); see the module docs.
pub struct CompatibleOperator<T = f64> {
    model: FactoredModel,
    tolerance: f64,
    toeplitz: Vec<AxisKernel<T>>,
    /// Per axis: snapped lattice index, `[(u_eff · n_sel + sel) · n + i]`.
    snap: Vec<Vec<i64>>,
    snap_by_input: Vec<bool>,
    /// The separable gather of the in-place path, when the axes split into a row and a
    /// column group (see [`GatherPlan`]).
    plan: Option<GatherPlan>,
    scratch: u64,
    /// Bytes of the Toeplitz matrices and snap tables (the estimate's other parts).
    held: u64,
}

const GATHER_CHUNK: usize = 4096;

/// Most columns per block of the compatible operator's row gather (on the paper grid, one
/// backup took 4.66 s with 32, 3.9 s with 64, 3.69 s with 128, 3.53 s with 256 and 3.76 s
/// with 512: longer row segments read main memory better, up to a point).
const GATHER_BLOCK: usize = 256;

/// The block width for `m_size` columns: at least 16 blocks where the columns allow (so two
/// workers stay busy on small grids), a multiple of 8 between 16 and [`GATHER_BLOCK`]. It
/// depends on the sizes only, never on the thread count (and the values do not depend on
/// it: every cell's gather and maximum are the same operations whatever the block).
fn gather_block_width(m_size: usize) -> usize {
    let w = (m_size / 16).clamp(16, GATHER_BLOCK) / 8 * 8;
    w.min(m_size).max(1)
}

/// The snapped successor's flat index split as `row_off[ia·n_u + u] · M + col_off[m]` for a
/// source cell `ia · M + m`: rows are the cells of the leading axis group that holds the
/// input-dependent axes with their parent/child chains (as for the exact operator), columns
/// those of the other axes, `M` their number. `usize::MAX` marks a snapped mean outside
/// the grid (the row is lost).
struct GatherPlan {
    a_size: usize,
    m_size: usize,
    row_off: Vec<usize>,
    col_off: Vec<usize>,
    /// With one column (every axis in the row group): `row_off` transposed to
    /// `[u · a_size + ia]` as `u32`, a lost row pointing at index `a_size` (a zero appended
    /// to the gathered copy), so that the gather runs input by input without branches.
    by_input: Option<Vec<u32>>,
    /// `col_off` as `u32` with a lost column pointing at index `M` (a zero appended to the
    /// row copy), when `M < 2³¹`: the column part then gathers without branches.
    col_idx: Option<Vec<u32>>,
}

impl CompatibleOperator {
    /// The memory the f64 operator needs (Toeplitz matrices, snap tables, per-worker
    /// scratch).
    pub fn memory_estimate(model: &FactoredModel) -> MemoryEstimate {
        Self::memory_estimate_in(model)
    }

    /// Builds the f64 operator with the toolbox's truncation `tolerance` (1e-6 in its
    /// tutorials).
    pub fn new(model: FactoredModel, tolerance: f64, config: &OperatorConfig) -> Result<Self> {
        Self::new_in(model, tolerance, config)
    }

    /// Whether the operator of `model` (either precision) backs up in place without a
    /// state-sized buffer ([`BellmanOperator::in_place_is_free`]), from the sizes alone (for
    /// memory estimates before it is built).
    pub fn in_place_for(model: &FactoredModel) -> bool {
        Self::plan_sizes(model).is_some()
    }
}

// The bound is a crate-private (sealed) trait: the precisions are f64 and f32.
#[allow(private_bounds)]
impl<T: Lane> CompatibleOperator<T> {
    /// The memory the operator of precision `T` needs (Toeplitz matrices, snap tables,
    /// per-worker scratch).
    pub fn memory_estimate_in(model: &FactoredModel) -> MemoryEstimate {
        let grid = model.grid();
        let mut e = MemoryEstimate::new();
        let mut toe = 0u64;
        let mut snap = 0u64;
        for a in 0..grid.dim() {
            let n = grid.counts()[a] as u128;
            toe = toe.saturating_add(bytes_of(
                2 * n * n + crate::contract::packed_lhs_len(n as usize, n as usize) as u128,
                T::BYTES,
            ));
            let n_sel = model.axes()[a].parent.map_or(1, |(p, _)| grid.counts()[p]) as u128;
            let nu = if model.is_input_dependent(a) { model.n_inputs() as u128 } else { 1 };
            snap = snap.saturating_add(bytes_of(n * n_sel * nu, 8));
        }
        e.add("Toeplitz matrices", toe);
        e.add("snap tables", snap);
        e.add("scratch per worker × workers", Self::scratch_estimate(model));
        e
    }

    fn scratch_estimate(model: &FactoredModel) -> u64 {
        let nmax = *model.grid().counts().iter().max().unwrap_or(&1) as u128;
        let contraction = nmax * crate::contract::COL_CHUNK.max(crate::contract::ROW_CHUNK) as u128;
        let gather = (model.n_inputs() as u128 + 1) * GATHER_CHUNK as u128;
        let mut per_worker = contraction + gather;
        let mut shared = 0u64;
        if let Some((a_size, m_size)) = Self::plan_sizes(model) {
            // Row buffer, column block (+ best, argmax, δ runs), the offset tables.
            let bw = gather_block_width(m_size) as u128;
            per_worker = per_worker.max(
                m_size as u128
                    + 2 * a_size as u128 * bw
                    + a_size as u128 * bw / 4
                    + model.n_inputs() as u128 * bw,
            );
            // usize offsets (and their u32 copies, counted at the same width).
            shared = bytes_of(a_size as u128 * model.n_inputs() as u128 + m_size as u128, 8);
        }
        // An f32 backup also converts δ from an f64 run per worker.
        let delta64 = if T::BYTES == 8 {
            0
        } else {
            bytes_of(model.n_inputs() as u128 * GATHER_CHUNK.max(GATHER_BLOCK) as u128, 8)
        };
        bytes_of(per_worker * workers(), T::BYTES)
            .saturating_add(shared)
            .saturating_add(delta64.saturating_mul(workers() as u64))
    }

    /// Builds the operator of precision `T` with the toolbox's truncation `tolerance`.
    pub fn new_in(model: FactoredModel, tolerance: f64, config: &OperatorConfig) -> Result<Self> {
        if !(tolerance >= 0.0) || !tolerance.is_finite() {
            return Err(crate::error::invalid("tolerance", format!("{tolerance} is not ≥ 0")));
        }
        let estimate = Self::memory_estimate_in(&model);
        estimate.check("compatible operator", config.memory_limit)?;
        let grid = model.grid();
        let d = grid.dim();
        let mut toeplitz = Vec::with_capacity(d);
        let mut snap = Vec::with_capacity(d);
        let mut snap_by_input = Vec::with_capacity(d);
        for a in 0..d {
            let n = grid.counts()[a];
            let ax = &model.axes()[a];
            let c = toeplitz_coefficients(grid.widths()[a], ax.std_dev, n, tolerance);
            let mut k = AxisKernel::zeros(n, 1);
            for i in 0..n {
                let row = k.row_mut(0, i);
                for j in 0..n {
                    row[j] = c[i.abs_diff(j)];
                }
            }
            toeplitz.push(T::from_f64_kernel(k.finish()));
            let n_sel = ax.parent.map_or(1, |(p, _)| grid.counts()[p]);
            let by_input = model.is_input_dependent(a);
            let nu = if by_input { model.n_inputs() } else { 1 };
            let mut table = Vec::with_capacity(nu * n_sel * n);
            for u in 0..nu {
                for sel in 0..n_sel {
                    for i in 0..n {
                        table.push(grid.axis_lattice_index(a, model.axis_mean(a, i, sel, u)));
                    }
                }
            }
            snap.push(table);
            snap_by_input.push(by_input);
        }
        let scratch = Self::scratch_estimate(&model);
        let held = estimate.total().saturating_sub(scratch);
        let mut op =
            Self { model, tolerance, toeplitz, snap, snap_by_input, plan: None, scratch, held };
        op.plan = op.gather_plan();
        Ok(op)
    }

    /// `(rows, columns)` of the separable gather, when the axes split (and the column
    /// block buffers stay small against the grid).
    fn plan_sizes(model: &FactoredModel) -> Option<(usize, usize)> {
        let g = input_group(model).ok()?;
        let c = model.grid().counts();
        let a_size: usize = c[..g].iter().product();
        let m_size: usize = c[g..].iter().product();
        let small =
            a_size.saturating_mul(gather_block_width(m_size)) <= (1 << 16).max(a_size * m_size / 8);
        small.then_some((a_size, m_size))
    }

    fn gather_plan(&self) -> Option<GatherPlan> {
        let (a_size, m_size) = Self::plan_sizes(&self.model)?;
        let grid = self.model.grid();
        let d = grid.dim();
        let g = input_group(&self.model).ok()?;
        let n_u = self.model.n_inputs();
        let mut multi = vec![0usize; d];
        // Column offsets: the column axes' snapped indices (input-independent).
        let mut col_off = Vec::with_capacity(m_size);
        for m in 0..m_size {
            grid.multi_index(StateId::new(m), &mut multi);
            col_off.push(self.group_offset(&multi, g..d, 0).unwrap_or(usize::MAX));
        }
        let mut row_off = Vec::with_capacity(a_size * n_u);
        for ia in 0..a_size {
            grid.multi_index(StateId::new(ia * m_size), &mut multi);
            for u in 0..n_u {
                row_off.push(self.group_offset(&multi, 0..g, u).map_or(usize::MAX, |f| f / m_size));
            }
        }
        let by_input = (m_size == 1 && a_size < i32::MAX as usize).then(|| {
            let mut t = vec![0u32; a_size * n_u];
            for ia in 0..a_size {
                for u in 0..n_u {
                    let ro = row_off[ia * n_u + u];
                    // In range by construction (`group_offset` checks every axis); the
                    // unchecked gather relies on it.
                    assert!(ro == usize::MAX || ro < a_size, "row offset {ro} ≥ {a_size}");
                    t[u * a_size + ia] = if ro == usize::MAX { a_size as u32 } else { ro as u32 };
                }
            }
            t
        });
        let col_idx = (m_size < i32::MAX as usize).then(|| {
            col_off
                .iter()
                .map(|&o| {
                    // In range by construction; the unchecked gather relies on it.
                    assert!(o == usize::MAX || o < m_size, "column offset {o} ≥ {m_size}");
                    if o == usize::MAX { m_size as u32 } else { o as u32 }
                })
                .collect()
        });
        Some(GatherPlan { a_size, m_size, row_off, col_off, by_input, col_idx })
    }

    /// The flat offset of the snapped successor's indices on `axes` (input `u` where the
    /// axis depends on it); `None` when one of them leaves the grid.
    fn group_offset(
        &self,
        multi: &[usize],
        axes: std::ops::Range<usize>,
        u: usize,
    ) -> Option<usize> {
        let grid = self.model.grid();
        let mut flat = 0usize;
        for a in axes {
            let n = grid.counts()[a];
            let (n_sel, sel) = match self.model.axes()[a].parent {
                Some((p, _)) => (grid.counts()[p], multi[p]),
                None => (1, 0),
            };
            let uu = if self.snap_by_input[a] { u } else { 0 };
            let k = self.snap[a][(uu * n_sel + sel) * n + multi[a]];
            if k < 0 || k >= n as i64 {
                return None;
            }
            flat += k as usize * grid.strides()[a];
        }
        Some(flat)
    }

    /// The in-place backup through the separable gather: `T (W − w_out)` in place
    /// ([`CompatibleOperator::convolve`]), then per row the column part of the gather
    /// ([`CompatibleOperator::gather_columns`]), then per column block the row part and the
    /// maximum over inputs ([`CompatibleOperator::gather_rows`]; each block reads all of its
    /// cells before it writes them).
    fn run_planned(
        &self,
        plan: &GatherPlan,
        w: &mut [T],
        w_outside: T,
        delta: &dyn CellDelta,
        par: Par,
        argmax: Option<&mut [ArgmaxIndex]>,
    ) {
        let n_cells = self.model.grid().n_cells();
        assert_eq!(w.len(), n_cells, "W length");
        let par = if n_cells < PAR_MIN_CELLS { Par::Seq } else { par };
        self.convolve(w, w_outside, par);
        Self::gather_columns(plan, w, par);
        let n_inputs = self.model.n_inputs();
        let upper = w_outside != T::ZERO;
        let ctx = RowCtx {
            plan,
            n_inputs,
            const_delta: delta.is_state_independent(),
            const_deltas: (0..n_inputs)
                .map(|u| T::backup_delta(delta.delta(StateId::new(0), InputId::new(u)), upper))
                .collect(),
            delta,
            w_outside,
            upper,
        };
        let bw = gather_block_width(plan.m_size);
        let blocks =
            ColumnBlocks::new(w, None, argmax.map(ArgOut::Wide), plan.a_size, plan.m_size, bw);
        blocks.for_each(par, |bufs: &mut BlockBuffers<T>, block| {
            Self::gather_rows(&ctx, bufs, block)
        });
    }

    /// `T (W − w_outside)` in place: `W − w_outside`, then the Toeplitz convolution along
    /// every axis.
    fn convolve(&self, w: &mut [T], w_outside: T, par: Par) {
        let grid = self.model.grid();
        subtract_outside(w, w_outside, par);
        for a in 0..grid.dim() {
            contract_axis(w, grid.counts(), a, &self.toeplitz[a], None, par);
        }
    }

    /// The column part of the gather, row by row in place (a lost column contributes 0 to
    /// the shifted expectation); nothing when every column maps to itself.
    fn gather_columns(plan: &GatherPlan, w: &mut [T], par: Par) {
        let col_task = |buf: &mut Vec<T>, row: &mut [T]| {
            buf.clear();
            buf.extend_from_slice(row);
            match &plan.col_idx {
                Some(idx) => {
                    // A lost column reads the appended zero.
                    buf.push(T::ZERO);
                    gather(buf, idx, row);
                }
                None => {
                    for (x, &o) in row.iter_mut().zip(&plan.col_off) {
                        *x = if o == usize::MAX { T::ZERO } else { buf[o] };
                    }
                }
            }
        };
        // Nothing to do when every column maps to itself (e.g. a single column).
        let identity = plan.col_off.iter().enumerate().all(|(m, &o)| o == m);
        match par {
            _ if identity => {}
            Par::Seq => {
                let mut buf = Vec::new();
                w.chunks_mut(plan.m_size).for_each(|row| col_task(&mut buf, row));
            }
            Par::Rayon => w.par_chunks_mut(plan.m_size).for_each_init(Vec::new, col_task),
        }
    }

    /// The row part of the gather and the maximum over inputs for one column block.
    fn gather_rows(
        ctx: &RowCtx<'_, T>,
        bufs: &mut BlockBuffers<T>,
        block: &mut ColumnBlock<'_, T>,
    ) {
        let wb = block.width();
        block.read(&mut bufs.gathered);
        bufs.best.resize(wb, T::ZERO);
        bufs.arg.resize(wb, 0);
        bufs.delta.resize(ctx.n_inputs * wb, T::ZERO);
        if wb == 1 && ctx.const_delta && Self::gather_single_column_const(ctx, bufs, block) {
            return;
        }
        if wb == 1 {
            Self::gather_single_column(ctx, bufs, block);
            return;
        }
        let plan = ctx.plan;
        let (m_size, n_inputs) = (plan.m_size, ctx.n_inputs);
        // A lost row contributes 0 to the shifted expectation: value w_outside − δ.
        bufs.slab.clear();
        bufs.slab.resize(wb, T::ZERO);
        for ia in 0..plan.a_size {
            let first = ia * m_size + block.first();
            if !ctx.const_delta {
                for u in 0..n_inputs {
                    let d = &mut bufs.delta[u * wb..(u + 1) * wb];
                    T::fill_backup_delta(
                        ctx.delta,
                        InputId::new(u),
                        StateId::new(first),
                        d,
                        &mut bufs.delta64,
                        ctx.upper,
                    );
                }
            }
            bufs.best.fill(T::NEG_INFINITY);
            bufs.arg.fill(0);
            for u in 0..n_inputs {
                let ro = plan.row_off[ia * n_inputs + u];
                let e = if ro == usize::MAX {
                    &bufs.slab
                } else {
                    &bufs.gathered[ro * wb..(ro + 1) * wb]
                };
                let arg = u as ArgmaxIndex;
                if ctx.const_delta {
                    fold_max_const(
                        e,
                        ctx.w_outside,
                        ctx.const_deltas[u],
                        arg,
                        &mut bufs.best,
                        &mut bufs.arg,
                    );
                } else {
                    let d = &bufs.delta[u * wb..(u + 1) * wb];
                    fold_max(e, ctx.w_outside, d, arg, &mut bufs.best, &mut bufs.arg);
                }
            }
            block.write_row(ia, &bufs.best, &bufs.arg);
        }
    }

    /// One column (every axis in the row group) and a constant δ per input: a plain
    /// gather, input by input over all cells (the same sums and the same
    /// strict-improvement rule as the other routes, so the same bits). Only when the block
    /// is the whole tensor (`M = 1`); returns whether it ran.
    fn gather_single_column_const(
        ctx: &RowCtx<'_, T>,
        bufs: &mut BlockBuffers<T>,
        block: &mut ColumnBlock<'_, T>,
    ) -> bool {
        let plan = ctx.plan;
        let a_size = plan.a_size;
        let Some((out, mut args)) = block.whole() else { return false };
        out.fill(T::NEG_INFINITY);
        if let Some(a) = args.as_deref_mut() {
            a.fill(0);
        }
        if let Some(table) = &plan.by_input {
            // A lost row reads the appended zero.
            bufs.gathered.push(T::ZERO);
            for u in 0..ctx.n_inputs {
                gather_fold_max_const(
                    &bufs.gathered,
                    &table[u * a_size..(u + 1) * a_size],
                    ctx.w_outside,
                    ctx.const_deltas[u],
                    u as ArgmaxIndex,
                    out,
                    args.as_deref_mut(),
                );
            }
            return true;
        }
        for u in 0..ctx.n_inputs {
            let d = ctx.const_deltas[u];
            let uu = u as ArgmaxIndex;
            for ia in 0..a_size {
                let ro = plan.row_off[ia * ctx.n_inputs + u];
                // A lost row contributes 0 to the shifted expectation.
                let e = if ro == usize::MAX { T::ZERO } else { bufs.gathered[ro] };
                let v = e + ctx.w_outside - d;
                if v > out[ia] {
                    out[ia] = v;
                    if let Some(a) = args.as_deref_mut() {
                        a[ia] = uu;
                    }
                }
            }
        }
        true
    }

    /// A block of one column: a plain gather, cell by cell.
    fn gather_single_column(
        ctx: &RowCtx<'_, T>,
        bufs: &mut BlockBuffers<T>,
        block: &mut ColumnBlock<'_, T>,
    ) {
        let plan = ctx.plan;
        let mut d1 = [T::ZERO];
        for ia in 0..plan.a_size {
            let first = ia * plan.m_size + block.first();
            let mut best = T::NEG_INFINITY;
            let mut arg: ArgmaxIndex = 0;
            for u in 0..ctx.n_inputs {
                let ro = plan.row_off[ia * ctx.n_inputs + u];
                // A lost row contributes 0 to the shifted expectation.
                let e = if ro == usize::MAX { T::ZERO } else { bufs.gathered[ro] };
                let d = if ctx.const_delta {
                    ctx.const_deltas[u]
                } else {
                    T::fill_backup_delta(
                        ctx.delta,
                        InputId::new(u),
                        StateId::new(first),
                        &mut d1,
                        &mut bufs.delta64,
                        ctx.upper,
                    );
                    d1[0]
                };
                let v = e + ctx.w_outside - d;
                if v > best {
                    best = v;
                    arg = u as ArgmaxIndex;
                }
            }
            block.write_row(ia, &[best], &[arg]);
        }
    }

    /// The model.
    pub fn model(&self) -> &FactoredModel {
        &self.model
    }

    /// The truncation tolerance.
    pub fn tolerance(&self) -> f64 {
        self.tolerance
    }

    /// Floating-point operations of the convolution stage of one backup.
    pub fn flops_per_backup(&self) -> f64 {
        let c = self.model.grid().counts();
        2.0 * self.model.grid().n_cells() as f64 * c.iter().map(|&k| k as f64).sum::<f64>()
    }

    /// The part of the snapped successor's flat index from the input-independent axes
    /// (`input = None`) or from the input-dependent axes at `input`; `None` when the snapped
    /// mean leaves the grid on one of those axes.
    #[inline]
    fn partial_offset(&self, multi: &[usize], input: Option<usize>) -> Option<usize> {
        let grid = self.model.grid();
        let mut flat = 0usize;
        for a in 0..grid.dim() {
            if self.snap_by_input[a] != input.is_some() {
                continue;
            }
            let n = grid.counts()[a];
            let (n_sel, sel) = match self.model.axes()[a].parent {
                Some((p, _)) => (grid.counts()[p], multi[p]),
                None => (1, 0),
            };
            let u = input.unwrap_or(0);
            let k = self.snap[a][(u * n_sel + sel) * n + multi[a]];
            if k < 0 || k >= n as i64 {
                return None;
            }
            flat += k as usize * grid.strides()[a];
        }
        Some(flat)
    }
}

// The bound is a crate-private (sealed) trait: the precisions are f64 and f32.
#[allow(private_bounds)]
impl<T: Lane> BellmanOperator<T> for CompatibleOperator<T> {
    fn n_states(&self) -> usize {
        self.model.grid().n_cells()
    }

    fn n_inputs(&self) -> usize {
        self.model.n_inputs()
    }

    fn backup(
        &self,
        w: &mut [T],
        w_outside: T,
        delta: &dyn CellDelta,
        par: Par,
        value: &mut [T],
        argmax: Option<&mut [ArgmaxIndex]>,
    ) {
        let grid = self.model.grid();
        let n_cells = grid.n_cells();
        assert_eq!(w.len(), n_cells, "W length");
        assert_eq!(value.len(), n_cells, "value length");
        if let Some(plan) = &self.plan {
            self.run_planned(plan, w, w_outside, delta, par, argmax);
            match par {
                Par::Seq => value.copy_from_slice(w),
                Par::Rayon => value
                    .par_chunks_mut(1 << 16)
                    .zip(w.par_chunks(1 << 16))
                    .for_each(|(v, x)| v.copy_from_slice(x)),
            }
            return;
        }
        self.convolve(w, w_outside, par);
        let w: &[T] = w;
        let n_inputs = self.model.n_inputs();
        let const_delta = delta.is_state_independent();
        let upper = w_outside != T::ZERO;
        let const_deltas: Vec<T> = (0..n_inputs)
            .map(|u| T::backup_delta(delta.delta(StateId::new(0), InputId::new(u)), upper))
            .collect();
        let chunk_task = |bufs: &mut (Vec<T>, Vec<f64>),
                          c: usize,
                          vals: &mut [T],
                          args: Option<&mut [ArgmaxIndex]>| {
            let first = c * GATHER_CHUNK;
            let len = vals.len();
            let (dbuf, d64) = bufs;
            dbuf.resize(n_inputs * len, T::ZERO);
            for u in 0..n_inputs {
                let d = &mut dbuf[u * len..(u + 1) * len];
                if const_delta {
                    d.fill(const_deltas[u]);
                } else {
                    T::fill_backup_delta(
                        delta,
                        InputId::new(u),
                        StateId::new(first),
                        d,
                        d64,
                        upper,
                    );
                }
            }
            let mut multi = vec![0usize; grid.dim()];
            grid.multi_index(StateId::new(first), &mut multi);
            let mut args = args;
            let mut offsets = vec![0usize; n_inputs];
            for k in 0..len {
                // The input-independent axes once per cell, the others per input.
                let base = self.partial_offset(&multi, None);
                let mut best = T::NEG_INFINITY;
                let mut arg: ArgmaxIndex = 0;
                if let Some(base) = base {
                    for (u, o) in offsets.iter_mut().enumerate() {
                        *o = self.partial_offset(&multi, Some(u)).map_or(usize::MAX, |x| x + base);
                    }
                }
                for u in 0..n_inputs {
                    let e = match base {
                        Some(_) if offsets[u] != usize::MAX => w[offsets[u]] + w_outside,
                        _ => w_outside,
                    };
                    let v = e - dbuf[u * len + k];
                    if v > best {
                        best = v;
                        arg = u as ArgmaxIndex;
                    }
                }
                vals[k] = best;
                if let Some(a) = args.as_deref_mut() {
                    a[k] = arg;
                }
                // Next multi-index (row-major, last axis fastest).
                let mut a = grid.dim();
                while a > 0 {
                    a -= 1;
                    multi[a] += 1;
                    if multi[a] < grid.counts()[a] {
                        break;
                    }
                    multi[a] = 0;
                }
            }
        };
        match (par, argmax) {
            (Par::Seq, argmax) => {
                let mut dbuf = (Vec::new(), Vec::new());
                let mut argmax = argmax;
                if let Some(a) = argmax.as_deref() {
                    assert_eq!(a.len(), n_cells, "argmax length");
                }
                for (c, vals) in value.chunks_mut(GATHER_CHUNK).enumerate() {
                    let args = argmax.as_deref_mut().map(|a| {
                        let end = (c * GATHER_CHUNK + GATHER_CHUNK).min(n_cells);
                        &mut a[c * GATHER_CHUNK..end]
                    });
                    chunk_task(&mut dbuf, c, vals, args);
                }
            }
            (Par::Rayon, Some(argmax)) => {
                assert_eq!(argmax.len(), n_cells, "argmax length");
                value
                    .par_chunks_mut(GATHER_CHUNK)
                    .zip(argmax.par_chunks_mut(GATHER_CHUNK))
                    .enumerate()
                    .for_each_init(<(Vec<T>, Vec<f64>)>::default, |dbuf, (c, (vals, args))| {
                        chunk_task(dbuf, c, vals, Some(args))
                    });
            }
            (Par::Rayon, None) => {
                value
                    .par_chunks_mut(GATHER_CHUNK)
                    .enumerate()
                    .for_each_init(<(Vec<T>, Vec<f64>)>::default, |dbuf, (c, vals)| {
                        chunk_task(dbuf, c, vals, None)
                    });
            }
        }
    }

    fn backup_in_place(
        &self,
        w: &mut [T],
        w_outside: T,
        delta: &dyn CellDelta,
        par: Par,
        argmax: Option<&mut [ArgmaxIndex]>,
    ) {
        match &self.plan {
            Some(plan) => self.run_planned(plan, w, w_outside, delta, par, argmax),
            None => {
                let mut value = vec![T::ZERO; w.len()];
                self.backup(w, w_outside, delta, par, &mut value, argmax);
                w.copy_from_slice(&value);
            }
        }
    }

    fn in_place_is_free(&self) -> bool {
        self.plan.is_some()
    }

    fn expectation(&self, w: &[T], w_outside: T, state: StateId, input: InputId) -> f64 {
        let w64 = T::slice_to_f64(w);
        brute_force_expectation(
            &self.model,
            GriddingMode::Compatible { tolerance: self.tolerance },
            &w64,
            w_outside.to_f64(),
            state,
            input,
        )
    }

    fn scratch_bytes(&self) -> u64 {
        self.scratch
    }

    fn held_bytes(&self) -> u64 {
        self.held
    }
}

/// What every row-gather task of one backup shares.
struct RowCtx<'a, T> {
    plan: &'a GatherPlan,
    n_inputs: usize,
    /// δ is the same for every cell (then `const_deltas[u]` is input u's).
    const_delta: bool,
    const_deltas: Vec<T>,
    delta: &'a dyn CellDelta,
    w_outside: T,
    /// An upper bound is computed (`w_outside ≠ 0`): δ is rounded down in f32.
    upper: bool,
}
