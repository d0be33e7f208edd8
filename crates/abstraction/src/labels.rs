//! ε-labels: per cell the set of letters that are possible under the relation's error.
//!
//! A concrete state related to a cell with centre `x̂` lies in the relation's set around it;
//! its output `y` lies within that set's projection around `ŷ = C x̂` (here `C` selects state
//! axes). A letter (set of atomic propositions) is possible at the cell when every
//! proposition in it holds somewhere in that set (`ŷ ∈ P ⊕ B`) and every proposition not in
//! it fails somewhere in it (`ŷ ∉ P ⊖ B`), the robust labelling of the reference toolbox.
//!
//! `B` is a box with a half-width per axis, the **reach** of the relation along that axis:
//! for the gridding relation's ellipsoid `‖x − x̂‖_D ≤ ε` the reach along state axis `i` is
//! `ε √((D⁻¹)_ii)`, the exact half-width of the ellipsoid's projection (tighter than the ε
//! box, and as sound: a box `P` contains the ellipsoid iff its centre lies in `P` shrunk by
//! the reaches). Without a known `D` every reach is ε (the ∞-norm box `[−ε, ε]^{n_y}`, a
//! superset of the 2-norm ball that the relation's output bound `‖y − ŷ‖ ≤ ε` gives). With
//! [`LabelNorm::Euclidean`] a region may also hold only if its Euclidean distance is at most
//! ε (both conditions are necessary for a point of the set, so the test stays sound).
//! Boundaries are inclusive.
//!
//! **The domain.** [`LabelSpec::domain`] adds a proposition "inside the state space" over
//! every grid axis: the concrete state of a cell near the boundary may lie outside the
//! domain although the cell does not (nothing exists beyond the domain in the abstraction,
//! but the concrete state does). With [`LabelFaces::All`] (the sound default) every face of
//! every region moves, domain faces included. [`LabelFaces::Interior`] keeps the faces that
//! lie on the domain boundary in place: a comparison convention (the reference toolbox's
//! habit), NOT a guarantee for a concrete system that fails on leaving the domain.
//!
//! Storage is compact and geometric: per proposition and axis one distance and one flag per
//! grid index (`O(Σ nᵢ)` memory); a cell's letter set is computed on the fly as a base-3 code
//! (per proposition: only in, only out, or both), so at most 3¹⁰ sets for ≤ 10 propositions.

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
    /// Every face (sound).
    All,
    /// Faces on the boundary of the domain stay (a comparison convention: NOT sound when the
    /// concrete system fails on leaving the domain).
    Interior,
}

/// Everything that defines an ε-labelling (see the module docs).
#[derive(Clone, Debug, PartialEq)]
pub struct LabelSpec {
    /// The state axes that form the output `y` (in order).
    pub output_axes: Vec<usize>,
    /// The regions over the output: name and box.
    pub regions: Vec<(String, AxisBox)>,
    /// ε of the relation's output bound.
    pub epsilon: f64,
    /// Per grid axis, the relation's reach (e.g. `ε √((D⁻¹)_ii)`); `None`: ε on every axis.
    pub reach: Option<Vec<f64>>,
    /// The norm of the distance test.
    pub norm: LabelNorm,
    /// Which faces move.
    pub faces: LabelFaces,
    /// The name of a proposition "inside the grid's domain" over every state axis, appended
    /// after the regions; `None`: no such proposition.
    pub domain: Option<String>,
}

impl LabelSpec {
    /// The reference toolbox's labelling: reach ε, no domain proposition.
    pub fn new(
        output_axes: Vec<usize>,
        regions: Vec<(String, AxisBox)>,
        epsilon: f64,
        norm: LabelNorm,
        faces: LabelFaces,
    ) -> Self {
        Self { output_axes, regions, epsilon, reach: None, norm, faces, domain: None }
    }

    /// The same with the relation's reach per grid axis.
    pub fn with_reach(mut self, reach: Vec<f64>) -> Self {
        self.reach = Some(reach);
        self
    }

    /// The same with a domain proposition of this name.
    pub fn with_domain(mut self, name: impl Into<String>) -> Self {
        self.domain = Some(name.into());
        self
    }
}

/// A region's vanishing or covering status under the labelling (for reports).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RegionStatus {
    /// The proposition.
    pub name: String,
    /// No cell can be sure to be inside it (the shrunk region holds no cell centre).
    pub never_certain: bool,
    /// No cell can be sure to be outside it (every cell lies within reach of it).
    pub never_excluded: bool,
}

impl RegionStatus {
    /// A sentence for a result when the region vanishes (no cell is surely inside it, so a
    /// specification that needs to reach it has value 0 everywhere) or covers everything (no
    /// cell is surely outside it); `None` when neither holds.
    pub fn note(&self) -> Option<String> {
        match (self.never_certain, self.never_excluded) {
            (false, false) => None,
            (true, false) => Some(format!(
                "region '{}' vanishes under the labels' reach: no cell is surely inside it (values that need it to hold are 0; a finer grid or a smaller ε may help)",
                self.name
            )),
            (false, true) => Some(format!(
                "region '{}' covers everything under the labels' reach: no cell is surely outside it",
                self.name
            )),
            (true, true) => Some(format!(
                "region '{}' is undecided at every cell under the labels' reach: no cell is surely inside or surely outside it",
                self.name
            )),
        }
    }
}

/// The ε-labelling of a grid (see the module docs).
#[derive(Clone, Debug)]
pub struct EpsLabelling {
    grid: Grid,
    /// Per proposition, the grid axes its box is over (the output axes, or all axes for the
    /// domain).
    prop_axes: Vec<Vec<usize>>,
    /// Per proposition, whether the Euclidean condition applies (regions over the output).
    euclidean_applies: Vec<bool>,
    propositions: Vec<String>,
    /// Whether the last proposition is the domain's.
    has_domain: bool,
    epsilon: f64,
    reach: Vec<f64>,
    reach_from_relation: bool,
    norm: LabelNorm,
    faces: LabelFaces,
    /// `dist[p][k][i]`: distance of centre `i` of axis `prop_axes[p][k]` to region `p`'s
    /// interval.
    dist: Vec<Vec<Vec<f64>>>,
    /// `inside_shrunk[p][k][i]`: centre `i` of axis `prop_axes[p][k]` lies in the shrunk
    /// interval.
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
    /// The labelling of `grid` for `regions` (name, box over the output axes), with reach ε
    /// on every axis and no domain proposition ([`EpsLabelling::from_spec`] for the rest).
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
        Self::from_spec(grid, LabelSpec::new(output_axes, regions, epsilon, norm, faces))
    }

    /// The labelling of `grid` under `spec` (see the module docs). At most 10 propositions,
    /// the domain proposition included.
    pub fn from_spec(grid: &Grid, spec: LabelSpec) -> Result<Self> {
        let LabelSpec { output_axes, regions, epsilon, reach, norm, faces, domain } = spec;
        if !(epsilon >= 0.0) || !epsilon.is_finite() {
            return Err(invalid("epsilon", format!("{epsilon} is not a finite number ≥ 0")));
        }
        let has_domain = domain.is_some();
        let n_props = regions.len() + usize::from(has_domain);
        if n_props > 10 {
            return Err(invalid("regions", format!("{n_props} propositions; at most 10")));
        }
        if output_axes.is_empty() || output_axes.iter().any(|&a| a >= grid.dim()) {
            return Err(invalid(
                "output axes",
                format!("{output_axes:?} for a {}-D grid", grid.dim()),
            ));
        }
        let reach_from_relation = reach.is_some();
        let reach = match reach {
            Some(r) => {
                if r.len() != grid.dim() || r.iter().any(|v| !(v.is_finite() && *v >= 0.0)) {
                    return Err(invalid(
                        "reach",
                        format!(
                            "{r:?}: one finite value ≥ 0 per axis of the {}-D grid",
                            grid.dim()
                        ),
                    ));
                }
                r
            }
            None => vec![epsilon; grid.dim()],
        };
        let mut boxes: Vec<(String, Vec<usize>, AxisBox, bool)> = Vec::with_capacity(n_props);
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
            boxes.push((name, output_axes.clone(), region, true));
        }
        if let Some(name) = domain {
            if boxes.iter().any(|b| b.0 == name) {
                return Err(invalid("domain", format!("'{name}' is already a region")));
            }
            boxes.push((name, (0..grid.dim()).collect(), grid.domain().clone(), false));
        }
        let mut dist: Vec<Vec<Vec<f64>>> = Vec::new();
        let mut inside_shrunk: Vec<Vec<Vec<bool>>> = Vec::new();
        let mut shrunk_empty = Vec::new();
        let mut propositions = Vec::new();
        let mut prop_axes = Vec::new();
        let mut euclidean_applies = Vec::new();
        for (name, axes, region, on_output) in boxes {
            let eps: Vec<f64> = axes.iter().map(|&a| reach[a]).collect();
            let domain_box = grid.domain().project(&axes);
            let shrunk = match faces {
                LabelFaces::All => region.shrink_per_axis(&eps, Faces::All),
                LabelFaces::Interior => region.shrink_per_axis(&eps, Faces::Interior(&domain_box)),
            };
            let mut dp: Vec<Vec<f64>> = Vec::new();
            let mut sp = Vec::new();
            for (k, &axis) in axes.iter().enumerate() {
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
            prop_axes.push(axes);
            euclidean_applies.push(on_output);
        }
        let n_props = propositions.len();
        let n_codes = 3usize.pow(n_props as u32);
        let letter_sets = (0..n_codes).map(|code| letters_of_code(code, n_props)).collect();
        let all = if n_props == 0 { 0 } else { u32::MAX >> (32 - n_props) };
        let mut grown_bits: Vec<Vec<u32>> = grid.counts().iter().map(|&n| vec![all; n]).collect();
        let mut shrunk_bits = grown_bits.clone();
        for p in 0..n_props {
            for (k, &axis) in prop_axes[p].iter().enumerate() {
                for i in 0..grid.counts()[axis] {
                    if !(dist[p][k][i] <= reach[axis]) {
                        grown_bits[axis][i] &= !(1 << p);
                    }
                    if shrunk_empty[p] || !inside_shrunk[p][k][i] {
                        shrunk_bits[axis][i] &= !(1 << p);
                    }
                }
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
            prop_axes,
            euclidean_applies,
            propositions,
            has_domain,
            epsilon,
            reach,
            reach_from_relation,
            norm,
            faces,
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

    /// Which faces move.
    pub fn faces(&self) -> LabelFaces {
        self.faces
    }

    /// The reach per grid axis (the half-widths of the box the regions grow and shrink by).
    pub fn reach(&self) -> &[f64] {
        &self.reach
    }

    /// Whether the reach came from the relation (`ε √((D⁻¹)_ii)`) rather than ε itself.
    pub fn reach_from_relation(&self) -> bool {
        self.reach_from_relation
    }

    /// Per proposition: whether no cell can be certain of it, or none can exclude it (a
    /// region that vanishes or covers everything under the reach; reports name them).
    pub fn region_status(&self) -> Vec<RegionStatus> {
        (0..self.propositions.len())
            .map(|p| RegionStatus {
                name: self.propositions[p].clone(),
                never_certain: self.shrunk_empty[p]
                    || self.prop_axes[p]
                        .iter()
                        .enumerate()
                        .any(|(k, _)| !self.inside_shrunk[p][k].iter().any(|&b| b)),
                never_excluded: self.prop_axes[p]
                    .iter()
                    .enumerate()
                    .all(|(k, &a)| self.dist[p][k].iter().all(|&d| d <= self.reach[a])),
            })
            .collect()
    }

    /// The notes of [`RegionStatus::note`] for every region that vanishes or covers everything
    /// (empty when none does).
    ///
    /// The domain proposition ([`LabelSpec::with_domain`]), when there is one, is the grid's
    /// own box: every cell lies within reach of it, so it is noted only when it vanishes.
    pub fn region_notes(&self) -> Vec<String> {
        let n_regions = self.propositions.len() - usize::from(self.has_domain);
        self.region_status()
            .into_iter()
            .enumerate()
            .filter_map(|(p, mut status)| {
                if p >= n_regions {
                    status.never_excluded = false;
                }
                status.note()
            })
            .collect()
    }

    /// Whether proposition `p` may hold / may fail at the cell with multi-index `multi`.
    pub fn status(&self, p: usize, multi: &[usize]) -> (bool, bool) {
        let dp = &self.dist[p];
        let axes = &self.prop_axes[p];
        let in_box = axes.iter().enumerate().all(|(k, &a)| dp[k][multi[a]] <= self.reach[a]);
        let can_in = in_box
            && match self.norm {
                LabelNorm::Euclidean if self.euclidean_applies[p] => {
                    let s: f64 =
                        axes.iter().enumerate().map(|(k, &a)| dp[k][multi[a]].powi(2)).sum();
                    s <= self.epsilon * self.epsilon
                }
                _ => true,
            };
        let in_shrunk = !self.shrunk_empty[p]
            && axes.iter().enumerate().all(|(k, &a)| self.inside_shrunk[p][k][multi[a]]);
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

    /// The domain proposition: a cell may be outside the domain exactly when its centre lies
    /// within the relation's reach of a domain face on some axis; interior faces keep the
    /// old (unsound) labelling in which every cell is surely inside.
    #[test]
    fn domain_proposition_flags_cells_within_reach_of_the_boundary() {
        let grid =
            Grid::new(AxisBox::new(vec![0.0, 0.0], vec![4.0, 4.0]).unwrap(), vec![8, 8]).unwrap();
        let regions =
            vec![("a".to_string(), AxisBox::new(vec![1.0, 1.0], vec![2.0, 2.0]).unwrap())];
        let spec = LabelSpec::new(vec![0, 1], regions, 0.7, LabelNorm::Inf, LabelFaces::All)
            .with_reach(vec![0.3, 0.6])
            .with_domain("dom");
        let l = EpsLabelling::from_spec(&grid, spec.clone()).unwrap();
        assert_eq!(l.propositions(), &["a", "dom"]);
        let mut multi = [0usize; 2];
        for s in 0..64 {
            grid.multi_index(StateId::new(s), &mut multi);
            let mut c = [0.0; 2];
            grid.cell_centre(StateId::new(s), &mut c);
            let near = c[0].min(4.0 - c[0]) < 0.3 || c[1].min(4.0 - c[1]) < 0.6;
            let (can_in, can_out) = l.status(1, &multi);
            assert!(can_in, "every cell may be inside");
            assert_eq!(can_out, near, "cell {s} at {c:?}");
            // The letters agree: 'dom' absent from some letter iff the cell is near a face.
            let letters = l.possible_letters(StateId::new(s));
            assert_eq!(letters.iter().any(|x| x & 2 == 0), near, "cell {s}");
        }
        // Only the first and last columns (x) and the first and last rows (y: 0.25, 3.75 <
        // 0.6 away) are near.
        let interior =
            EpsLabelling::from_spec(&grid, LabelSpec { faces: LabelFaces::Interior, ..spec })
                .unwrap();
        for s in 0..64 {
            grid.multi_index(StateId::new(s), &mut multi);
            assert!(!interior.status(1, &multi).1, "interior faces: cell {s} is surely inside");
        }
        let status = l.region_status();
        // No cell is certainly outside the domain (every centre lies in it), some are surely in.
        assert!(!status[1].never_certain && status[1].never_excluded);
        // 'a' is 1 wide: shrunk by 0.6 per face along y nothing is left (reported).
        assert!(status[0].never_certain && !status[0].never_excluded);
    }

    /// The reach replaces ε per axis: a region touched within the reach on one axis and not
    /// on another behaves accordingly; an unknown reach is refused.
    #[test]
    fn reach_per_axis_and_bad_reach() {
        let grid =
            Grid::new(AxisBox::new(vec![0.0, 0.0], vec![4.0, 4.0]).unwrap(), vec![8, 8]).unwrap();
        let regions =
            vec![("a".to_string(), AxisBox::new(vec![1.0, 1.0], vec![2.0, 2.0]).unwrap())];
        let spec = LabelSpec::new(vec![0, 1], regions, 1.0, LabelNorm::Inf, LabelFaces::All)
            .with_reach(vec![0.3, 0.1]);
        let l = EpsLabelling::from_spec(&grid, spec.clone()).unwrap();
        // Centre (2.25, 1.25): 0.25 from a along x (≤ 0.3), inside along y: may hold.
        assert!(l.status(0, &[4, 2]).0);
        // Centre (1.25, 2.25): 0.25 from a along y (> 0.1): cannot hold.
        assert!(!l.status(0, &[2, 4]).0);
        // Centre (1.75, 1.25): inside, 0.25 from the x face 2.0 (≤ 0.3, may leave).
        assert!(l.status(0, &[3, 2]).1);
        // Centre (1.25, 1.75): inside, 0.25 from every face along y (> 0.1) and 0.25 along x.
        assert!(l.status(0, &[2, 3]).1);
        assert!(
            EpsLabelling::from_spec(&grid, LabelSpec { reach: Some(vec![0.1]), ..spec.clone() })
                .is_err()
        );
        assert!(
            EpsLabelling::from_spec(&grid, LabelSpec { reach: Some(vec![0.1, f64::NAN]), ..spec })
                .is_err()
        );
    }

    proptest! {
        /// The run-wise `fill_letter_sets` equals the per-cell definition (`status`), with a
        /// per-axis reach and the domain proposition.
        #[test]
        fn fill_matches_definition_with_reach_and_domain(first in 0usize..150, len in 0usize..150, r in prop::collection::vec(0.0f64..0.9, 3), two in proptest::bool::ANY, interior in proptest::bool::ANY) {
            let grid = Grid::new(AxisBox::new(vec![0.0, 0.0, -1.0], vec![4.0, 4.0, 1.0]).unwrap(), vec![5, 6, 5]).unwrap();
            let regions = vec![
                ("a".to_string(), AxisBox::new(vec![1.0, 1.0], vec![2.0, 2.5]).unwrap()),
                ("b".to_string(), AxisBox::new(vec![0.0, 0.0], vec![4.0, 1.0]).unwrap()),
            ];
            let norm = if two { LabelNorm::Euclidean } else { LabelNorm::Inf };
            let faces = if interior { LabelFaces::Interior } else { LabelFaces::All };
            let spec = LabelSpec::new(vec![1, 0], regions, 0.9, norm, faces).with_reach(r.clone()).with_domain("dom");
            let l = EpsLabelling::from_spec(&grid, spec).unwrap();
            let len = len.min(150 - first);
            let mut out = vec![0; len];
            l.fill_letter_sets(StateId::new(first), &mut out);
            let mut multi = [0; 3];
            let mut c = [0.0; 3];
            for k in 0..len {
                let s = StateId::new(first + k);
                prop_assert_eq!(out[k], l.letter_set_of(s));
                grid.multi_index(s, &mut multi);
                grid.cell_centre(s, &mut c);
                let letters = &l.letter_sets()[out[k] as usize];
                for p in 0..3 {
                    let (can_in, can_out) = l.status(p, &multi);
                    prop_assert_eq!(letters.iter().any(|x| x >> p & 1 == 1), can_in);
                    prop_assert_eq!(letters.iter().any(|x| x >> p & 1 == 0), can_out);
                }
                // The domain: may be left iff within reach of a face (all faces move).
                let near = (0..3).any(|a| {
                    let (lo, hi) = grid.domain().interval(a);
                    c[a] - lo < r[a] || hi - c[a] < r[a]
                });
                prop_assert_eq!(l.status(2, &multi).1, near && !interior);
            }
        }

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
