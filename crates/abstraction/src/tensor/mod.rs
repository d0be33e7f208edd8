//! Matrix-free, tensor-structured transition operators of factored models.
//!
//! Both operators implement [`BellmanOperator`](gmdp_core::BellmanOperator) without ever storing a cells × cells or a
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
//! **In place**: both operators implement [`BellmanOperator::backup_in_place`](gmdp_core::BellmanOperator::backup_in_place) without a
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
//!
//! Layout: `exact.rs` and `compatible.rs` hold the two operators, `kernels` the folds and
//! gathers they share (each SIMD route beside its portable twin), and
//! `shared::ColumnBlocks` (crate-private) the column-block access of their block tasks.

#[cfg(target_arch = "x86_64")]
mod avx2;
#[cfg(target_arch = "x86_64")]
mod avx512;
mod compatible;
pub mod distributed;
mod exact;
mod kernels;
#[cfg(test)]
pub(crate) mod tests;

pub use compatible::CompatibleOperator;
pub use distributed::{
    DistStats, DistributedExact, SlabLabelling, SlabPlan, ThreadTransport, Transport,
};
pub use exact::ExactOperator;

use gmdp_core::{Par, Real};
use rayon::prelude::*;

use crate::error::{AbstractionError, Result};
use crate::memory::MemoryLimit;
use crate::model::FactoredModel;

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

/// The number of leading axes that form the input-dependent group (closed under parent and
/// child links); an error when that group is not a prefix of the axis order.
pub(crate) fn input_group(model: &FactoredModel) -> Result<usize> {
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

pub(crate) fn workers() -> u128 {
    rayon::current_num_threads().max(1) as u128
}

/// `W − w_outside` in place (nothing for 0).
pub(crate) fn subtract_outside<T: Real>(w: &mut [T], w_outside: T, par: Par) {
    if w_outside == T::ZERO {
        return;
    }
    match par {
        Par::Seq => w.iter_mut().for_each(|v| *v = *v - w_outside),
        Par::Rayon => {
            w.par_chunks_mut(1 << 16).for_each(|c| c.iter_mut().for_each(|v| *v = *v - w_outside))
        }
    }
}

/// Below this many cells the operators run sequentially whatever `par` says: a backup is
/// then a few tens of microseconds, less than waking the pool costs. Results do not depend
/// on it (sequential and parallel runs are bitwise equal).
pub const PAR_MIN_CELLS: usize = 1 << 15;
