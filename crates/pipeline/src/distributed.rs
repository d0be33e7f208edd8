//! Value iteration distributed over ranks (docs/scaling.md): every rank runs
//! [`synth::synthesize_from`] on its share of the exact operator
//! ([`abstraction::tensor::DistributedExact`]), with the labelling seen on its cells and
//! the whole δ; rank 0 then gathers the value arrays and the policy into the
//! [`Synthesis`] a single process computes, bit for bit.
//!
//! The transport is abstract ([`Transport`]): MPI in the command line (feature `mpi` of the
//! `surrogate` crate), threads of one process in the tests.

use abstraction::ExactOperator;
use abstraction::tensor::{DistStats, DistributedExact, SlabPlan, Transport};
use gmdp_core::{BellmanOperator, CellDelta, DfaStateId, Labelling};
use synth::{
    Dfa, Observer, PackedInputs, Policy, StateKind, SynthConfig, SynthState, Synthesis, ValueField,
};

use crate::error::{PipelineError, Result};

/// What one rank ends with.
pub struct RankResult {
    /// The whole synthesis, on rank 0 only.
    pub synthesis: Option<Synthesis>,
    /// This rank's communication and time.
    pub stats: DistStats,
    /// The cells this rank held.
    pub local_cells: usize,
}

/// The plan of `op` over `ranks` ranks, or an input error naming `--distributed`.
///
/// # Errors
/// When `ranks` does not divide the split axes ([`SlabPlan::new`]).
pub fn plan(op: &ExactOperator, ranks: usize) -> Result<SlabPlan> {
    SlabPlan::new(op, ranks).map_err(|m| PipelineError::setting("--distributed", m))
}

/// [`synth::synthesize_from`] on this rank's share of `op` (`labels` and `delta` of the
/// whole grid, the same on every rank; `resume` a state of this rank's share), then the
/// value arrays and the policy gathered on rank 0. Every rank must call it (collectives).
///
/// # Errors
/// Those of the synthesis; the plan's ([`plan`]).
#[allow(clippy::too_many_arguments)]
pub fn synthesize<C: Transport + ?Sized>(
    op: &ExactOperator,
    labels: &dyn Labelling,
    dfa: &Dfa,
    delta: &dyn CellDelta,
    config: &SynthConfig,
    observer: &mut dyn Observer,
    resume: Option<SynthState>,
    comm: &C,
) -> Result<RankResult> {
    let plan = plan(op, comm.size())?;
    let share = DistributedExact::new(op, plan.clone(), comm)
        .map_err(|m| PipelineError::setting("--distributed", m))?;
    let local_labels = share.local_labels(labels);
    // A resume state that does not fit is refused on every rank before the first backup (a
    // collective): a rank that returned alone would leave the others waiting in it.
    let fits = match &resume {
        Some(state) => {
            synth::check_resume_state(dfa, share.n_states(), op.model().n_inputs(), config, state)
                .map(|()| Vec::new())
                .map_err(|e| e.to_string())
        }
        None => Ok(Vec::new()),
    };
    agree(comm, fits).map_err(|m| PipelineError::setting("--resume", m))?;
    let local = synth::synthesize_from(&share, &local_labels, dfa, delta, config, observer, resume)
        .map_err(|e| PipelineError::synth("distributed synthesis", e))?;
    let stats = share.stats();
    let local_cells = plan.local_cells(comm.rank());
    let synthesis = gather(&plan, comm, dfa, local, op.model().n_inputs())?;
    Ok(RankResult { synthesis, stats, local_cells })
}

/// Values and policy of every rank on rank 0.
fn gather<C: Transport + ?Sized>(
    plan: &SlabPlan,
    comm: &C,
    dfa: &Dfa,
    local: Synthesis,
    n_inputs: usize,
) -> Result<Option<Synthesis>> {
    let n = plan.n_rows * plan.n_cols;
    let broken = |what: &str| {
        PipelineError::setting("--distributed", format!("a rank sent a {what} of the wrong size"))
    };
    let field = |f: &ValueField, unreached: f64| -> Result<Option<ValueField>> {
        let kinds: Vec<StateKind> =
            (0..dfa.n_states()).map(|q| dfa.kind(DfaStateId::new(q))).collect();
        let mut arrays = Vec::with_capacity(dfa.n_states());
        for q in 0..dfa.n_states() {
            // The same DFA on every rank: the same arrays exist everywhere.
            let bits: Vec<u64> = match f.array_f64(DfaStateId::new(q)) {
                Some(a) => a.iter().map(|v| v.to_bits()).collect(),
                None => {
                    arrays.push(None);
                    continue;
                }
            };
            let all = comm.gather(&bits);
            arrays.push(match all {
                Some(shares) => Some(
                    plan.assemble(&shares)
                        .ok_or_else(|| broken("value array"))?
                        .into_iter()
                        .map(f64::from_bits)
                        .collect::<Vec<f64>>(),
                ),
                None => Some(Vec::new()),
            });
        }
        Ok((comm.rank() == 0).then(|| ValueField::from_arrays(n, kinds, arrays, unreached)))
    };
    let lower = field(&local.lower, 0.0)?;
    let upper = match &local.upper {
        Some(u) => field(u, 1.0)?,
        None => None,
    };
    let mut tables = Vec::with_capacity(dfa.n_states());
    for q in 0..dfa.n_states() {
        let Some(t) = local.policy.table(DfaStateId::new(q)) else {
            tables.push(None);
            continue;
        };
        let entries: Vec<u64> = (0..t.len()).map(|k| u64::from(t.get(k))).collect();
        tables.push(match comm.gather(&entries) {
            Some(shares) => {
                let all = plan.assemble(&shares).ok_or_else(|| broken("policy table"))?;
                let mut packed = PackedInputs::zeros(n, n_inputs);
                for (k, &v) in all.iter().enumerate() {
                    packed.set(k, v as u32);
                }
                Some(packed)
            }
            None => None,
        });
    }
    let Some(lower) = lower else { return Ok(None) };
    Ok(Some(Synthesis {
        lower,
        upper,
        policy: Policy::from_tables(n, n_inputs, tables),
        lower_sccs: local.lower_sccs,
        upper_sccs: local.upper_sccs,
        sweeps: local.sweeps,
        stop: local.stop,
    }))
}

/// A verdict as words for [`agree`]: `[0, payload…]`, or `[1, length, the message's UTF-8 in
/// little-endian words…]`.
pub(crate) fn pack_status(local: &std::result::Result<Vec<u64>, String>) -> Vec<u64> {
    match local {
        Ok(payload) => {
            let mut v = vec![0];
            v.extend_from_slice(payload);
            v
        }
        Err(msg) => {
            let bytes = msg.as_bytes();
            let mut v = vec![1, bytes.len() as u64];
            v.extend(bytes.chunks(8).map(|c| {
                let mut w = [0u8; 8];
                w[..c.len()].copy_from_slice(c);
                u64::from_le_bytes(w)
            }));
            v
        }
    }
}

/// The message of a failed verdict packed by [`pack_status`].
pub(crate) fn unpack_message(words: &[u64]) -> String {
    let n = words.get(1).copied().unwrap_or(0) as usize;
    let bytes: Vec<u8> = words.iter().skip(2).flat_map(|w| w.to_le_bytes()).take(n).collect();
    String::from_utf8_lossy(&bytes).into_owned()
}

/// Every rank's verdict on every rank (a collective): the payloads in rank order when every
/// rank is `Ok`, else on every rank the message of the first rank that failed, as
/// `rank R: …`.
pub fn agree<C: Transport + ?Sized>(
    comm: &C,
    local: std::result::Result<Vec<u64>, String>,
) -> std::result::Result<Vec<Vec<u64>>, String> {
    let all = comm.all_gather(&pack_status(&local));
    if let Some((r, w)) = all.iter().enumerate().find(|(_, w)| w.first() != Some(&0)) {
        return Err(format!("rank {r}: {}", unpack_message(w)));
    }
    Ok(all.into_iter().map(|mut w| w.split_off(1)).collect())
}
