//! How a finite abstraction meets the continuous world: labels and cell lookup.
//!
//! Synthesis needs, for every cell, the letters (sets of atomic propositions) that are
//! possible there under the output error ε ([`Labelling`]); refinement needs to map a
//! concrete point to a cell ([`CellLocator`]). Both are traits so that synthesis never
//! depends on a particular grid, and so that a labelling can be stored compactly or computed
//! on the fly from the geometry.

use crate::ids::StateId;

/// A letter: a set of atomic propositions as a bitmask (bit `k` = proposition `k`; ≤ 32).
pub type Letter = u32;

/// Index into [`Labelling::letter_sets`].
pub type LetterSetId = u16;

/// Which letters are possible at each cell of a finite model.
///
/// A letter is possible at a cell when every proposition in it holds somewhere in the
/// ε-neighbourhood of the cell's outputs and every proposition not in it fails somewhere
/// there (the robust labelling of the reference toolbox). Cells with the same set of possible
/// letters share one entry of [`Labelling::letter_sets`].
pub trait Labelling: Sync {
    /// Number of cells.
    fn n_states(&self) -> usize;

    /// The atomic propositions, in bit order.
    fn propositions(&self) -> &[String];

    /// The distinct sets of possible letters; each set is non-empty and sorted.
    fn letter_sets(&self) -> &[Vec<Letter>];

    /// The letter set possible at `state`.
    fn letter_set_of(&self, state: StateId) -> LetterSetId;

    /// Writes `letter_set_of` for `first, first + 1, …` into `out` (override for speed).
    fn fill_letter_sets(&self, first: StateId, out: &mut [LetterSetId]) {
        for (k, o) in out.iter_mut().enumerate() {
            *o = self.letter_set_of(StateId::new(first.index() + k));
        }
    }
}

/// A stored labelling: one [`LetterSetId`] per cell.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LabelTable {
    propositions: Vec<String>,
    letter_sets: Vec<Vec<Letter>>,
    per_state: Vec<LetterSetId>,
}

impl LabelTable {
    /// Builds the table from the possible letters of each cell (deduplicated into sets).
    ///
    /// # Panics
    /// If a cell has no possible letter, or there are more than 32 propositions or more than
    /// 65 536 distinct sets (caller bugs).
    pub fn from_cells(
        propositions: Vec<String>,
        cells: impl IntoIterator<Item = Vec<Letter>>,
    ) -> Self {
        assert!(propositions.len() <= 32, "at most 32 atomic propositions");
        let mut letter_sets: Vec<Vec<Letter>> = Vec::new();
        let mut index = std::collections::BTreeMap::<Vec<Letter>, LetterSetId>::new();
        let mut per_state = Vec::new();
        for mut letters in cells {
            letters.sort_unstable();
            letters.dedup();
            assert!(!letters.is_empty(), "a cell without any possible letter");
            let id = *index.entry(letters.clone()).or_insert_with(|| {
                letter_sets.push(letters);
                LetterSetId::try_from(letter_sets.len() - 1).expect("more than 65536 letter sets")
            });
            per_state.push(id);
        }
        Self { propositions, letter_sets, per_state }
    }
}

impl Labelling for LabelTable {
    fn n_states(&self) -> usize {
        self.per_state.len()
    }
    fn propositions(&self) -> &[String] {
        &self.propositions
    }
    fn letter_sets(&self) -> &[Vec<Letter>] {
        &self.letter_sets
    }
    fn letter_set_of(&self, state: StateId) -> LetterSetId {
        self.per_state[state.index()]
    }
    fn fill_letter_sets(&self, first: StateId, out: &mut [LetterSetId]) {
        out.copy_from_slice(&self.per_state[first.index()..first.index() + out.len()]);
    }
}

/// Maps continuous points to the cells of a finite abstraction.
pub trait CellLocator: Sync {
    /// Dimension of the points.
    fn dim(&self) -> usize;

    /// Number of cells.
    fn n_cells(&self) -> usize;

    /// The cell whose (half-open) box contains `point`, if any.
    fn containing_cell(&self, point: &[f64]) -> Option<StateId>;

    /// The representative point (centre) of `cell`.
    fn cell_centre(&self, cell: StateId, out: &mut [f64]);

    /// Appends every cell whose centre `c` satisfies `|c_i − point_i| ≤ half_widths[i]` on
    /// every axis (a box around the point, e.g. the bounding box of an ε-ellipsoid; the
    /// caller filters by its exact norm).
    fn cells_with_centre_in_box(&self, point: &[f64], half_widths: &[f64], out: &mut Vec<StateId>);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn label_table_deduplicates_sets() {
        let t = LabelTable::from_cells(
            vec!["a".into(), "b".into()],
            vec![vec![0], vec![1, 0], vec![0, 1], vec![2]],
        );
        assert_eq!(t.letter_sets().len(), 3);
        assert_eq!(t.letter_set_of(StateId::new(1)), t.letter_set_of(StateId::new(2)));
        assert_eq!(t.letter_sets()[t.letter_set_of(StateId::new(1)) as usize], vec![0, 1]);
        let mut out = [0; 2];
        t.fill_letter_sets(StateId::new(2), &mut out);
        assert_eq!(out, [t.letter_set_of(StateId::new(2)), t.letter_set_of(StateId::new(3))]);
    }
}
