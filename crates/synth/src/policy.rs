//! Stationary policies per DFA state, bit-packed: `⌈log₂ n_inputs⌉` bits per cell.
//!
//! At the paper's scale (3.27·10⁸ cells, 5 inputs) one DFA state's policy takes 3 bits per
//! cell, 123 MB, where a `u16` per cell would take 654 MB.

use gmdp_core::{DfaStateId, InputId, StateId};

use crate::error::SynthError;

/// Bits per entry for `n_inputs` inputs: `⌈log₂ n_inputs⌉` (0 for a single input).
pub fn bits_per_input(n_inputs: usize) -> u32 {
    if n_inputs <= 1 { 0 } else { usize::BITS - (n_inputs - 1).leading_zeros() }
}

/// A packed array of input indices, one per cell.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct PackedInputs {
    n_cells: usize,
    bits: u32,
    words: Vec<u64>,
}

impl PackedInputs {
    /// All entries 0 (the first input).
    pub fn zeros(n_cells: usize, n_inputs: usize) -> Self {
        let bits = bits_per_input(n_inputs);
        let n_words = (n_cells as u64 * bits as u64).div_ceil(64) as usize;
        Self { n_cells, bits, words: vec![0; n_words] }
    }

    /// From stored words (e.g. a saved policy).
    ///
    /// # Panics
    /// If the number of words does not match `n_cells` and `n_inputs`.
    pub fn from_words(n_cells: usize, n_inputs: usize, words: Vec<u64>) -> Self {
        let bits = bits_per_input(n_inputs);
        let n_words = (n_cells as u64 * bits as u64).div_ceil(64) as usize;
        assert_eq!(words.len(), n_words, "packed policy: word count");
        Self { n_cells, bits, words }
    }

    /// From stored words, checked: the word count must match, every entry must be an input
    /// index below `n_inputs` and the padding bits after the last entry must be 0, so that a
    /// damaged or crafted table is refused here rather than met by the controller. `table` is
    /// the DFA state the table belongs to (for the error).
    ///
    /// # Errors
    /// [`SynthError::SizeMismatch`] for a wrong word count, [`SynthError::InvalidPolicy`] for
    /// an entry out of range or set padding bits (reported as the cell after the last).
    pub fn try_from_words(
        n_cells: usize,
        n_inputs: usize,
        words: Vec<u64>,
        table: usize,
    ) -> Result<Self, SynthError> {
        let bits = bits_per_input(n_inputs);
        let n_words = (n_cells as u64 * bits as u64).div_ceil(64) as usize;
        if words.len() != n_words {
            return Err(SynthError::SizeMismatch {
                field: "packed policy words",
                expected: n_words,
                got: words.len(),
            });
        }
        let invalid =
            |cell: usize, entry: u32| SynthError::InvalidPolicy { table, cell, entry, n_inputs };
        if n_inputs == 0 {
            return match n_cells {
                0 => Ok(Self { n_cells, bits, words }),
                _ => Err(invalid(0, 0)),
            };
        }
        // Entries ≥ n_inputs are possible only when n_inputs is not a power of two.
        if !n_inputs.is_power_of_two() {
            for cell in 0..n_cells {
                let entry = get_bits(&words, bits, cell);
                if entry as usize >= n_inputs {
                    return Err(invalid(cell, entry));
                }
            }
        }
        let used = n_cells as u64 * bits as u64;
        if !used.is_multiple_of(64) {
            let last = words[words.len() - 1];
            let padding = last >> (used % 64);
            if padding != 0 {
                return Err(invalid(n_cells, padding as u32));
            }
        }
        Ok(Self { n_cells, bits, words })
    }

    /// Number of cells.
    pub fn len(&self) -> usize {
        self.n_cells
    }

    /// Whether there are no cells.
    pub fn is_empty(&self) -> bool {
        self.n_cells == 0
    }

    /// Bits per entry.
    pub fn bits(&self) -> u32 {
        self.bits
    }

    /// The packed words (little-endian bit order: entry `k` starts at bit `k · bits`).
    pub fn words(&self) -> &[u64] {
        &self.words
    }

    pub(crate) fn words_mut(&mut self) -> &mut [u64] {
        &mut self.words
    }

    /// Entry `cell`.
    #[inline]
    pub fn get(&self, cell: usize) -> u32 {
        assert!(cell < self.n_cells, "cell {cell} out of range");
        get_bits(&self.words, self.bits, cell)
    }

    /// Sets entry `cell` (the value must fit in `bits`).
    #[inline]
    pub fn set(&mut self, cell: usize, value: u32) {
        assert!(cell < self.n_cells, "cell {cell} out of range");
        set_bits(&mut self.words, self.bits, cell, value)
    }

    /// Bytes of storage.
    pub fn bytes(&self) -> u64 {
        self.words.len() as u64 * 8
    }
}

/// Entry `k` of a packed slice with `bits` bits per entry (`k` relative to the slice start).
#[inline]
pub(crate) fn get_bits(words: &[u64], bits: u32, k: usize) -> u32 {
    if bits == 0 {
        return 0;
    }
    let bit = k as u64 * bits as u64;
    let (w, off) = ((bit / 64) as usize, (bit % 64) as u32);
    let mask = (1u64 << bits) - 1;
    let mut v = words[w] >> off;
    if off + bits > 64 {
        v |= words[w + 1] << (64 - off);
    }
    (v & mask) as u32
}

/// Sets entry `k` of a packed slice.
#[inline]
pub(crate) fn set_bits(words: &mut [u64], bits: u32, k: usize, value: u32) {
    if bits == 0 {
        return;
    }
    let mask = (1u64 << bits) - 1;
    debug_assert!((value as u64) <= mask, "value {value} does not fit in {bits} bits");
    let v = value as u64 & mask;
    let bit = k as u64 * bits as u64;
    let (w, off) = ((bit / 64) as usize, (bit % 64) as u32);
    words[w] = (words[w] & !(mask << off)) | (v << off);
    if off + bits > 64 {
        let hi = off + bits - 64;
        let hi_mask = (1u64 << hi) - 1;
        words[w + 1] = (words[w + 1] & !hi_mask) | (v >> (64 - off));
    }
}

/// A stationary policy of the DFA product: one input per (active DFA state, cell).
///
/// DFA states without a table (accepting, sink, unreachable) have no decision to make.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Policy {
    n_cells: usize,
    n_inputs: usize,
    tables: Vec<Option<PackedInputs>>,
}

impl Policy {
    /// A policy with a zero table for each DFA state marked in `has_table`.
    pub fn zeros(n_cells: usize, n_inputs: usize, has_table: &[bool]) -> Self {
        let tables =
            has_table.iter().map(|&t| t.then(|| PackedInputs::zeros(n_cells, n_inputs))).collect();
        Self { n_cells, n_inputs, tables }
    }

    /// From stored tables (index = DFA state).
    ///
    /// # Panics
    /// If a table does not have `n_cells` entries of `bits_per_input(n_inputs)` bits.
    pub fn from_tables(n_cells: usize, n_inputs: usize, tables: Vec<Option<PackedInputs>>) -> Self {
        for t in tables.iter().flatten() {
            assert_eq!(t.len(), n_cells, "policy table length");
            assert_eq!(t.bits(), bits_per_input(n_inputs), "policy table bits");
        }
        Self { n_cells, n_inputs, tables }
    }

    /// From stored tables (index = DFA state), checked: every table must have `n_cells`
    /// entries of `bits_per_input(n_inputs)` bits (build them with
    /// [`PackedInputs::try_from_words`], which checks the entries).
    ///
    /// # Errors
    /// [`SynthError::SizeMismatch`] when a table's shape differs.
    pub fn try_from_tables(
        n_cells: usize,
        n_inputs: usize,
        tables: Vec<Option<PackedInputs>>,
    ) -> Result<Self, SynthError> {
        for t in tables.iter().flatten() {
            if t.len() != n_cells {
                return Err(SynthError::SizeMismatch {
                    field: "policy table cells",
                    expected: n_cells,
                    got: t.len(),
                });
            }
            if t.bits() != bits_per_input(n_inputs) {
                return Err(SynthError::SizeMismatch {
                    field: "policy table bits per entry",
                    expected: bits_per_input(n_inputs) as usize,
                    got: t.bits() as usize,
                });
            }
        }
        Ok(Self { n_cells, n_inputs, tables })
    }

    /// Number of cells.
    pub fn n_cells(&self) -> usize {
        self.n_cells
    }

    /// Number of inputs.
    pub fn n_inputs(&self) -> usize {
        self.n_inputs
    }

    /// Number of DFA states (with or without a table).
    pub fn n_dfa_states(&self) -> usize {
        self.tables.len()
    }

    /// The input at `(q, cell)`, `None` when `q` has no decision to make.
    #[inline]
    pub fn input(&self, q: DfaStateId, cell: StateId) -> Option<InputId> {
        self.tables[q.index()].as_ref().map(|t| InputId::from_raw(t.get(cell.index())))
    }

    /// The table of `q`.
    pub fn table(&self, q: DfaStateId) -> Option<&PackedInputs> {
        self.tables[q.index()].as_ref()
    }

    pub(crate) fn table_mut(&mut self, q: DfaStateId) -> Option<&mut PackedInputs> {
        self.tables[q.index()].as_mut()
    }

    /// The policy that follows `self` wherever the lower bound `values` of `self` is positive
    /// and `fallback` (e.g. the nominal, δ = 0 policy) wherever it is 0.
    ///
    /// Soundness: the bound `V(q, x) ≤ P(ψ | q, x)` is proved by induction over the backups
    /// `V(q, x) ≤ E_{π(q, x)}[W_q] − δ(x, π(q, x))`; a state with `V(q, x) = 0` claims nothing, so
    /// any input may be applied there without weakening the bound anywhere else (successors with
    /// value 0 contribute 0 to every expectation). The fallback only makes the controller behave
    /// sensibly where no robust guarantee exists.
    ///
    /// # Panics
    /// If the two policies or the values do not have the same shape (caller bug).
    pub fn with_fallback(&self, values: &crate::value::ValueField, fallback: &Policy) -> Policy {
        assert_eq!(self.n_cells, fallback.n_cells, "policy cells");
        assert_eq!(self.n_cells, values.n_cells(), "value cells");
        assert_eq!(self.n_inputs, fallback.n_inputs, "policy inputs");
        assert_eq!(self.tables.len(), fallback.tables.len(), "policy DFA states");
        let mut out = self.clone();
        for (q, table) in out.tables.iter_mut().enumerate() {
            let (Some(table), Some(fb)) = (table.as_mut(), fallback.tables[q].as_ref()) else {
                continue;
            };
            let q = DfaStateId::new(q);
            for cell in 0..self.n_cells {
                if !(values.get(q, StateId::new(cell)) > 0.0) {
                    table.set(cell, fb.get(cell));
                }
            }
        }
        out
    }

    /// Bytes of storage.
    pub fn bytes(&self) -> u64 {
        self.tables.iter().flatten().map(PackedInputs::bytes).sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn bit_widths() {
        assert_eq!(bits_per_input(1), 0);
        assert_eq!(bits_per_input(2), 1);
        assert_eq!(bits_per_input(5), 3);
        assert_eq!(bits_per_input(8), 3);
        assert_eq!(bits_per_input(9), 4);
        assert_eq!(bits_per_input(65_536), 16);
        // The paper's scale: 3 bits per cell.
        assert_eq!(PackedInputs::zeros(327_000_000, 5).bytes(), 122_625_000);
    }

    #[test]
    fn checked_tables_refuse_out_of_range_entries_and_padding() {
        // 5 inputs, 3 bits: 0b111 = 7 is not an input.
        let mut p = PackedInputs::zeros(10, 5);
        p.set(3, 4);
        assert!(PackedInputs::try_from_words(10, 5, p.words().to_vec(), 2).is_ok());
        let e = PackedInputs::try_from_words(10, 5, vec![u64::MAX], 2).unwrap_err();
        assert_eq!(e, SynthError::InvalidPolicy { table: 2, cell: 0, entry: 7, n_inputs: 5 });
        // Words of 0xFF: entry 2 (bits 6..9) is 0b011 = 3 < 5, entry 0 is 7.
        let e = PackedInputs::try_from_words(10, 5, vec![0xFF], 1).unwrap_err();
        assert!(e.to_string().contains("holds input 7"), "{e}");
        // Four inputs fill their bits: only the padding can be wrong (20 of 64 bits used).
        assert!(PackedInputs::try_from_words(10, 4, vec![(1 << 20) - 1], 0).is_ok());
        let e = PackedInputs::try_from_words(10, 4, vec![1 << 20], 0).unwrap_err();
        assert!(matches!(e, SynthError::InvalidPolicy { cell: 10, .. }), "{e}");
        // Word count.
        let e = PackedInputs::try_from_words(10, 5, vec![0, 0], 0).unwrap_err();
        assert!(matches!(e, SynthError::SizeMismatch { expected: 1, got: 2, .. }), "{e}");
        // Tables of the wrong shape.
        let e = Policy::try_from_tables(11, 5, vec![Some(p)]).unwrap_err();
        assert!(matches!(e, SynthError::SizeMismatch { expected: 11, got: 10, .. }), "{e}");
    }

    proptest! {
        /// Packing is a bijection: what is set is read back, neighbours are untouched.
        #[test]
        fn packed_round_trip(n_inputs in 1usize..70, values in prop::collection::vec(any::<u32>(), 1..300)) {
            let n = values.len();
            let mut p = PackedInputs::zeros(n, n_inputs);
            let vals: Vec<u32> = values.iter().map(|v| v % n_inputs as u32).collect();
            for (k, &v) in vals.iter().enumerate() {
                p.set(k, v);
            }
            for (k, &v) in vals.iter().enumerate() {
                prop_assert_eq!(p.get(k), v);
            }
            // Overwrite in reverse order with shifted values.
            for (k, &v) in vals.iter().enumerate().rev() {
                p.set(k, (v + 1) % n_inputs as u32);
            }
            for (k, &v) in vals.iter().enumerate() {
                prop_assert_eq!(p.get(k), (v + 1) % n_inputs as u32);
            }
            let q = PackedInputs::from_words(n, n_inputs, p.words().to_vec());
            prop_assert_eq!(&q, &p);
            let checked = PackedInputs::try_from_words(n, n_inputs, p.words().to_vec(), 0).unwrap();
            prop_assert_eq!(checked, p);
        }
    }
}
