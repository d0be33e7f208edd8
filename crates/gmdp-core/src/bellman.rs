//! The Bellman backup through which synthesis runs on any finite abstraction.
//!
//! For every state (cell) `s` of a finite model with inputs `u ∈ {0, …, m−1}`, one backup
//! computes
//!
//! `value[s] = max_u ( Σ_{s'} P(s' | s, u) W(s') + (1 − Σ_{s'} P(s' | s, u)) · w_outside − δ(s, u) )`
//!
//! and the first maximising `u`. `w_outside` is the value of mass that leaves the finite
//! state space: 0 for a lower bound on a satisfaction probability (lost mass is failure),
//! 1 for an upper bound.
//!
//! The trait is shaped for abstractions too large to store: W comes in as a mutable buffer
//! the operator may consume as scratch (so that a matrix-free operator contracts it in
//! place), the results go into caller-owned buffers, and the per-(state, input) expectation
//! is never materialised: an implementation must not allocate an array of size
//! `n_states × n_inputs` (at the paper's scale, 3.27·10⁸ cells × 5 inputs × 8 bytes = 13 GB).
//!
//! Implementations must be deterministic: the same inputs give bitwise the same outputs for
//! [`Par::Seq`] and [`Par::Rayon`] at any thread count (parallelise over states, keep each
//! state's sum sequential).

use crate::epsdelta::CellDelta;
use crate::ids::{InputId, StateId};
use crate::real::Real;

/// Whether a kernel may use the rayon thread pool.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Par {
    /// One thread.
    Seq,
    /// The current rayon pool.
    #[default]
    Rayon,
}

/// The argmax of a backup: one input index per state (u16: up to 65 536 inputs).
pub type ArgmaxIndex = u16;

/// The argmax of a backup in one byte per state, for models with at most 256 inputs
/// ([`BellmanOperator::backup_in_place_narrow`]): half the bytes of [`ArgmaxIndex`].
pub type NarrowArgmax = u8;

/// A finite model that can apply a robust Bellman backup, in precision `R` (f64 unless
/// named: `BellmanOperator` is `BellmanOperator<f64>`; the tensor operators also come in
/// f32, with every rounding taken the safe way, see [`crate::real`]).
pub trait BellmanOperator<R: Real = f64>: Sync {
    /// Number of states (cells).
    fn n_states(&self) -> usize;

    /// Number of inputs.
    fn n_inputs(&self) -> usize;

    /// One backup (see the module docs).
    ///
    /// # Arguments
    /// - `w`: W on every state; **consumed**: on return its contents are unspecified.
    /// - `w_outside`: the value of mass leaving the state space (0 lower bound, 1 upper; an
    ///   f32 operator rounds δ the way the bound needs: up for 0, down otherwise).
    /// - `delta`: δ(s, u), subtracted from each expectation before the maximum.
    /// - `value`: receives `max_u (E[W] − δ)` per state (not clipped).
    /// - `argmax`: when given, receives the first maximising input per state.
    ///
    /// # Panics
    /// If a buffer has the wrong length (caller bug).
    fn backup(
        &self,
        w: &mut [R],
        w_outside: R,
        delta: &dyn CellDelta,
        par: Par,
        value: &mut [R],
        argmax: Option<&mut [ArgmaxIndex]>,
    );

    /// `Σ_{s'} P(s' | s, u) W(s') + (1 − Σ P) w_outside` for one state and input (reports,
    /// checks; may cost O(n_states)).
    fn expectation(&self, w: &[R], w_outside: R, state: StateId, input: InputId) -> f64;

    /// Bytes the backup allocates beyond the caller's buffers (for memory estimates).
    fn scratch_bytes(&self) -> u64;

    /// Bytes the operator itself holds (kernels, tables, explicit rows), beyond
    /// [`BellmanOperator::scratch_bytes`] (for memory estimates; 0 unless overridden).
    fn held_bytes(&self) -> u64 {
        0
    }

    /// [`BellmanOperator::backup`] whose result `max_u (E[W] − δ)` replaces `w` itself.
    ///
    /// Same arguments and results as `backup` with `value = w` (the input W is read before
    /// any of it is overwritten). An operator that can do this without a second state-sized
    /// buffer overrides it and returns `true` from
    /// [`BellmanOperator::in_place_is_free`]; the default allocates one output array, runs
    /// `backup` and copies it back (correct, but no memory saved). Results are bitwise those
    /// of `backup`.
    ///
    /// # Panics
    /// If a buffer has the wrong length (caller bug).
    fn backup_in_place(
        &self,
        w: &mut [R],
        w_outside: R,
        delta: &dyn CellDelta,
        par: Par,
        argmax: Option<&mut [ArgmaxIndex]>,
    ) {
        let mut value = vec![R::ZERO; w.len()];
        self.backup(w, w_outside, delta, par, &mut value, argmax);
        w.copy_from_slice(&value);
    }

    /// Whether [`BellmanOperator::backup_in_place`] needs no state-sized buffer of its own
    /// (then a caller saves one value array per backup by using it).
    fn in_place_is_free(&self) -> bool {
        false
    }

    /// [`BellmanOperator::backup_in_place`] with the argmax in one byte per state
    /// ([`NarrowArgmax`]; the model must have at most 256 inputs): the same values and the
    /// same maximisers, bit for bit. An operator that writes the bytes directly overrides it
    /// and returns `true` from [`BellmanOperator::narrow_argmax_is_free`]; the default runs
    /// the wide backup into a temporary array and narrows it (correct, no memory saved).
    ///
    /// # Panics
    /// If a buffer has the wrong length or the model has more than 256 inputs.
    fn backup_in_place_narrow(
        &self,
        w: &mut [R],
        w_outside: R,
        delta: &dyn CellDelta,
        par: Par,
        argmax: &mut [NarrowArgmax],
    ) {
        assert!(self.n_inputs() <= 256, "a byte argmax needs at most 256 inputs");
        let mut wide = vec![0; argmax.len()];
        self.backup_in_place(w, w_outside, delta, par, Some(&mut wide));
        for (n, &a) in argmax.iter_mut().zip(&wide) {
            *n = a as NarrowArgmax;
        }
    }

    /// Whether [`BellmanOperator::backup_in_place_narrow`] writes the bytes without a wide
    /// argmax array of its own (then a caller saves a byte per state by using it).
    fn narrow_argmax_is_free(&self) -> bool {
        false
    }

    /// The residual of one sweep over every part of a distributed operator: an operator
    /// whose states are one rank's share of a larger abstraction returns the maximum of
    /// `local` over all ranks (so that every rank takes the same stopping decision); the
    /// default returns `local`. A maximum is exact, so the result is the single-process one.
    fn reduce_residual(&self, local: f64) -> f64 {
        local
    }

    /// The operator as [`std::any::Any`], for callers that need its concrete type (e.g. to
    /// distribute the stages of a tensor operator); `None` unless overridden.
    fn as_any(&self) -> Option<&dyn std::any::Any> {
        None
    }
}

/// Picks `max_u (e_u − δ_u)` with the first maximiser, from an iterator of `(e_u − δ_u)`.
///
/// Helper for implementations; NaN never wins.
#[inline]
pub fn first_argmax(values: impl IntoIterator<Item = f64>) -> (f64, ArgmaxIndex) {
    let mut best = f64::NEG_INFINITY;
    let mut arg = 0;
    for (u, v) in values.into_iter().enumerate() {
        if v > best {
            best = v;
            arg = u as ArgmaxIndex;
        }
    }
    (best, arg)
}
