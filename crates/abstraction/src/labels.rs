//! ε-labels: per cell the set of letters that are possible under the output error ε.
//!
//! A letter (set of atomic propositions) is possible at a cell with centre `x̂` (output
//! `ŷ = C x̂`, here a selection of state axes) when every proposition in it holds somewhere
//! within ε of `ŷ` (`ŷ ∈ P ⊕ B_ε`) and every proposition not in it fails somewhere within ε
//! (`ŷ ∉ P ⊖ B_ε`), the robust labelling of the reference toolbox. `B_ε` is the ∞-norm box
//! `[−ε, ε]^{n_y}` (as the toolbox does; a superset of the 2-norm ball) or the 2-norm ball;
//! boundaries are inclusive. With [`LabelFaces::Interior`] the faces of a region that lie on
//! the boundary of the output domain are not shrunk (nothing exists beyond the domain).
//!
//! Storage is compact and geometric: per proposition and output axis one distance and one
//! flag per grid index (`O(Σ nᵢ)` memory); a cell's letter set is computed on the fly as a
//! base-3 code (per proposition: only in, only out, or both), so at most 3¹⁰ sets for ≤ 10
//! propositions.

use gmdp_core::{AxisBox, Faces, LabelTable, Labelling, Letter, LetterSetId, StateId};

use crate::error::{Result, invalid};
use crate::grid::Grid;

/// The ball that grows and shrinks the regions.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LabelNorm {
    /// The ∞-norm box `[−ε, ε]^{n_y}` (the reference toolbox).
    Inf,
    /// The Euclidean ball of radius ε (the relation's output bound `‖y − ŷ‖₂ ≤ ε`).
    Euclidean,
}

/// Which faces of the regions are shrunk.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LabelFaces {
    /// Every face.
    All,
    /// Faces on the boundary of the output domain stay.
    Interior,
}

/// The ε-labelling of a grid (see the module docs).
#[derive(Clone, Debug)]
pub struct EpsLabelling {
    grid: Grid,
    output_axes: Vec<usize>,
    propositions: Vec<String>,
    epsilon: f64,
    norm: LabelNorm,
    /// `dist[p][k][i]`: distance of centre `i` of output axis `k` to region `p`'s interval.
    dist: Vec<Vec<Vec<f64>>>,
    /// `inside_shrunk[p][k][i]`: centre `i` of output axis `k` lies in the shrunk interval.
    inside_shrunk: Vec<Vec<Vec<bool>>>,
    /// Whether the shrunk region is empty (then every cell may be outside).
    shrunk_empty: Vec<bool>,
    letter_sets: Vec<Vec<Letter>>,
    /// Per grid axis and index: bit p = "within ε of region p on this axis" (∞-norm) and
    /// bit p = "inside the shrunk region p on this axis"; all ones on non-output axes.
    grown_bits: Vec<Vec<u32>>,
    shrunk_bits: Vec<Vec<u32>>,
    /// Letter-set code of `(grown, shrunk)` masks, indexed `grown | shrunk << n_props`.
    code_table: Vec<LetterSetId>,
}

impl EpsLabelling {
    /// The labelling of `grid` for `regions` (name, box over the output axes).
    ///
    /// `output_axes` selects the state axes that form the output (`C` a selection matrix).
    /// At most 10 propositions.
    pub fn new(
        grid: &Grid,
        output_axes: Vec<usize>,
        regions: Vec<(String, AxisBox)>,
        epsilon: f64,
        norm: LabelNorm,
        faces: LabelFaces,
    ) -> Result<Self> {
        if !(epsilon >= 0.0) || !epsilon.is_finite() {
            return Err(invalid("epsilon", format!("{epsilon} is not a finite number ≥ 0")));
        }
        if regions.len() > 10 {
            return Err(invalid("regions", format!("{} propositions; at most 10", regions.len())));
        }
        if output_axes.is_empty() || output_axes.iter().any(|&a| a >= grid.dim()) {
            return Err(invalid(
                "output axes",
                format!("{output_axes:?} for a {}-D grid", grid.dim()),
            ));
        }
        let out_domain = grid.domain().project(&output_axes);
        let mut dist: Vec<Vec<Vec<f64>>> = Vec::new();
        let mut inside_shrunk: Vec<Vec<Vec<bool>>> = Vec::new();
        let mut shrunk_empty = Vec::new();
        let mut propositions = Vec::new();
        for (name, region) in regions {
            if region.dim() != output_axes.len() {
                return Err(invalid(
                    "regions",
                    format!(
                        "region '{name}' has dimension {}, the output {}",
                        region.dim(),
                        output_axes.len()
                    ),
                ));
            }
            let shrunk = match faces {
                LabelFaces::All => region.shrink(epsilon, Faces::All),
                LabelFaces::Interior => region.shrink(epsilon, Faces::Interior(&out_domain)),
            };
            let mut dp: Vec<Vec<f64>> = Vec::new();
            let mut sp = Vec::new();
            for (k, &axis) in output_axes.iter().enumerate() {
                let (lo, hi) = region.interval(k);
                let centres = grid.axis_centres(axis);
                dp.push(centres.iter().map(|&c| (lo - c).max(c - hi).max(0.0)).collect());
                sp.push(match &shrunk {
                    Some(s) => {
                        let (a, b) = s.interval(k);
                        centres.iter().map(|&c| a <= c && c <= b).collect()
                    }
                    None => vec![false; centres.len()],
                });
            }
            dist.push(dp);
            inside_shrunk.push(sp);
            shrunk_empty.push(shrunk.is_none());
            propositions.push(name);
        }
        let n_props = propositions.len();
        let n_codes = 3usize.pow(n_props as u32);
        let letter_sets = (0..n_codes).map(|code| letters_of_code(code, n_props)).collect();
        let all = if n_props == 0 { 0 } else { u32::MAX >> (32 - n_props) };
        let mut grown_bits: Vec<Vec<u32>> = grid.counts().iter().map(|&n| vec![all; n]).collect();
        let mut shrunk_bits = grown_bits.clone();
        for (k, &axis) in output_axes.iter().enumerate() {
            for i in 0..grid.counts()[axis] {
                let (mut g, mut sh) = (0u32, 0u32);
                for p in 0..n_props {
                    if dist[p][k][i] <= epsilon {
                        g |= 1 << p;
                    }
                    if !shrunk_empty[p] && inside_shrunk[p][k][i] {
                        sh |= 1 << p;
                    }
                }
                grown_bits[axis][i] &= g;
                shrunk_bits[axis][i] &= sh;
            }
        }
        let code_table = (0..(1usize << (2 * n_props)))
            .map(|m| {
                let (grown, shrunk) = (m & ((1 << n_props) - 1), m >> n_props);
                let mut code = 0usize;
                for p in (0..n_props).rev() {
                    let digit = match (grown >> p & 1 == 1, shrunk >> p & 1 == 1) {
                        (true, true) => 0,
                        (false, _) => 1,
                        (true, false) => 2,
                    };
                    code = code * 3 + digit;
                }
                code as LetterSetId
            })
            .collect();
        Ok(Self {
            grid: grid.clone(),
            output_axes,
            propositions,
            epsilon,
            norm,
            dist,
            inside_shrunk,
            shrunk_empty,
            letter_sets,
            grown_bits,
            shrunk_bits,
            code_table,
        })
    }

    /// ε.
    pub fn epsilon(&self) -> f64 {
        self.epsilon
    }

    /// The norm of the ball.
    pub fn norm(&self) -> LabelNorm {
        self.norm
    }

    /// Whether proposition `p` may hold / may fail at the cell with multi-index `multi`.
    pub fn status(&self, p: usize, multi: &[usize]) -> (bool, bool) {
        let dp = &self.dist[p];
        let can_in = match self.norm {
            LabelNorm::Inf => {
                self.output_axes.iter().enumerate().all(|(k, &a)| dp[k][multi[a]] <= self.epsilon)
            }
            LabelNorm::Euclidean => {
                let s: f64 = self
                    .output_axes
                    .iter()
                    .enumerate()
                    .map(|(k, &a)| dp[k][multi[a]].powi(2))
                    .sum();
                s <= self.epsilon * self.epsilon
            }
        };
        let in_shrunk = !self.shrunk_empty[p]
            && self
                .output_axes
                .iter()
                .enumerate()
                .all(|(k, &a)| self.inside_shrunk[p][k][multi[a]]);
        (can_in, !in_shrunk)
    }

    /// `(grown, shrunk)` masks of a cell; the Euclidean norm recomputes `grown`.
    #[inline]
    fn masks(&self, multi: &[usize]) -> (u32, u32) {
        let mut shrunk = u32::MAX;
        for (a, &i) in multi.iter().enumerate() {
            shrunk &= self.shrunk_bits[a][i];
        }
        let grown = match self.norm {
            LabelNorm::Inf => {
                let mut g = u32::MAX;
                for (a, &i) in multi.iter().enumerate() {
                    g &= self.grown_bits[a][i];
                }
                g
            }
            LabelNorm::Euclidean => {
                let mut g = 0u32;
                for p in 0..self.propositions.len() {
                    if self.status(p, multi).0 {
                        g |= 1 << p;
                    }
                }
                g
            }
        };
        let all = if self.propositions.is_empty() {
            0
        } else {
            u32::MAX >> (32 - self.propositions.len())
        };
        (grown & all, shrunk & all)
    }

    #[inline]
    fn code(&self, multi: &[usize]) -> usize {
        let (g, s) = self.masks(multi);
        self.code_table[(g | s << self.propositions.len()) as usize] as usize
    }

    /// The possible letters at `cell`.
    pub fn possible_letters(&self, cell: StateId) -> &[Letter] {
        &self.letter_sets[self.letter_set_of(cell) as usize]
    }

    /// A stored table with the same sets per cell (for small grids and exports).
    pub fn to_table(&self) -> LabelTable {
        LabelTable::from_cells(
            self.propositions.clone(),
            (0..self.grid.n_cells()).map(|s| self.possible_letters(StateId::new(s)).to_vec()),
        )
    }
}

/// Letters compatible with a base-3 code (digit p: 0 = p holds, 1 = p fails, 2 = either).
fn letters_of_code(code: usize, n_props: usize) -> Vec<Letter> {
    let mut letters = vec![0 as Letter];
    let mut c = code;
    for p in 0..n_props {
        let digit = c % 3;
        c /= 3;
        let bit = 1 << p;
        letters = match digit {
            0 => letters.into_iter().map(|l| l | bit).collect(),
            1 => letters,
            _ => letters.iter().flat_map(|&l| [l, l | bit]).collect(),
        };
    }
    letters.sort_unstable();
    letters
}

impl Labelling for EpsLabelling {
    fn n_states(&self) -> usize {
        self.grid.n_cells()
    }

    fn propositions(&self) -> &[String] {
        &self.propositions
    }

    fn letter_sets(&self) -> &[Vec<Letter>] {
        &self.letter_sets
    }

    fn letter_set_of(&self, state: StateId) -> LetterSetId {
        let mut multi = vec![0; self.grid.dim()];
        self.grid.multi_index(state, &mut multi);
        self.code(&multi) as LetterSetId
    }

    fn fill_letter_sets(&self, first: StateId, out: &mut [LetterSetId]) {
        let d = self.grid.dim();
        let mut multi = vec![0; d];
        self.grid.multi_index(first, &mut multi);
        let np = self.propositions.len();
        if self.norm == LabelNorm::Inf {
            // The masks of all but the last axis are constant along a run of the last axis.
            let last = d - 1;
            let mut k = 0;
            while k < out.len() {
                let (mut g, mut s) = (u32::MAX, u32::MAX);
                for a in 0..last {
                    g &= self.grown_bits[a][multi[a]];
                    s &= self.shrunk_bits[a][multi[a]];
                }
                let run = (self.grid.counts()[last] - multi[last]).min(out.len() - k);
                let (gl, sl) = (&self.grown_bits[last], &self.shrunk_bits[last]);
                let all = if np == 0 { 0 } else { u32::MAX >> (32 - np) };
                for r in 0..run {
                    let i = multi[last] + r;
                    let m = ((g & gl[i]) & all) | (((s & sl[i]) & all) << np);
                    out[k + r] = self.code_table[m as usize];
                }
                k += run;
                // Advance to the next run.
                multi[last] += run;
                let mut a = last;
                while a > 0 && multi[a] >= self.grid.counts()[a] {
                    multi[a] = 0;
                    a -= 1;
                    multi[a] += 1;
                }
            }
            return;
        }
        for o in out.iter_mut() {
            *o = self.code(&multi) as LetterSetId;
            let mut a = d;
            while a > 0 {
                a -= 1;
                multi[a] += 1;
                if multi[a] < self.grid.counts()[a] {
                    break;
                }
                multi[a] = 0;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use gmdp_core::CellLocator;
    use proptest::prelude::*;

    fn setup(norm: LabelNorm, faces: LabelFaces, eps: f64) -> EpsLabelling {
        let grid =
            Grid::new(AxisBox::new(vec![0.0, 0.0], vec![4.0, 4.0]).unwrap(), vec![8, 8]).unwrap();
        let regions = vec![
            ("a".to_string(), AxisBox::new(vec![1.0, 1.0], vec![2.0, 2.0]).unwrap()),
            ("b".to_string(), AxisBox::new(vec![0.0, 0.0], vec![4.0, 1.0]).unwrap()),
        ];
        EpsLabelling::new(&grid, vec![0, 1], regions, eps, norm, faces).unwrap()
    }

    #[test]
    fn zero_epsilon_gives_the_deterministic_letter() {
        let l = setup(LabelNorm::Inf, LabelFaces::All, 0.0);
        let grid =
            Grid::new(AxisBox::new(vec![0.0, 0.0], vec![4.0, 4.0]).unwrap(), vec![8, 8]).unwrap();
        for s in 0..64 {
            let mut c = [0.0; 2];
            grid.cell_centre(StateId::new(s), &mut c);
            let in_a = (1.0..=2.0).contains(&c[0]) && (1.0..=2.0).contains(&c[1]);
            let in_b = c[1] <= 1.0;
            let want = (in_a as Letter) | ((in_b as Letter) << 1);
            assert_eq!(l.possible_letters(StateId::new(s)), &[want], "cell {s} at {c:?}");
        }
        let mut out = vec![0; 64];
        l.fill_letter_sets(StateId::new(0), &mut out);
        assert!((0..64).all(|s| out[s] == l.letter_set_of(StateId::new(s))));
    }

    #[test]
    fn interior_faces_keep_domain_boundary() {
        // Centre (0.25, 0.25) lies in b; with ε = 0.3 and all faces it may be outside b
        // (b shrunk loses the strip near y = 0), with interior faces it may not.
        let all = setup(LabelNorm::Inf, LabelFaces::All, 0.3);
        let int = setup(LabelNorm::Inf, LabelFaces::Interior, 0.3);
        let cell = StateId::new(0);
        assert!(all.possible_letters(cell).contains(&0));
        assert!(!int.possible_letters(cell).iter().any(|l| l & 2 == 0));
    }

    #[test]
    fn euclidean_ball_is_smaller_than_the_box() {
        // Centre (2.25, 2.25): the ∞-distance to a is 0.25, the 2-distance 0.354.
        let inf = setup(LabelNorm::Inf, LabelFaces::All, 0.3);
        let two = setup(LabelNorm::Euclidean, LabelFaces::All, 0.3);
        let grid =
            Grid::new(AxisBox::new(vec![0.0, 0.0], vec![4.0, 4.0]).unwrap(), vec![8, 8]).unwrap();
        let cell = grid.cell_id(&[4, 4]);
        assert!(inf.possible_letters(cell).contains(&1));
        assert!(!two.possible_letters(cell).contains(&1));
    }

    proptest! {
        /// The run-wise `fill_letter_sets` equals the per-cell definition (`status`), on a grid
        /// with an axis that is not an output.
        #[test]
        fn fill_matches_definition(first in 0usize..150, len in 0usize..150, eps in 0.0f64..0.8, two in proptest::bool::ANY) {
            let grid = Grid::new(AxisBox::new(vec![0.0, 0.0, -1.0], vec![4.0, 4.0, 1.0]).unwrap(), vec![5, 6, 5]).unwrap();
            let regions = vec![
                ("a".to_string(), AxisBox::new(vec![1.0, 1.0], vec![2.0, 2.5]).unwrap()),
                ("b".to_string(), AxisBox::new(vec![0.0, 0.0], vec![4.0, 1.0]).unwrap()),
                ("c".to_string(), AxisBox::new(vec![3.0, 3.0], vec![3.2, 3.1]).unwrap()),
            ];
            let norm = if two { LabelNorm::Euclidean } else { LabelNorm::Inf };
            let l = EpsLabelling::new(&grid, vec![1, 0], regions, eps, norm, LabelFaces::Interior).unwrap();
            let len = len.min(150 - first);
            let mut out = vec![0; len];
            l.fill_letter_sets(StateId::new(first), &mut out);
            let mut multi = [0; 3];
            for k in 0..len {
                let s = StateId::new(first + k);
                prop_assert_eq!(out[k], l.letter_set_of(s));
                grid.multi_index(s, &mut multi);
                let letters = &l.letter_sets()[out[k] as usize];
                for p in 0..3 {
                    let (can_in, can_out) = l.status(p, &multi);
                    prop_assert_eq!(letters.iter().any(|x| x >> p & 1 == 1), can_in);
                    prop_assert_eq!(letters.iter().any(|x| x >> p & 1 == 0), can_out);
                }
            }
        }

        /// Growing ε never removes a possible letter; every cell has at least one letter.
        #[test]
        fn letters_grow_with_epsilon(e1 in 0.0f64..1.0, de in 0.0f64..1.0, s in 0usize..64) {
            for norm in [LabelNorm::Inf, LabelNorm::Euclidean] {
                let small = setup(norm, LabelFaces::All, e1);
                let large = setup(norm, LabelFaces::All, e1 + de);
                let a = small.possible_letters(StateId::new(s));
                let b = large.possible_letters(StateId::new(s));
                prop_assert!(!a.is_empty());
                prop_assert!(a.iter().all(|l| b.contains(l)));
            }
        }
    }
}
