//! The exact (cell-integral) operator: see the module docs of [`crate::tensor`].
//!
//! One backup runs in two stages: [`ExactOperator::contract_fixed_axes`] contracts W in
//! place along the input-independent axes, then every column block of the result goes
//! through [`ExactOperator::block_backup`] (the stacked first input-dependent axis, then
//! [`ExactOperator::fold_slabs`] with at most two input-dependent axes or
//! [`ExactOperator::fold_general`] with more).

use gmdp_core::{ArgmaxIndex, BellmanOperator, CellDelta, InputId, NarrowArgmax, Par, StateId};

use super::kernels::{BlockBuffers, Lane, contract_block, fold_max, fold_max_const};
use super::{OperatorConfig, PAR_MIN_CELLS, input_group, subtract_outside, workers};
use crate::contract::{AxisKernel, Elem, Operand, contract_axis};
use crate::error::Result;
use crate::kernel::{GriddingMode, round_down_factor};
use crate::memory::{MemoryEstimate, bytes_of};
use crate::model::FactoredModel;
use crate::shared::{ArgOut, ColumnBlock, ColumnBlocks};
use crate::sparse::brute_force_expectation;

fn exact_kernel<T: Elem>(model: &FactoredModel, axis: usize, input: usize) -> AxisKernel<T> {
    let grid = model.grid();
    let n = grid.counts()[axis];
    let ax = &model.axes()[axis];
    let n_sel = ax.parent.map_or(1, |(p, _)| grid.counts()[p]);
    let mut k = AxisKernel::zeros(n, n_sel);
    // Cell edges once; masses per (sel, i, j).
    let edges: Vec<f64> = (0..=n).map(|j| grid.axis_edge(axis, j as i64)).collect();
    let factor = round_down_factor(n);
    for sel in 0..n_sel {
        for i in 0..n {
            let mean = model.axis_mean(axis, i, sel, input);
            let row = k.row_mut(sel, i);
            for j in 0..n {
                row[j] =
                    gmdp_core::normal::normal_interval(mean, ax.std_dev, edges[j], edges[j + 1])
                        * factor;
            }
        }
    }
    T::from_f64_kernel(k.finish())
}

fn kernel_bytes(model: &FactoredModel, axis: usize, bytes: u128) -> u64 {
    let grid = model.grid();
    let n = grid.counts()[axis] as u128;
    let n_sel = model.axes()[axis].parent.map_or(1, |(p, _)| grid.counts()[p]) as u128;
    // The matrices, their transposes and their packed panels.
    bytes_of(
        (2 * n * n + crate::contract::packed_lhs_len(n as usize, n as usize) as u128) * n_sel,
        bytes,
    )
}

/// The exact (cell-integral) operator in precision `T` (f64 unless named); see the module
/// docs.
pub struct ExactOperator<T = f64> {
    model: FactoredModel,
    g: usize,
    /// Kernels of the input-independent axes g..d.
    fixed: Vec<AxisKernel<T>>,
    /// Pool of kernels of the input-dependent group and `agent[u][a]` indices into it.
    pool: Vec<AxisKernel<T>>,
    agent: Vec<Vec<usize>>,
    /// Axis 0's kernels of all inputs stacked, `[(u·n₀ + i)·n₀ + j]` (with two or more
    /// input-dependent axes; empty otherwise), and their packed panels.
    stacked: Vec<T>,
    stacked_packed: Vec<T>,
    block_width: usize,
    scratch: u64,
    /// Bytes of the kernels (the estimate's other part).
    held: u64,
}

impl ExactOperator {
    /// The memory the f64 operator needs (kernels plus per-worker scratch), from sizes
    /// alone.
    pub fn memory_estimate(
        model: &FactoredModel,
        config: &OperatorConfig,
    ) -> Result<MemoryEstimate> {
        Self::memory_estimate_in(model, config)
    }

    /// Builds the f64 operator; refuses before allocating when the estimate exceeds the
    /// limit.
    pub fn new(model: FactoredModel, config: &OperatorConfig) -> Result<Self> {
        Self::new_in(model, config)
    }
}

// The bound is a crate-private (sealed) trait: the precisions are f64 and f32.
#[allow(private_bounds)]
impl<T: Lane> ExactOperator<T> {
    /// The memory the operator of precision `T` needs (kernels plus per-worker scratch),
    /// from sizes alone.
    pub fn memory_estimate_in(
        model: &FactoredModel,
        config: &OperatorConfig,
    ) -> Result<MemoryEstimate> {
        let g = input_group(model)?;
        let grid = model.grid();
        let d = grid.dim();
        let mut e = MemoryEstimate::new();
        let mut kb = 0u64;
        for a in 0..d {
            let copies =
                if a < g && model.is_input_dependent(a) { model.n_inputs() as u64 } else { 1 };
            kb = kb.saturating_add(kernel_bytes(model, a, T::BYTES).saturating_mul(copies));
        }
        if g >= 2 {
            // Axis 0's kernels stacked over the inputs, and packed.
            let n0 = grid.counts()[0] as u128;
            let m = model.n_inputs() as u128 * n0;
            kb = kb.saturating_add(bytes_of(
                m * n0 + crate::contract::packed_lhs_len(m as usize, n0 as usize) as u128,
                T::BYTES,
            ));
        }
        e.add("per-axis kernels", kb);
        e.add("scratch per worker × workers", Self::scratch_estimate(model, g, config.block_width));
        Ok(e)
    }

    fn scratch_estimate(model: &FactoredModel, g: usize, block_width: usize) -> u64 {
        let c = model.grid().counts();
        let a_size: u128 = c[..g].iter().map(|&n| n as u128).product();
        let m_size: u128 = c[g..].iter().map(|&n| n as u128).product();
        let bw = (block_width as u128).min(m_size).max(1);
        let nmax = *c.iter().max().unwrap_or(&1) as u128;
        let contraction = nmax * crate::contract::COL_CHUNK.max(crate::contract::ROW_CHUNK) as u128;
        // Block buffer, the stacked first-axis result (n_u blocks), two contraction buffers,
        // best values, argmax (u16), δ run, the last axis' slab and the scratch of the
        // input-independent contractions (in elements of T), and the f64 δ run of f32.
        let n_u = model.n_inputs() as u128;
        let per_worker =
            (4 + n_u) * a_size * bw + 2 * bw + nmax * bw + contraction + a_size * bw / 4;
        let delta64 = if T::BYTES == 8 { 0 } else { bytes_of(bw, 8) };
        bytes_of(per_worker * workers(), T::BYTES)
            .saturating_add(delta64.saturating_mul(workers() as u64))
    }

    /// Builds the operator of precision `T`; refuses before allocating when the estimate
    /// exceeds the limit.
    pub fn new_in(model: FactoredModel, config: &OperatorConfig) -> Result<Self> {
        if config.block_width == 0 {
            return Err(crate::error::invalid("block_width", "must be at least 1"));
        }
        let estimate = Self::memory_estimate_in(&model, config)?;
        estimate.check("exact operator", config.memory_limit)?;
        let g = input_group(&model)?;
        let d = model.grid().dim();
        let fixed: Vec<AxisKernel<T>> = (g..d).map(|a| exact_kernel(&model, a, 0)).collect();
        let mut pool = Vec::new();
        let mut agent = vec![vec![0usize; g]; model.n_inputs()];
        for a in 0..g {
            if model.is_input_dependent(a) {
                for (u, row) in agent.iter_mut().enumerate() {
                    row[a] = pool.len();
                    pool.push(exact_kernel(&model, a, u));
                }
            } else {
                let idx = pool.len();
                pool.push(exact_kernel(&model, a, 0));
                for row in agent.iter_mut() {
                    row[a] = idx;
                }
            }
        }
        let scratch = Self::scratch_estimate(&model, g, config.block_width);
        let (stacked, stacked_packed) = if g >= 2 {
            let n0 = model.grid().counts()[0];
            let mut st = Vec::with_capacity(model.n_inputs() * n0 * n0);
            for row in &agent {
                st.extend_from_slice(pool[row[0]].matrix(0));
            }
            let m = model.n_inputs() * n0;
            let mut packed = vec![T::ZERO; crate::contract::packed_lhs_len(m, n0)];
            let op = Operand { ptr: st.as_ptr(), row_stride: n0, col_stride: 1 };
            // SAFETY: the operand names the m × n₀ matrix `st`.
            unsafe { crate::contract::pack_lhs(m, n0, op, &mut packed) };
            (st, packed)
        } else {
            (Vec::new(), Vec::new())
        };
        Ok(Self {
            model,
            g,
            fixed,
            pool,
            agent,
            stacked,
            stacked_packed,
            block_width: config.block_width,
            scratch,
            held: estimate.total().saturating_sub(scratch),
        })
    }

    /// The model.
    pub fn model(&self) -> &FactoredModel {
        &self.model
    }

    /// Number of leading input-dependent axes (contracted per input).
    pub fn input_dependent_axes(&self) -> usize {
        self.g
    }

    /// Floating-point operations of one backup (multiply and add counted separately).
    pub fn flops_per_backup(&self) -> f64 {
        let c = self.model.grid().counts();
        let n = self.model.grid().n_cells() as f64;
        let fixed: f64 = c[self.g..].iter().map(|&k| k as f64).sum();
        let agent: f64 = c[..self.g].iter().map(|&k| k as f64).sum();
        2.0 * n * (fixed + self.model.n_inputs() as f64 * agent)
    }

    /// Cells of the input-dependent axes `0..g` (the rows of the backup's row-major
    /// `rows × columns` view of a value array).
    pub fn row_cells(&self) -> usize {
        self.model.grid().counts()[..self.g].iter().product()
    }

    /// Cells of the input-independent axes `g..d` (the columns).
    pub fn column_cells(&self) -> usize {
        self.model.grid().counts()[self.g..].iter().product()
    }

    /// The columns per block of the input-dependent stage.
    pub fn block_width(&self) -> usize {
        self.block_width
    }

    /// The input-independent stage on a slab of whole rows: `rows` holds rows
    /// `r..r + rows.len() / column_cells()` of W (each row all of its columns, row-major),
    /// which become `W − w_outside` contracted along the axes `g..d`, in place. Every
    /// element is the same sequential sum as in [`BellmanOperator::backup`] on the whole
    /// W, whatever the slab (the contractions never mix rows).
    ///
    /// # Panics
    /// If `rows.len()` is not a multiple of [`ExactOperator::column_cells`].
    pub fn fixed_stage(&self, rows: &mut [T], w_outside: T, par: Par) {
        let grid = self.model.grid();
        let m = self.column_cells();
        assert!(m > 0 && rows.len().is_multiple_of(m), "a slab of whole rows");
        let mut shape = vec![rows.len() / m];
        shape.extend_from_slice(&grid.counts()[self.g..]);
        let par = if rows.len() < PAR_MIN_CELLS { Par::Seq } else { par };
        subtract_outside(rows, w_outside, par);
        for a in self.g..grid.dim() {
            let parent = self.model.axes()[a].parent.map(|(p, _)| p + 1 - self.g);
            contract_axis(rows, &shape, a + 1 - self.g, &self.fixed[a - self.g], parent, par);
        }
    }

    /// The input-dependent stage on a slab of whole columns: `cols` holds columns
    /// `col0..col0 + width` of every row of the output of [`ExactOperator::fixed_stage`]
    /// (row-major, `row_cells() × width`); it is replaced by `max_u (E − δ)` (before
    /// clipping), and `argmax` (same layout) by the maximising inputs. δ is read at the
    /// global cells `row · column_cells() + col0 + column`. Every element is the same
    /// sequential sum as in [`BellmanOperator::backup`] on the whole W.
    ///
    /// # Panics
    /// On sizes that do not fit (`width` 0, columns past the last, lengths).
    pub fn dependent_stage(
        &self,
        cols: &mut [T],
        col0: usize,
        width: usize,
        w_outside: T,
        delta: &dyn CellDelta,
        par: Par,
        argmax: Option<&mut [ArgmaxIndex]>,
    ) {
        let mut ctx = self.block_ctx(delta, w_outside);
        assert!(width > 0 && col0 + width <= ctx.m_size, "columns of the grid");
        assert_eq!(cols.len(), ctx.a_size * width, "a slab of whole columns");
        ctx.col0 = col0;
        let par = if cols.len() < PAR_MIN_CELLS { Par::Seq } else { par };
        let bw = self.block_width.min(width).max(1);
        let blocks = ColumnBlocks::new(cols, None, argmax.map(ArgOut::Wide), ctx.a_size, width, bw);
        blocks.for_each(par, |bufs: &mut BlockBuffers<T>, block| {
            self.block_backup(&ctx, bufs, block)
        });
    }
}

/// What every block task of one backup shares: the sizes, δ and the value of lost mass.
struct BlockCtx<'a, T> {
    /// The grid's counts.
    counts: &'a [usize],
    /// Cells of the input-dependent axes (rows of a block).
    a_size: usize,
    /// Cells of the input-independent axes (columns).
    m_size: usize,
    n_inputs: usize,
    /// δ is the same for every cell (then `const_deltas[u]` is input u's).
    const_delta: bool,
    const_deltas: Vec<T>,
    delta: &'a dyn CellDelta,
    w_outside: T,
    /// An upper bound is computed (`w_outside ≠ 0`): δ is rounded down in f32.
    upper: bool,
    /// The global index of the first column the blocks hold (0 unless the columns are one
    /// rank's slab, [`ExactOperator::dependent_stage`]): δ is read at global cells.
    col0: usize,
    /// The parent of each input-dependent axis.
    agent_parents: Vec<Option<usize>>,
}

// The bound is a crate-private (sealed) trait: the precisions are f64 and f32.
#[allow(private_bounds)]
impl<T: Lane> ExactOperator<T> {
    /// The backup into `value`, or into `w` itself when `value` is `None` (each block reads
    /// all of its cells into its own buffer before it writes any of them, and blocks own
    /// disjoint cells, so the in-place form is exact).
    fn run(
        &self,
        w: &mut [T],
        w_outside: T,
        delta: &dyn CellDelta,
        par: Par,
        value: Option<&mut [T]>,
        argmax: Option<ArgOut<'_>>,
    ) {
        let grid = self.model.grid();
        let n_cells = grid.n_cells();
        assert_eq!(w.len(), n_cells, "W length");
        let par = if n_cells < PAR_MIN_CELLS { Par::Seq } else { par };
        self.contract_fixed_axes(w, w_outside, par);
        let ctx = self.block_ctx(delta, w_outside);
        let bw = self.block_width.min(ctx.m_size).max(1);
        let blocks = ColumnBlocks::new(w, value, argmax, ctx.a_size, ctx.m_size, bw);
        blocks.for_each(par, |bufs: &mut BlockBuffers<T>, block| {
            self.block_backup(&ctx, bufs, block)
        });
    }

    /// The input-independent stage: `W − w_outside`, contracted in place along the axes
    /// `g..d` (a child after its parent, its kernel picked by the parent's source index).
    fn contract_fixed_axes(&self, w: &mut [T], w_outside: T, par: Par) {
        let grid = self.model.grid();
        subtract_outside(w, w_outside, par);
        for a in self.g..grid.dim() {
            let parent = self.model.axes()[a].parent.map(|(p, _)| p);
            contract_axis(w, grid.counts(), a, &self.fixed[a - self.g], parent, par);
        }
    }

    fn block_ctx<'a>(&'a self, delta: &'a dyn CellDelta, w_outside: T) -> BlockCtx<'a, T> {
        let counts = self.model.grid().counts();
        let g = self.g;
        let n_inputs = self.model.n_inputs();
        let upper = w_outside != T::ZERO;
        BlockCtx {
            counts,
            a_size: counts[..g].iter().product(),
            m_size: counts[g..].iter().product(),
            n_inputs,
            const_delta: delta.is_state_independent(),
            const_deltas: (0..n_inputs)
                .map(|u| T::backup_delta(delta.delta(StateId::new(0), InputId::new(u)), upper))
                .collect(),
            delta,
            w_outside,
            upper,
            col0: 0,
            agent_parents: (0..g).map(|a| self.model.axes()[a].parent.map(|(p, _)| p)).collect(),
        }
    }

    /// The input-dependent stage of one column block: its cells read, contracted along the
    /// input-dependent axes input by input, the maximum over inputs minus δ written back.
    fn block_backup(
        &self,
        ctx: &BlockCtx<'_, T>,
        bufs: &mut BlockBuffers<T>,
        block: &mut ColumnBlock<'_, T>,
    ) {
        let g = self.g;
        let wb = block.width();
        let mut shape = ctx.counts[..g].to_vec();
        shape.push(wb);
        let len = ctx.a_size * wb;
        block.read(&mut bufs.gathered);
        if g >= 3 {
            bufs.work.resize(len, T::ZERO);
        }
        if g >= 4 {
            bufs.work2.resize(len, T::ZERO);
        }
        let y_off = self.stacked_first_axis(ctx, bufs, &shape);
        if g <= 2 {
            self.fold_slabs(ctx, bufs, &shape, y_off, block);
        } else {
            self.fold_general(ctx, bufs, &shape, y_off, block);
        }
    }

    /// Axis 0 for all inputs at once (with two or more input-dependent axes): the kernels
    /// of every input stacked into one `(n_u·n₀) × n₀` matrix, so that each panel of the
    /// block is packed once, not `n_u` times (rows `(u, i₀)` of the result: input u's block
    /// at `y[y_off + u·len..]`). Returns `y_off`, the offset at which `y` starts on a 64-byte
    /// boundary (its slabs are the right operands of the last axis' GEMMs; no vector load
    /// then splits a cache line); 0 when nothing is stacked.
    fn stacked_first_axis(
        &self,
        ctx: &BlockCtx<'_, T>,
        bufs: &mut BlockBuffers<T>,
        shape: &[usize],
    ) -> usize {
        if self.g < 2 {
            return 0;
        }
        let n_inputs = ctx.n_inputs;
        let len: usize = shape.iter().product();
        let n0 = shape[0];
        let cols = len / n0;
        // At most 64 bytes (8 f64 or 16 f32 elements) to the next boundary.
        let pad = 64 / T::BYTES as usize;
        bufs.y.resize(n_inputs * len + pad, T::ZERO);
        let y_off = bufs.y.as_ptr().align_offset(64).min(pad);
        // SAFETY: the stacked matrix is (n_u·n₀) × n₀, the block n₀ × cols and y
        // (n_u·n₀) × cols, all distinct buffers.
        unsafe {
            crate::contract::gemm(
                n_inputs * n0,
                n0,
                cols,
                Operand { ptr: self.stacked.as_ptr(), row_stride: n0, col_stride: 1 },
                Some(&self.stacked_packed),
                bufs.gathered.as_ptr(),
                cols,
                bufs.y.as_mut_ptr().add(y_off),
                cols,
            )
        };
        y_off
    }

    /// The block's input-dependent axes when there are three or more: per input the axes
    /// but the last contracted out of place (alternating two buffers), the last one slab by
    /// slab, each slab folded into the block's maximum right away (so no block-sized result
    /// array is written and read back); then the maximum written back.
    fn fold_general(
        &self,
        ctx: &BlockCtx<'_, T>,
        bufs: &mut BlockBuffers<T>,
        shape: &[usize],
        y_off: usize,
        block: &mut ColumnBlock<'_, T>,
    ) {
        let g = self.g;
        let (a_size, m_size, wb) = (ctx.a_size, ctx.m_size, block.width());
        let r0 = ctx.col0 + block.first();
        let len = a_size * wb;
        let stacked = g >= 2;
        let agent_parents = &ctx.agent_parents;
        bufs.best.clear();
        bufs.best.resize(len, T::NEG_INFINITY);
        bufs.arg.clear();
        bufs.arg.resize(len, 0);
        bufs.delta.resize(wb, T::ZERO);
        for u in 0..ctx.n_inputs {
            // With the stacked first axis, input u's result of axis 0 is already in y.
            let first_axis = if stacked { 1 } else { 0 };
            // 0: the start (gathered block or y_u), 1: work, 2: work2.
            let mut cur = 0usize;
            for a in first_axis..g.saturating_sub(1) {
                let k = &self.pool[self.agent[u][a]];
                let start: &[T] = if stacked {
                    &bufs.y[y_off + u * len..y_off + (u + 1) * len]
                } else {
                    &bufs.gathered
                };
                let (src, dst, next): (&[T], &mut [T], usize) = match cur {
                    0 => (start, &mut bufs.work, 1),
                    1 => (&bufs.work, &mut bufs.work2, 2),
                    _ => (&bufs.work2, &mut bufs.work, 1),
                };
                contract_block(src, dst, shape, a, k, agent_parents[a]);
                cur = next;
            }
            let cur: &[T] = match cur {
                0 if stacked => &bufs.y[y_off + u * len..y_off + (u + 1) * len],
                0 => &bufs.gathered,
                1 => &bufs.work,
                _ => &bufs.work2,
            };
            // Rows `ia` of the result come in slabs of `n_last` rows.
            let n_last = if g == 0 { 1 } else { shape[g - 1] };
            let outer = a_size / n_last;
            let (last_k, between) = if g == 0 {
                (None, 1)
            } else {
                let between: usize =
                    agent_parents[g - 1].map_or(1, |p| shape[p + 1..g - 1].iter().product());
                (Some(&self.pool[self.agent[u][g - 1]]), between)
            };
            bufs.slab.resize(n_last * wb, T::ZERO);
            // δ does not change along the last input-dependent axis: one fill per slab.
            let reuse = g >= 1 && ctx.delta.independent_of_stride(m_size);
            for o in 0..outer {
                let slab: &[T] = match last_k {
                    None => &cur[o * wb..(o + 1) * wb],
                    Some(k) => {
                        let sel = agent_parents[g - 1].map_or(0, |p| (o / between) % shape[p]);
                        let at = o * n_last * wb;
                        k.apply(sel, &cur[at..at + n_last * wb], &mut bufs.slab, wb);
                        &bufs.slab
                    }
                };
                for i in 0..n_last {
                    let ia = o * n_last + i;
                    let row = &slab[i * wb..(i + 1) * wb];
                    let best = &mut bufs.best[ia * wb..(ia + 1) * wb];
                    let arg = &mut bufs.arg[ia * wb..(ia + 1) * wb];
                    if ctx.const_delta {
                        fold_max_const(
                            row,
                            ctx.w_outside,
                            ctx.const_deltas[u],
                            u as ArgmaxIndex,
                            best,
                            arg,
                        );
                    } else {
                        if !(reuse && i > 0) {
                            T::fill_backup_delta(
                                ctx.delta,
                                InputId::new(u),
                                StateId::new(ia * m_size + r0),
                                &mut bufs.delta,
                                &mut bufs.delta64,
                                ctx.upper,
                            );
                        }
                        fold_max(row, ctx.w_outside, &bufs.delta, u as ArgmaxIndex, best, arg);
                    }
                }
            }
        }
        for ia in 0..a_size {
            block.write_row(
                ia,
                &bufs.best[ia * wb..(ia + 1) * wb],
                &bufs.arg[ia * wb..(ia + 1) * wb],
            );
        }
    }

    /// The last input-dependent axis and the maximum over inputs for one column block when
    /// at most two axes depend on the input: slab by slab of the last axis (`n_last × wb`
    /// cells), every input's slab folded into a slab-sized maximum that stays in L1 and is
    /// written back once. The inputs are folded in the order 0, 1, … for every cell, as on
    /// the general route, so the bits are the same.
    fn fold_slabs(
        &self,
        ctx: &BlockCtx<'_, T>,
        bufs: &mut BlockBuffers<T>,
        shape: &[usize],
        y_off: usize,
        block: &mut ColumnBlock<'_, T>,
    ) {
        let g = self.g;
        debug_assert!(g <= 2 && shape.len() == g + 1);
        let (m_size, wb, r0) = (ctx.m_size, block.width(), ctx.col0 + block.first());
        let a_size: usize = shape[..g].iter().product();
        let len = a_size * wb;
        let n_inputs = ctx.n_inputs;
        let stacked = g >= 2;
        let n_last = if g == 0 { 1 } else { shape[g - 1] };
        let outer = a_size / n_last;
        let parent = if g == 0 { None } else { self.model.axes()[g - 1].parent.map(|(p, _)| p) };
        let between: usize = parent.map_or(1, |p| shape[p + 1..g - 1].iter().product());
        let slab_len = n_last * wb;
        bufs.slab.resize(slab_len, T::ZERO);
        bufs.best.clear();
        bufs.best.resize(slab_len, T::NEG_INFINITY);
        bufs.arg.clear();
        bufs.arg.resize(slab_len, 0);
        let BlockBuffers { gathered, y, slab, best, arg, delta: dbuf, delta64, .. } = bufs;
        // δ does not change along the last input-dependent axis: one fill per slab and input.
        let reuse = g >= 1 && ctx.delta.independent_of_stride(m_size);
        for o in 0..outer {
            best.fill(T::NEG_INFINITY);
            arg.fill(0);
            let sel = parent.map_or(0, |p| (o / between) % shape[p]);
            for u in 0..n_inputs {
                let cur: &[T] =
                    if stacked { &y[y_off + u * len..y_off + (u + 1) * len] } else { gathered };
                let rows: &[T] = if g == 0 {
                    &cur[o * wb..(o + 1) * wb]
                } else {
                    let k = &self.pool[self.agent[u][g - 1]];
                    k.apply(sel, &cur[o * slab_len..(o + 1) * slab_len], slab, wb);
                    slab
                };
                if ctx.const_delta {
                    // The slab's rows are contiguous in `rows`, `best` and `arg` alike.
                    let all = &rows[..slab_len];
                    fold_max_const(
                        all,
                        ctx.w_outside,
                        ctx.const_deltas[u],
                        u as ArgmaxIndex,
                        best,
                        arg,
                    );
                    continue;
                }
                for i in 0..n_last {
                    let row = &rows[i * wb..(i + 1) * wb];
                    let b = &mut best[i * wb..(i + 1) * wb];
                    let a = &mut arg[i * wb..(i + 1) * wb];
                    let ia = o * n_last + i;
                    if !(reuse && i > 0) {
                        dbuf.resize(wb, T::ZERO);
                        T::fill_backup_delta(
                            ctx.delta,
                            InputId::new(u),
                            StateId::new(ia * m_size + r0),
                            dbuf,
                            delta64,
                            ctx.upper,
                        );
                    }
                    fold_max(row, ctx.w_outside, dbuf, u as ArgmaxIndex, b, a);
                }
            }
            for i in 0..n_last {
                block.write_row(
                    o * n_last + i,
                    &best[i * wb..(i + 1) * wb],
                    &arg[i * wb..(i + 1) * wb],
                );
            }
        }
    }
}

// The bound is a crate-private (sealed) trait: the precisions are f64 and f32.
#[allow(private_bounds)]
impl<T: Lane> BellmanOperator<T> for ExactOperator<T> {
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
        self.run(w, w_outside, delta, par, Some(value), argmax.map(ArgOut::Wide));
    }

    fn backup_in_place(
        &self,
        w: &mut [T],
        w_outside: T,
        delta: &dyn CellDelta,
        par: Par,
        argmax: Option<&mut [ArgmaxIndex]>,
    ) {
        self.run(w, w_outside, delta, par, None, argmax.map(ArgOut::Wide));
    }

    fn in_place_is_free(&self) -> bool {
        true
    }

    fn backup_in_place_narrow(
        &self,
        w: &mut [T],
        w_outside: T,
        delta: &dyn CellDelta,
        par: Par,
        argmax: &mut [NarrowArgmax],
    ) {
        assert!(self.model.n_inputs() <= 256, "a byte argmax needs at most 256 inputs");
        self.run(w, w_outside, delta, par, None, Some(ArgOut::Narrow(argmax)));
    }

    fn narrow_argmax_is_free(&self) -> bool {
        self.model.n_inputs() <= 256
    }

    fn as_any(&self) -> Option<&dyn std::any::Any> {
        Some(self)
    }

    fn expectation(&self, w: &[T], w_outside: T, state: StateId, input: InputId) -> f64 {
        let w64 = T::slice_to_f64(w);
        brute_force_expectation(
            &self.model,
            GriddingMode::Exact,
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
