//! Robust value iteration on the product of a finite abstraction with a DFA.
//!
//! For every active DFA state `q` (reachable, neither accepting nor sink) the value field
//! `V_q(x̂)` is the robust probability of reaching an accepting DFA state when the DFA is in
//! `q` after reading the label of `x̂`. One update of `q` is
//!
//! `W_q(x̂′) = min_{a ∈ L_ε(x̂′)} V(τ(q, a), x̂′)`,
//! `V_q(x̂) ← clip_[0,1]( max_û Σ_{x̂′} P(x̂′ | x̂, û) W_q(x̂′) − δ(x̂, û) )`,
//!
//! with `V = 1` on accepting and `V = 0` on sink states, `L_ε(x̂′)` the letters possible at
//! `x̂′` under the output error ε (the worst case over them is taken), and mass leaving the
//! grid valued 0 (`w_outside = 0`). The backup itself is the operator's
//! ([`gmdp_core::BellmanOperator`]); this module builds `W`, clips, tracks the residual and
//! the policy.
//!
//! DFA states are swept SCC by SCC in reverse topological order ([`Dfa::sweep_order`]): an
//! acyclic state needs one update, a cyclic SCC is iterated (its states in ascending order,
//! each update reading the latest values) until the sup-norm change of a sweep is at most
//! the threshold, or a sweep cap, or a fixed sweep count. Which of these ended the iteration is
//! reported ([`StopReason`]), never silent.
//!
//! Soundness: starting from `V = 0` the iterates increase monotonically towards the least
//! fixpoint, so the values after *any* sweep are lower bounds of the robust satisfaction
//! probability of the abstraction (and, through the `(ε, δ)` relation, of the concrete
//! system; Theorem 1 of the paper with the transitivity of relations). The optional upper
//! bound iterates from `V = 1` with `w_outside = 1` and decreases monotonically; it bounds the
//! same robust value from above at every sweep (interval iteration).
//!
//! Policy: stationary per DFA state, the first maximising input, and updated only when the
//! value of a cell strictly increases. With this rule the policy's own robust value is at least
//! the computed lower bound even with end components (a cell's value is always backed by the
//! action that produced it from values established strictly earlier), which "argmax at the
//! last sweep" does not guarantee when inputs tie.

use std::borrow::Cow;
use std::time::{Duration, Instant};

use gmdp_core::{
    ArgmaxIndex, BellmanOperator, CellDelta, DfaStateId, Labelling, LetterSetId, NarrowArgmax, Par,
    Precision, Real, StateId,
};
use rayon::prelude::*;

use crate::dfa::{Dfa, Scc, StateKind};
use crate::error::SynthError;
use crate::policy::{Policy, bits_per_input, set_bits};

/// Cells per work unit: a multiple of 64 so that a unit owns whole words of a packed policy.
const CHUNK: usize = 4096;

/// Models with fewer cells run the per-cell passes of a sweep sequentially.
const SMALL_MODEL_CELLS: usize = 1 << 15;

/// When a cyclic SCC stops iterating.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Stopping {
    /// Until the sup-norm change of a sweep is at most `threshold`, at most `max_sweeps`
    /// sweeps (then [`StopReason::IterationCap`]).
    Converge {
        /// Residual threshold (≥ 0).
        threshold: f64,
        /// Sweep cap (≥ 1).
        max_sweeps: usize,
    },
    /// Exactly this many sweeps (the reference toolbox's tutorials use 60).
    Sweeps(usize),
}

/// Settings of a synthesis (no defaults: tolerances carry meaning).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SynthConfig {
    /// Stopping rule for cyclic SCCs.
    pub stopping: Stopping,
    /// Also compute an upper bound (doubles the work and the value memory).
    pub upper_bound: bool,
    /// Parallelism of W construction, backups and bookkeeping.
    pub par: Par,
}

/// Why an iteration stopped, with the sup-norm change of its last sweep.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum StopReason {
    /// The residual fell to the threshold (or the SCC is acyclic: residual 0, exact).
    Converged {
        /// Sup-norm change of the last sweep.
        residual: f64,
    },
    /// The sweep cap was reached before the threshold.
    IterationCap {
        /// Sup-norm change of the last sweep.
        residual: f64,
    },
    /// The requested fixed number of sweeps was done.
    SweepCount {
        /// Sup-norm change of the last sweep.
        residual: f64,
    },
}

impl StopReason {
    /// The residual of the last sweep.
    pub fn residual(&self) -> f64 {
        match *self {
            StopReason::Converged { residual }
            | StopReason::IterationCap { residual }
            | StopReason::SweepCount { residual } => residual,
        }
    }

    /// `converged`, `iteration-cap` or `sweep-count` (for reports).
    pub fn as_str(&self) -> &'static str {
        match self {
            StopReason::Converged { .. } => "converged",
            StopReason::IterationCap { .. } => "iteration-cap",
            StopReason::SweepCount { .. } => "sweep-count",
        }
    }

    /// Combines the reasons of several SCCs: any cap wins over a sweep count, which wins over
    /// convergence; the residual is the largest.
    fn combine(reasons: &[StopReason]) -> StopReason {
        let residual = reasons.iter().map(StopReason::residual).fold(0.0, f64::max);
        if reasons.iter().any(|r| matches!(r, StopReason::IterationCap { .. })) {
            StopReason::IterationCap { residual }
        } else if reasons.iter().any(|r| matches!(r, StopReason::SweepCount { .. })) {
            StopReason::SweepCount { residual }
        } else {
            StopReason::Converged { residual }
        }
    }
}

/// Which bound an iteration computes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Bound {
    /// From 0, lost mass is failure.
    Lower,
    /// From 1, lost mass is success.
    Upper,
}

/// Progress after one sweep of a cyclic or acyclic SCC.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SweepEvent {
    /// The bound being computed.
    pub bound: Bound,
    /// Index of the SCC in the sweep order.
    pub scc: usize,
    /// Number of SCCs.
    pub n_sccs: usize,
    /// Sweep number within the SCC (1-based).
    pub sweep: usize,
    /// Sup-norm change of this sweep.
    pub residual: f64,
    /// Time since the synthesis started.
    pub elapsed: Duration,
}

/// Receives progress; synthesis itself never prints.
///
/// An observer may also take checkpoints: when [`Observer::checkpoint_every`] returns
/// `Some(n)`, [`Observer::on_checkpoint`] receives the complete iteration state after every
/// `n`-th sweep of a bound that does not end its SCC (counted over all SCCs of the bound),
/// and [`synthesize_from`] continues from such a state bit-identically.
pub trait Observer {
    /// Called after every sweep.
    fn on_sweep(&mut self, event: &SweepEvent);

    /// Take a checkpoint every this many sweeps (`None`: never, the default).
    fn checkpoint_every(&self) -> Option<usize> {
        None
    }

    /// Receives a checkpoint; an `Err` aborts the synthesis with
    /// [`SynthError::Checkpoint`] (e.g. the checkpoint could not be written).
    fn on_checkpoint(&mut self, checkpoint: &Checkpoint<'_>) -> Result<(), String> {
        let _ = checkpoint;
        Ok(())
    }
}

/// An observer that ignores everything.
#[derive(Clone, Copy, Debug, Default)]
pub struct NoObserver;

impl Observer for NoObserver {
    fn on_sweep(&mut self, _event: &SweepEvent) {}
}

impl<F: FnMut(&SweepEvent)> Observer for F {
    fn on_sweep(&mut self, event: &SweepEvent) {
        self(event)
    }
}

/// How one SCC's iteration went.
#[derive(Clone, Debug, PartialEq)]
pub struct SccReport {
    /// Its DFA states.
    pub states: Vec<DfaStateId>,
    /// Whether it was iterated.
    pub cyclic: bool,
    /// Sweeps done.
    pub sweeps: usize,
    /// Why it stopped.
    pub stop: StopReason,
}

/// The value arrays of one DFA state in the precision of the run that computed them.
#[derive(Clone, Debug, PartialEq)]
enum Values {
    F64(Vec<f64>),
    F32(Vec<f32>),
}

impl Values {
    fn len(&self) -> usize {
        match self {
            Values::F64(v) => v.len(),
            Values::F32(v) => v.len(),
        }
    }

    #[inline]
    fn get(&self, k: usize) -> f64 {
        match self {
            Values::F64(v) => v[k],
            Values::F32(v) => f64::from(v[k]),
        }
    }

    fn bytes(&self) -> u64 {
        match self {
            Values::F64(v) => v.len() as u64 * 8,
            Values::F32(v) => v.len() as u64 * 4,
        }
    }
}

/// A precision value iteration runs in: f64 (the default, with the vector routes of the
/// per-cell pass) or f32 ([`synthesize_in`]). Implemented for `f64` and `f32` only; the
/// methods are the crate's plumbing.
pub trait ValueReal: Real {
    /// One run of at most 64 cells of the clip-and-keep-monotone pass (see `finish`).
    #[doc(hidden)]
    fn finish_run(bound: Bound, out: &mut [Self], old: &[Self]) -> (u64, f64);
    /// The arrays as a value field's storage.
    #[doc(hidden)]
    fn into_values(v: Vec<Self>) -> ValuesOf;
    /// The arrays as f64, when this is f64 (checkpoints are f64).
    #[doc(hidden)]
    fn as_f64_arrays(v: &[Vec<Self>]) -> Option<&[Vec<f64>]>;
    /// f64 arrays (a resume state) in this precision, when this is f64.
    #[doc(hidden)]
    fn from_f64_arrays(v: Vec<Vec<f64>>) -> Option<Vec<Vec<Self>>>;
}

/// The storage of one value array (opaque; see [`ValueReal`]).
#[doc(hidden)]
#[derive(Clone, Debug, PartialEq)]
pub struct ValuesOf(Values);

impl ValueReal for f64 {
    #[inline]
    fn finish_run(bound: Bound, out: &mut [f64], old: &[f64]) -> (u64, f64) {
        finish_run(bound, out, old)
    }
    fn into_values(v: Vec<f64>) -> ValuesOf {
        ValuesOf(Values::F64(v))
    }
    fn as_f64_arrays(v: &[Vec<f64>]) -> Option<&[Vec<f64>]> {
        Some(v)
    }
    fn from_f64_arrays(v: Vec<Vec<f64>>) -> Option<Vec<Vec<f64>>> {
        Some(v)
    }
}

impl ValueReal for f32 {
    #[inline]
    fn finish_run(bound: Bound, out: &mut [f32], old: &[f32]) -> (u64, f64) {
        finish_run_f32_on(gmdp_core::simd::level(), bound, out, old)
    }
    fn into_values(v: Vec<f32>) -> ValuesOf {
        ValuesOf(Values::F32(v))
    }
    fn as_f64_arrays(_v: &[Vec<f32>]) -> Option<&[Vec<f64>]> {
        None
    }
    fn from_f64_arrays(_v: Vec<Vec<f64>>) -> Option<Vec<Vec<f32>>> {
        None
    }
}

/// Values of the DFA product: a field per active DFA state, 1 on accepting, 0 on sink states.
/// The arrays keep the precision of the run that computed them ([`ValueField::precision`]);
/// every read is exact in f64.
#[derive(Clone, Debug, PartialEq)]
pub struct ValueField {
    n_cells: usize,
    kinds: Vec<StateKind>,
    arrays: Vec<Option<Values>>,
    unreached: f64,
}

impl ValueField {
    /// From per-DFA-state arrays (e.g. loaded from disk). Active states without an array
    /// (unreachable from the initial state) read as `unreached` (0 for a lower bound).
    ///
    /// # Panics
    /// If the lengths disagree.
    pub fn from_arrays(
        n_cells: usize,
        kinds: Vec<StateKind>,
        arrays: Vec<Option<Vec<f64>>>,
        unreached: f64,
    ) -> Self {
        assert_eq!(kinds.len(), arrays.len(), "one entry per DFA state");
        for a in arrays.iter().flatten() {
            assert_eq!(a.len(), n_cells, "value array length");
        }
        let arrays = arrays.into_iter().map(|a| a.map(Values::F64)).collect();
        Self { n_cells, kinds, arrays, unreached }
    }

    fn from_values(
        n_cells: usize,
        kinds: Vec<StateKind>,
        arrays: Vec<Option<Values>>,
        unreached: f64,
    ) -> Self {
        assert_eq!(kinds.len(), arrays.len(), "one entry per DFA state");
        for a in arrays.iter().flatten() {
            assert_eq!(a.len(), n_cells, "value array length");
        }
        Self { n_cells, kinds, arrays, unreached }
    }

    /// The precision of the arrays (f64 unless computed by an f32 [`synthesize_in`]).
    pub fn precision(&self) -> Precision {
        match self.arrays.iter().flatten().next() {
            Some(Values::F32(_)) => Precision::F32,
            _ => Precision::F64,
        }
    }

    /// Number of cells.
    pub fn n_cells(&self) -> usize {
        self.n_cells
    }

    /// `V(q, cell)`.
    #[inline]
    pub fn get(&self, q: DfaStateId, cell: StateId) -> f64 {
        match self.kinds[q.index()] {
            StateKind::Accepting => 1.0,
            StateKind::Sink => 0.0,
            StateKind::Active => {
                self.arrays[q.index()].as_ref().map_or(self.unreached, |a| a.get(cell.index()))
            }
        }
    }

    /// The array of an active, reachable DFA state of an f64 field (`None` for an f32 field:
    /// use [`ValueField::array_f64`]).
    pub fn array(&self, q: DfaStateId) -> Option<&[f64]> {
        match self.arrays[q.index()].as_ref()? {
            Values::F64(v) => Some(v),
            Values::F32(_) => None,
        }
    }

    /// The array of an active, reachable DFA state in f64 whatever the field's precision
    /// (borrowed for f64, converted exactly for f32).
    pub fn array_f64(&self, q: DfaStateId) -> Option<Cow<'_, [f64]>> {
        match self.arrays[q.index()].as_ref()? {
            Values::F64(v) => Some(Cow::Borrowed(v)),
            Values::F32(v) => Some(Cow::Owned(v.iter().map(|&x| f64::from(x)).collect())),
        }
    }

    /// `min_{a ∈ letters} V(τ(q, a), cell)`: the value at `cell` when the DFA is in `q`
    /// *before* reading the cell's label, worst case over the possible letters.
    pub fn before_reading(
        &self,
        dfa: &Dfa,
        q: DfaStateId,
        letters: &[gmdp_core::Letter],
        cell: StateId,
    ) -> f64 {
        letters.iter().map(|&a| self.get(dfa.next(q, a), cell)).fold(f64::INFINITY, f64::min)
    }

    /// Bytes of storage.
    pub fn bytes(&self) -> u64 {
        self.arrays.iter().flatten().map(Values::bytes).sum()
    }
}

/// The state of a value iteration between two sweeps, borrowed (what
/// [`Observer::on_checkpoint`] receives); [`Checkpoint::to_state`] makes the owned
/// [`SynthState`] that [`synthesize_from`] resumes from.
///
/// Everything that influences later sweeps is here: the value arrays of every active DFA
/// state, the policy, which SCC is being iterated and how many of its sweeps are done, the
/// reports of the finished SCCs and, during the upper-bound iteration, the finished lower
/// one. Scratch buffers (W, the backup output, the argmax) are rewritten before they are
/// read and are not part of the state.
#[derive(Clone, Copy, Debug)]
pub struct Checkpoint<'a> {
    /// The bound being iterated.
    pub bound: Bound,
    /// The active DFA states in sweep order; `values[k]` belongs to `slots[k]`.
    pub slots: &'a [DfaStateId],
    /// Index (in [`Dfa::sweep_order`]) of the SCC in progress.
    pub scc: usize,
    /// Sweeps completed in that SCC (≥ 1; it has not stopped yet).
    pub sweep: usize,
    /// The value arrays of the bound being iterated, one per slot.
    pub values: &'a [Vec<f64>],
    /// Reports of the SCCs of this bound finished so far (`scc` of them).
    pub reports: &'a [SccReport],
    /// The policy (final once the lower iteration is done).
    pub policy: &'a Policy,
    /// During the upper iteration: the finished lower iteration's arrays and reports.
    pub lower: Option<(&'a [Vec<f64>], &'a [SccReport])>,
}

impl Checkpoint<'_> {
    /// An owned copy.
    pub fn to_state(&self) -> SynthState {
        SynthState {
            bound: self.bound,
            slots: self.slots.to_vec(),
            scc: self.scc,
            sweep: self.sweep,
            values: self.values.to_vec(),
            reports: self.reports.to_vec(),
            policy: self.policy.clone(),
            lower: self.lower.map(|(v, r)| (v.to_vec(), r.to_vec())),
        }
    }
}

/// An owned [`Checkpoint`]: the state [`synthesize_from`] continues from (e.g. read back from
/// disk; the fields are public so that callers can serialise them).
#[derive(Clone, Debug, PartialEq)]
pub struct SynthState {
    /// See [`Checkpoint::bound`].
    pub bound: Bound,
    /// See [`Checkpoint::slots`].
    pub slots: Vec<DfaStateId>,
    /// See [`Checkpoint::scc`].
    pub scc: usize,
    /// See [`Checkpoint::sweep`].
    pub sweep: usize,
    /// See [`Checkpoint::values`].
    pub values: Vec<Vec<f64>>,
    /// See [`Checkpoint::reports`].
    pub reports: Vec<SccReport>,
    /// See [`Checkpoint::policy`].
    pub policy: Policy,
    /// See [`Checkpoint::lower`].
    pub lower: Option<(Vec<Vec<f64>>, Vec<SccReport>)>,
}

/// The result of a synthesis.
#[derive(Clone, Debug)]
pub struct Synthesis {
    /// Lower bounds (sound after every sweep).
    pub lower: ValueField,
    /// Upper bounds, when asked for.
    pub upper: Option<ValueField>,
    /// The policy (strict-improvement argmax of the lower iteration).
    pub policy: Policy,
    /// Per SCC of the lower iteration, in sweep order.
    pub lower_sccs: Vec<SccReport>,
    /// Per SCC of the upper iteration (empty without it).
    pub upper_sccs: Vec<SccReport>,
    /// Sweeps of the lower iteration, summed over SCCs.
    pub sweeps: usize,
    /// Why the lower iteration stopped (the worst SCC).
    pub stop: StopReason,
}

/// Bytes the synthesis allocates for `n_active` active DFA states, beyond the operator's
/// scratch ([`BellmanOperator::scratch_bytes`]) and the labelling: the value arrays (twice
/// with an upper bound), W and the backup output (f64 each), the argmax (u16) and the packed
/// policy.
pub fn memory_estimate(n_cells: usize, n_inputs: usize, n_active: usize, upper_bound: bool) -> u64 {
    memory_estimate_with(n_cells, n_inputs, n_active, upper_bound, false)
}

/// [`memory_estimate`] for an operator whose backup runs in place
/// ([`BellmanOperator::in_place_is_free`], `in_place = true`): then no separate output
/// array is allocated.
pub fn memory_estimate_with(
    n_cells: usize,
    n_inputs: usize,
    n_active: usize,
    upper_bound: bool,
    in_place: bool,
) -> u64 {
    memory_estimate_in(n_cells, n_inputs, n_active, upper_bound, in_place, Precision::F64)
}

/// [`memory_estimate_with`] for a value iteration in `precision` (the value arrays, W and
/// the output array are of that type; the argmax, the policy and the letter cache are not).
pub fn memory_estimate_in(
    n_cells: usize,
    n_inputs: usize,
    n_active: usize,
    upper_bound: bool,
    in_place: bool,
    precision: Precision,
) -> u64 {
    memory_estimate_for(n_cells, n_inputs, n_active, upper_bound, in_place, precision, false)
}

/// [`memory_estimate_in`] with the argmax in one byte per cell when `narrow_argmax` (the
/// operator writes bytes itself: [`BellmanOperator::narrow_argmax_is_free`] and at most 256
/// inputs, in place; [`uses_narrow_argmax`] says whether a synthesis with `op` does).
pub fn memory_estimate_for(
    n_cells: usize,
    n_inputs: usize,
    n_active: usize,
    upper_bound: bool,
    in_place: bool,
    precision: Precision,
    narrow_argmax: bool,
) -> u64 {
    let n = n_cells as u64;
    let b = precision.bytes();
    let values = n_active as u64 * n * b * if upper_bound { 2 } else { 1 };
    let policy = n_active as u64 * (n * bits_per_input(n_inputs) as u64).div_ceil(64) * 8;
    let buffers = if in_place { 1 } else { 2 };
    let letter_cache = if n_cells <= LETTER_CACHE_CELLS { 2 * n } else { 0 };
    let argmax = if narrow_argmax { n } else { 2 * n };
    values + buffers * n * b + argmax + policy + letter_cache
}

/// Whether a synthesis with `op` keeps its argmax in one byte per cell (see
/// [`memory_estimate_for`]).
pub fn uses_narrow_argmax<R: Real, O: BellmanOperator<R> + ?Sized>(op: &O) -> bool {
    narrow_argmax(op)
}

/// Models up to this many cells keep every cell's letter set (2 bytes a cell) instead of
/// computing them again in every sweep.
pub const LETTER_CACHE_CELLS: usize = 1 << 22;

fn letter_cache<L: Labelling + ?Sized>(labels: &L, n: usize) -> Option<Vec<LetterSetId>> {
    (n <= LETTER_CACHE_CELLS).then(|| {
        let mut sets = vec![0; n];
        for (c, chunk) in sets.chunks_mut(CHUNK).enumerate() {
            labels.fill_letter_sets(StateId::new(c * CHUNK), chunk);
        }
        sets
    })
}

#[derive(Clone, Debug)]
enum Target<R> {
    Const(R),
    Min(Vec<usize>),
}

/// Robust value iteration (module docs) of `dfa` on the abstraction `op` labelled by `labels`,
/// with `δ(x̂, û)` from `delta`.
///
/// # Arguments
/// - `op`: the finite abstraction's backup; its states are the cells of `labels`.
/// - `labels`: the letters possible at each cell under ε, over `dfa.propositions()`.
/// - `dfa`: the specification automaton.
/// - `delta`: δ subtracted in every backup (use `ConstCellDelta(0.0)` for none).
/// - `config`: stopping rule, upper bound, parallelism.
/// - `observer`: progress.
///
/// # Returns
/// The value fields, the policy and per-SCC stopping data.
///
/// # Complexity
/// Time: per sweep and active DFA state one backup plus O(cells × letters) for `W`.
/// Memory: [`memory_estimate`] plus the operator's scratch.
///
/// # Errors
/// Mismatched sizes or propositions, letters outside the automaton's alphabet, a bad
/// threshold or sweep count.
pub fn synthesize<O, L>(
    op: &O,
    labels: &L,
    dfa: &Dfa,
    delta: &dyn CellDelta,
    config: &SynthConfig,
    observer: &mut dyn Observer,
) -> Result<Synthesis, SynthError>
where
    O: BellmanOperator + ?Sized,
    L: Labelling + ?Sized,
{
    synthesize_from(op, labels, dfa, delta, config, observer, None)
}

/// [`synthesize`], continued from a checkpoint when `resume` is given.
///
/// With the same operator, labelling, automaton, δ and configuration as the interrupted
/// run, the result is bitwise identical to that of an uninterrupted [`synthesize`] (the
/// sweeps, their order and every sum are the same); the caller makes sure the inputs are
/// the same (e.g. by a fingerprint stored with the checkpoint). Checkpoints are taken
/// through the observer ([`Observer::checkpoint_every`]).
///
/// # Errors
/// Those of [`synthesize`]; [`SynthError::BadResume`] when the state does not fit the
/// inputs (slots, sizes, SCC position, bound); [`SynthError::Checkpoint`] when the observer
/// refuses a checkpoint.
pub fn synthesize_from<O, L>(
    op: &O,
    labels: &L,
    dfa: &Dfa,
    delta: &dyn CellDelta,
    config: &SynthConfig,
    observer: &mut dyn Observer,
    resume: Option<SynthState>,
) -> Result<Synthesis, SynthError>
where
    O: BellmanOperator + ?Sized,
    L: Labelling + ?Sized,
{
    synthesize_generic::<f64, O, L>(op, labels, dfa, delta, config, observer, resume)
}

/// [`synthesize`] in precision `R`: the value arrays, W and the backups in `R` (f32 halves
/// their memory; the operator then rounds every step the safe way, docs/soundness.md,
/// "Single precision"). The value fields keep `R` ([`ValueField::precision`]). For f64 it is
/// [`synthesize`], bit for bit.
///
/// # Errors
/// Those of [`synthesize`]; [`SynthError::Checkpoint`] when the observer asks for
/// checkpoints in a precision other than f64 (checkpoints are f64).
pub fn synthesize_in<R, O, L>(
    op: &O,
    labels: &L,
    dfa: &Dfa,
    delta: &dyn CellDelta,
    config: &SynthConfig,
    observer: &mut dyn Observer,
) -> Result<Synthesis, SynthError>
where
    R: ValueReal,
    O: BellmanOperator<R> + ?Sized,
    L: Labelling + ?Sized,
{
    synthesize_generic::<R, O, L>(op, labels, dfa, delta, config, observer, None)
}

fn synthesize_generic<R, O, L>(
    op: &O,
    labels: &L,
    dfa: &Dfa,
    delta: &dyn CellDelta,
    config: &SynthConfig,
    observer: &mut dyn Observer,
    resume: Option<SynthState>,
) -> Result<Synthesis, SynthError>
where
    R: ValueReal,
    O: BellmanOperator<R> + ?Sized,
    L: Labelling + ?Sized,
{
    if R::PRECISION != Precision::F64 && observer.checkpoint_every().is_some() {
        return Err(SynthError::Checkpoint {
            reason: format!(
                "checkpoints are written in f64; a value iteration in {} cannot take them",
                R::PRECISION.as_str()
            ),
        });
    }
    if R::PRECISION != Precision::F64 && resume.is_some() {
        return Err(SynthError::BadResume {
            reason: format!(
                "checkpoints are f64; a value iteration in {} cannot resume from one",
                R::PRECISION.as_str()
            ),
        });
    }
    let start = Instant::now();
    let n = op.n_states();
    if labels.n_states() != n {
        return Err(SynthError::SizeMismatch {
            field: "labelling cells",
            expected: n,
            got: labels.n_states(),
        });
    }
    if op.n_inputs() == 0 || op.n_inputs() > ArgmaxIndex::MAX as usize + 1 {
        return Err(SynthError::OutOfRange {
            field: "number of inputs",
            value: op.n_inputs() as f64,
            range: "[1, 65536]",
        });
    }
    if labels.propositions() != dfa.propositions() {
        return Err(SynthError::PropositionMismatch {
            labelling: labels.propositions().join(", "),
            automaton: dfa.propositions().join(", "),
        });
    }
    for (set, letters) in labels.letter_sets().iter().enumerate() {
        for &a in letters {
            if a as usize >= dfa.n_letters() {
                return Err(SynthError::LetterOutOfAlphabet {
                    letter: a,
                    set,
                    n_props: dfa.propositions().len(),
                });
            }
        }
    }
    match config.stopping {
        Stopping::Converge { threshold, max_sweeps } => {
            if !(threshold >= 0.0) || !threshold.is_finite() {
                return Err(SynthError::OutOfRange {
                    field: "convergence threshold",
                    value: threshold,
                    range: "[0, ∞)",
                });
            }
            if max_sweeps == 0 {
                return Err(SynthError::OutOfRange {
                    field: "maximum sweeps",
                    value: 0.0,
                    range: "[1, ∞)",
                });
            }
        }
        Stopping::Sweeps(0) => {
            return Err(SynthError::OutOfRange { field: "sweeps", value: 0.0, range: "[1, ∞)" });
        }
        Stopping::Sweeps(_) => {}
    }

    let sccs = dfa.sweep_order();
    let mut slot_of = vec![usize::MAX; dfa.n_states()];
    let mut slots: Vec<DfaStateId> = Vec::new();
    for scc in &sccs {
        for &q in &scc.states {
            slot_of[q.index()] = slots.len();
            slots.push(q);
        }
    }
    // W targets per (slot, letter set).
    let targets: Vec<Vec<Target<R>>> = slots
        .iter()
        .map(|&q| {
            labels
                .letter_sets()
                .iter()
                .map(|letters| {
                    let mut list = Vec::new();
                    for &a in letters {
                        let t = dfa.next(q, a);
                        match dfa.kind(t) {
                            StateKind::Sink => return Target::Const(R::ZERO),
                            StateKind::Accepting => {}
                            StateKind::Active => list.push(slot_of[t.index()]),
                        }
                    }
                    list.sort_unstable();
                    list.dedup();
                    if list.is_empty() { Target::Const(R::ONE) } else { Target::Min(list) }
                })
                .collect()
        })
        .collect();

    let has_table: Vec<bool> = (0..dfa.n_states()).map(|q| slot_of[q] != usize::MAX).collect();
    if let Some(state) = &resume {
        check_resume(state, &slots, &sccs, &has_table, n, op.n_inputs(), config)?;
    }
    let ctx = Ctx {
        op,
        labels,
        letter_sets: letter_cache(labels, n),
        delta,
        targets: &targets,
        sccs: &sccs,
        slots: &slots,
        config,
        start,
    };
    let in_precision = |values: Vec<Vec<f64>>| {
        R::from_f64_arrays(values).ok_or_else(|| SynthError::BadResume {
            reason: format!("checkpoints are f64, the run is {}", R::PRECISION.as_str()),
        })
    };
    let (mut policy, lower_resume, upper_resume, lower_done) = match resume {
        None => (Policy::zeros(n, op.n_inputs(), &has_table), None, None, None),
        Some(state) => match state.bound {
            Bound::Lower => (
                state.policy,
                Some(Resume {
                    scc: state.scc,
                    sweep: state.sweep,
                    values: in_precision(state.values)?,
                    reports: state.reports,
                }),
                None,
                None,
            ),
            Bound::Upper => (
                state.policy,
                None,
                Some(Resume {
                    scc: state.scc,
                    sweep: state.sweep,
                    values: in_precision(state.values)?,
                    reports: state.reports,
                }),
                match state.lower {
                    Some((v, r)) => Some((in_precision(v)?, r)),
                    None => None,
                },
            ),
        },
    };
    let (lower_arrays, lower_sccs) = match lower_done {
        Some(done) => done,
        None => {
            ctx.run(Bound::Lower, PolicyUse::Update(&mut policy), None, lower_resume, observer)?
        }
    };
    let (upper, upper_sccs) = if config.upper_bound {
        let (arrays, reports) = ctx.run(
            Bound::Upper,
            PolicyUse::Fixed(&policy),
            Some((&lower_arrays, &lower_sccs)),
            upper_resume,
            observer,
        )?;
        (Some(field(dfa, n, &slot_of, arrays, 1.0)), reports)
    } else {
        (None, Vec::new())
    };
    let sweeps = lower_sccs.iter().map(|r| r.sweeps).sum();
    let stop = StopReason::combine(&lower_sccs.iter().map(|r| r.stop).collect::<Vec<_>>());
    Ok(Synthesis {
        lower: field(dfa, n, &slot_of, lower_arrays, 0.0),
        upper,
        policy,
        lower_sccs,
        upper_sccs,
        sweeps,
        stop,
    })
}

fn field<R: ValueReal>(
    dfa: &Dfa,
    n: usize,
    slot_of: &[usize],
    mut arrays: Vec<Vec<R>>,
    unreached: f64,
) -> ValueField {
    let kinds: Vec<StateKind> = (0..dfa.n_states()).map(|q| dfa.kind(DfaStateId::new(q))).collect();
    let mut per_state: Vec<Option<Values>> = vec![None; dfa.n_states()];
    // Move the arrays out in slot order.
    let mut taken: Vec<Option<Vec<R>>> = arrays.drain(..).map(Some).collect();
    for q in 0..dfa.n_states() {
        if slot_of[q] != usize::MAX {
            per_state[q] = taken[slot_of[q]].take().map(|a| R::into_values(a).0);
        }
    }
    ValueField::from_values(n, kinds, per_state, unreached)
}

struct Ctx<'a, R, O: ?Sized, L: ?Sized> {
    op: &'a O,
    labels: &'a L,
    /// Every cell's letter set, computed once, on models of at most [`LETTER_CACHE_CELLS`]
    /// cells (where computing them again in every sweep is a visible share of a sweep).
    letter_sets: Option<Vec<LetterSetId>>,
    delta: &'a dyn CellDelta,
    targets: &'a [Vec<Target<R>>],
    sccs: &'a [Scc],
    slots: &'a [DfaStateId],
    config: &'a SynthConfig,
    start: Instant,
}

/// Where an interrupted iteration of one bound continues.
struct Resume<R> {
    scc: usize,
    sweep: usize,
    values: Vec<Vec<R>>,
    reports: Vec<SccReport>,
}

/// The policy during an iteration: updated (lower bound) or fixed (upper bound).
enum PolicyUse<'p> {
    Update(&'p mut Policy),
    Fixed(&'p Policy),
}

/// Whether `state` fits a synthesis of `dfa` on an operator of `n` cells and `n_inputs`
/// inputs under `config`: the check [`synthesize_from`] makes before its first sweep, for
/// callers that must agree on it before any of them starts (the ranks of a distributed run,
/// whose first backup is a collective).
///
/// # Errors
/// [`SynthError::BadResume`] naming what does not fit.
pub fn check_resume_state(
    dfa: &Dfa,
    n: usize,
    n_inputs: usize,
    config: &SynthConfig,
    state: &SynthState,
) -> Result<(), SynthError> {
    let sccs = dfa.sweep_order();
    let slots: Vec<DfaStateId> = sccs.iter().flat_map(|s| s.states.iter().copied()).collect();
    let mut has_table = vec![false; dfa.n_states()];
    for q in &slots {
        has_table[q.index()] = true;
    }
    check_resume(state, &slots, &sccs, &has_table, n, n_inputs, config)
}

/// Checks that a resume state fits the synthesis it is given to.
fn check_resume(
    state: &SynthState,
    slots: &[DfaStateId],
    sccs: &[Scc],
    has_table: &[bool],
    n: usize,
    n_inputs: usize,
    config: &SynthConfig,
) -> Result<(), SynthError> {
    let bad = |reason: String| Err(SynthError::BadResume { reason });
    if state.slots != slots {
        return bad(format!(
            "the checkpoint's active DFA states {:?} differ from the automaton's {:?}",
            state.slots, slots
        ));
    }
    let check_arrays = |what: &str, arrays: &[Vec<f64>]| -> Result<(), SynthError> {
        if arrays.len() != slots.len() {
            return bad(format!("{what}: {} value arrays, expected {}", arrays.len(), slots.len()));
        }
        if let Some(a) = arrays.iter().find(|a| a.len() != n) {
            return bad(format!("{what}: a value array has {} cells, expected {n}", a.len()));
        }
        Ok(())
    };
    check_arrays("values", &state.values)?;
    let p = &state.policy;
    let pattern: Vec<bool> =
        (0..p.n_dfa_states()).map(|q| p.table(DfaStateId::new(q)).is_some()).collect();
    if p.n_cells() != n || p.n_inputs() != n_inputs || pattern != has_table {
        return bad(format!(
            "the policy has {} cells, {} inputs and tables {:?}; expected {n}, {n_inputs} and {:?}",
            p.n_cells(),
            p.n_inputs(),
            pattern,
            has_table
        ));
    }
    if state.scc >= sccs.len() || state.reports.len() != state.scc {
        return bad(format!(
            "SCC {} with {} finished reports, but the automaton has {} SCCs",
            state.scc,
            state.reports.len(),
            sccs.len()
        ));
    }
    if !sccs[state.scc].cyclic || state.sweep == 0 {
        return bad(format!(
            "SCC {} after {} sweeps is not a point where an iteration is interrupted",
            state.scc, state.sweep
        ));
    }
    match (state.bound, &state.lower) {
        (Bound::Lower, None) => {}
        (Bound::Upper, Some((arrays, reports))) if config.upper_bound => {
            check_arrays("lower values", arrays)?;
            if reports.len() != sccs.len() {
                return bad(format!(
                    "{} finished lower reports, expected {}",
                    reports.len(),
                    sccs.len()
                ));
            }
        }
        (Bound::Upper, _) => {
            return bad("an upper-bound checkpoint needs the finished lower iteration and upper_bound = true".into());
        }
        (Bound::Lower, Some(_)) => {
            return bad("a lower-bound checkpoint carries no finished lower iteration".into());
        }
    }
    Ok(())
}

impl<R: ValueReal, O: BellmanOperator<R> + ?Sized, L: Labelling + ?Sized> Ctx<'_, R, O, L> {
    fn run(
        &self,
        bound: Bound,
        mut policy_use: PolicyUse<'_>,
        lower: Option<(&[Vec<R>], &[SccReport])>,
        resume: Option<Resume<R>>,
        observer: &mut dyn Observer,
    ) -> Result<(Vec<Vec<R>>, Vec<SccReport>), SynthError> {
        let n = self.op.n_states();
        let init = match bound {
            Bound::Lower => R::ZERO,
            Bound::Upper => R::ONE,
        };
        let w_outside = init;
        let updating = matches!(policy_use, PolicyUse::Update(_));
        let every = observer.checkpoint_every().filter(|&e| e > 0);
        let (first_scc, first_sweep, mut values, mut reports) = match resume {
            Some(r) => (r.scc, r.sweep, r.values, r.reports),
            None => (
                0,
                0,
                self.slots.iter().map(|_| vec![init; n]).collect(),
                Vec::with_capacity(self.sccs.len()),
            ),
        };
        // An operator that backs up in place needs no output array (one value array less).
        let in_place = self.op.in_place_is_free();
        let mut w = vec![R::ZERO; n];
        let mut out = if in_place { Vec::new() } else { vec![R::ZERO; n] };
        // The argmax in one byte per cell when the operator writes bytes itself (at most
        // 256 inputs, in place): a byte per cell less than the u16 array.
        let narrow = narrow_argmax(self.op);
        let mut argmax: Vec<ArgmaxIndex> =
            if updating && !narrow { vec![0; n] } else { Vec::new() };
        let mut argmax8: Vec<NarrowArgmax> =
            if updating && narrow { vec![0; n] } else { Vec::new() };
        // Sweeps of this bound so far (decides when checkpoints are taken).
        let mut total: usize = reports.iter().map(|r| r.sweeps).sum::<usize>() + first_sweep;
        let mut slot = 0;
        for (k, scc) in self.sccs.iter().enumerate() {
            let first_slot = slot;
            slot += scc.states.len();
            if k < first_scc {
                continue;
            }
            let cap = match self.config.stopping {
                _ if !scc.cyclic => 1,
                Stopping::Converge { max_sweeps, .. } => max_sweeps,
                Stopping::Sweeps(count) => count,
            };
            let mut sweep = if k == first_scc { first_sweep } else { 0 };
            let stop = loop {
                sweep += 1;
                total += 1;
                let mut residual: f64 = 0.0;
                for (j, &q) in scc.states.iter().enumerate() {
                    let s = first_slot + j;
                    self.fill_w(&mut w, s, &values, init);
                    let arg = (updating && !narrow).then_some(argmax.as_mut_slice());
                    let result = if updating && narrow {
                        self.op.backup_in_place_narrow(
                            &mut w,
                            w_outside,
                            self.delta,
                            self.config.par,
                            &mut argmax8,
                        );
                        &mut w
                    } else if in_place {
                        self.op.backup_in_place(
                            &mut w,
                            w_outside,
                            self.delta,
                            self.config.par,
                            arg,
                        );
                        &mut w
                    } else {
                        self.op.backup(
                            &mut w,
                            w_outside,
                            self.delta,
                            self.config.par,
                            &mut out,
                            arg,
                        );
                        &mut out
                    };
                    let table = match &mut policy_use {
                        PolicyUse::Update(p) => p.table_mut(q),
                        PolicyUse::Fixed(_) => None,
                    };
                    let r = match table {
                        Some(t) if narrow => {
                            let pol = Some((&argmax8[..], t.bits(), t.words_mut()));
                            finish(bound, result, &values[s], pol, self.par())
                        }
                        Some(t) => {
                            let pol = Some((&argmax[..], t.bits(), t.words_mut()));
                            finish(bound, result, &values[s], pol, self.par())
                        }
                        None => {
                            finish::<R, ArgmaxIndex>(bound, result, &values[s], None, self.par())
                        }
                    };
                    residual = residual.max(r);
                    // The old array becomes the next W (in place) or output buffer.
                    std::mem::swap(&mut values[s], result);
                }
                // One rank's share of a distributed operator: the maximum over all ranks.
                let residual = self.op.reduce_residual(residual);
                observer.on_sweep(&SweepEvent {
                    bound,
                    scc: k,
                    n_sccs: self.sccs.len(),
                    sweep,
                    residual,
                    elapsed: self.start.elapsed(),
                });
                if !scc.cyclic {
                    // Its W depends on finished SCCs only: a second update would be identical.
                    break StopReason::Converged { residual: 0.0 };
                }
                match self.config.stopping {
                    Stopping::Converge { threshold, .. } if residual <= threshold => {
                        break StopReason::Converged { residual };
                    }
                    Stopping::Converge { .. } if sweep >= cap => {
                        break StopReason::IterationCap { residual };
                    }
                    Stopping::Sweeps(_) if sweep >= cap => {
                        break StopReason::SweepCount { residual };
                    }
                    _ => {}
                }
                if let Some(every) = every
                    && total.is_multiple_of(every)
                {
                    let policy = match &policy_use {
                        PolicyUse::Update(p) => &**p,
                        PolicyUse::Fixed(p) => *p,
                    };
                    let (Some(values), lower) = (
                        R::as_f64_arrays(&values),
                        match lower {
                            Some((v, r)) => Some((R::as_f64_arrays(v).unwrap_or(&[]), r)),
                            None => None,
                        },
                    ) else {
                        return Err(SynthError::Checkpoint {
                            reason: "checkpoints are written in f64 only".into(),
                        });
                    };
                    let checkpoint = Checkpoint {
                        bound,
                        slots: self.slots,
                        scc: k,
                        sweep,
                        values,
                        reports: &reports,
                        policy,
                        lower,
                    };
                    observer
                        .on_checkpoint(&checkpoint)
                        .map_err(|reason| SynthError::Checkpoint { reason })?;
                }
            };
            reports.push(SccReport {
                states: scc.states.clone(),
                cyclic: scc.cyclic,
                sweeps: sweep,
                stop,
            });
        }
        Ok((values, reports))
    }

    /// The parallelism of the per-cell passes: sequential below [`SMALL_MODEL_CELLS`] cells
    /// (waking the pool costs more than the pass; results are bitwise the same either way).
    fn par(&self) -> Par {
        if self.op.n_states() < SMALL_MODEL_CELLS { Par::Seq } else { self.config.par }
    }

    /// `W_q(x̂′) = min_{a ∈ L(x̂′)} V(τ(q, a), x̂′)` for the DFA state in `slot`; a NaN entry
    /// counts as `nan_as` (the bound's initial value: 0 for lower, 1 for upper bounds).
    fn fill_w(&self, w: &mut [R], slot: usize, values: &[Vec<R>], nan_as: R) {
        let targets = &self.targets[slot];
        let work = |(c, wc): (usize, &mut [R])| {
            let first = c * CHUNK;
            let mut own = Vec::new();
            let sets: &[LetterSetId] = match &self.letter_sets {
                Some(all) => &all[first..first + wc.len()],
                None => {
                    own.resize(wc.len(), 0);
                    self.labels.fill_letter_sets(StateId::new(first), &mut own);
                    &own
                }
            };
            for (k, (wk, &set)) in wc.iter_mut().zip(sets).enumerate() {
                *wk = match &targets[set as usize] {
                    Target::Const(v) => *v,
                    // A NaN (never computed, but possible in a damaged checkpoint) must not win
                    // the minimum: `f64::min` would skip it and could return +∞, which the
                    // backup clips to 1. It counts as 0 for a lower bound and 1 for an upper.
                    Target::Min(list) => {
                        list.iter().map(|&s| values[s][first + k]).fold(R::INFINITY, |m, v| {
                            if v.is_nan() { m.min(nan_as) } else { m.min(v) }
                        })
                    }
                };
            }
        };
        match self.par() {
            Par::Seq => w.chunks_mut(CHUNK).enumerate().for_each(work),
            Par::Rayon => w.par_chunks_mut(CHUNK).enumerate().for_each(work),
        }
    }
}

/// Whether the value iteration keeps its argmax in bytes: the operator writes them itself
/// in place, for at most 256 inputs.
fn narrow_argmax<R: Real, O: BellmanOperator<R> + ?Sized>(op: &O) -> bool {
    op.n_inputs() <= 256 && op.in_place_is_free() && op.narrow_argmax_is_free()
}

/// One run of at most 64 cells of [`finish`]: the clipped monotone values written over
/// `out`, the mask of the cells that strictly improved and the largest change, on the widest
/// vector route in use ([`gmdp_core::simd::level`]; `SURROGATE_NO_AVX512` and
/// `SURROGATE_NO_AVX2` force narrower ones).
#[inline]
fn finish_run(bound: Bound, out: &mut [f64], old: &[f64]) -> (u64, f64) {
    finish_run_on(gmdp_core::simd::level(), bound, out, old)
}

/// The portable twin of the vector routes of [`finish_run`], from cell `from` on.
#[inline]
fn finish_run_portable<R: Real>(bound: Bound, out: &mut [R], old: &[R], from: usize) -> (u64, f64) {
    let mut improved = 0u64;
    let mut residual: f64 = 0.0;
    for k in from..out.len() {
        let (raw, p) = (out[k], old[k]);
        let clipped = if raw > R::ZERO { raw.min(R::ONE) } else { R::ZERO };
        let v = match bound {
            Bound::Lower => clipped.max(p),
            Bound::Upper => clipped.min(p),
        };
        improved |= u64::from(v > p) << k;
        residual = residual.max((v - p).abs().to_f64());
        out[k] = v;
    }
    (improved, residual)
}

/// [`finish_run`] on the route of `level` (the portable twin when the CPU lacks it). Eight
/// (AVX-512) or four (AVX2) cells at a time with the same operations, so the same bits: a
/// maximum is exact, so the order of the residual's maxima does not matter; the old value is
/// the NaN-free operand where the two `max`/`min` conventions differ (`vmaxpd` returns its
/// second operand when one is NaN, Rust's `max` the non-NaN one), and a NaN change (a NaN
/// old value) is skipped by the residual as by `f64::max`.
fn finish_run_on(
    level: gmdp_core::simd::SimdLevel,
    bound: Bound,
    out: &mut [f64],
    old: &[f64],
) -> (u64, f64) {
    use gmdp_core::simd::{SimdLevel, cpu_supports};
    let n = out.len().min(64);
    let (out, old) = (&mut out[..n], &old[..n]);
    let done = match level {
        #[cfg(target_arch = "x86_64")]
        SimdLevel::Avx512 if cpu_supports(SimdLevel::Avx512) => {
            // SAFETY: AVX-512F detected; the two slices have the same length n ≤ 64.
            Some(unsafe { finish_run_avx512(bound, out, old) })
        }
        #[cfg(target_arch = "x86_64")]
        SimdLevel::Avx2Fma if cpu_supports(SimdLevel::Avx2Fma) => {
            // SAFETY: AVX2 detected; the two slices have the same length n ≤ 64.
            Some(unsafe { finish_run_avx2(bound, out, old) })
        }
        _ => None,
    };
    match done {
        Some((m, r, done)) => {
            let (m2, r2) = finish_run_portable(bound, out, old, done);
            (m | m2, r.max(r2))
        }
        None => finish_run_portable(bound, out, old, 0),
    }
}

/// The first `8 ⌊n/8⌋` cells of [`finish_run`]; returns the mask, the residual and how many
/// cells it did.
///
/// # Safety
/// AVX-512F must be available; `out` and `old` of the same length ≤ 64.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn finish_run_avx512(bound: Bound, out: &mut [f64], old: &[f64]) -> (u64, f64, usize) {
    use std::arch::x86_64::*;
    let n = out.len();
    assert!(old.len() == n && n <= 64, "run lengths");
    let zero = _mm512_setzero_pd();
    let one = _mm512_set1_pd(1.0);
    let mut res = zero;
    let mut improved = 0u64;
    let mut k = 0;
    while k + 8 <= n {
        // SAFETY: k + 8 ≤ n for both slices.
        unsafe {
            let raw = _mm512_loadu_pd(out.as_ptr().add(k));
            let p = _mm512_loadu_pd(old.as_ptr().add(k));
            // raw > 0 (ordered: NaN is not) → min(raw, 1), else +0.
            let pos = _mm512_cmp_pd_mask::<_CMP_GT_OQ>(raw, zero);
            let clipped = _mm512_maskz_min_pd(pos, raw, one);
            // vmaxpd/vminpd return the second operand when one is NaN: the clipped value,
            // as Rust's max/min return the non-NaN one (clipped is never NaN).
            let v = match bound {
                Bound::Lower => _mm512_max_pd(p, clipped),
                Bound::Upper => _mm512_min_pd(p, clipped),
            };
            improved |= u64::from(_mm512_cmp_pd_mask::<_CMP_GT_OQ>(v, p)) << k;
            // The running maximum second: a NaN change (NaN old value) leaves it alone.
            res = _mm512_max_pd(_mm512_abs_pd(_mm512_sub_pd(v, p)), res);
            _mm512_storeu_pd(out.as_mut_ptr().add(k), v);
        }
        k += 8;
    }
    (improved, _mm512_reduce_max_pd(res), k)
}

/// The first `4 ⌊n/4⌋` cells of [`finish_run`] on AVX2; returns the mask, the residual and
/// how many cells it did.
///
/// # Safety
/// AVX2 must be available; `out` and `old` of the same length ≤ 64.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn finish_run_avx2(bound: Bound, out: &mut [f64], old: &[f64]) -> (u64, f64, usize) {
    use std::arch::x86_64::*;
    let n = out.len();
    assert!(old.len() == n && n <= 64, "run lengths");
    let zero = _mm256_setzero_pd();
    let one = _mm256_set1_pd(1.0);
    // |x|: the sign bit cleared.
    let magnitude = _mm256_castsi256_pd(_mm256_set1_epi64x(i64::MAX));
    let mut res = zero;
    let mut improved = 0u64;
    let mut k = 0;
    while k + 4 <= n {
        // SAFETY: k + 4 ≤ n for both slices.
        unsafe {
            let raw = _mm256_loadu_pd(out.as_ptr().add(k));
            let p = _mm256_loadu_pd(old.as_ptr().add(k));
            // raw > 0 (ordered: NaN is not) → min(raw, 1) (raw is not NaN there), else +0.
            let pos = _mm256_cmp_pd::<_CMP_GT_OQ>(raw, zero);
            let clipped = _mm256_and_pd(pos, _mm256_min_pd(raw, one));
            // The second operand on NaN: the clipped value, never NaN (as on AVX-512).
            let v = match bound {
                Bound::Lower => _mm256_max_pd(p, clipped),
                Bound::Upper => _mm256_min_pd(p, clipped),
            };
            let up = _mm256_movemask_pd(_mm256_cmp_pd::<_CMP_GT_OQ>(v, p)) as u64;
            improved |= up << k;
            res = _mm256_max_pd(_mm256_and_pd(_mm256_sub_pd(v, p), magnitude), res);
            _mm256_storeu_pd(out.as_mut_ptr().add(k), v);
        }
        k += 4;
    }
    // The lanes are never NaN: their maximum in any order.
    let mut lanes = [0.0f64; 4];
    // SAFETY: four f64 into a four-element array.
    unsafe { _mm256_storeu_pd(lanes.as_mut_ptr(), res) };
    (improved, lanes.iter().fold(0.0f64, |m, &x| m.max(x)), k)
}

/// [`finish_run`] in f32 on the route of `level`: eight cells at a time on AVX2 (also on an
/// AVX-512 CPU), the portable twin otherwise and for the tail; the same operations as the
/// portable route, so the same bits (the argument of [`finish_run_on`]; the residual's
/// maximum is taken in f32 and widened once, which is exact because widening is monotone).
fn finish_run_f32_on(
    level: gmdp_core::simd::SimdLevel,
    bound: Bound,
    out: &mut [f32],
    old: &[f32],
) -> (u64, f64) {
    use gmdp_core::simd::{SimdLevel, cpu_supports};
    let n = out.len().min(64);
    let (out, old) = (&mut out[..n], &old[..n]);
    let done = match level {
        #[cfg(target_arch = "x86_64")]
        SimdLevel::Avx512 | SimdLevel::Avx2Fma if cpu_supports(SimdLevel::Avx2Fma) => {
            // SAFETY: AVX2 detected; the two slices have the same length n ≤ 64.
            Some(unsafe { finish_run_avx2_f32(bound, out, old) })
        }
        _ => None,
    };
    match done {
        Some((m, r, done)) => {
            let (m2, r2) = finish_run_portable(bound, out, old, done);
            (m | m2, r.max(r2))
        }
        None => finish_run_portable(bound, out, old, 0),
    }
}

/// The first `8 ⌊n/8⌋` cells of [`finish_run_f32_on`] on AVX2; returns the mask, the
/// residual and how many cells it did.
///
/// # Safety
/// AVX2 must be available; `out` and `old` of the same length ≤ 64.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn finish_run_avx2_f32(bound: Bound, out: &mut [f32], old: &[f32]) -> (u64, f64, usize) {
    use std::arch::x86_64::*;
    let n = out.len();
    assert!(old.len() == n && n <= 64, "run lengths");
    let zero = _mm256_setzero_ps();
    let one = _mm256_set1_ps(1.0);
    let magnitude = _mm256_castsi256_ps(_mm256_set1_epi32(i32::MAX));
    let mut res = zero;
    let mut improved = 0u64;
    let mut k = 0;
    while k + 8 <= n {
        // SAFETY: k + 8 ≤ n for both slices.
        unsafe {
            let raw = _mm256_loadu_ps(out.as_ptr().add(k));
            let p = _mm256_loadu_ps(old.as_ptr().add(k));
            let pos = _mm256_cmp_ps::<_CMP_GT_OQ>(raw, zero);
            let clipped = _mm256_and_ps(pos, _mm256_min_ps(raw, one));
            // The second operand on NaN: the clipped value, never NaN.
            let v = match bound {
                Bound::Lower => _mm256_max_ps(p, clipped),
                Bound::Upper => _mm256_min_ps(p, clipped),
            };
            let up = _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_GT_OQ>(v, p)) as u64;
            improved |= up << k;
            // A NaN change (NaN old value) leaves the running maximum alone.
            res = _mm256_max_ps(_mm256_and_ps(_mm256_sub_ps(v, p), magnitude), res);
            _mm256_storeu_ps(out.as_mut_ptr().add(k), v);
        }
        k += 8;
    }
    let mut lanes = [0.0f32; 8];
    // SAFETY: eight f32 into an eight-element array.
    unsafe { _mm256_storeu_ps(lanes.as_mut_ptr(), res) };
    (improved, f64::from(lanes.iter().fold(0.0f32, |m, &x| m.max(x))), k)
}

/// Clips the backup output, keeps the iteration monotone, updates the policy where the value
/// strictly increased (lower bound), and returns the sup-norm change.
fn finish<R: ValueReal, A: Copy + Into<u64> + Sync>(
    bound: Bound,
    out: &mut [R],
    old: &[R],
    policy: Option<(&[A], u32, &mut [u64])>,
    par: Par,
) -> f64 {
    // Per cell: the clipped, monotone value (NaN and negative values clip to 0, sound for a
    // lower bound): `finish_run_portable` and its vector twins.
    let work = |out_c: &mut [R], old_c: &[R], pol: Option<(&[A], u32, &mut [u64])>| {
        let mut residual: f64 = 0.0;
        let Some((arg, bits, words)) = pol else {
            // The same runs of 64 cells (on the vector routes), the mask unused.
            for (out_r, old_r) in out_c.chunks_mut(64).zip(old_c.chunks(64)) {
                residual = residual.max(R::finish_run(bound, out_r, old_r).1);
            }
            return residual;
        };
        // Runs of 64 cells: the values and a mask of the strictly improved cells first,
        // then their policy entries (word by word when entries do not straddle words).
        for (j, (out_r, old_r)) in out_c.chunks_mut(64).zip(old_c.chunks(64)).enumerate() {
            let (improved, r) = R::finish_run(bound, out_r, old_r);
            residual = residual.max(r);
            if improved == 0 {
                continue;
            }
            let first = j * 64;
            if 64 % bits == 0 && out_r.len() == 64 {
                let per_word = (64 / bits) as usize;
                let low = (1u64 << bits) - 1;
                for w in 0..bits as usize {
                    let mut value = 0u64;
                    let mut mask = 0u64;
                    for t in 0..per_word {
                        let k = w * per_word + t;
                        let shift = t as u32 * bits;
                        value |= (arg[first + k].into() & low) << shift;
                        mask |= (((improved >> k) & 1) * low) << shift;
                    }
                    let word = &mut words[j * bits as usize + w];
                    *word = (*word & !mask) | (value & mask);
                }
            } else {
                let mut m = improved;
                while m != 0 {
                    let k = m.trailing_zeros() as usize;
                    m &= m - 1;
                    set_bits(words, bits, first + k, arg[first + k].into() as u32);
                }
            }
        }
        residual
    };
    match policy {
        Some((argmax, bits, words)) if bits > 0 => {
            let wpc = CHUNK * bits as usize / 64;
            match par {
                Par::Seq => out
                    .chunks_mut(CHUNK)
                    .zip(old.chunks(CHUNK))
                    .zip(argmax.chunks(CHUNK).zip(words.chunks_mut(wpc)))
                    .map(|((o, p), (a, wd))| work(o, p, Some((a, bits, wd))))
                    .fold(0.0, f64::max),
                Par::Rayon => out
                    .par_chunks_mut(CHUNK)
                    .zip(old.par_chunks(CHUNK))
                    .zip(argmax.par_chunks(CHUNK).zip(words.par_chunks_mut(wpc)))
                    .map(|((o, p), (a, wd))| work(o, p, Some((a, bits, wd))))
                    .reduce(|| 0.0, f64::max),
            }
        }
        _ => match par {
            Par::Seq => out
                .chunks_mut(CHUNK)
                .zip(old.chunks(CHUNK))
                .map(|(o, p)| work(o, p, None))
                .fold(0.0, f64::max),
            Par::Rayon => out
                .par_chunks_mut(CHUNK)
                .zip(old.par_chunks(CHUNK))
                .map(|(o, p)| work(o, p, None))
                .reduce(|| 0.0, f64::max),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use gmdp_core::{ConstCellDelta, FiniteMdp, InputId, LabelTable, Letter, TableCellDelta};
    use proptest::prelude::*;

    fn ab() -> Vec<String> {
        vec!["a".into(), "b".into()]
    }

    proptest! {
        /// `finish` equals the cell-by-cell definition: clip to [0, 1], keep the iteration
        /// monotone, write the argmax into the packed policy exactly where the value strictly
        /// increased, report the largest change — for entry widths that divide 64 (the
        /// word-by-word route) and that do not, on lengths with partial runs and chunks.
        #[test]
        fn finish_equals_definition(
            n in 1usize..9000,
            n_inputs in prop_oneof![Just(2usize), Just(3), Just(5), Just(9), Just(16), Just(200), Just(300)],
            seed in any::<u64>(),
            lower in any::<bool>(),
            par in prop_oneof![Just(Par::Seq), Just(Par::Rayon)],
        ) {
            let mut x = seed | 1;
            let mut next = move || {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                x
            };
            let bound = if lower { Bound::Lower } else { Bound::Upper };
            let old: Vec<f64> = (0..n).map(|_| (next() % 1000) as f64 / 999.0).collect();
            let raw: Vec<f64> = (0..n)
                .map(|i| match next() % 7 {
                    0 => f64::NAN,
                    1 => -0.25,
                    2 => 1.5,
                    3 => old[i],
                    _ => (next() % 1000) as f64 / 999.0,
                })
                .collect();
            let argmax: Vec<ArgmaxIndex> =
                (0..n).map(|_| (next() % n_inputs as u64) as ArgmaxIndex).collect();
            let start: Vec<u32> = (0..n).map(|_| (next() % n_inputs as u64) as u32).collect();
            let mut want_policy = Policy::zeros(n, n_inputs, &[true]);
            let table = want_policy.table_mut(DfaStateId::new(0)).unwrap();
            for (k, &v) in start.iter().enumerate() {
                table.set(k, v);
            }
            let mut got_policy = want_policy.clone();
            let mut want = raw.clone();
            let mut residual: f64 = 0.0;
            let table = want_policy.table_mut(DfaStateId::new(0)).unwrap();
            for k in 0..n {
                let c = if raw[k] > 0.0 { raw[k].min(1.0) } else { 0.0 };
                let v = if lower { c.max(old[k]) } else { c.min(old[k]) };
                if v > old[k] {
                    table.set(k, argmax[k] as u32);
                }
                residual = residual.max((v - old[k]).abs());
                want[k] = v;
            }
            let mut got = raw.clone();
            let t = got_policy.table_mut(DfaStateId::new(0)).unwrap();
            let r = finish(bound, &mut got, &old, Some((&argmax[..], t.bits(), t.words_mut())), par);
            prop_assert_eq!(r.to_bits(), residual.to_bits());
            prop_assert_eq!(
                got.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                want.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
            );
            let (tw, tg) = (
                want_policy.table_mut(DfaStateId::new(0)).unwrap(),
                got_policy.table_mut(DfaStateId::new(0)).unwrap(),
            );
            for k in 0..n {
                prop_assert_eq!(tg.get(k), tw.get(k), "policy entry {}", k);
            }
        }
    }

    /// Every vector route of `finish_run` the CPU runs (AVX2+FMA, AVX-512) gives the bits
    /// of the portable twin (values, improvement mask, residual) on random runs of every
    /// length up to 64, with NaN, ±0, ±∞, negative and above-one raw values and NaN, ±0 and
    /// ∞ old values, for both bounds; the test names the routes it ran and skipped.
    // The routes run and skipped are part of the report.
    #[allow(clippy::print_stderr)]
    #[test]
    fn finish_run_routes_equal_the_portable_twin_bitwise() {
        use gmdp_core::simd::{self, SimdLevel};
        let (ran, skipped) = simd::route_report();
        eprintln!("finish routes run: {ran:?}; skipped (CPU lacks them): {skipped:?}");
        let mut x = 0x2545_F491_4F6C_DD1Du64;
        let mut next = move || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x
        };
        let mut pick = |specials: &[f64]| {
            let r = next();
            let i = (r % 64) as usize;
            if i < specials.len() { specials[i] } else { (r >> 11) as f64 / (1u64 << 53) as f64 }
        };
        let mut compared = [0usize; 2];
        for case in 0..400 {
            let n = case % 65;
            let raw: Vec<f64> = (0..n)
                .map(|_| {
                    pick(&[f64::NAN, -0.0, 0.0, f64::INFINITY, f64::NEG_INFINITY, -0.25, 1.5, 1.0])
                })
                .collect();
            let old: Vec<f64> =
                (0..n).map(|_| pick(&[f64::NAN, 0.0, -0.0, 1.0, f64::INFINITY, 0.5])).collect();
            for bound in [Bound::Lower, Bound::Upper] {
                let mut want = raw.clone();
                let (wm, wr) = finish_run_portable(bound, &mut want, &old, 0);
                for (li, level) in [SimdLevel::Avx2Fma, SimdLevel::Avx512].into_iter().enumerate() {
                    if !simd::cpu_supports(level) {
                        continue;
                    }
                    let mut got = raw.clone();
                    let (gm, gr) = finish_run_on(level, bound, &mut got, &old);
                    assert_eq!(gm, wm, "{level:?} {bound:?} n={n}: improvement mask");
                    assert_eq!(gr.to_bits(), wr.to_bits(), "{level:?} {bound:?} n={n}: residual");
                    assert_eq!(
                        got.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                        want.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                        "{level:?} {bound:?} n={n}: values"
                    );
                    compared[li] += 1;
                }
            }
        }
        eprintln!("finish: {compared:?} runs compared bitwise (AVX2+FMA, AVX-512)");
        // f32: the AVX2 route (also taken on AVX-512 CPUs) against its portable twin.
        let mut compared32 = 0usize;
        for case in 0..400 {
            let n = case % 65;
            let raw: Vec<f32> = (0..n)
                .map(|_| {
                    pick(&[f64::NAN, -0.0, 0.0, f64::INFINITY, f64::NEG_INFINITY, -0.25, 1.5, 1.0])
                        as f32
                })
                .collect();
            let old: Vec<f32> = (0..n)
                .map(|_| pick(&[f64::NAN, 0.0, -0.0, 1.0, f64::INFINITY, 0.5]) as f32)
                .collect();
            for bound in [Bound::Lower, Bound::Upper] {
                let mut want = raw.clone();
                let (wm, wr) = finish_run_portable(bound, &mut want, &old, 0);
                for level in [SimdLevel::Avx2Fma, SimdLevel::Avx512] {
                    if !simd::cpu_supports(level) {
                        continue;
                    }
                    let mut got = raw.clone();
                    let (gm, gr) = finish_run_f32_on(level, bound, &mut got, &old);
                    assert_eq!(gm, wm, "f32 {level:?} {bound:?} n={n}: improvement mask");
                    assert_eq!(gr.to_bits(), wr.to_bits(), "f32 {level:?} {bound:?} n={n}");
                    assert_eq!(
                        got.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                        want.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                        "f32 {level:?} {bound:?} n={n}: values"
                    );
                    compared32 += 1;
                }
            }
        }
        eprintln!("finish f32: {compared32} runs compared bitwise (the AVX2 route)");
        assert_eq!(compared32 > 0, simd::cpu_supports(SimdLevel::Avx2Fma));
        for (li, level) in [SimdLevel::Avx2Fma, SimdLevel::Avx512].into_iter().enumerate() {
            assert_eq!(compared[li] > 0, simd::cpu_supports(level), "{level:?}");
        }
    }

    fn converge(threshold: f64) -> SynthConfig {
        SynthConfig {
            stopping: Stopping::Converge { threshold, max_sweeps: 1_000_000 },
            upper_bound: false,
            par: Par::Seq,
        }
    }

    fn run(
        mdp: &FiniteMdp,
        labels: &LabelTable,
        dfa: &Dfa,
        delta: &dyn CellDelta,
        config: &SynthConfig,
    ) -> Synthesis {
        synthesize(mdp, labels, dfa, delta, config, &mut NoObserver).unwrap()
    }

    /// The robust value of a fixed stationary policy on the explicit product, by iterating
    /// `V(q, s) = clip(Σ P(s'|s, π(q, s)) V(τ(q, L(s')), s') − δ)` from 0 (independent of
    /// `synthesize`; one letter per cell).
    fn policy_value(
        mdp: &FiniteMdp,
        letters: &[Letter],
        dfa: &Dfa,
        delta: &dyn CellDelta,
        pi: &dyn Fn(DfaStateId, usize) -> usize,
    ) -> Vec<Vec<f64>> {
        let sets: Vec<Vec<Letter>> = letters.iter().map(|&a| vec![a]).collect();
        robust_policy_value(mdp, &sets, dfa, delta, pi)
    }

    /// The robust value of a fixed policy with a *set* of letters per cell (the worst letter
    /// decides, as under ε-labels), by iteration from 0.
    fn robust_policy_value(
        mdp: &FiniteMdp,
        sets: &[Vec<Letter>],
        dfa: &Dfa,
        delta: &dyn CellDelta,
        pi: &dyn Fn(DfaStateId, usize) -> usize,
    ) -> Vec<Vec<f64>> {
        let n = sets.len();
        let val = |v: &Vec<Vec<f64>>, q: DfaStateId, s: usize| match dfa.kind(q) {
            StateKind::Accepting => 1.0,
            StateKind::Sink => 0.0,
            StateKind::Active => v[q.index()][s],
        };
        let mut v = vec![vec![0.0; n]; dfa.n_states()];
        for _ in 0..200_000 {
            let mut next = v.clone();
            let mut change: f64 = 0.0;
            for q in 0..dfa.n_states() {
                let qid = DfaStateId::new(q);
                if dfa.kind(qid) != StateKind::Active {
                    continue;
                }
                for s in 0..n {
                    let u = pi(qid, s);
                    let (cols, probs) = mdp.row(StateId::new(s), InputId::new(u));
                    let e: f64 = cols
                        .iter()
                        .zip(probs)
                        .map(|(&c, &p)| {
                            let w = sets[c as usize]
                                .iter()
                                .map(|&a| val(&v, dfa.next(qid, a), c as usize))
                                .fold(f64::INFINITY, f64::min);
                            p * w
                        })
                        .sum();
                    let x = (e - delta.delta(StateId::new(s), InputId::new(u))).clamp(0.0, 1.0);
                    change = change.max((x - v[q][s]).abs());
                    next[q][s] = x;
                }
            }
            v = next;
            if change < 1e-15 {
                break;
            }
        }
        v
    }

    fn arb_mdp(
        max_states: usize,
        max_inputs: usize,
    ) -> impl Strategy<Value = (FiniteMdp, Vec<Letter>)> {
        (2..=max_states, 1..=max_inputs).prop_flat_map(|(n, m)| {
            let rows = prop::collection::vec(prop::collection::vec(0u32..4, n + 1), n * m);
            let letters = prop::collection::vec(prop::sample::select(vec![0u32, 1, 2, 3]), n);
            (Just(n), Just(m), rows, letters).prop_map(|(n, m, rows, letters)| {
                let mdp = FiniteMdp::from_rows(n, m, |s, u| {
                    // Weights; the last one is the mass that leaves the model.
                    let w = &rows[s.index() * m + u.index()];
                    let total: u32 = w.iter().sum::<u32>() + 1;
                    (0..n).map(|t| (StateId::new(t), w[t] as f64 / total as f64)).collect()
                })
                .unwrap();
                (mdp, letters)
            })
        })
    }

    fn single_letter_labels(letters: &[Letter]) -> LabelTable {
        LabelTable::from_cells(ab(), letters.iter().map(|&a| vec![a]))
    }

    /// Every stationary policy of the product (inputs per (active q, cell)).
    fn best_by_enumeration(
        mdp: &FiniteMdp,
        letters: &[Letter],
        dfa: &Dfa,
        delta: &dyn CellDelta,
    ) -> Vec<Vec<f64>> {
        let n = letters.len();
        let m = mdp.n_inputs();
        let active: Vec<usize> = (0..dfa.n_states())
            .filter(|&q| dfa.kind(DfaStateId::new(q)) == StateKind::Active)
            .collect();
        let slots = active.len() * n;
        let total = m.pow(slots as u32);
        let mut best = vec![vec![0.0; n]; dfa.n_states()];
        for code in 0..total {
            let choice: Vec<usize> = (0..slots).map(|k| (code / m.pow(k as u32)) % m).collect();
            let pi = |q: DfaStateId, s: usize| {
                let qi = active.iter().position(|&a| a == q.index()).unwrap();
                choice[qi * n + s]
            };
            let v = policy_value(mdp, letters, dfa, delta, &pi);
            for q in 0..dfa.n_states() {
                for s in 0..n {
                    best[q][s] = f64::max(best[q][s], v[q][s]);
                }
            }
        }
        best
    }

    fn check_against_enumeration(
        mdp: &FiniteMdp,
        letters: &[Letter],
        dfa: &Dfa,
        delta: &dyn CellDelta,
    ) -> Result<(), TestCaseError> {
        let labels = single_letter_labels(letters);
        let syn = run(mdp, &labels, dfa, delta, &converge(1e-14));
        let best = best_by_enumeration(mdp, letters, dfa, delta);
        let pi =
            |q: DfaStateId, s: usize| syn.policy.input(q, StateId::new(s)).map_or(0, |u| u.index());
        let achieved = policy_value(mdp, letters, dfa, delta, &pi);
        for q in 0..dfa.n_states() {
            let qid = DfaStateId::new(q);
            if syn.lower.array(qid).is_none() {
                continue;
            }
            for s in 0..letters.len() {
                let v = syn.lower.get(qid, StateId::new(s));
                prop_assert!(
                    (v - best[q][s]).abs() <= 1e-9,
                    "q{q} s{s}: VI {v}, enumeration {}",
                    best[q][s]
                );
                // The synthesised policy attains the computed bound.
                prop_assert!(
                    achieved[q][s] >= v - 1e-9,
                    "q{q} s{s}: policy {} < bound {v}",
                    achieved[q][s]
                );
            }
        }
        Ok(())
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

        /// Reach-avoid `!b U a`: value iteration equals the best stationary policy, and its own
        /// policy attains it.
        #[test]
        fn reach_avoid_matches_policy_enumeration((mdp, letters) in arb_mdp(5, 3), d in 0.0f64..0.2) {
            let dfa = Dfa::from_formula_text("!b U a", &ab()).unwrap();
            check_against_enumeration(&mdp, &letters, &dfa, &ConstCellDelta(0.0))?;
            check_against_enumeration(&mdp, &letters, &dfa, &ConstCellDelta(d))?;
        }

        /// The robust policy with the nominal (δ = 0) policy as fallback where the robust
        /// bound is 0 still attains the robust bound everywhere (Policy::with_fallback).
        #[test]
        fn fallback_policy_keeps_the_robust_bound((mdp, letters) in arb_mdp(5, 3), d in 0.05f64..0.4) {
            let dfa = Dfa::from_formula_text("!b U a", &ab()).unwrap();
            let labels = single_letter_labels(&letters);
            let robust = run(&mdp, &labels, &dfa, &ConstCellDelta(d), &converge(1e-13));
            let nominal = run(&mdp, &labels, &dfa, &ConstCellDelta(0.0), &converge(1e-13));
            let merged = robust.policy.with_fallback(&robust.lower, &nominal.policy);
            let q0 = dfa.initial();
            for s in 0..letters.len() {
                let cell = StateId::new(s);
                let expected = if robust.lower.get(q0, cell) > 0.0 { &robust.policy } else { &nominal.policy };
                prop_assert_eq!(merged.input(q0, cell), expected.input(q0, cell));
            }
            let pi = |q: DfaStateId, s: usize| merged.input(q, StateId::new(s)).map_or(0, |u| u.index());
            let attained = policy_value(&mdp, &letters, &dfa, &ConstCellDelta(d), &pi);
            for q in 0..dfa.n_states() {
                let qid = DfaStateId::new(q);
                if dfa.kind(qid) != StateKind::Active {
                    continue;
                }
                for s in 0..letters.len() {
                    prop_assert!(attained[q][s] >= robust.lower.get(qid, StateId::new(s)) - 1e-9);
                }
            }
        }

        /// Two cyclic DFA states in sequence (`F (a & X F b)`).
        #[test]
        fn sequencing_matches_policy_enumeration((mdp, letters) in arb_mdp(4, 2)) {
            let dfa = Dfa::from_formula_text("F (a & X F b)", &ab()).unwrap();
            check_against_enumeration(&mdp, &letters, &dfa, &ConstCellDelta(0.0))?;
        }

        /// Lower bounds grow and upper bounds shrink with every sweep; lower ≤ upper.
        #[test]
        fn bounds_are_monotone_over_sweeps((mdp, letters) in arb_mdp(5, 3)) {
            let dfa = Dfa::from_formula_text("!b U a", &ab()).unwrap();
            let labels = single_letter_labels(&letters);
            let q = dfa.initial();
            let mut prev: Option<Synthesis> = None;
            for k in 1..10 {
                let cfg = SynthConfig { stopping: Stopping::Sweeps(k), upper_bound: true, par: Par::Seq };
                let syn = run(&mdp, &labels, &dfa, &ConstCellDelta(0.01), &cfg);
                let is_count = matches!(syn.stop, StopReason::SweepCount { .. });
                prop_assert!(is_count);
                let (lo, up) = (syn.lower.array(q).unwrap(), syn.upper.as_ref().unwrap().array(q).unwrap());
                for s in 0..letters.len() {
                    prop_assert!(lo[s] <= up[s] + 1e-15);
                    if let Some(p) = &prev {
                        prop_assert!(p.lower.array(q).unwrap()[s] <= lo[s]);
                        prop_assert!(p.upper.as_ref().unwrap().array(q).unwrap()[s] >= up[s]);
                    }
                }
                prev = Some(syn);
            }
        }

        /// A δ field never increases a value; δ = 1 gives 0 everywhere.
        #[test]
        fn robust_values_never_exceed_nominal((mdp, letters) in arb_mdp(5, 3), ds in prop::collection::vec(0.0f64..0.3, 5)) {
            let dfa = Dfa::from_formula_text("!b U a", &ab()).unwrap();
            let labels = single_letter_labels(&letters);
            let n = letters.len();
            let delta = TableCellDelta::new(ds[..n].to_vec(), vec![]).unwrap();
            let nominal = run(&mdp, &labels, &dfa, &ConstCellDelta(0.0), &converge(1e-12));
            let robust = run(&mdp, &labels, &dfa, &delta, &converge(1e-12));
            let one = run(&mdp, &labels, &dfa, &ConstCellDelta(1.0), &converge(1e-12));
            let q = dfa.initial();
            for s in 0..n {
                let (vn, vr) = (nominal.lower.get(q, StateId::new(s)), robust.lower.get(q, StateId::new(s)));
                prop_assert!(vr <= vn, "cell {s}: robust {vr} > nominal {vn}");
                prop_assert!((0.0..=1.0).contains(&vr));
                prop_assert_eq!(one.lower.get(q, StateId::new(s)), 0.0);
            }
        }
    }

    /// Move right w.p. 0.5, stay w.p. 0.3, lose 0.2; the last cell stays.
    fn line3() -> FiniteMdp {
        FiniteMdp::from_rows(3, 1, |s, _| match s.index() {
            2 => vec![(StateId::new(2), 1.0)],
            i => vec![(StateId::new(i), 0.3), (StateId::new(i + 1), 0.5)],
        })
        .unwrap()
    }

    #[test]
    fn epsilon_worst_case_label_by_hand() {
        let props = vec!["target".to_string()];
        let dfa = Dfa::from_formula_text("F target", &props).unwrap();
        let q = dfa.initial();
        let cfg = converge(1e-15);
        // Exact labels: cell 1 outside the target, cell 2 inside.
        let exact = LabelTable::from_cells(props.clone(), vec![vec![0], vec![0], vec![1]]);
        let syn = run(&line3(), &exact, &dfa, &ConstCellDelta(0.0), &cfg);
        // V(1) = 0.3 V(1) + 0.5 → 5/7; V(0) = 0.3 V(0) + 0.5 V(1) → 25/49.
        assert!((syn.lower.get(q, StateId::new(1)) - 5.0 / 7.0).abs() < 1e-12);
        assert!((syn.lower.get(q, StateId::new(0)) - 25.0 / 49.0).abs() < 1e-12);
        // Cell 1 inside the target: V(0) = 0.5 / 0.7 = 5/7.
        let inside = LabelTable::from_cells(props.clone(), vec![vec![0], vec![1], vec![1]]);
        let syn_in = run(&line3(), &inside, &dfa, &ConstCellDelta(0.0), &cfg);
        assert!((syn_in.lower.get(q, StateId::new(0)) - 5.0 / 7.0).abs() < 1e-12);
        // Under ε cell 1 may or may not be in the target: the worst case, 25/49, is taken.
        let ambiguous = LabelTable::from_cells(props.clone(), vec![vec![0], vec![0, 1], vec![1]]);
        let syn_eps = run(&line3(), &ambiguous, &dfa, &ConstCellDelta(0.0), &cfg);
        assert!((syn_eps.lower.get(q, StateId::new(0)) - 25.0 / 49.0).abs() < 1e-12);
        // Before reading cell 1's label: min(V_q(1), 1) = 5/7 under ε, 1 when inside.
        assert!(
            (syn_eps.lower.before_reading(&dfa, q, &[0, 1], StateId::new(1)) - 5.0 / 7.0).abs()
                < 1e-12
        );
        assert_eq!(syn_in.lower.before_reading(&dfa, q, &[1], StateId::new(1)), 1.0);
        // An avoid proposition that may hold under ε makes the cell worthless: `!b U a` with
        // cell 1 ∈ {∅, {b}}.
        let dfa2 = Dfa::from_formula_text("!b U a", &ab()).unwrap();
        let labels2 = LabelTable::from_cells(ab(), vec![vec![0], vec![0, 2], vec![1]]);
        let syn2 = run(&line3(), &labels2, &dfa2, &ConstCellDelta(0.0), &cfg);
        assert_eq!(syn2.lower.get(dfa2.initial(), StateId::new(0)), 0.0);
    }

    #[test]
    fn stopping_is_reported() {
        let props = vec!["target".to_string()];
        let dfa = Dfa::from_formula_text("F target", &props).unwrap();
        let labels = LabelTable::from_cells(props, vec![vec![0], vec![0], vec![1]]);
        let capped = SynthConfig {
            stopping: Stopping::Converge { threshold: 1e-12, max_sweeps: 3 },
            upper_bound: true,
            par: Par::Seq,
        };
        let mut events = Vec::new();
        let mut obs = |e: &SweepEvent| events.push(*e);
        let syn =
            synthesize(&line3(), &labels, &dfa, &ConstCellDelta(0.0), &capped, &mut obs).unwrap();
        assert!(matches!(syn.stop, StopReason::IterationCap { residual } if residual > 1e-12));
        assert_eq!(syn.sweeps, 3);
        // Lost mass counts as success for the upper bound: it is 1 after one sweep here.
        assert_eq!(events.len(), 4);
        assert_eq!(events[3].bound, Bound::Upper);
        assert_eq!(syn.upper_sccs[0].stop, StopReason::Converged { residual: 0.0 });
        assert_eq!(syn.stop.as_str(), "iteration-cap");
        let done = run(&line3(), &labels, &dfa, &ConstCellDelta(0.0), &converge(1e-12));
        assert!(matches!(done.stop, StopReason::Converged { residual } if residual <= 1e-12));
        // Without end components and lost mass the upper bound meets the lower bound: cells
        // 0, 1 move right w.p. 0.5, stay w.p. 0.3 and fall into the avoid cell 3 w.p. 0.2.
        let line4 = FiniteMdp::from_rows(4, 1, |s, _| match s.index() {
            i @ (0 | 1) => {
                vec![(StateId::new(i), 0.3), (StateId::new(i + 1), 0.5), (StateId::new(3), 0.2)]
            }
            i => vec![(StateId::new(i), 1.0)],
        })
        .unwrap();
        let dfa4 = Dfa::from_formula_text("!b U a", &ab()).unwrap();
        let labels4 = LabelTable::from_cells(ab(), vec![vec![0], vec![0], vec![1], vec![2]]);
        let both = run(
            &line4,
            &labels4,
            &dfa4,
            &ConstCellDelta(0.0),
            &SynthConfig { upper_bound: true, ..converge(1e-13) },
        );
        let q = dfa4.initial();
        assert!((both.lower.get(q, StateId::new(0)) - 25.0 / 49.0).abs() < 1e-12);
        for s in 0..4 {
            let gap = both.upper.as_ref().unwrap().get(q, StateId::new(s))
                - both.lower.get(q, StateId::new(s));
            assert!((0.0..1e-11).contains(&gap), "gap {gap}");
        }
        // Bad settings are errors naming the field.
        let bad = SynthConfig {
            stopping: Stopping::Converge { threshold: f64::NAN, max_sweeps: 5 },
            ..capped
        };
        let err = synthesize(&line3(), &labels, &dfa, &ConstCellDelta(0.0), &bad, &mut NoObserver)
            .unwrap_err();
        assert!(err.to_string().contains("convergence threshold"), "{err}");
        let other = LabelTable::from_cells(vec!["x".into()], vec![vec![0]; 3]);
        assert!(matches!(
            synthesize(&line3(), &other, &dfa, &ConstCellDelta(0.0), &capped, &mut NoObserver),
            Err(SynthError::PropositionMismatch { .. })
        ));
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

        /// Policy extraction is sound after ANY number of sweeps, with robust (multi-letter)
        /// labels and δ > 0: the stationary policy written where the value strictly improved
        /// attains at least the computed lower bound (docs/soundness.md, "the policy of an
        /// unfinished iteration"). A policy updated on ties instead (`>=`) can lose the bound
        /// on a self-loop (see `ties_with_a_self_loop_do_not_fool_the_policy`).
        #[test]
        fn policy_attains_the_bound_after_any_sweep_count(
            (mdp, letters) in arb_mdp(5, 3),
            extra in prop::collection::vec(prop::sample::select(vec![0u32, 1, 2, 3]), 5),
            robust in prop::collection::vec(proptest::bool::ANY, 5),
            d in 0.0f64..0.15,
            sweeps in 1usize..12,
            formula in prop::sample::select(vec!["!b U a", "F (a & X F b)", "(a U b) | F (b & X a)"]),
        ) {
            let dfa = Dfa::from_formula_text(formula, &ab()).unwrap();
            let sets: Vec<Vec<Letter>> = letters
                .iter()
                .enumerate()
                .map(|(s, &a)| {
                    let mut v = vec![a];
                    if robust[s] && extra[s] != a {
                        v.push(extra[s]);
                    }
                    v.sort_unstable();
                    v
                })
                .collect();
            let labels = LabelTable::from_cells(ab(), sets.clone());
            let cfg = SynthConfig { stopping: Stopping::Sweeps(sweeps), upper_bound: false, par: Par::Seq };
            let syn = run(&mdp, &labels, &dfa, &ConstCellDelta(d), &cfg);
            let pi = |q: DfaStateId, s: usize| syn.policy.input(q, StateId::new(s)).map_or(0, |u| u.index());
            let attained = robust_policy_value(&mdp, &sets, &dfa, &ConstCellDelta(d), &pi);
            for q in 0..dfa.n_states() {
                let qid = DfaStateId::new(q);
                if syn.lower.array(qid).is_none() {
                    continue;
                }
                for s in 0..sets.len() {
                    let v = syn.lower.get(qid, StateId::new(s));
                    prop_assert!(attained[q][s] >= v - 1e-12, "{formula}, {sweeps} sweeps, q{q} s{s}: policy {} < bound {v}", attained[q][s]);
                }
            }
        }
    }

    #[test]
    fn ties_with_a_self_loop_do_not_fool_the_policy() {
        // Cell 0: input 0 stays (a tie once V(0) = 0.5), input 1 reaches the target w.p. 0.5.
        let mdp = FiniteMdp::from_rows(2, 2, |s, u| match (s.index(), u.index()) {
            (0, 0) => vec![(StateId::new(0), 1.0)],
            (0, _) => vec![(StateId::new(1), 0.5)],
            _ => vec![(StateId::new(1), 1.0)],
        })
        .unwrap();
        let props = vec!["target".to_string()];
        let dfa = Dfa::from_formula_text("F target", &props).unwrap();
        let labels = LabelTable::from_cells(props, vec![vec![0], vec![1]]);
        let syn = run(&mdp, &labels, &dfa, &ConstCellDelta(0.0), &converge(0.0));
        let q = dfa.initial();
        assert_eq!(syn.lower.get(q, StateId::new(0)), 0.5);
        assert_eq!(syn.policy.input(q, StateId::new(0)), Some(InputId::new(1)));
    }

    /// Records every checkpoint.
    struct Recorder {
        every: usize,
        states: Vec<SynthState>,
    }

    impl Observer for Recorder {
        fn on_sweep(&mut self, _event: &SweepEvent) {}
        fn checkpoint_every(&self) -> Option<usize> {
            Some(self.every)
        }
        fn on_checkpoint(&mut self, checkpoint: &Checkpoint<'_>) -> Result<(), String> {
            self.states.push(checkpoint.to_state());
            Ok(())
        }
    }

    fn assert_same(a: &Synthesis, b: &Synthesis) {
        assert_eq!(a.lower, b.lower);
        assert_eq!(a.upper, b.upper);
        assert_eq!(a.policy, b.policy);
        assert_eq!(a.lower_sccs, b.lower_sccs);
        assert_eq!(a.upper_sccs, b.upper_sccs);
        assert_eq!(a.sweeps, b.sweeps);
        assert_eq!(a.stop, b.stop);
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]

        /// Resuming from any checkpoint (lower or upper iteration, two cyclic SCCs in
        /// sequence) gives bitwise the result of the uninterrupted run.
        #[test]
        fn resume_from_any_checkpoint_is_bit_identical((mdp, letters) in arb_mdp(5, 3), every in 1usize..4, fixed in any::<bool>()) {
            let dfa = Dfa::from_formula_text("F (a & X F b)", &ab()).unwrap();
            let labels = single_letter_labels(&letters);
            let stopping = if fixed {
                Stopping::Sweeps(7)
            } else {
                Stopping::Converge { threshold: 1e-9, max_sweeps: 40 }
            };
            let cfg = SynthConfig { stopping, upper_bound: true, par: Par::Seq };
            let delta = ConstCellDelta(0.01);
            let plain = run(&mdp, &labels, &dfa, &delta, &cfg);
            let mut rec = Recorder { every, states: Vec::new() };
            let observed = synthesize(&mdp, &labels, &dfa, &delta, &cfg, &mut rec).unwrap();
            assert_same(&plain, &observed);
            let total = plain.sweeps + plain.upper_sccs.iter().map(|r| r.sweeps).sum::<usize>();
            prop_assert!(rec.states.len() <= total / every);
            for state in rec.states {
                let resumed = synthesize_from(&mdp, &labels, &dfa, &delta, &cfg, &mut NoObserver, Some(state)).unwrap();
                assert_same(&plain, &resumed);
            }
        }
    }

    /// A resume state full of NaN (a damaged checkpoint that passed its checksum) can only
    /// lower the lower bound: NaN counts as 0 in W and in the monotone maximum, never as 1.
    #[test]
    fn nan_in_a_resume_state_never_raises_a_lower_bound() {
        let mdp = FiniteMdp::from_rows(3, 2, |s, u| match (s.index(), u.index()) {
            (2, _) => vec![(StateId::new(2), 1.0)],
            (i, 0) => vec![(StateId::new(i), 1.0)],
            (i, _) => vec![(StateId::new(i + 1), 0.6)],
        })
        .unwrap();
        let labels = LabelTable::from_cells(ab(), vec![vec![0], vec![0], vec![1]]);
        let dfa = Dfa::from_formula_text("F (a & X F b)", &ab()).unwrap();
        let cfg = SynthConfig { stopping: Stopping::Sweeps(6), upper_bound: false, par: Par::Seq };
        let delta = ConstCellDelta(0.02);
        let clean = run(&mdp, &labels, &dfa, &delta, &cfg);
        let mut rec = Recorder { every: 1, states: Vec::new() };
        synthesize(&mdp, &labels, &dfa, &delta, &cfg, &mut rec).unwrap();
        let mut state = rec.states.swap_remove(0);
        for v in state.values.iter_mut() {
            v.fill(f64::NAN);
        }
        let damaged =
            synthesize_from(&mdp, &labels, &dfa, &delta, &cfg, &mut NoObserver, Some(state))
                .unwrap();
        for q in 0..dfa.n_states() {
            let qid = DfaStateId::new(q);
            let (Some(a), Some(b)) = (clean.lower.array(qid), damaged.lower.array(qid)) else {
                continue;
            };
            for s in 0..3 {
                assert!(!b[s].is_nan() && b[s] <= a[s], "q{q} s{s}: {} vs clean {}", b[s], a[s]);
            }
        }
    }

    /// A wrapper that says its backups run in place (through the trait's default in-place
    /// backup), so that synthesis takes its one-array path.
    struct InPlace<'a>(&'a FiniteMdp);

    impl BellmanOperator for InPlace<'_> {
        fn n_states(&self) -> usize {
            self.0.n_states()
        }
        fn n_inputs(&self) -> usize {
            self.0.n_inputs()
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
            self.0.backup(w, w_outside, delta, par, value, argmax)
        }
        fn expectation(&self, w: &[f64], w_outside: f64, s: StateId, u: InputId) -> f64 {
            self.0.expectation(w, w_outside, s, u)
        }
        fn scratch_bytes(&self) -> u64 {
            0
        }
        fn in_place_is_free(&self) -> bool {
            true
        }
    }

    /// [`InPlace`] that also says it writes a byte argmax (through the trait's default
    /// narrowing), so that synthesis keeps its argmax in bytes.
    struct Narrow<'a>(&'a FiniteMdp);

    impl BellmanOperator for Narrow<'_> {
        fn n_states(&self) -> usize {
            self.0.n_states()
        }
        fn n_inputs(&self) -> usize {
            self.0.n_inputs()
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
            self.0.backup(w, w_outside, delta, par, value, argmax)
        }
        fn expectation(&self, w: &[f64], w_outside: f64, s: StateId, u: InputId) -> f64 {
            self.0.expectation(w, w_outside, s, u)
        }
        fn scratch_bytes(&self) -> u64 {
            0
        }
        fn in_place_is_free(&self) -> bool {
            true
        }
        fn narrow_argmax_is_free(&self) -> bool {
            true
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 16, ..ProptestConfig::default() })]

        /// The in-place path (no output array) gives bitwise the two-buffer result, with the
        /// upper bound and δ.
        #[test]
        fn in_place_operators_give_the_same_synthesis((mdp, letters) in arb_mdp(5, 3)) {
            let dfa = Dfa::from_formula_text("F (a & X F b)", &ab()).unwrap();
            let labels = single_letter_labels(&letters);
            let cfg = SynthConfig {
                stopping: Stopping::Converge { threshold: 1e-9, max_sweeps: 40 },
                upper_bound: true,
                par: Par::Seq,
            };
            let delta = ConstCellDelta(0.01);
            let plain = run(&mdp, &labels, &dfa, &delta, &cfg);
            let in_place = synthesize(&InPlace(&mdp), &labels, &dfa, &delta, &cfg, &mut NoObserver).unwrap();
            assert_same(&plain, &in_place);
            // The byte argmax: the same values and policy.
            prop_assert!(uses_narrow_argmax(&Narrow(&mdp)) && !uses_narrow_argmax(&InPlace(&mdp)));
            let narrow = synthesize(&Narrow(&mdp), &labels, &dfa, &delta, &cfg, &mut NoObserver).unwrap();
            assert_same(&plain, &narrow);
            prop_assert!(
                memory_estimate_for(100, 5, 2, true, true, Precision::F64, true) + 100
                    == memory_estimate_with(100, 5, 2, true, true)
            );
            prop_assert!(memory_estimate_with(100, 5, 2, true, true) + 800 == memory_estimate(100, 5, 2, true));
        }
    }

    #[test]
    fn checkpoints_are_taken_and_bad_resumes_refused() {
        let props = vec!["target".to_string()];
        let dfa = Dfa::from_formula_text("F target", &props).unwrap();
        let labels = LabelTable::from_cells(props.clone(), vec![vec![0], vec![0], vec![1]]);
        let cfg = SynthConfig { stopping: Stopping::Sweeps(10), upper_bound: false, par: Par::Seq };
        let mut rec = Recorder { every: 3, states: Vec::new() };
        let syn =
            synthesize(&line3(), &labels, &dfa, &ConstCellDelta(0.0), &cfg, &mut rec).unwrap();
        assert_eq!(syn.sweeps, 10);
        // After sweeps 3, 6 and 9 (sweep 10 ends the SCC: no checkpoint).
        let sweeps: Vec<usize> = rec.states.iter().map(|s| s.sweep).collect();
        assert_eq!(sweeps, vec![3, 6, 9]);
        let good = rec.states[1].clone();
        let resume = |state: SynthState| {
            synthesize_from(
                &line3(),
                &labels,
                &dfa,
                &ConstCellDelta(0.0),
                &cfg,
                &mut NoObserver,
                Some(state),
            )
        };
        let mut short = good.clone();
        short.values[0].pop();
        assert!(matches!(resume(short), Err(SynthError::BadResume { .. })));
        let mut upper = good.clone();
        upper.bound = Bound::Upper;
        let e = resume(upper).unwrap_err();
        assert!(e.to_string().contains("upper"), "{e}");
        let mut slots = good.clone();
        slots.slots = vec![DfaStateId::new(7)];
        assert!(resume(slots).unwrap_err().to_string().contains("active DFA states"));
        let mut zero = good.clone();
        zero.sweep = 0;
        assert!(matches!(resume(zero), Err(SynthError::BadResume { .. })));
        // A refused checkpoint aborts with the observer's message.
        struct Refuse;
        impl Observer for Refuse {
            fn on_sweep(&mut self, _e: &SweepEvent) {}
            fn checkpoint_every(&self) -> Option<usize> {
                Some(2)
            }
            fn on_checkpoint(&mut self, _c: &Checkpoint<'_>) -> Result<(), String> {
                Err("disk full".into())
            }
        }
        let e = synthesize(&line3(), &labels, &dfa, &ConstCellDelta(0.0), &cfg, &mut Refuse)
            .unwrap_err();
        assert_eq!(e, SynthError::Checkpoint { reason: "disk full".into() });
    }

    #[test]
    fn sequential_equals_parallel() {
        let n = 3 * CHUNK + 17;
        let mdp = FiniteMdp::from_rows(n, 5, |s, u| {
            let i = s.index();
            vec![
                (StateId::new((i * 7 + u.index() * 11) % n), 0.3 + 0.1 * (u.index() % 2) as f64),
                (StateId::new((i + 1 + u.index()) % n), 0.5),
            ]
        })
        .unwrap();
        let cells = (0..n).map(|i| match i % 97 {
            0 => vec![1],
            1 => vec![0, 1],
            2 => vec![2],
            _ => vec![0],
        });
        let labels = LabelTable::from_cells(ab(), cells);
        let dfa = Dfa::from_formula_text("!b U a", &ab()).unwrap();
        let delta = TableCellDelta::new(
            (0..n).map(|i| (i % 13) as f64 * 1e-3).collect(),
            vec![0.0, 0.01, 0.0, 0.02, 0.0],
        )
        .unwrap();
        let cfg = SynthConfig {
            stopping: Stopping::Converge { threshold: 1e-10, max_sweeps: 500 },
            upper_bound: true,
            par: Par::Seq,
        };
        let seq = synthesize(&mdp, &labels, &dfa, &delta, &cfg, &mut NoObserver).unwrap();
        let par = synthesize(
            &mdp,
            &labels,
            &dfa,
            &delta,
            &SynthConfig { par: Par::Rayon, ..cfg },
            &mut NoObserver,
        )
        .unwrap();
        assert_eq!(seq.lower, par.lower);
        assert_eq!(seq.upper, par.upper);
        assert_eq!(seq.policy, par.policy);
        assert_eq!(seq.sweeps, par.sweeps);
        assert!(seq.lower.get(dfa.initial(), StateId::new(5)) > 0.0);
    }
}
