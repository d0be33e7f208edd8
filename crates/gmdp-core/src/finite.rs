//! Explicit finite MDPs: one sparse row of successor probabilities per (state, input).
//!
//! Storage is CSR with row `s · n_inputs + u`; rows are sub-probability distributions
//! (the missing mass `1 − Σ` leaves the model and is valued at `w_outside`). This is the
//! model synthesis is tested on (five-state models written by hand), the oracle of the
//! matrix-free operators, and the source of Storm exports.

use rayon::prelude::*;

use crate::bellman::{ArgmaxIndex, BellmanOperator, Par, first_argmax};
use crate::epsdelta::CellDelta;
use crate::error::{CoreError, Result};
use crate::ids::{InputId, StateId};

/// Row sums may exceed 1 by this much (rounding of independently computed masses).
pub const ROW_SUM_TOLERANCE: f64 = 1e-12;

/// A matrix in compressed sparse row form ([`FiniteMdp::to_csr`]).
#[derive(Clone, Debug, PartialEq)]
pub struct Csr {
    /// Number of rows (`n_states · n_inputs`).
    pub n_rows: usize,
    /// Number of columns (`n_states`).
    pub n_cols: usize,
    /// Row pointers: row `r` holds entries `indptr[r]..indptr[r + 1]`.
    pub indptr: Vec<usize>,
    /// Column index of each entry.
    pub indices: Vec<usize>,
    /// Value of each entry.
    pub data: Vec<f64>,
}

/// An explicit finite MDP with sub-probability rows.
#[derive(Clone, Debug, PartialEq)]
pub struct FiniteMdp {
    n_states: usize,
    n_inputs: usize,
    row_ptr: Vec<u64>,
    col: Vec<u32>,
    prob: Vec<f64>,
}

impl FiniteMdp {
    /// Builds the MDP from a row function: `row(s, u)` lists `(successor, probability)`.
    ///
    /// Checks every probability is finite and in [0, 1], successors are in range, and each
    /// row sums to at most `1 + ROW_SUM_TOLERANCE`. Duplicate successors are summed; zero
    /// entries are dropped; each row is sorted by successor.
    pub fn from_rows(
        n_states: usize,
        n_inputs: usize,
        mut row: impl FnMut(StateId, InputId) -> Vec<(StateId, f64)>,
    ) -> Result<Self> {
        if n_states == 0 || n_inputs == 0 {
            return Err(CoreError::DimensionMismatch {
                field: if n_states == 0 { "number of states" } else { "number of inputs" },
                expected: 1,
                got: 0,
            });
        }
        if n_states > u32::MAX as usize {
            return Err(CoreError::OutOfRange {
                field: "number of states",
                value: n_states as f64,
                range: "[1, 2^32)",
            });
        }
        if n_inputs > ArgmaxIndex::MAX as usize + 1 {
            return Err(CoreError::OutOfRange {
                field: "number of inputs",
                value: n_inputs as f64,
                range: "[1, 65536]",
            });
        }
        let mut row_ptr = Vec::with_capacity(n_states * n_inputs + 1);
        let mut col = Vec::new();
        let mut prob = Vec::new();
        row_ptr.push(0u64);
        for s in 0..n_states {
            for u in 0..n_inputs {
                let mut entries = row(StateId::new(s), InputId::new(u));
                entries.sort_by_key(|e| e.0);
                let mut sum = 0.0;
                let mut last: Option<StateId> = None;
                for (succ, p) in entries {
                    if !p.is_finite() || !(0.0..=1.0).contains(&p) {
                        return Err(CoreError::OutOfRange {
                            field: "transition probability",
                            value: p,
                            range: "[0, 1]",
                        });
                    }
                    if succ.index() >= n_states {
                        return Err(CoreError::OutOfRange {
                            field: "successor state",
                            value: succ.index() as f64,
                            range: "[0, n_states)",
                        });
                    }
                    sum += p;
                    if p == 0.0 {
                        continue;
                    }
                    if last == Some(succ) {
                        *prob.last_mut().expect("previous entry") += p;
                    } else {
                        col.push(succ.raw());
                        prob.push(p);
                        last = Some(succ);
                    }
                }
                if sum > 1.0 + ROW_SUM_TOLERANCE {
                    return Err(CoreError::OutOfRange {
                        field: "row sum",
                        value: sum,
                        range: "[0, 1] (sub-probability rows)",
                    });
                }
                row_ptr.push(col.len() as u64);
            }
        }
        Ok(Self { n_states, n_inputs, row_ptr, col, prob })
    }

    /// The matrix in compressed sparse row form, as sparse-matrix crates take it: a
    /// `(n_states · n_inputs) × n_states` matrix with row `s · n_inputs + u`, row pointers
    /// (`n_rows + 1` of them), column indices sorted within each row, and the probabilities.
    /// `sprs::CsMat::new((rows, cols), indptr, indices, data)` or
    /// `nalgebra_sparse::CsrMatrix::try_from_csr_data` accept the parts as they are, so this
    /// crate does not depend on either.
    ///
    /// ```
    /// use gmdp_core::{FiniteMdp, StateId};
    /// let mdp = FiniteMdp::from_rows(2, 1, |s, _| vec![(StateId::new(1 - s.index()), 0.9)])?;
    /// let csr = mdp.to_csr();
    /// assert_eq!((csr.n_rows, csr.n_cols), (2, 2));
    /// assert_eq!((csr.indptr.as_slice(), csr.indices.as_slice()), (&[0, 1, 2][..], &[1, 0][..]));
    /// assert_eq!(FiniteMdp::from_csr(2, 1, csr)?, mdp);
    /// # Ok::<(), gmdp_core::CoreError>(())
    /// ```
    pub fn to_csr(&self) -> Csr {
        Csr {
            n_rows: self.n_states * self.n_inputs,
            n_cols: self.n_states,
            indptr: self.row_ptr.iter().map(|&p| p as usize).collect(),
            indices: self.col.iter().map(|&c| c as usize).collect(),
            data: self.prob.clone(),
        }
    }

    /// The MDP of a CSR matrix with row `s · n_inputs + u` ([`FiniteMdp::to_csr`]), checked
    /// like [`FiniteMdp::from_rows`] (the shape, every index and probability, the row sums).
    ///
    /// # Errors
    /// When the shape does not fit `n_states` and `n_inputs`, a row pointer or column index is
    /// out of range, or a row is not a sub-probability distribution.
    pub fn from_csr(n_states: usize, n_inputs: usize, csr: Csr) -> Result<Self> {
        let n_rows = n_states.saturating_mul(n_inputs);
        if csr.n_rows != n_rows || csr.n_cols != n_states {
            return Err(CoreError::DimensionMismatch {
                field: "CSR matrix rows",
                expected: n_rows,
                got: csr.n_rows,
            });
        }
        if csr.indptr.len() != n_rows + 1
            || csr.indptr.windows(2).any(|w| w[0] > w[1])
            || csr.indptr.last().copied() != Some(csr.indices.len())
            || csr.indices.len() != csr.data.len()
        {
            return Err(CoreError::InvalidProbabilities {
                field: "CSR matrix",
                reason: format!(
                    "{} row pointers (expected {}), {} column indices and {} values do not form a CSR matrix",
                    csr.indptr.len(),
                    n_rows + 1,
                    csr.indices.len(),
                    csr.data.len()
                ),
            });
        }
        Self::from_rows(n_states, n_inputs, |s, u| {
            let r = s.index() * n_inputs + u.index();
            (csr.indptr[r]..csr.indptr[r + 1])
                .map(|k| (StateId::new(csr.indices[k].min(u32::MAX as usize)), csr.data[k]))
                .collect()
        })
    }

    /// The successors and probabilities of `(state, input)`.
    pub fn row(&self, state: StateId, input: InputId) -> (&[u32], &[f64]) {
        let r = state.index() * self.n_inputs + input.index();
        let (a, b) = (self.row_ptr[r] as usize, self.row_ptr[r + 1] as usize);
        (&self.col[a..b], &self.prob[a..b])
    }

    /// Number of stored transitions.
    pub fn n_transitions(&self) -> usize {
        self.prob.len()
    }

    /// The mass `Σ_{s'} P(s' | s, u)` that stays in the model.
    pub fn row_sum(&self, state: StateId, input: InputId) -> f64 {
        self.row(state, input).1.iter().sum()
    }

    #[inline]
    fn state_backup(
        &self,
        s: usize,
        w: &[f64],
        w_outside: f64,
        delta: &dyn CellDelta,
        deltas: &mut [f64],
    ) -> (f64, ArgmaxIndex) {
        for (u, d) in deltas.iter_mut().enumerate() {
            *d = delta.delta(StateId::new(s), InputId::new(u));
        }
        first_argmax((0..self.n_inputs).map(|u| {
            let (cols, probs) = self.row(StateId::new(s), InputId::new(u));
            let mut e = 0.0;
            let mut mass = 0.0;
            for (c, p) in cols.iter().zip(probs) {
                e += p * w[*c as usize];
                mass += p;
            }
            if w_outside != 0.0 {
                e += (1.0 - mass).max(0.0) * w_outside;
            }
            e - deltas[u]
        }))
    }
}

impl BellmanOperator for FiniteMdp {
    fn n_states(&self) -> usize {
        self.n_states
    }

    fn n_inputs(&self) -> usize {
        self.n_inputs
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
        assert_eq!(w.len(), self.n_states, "W length");
        assert_eq!(value.len(), self.n_states, "value length");
        let w: &[f64] = w;
        const CHUNK: usize = 1024;
        match (par, argmax) {
            (Par::Seq, argmax) => {
                let mut deltas = vec![0.0; self.n_inputs];
                let mut argmax = argmax;
                if let Some(a) = argmax.as_deref() {
                    assert_eq!(a.len(), self.n_states, "argmax length");
                }
                for s in 0..self.n_states {
                    let (v, a) = self.state_backup(s, w, w_outside, delta, &mut deltas);
                    value[s] = v;
                    if let Some(arg) = argmax.as_deref_mut() {
                        arg[s] = a;
                    }
                }
            }
            (Par::Rayon, Some(argmax)) => {
                assert_eq!(argmax.len(), self.n_states, "argmax length");
                value.par_chunks_mut(CHUNK).zip(argmax.par_chunks_mut(CHUNK)).enumerate().for_each(
                    |(chunk, (vals, args))| {
                        let mut deltas = vec![0.0; self.n_inputs];
                        for k in 0..vals.len() {
                            let (v, a) = self.state_backup(
                                chunk * CHUNK + k,
                                w,
                                w_outside,
                                delta,
                                &mut deltas,
                            );
                            vals[k] = v;
                            args[k] = a;
                        }
                    },
                );
            }
            (Par::Rayon, None) => {
                value.par_chunks_mut(CHUNK).enumerate().for_each(|(chunk, vals)| {
                    let mut deltas = vec![0.0; self.n_inputs];
                    for k in 0..vals.len() {
                        vals[k] = self
                            .state_backup(chunk * CHUNK + k, w, w_outside, delta, &mut deltas)
                            .0;
                    }
                });
            }
        }
    }

    fn expectation(&self, w: &[f64], w_outside: f64, state: StateId, input: InputId) -> f64 {
        let (cols, probs) = self.row(state, input);
        let mut e = 0.0;
        let mut mass = 0.0;
        for (c, p) in cols.iter().zip(probs) {
            e += p * w[*c as usize];
            mass += p;
        }
        e + (1.0 - mass).max(0.0) * w_outside
    }

    fn scratch_bytes(&self) -> u64 {
        0
    }

    fn held_bytes(&self) -> u64 {
        (self.row_ptr.len() * 8 + self.col.len() * 4 + self.prob.len() * 8) as u64
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::epsdelta::ConstCellDelta;

    fn chain() -> FiniteMdp {
        // 3 states, 2 inputs. Input 0 stays, input 1 moves right w.p. 0.9 (0.1 lost).
        FiniteMdp::from_rows(3, 2, |s, u| match (s.index(), u.index()) {
            (2, _) => vec![(StateId::new(2), 1.0)],
            (i, 0) => vec![(StateId::new(i), 1.0)],
            (i, _) => vec![(StateId::new(i + 1), 0.9)],
        })
        .unwrap()
    }

    #[test]
    fn backup_picks_first_maximiser_and_values_lost_mass() {
        let m = chain();
        let mut w = vec![0.0, 0.5, 1.0];
        let mut v = vec![0.0; 3];
        let mut a = vec![0u16; 3];
        m.backup(&mut w.clone(), 0.0, &ConstCellDelta(0.0), Par::Seq, &mut v, Some(&mut a));
        assert_eq!(v, vec![0.45, 0.9, 1.0]);
        assert_eq!(a, vec![1, 1, 0]);
        m.backup(&mut w, 1.0, &ConstCellDelta(0.1), Par::Rayon, &mut v, None);
        assert!((v[0] - (0.45 + 0.1 - 0.1)).abs() < 1e-15);
        assert!(
            (m.expectation(&[0.0, 0.5, 1.0], 1.0, StateId::new(1), InputId::new(1)) - 1.0).abs()
                < 1e-15
        );
    }

    #[test]
    fn rejects_bad_rows() {
        assert!(
            FiniteMdp::from_rows(2, 1, |_, _| vec![(StateId::new(0), 0.7), (StateId::new(1), 0.7)])
                .is_err()
        );
        assert!(FiniteMdp::from_rows(2, 1, |_, _| vec![(StateId::new(5), 0.5)]).is_err());
        assert!(FiniteMdp::from_rows(2, 1, |_, _| vec![(StateId::new(0), f64::NAN)]).is_err());
        assert!(FiniteMdp::from_rows(0, 1, |_, _| vec![]).is_err());
    }

    #[test]
    fn sequential_equals_parallel() {
        let n = 5000;
        let m = FiniteMdp::from_rows(n, 3, |s, u| {
            let i = s.index();
            vec![
                (StateId::new((i * 7 + u.index()) % n), 0.3),
                (StateId::new((i * 13 + 1) % n), 0.6),
            ]
        })
        .unwrap();
        let w: Vec<f64> = (0..n).map(|i| ((i * 31) % 17) as f64 / 17.0).collect();
        let (mut v1, mut v2) = (vec![0.0; n], vec![0.0; n]);
        let (mut a1, mut a2) = (vec![0u16; n], vec![0u16; n]);
        m.backup(&mut w.clone(), 0.0, &ConstCellDelta(0.01), Par::Seq, &mut v1, Some(&mut a1));
        m.backup(&mut w.clone(), 0.0, &ConstCellDelta(0.01), Par::Rayon, &mut v2, Some(&mut a2));
        assert_eq!(v1, v2);
        assert_eq!(a1, a2);
    }
}
