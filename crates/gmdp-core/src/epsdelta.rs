//! The `(ε, δ)` of a sub-simulation relation.
//!
//! ε bounds the output distance of related states (Definition 5(c)); δ bounds the
//! probability mass a coupling may lose in one step (Definition 5(b)). δ is a constant or a
//! field over (state, input), e.g. the ambiguity compensation δ₂(x̂, û) of Theorem 2.
//!
//! Fields come in two forms: [`DeltaField`] over the continuous state and input of a
//! model, and [`CellDelta`] over the cells and inputs of a finite abstraction (what the
//! Bellman backup subtracts). Lifting a continuous field to cells must take the supremum
//! over every continuous state related to the cell ([`DeltaField::sup_over_box`]); this is
//! the caller's job because only it knows the relation.

use std::fmt;
use std::sync::Arc;

use crate::error::{CoreError, Result};
use crate::ids::{InputId, StateId};
use crate::region::AxisBox;

/// A δ field over a continuous state and input.
pub trait DeltaField: Send + Sync + fmt::Debug {
    /// δ(x, u) ∈ [0, 1].
    fn at(&self, state: &[f64], input: &[f64]) -> f64;

    /// A sound upper bound of `sup { δ(x, u) : x ∈ region }`.
    fn sup_over_box(&self, region: &AxisBox, input: &[f64]) -> f64;

    /// A sound upper bound of δ over the whole domain.
    fn sup(&self) -> f64;
}

/// δ of a relation: a constant or a field.
#[derive(Clone, Debug)]
pub enum Delta {
    /// The same δ everywhere.
    Const(f64),
    /// δ(x, u).
    Field(Arc<dyn DeltaField>),
}

impl Delta {
    /// A constant δ; must lie in [0, 1].
    pub fn constant(delta: f64) -> Result<Self> {
        check_probability("delta", delta)?;
        Ok(Delta::Const(delta))
    }

    /// δ at (x, u).
    pub fn at(&self, state: &[f64], input: &[f64]) -> f64 {
        match self {
            Delta::Const(d) => *d,
            Delta::Field(f) => f.at(state, input),
        }
    }

    /// Sound upper bound of δ over a box of states at input u.
    pub fn sup_over_box(&self, region: &AxisBox, input: &[f64]) -> f64 {
        match self {
            Delta::Const(d) => *d,
            Delta::Field(f) => f.sup_over_box(region, input),
        }
    }

    /// Sound upper bound of δ everywhere.
    pub fn sup(&self) -> f64 {
        match self {
            Delta::Const(d) => *d,
            Delta::Field(f) => f.sup(),
        }
    }
}

fn check_probability(field: &'static str, value: f64) -> Result<()> {
    if !(0.0..=1.0).contains(&value) {
        return Err(CoreError::OutOfRange { field, value, range: "[0, 1]" });
    }
    Ok(())
}

/// `(ε, δ)` of an `(ε, δ)`-sub-simulation relation.
#[derive(Clone, Debug)]
pub struct EpsDelta {
    epsilon: f64,
    delta: Delta,
}

impl EpsDelta {
    /// `(ε, δ)`; ε must be finite and ≥ 0, a constant δ in [0, 1].
    pub fn new(epsilon: f64, delta: Delta) -> Result<Self> {
        if !(epsilon >= 0.0) || !epsilon.is_finite() {
            return Err(CoreError::OutOfRange {
                field: "epsilon",
                value: epsilon,
                range: "[0, ∞)",
            });
        }
        if let Delta::Const(d) = delta {
            check_probability("delta", d)?;
        }
        Ok(Self { epsilon, delta })
    }

    /// `(ε, δ)` with a constant δ.
    pub fn constant(epsilon: f64, delta: f64) -> Result<Self> {
        Self::new(epsilon, Delta::Const(delta))
    }

    /// ε.
    pub fn epsilon(&self) -> f64 {
        self.epsilon
    }

    /// δ.
    pub fn delta(&self) -> &Delta {
        &self.delta
    }
}

/// δ over the cells and inputs of a finite model: what a Bellman backup subtracts.
///
/// [`CellDelta::fill`] writes a contiguous run of cells at one input, so that structured
/// fields (constant, per input, per axis of a grid) cost one virtual call per run.
pub trait CellDelta: Send + Sync {
    /// δ(s, u).
    fn delta(&self, state: StateId, input: InputId) -> f64;

    /// `out[k] = δ(first + k, input)`.
    fn fill(&self, input: InputId, first: StateId, out: &mut [f64]) {
        for (k, o) in out.iter_mut().enumerate() {
            *o = self.delta(StateId::new(first.index() + k), input);
        }
    }

    /// `out[k]` = δ(first + k, input) of [`CellDelta::fill`] rounded up to f32 (the δ of a
    /// single-precision lower bound, bit for bit [`crate::Real::from_f64_up`] of the f64
    /// value), written in one pass without an f64 run; `false` (and `out` untouched) when
    /// this field has no such route, and the caller converts the f64 run itself.
    fn fill_f32_up(&self, _input: InputId, _first: StateId, _out: &mut [f32]) -> bool {
        false
    }

    /// Whether δ does not depend on the state (then `fill` is a constant per input).
    fn is_state_independent(&self) -> bool {
        false
    }

    /// Whether δ(s, u), for every input, is the same on all states of a row-major grid
    /// that differ only in the index of the axis whose stride in the flat index is `stride`
    /// (then a backup may fill δ once for a line of such cells). `false` when unknown.
    fn independent_of_stride(&self, _stride: usize) -> bool {
        self.is_state_independent()
    }

    /// The largest δ (for reports).
    fn max(&self) -> f64;

    /// The smallest δ (for reports).
    fn min(&self) -> f64;
}

/// The same δ on every cell and input.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ConstCellDelta(pub f64);

impl CellDelta for ConstCellDelta {
    fn delta(&self, _state: StateId, _input: InputId) -> f64 {
        self.0
    }
    fn fill(&self, _input: InputId, _first: StateId, out: &mut [f64]) {
        out.fill(self.0)
    }
    fn is_state_independent(&self) -> bool {
        true
    }
    fn max(&self) -> f64 {
        self.0
    }
    fn min(&self) -> f64 {
        self.0
    }
}

/// δ(s, u) = `per_state[s] + per_input[u]` (either part may be empty, meaning 0).
#[derive(Clone, Debug, PartialEq)]
pub struct TableCellDelta {
    per_state: Vec<f64>,
    per_input: Vec<f64>,
}

impl TableCellDelta {
    /// δ(s, u) = `per_state[s] + per_input[u]`; every entry must lie in [0, 1].
    pub fn new(per_state: Vec<f64>, per_input: Vec<f64>) -> Result<Self> {
        for &v in per_state.iter() {
            check_probability("delta (per state)", v)?;
        }
        for &v in per_input.iter() {
            check_probability("delta (per input)", v)?;
        }
        Ok(Self { per_state, per_input })
    }
}

impl CellDelta for TableCellDelta {
    fn delta(&self, state: StateId, input: InputId) -> f64 {
        self.per_state.get(state.index()).copied().unwrap_or(0.0)
            + self.per_input.get(input.index()).copied().unwrap_or(0.0)
    }
    fn fill(&self, input: InputId, first: StateId, out: &mut [f64]) {
        let du = self.per_input.get(input.index()).copied().unwrap_or(0.0);
        if self.per_state.is_empty() {
            out.fill(du);
        } else {
            let s = &self.per_state[first.index()..first.index() + out.len()];
            for (o, v) in out.iter_mut().zip(s) {
                *o = v + du;
            }
        }
    }
    fn is_state_independent(&self) -> bool {
        self.per_state.is_empty()
    }
    fn max(&self) -> f64 {
        let s = self.per_state.iter().copied().fold(0.0, f64::max);
        let u = self.per_input.iter().copied().fold(0.0, f64::max);
        s + u
    }
    fn min(&self) -> f64 {
        let s = self.per_state.iter().copied().fold(f64::INFINITY, f64::min);
        let u = self.per_input.iter().copied().fold(f64::INFINITY, f64::min);
        (if s.is_finite() { s } else { 0.0 }) + (if u.is_finite() { u } else { 0.0 })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn validation() {
        assert!(EpsDelta::constant(-0.1, 0.0).is_err());
        assert!(EpsDelta::constant(0.1, 1.5).is_err());
        assert!(EpsDelta::constant(f64::NAN, 0.0).is_err());
        let ed = EpsDelta::constant(0.2, 0.15).unwrap();
        assert_eq!(ed.epsilon(), 0.2);
        assert_eq!(ed.delta().sup(), 0.15);
        assert!(TableCellDelta::new(vec![0.1, -0.2], vec![]).is_err());
    }

    #[test]
    fn table_fill_matches_pointwise() {
        let t = TableCellDelta::new(vec![0.1, 0.2, 0.3], vec![0.0, 0.05]).unwrap();
        let mut out = [0.0; 2];
        t.fill(InputId::new(1), StateId::new(1), &mut out);
        assert_eq!(
            out,
            [t.delta(StateId::new(1), InputId::new(1)), t.delta(StateId::new(2), InputId::new(1))]
        );
        assert!((t.max() - 0.35).abs() < 1e-15);
        assert!((t.min() - 0.1).abs() < 1e-15);
    }
}
