//! Matrix-free, tensor-structured transition operators of factored models.
//!
//! Both operators implement [`BellmanOperator`] without ever storing a cells × cells or a
//! cells × inputs array: the value array `W` (given as scratch) is contracted in place, one
//! axis at a time, with per-axis kernels of size `n_i × n_i` (one matrix per parent index).
//!
//! **Exact** ([`ExactOperator`]): `E[W](x̂, û) = Σ_{j} Πᵢ kᵢ(jᵢ | mean_i(x̂, û)) W(j)` with
//! cell integrals around the un-snapped mean. The axes split into an input-independent group
//! (contracted once per backup, the simulator's `(v_S, s_S)` in the case study) and a leading
//! input-dependent group (the agent's `(v_A, s_A)`), which is contracted per input on blocks
//! of the remaining columns; `max_u (E − δ)` is taken block by block, so no array of size
//! cells × inputs ever exists. A child axis is contracted after its parent, with the kernel
//! selected by the parent's *source* index.
//! Cost per backup: `2 N (Σ_{i ≥ g} nᵢ + n_u Σ_{i < g} nᵢ)` flops for `N` cells.
//!
//! **Compatible** ([`CompatibleOperator`]): the reference toolbox's semantics. The mean is
//! snapped to its lattice cell `k(x̂, û)`; `T W` with the per-axis Toeplitz matrices is
//! computed once per backup (input-independent) and gathered at `k` for every (cell, input);
//! a snapped mean outside the grid loses the whole row. Cost: `2 N Σᵢ nᵢ` flops plus a gather.
//!
//! Mass leaving the grid is valued at `w_outside`, implemented exactly through
//! `E = K (W − w_outside) + w_outside` (rows sum to at most one). Kernel entries are rounded
//! down ([`crate::kernel`]), so with `W ∈ [0, 1]` the backup of a lower bound (w_outside = 0)
//! never exceeds the true one and that of an upper bound (w_outside = 1) never falls below it.
//!
//! **In place**: both operators implement [`BellmanOperator::backup_in_place`] without a
//! state-sized buffer (each column block reads all of its cells before it writes them; the
//! compatible gather is split into a per-row column part and a per-block row part when the
//! axes group as for the exact operator), which saves synthesis one value array: at the
//! paper's 3.3·10⁸ cells, 2.6 GB. The exact operator contracts the first input-dependent
//! axis for all inputs in one GEMM (kernels stacked) and folds the last one slab by slab
//! into the maximum (with at most two input-dependent axes the inputs are the inner loop, so
//! a slab's maximum stays in L1 and is written once).
//!
//! Determinism: every task has a fixed shape that does not depend on the number of threads;
//! [`Par::Seq`] and [`Par::Rayon`] give bitwise identical results.

use gmdp_core::{ArgmaxIndex, BellmanOperator, CellDelta, InputId, Par, StateId};
use rayon::prelude::*;

use crate::contract::{AxisKernel, Operand, contract_axis};
use crate::error::{AbstractionError, Result};
use crate::kernel::{GriddingMode, round_down_factor, toeplitz_coefficients};
use crate::memory::{MemoryEstimate, MemoryLimit, bytes_of};
use crate::model::FactoredModel;
use crate::sparse::brute_force_expectation;

/// Settings of the tensor operators.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OperatorConfig {
    /// Refuse to build when the operator's memory estimate exceeds this.
    pub memory_limit: MemoryLimit,
    /// Columns (cells of the input-independent axes) per block of the exact operator's
    /// per-input stage; 24 (the default, one register tile of the GEMM kernel) measured best here. Results do not depend on the thread count for any
    /// fixed value.
    pub block_width: usize,
}

impl OperatorConfig {
    /// A limit and the default block width 24.
    pub fn with_limit(memory_limit: MemoryLimit) -> Self {
        Self { memory_limit, block_width: 24 }
    }
}

struct SharedMut<T>(*mut T);

impl<T> Clone for SharedMut<T> {
    fn clone(&self) -> Self {
        *self
    }
}
impl<T> Copy for SharedMut<T> {}
// SAFETY: only used to write pairwise disjoint elements of exclusively borrowed buffers from
// parallel tasks (documented at each use).
unsafe impl<T> Send for SharedMut<T> {}
unsafe impl<T> Sync for SharedMut<T> {}

impl<T> SharedMut<T> {
    #[inline]
    fn get(self) -> *mut T {
        self.0
    }
}

/// The number of leading axes that form the input-dependent group (closed under parent and
/// child links); an error when that group is not a prefix of the axis order.
fn input_group(model: &FactoredModel) -> Result<usize> {
    let d = model.grid().dim();
    let mut in_group: Vec<bool> = (0..d).map(|a| model.is_input_dependent(a)).collect();
    loop {
        let mut changed = false;
        for a in 0..d {
            if let Some((p, _)) = model.axes()[a].parent
                && in_group[a] != in_group[p]
            {
                in_group[a] = true;
                in_group[p] = true;
                changed = true;
            }
        }
        if !changed {
            break;
        }
    }
    let g = in_group.iter().filter(|b| **b).count();
    if in_group.iter().enumerate().any(|(a, &b)| b != (a < g)) {
        return Err(AbstractionError::Structure {
            reason: format!(
                "the input-dependent axes and their parent/child chains {:?} must come first in the \
                 axis order for the exact operator (reorder the state or use the sparse operator)",
                (0..d).filter(|&a| in_group[a]).collect::<Vec<_>>()
            ),
        });
    }
    Ok(g)
}

fn exact_kernel(model: &FactoredModel, axis: usize, input: usize) -> AxisKernel {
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
    k.finish()
}

fn kernel_bytes(model: &FactoredModel, axis: usize) -> u64 {
    let grid = model.grid();
    let n = grid.counts()[axis] as u128;
    let n_sel = model.axes()[axis].parent.map_or(1, |(p, _)| grid.counts()[p]) as u128;
    // The matrices, their transposes and their packed panels.
    bytes_of(
        (2 * n * n + crate::contract::packed_lhs_len(n as usize, n as usize) as u128) * n_sel,
        8,
    )
}

fn workers() -> u128 {
    rayon::current_num_threads().max(1) as u128
}

/// The exact (cell-integral) operator; see the module docs.
pub struct ExactOperator {
    model: FactoredModel,
    g: usize,
    /// Kernels of the input-independent axes g..d.
    fixed: Vec<AxisKernel>,
    /// Pool of kernels of the input-dependent group and `agent[u][a]` indices into it.
    pool: Vec<AxisKernel>,
    agent: Vec<Vec<usize>>,
    /// Axis 0's kernels of all inputs stacked, `[(u·n₀ + i)·n₀ + j]` (with two or more
    /// input-dependent axes; empty otherwise), and their packed panels.
    stacked: Vec<f64>,
    stacked_packed: Vec<f64>,
    block_width: usize,
    scratch: u64,
}

impl ExactOperator {
    /// The memory the operator needs (kernels plus per-worker scratch), from sizes alone.
    pub fn memory_estimate(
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
            kb = kb.saturating_add(kernel_bytes(model, a).saturating_mul(copies));
        }
        if g >= 2 {
            // Axis 0's kernels stacked over the inputs, and packed.
            let n0 = grid.counts()[0] as u128;
            let m = model.n_inputs() as u128 * n0;
            kb = kb.saturating_add(bytes_of(
                m * n0 + crate::contract::packed_lhs_len(m as usize, n0 as usize) as u128,
                8,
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
        // input-independent contractions.
        let n_u = model.n_inputs() as u128;
        let per_worker =
            (4 + n_u) * a_size * bw + 2 * bw + nmax * bw + contraction + a_size * bw / 4;
        bytes_of(per_worker * workers(), 8)
    }

    /// Builds the operator; refuses before allocating when the estimate exceeds the limit.
    pub fn new(model: FactoredModel, config: &OperatorConfig) -> Result<Self> {
        if config.block_width == 0 {
            return Err(crate::error::invalid("block_width", "must be at least 1"));
        }
        Self::memory_estimate(&model, config)?.check("exact operator", config.memory_limit)?;
        let g = input_group(&model)?;
        let d = model.grid().dim();
        let fixed: Vec<AxisKernel> = (g..d).map(|a| exact_kernel(&model, a, 0)).collect();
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
            let mut packed = vec![0.0; crate::contract::packed_lhs_len(m, n0)];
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
}

fn subtract_outside(w: &mut [f64], w_outside: f64, par: Par) {
    if w_outside == 0.0 {
        return;
    }
    match par {
        Par::Seq => w.iter_mut().for_each(|v| *v -= w_outside),
        Par::Rayon => {
            w.par_chunks_mut(1 << 16).for_each(|c| c.iter_mut().for_each(|v| *v -= w_outside))
        }
    }
}

impl ExactOperator {
    /// The backup into `value`, or into `w` itself when `value` is `None` (each block reads
    /// all of its cells into its own buffer before it writes any of them, and blocks own
    /// disjoint cells, so the in-place form is exact).
    fn run(
        &self,
        w: &mut [f64],
        w_outside: f64,
        delta: &dyn CellDelta,
        par: Par,
        value: Option<&mut [f64]>,
        argmax: Option<&mut [ArgmaxIndex]>,
    ) {
        let grid = self.model.grid();
        let n_cells = grid.n_cells();
        assert_eq!(w.len(), n_cells, "W length");
        if let Some(v) = value.as_deref() {
            assert_eq!(v.len(), n_cells, "value length");
        }
        let counts = grid.counts();
        let d = grid.dim();
        let g = self.g;
        let par = if n_cells < PAR_MIN_CELLS { Par::Seq } else { par };
        subtract_outside(w, w_outside, par);
        for a in g..d {
            let parent = self.model.axes()[a].parent.map(|(p, _)| p);
            contract_axis(w, counts, a, &self.fixed[a - g], parent, par);
        }
        let a_size: usize = counts[..g].iter().product();
        let m_size: usize = counts[g..].iter().product();
        let bw = self.block_width.min(m_size).max(1);
        let n_blocks = m_size.div_ceil(bw);
        let n_inputs = self.model.n_inputs();
        let const_delta = delta.is_state_independent();
        let const_deltas: Vec<f64> =
            (0..n_inputs).map(|u| delta.delta(StateId::new(0), InputId::new(u))).collect();
        let w_ptr = SharedMut(w.as_mut_ptr());
        let value_ptr = match value {
            Some(v) => SharedMut(v.as_mut_ptr()),
            None => w_ptr,
        };
        let argmax_ptr = argmax.map(|a| {
            assert_eq!(a.len(), n_cells, "argmax length");
            SharedMut(a.as_mut_ptr())
        });
        let agent_parents: Vec<Option<usize>> =
            (0..g).map(|a| self.model.axes()[a].parent.map(|(p, _)| p)).collect();
        let block_task = |bufs: &mut BlockBuffers, b: usize| {
            let r0 = b * bw;
            let wb = bw.min(m_size - r0);
            let mut shape = counts[..g].to_vec();
            shape.push(wb);
            let len = a_size * wb;
            bufs.gathered.resize(len, 0.0);
            if g >= 3 {
                bufs.work.resize(len, 0.0);
            }
            if g >= 4 {
                bufs.work2.resize(len, 0.0);
            }
            for ia in 0..a_size {
                // SAFETY: block b reads (and later writes) only the cells ia·M + r0 + r,
                // r < wb; blocks partition the columns, so no other task touches them.
                let src = unsafe {
                    std::slice::from_raw_parts(w_ptr.get().add(ia * m_size + r0) as *const f64, wb)
                };
                bufs.gathered[ia * wb..(ia + 1) * wb].copy_from_slice(src);
                prefetch_row(w_ptr, (ia + PREFETCH_AHEAD) * m_size + r0, wb, n_cells);
            }
            // Axis 0 for all inputs at once: the kernels of every input stacked into one
            // (n_u·n₀) × n₀ matrix, so that each panel of the block is packed once, not n_u
            // times (rows (u, i₀) of the result: input u's block at y[u·len..]).
            let stacked = g >= 2;
            // y starts on a 64-byte boundary (its slabs are the right operands of the last
            // axis' GEMMs; no vector load then splits a cache line).
            let mut y_off = 0;
            if stacked {
                let n0 = shape[0];
                let cols = len / n0;
                bufs.y.resize(n_inputs * len + 8, 0.0);
                y_off = bufs.y.as_ptr().align_offset(64).min(8);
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
            }
            if g <= 2 {
                self.fold_slabs(
                    bufs,
                    &shape,
                    y_off,
                    r0,
                    wb,
                    (const_delta, &const_deltas, delta),
                    w_outside,
                    value_ptr,
                    argmax_ptr,
                );
                return;
            }
            bufs.best.clear();
            bufs.best.resize(len, f64::NEG_INFINITY);
            bufs.arg.clear();
            bufs.arg.resize(len, 0);
            bufs.delta.resize(wb, 0.0);
            for u in 0..n_inputs {
                // Contract the input-dependent axes but the last out of place, alternating
                // two buffers; the last one slab by slab, each slab folded into the maximum
                // right away (so no block-sized result array is written and read back).
                // With the stacked first axis, input u's result of axis 0 is already in y.
                let first_axis = if stacked { 1 } else { 0 };
                // 0: the start (gathered block or y_u), 1: work, 2: work2.
                let mut cur = 0usize;
                for a in first_axis..g.saturating_sub(1) {
                    let k = &self.pool[self.agent[u][a]];
                    let start: &[f64] = if stacked {
                        &bufs.y[y_off + u * len..y_off + (u + 1) * len]
                    } else {
                        &bufs.gathered
                    };
                    let (src, dst, next): (&[f64], &mut [f64], usize) = match cur {
                        0 => (start, &mut bufs.work, 1),
                        1 => (&bufs.work, &mut bufs.work2, 2),
                        _ => (&bufs.work2, &mut bufs.work, 1),
                    };
                    contract_block(src, dst, &shape, a, k, agent_parents[a]);
                    cur = next;
                }
                let cur: &[f64] = match cur {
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
                bufs.slab.resize(n_last * wb, 0.0);
                for o in 0..outer {
                    let slab: &[f64] = match last_k {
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
                        if const_delta {
                            fold_max_const(
                                row,
                                w_outside,
                                const_deltas[u],
                                u as ArgmaxIndex,
                                best,
                                arg,
                            );
                        } else {
                            delta.fill(
                                InputId::new(u),
                                StateId::new(ia * m_size + r0),
                                &mut bufs.delta,
                            );
                            fold_max(row, w_outside, &bufs.delta, u as ArgmaxIndex, best, arg);
                        }
                    }
                }
            }
            for ia in 0..a_size {
                let first = ia * m_size + r0;
                // SAFETY: block b writes cells ia·M + r0 + r (r < wb) only, after it read
                // all of them; blocks partition the columns, so writes of different tasks
                // never overlap, and the buffers outlive the parallel loop.
                unsafe {
                    std::slice::from_raw_parts_mut(value_ptr.get().add(first), wb)
                        .copy_from_slice(&bufs.best[ia * wb..(ia + 1) * wb]);
                    if let Some(ap) = argmax_ptr {
                        std::slice::from_raw_parts_mut(ap.get().add(first), wb)
                            .copy_from_slice(&bufs.arg[ia * wb..(ia + 1) * wb]);
                    }
                }
            }
        };
        match par {
            Par::Seq => {
                let mut bufs = BlockBuffers::default();
                for b in 0..n_blocks {
                    block_task(&mut bufs, b);
                }
            }
            Par::Rayon => {
                (0..n_blocks)
                    .into_par_iter()
                    .for_each_init(BlockBuffers::default, |bufs, b| block_task(bufs, b));
            }
        }
    }
}

impl ExactOperator {
    /// The last input-dependent axis and the maximum over inputs for one column block when
    /// at most two axes depend on the input: slab by slab of the last axis (`n_last × wb`
    /// cells), every input's slab folded into a slab-sized maximum that stays in L1 and is
    /// written to `value` once. The inputs are folded in the order 0, 1, … for every cell,
    /// as on the general route, so the bits are the same.
    #[allow(clippy::too_many_arguments)]
    fn fold_slabs(
        &self,
        bufs: &mut BlockBuffers,
        shape: &[usize],
        y_off: usize,
        r0: usize,
        wb: usize,
        (const_delta, const_deltas, delta): (bool, &[f64], &dyn CellDelta),
        w_outside: f64,
        value_ptr: SharedMut<f64>,
        argmax_ptr: Option<SharedMut<ArgmaxIndex>>,
    ) {
        let g = self.g;
        debug_assert!(g <= 2 && shape.len() == g + 1);
        let m_size: usize = self.model.grid().counts()[g..].iter().product();
        let a_size: usize = shape[..g].iter().product();
        let len = a_size * wb;
        let n_inputs = self.model.n_inputs();
        let stacked = g >= 2;
        let n_last = if g == 0 { 1 } else { shape[g - 1] };
        let outer = a_size / n_last;
        let parent = if g == 0 { None } else { self.model.axes()[g - 1].parent.map(|(p, _)| p) };
        let between: usize = parent.map_or(1, |p| shape[p + 1..g - 1].iter().product());
        let slab_len = n_last * wb;
        bufs.slab.resize(slab_len, 0.0);
        bufs.best.clear();
        bufs.best.resize(slab_len, f64::NEG_INFINITY);
        bufs.arg.clear();
        bufs.arg.resize(slab_len, 0);
        let BlockBuffers { gathered, y, slab, best, arg, delta: dbuf, .. } = bufs;
        for o in 0..outer {
            best.fill(f64::NEG_INFINITY);
            arg.fill(0);
            let sel = parent.map_or(0, |p| (o / between) % shape[p]);
            for u in 0..n_inputs {
                let cur: &[f64] =
                    if stacked { &y[y_off + u * len..y_off + (u + 1) * len] } else { gathered };
                let rows: &[f64] = if g == 0 {
                    &cur[o * wb..(o + 1) * wb]
                } else {
                    let k = &self.pool[self.agent[u][g - 1]];
                    k.apply(sel, &cur[o * slab_len..(o + 1) * slab_len], slab, wb);
                    slab
                };
                if const_delta {
                    // The slab's rows are contiguous in `rows`, `best` and `arg` alike.
                    let all = &rows[..slab_len];
                    fold_max_const(all, w_outside, const_deltas[u], u as ArgmaxIndex, best, arg);
                    continue;
                }
                for i in 0..n_last {
                    let row = &rows[i * wb..(i + 1) * wb];
                    let b = &mut best[i * wb..(i + 1) * wb];
                    let a = &mut arg[i * wb..(i + 1) * wb];
                    let ia = o * n_last + i;
                    dbuf.resize(wb, 0.0);
                    delta.fill(InputId::new(u), StateId::new(ia * m_size + r0), dbuf);
                    fold_max(row, w_outside, dbuf, u as ArgmaxIndex, b, a);
                }
            }
            for i in 0..n_last {
                let first = (o * n_last + i) * m_size + r0;
                // SAFETY: the block writes its own cells ia·M + r0 + r (r < wb) only, after
                // it read all of them; blocks partition the columns, so writes of different
                // tasks never overlap, and the buffers outlive the parallel loop.
                unsafe {
                    std::slice::from_raw_parts_mut(value_ptr.get().add(first), wb)
                        .copy_from_slice(&best[i * wb..(i + 1) * wb]);
                    if let Some(ap) = argmax_ptr {
                        std::slice::from_raw_parts_mut(ap.get().add(first), wb)
                            .copy_from_slice(&arg[i * wb..(i + 1) * wb]);
                    }
                }
            }
        }
    }
}

/// Rows ahead that the strided block gathers prefetch (the rows are `M · 8` bytes apart,
/// too far for the hardware prefetchers).
const PREFETCH_AHEAD: usize = 16;

/// Hints the cache lines of `w[first .. first + len]` (clipped to `n`) into the caches.
#[inline]
fn prefetch_row(w: SharedMut<f64>, first: usize, len: usize, n: usize) {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
        let end = (first + len).min(n);
        let mut i = first;
        while i < end {
            // SAFETY: a prefetch never faults and the address is inside the buffer.
            unsafe { _mm_prefetch::<_MM_HINT_T0>(w.get().add(i) as *const i8) };
            i += 8;
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = (w, first, len, n);
    }
}

/// `best[r], arg[r] ← (e[r] + w_outside − δ[r], u)` where that is strictly larger (the first
/// maximiser wins ties; NaN never wins). Eight cells at a time on the AVX-512 route, written
/// without branches otherwise so that it vectorises; the same expression and the same
/// ordered comparison on both, so the same bits.
#[inline]
fn fold_max(
    e: &[f64],
    w_outside: f64,
    delta: &[f64],
    u: ArgmaxIndex,
    best: &mut [f64],
    arg: &mut [ArgmaxIndex],
) {
    let n = e.len();
    let (delta, best, arg) = (&delta[..n], &mut best[..n], &mut arg[..n]);
    #[cfg(target_arch = "x86_64")]
    if crate::contract::avx512bw_available() {
        // SAFETY: AVX-512F/BW/VL detected; all four slices have length n.
        unsafe { fold_avx512(e, w_outside, Delta::PerCell(delta), u, best, arg) };
        return;
    }
    for r in 0..n {
        let v = e[r] + w_outside - delta[r];
        let better = v > best[r];
        best[r] = if better { v } else { best[r] };
        arg[r] = if better { u } else { arg[r] };
    }
}

/// [`fold_max`] with the same δ for every cell (the same expression, so the same bits).
#[inline]
fn fold_max_const(
    e: &[f64],
    w_outside: f64,
    delta: f64,
    u: ArgmaxIndex,
    best: &mut [f64],
    arg: &mut [ArgmaxIndex],
) {
    let n = e.len();
    let (best, arg) = (&mut best[..n], &mut arg[..n]);
    #[cfg(target_arch = "x86_64")]
    if crate::contract::avx512bw_available() {
        // SAFETY: AVX-512F/BW/VL detected; all three slices have length n.
        unsafe { fold_avx512(e, w_outside, Delta::Const(delta), u, best, arg) };
        return;
    }
    for r in 0..n {
        let v = e[r] + w_outside - delta;
        let better = v > best[r];
        best[r] = if better { v } else { best[r] };
        arg[r] = if better { u } else { arg[r] };
    }
}

/// The δ of a fold: one per cell or one for all.
#[derive(Clone, Copy)]
enum Delta<'a> {
    PerCell(&'a [f64]),
    Const(f64),
}

/// See [`fold_max`].
///
/// # Safety
/// AVX-512F, BW and VL must be available; `best`, `arg` and a per-cell δ at least as long as
/// `e`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512vl")]
unsafe fn fold_avx512(
    e: &[f64],
    w_outside: f64,
    delta: Delta<'_>,
    u: ArgmaxIndex,
    best: &mut [f64],
    arg: &mut [ArgmaxIndex],
) {
    use std::arch::x86_64::*;
    let n = e.len();
    let vw = _mm512_set1_pd(w_outside);
    let vu = _mm_set1_epi16(u as i16);
    let d_at = |r: usize| match delta {
        Delta::PerCell(d) => d[r],
        Delta::Const(d) => d,
    };
    let mut r = 0;
    // SAFETY (loop): r + 8 ≤ n ≤ every slice's length.
    while r + 8 <= n {
        unsafe {
            let vd = match delta {
                Delta::PerCell(d) => _mm512_loadu_pd(d.as_ptr().add(r)),
                Delta::Const(d) => _mm512_set1_pd(d),
            };
            let v = _mm512_sub_pd(_mm512_add_pd(_mm512_loadu_pd(e.as_ptr().add(r)), vw), vd);
            let b = _mm512_loadu_pd(best.as_ptr().add(r));
            let m = _mm512_cmp_pd_mask::<_CMP_GT_OQ>(v, b);
            _mm512_storeu_pd(best.as_mut_ptr().add(r), _mm512_mask_mov_pd(b, m, v));
            let p = arg.as_mut_ptr().add(r) as *mut __m128i;
            _mm_storeu_si128(p, _mm_mask_mov_epi16(_mm_loadu_si128(p), m, vu));
        }
        r += 8;
    }
    for r in r..n {
        let v = e[r] + w_outside - d_at(r);
        if v > best[r] {
            best[r] = v;
            arg[r] = u;
        }
    }
}

/// `out[i] = g[idx[i]]`; eight at a time with a vector gather on the AVX-512 route.
///
/// Every index must be below `g.len()`: the portable route checks each one; the vector route
/// relies on the table invariant, asserted where [`GatherPlan::col_idx`] is built (indices
/// at most `M`, with `g` the row copy plus the appended zero, `M + 1` long).
///
/// # Panics
/// Unless `idx.len() == out.len()`.
#[inline]
fn gather(g: &[f64], idx: &[u32], out: &mut [f64]) {
    assert_eq!(idx.len(), out.len(), "gather lengths");
    #[cfg(target_arch = "x86_64")]
    if crate::contract::avx512bw_available() {
        assert!(g.len() <= i32::MAX as usize, "gather source too long for 32-bit indices");
        // SAFETY: AVX-512F detected; lengths checked; every index < g.len() (the table
        // invariant, asserted where the table is built).
        unsafe { gather_avx512(g, idx, out) };
        return;
    }
    for (o, &i) in out.iter_mut().zip(idx) {
        *o = g[i as usize];
    }
}

/// See [`gather`].
///
/// # Safety
/// AVX-512F must be available; `idx.len() == out.len()`, every index below `g.len()`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn gather_avx512(g: &[f64], idx: &[u32], out: &mut [f64]) {
    use std::arch::x86_64::*;
    let n = idx.len();
    let mut i = 0;
    while i + 8 <= n {
        // SAFETY: i + 8 ≤ n for idx and out; the indices by the caller's contract.
        unsafe {
            let ix = _mm256_loadu_si256(idx.as_ptr().add(i) as *const __m256i);
            _mm512_storeu_pd(out.as_mut_ptr().add(i), _mm512_i32gather_pd::<8>(ix, g.as_ptr()));
        }
        i += 8;
    }
    for i in i..n {
        // SAFETY: as above.
        out[i] = unsafe { *g.get_unchecked(idx[i] as usize) };
    }
}

/// `best[i], arg[i] ← (g[idx[i]] + w_outside − δ, u)` where that is strictly larger: the
/// one-column gather of the compatible operator, input by input. The same expression and
/// rule as [`fold_max_const`] (an ordered `>`: NaN never wins), so the same bits on both
/// routes; the AVX-512 route gathers eight cells at a time and selects under a mask.
///
/// # Panics
/// Unless `g.len() > best.len() == idx.len()`; the indices must be at most `best.len()`
/// (the [`GatherPlan::by_input`] invariant, asserted where the table is built).
#[inline]
fn gather_fold_max_const(
    g: &[f64],
    idx: &[u32],
    w_outside: f64,
    delta: f64,
    u: ArgmaxIndex,
    best: &mut [f64],
    arg: Option<&mut [ArgmaxIndex]>,
) {
    let n = idx.len();
    assert!(best.len() == n && g.len() > n, "gather lengths");
    if let Some(a) = &arg {
        assert_eq!(a.len(), n, "argmax length");
    }
    #[cfg(target_arch = "x86_64")]
    if crate::contract::avx512bw_available() {
        // SAFETY: AVX-512F/BW/VL detected; lengths checked above, indices by the invariant.
        unsafe { gather_fold_avx512(g, idx, w_outside, delta, u, best, arg) };
        return;
    }
    let at = |i: usize| {
        debug_assert!((idx[i] as usize) < g.len());
        // SAFETY: idx[i] ≤ n < g.len() (the table invariant).
        unsafe { *g.get_unchecked(idx[i] as usize) }
    };
    let mut arg = arg;
    for i in 0..n {
        let v = at(i) + w_outside - delta;
        if v > best[i] {
            best[i] = v;
            if let Some(a) = arg.as_deref_mut() {
                a[i] = u;
            }
        }
    }
}

/// See [`gather_fold_max_const`].
///
/// # Safety
/// AVX-512F, BW and VL must be available; lengths and indices as there.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512vl")]
unsafe fn gather_fold_avx512(
    g: &[f64],
    idx: &[u32],
    w_outside: f64,
    delta: f64,
    u: ArgmaxIndex,
    best: &mut [f64],
    mut arg: Option<&mut [ArgmaxIndex]>,
) {
    use std::arch::x86_64::*;
    let n = idx.len();
    let vw = _mm512_set1_pd(w_outside);
    let vd = _mm512_set1_pd(delta);
    let vu = _mm_set1_epi16(u as i16);
    let mut i = 0;
    // SAFETY (whole loop): i + 8 ≤ n = the length of idx, best and arg; every gathered
    // index is < g.len() (the caller's contract), and below 2³¹ (the table is u32 with
    // values ≤ n, n < 2³¹ where it is built).
    while i + 8 <= n {
        unsafe {
            let ix = _mm256_loadu_si256(idx.as_ptr().add(i) as *const __m256i);
            let e = _mm512_i32gather_pd::<8>(ix, g.as_ptr());
            let v = _mm512_sub_pd(_mm512_add_pd(e, vw), vd);
            let b = _mm512_loadu_pd(best.as_ptr().add(i));
            let m = _mm512_cmp_pd_mask::<_CMP_GT_OQ>(v, b);
            _mm512_storeu_pd(best.as_mut_ptr().add(i), _mm512_mask_mov_pd(b, m, v));
            if let Some(a) = arg.as_deref_mut() {
                let p = a.as_mut_ptr().add(i) as *mut __m128i;
                _mm_storeu_si128(p, _mm_mask_mov_epi16(_mm_loadu_si128(p), m, vu));
            }
        }
        i += 8;
    }
    for i in i..n {
        // SAFETY: as above.
        let v = unsafe { *g.get_unchecked(idx[i] as usize) } + w_outside - delta;
        if v > best[i] {
            best[i] = v;
            if let Some(a) = arg.as_deref_mut() {
                a[i] = u;
            }
        }
    }
}

/// Below this many cells the operators run sequentially whatever `par` says: a backup is
/// then a few tens of microseconds, less than waking the pool costs. Results do not depend
/// on it (sequential and parallel runs are bitwise equal).
pub const PAR_MIN_CELLS: usize = 1 << 15;

/// Out-of-place contraction of a (small, per-task) row-major tensor along `axis`:
/// `dst[o, i, c] = Σ_j K_sel(o)[i, j] src[o, j, c]`, the matrix selected by the index of
/// `parent` in `o` (see [`contract_axis`]). Sequential; one GEMM per outer index.
fn contract_block(
    src: &[f64],
    dst: &mut [f64],
    shape: &[usize],
    axis: usize,
    kernel: &AxisKernel,
    parent: Option<usize>,
) {
    let n = shape[axis];
    let outer: usize = shape[..axis].iter().product();
    let inner: usize = shape[axis + 1..].iter().product();
    assert_eq!(src.len(), outer * n * inner, "tensor size");
    assert_eq!(dst.len(), src.len(), "tensor size");
    let between: usize = parent.map_or(1, |p| shape[p + 1..axis].iter().product());
    for o in 0..outer {
        let sel = parent.map_or(0, |p| (o / between) % shape[p]);
        let slab = o * n * inner..(o + 1) * n * inner;
        kernel.apply(sel, &src[slab.clone()], &mut dst[slab], inner);
    }
}

impl BellmanOperator for ExactOperator {
    fn n_states(&self) -> usize {
        self.model.grid().n_cells()
    }

    fn n_inputs(&self) -> usize {
        self.model.n_inputs()
    }

    fn backup(
        &self,
        w: &mut [f64],
        w_outside: f64,
        delta: &dyn CellDelta,
        par: Par,
        value: &mut [f64],
        argmax: Option<&mut [ArgmaxIndex]>,
    ) {
        self.run(w, w_outside, delta, par, Some(value), argmax);
    }

    fn backup_in_place(
        &self,
        w: &mut [f64],
        w_outside: f64,
        delta: &dyn CellDelta,
        par: Par,
        argmax: Option<&mut [ArgmaxIndex]>,
    ) {
        self.run(w, w_outside, delta, par, None, argmax);
    }

    fn in_place_is_free(&self) -> bool {
        true
    }

    fn expectation(&self, w: &[f64], w_outside: f64, state: StateId, input: InputId) -> f64 {
        brute_force_expectation(&self.model, GriddingMode::Exact, w, w_outside, state, input)
    }

    fn scratch_bytes(&self) -> u64 {
        self.scratch
    }
}

#[derive(Default)]
struct BlockBuffers {
    gathered: Vec<f64>,
    work: Vec<f64>,
    work2: Vec<f64>,
    y: Vec<f64>,
    slab: Vec<f64>,
    best: Vec<f64>,
    arg: Vec<ArgmaxIndex>,
    delta: Vec<f64>,
}

/// The reference toolbox's operator (snapped mean, truncated Toeplitz); see the module docs.
pub struct CompatibleOperator {
    model: FactoredModel,
    tolerance: f64,
    toeplitz: Vec<AxisKernel>,
    /// Per axis: snapped lattice index, `[(u_eff · n_sel + sel) · n + i]`.
    snap: Vec<Vec<i64>>,
    snap_by_input: Vec<bool>,
    /// The separable gather of the in-place path, when the axes split into a row and a
    /// column group (see [`GatherPlan`]).
    plan: Option<GatherPlan>,
    scratch: u64,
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
    /// The memory the operator needs (Toeplitz matrices, snap tables, per-worker scratch).
    pub fn memory_estimate(model: &FactoredModel) -> MemoryEstimate {
        let grid = model.grid();
        let mut e = MemoryEstimate::new();
        let mut toe = 0u64;
        let mut snap = 0u64;
        for a in 0..grid.dim() {
            let n = grid.counts()[a] as u128;
            toe = toe.saturating_add(bytes_of(
                2 * n * n + crate::contract::packed_lhs_len(n as usize, n as usize) as u128,
                8,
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
        let mut shared = 0u128;
        if let Some((a_size, m_size)) = Self::plan_sizes(model) {
            // Row buffer, column block (+ best, argmax, δ runs), the offset tables.
            let bw = gather_block_width(m_size) as u128;
            per_worker = per_worker.max(
                m_size as u128
                    + 2 * a_size as u128 * bw
                    + a_size as u128 * bw / 4
                    + model.n_inputs() as u128 * bw,
            );
            shared = a_size as u128 * model.n_inputs() as u128 + m_size as u128;
        }
        bytes_of(per_worker * workers() + shared, 8)
    }

    /// Builds the operator with the toolbox's truncation `tolerance` (1e-6 in its tutorials).
    pub fn new(model: FactoredModel, tolerance: f64, config: &OperatorConfig) -> Result<Self> {
        if !(tolerance >= 0.0) || !tolerance.is_finite() {
            return Err(crate::error::invalid("tolerance", format!("{tolerance} is not ≥ 0")));
        }
        Self::memory_estimate(&model).check("compatible operator", config.memory_limit)?;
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
            toeplitz.push(k.finish());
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
        let mut op = Self { model, tolerance, toeplitz, snap, snap_by_input, plan: None, scratch };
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

    /// The in-place backup through the separable gather: `T (W − w_out)` in place, then per
    /// row the column part of the gather (in place, one row buffer), then per column block
    /// the row part and the maximum over inputs (each block reads all of its cells before
    /// it writes them).
    fn run_planned(
        &self,
        plan: &GatherPlan,
        w: &mut [f64],
        w_outside: f64,
        delta: &dyn CellDelta,
        par: Par,
        argmax: Option<&mut [ArgmaxIndex]>,
    ) {
        let grid = self.model.grid();
        let n_cells = grid.n_cells();
        assert_eq!(w.len(), n_cells, "W length");
        let par = if n_cells < PAR_MIN_CELLS { Par::Seq } else { par };
        subtract_outside(w, w_outside, par);
        for a in 0..grid.dim() {
            contract_axis(w, grid.counts(), a, &self.toeplitz[a], None, par);
        }
        let (a_size, m_size) = (plan.a_size, plan.m_size);
        // Column part, row by row (a lost column contributes 0 to the shifted expectation).
        let col_task = |buf: &mut Vec<f64>, row: &mut [f64]| {
            buf.clear();
            buf.extend_from_slice(row);
            match &plan.col_idx {
                Some(idx) => {
                    // A lost column reads the appended zero.
                    buf.push(0.0);
                    gather(buf, idx, row);
                }
                None => {
                    for (x, &o) in row.iter_mut().zip(&plan.col_off) {
                        *x = if o == usize::MAX { 0.0 } else { buf[o] };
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
                w.chunks_mut(m_size).for_each(|row| col_task(&mut buf, row));
            }
            Par::Rayon => w.par_chunks_mut(m_size).for_each_init(Vec::new, col_task),
        }
        let n_inputs = self.model.n_inputs();
        let const_delta = delta.is_state_independent();
        let const_deltas: Vec<f64> =
            (0..n_inputs).map(|u| delta.delta(StateId::new(0), InputId::new(u))).collect();
        let bw = gather_block_width(m_size);
        let n_blocks = m_size.div_ceil(bw);
        let w_ptr = SharedMut(w.as_mut_ptr());
        let argmax_ptr = argmax.map(|a| {
            assert_eq!(a.len(), n_cells, "argmax length");
            SharedMut(a.as_mut_ptr())
        });
        let block_task = |bufs: &mut BlockBuffers, b: usize| {
            let r0 = b * bw;
            let wb = bw.min(m_size - r0);
            bufs.gathered.resize(a_size * wb, 0.0);
            bufs.best.resize(wb, 0.0);
            bufs.arg.resize(wb, 0);
            bufs.delta.resize(n_inputs * wb, 0.0);
            for ia in 0..a_size {
                // SAFETY: block b reads (and later writes) only the cells ia·M + r0 + r,
                // r < wb; blocks partition the columns, so no other task touches them.
                let src = unsafe {
                    std::slice::from_raw_parts(w_ptr.get().add(ia * m_size + r0) as *const f64, wb)
                };
                bufs.gathered[ia * wb..(ia + 1) * wb].copy_from_slice(src);
                prefetch_row(w_ptr, (ia + PREFETCH_AHEAD) * m_size + r0, wb, n_cells);
            }
            if wb == 1 && const_delta {
                // One column (every axis in the row group) and a constant δ per input: a
                // plain gather, input by input over all cells (the same sums and the same
                // strict-improvement rule as below, so the same bits).
                // SAFETY: with one column the block is the whole tensor (m_size = 1, one
                // block), read into `gathered` above; no other task runs.
                let out = unsafe { std::slice::from_raw_parts_mut(w_ptr.get(), a_size) };
                let mut args = argmax_ptr
                    .map(|ap| unsafe { std::slice::from_raw_parts_mut(ap.get(), a_size) });
                out.fill(f64::NEG_INFINITY);
                if let Some(a) = args.as_deref_mut() {
                    a.fill(0);
                }
                if let Some(table) = &plan.by_input {
                    // A lost row reads the appended zero.
                    bufs.gathered.push(0.0);
                    for u in 0..n_inputs {
                        gather_fold_max_const(
                            &bufs.gathered,
                            &table[u * a_size..(u + 1) * a_size],
                            w_outside,
                            const_deltas[u],
                            u as ArgmaxIndex,
                            out,
                            args.as_deref_mut(),
                        );
                    }
                    return;
                }
                for u in 0..n_inputs {
                    let d = const_deltas[u];
                    let uu = u as ArgmaxIndex;
                    for ia in 0..a_size {
                        let ro = plan.row_off[ia * n_inputs + u];
                        // A lost row contributes 0 to the shifted expectation.
                        let e = if ro == usize::MAX { 0.0 } else { bufs.gathered[ro] };
                        let v = e + w_outside - d;
                        if v > out[ia] {
                            out[ia] = v;
                            if let Some(a) = args.as_deref_mut() {
                                a[ia] = uu;
                            }
                        }
                    }
                }
                return;
            }
            if wb == 1 {
                // One column (every axis in the row group): a plain gather, cell by cell.
                let mut d1 = [0.0f64];
                for ia in 0..a_size {
                    let first = ia * m_size + r0;
                    let mut best = f64::NEG_INFINITY;
                    let mut arg: ArgmaxIndex = 0;
                    for u in 0..n_inputs {
                        let ro = plan.row_off[ia * n_inputs + u];
                        // A lost row contributes 0 to the shifted expectation.
                        let e = if ro == usize::MAX { 0.0 } else { bufs.gathered[ro] };
                        let d = if const_delta {
                            const_deltas[u]
                        } else {
                            delta.fill(InputId::new(u), StateId::new(first), &mut d1);
                            d1[0]
                        };
                        let v = e + w_outside - d;
                        if v > best {
                            best = v;
                            arg = u as ArgmaxIndex;
                        }
                    }
                    // SAFETY: as above; this block's cells only, all of them read already.
                    unsafe {
                        *w_ptr.get().add(first) = best;
                        if let Some(ap) = argmax_ptr {
                            *ap.get().add(first) = arg;
                        }
                    }
                }
                return;
            }
            // A lost row contributes 0 to the shifted expectation: value w_outside − δ.
            bufs.slab.clear();
            bufs.slab.resize(wb, 0.0);
            for ia in 0..a_size {
                let first = ia * m_size + r0;
                if !const_delta {
                    for u in 0..n_inputs {
                        let d = &mut bufs.delta[u * wb..(u + 1) * wb];
                        delta.fill(InputId::new(u), StateId::new(first), d);
                    }
                }
                bufs.best.fill(f64::NEG_INFINITY);
                bufs.arg.fill(0);
                for u in 0..n_inputs {
                    let ro = plan.row_off[ia * n_inputs + u];
                    let e = if ro == usize::MAX {
                        &bufs.slab
                    } else {
                        &bufs.gathered[ro * wb..(ro + 1) * wb]
                    };
                    let arg = u as ArgmaxIndex;
                    if const_delta {
                        fold_max_const(
                            e,
                            w_outside,
                            const_deltas[u],
                            arg,
                            &mut bufs.best,
                            &mut bufs.arg,
                        );
                    } else {
                        let d = &bufs.delta[u * wb..(u + 1) * wb];
                        fold_max(e, w_outside, d, arg, &mut bufs.best, &mut bufs.arg);
                    }
                }
                // SAFETY: as above; this block's cells only, all of them read already.
                unsafe {
                    std::slice::from_raw_parts_mut(w_ptr.get().add(first), wb)
                        .copy_from_slice(&bufs.best);
                    if let Some(ap) = argmax_ptr {
                        std::slice::from_raw_parts_mut(ap.get().add(first), wb)
                            .copy_from_slice(&bufs.arg);
                    }
                }
            }
        };
        match par {
            Par::Seq => {
                let mut bufs = BlockBuffers::default();
                for b in 0..n_blocks {
                    block_task(&mut bufs, b);
                }
            }
            Par::Rayon => {
                (0..n_blocks)
                    .into_par_iter()
                    .for_each_init(BlockBuffers::default, |bufs, b| block_task(bufs, b));
            }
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

impl BellmanOperator for CompatibleOperator {
    fn n_states(&self) -> usize {
        self.model.grid().n_cells()
    }

    fn n_inputs(&self) -> usize {
        self.model.n_inputs()
    }

    fn backup(
        &self,
        w: &mut [f64],
        w_outside: f64,
        delta: &dyn CellDelta,
        par: Par,
        value: &mut [f64],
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
        subtract_outside(w, w_outside, par);
        for a in 0..grid.dim() {
            contract_axis(w, grid.counts(), a, &self.toeplitz[a], None, par);
        }
        let w: &[f64] = w;
        let n_inputs = self.model.n_inputs();
        let const_delta = delta.is_state_independent();
        let const_deltas: Vec<f64> =
            (0..n_inputs).map(|u| delta.delta(StateId::new(0), InputId::new(u))).collect();
        let chunk_task = |dbuf: &mut Vec<f64>,
                          c: usize,
                          vals: &mut [f64],
                          args: Option<&mut [ArgmaxIndex]>| {
            let first = c * GATHER_CHUNK;
            let len = vals.len();
            dbuf.resize(n_inputs * len, 0.0);
            for u in 0..n_inputs {
                let d = &mut dbuf[u * len..(u + 1) * len];
                if const_delta {
                    d.fill(const_deltas[u]);
                } else {
                    delta.fill(InputId::new(u), StateId::new(first), d);
                }
            }
            let mut multi = vec![0usize; grid.dim()];
            grid.multi_index(StateId::new(first), &mut multi);
            let mut args = args;
            let mut offsets = vec![0usize; n_inputs];
            for k in 0..len {
                // The input-independent axes once per cell, the others per input.
                let base = self.partial_offset(&multi, None);
                let mut best = f64::NEG_INFINITY;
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
                let mut dbuf = Vec::new();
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
                    .for_each_init(Vec::new, |dbuf, (c, (vals, args))| {
                        chunk_task(dbuf, c, vals, Some(args))
                    });
            }
            (Par::Rayon, None) => {
                value
                    .par_chunks_mut(GATHER_CHUNK)
                    .enumerate()
                    .for_each_init(Vec::new, |dbuf, (c, vals)| chunk_task(dbuf, c, vals, None));
            }
        }
    }

    fn backup_in_place(
        &self,
        w: &mut [f64],
        w_outside: f64,
        delta: &dyn CellDelta,
        par: Par,
        argmax: Option<&mut [ArgmaxIndex]>,
    ) {
        match &self.plan {
            Some(plan) => self.run_planned(plan, w, w_outside, delta, par, argmax),
            None => {
                let mut value = vec![0.0; w.len()];
                self.backup(w, w_outside, delta, par, &mut value, argmax);
                w.copy_from_slice(&value);
            }
        }
    }

    fn in_place_is_free(&self) -> bool {
        self.plan.is_some()
    }

    fn expectation(&self, w: &[f64], w_outside: f64, state: StateId, input: InputId) -> f64 {
        brute_force_expectation(
            &self.model,
            GriddingMode::Compatible { tolerance: self.tolerance },
            w,
            w_outside,
            state,
            input,
        )
    }

    fn scratch_bytes(&self) -> u64 {
        self.scratch
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::grid::{Grid, InputGrid};
    use crate::model::AxisDynamics;
    use crate::sparse::build_sparse;
    use gmdp_core::{AxisBox, FiniteMdp, TableCellDelta};
    use proptest::prelude::*;

    /// A random factored model whose input-dependent group is a prefix `0..g`.
    pub(crate) fn arb_model() -> impl Strategy<Value = FactoredModel> {
        (2usize..=3, 0usize..=3, 1usize..=3)
            .prop_flat_map(|(d, g, n_u)| {
                let g = g.min(d);
                (
                    proptest::collection::vec(2usize..=6, d),
                    proptest::collection::vec((-1.0f64..1.0, 0.5f64..3.0), d),
                    proptest::collection::vec(
                        (
                            -1.2f64..1.2,
                            0.0f64..1.0,
                            -1.0f64..1.0,
                            -0.5f64..0.5,
                            0.03f64..0.6,
                            -1.0f64..1.0,
                        ),
                        d,
                    ),
                    proptest::collection::vec(-1.0f64..1.0, n_u),
                    Just(g),
                )
            })
            .prop_map(|(counts, boxes, axes, inputs, g)| {
                let d = counts.len();
                let lower: Vec<f64> = boxes.iter().map(|b| b.0).collect();
                let upper: Vec<f64> = boxes.iter().map(|b| b.0 + b.1).collect();
                let grid = Grid::new(AxisBox::new(lower, upper).unwrap(), counts).unwrap();
                let inputs =
                    InputGrid::from_points(1, inputs.into_iter().map(|u| vec![u]).collect())
                        .unwrap();
                let axes = (0..d)
                    .map(|i| {
                        let (a, pick, ap, c, sd_frac, b) = axes[i];
                        // Parents stay within the group of the axis.
                        let group: Vec<usize> = (0..i).filter(|&p| (p < g) == (i < g)).collect();
                        let parent = if group.is_empty() || pick < 0.3 {
                            None
                        } else {
                            Some((group[(pick * group.len() as f64) as usize % group.len()], ap))
                        };
                        AxisDynamics {
                            self_coeff: a,
                            parent,
                            input_coeffs: vec![if i < g { b } else { 0.0 }],
                            offset: c,
                            std_dev: sd_frac * grid.domain().width(i),
                        }
                    })
                    .collect();
                FactoredModel::new(grid, inputs, axes).unwrap()
            })
    }

    fn pseudo(i: usize, salt: u64) -> f64 {
        let mut x = (i as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ salt;
        x ^= x >> 31;
        x = x.wrapping_mul(0xBF58_476D_1CE4_E5B9);
        x ^= x >> 29;
        (x % 10_000) as f64 / 10_000.0
    }

    fn compare(op: &dyn BellmanOperator, oracle: &FiniteMdp, salt: u64) {
        let n = op.n_states();
        // A constant δ takes the operators' constant-δ paths.
        let w: Vec<f64> = (0..n).map(|i| pseudo(i, salt ^ 11)).collect();
        let c = gmdp_core::ConstCellDelta(0.03);
        for w_out in [0.0, 1.0] {
            let (mut v1, mut v2, mut v3) = (vec![0.0; n], vec![0.0; n], w.clone());
            let (mut a2, mut a3) = (vec![0u16; n], vec![0u16; n]);
            oracle.backup(&mut w.clone(), w_out, &c, Par::Seq, &mut v1, None);
            op.backup(&mut w.clone(), w_out, &c, Par::Seq, &mut v2, Some(&mut a2));
            op.backup_in_place(&mut v3, w_out, &c, Par::Rayon, Some(&mut a3));
            assert_eq!(v2, v3, "in place (parallel) equals backup bitwise");
            assert_eq!(a2, a3);
            for s in 0..n {
                assert!(
                    (v1[s] - v2[s]).abs() <= 1e-12,
                    "const δ, cell {s}: {} vs {}",
                    v1[s],
                    v2[s]
                );
            }
        }
        let w: Vec<f64> = (0..n).map(|i| pseudo(i, salt)).collect();
        let per_state: Vec<f64> = (0..n).map(|i| 0.05 * pseudo(i, salt ^ 7)).collect();
        let per_input: Vec<f64> = (0..op.n_inputs()).map(|u| 0.02 * u as f64).collect();
        let delta = TableCellDelta::new(per_state, per_input).unwrap();
        for w_out in [0.0, 1.0] {
            let (mut v1, mut v2, mut v3) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
            let (mut a1, mut a2) = (vec![0u16; n], vec![0u16; n]);
            oracle.backup(&mut w.clone(), w_out, &delta, Par::Seq, &mut v1, None);
            op.backup(&mut w.clone(), w_out, &delta, Par::Seq, &mut v2, Some(&mut a1));
            op.backup(&mut w.clone(), w_out, &delta, Par::Rayon, &mut v3, Some(&mut a2));
            assert_eq!(v2, v3, "sequential equals parallel bitwise");
            assert_eq!(a1, a2);
            for s in 0..n {
                assert!(
                    (v1[s] - v2[s]).abs() <= 1e-12,
                    "cell {s}: oracle {} operator {}",
                    v1[s],
                    v2[s]
                );
                // The operator's argmax attains the maximum (ties may pick either index).
                let e =
                    oracle.expectation(&w, w_out, StateId::new(s), InputId::new(a1[s] as usize))
                        - delta.delta(StateId::new(s), InputId::new(a1[s] as usize));
                assert!((e - v1[s]).abs() <= 1e-12);
                let e2 = op.expectation(&w, w_out, StateId::new(s), InputId::new(a1[s] as usize))
                    - delta.delta(StateId::new(s), InputId::new(a1[s] as usize));
                assert!((e2 - v1[s]).abs() <= 1e-12);
            }
        }
    }

    /// The in-place backup equals the two-buffer one bitwise (values and argmax), for
    /// [`Par::Seq`] and [`Par::Rayon`].
    fn compare_in_place(op: &dyn BellmanOperator, salt: u64) {
        let n = op.n_states();
        let w: Vec<f64> = (0..n).map(|i| pseudo(i, salt)).collect();
        let per_state: Vec<f64> = (0..n).map(|i| 0.05 * pseudo(i, salt ^ 3)).collect();
        let per_input: Vec<f64> = (0..op.n_inputs()).map(|u| 0.01 * u as f64).collect();
        let delta = TableCellDelta::new(per_state, per_input).unwrap();
        for w_out in [0.0, 1.0] {
            let mut v = vec![0.0; n];
            let mut a = vec![0u16; n];
            op.backup(&mut w.clone(), w_out, &delta, Par::Seq, &mut v, Some(&mut a));
            for par in [Par::Seq, Par::Rayon] {
                let mut wi = w.clone();
                let mut ai = vec![0u16; n];
                op.backup_in_place(&mut wi, w_out, &delta, par, Some(&mut ai));
                assert_eq!(wi, v, "in place equals backup bitwise ({par:?})");
                assert_eq!(ai, a);
            }
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 24, .. ProptestConfig::default() })]

        /// In-place backups (which save the synthesis one value array) equal the two-buffer
        /// backups bitwise, and the tensor operators do them without a state-sized buffer.
        #[test]
        fn in_place_equals_backup(model in arb_model(), salt in 0u64..1000) {
            let cfg = OperatorConfig { memory_limit: MemoryLimit::UNLIMITED, block_width: 1 + (salt as usize % 5) };
            let compat = CompatibleOperator::new(model.clone(), 1e-6, &cfg).unwrap();
            prop_assert!(compat.in_place_is_free());
            compare_in_place(&compat, salt);
            let exact = ExactOperator::new(model, &cfg).unwrap();
            prop_assert!(exact.in_place_is_free());
            compare_in_place(&exact, salt);
        }

        /// The exact operator equals the explicit CSR abstraction (max abs difference ≤ 1e-12).
        #[test]
        fn exact_equals_sparse(model in arb_model(), salt in 0u64..1000) {
            let oracle = build_sparse(&model, GriddingMode::Exact, 0.0, MemoryLimit::UNLIMITED).unwrap();
            let cfg = OperatorConfig { memory_limit: MemoryLimit::UNLIMITED, block_width: 1 + (salt as usize % 5) };
            let op = ExactOperator::new(model, &cfg).unwrap();
            compare(&op, &oracle, salt);
        }

        /// The compatible operator equals the explicit CSR abstraction of the same semantics.
        #[test]
        fn compatible_equals_sparse(model in arb_model(), salt in 0u64..1000, tol in prop_oneof![Just(0.0), Just(1e-6), Just(1e-2)]) {
            let mode = GriddingMode::Compatible { tolerance: tol };
            let oracle = build_sparse(&model, mode, 0.0, MemoryLimit::UNLIMITED).unwrap();
            let op = CompatibleOperator::new(model, tol, &OperatorConfig::with_limit(MemoryLimit::UNLIMITED)).unwrap();
            compare(&op, &oracle, salt);
        }

        /// Rows are sub-probabilities whose sum is one minus the mass leaving the grid.
        #[test]
        fn exact_row_sums_equal_one_minus_lost_mass(model in arb_model()) {
            let oracle = build_sparse(&model, GriddingMode::Exact, 0.0, MemoryLimit::UNLIMITED).unwrap();
            let grid = model.grid().clone();
            let mut multi = vec![0; grid.dim()];
            let mut mean = vec![0.0; grid.dim()];
            for s in 0..grid.n_cells() {
                grid.multi_index(StateId::new(s), &mut multi);
                for u in 0..model.n_inputs() {
                    model.mean(&multi, u, &mut mean);
                    let inside: f64 = (0..grid.dim())
                        .map(|a| {
                            let (lo, hi) = grid.domain().interval(a);
                            gmdp_core::normal::normal_interval(mean[a], model.axes()[a].std_dev, lo, hi)
                        })
                        .product();
                    let sum = oracle.row_sum(StateId::new(s), InputId::new(u));
                    prop_assert!(sum <= 1.0);
                    // Relative rounding slack, plus the smallest normal number: below it (masses of
                    // 1e-323 far from the grid) f64 has no relative precision left.
                    prop_assert!(
                        sum <= inside * (1.0 + 1e-13) + f64::MIN_POSITIVE,
                        "row sum {:e} > inside {:e}", sum, inside
                    );
                    prop_assert!((sum - inside).abs() <= 1e-11, "row sum {} vs 1 − lost {}", sum, inside);
                }
            }
            // The matrix-free backup of W ≡ 1 with w_outside = 0 is the largest row sum.
            let op = ExactOperator::new(model, &OperatorConfig::with_limit(MemoryLimit::UNLIMITED)).unwrap();
            let n = grid.n_cells();
            let mut v = vec![0.0; n];
            op.backup(&mut vec![1.0; n], 0.0, &gmdp_core::ConstCellDelta(0.0), Par::Seq, &mut v, None);
            for s in 0..n {
                let best = (0..op.n_inputs()).map(|u| oracle.row_sum(StateId::new(s), InputId::new(u))).fold(0.0, f64::max);
                prop_assert!((v[s] - best).abs() <= 1e-12);
            }
        }
    }

    /// Cell masses of the exact kernel agree with a seeded Monte Carlo of `x⁺ = f(x̂, û) + w`.
    #[test]
    fn exact_masses_agree_with_monte_carlo() {
        use rand::SeedableRng;
        use rand_chacha::ChaCha8Rng;
        let grid =
            Grid::new(AxisBox::new(vec![0.0, 0.0], vec![3.0, 3.5]).unwrap(), vec![6, 7]).unwrap();
        let inputs = InputGrid::from_points(1, vec![vec![-1.0], vec![2.0]]).unwrap();
        let axes = vec![
            AxisDynamics {
                self_coeff: 0.8,
                parent: None,
                input_coeffs: vec![0.5],
                offset: 0.0,
                std_dev: 0.45,
            },
            AxisDynamics {
                self_coeff: 1.0,
                parent: Some((0, 0.5)),
                input_coeffs: vec![0.0],
                offset: 0.0,
                std_dev: 0.3,
            },
        ];
        let model = FactoredModel::new(grid.clone(), inputs, axes).unwrap();
        let oracle =
            build_sparse(&model, GriddingMode::Exact, 0.0, MemoryLimit::UNLIMITED).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(2024);
        let samples = 200_000;
        for (cell, u) in [(0usize, 1usize), (17, 0), (41, 1)] {
            let mut multi = [0; 2];
            grid.multi_index(StateId::new(cell), &mut multi);
            let mut mean = [0.0; 2];
            model.mean(&multi, u, &mut mean);
            let mut counts = vec![0u64; grid.n_cells()];
            for _ in 0..samples {
                let x = [
                    mean[0] + 0.45 * gmdp_core::normal::sample_std_normal(&mut rng),
                    mean[1] + 0.3 * gmdp_core::normal::sample_std_normal(&mut rng),
                ];
                if let Some(s) = gmdp_core::CellLocator::containing_cell(&grid, &x) {
                    counts[s.index()] += 1;
                }
            }
            let (cols, probs) = oracle.row(StateId::new(cell), InputId::new(u));
            let mut p_of = vec![0.0; grid.n_cells()];
            for (c, p) in cols.iter().zip(probs) {
                p_of[*c as usize] = *p;
            }
            for s in 0..grid.n_cells() {
                let freq = counts[s] as f64 / samples as f64;
                let p = p_of[s];
                let se = (p * (1.0 - p) / samples as f64).sqrt();
                assert!((freq - p).abs() <= 5.0 * se + 1e-4, "cell {cell} → {s}: MC {freq} vs {p}");
            }
        }
    }

    #[test]
    fn memory_limit_refuses_before_allocating() {
        // 2^31 cells would need far more than 1 MiB of scratch; the check happens first.
        let grid =
            Grid::new(AxisBox::new(vec![0.0; 3], vec![1.0; 3]).unwrap(), vec![1024, 1024, 2048])
                .unwrap();
        let inputs = InputGrid::from_points(1, vec![vec![0.0], vec![1.0]]).unwrap();
        let axes = (0..3)
            .map(|i| AxisDynamics {
                self_coeff: 1.0,
                parent: None,
                input_coeffs: vec![if i == 0 { 0.1 } else { 0.0 }],
                offset: 0.0,
                std_dev: 0.1,
            })
            .collect();
        let model = FactoredModel::new(grid, inputs, axes).unwrap();
        let cfg = OperatorConfig::with_limit(MemoryLimit { bytes: 1 << 20 });
        let e = ExactOperator::new(model.clone(), &cfg).err().unwrap();
        assert!(matches!(e, AbstractionError::MemoryLimit { limit_bytes: 1048576, .. }), "{e}");
        assert!(CompatibleOperator::new(model, 1e-6, &cfg).is_err());
    }

    #[test]
    fn structure_errors_name_the_axes() {
        // Axis 1 depends on the input but axis 0 does not: the group {1} is not a prefix.
        let grid =
            Grid::new(AxisBox::new(vec![0.0; 2], vec![1.0; 2]).unwrap(), vec![3, 3]).unwrap();
        let inputs = InputGrid::from_points(1, vec![vec![0.0], vec![1.0]]).unwrap();
        let axes = vec![
            AxisDynamics {
                self_coeff: 1.0,
                parent: None,
                input_coeffs: vec![0.0],
                offset: 0.0,
                std_dev: 0.1,
            },
            AxisDynamics {
                self_coeff: 1.0,
                parent: None,
                input_coeffs: vec![0.3],
                offset: 0.0,
                std_dev: 0.1,
            },
        ];
        let model = FactoredModel::new(grid, inputs, axes).unwrap();
        let e =
            ExactOperator::new(model.clone(), &OperatorConfig::with_limit(MemoryLimit::UNLIMITED))
                .err()
                .unwrap();
        assert!(e.to_string().contains("[1]"), "{e}");
        // The compatible operator needs no grouping: without it, it gathers cell by cell,
        // still equal to the explicit abstraction, and its in-place form copies.
        let op = CompatibleOperator::new(
            model.clone(),
            1e-6,
            &OperatorConfig::with_limit(MemoryLimit::UNLIMITED),
        )
        .unwrap();
        assert!(!op.in_place_is_free());
        let oracle =
            build_sparse(&model, GriddingMode::COMPATIBLE_DEFAULT, 0.0, MemoryLimit::UNLIMITED)
                .unwrap();
        compare(&op, &oracle, 5);
        compare_in_place(&op, 5);
    }
}
