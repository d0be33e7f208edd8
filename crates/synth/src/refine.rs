//! Refinement: from an abstract policy to a controller of the concrete system, the value at
//! an initial state, and a DFA monitor for Monte Carlo.
//!
//! The concrete state `x = (x^A, x^E)` is mapped to the point `z = (F x^A, P x^E)` of the
//! continuous model the abstraction was built from, by a caller-given map. A cell `x̂` of the
//! abstraction is *related* to `z` when `‖z − x̂‖_D ≤ ε` (the relation's ball, [`EpsBall`]).
//!
//! **First step** (Definition 5(a) lets the controller pick any related cell):
//!
//! - [`CellChoice::BestInEps`]: the value-maximising related cell (first cell on ties), how
//!   the reference toolbox quotes its satisfaction probabilities;
//! - [`CellChoice::Containing`]: the cell whose box contains `z`, if it is related.
//!
//! The DFA reads the *concrete* first letter `L(y₀)` (the initial state is known exactly), so
//! the bound at `x₀` is `V(τ(q₀, L(y₀)), x̂₀)` ([`initial_value`]).
//!
//! **Later steps** ([`Refinement`]):
//!
//! - [`Refinement::Coupled`] (the sound default): the abstract state follows the coupling of
//!   the gridding relation. With `e = z − x̂`, the abstract noise is `ŵ = w − G e` and the
//!   successor cell is the cell that contains `z⁺ − Ā e − (m − m̃)`, where `Ā = A + BK + B_w G`,
//!   `m = f̂(x̂, û)` the abstraction's mean and `m̃` the point its kernel spreads around (`m`
//!   for exact cell integrals, the lattice cell centre of `m` for the compatible kernels).
//!   On the coupling's support this is exactly the coupled abstract successor, so the
//!   controller is the refinement of the proof (docs/soundness.md). The relation's invariance
//!   keeps that cell related to `z⁺` for every noise value; when it lies outside the grid the
//!   abstraction's mass there is lost (counted as failure), and the controller re-anchors at
//!   the best related cell, which the guarantee allows (it no longer depends on the run).
//! - [`Refinement::PerStep`]: a related cell chosen again at every step (with best-in-ε the
//!   reference toolbox's rule). Not covered by the proof with a stationary value and policy: a
//!   comparison convention, reported as NOT a guarantee.
//!
//! The controller keeps the DFA state, updated from the concrete outputs by a caller-given
//! labelling, and applies the policy's input of the current DFA state at the current cell
//! (interface `u = û`, plus `K e` when the relation has a feedback term).

use std::sync::Arc;

pub use gmdp_core::EpsBall;
use gmdp_core::{
    CellLocator, Controller, DfaStateId, InputId, Labelling, Letter, Monitor, StateId, Verdict,
};

use crate::dfa::{Dfa, StateKind};
use crate::policy::Policy;
use crate::value::ValueField;

/// How a concrete point picks its abstract cell.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CellChoice {
    /// The cell whose (half-open) box contains the point.
    Containing,
    /// The value-maximising cell whose centre lies in the ε-ball around the point.
    BestInEps,
}

impl CellChoice {
    /// `containing` or `best-in-eps`.
    pub fn as_str(self) -> &'static str {
        match self {
            CellChoice::Containing => "containing",
            CellChoice::BestInEps => "best-in-eps",
        }
    }
}

/// Scratch buffers for cell lookups.
#[derive(Clone, Debug, Default)]
pub struct LookupScratch {
    candidates: Vec<StateId>,
    centre: Vec<f64>,
    diff: Vec<f64>,
}

/// The related cell for `point` under `choice`; `score(cell)` ranks the candidates of
/// [`CellChoice::BestInEps`]. `None` when no cell is related to the point (for
/// [`CellChoice::Containing`]: when the containing cell is not in the ball, its value would
/// carry no guarantee).
pub fn choose_cell(
    locator: &dyn CellLocator,
    ball: &EpsBall,
    choice: CellChoice,
    point: &[f64],
    score: &dyn Fn(StateId) -> f64,
    scratch: &mut LookupScratch,
) -> Option<StateId> {
    match choice {
        CellChoice::Containing => {
            let cell = locator.containing_cell(point)?;
            let dim = point.len();
            scratch.centre.resize(dim, 0.0);
            scratch.diff.resize(dim, 0.0);
            locator.cell_centre(cell, &mut scratch.centre);
            for i in 0..dim {
                scratch.diff[i] = scratch.centre[i] - point[i];
            }
            ball.contains(&scratch.diff).then_some(cell)
        }
        CellChoice::BestInEps => {
            let dim = point.len();
            scratch.candidates.clear();
            scratch.centre.resize(dim, 0.0);
            scratch.diff.resize(dim, 0.0);
            locator.cells_with_centre_in_box(point, ball.half_widths(), &mut scratch.candidates);
            scratch.candidates.sort_unstable();
            let mut best: Option<(StateId, f64)> = None;
            for &cell in &scratch.candidates {
                locator.cell_centre(cell, &mut scratch.centre);
                for i in 0..dim {
                    scratch.diff[i] = scratch.centre[i] - point[i];
                }
                if !ball.contains(&scratch.diff) {
                    continue;
                }
                let s = score(cell);
                if best.is_none_or(|(_, b)| s > b) {
                    best = Some((cell, s));
                }
            }
            best.map(|(c, _)| c)
        }
    }
}

/// The robust satisfaction probability at a concrete initial point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct InitialValue {
    /// The related cell chosen (`None` when the first letter already decides the
    /// specification and no cell is related to the point).
    pub cell: Option<StateId>,
    /// `V(τ(q₀, L(y₀)), cell)`: the lower bound (1 when the first letter accepts, 0 when it
    /// rejects).
    pub value: f64,
    /// The DFA state after reading the concrete first letter.
    pub dfa_state: DfaStateId,
    /// The policy's input there (`None` when the DFA is already accepting or in a sink).
    pub input: Option<InputId>,
}

/// The value at the point `point` of a concrete initial state whose output has the letter
/// `first_letter`: the DFA reads that letter (the initial state is known exactly, so no
/// worst case over ε is needed), then the value of the chosen related cell in that DFA
/// state. `None` when the DFA is still active and no cell is related to the point.
pub fn initial_value(
    dfa: &Dfa,
    values: &ValueField,
    policy: &Policy,
    locator: &dyn CellLocator,
    ball: &EpsBall,
    choice: CellChoice,
    point: &[f64],
    first_letter: Letter,
) -> Option<InitialValue> {
    let q1 = dfa.next(dfa.initial(), first_letter);
    let score = |cell: StateId| values.get(q1, cell);
    let cell = choose_cell(locator, ball, choice, point, &score, &mut LookupScratch::default());
    match dfa.kind(q1) {
        StateKind::Accepting => Some(InitialValue { cell, value: 1.0, dfa_state: q1, input: None }),
        StateKind::Sink => Some(InitialValue { cell, value: 0.0, dfa_state: q1, input: None }),
        StateKind::Active => {
            let cell = cell?;
            Some(InitialValue {
                cell: Some(cell),
                value: values.get(q1, cell),
                dfa_state: q1,
                input: policy.input(q1, cell),
            })
        }
    }
}

/// How the abstract state of a [`RefinedController`] moves after the first step (see the
/// module docs).
#[derive(Clone)]
pub enum Refinement {
    /// The abstract state follows the gridding relation's coupling (the proof's rule).
    Coupled(CouplingRule),
    /// The cell is chosen again at every step under the controller's [`CellChoice`] (with
    /// best-in-ε: the reference toolbox's rule). NOT a guarantee with a stationary value.
    PerStep,
}

impl Refinement {
    /// `coupled` or `per-step`.
    pub fn as_str(&self) -> &'static str {
        match self {
            Refinement::Coupled(_) => "coupled",
            Refinement::PerStep => "per-step",
        }
    }

    /// Whether docs/soundness.md proves the bound for this rule.
    pub fn is_proved(&self) -> bool {
        matches!(self, Refinement::Coupled(_))
    }
}

impl std::fmt::Debug for Refinement {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The value at `point` when the first letter is taken as unknown: the worst letter possible
/// at the chosen cell under ε (sound, looser than [`initial_value`]; the reference toolbox's
/// reading, kept for comparison).
pub fn initial_value_unknown_letter(
    dfa: &Dfa,
    labels: &dyn Labelling,
    values: &ValueField,
    policy: &Policy,
    locator: &dyn CellLocator,
    ball: &EpsBall,
    choice: CellChoice,
    point: &[f64],
) -> Option<InitialValue> {
    let q0 = dfa.initial();
    let score = |cell: StateId| {
        let letters = &labels.letter_sets()[labels.letter_set_of(cell) as usize];
        values.before_reading(dfa, q0, letters, cell)
    };
    let cell = choose_cell(locator, ball, choice, point, &score, &mut LookupScratch::default())?;
    let letters = &labels.letter_sets()[labels.letter_set_of(cell) as usize];
    // The worst letter decides the value and the DFA state (first letter on ties).
    let mut worst = (f64::INFINITY, q0);
    for &a in letters {
        let q = dfa.next(q0, a);
        let v = values.get(q, cell);
        if v < worst.0 {
            worst = (v, q);
        }
    }
    let input = policy.input(worst.1, cell);
    Some(InitialValue { cell: Some(cell), value: worst.0, dfa_state: worst.1, input })
}

/// The abstraction's mean `m = f̂(x̂, û)` from a cell centre and a concrete abstract input.
pub type MeanMap = dyn Fn(&[f64], &[f64], &mut [f64]) + Send + Sync;

/// The data the coupled refinement needs: the gridding relation's closed-loop error matrix
/// `Ā = A + BK + B_w G` (so that `e⁺ = Ā e + β` with `β` the gridding error), the
/// abstraction's mean map, whether its kernel snaps the mean to the lattice (compatible
/// kernels) and the feedback `K` of the interface `u = û + K e`, if any.
#[derive(Clone)]
pub struct CouplingRule {
    dim: usize,
    a_bar: Vec<f64>,
    mean: Arc<MeanMap>,
    lattice: Option<(Vec<f64>, Vec<f64>)>,
    feedback: Option<(usize, Vec<f64>)>,
}

impl CouplingRule {
    /// The rule for `Ā` (row-major `dim × dim`) and the mean map `mean(centre, input, out)`.
    ///
    /// # Panics
    /// If `a_bar` is not `dim × dim` (caller bug).
    pub fn new(dim: usize, a_bar: Vec<f64>, mean: Arc<MeanMap>) -> Self {
        assert_eq!(a_bar.len(), dim * dim, "Ā must be dim × dim");
        Self { dim, a_bar, mean, lattice: None, feedback: None }
    }

    /// The kernel spreads the noise around the centre of the lattice cell that contains the
    /// mean (the compatible kernels), for the lattice with cell `lower + widths · (k + ½)`
    /// extended beyond the grid.
    ///
    /// # Panics
    /// If the sizes disagree or a width is not positive (caller bug).
    pub fn with_snapped_mean(mut self, lower: Vec<f64>, widths: Vec<f64>) -> Self {
        assert!(lower.len() == self.dim && widths.len() == self.dim, "lattice dimension");
        assert!(widths.iter().all(|h| *h > 0.0), "lattice widths must be positive");
        self.lattice = Some((lower, widths));
        self
    }

    /// The interface `u = û + K e` with `K` row-major `n_u × dim`.
    ///
    /// # Panics
    /// If `k` is not `n_u × dim` (caller bug).
    pub fn with_feedback(mut self, n_u: usize, k: Vec<f64>) -> Self {
        assert_eq!(k.len(), n_u * self.dim, "K must be n_u × dim");
        self.feedback = Some((n_u, k));
        self
    }

    /// The point whose containing cell is the coupled successor:
    /// `z⁺ − Ā e − (m − m̃)` with `e = z − centre`, written into `out`.
    pub fn successor_point(
        &self,
        centre: &[f64],
        z: &[f64],
        input: &[f64],
        z_next: &[f64],
        out: &mut [f64],
    ) {
        let n = self.dim;
        let mut m = vec![0.0; n];
        (self.mean)(centre, input, &mut m);
        for i in 0..n {
            let mut ae = 0.0;
            for j in 0..n {
                ae += self.a_bar[i * n + j] * (z[j] - centre[j]);
            }
            let shift = match &self.lattice {
                None => 0.0,
                Some((lo, h)) => {
                    let k = ((m[i] - lo[i]) / h[i]).floor();
                    m[i] - (lo[i] + h[i] * (k + 0.5))
                }
            };
            out[i] = z_next[i] - ae - shift;
        }
    }

    /// Adds `K e` to `u` (no-op without feedback).
    fn add_feedback(&self, centre: &[f64], z: &[f64], u: &mut [f64]) {
        if let Some((n_u, k)) = &self.feedback {
            for r in 0..*n_u {
                for j in 0..self.dim {
                    u[r] += k[r * self.dim + j] * (z[j] - centre[j]);
                }
            }
        }
    }
}

/// Maps a concrete state to its abstract point, e.g. `(F x^A, P x^E)`.
pub type AbstractMap = dyn Fn(&[f64], &mut [f64]) + Send + Sync;

/// The letter of a concrete output `y`.
pub type OutputLabelling = dyn Fn(&[f64]) -> Letter + Send + Sync;

/// A concrete controller refined from an abstract policy ([`gmdp_core::Controller`]).
///
/// Memory: the DFA state before the current output is read and the abstract state of the
/// previous step. Each step it reads the label of the output, moves the abstract state
/// ([`Refinement`]; the first step picks a related cell under [`CellChoice`]), and applies
/// the policy's input of the current DFA state there. When no cell is related to the state
/// (it left the grid) or the DFA is no longer active, it applies `fallback`.
pub struct RefinedController {
    dfa: Arc<Dfa>,
    policy: Arc<Policy>,
    values: Arc<ValueField>,
    locator: Arc<dyn CellLocator + Send>,
    ball: EpsBall,
    choice: CellChoice,
    refinement: Refinement,
    abstract_map: Arc<AbstractMap>,
    output_label: Arc<OutputLabelling>,
    inputs: Vec<Vec<f64>>,
    fallback: InputId,
    abstract_dim: usize,
}

/// The abstract state a [`RefinedController`] carries from one step to the next.
#[derive(Clone, Debug)]
struct Tracked {
    cell: StateId,
    input: InputId,
    point: Vec<f64>,
}

/// Per-episode memory of a [`RefinedController`].
#[derive(Clone, Debug)]
pub struct RefinedMemory {
    /// The DFA state before the current output is read.
    pub dfa_state: DfaStateId,
    /// Steps at which no cell was related to the state.
    pub unrelated_steps: u64,
    /// Steps at which the coupled successor cell lay outside the grid (the abstraction's
    /// mass there is lost) and the controller re-anchored at the best related cell.
    pub left_grid_steps: u64,
    /// Steps at which the coupled successor cell was not related to the state (beyond ε);
    /// the relation's invariance makes this impossible in exact arithmetic, so a count here
    /// reveals a wrong `Ā` or mean map. The controller re-anchored.
    pub reanchored_steps: u64,
    point: Vec<f64>,
    scratch: LookupScratch,
    tracked: Option<Tracked>,
}

impl RefinedController {
    /// A refined controller with the [`Refinement::PerStep`] rule (use
    /// [`RefinedController::with_refinement`] for the coupled one).
    ///
    /// # Arguments
    /// - `inputs`: the concrete input of each abstract input id (`inputs.len() = n_inputs`).
    /// - `abstract_map`: `x ↦ x̂`, writing `locator.dim()` coordinates.
    /// - `output_label`: the letter of a concrete output, over `dfa.propositions()`.
    /// - `fallback`: the input applied when no decision is available.
    ///
    /// # Panics
    /// If the sizes of policy, values, locator and inputs disagree (caller bug).
    pub fn new(
        dfa: Arc<Dfa>,
        policy: Arc<Policy>,
        values: Arc<ValueField>,
        locator: Arc<dyn CellLocator + Send>,
        ball: EpsBall,
        choice: CellChoice,
        abstract_map: Arc<AbstractMap>,
        output_label: Arc<OutputLabelling>,
        inputs: Vec<Vec<f64>>,
        fallback: InputId,
    ) -> Self {
        assert_eq!(policy.n_cells(), locator.n_cells(), "policy and locator cells");
        assert_eq!(values.n_cells(), locator.n_cells(), "values and locator cells");
        assert_eq!(policy.n_inputs(), inputs.len(), "one concrete input per abstract input");
        assert_eq!(policy.n_dfa_states(), dfa.n_states(), "policy and DFA states");
        assert!(fallback.index() < inputs.len(), "fallback input out of range");
        assert_eq!(ball.half_widths().len(), locator.dim(), "ε-ball dimension");
        let abstract_dim = locator.dim();
        Self {
            dfa,
            policy,
            values,
            locator,
            ball,
            choice,
            refinement: Refinement::PerStep,
            abstract_map,
            output_label,
            inputs,
            fallback,
            abstract_dim,
        }
    }

    /// The same controller with another refinement rule.
    ///
    /// # Panics
    /// If a coupled rule's dimension differs from the locator's (caller bug).
    pub fn with_refinement(mut self, refinement: Refinement) -> Self {
        if let Refinement::Coupled(rule) = &refinement {
            assert_eq!(rule.dim, self.abstract_dim, "coupling rule dimension");
        }
        self.refinement = refinement;
        self
    }

    /// The refinement rule.
    pub fn refinement(&self) -> &Refinement {
        &self.refinement
    }

    fn centre(&self, cell: StateId) -> Vec<f64> {
        let mut c = vec![0.0; self.abstract_dim];
        self.locator.cell_centre(cell, &mut c);
        c
    }

    /// The cell for the abstract point in `memory.point` with the DFA in `q`: the first step
    /// (or a re-anchoring) picks a related cell under the initial choice, later steps move
    /// by the refinement rule.
    fn current_cell(&self, q: DfaStateId, memory: &mut RefinedMemory) -> Option<StateId> {
        let values = &self.values;
        let score = |cell: StateId| values.get(q, cell);
        let fresh = |memory: &mut RefinedMemory, choice: CellChoice| {
            choose_cell(
                self.locator.as_ref(),
                &self.ball,
                choice,
                &memory.point,
                &score,
                &mut memory.scratch,
            )
        };
        let (rule, prev) = match (&self.refinement, memory.tracked.take()) {
            (Refinement::Coupled(rule), Some(prev)) => (rule, prev),
            (Refinement::PerStep, Some(_)) => return fresh(memory, self.choice),
            (_, None) => return fresh(memory, self.choice),
        };
        let centre = self.centre(prev.cell);
        let mut target = vec![0.0; self.abstract_dim];
        rule.successor_point(
            &centre,
            &prev.point,
            &self.inputs[prev.input.index()],
            &memory.point,
            &mut target,
        );
        match self.locator.containing_cell(&target) {
            Some(cell) => {
                let c = self.centre(cell);
                let diff: Vec<f64> = c.iter().zip(&memory.point).map(|(a, b)| a - b).collect();
                if self.ball.contains_with_slack(&diff) {
                    return Some(cell);
                }
                memory.reanchored_steps += 1;
            }
            None => memory.left_grid_steps += 1,
        }
        fresh(memory, CellChoice::BestInEps)
    }

    /// The abstract cell and input for state `x` with the DFA in `q` (after reading the
    /// output), advancing the controller's abstract state.
    pub fn decide(
        &self,
        q: DfaStateId,
        x: &[f64],
        memory: &mut RefinedMemory,
    ) -> Option<(StateId, InputId)> {
        if self.dfa.kind(q) != StateKind::Active {
            memory.tracked = None;
            return None;
        }
        (self.abstract_map)(x, &mut memory.point);
        let cell = self.current_cell(q, memory)?;
        let input = self.policy.input(q, cell).unwrap_or(self.fallback);
        memory.tracked = Some(Tracked { cell, input, point: memory.point.clone() });
        Some((cell, input))
    }
}

impl Controller for RefinedController {
    type Memory = RefinedMemory;

    fn start(&self, _x: &[f64], _y: &[f64]) -> RefinedMemory {
        RefinedMemory {
            dfa_state: self.dfa.initial(),
            unrelated_steps: 0,
            left_grid_steps: 0,
            reanchored_steps: 0,
            point: vec![0.0; self.abstract_dim],
            scratch: LookupScratch::default(),
            tracked: None,
        }
    }

    fn input(&self, memory: &mut RefinedMemory, x: &[f64], y: &[f64], u: &mut [f64]) {
        let q = self.dfa.next(memory.dfa_state, (self.output_label)(y));
        memory.dfa_state = q;
        match self.decide(q, x, memory) {
            Some((cell, input)) => {
                u.copy_from_slice(&self.inputs[input.index()]);
                if let Refinement::Coupled(rule) = &self.refinement {
                    rule.add_feedback(&self.centre(cell), &memory.point, u);
                }
            }
            None => {
                if self.dfa.kind(q) == StateKind::Active {
                    memory.unrelated_steps += 1;
                }
                u.copy_from_slice(&self.inputs[self.fallback.index()]);
            }
        }
    }
}

/// A monitor of the specification on concrete outputs: satisfied on reaching an accepting
/// DFA state, violated on a sink ([`gmdp_core::Monitor`]).
pub struct DfaMonitor {
    dfa: Arc<Dfa>,
    output_label: Arc<OutputLabelling>,
}

impl DfaMonitor {
    /// The monitor of `dfa` with the labelling of outputs `output_label`.
    pub fn new(dfa: Arc<Dfa>, output_label: Arc<OutputLabelling>) -> Self {
        Self { dfa, output_label }
    }

    fn verdict(&self, q: DfaStateId) -> Verdict {
        match self.dfa.kind(q) {
            StateKind::Accepting => Verdict::Satisfied,
            StateKind::Sink => Verdict::Violated,
            StateKind::Active => Verdict::Undecided,
        }
    }
}

impl Monitor for DfaMonitor {
    type Memory = DfaStateId;

    fn start(&self, y: &[f64]) -> (DfaStateId, Verdict) {
        let q = self.dfa.next(self.dfa.initial(), (self.output_label)(y));
        (q, self.verdict(q))
    }

    fn step(&self, memory: &mut DfaStateId, y: &[f64]) -> Verdict {
        *memory = self.dfa.next(*memory, (self.output_label)(y));
        self.verdict(*memory)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::value::{NoObserver, Stopping, SynthConfig, synthesize};
    use gmdp_core::dynamics::Dims;
    use gmdp_core::normal::normal_interval;
    use gmdp_core::{
        AxisBox, ConstCellDelta, Covariance, FiniteMdp, FnDynamics, Gmdp, LabelTable, McConfig,
        Noise, Par, ParamChoice, run_monte_carlo,
    };

    /// A uniform 1-D grid of `n` half-open cells over `[lo, hi)`.
    struct Line {
        lo: f64,
        h: f64,
        n: usize,
    }

    impl CellLocator for Line {
        fn dim(&self) -> usize {
            1
        }
        fn n_cells(&self) -> usize {
            self.n
        }
        fn containing_cell(&self, p: &[f64]) -> Option<StateId> {
            let k = ((p[0] - self.lo) / self.h).floor();
            (k >= 0.0 && (k as usize) < self.n).then(|| StateId::new(k as usize))
        }
        fn cell_centre(&self, c: StateId, out: &mut [f64]) {
            out[0] = self.lo + self.h * (c.index() as f64 + 0.5);
        }
        fn cells_with_centre_in_box(&self, p: &[f64], hw: &[f64], out: &mut Vec<StateId>) {
            for k in 0..self.n {
                let c = self.lo + self.h * (k as f64 + 0.5);
                if (c - p[0]).abs() <= hw[0] {
                    out.push(StateId::new(k));
                }
            }
        }
    }

    const STD_DEV: f64 = 2.0;
    const INPUTS: [f64; 3] = [-1.0, 0.0, 1.0];

    /// Propositions: safe (in [−10, 10)), avoid ([6, 10)), target ([4.5, 5.5)).
    fn label_of(y: &[f64]) -> Letter {
        let x = y[0];
        let safe = (-10.0..10.0).contains(&x);
        let avoid = (6.0..10.0).contains(&x);
        let target = (4.5..5.5).contains(&x);
        u32::from(safe) | (u32::from(avoid) << 1) | (u32::from(target) << 2)
    }

    fn props() -> Vec<String> {
        vec!["safe".into(), "avoid".into(), "target".into()]
    }

    /// x⁺ = 0.9 ĉ(x) + 0.5 u + w: the mean uses the centre of x's cell, so the abstraction on
    /// cell centres is exact for this system and Monte Carlo must reproduce its values.
    fn setup() -> (Line, FiniteMdp, LabelTable, Gmdp) {
        let line = Line { lo: -10.0, h: 0.5, n: 40 };
        let centre = |k: usize| -10.0 + 0.5 * (k as f64 + 0.5);
        let mdp = FiniteMdp::from_rows(40, 3, |s, u| {
            let mean = 0.9 * centre(s.index()) + 0.5 * INPUTS[u.index()];
            (0..40)
                .map(|j| {
                    let lo = -10.0 + 0.5 * j as f64;
                    (StateId::new(j), normal_interval(mean, STD_DEV, lo, lo + 0.5))
                })
                .collect()
        })
        .unwrap();
        let labels = LabelTable::from_cells(props(), (0..40).map(|k| vec![label_of(&[centre(k)])]));
        let f = move |x: &[f64], u: &[f64], _o: &[f64], _d: &[f64], _t: &[f64], out: &mut [f64]| {
            let k = ((x[0] + 10.0) / 0.5).floor().clamp(0.0, 39.0);
            out[0] = 0.9 * (-10.0 + 0.5 * (k + 0.5)) + 0.5 * u[0];
        };
        let dims = Dims { state: 1, input: 1, observation: 0, disturbance: 0, param: 0 };
        let system = Gmdp::builder(
            "snapped line",
            Arc::new(FnDynamics::new("snapped", dims, Arc::new(f))),
            Noise::Gaussian(Covariance::from_std_devs(&[STD_DEV]).unwrap()),
        )
        .state_space(AxisBox::new(vec![-10.0], vec![10.0]).unwrap())
        .input_space(AxisBox::new(vec![-1.0], vec![1.0]).unwrap())
        .build()
        .unwrap();
        (line, mdp, labels, system)
    }

    #[test]
    fn ball_and_cell_choice() {
        let line = Line { lo: 0.0, h: 1.0, n: 10 };
        let ball = EpsBall::euclidean(1, 1.2);
        let mut scratch = LookupScratch::default();
        let score = |c: StateId| [0.1, 0.5, 0.9, 0.2, 0.9, 0.0, 0.0, 0.0, 0.0, 0.0][c.index()];
        // Point 3.2: containing cell 3; centres within 1.2 are 2.5, 3.5 (cells 2, 3) and 4.5? no
        // (1.3 away). Best is cell 2 (0.9).
        assert_eq!(
            choose_cell(&line, &ball, CellChoice::Containing, &[3.2], &score, &mut scratch),
            Some(StateId::new(3))
        );
        assert_eq!(
            choose_cell(&line, &ball, CellChoice::BestInEps, &[3.2], &score, &mut scratch),
            Some(StateId::new(2))
        );
        // Point 3.5: cells 2, 3, 4 qualify (boundary included); 2 and 4 tie: the first wins.
        assert_eq!(
            choose_cell(&line, &ball, CellChoice::BestInEps, &[3.5], &score, &mut scratch),
            Some(StateId::new(2))
        );
        // Outside the grid and beyond ε: no related cell.
        assert_eq!(
            choose_cell(&line, &ball, CellChoice::BestInEps, &[-2.0], &score, &mut scratch),
            None
        );
        assert_eq!(
            choose_cell(&line, &ball, CellChoice::Containing, &[10.0], &score, &mut scratch),
            None
        );
        // A weighted ball: zᵀ D z ≤ ε² with D = 4 halves the radius.
        let narrow = EpsBall::weighted(vec![4.0], vec![0.6], 1.2);
        assert!(narrow.contains(&[0.6]) && !narrow.contains(&[0.61]));
    }

    /// The converged synthesis of the snapped line, the value at `x0` under `choice`, the
    /// refined controller with `refinement` (`None`: per step), its monitor and the system.
    fn line_controller(
        choice: CellChoice,
        refinement: Option<Refinement>,
        x0: f64,
    ) -> (InitialValue, RefinedController, DfaMonitor, Gmdp) {
        let (line, mdp, labels, system) = setup();
        let dfa = Arc::new(Dfa::from_formula_text("(safe & !avoid) U target", &props()).unwrap());
        let cfg = SynthConfig {
            stopping: Stopping::Converge { threshold: 1e-12, max_sweeps: 100_000 },
            upper_bound: false,
            par: Par::Seq,
        };
        let syn =
            synthesize(&mdp, &labels, dfa.as_ref(), &ConstCellDelta(0.0), &cfg, &mut NoObserver)
                .unwrap();
        // The containing cell of a point is related to it within half a cell width.
        let ball = EpsBall::euclidean(1, 0.25);
        let init = initial_value(
            &dfa,
            &syn.lower,
            &syn.policy,
            &line,
            &ball,
            choice,
            &[x0],
            label_of(&[x0]),
        )
        .unwrap();
        let label: Arc<OutputLabelling> = Arc::new(label_of);
        let controller = RefinedController::new(
            dfa.clone(),
            Arc::new(syn.policy.clone()),
            Arc::new(syn.lower.clone()),
            Arc::new(line),
            ball,
            choice,
            Arc::new(|x: &[f64], out: &mut [f64]| out[0] = x[0]),
            label.clone(),
            INPUTS.iter().map(|&u| vec![u]).collect(),
            InputId::new(1),
        );
        let controller = match refinement {
            Some(r) => controller.with_refinement(r),
            None => controller,
        };
        (init, controller, DfaMonitor::new(dfa, label), system)
    }

    fn line_mc<C: gmdp_core::Controller>(
        system: &Gmdp,
        controller: &C,
        monitor: &DfaMonitor,
        x0: f64,
        seed: u64,
    ) -> gmdp_core::McSummary {
        let config = McConfig {
            runs: 4000,
            seed,
            horizon: 400,
            par: Par::Rayon,
            params: ParamChoice::Fixed(vec![]),
        };
        run_monte_carlo(system, &[x0], controller, monitor, None, &config).unwrap()
    }

    #[test]
    fn refined_controller_attains_the_abstract_value_in_monte_carlo() {
        let (init, controller, monitor, system) =
            line_controller(CellChoice::Containing, None, -4.1);
        assert_eq!(init.cell, Some(StateId::new(11)));
        assert!(init.value > 0.3 && init.value < 0.999, "{}", init.value);
        let summary = line_mc(&system, &controller, &monitor, -4.1, 7);
        let p = summary.p_empirical.unwrap();
        let se = (init.value * (1.0 - init.value) / summary.runs as f64).sqrt();
        assert!(
            (p - init.value).abs() < 4.0 * se,
            "Monte Carlo {p} vs value {} (4σ = {})",
            init.value,
            4.0 * se
        );
        // A constant controller does worse than the synthesised one.
        let worst = line_mc(&system, &gmdp_core::ConstController(vec![-1.0]), &monitor, -4.1, 7);
        assert!(worst.p_empirical.unwrap() < p - 0.1);
    }

    /// The coupled successor by hand: `z⁺ − Ā e − (m − m̃)`, with and without the lattice snap.
    #[test]
    fn coupled_successor_point_by_hand() {
        let mean: Arc<MeanMap> = Arc::new(|c: &[f64], u: &[f64], out: &mut [f64]| {
            out[0] = 0.5 * c[0] + u[0];
            out[1] = c[1] + c[0];
        });
        let rule = CouplingRule::new(2, vec![0.5, 0.0, 0.1, 0.9], Arc::clone(&mean));
        let (centre, z, u, z1) = ([1.0, 2.0], [1.2, 1.9], [0.3], [1.0, 3.0]);
        let mut out = [0.0; 2];
        rule.successor_point(&centre, &z, &u, &z1, &mut out);
        // e = (0.2, −0.1); Ā e = (0.1, 0.02 − 0.09); exact kernels: no snap.
        assert!((out[0] - (1.0 - 0.1)).abs() < 1e-15 && (out[1] - (3.0 + 0.07)).abs() < 1e-15);
        // m = (0.8, 3.0); lattice 0.5-wide from 0: m̃ = (0.75, 3.25), m − m̃ = (0.05, −0.25).
        let snapped = rule.with_snapped_mean(vec![0.0, 0.0], vec![0.5, 0.5]);
        snapped.successor_point(&centre, &z, &u, &z1, &mut out);
        assert!((out[0] - 0.85).abs() < 1e-15 && (out[1] - 3.32).abs() < 1e-15, "{out:?}");
    }

    /// On the snapped line the abstraction is exact and the coupled successor of a step is
    /// the cell of the next state (Ā = 0): the coupled controller attains the abstract value
    /// in Monte Carlo, and its bounded statistic is not below the bound.
    #[test]
    fn coupled_refinement_attains_the_abstract_value() {
        let mean: Arc<MeanMap> =
            Arc::new(|c: &[f64], u: &[f64], out: &mut [f64]| out[0] = 0.9 * c[0] + 0.5 * u[0]);
        let rule = Refinement::Coupled(CouplingRule::new(1, vec![0.0], mean));
        let (init, controller, monitor, system) =
            line_controller(CellChoice::BestInEps, Some(rule), -4.1);
        assert!(controller.refinement().is_proved());
        let summary = line_mc(&system, &controller, &monitor, -4.1, 11);
        let se = (init.value * (1.0 - init.value) / summary.runs as f64).sqrt();
        assert!(
            (summary.p_bounded - init.value).abs() < 4.0 * se,
            "Monte Carlo {} vs value {}",
            summary.p_bounded,
            init.value
        );
        assert!(summary.ci95_bounded.1 >= init.value);
    }

    #[test]
    fn best_in_eps_initial_value_dominates_containing() {
        let (line, mdp, labels, _) = setup();
        let dfa = Dfa::from_formula_text("(safe & !avoid) U target", &props()).unwrap();
        let cfg = SynthConfig { stopping: Stopping::Sweeps(60), upper_bound: false, par: Par::Seq };
        let syn =
            synthesize(&mdp, &labels, &dfa, &ConstCellDelta(0.0), &cfg, &mut NoObserver).unwrap();
        for x in [-7.3, -1.0, 2.2, 3.9] {
            let ball = EpsBall::euclidean(1, 1.0);
            let c = initial_value(
                &dfa,
                &syn.lower,
                &syn.policy,
                &line,
                &ball,
                CellChoice::Containing,
                &[x],
                label_of(&[x]),
            )
            .unwrap();
            let b = initial_value(
                &dfa,
                &syn.lower,
                &syn.policy,
                &line,
                &ball,
                CellChoice::BestInEps,
                &[x],
                label_of(&[x]),
            )
            .unwrap();
            assert!(b.value >= c.value, "x = {x}: best {} < containing {}", b.value, c.value);
        }
        // Starting inside the target is worth 1 without any decision: the concrete first
        // letter decides, even where the cell's ε-labels would allow a letter without it.
        let ball = EpsBall::euclidean(1, 0.25);
        let t = initial_value(
            &dfa,
            &syn.lower,
            &syn.policy,
            &line,
            &ball,
            CellChoice::Containing,
            &[4.8],
            label_of(&[4.8]),
        )
        .unwrap();
        assert_eq!((t.value, t.input), (1.0, None));
        // A first letter in the avoid region rejects.
        let r = initial_value(
            &dfa,
            &syn.lower,
            &syn.policy,
            &line,
            &ball,
            CellChoice::Containing,
            &[7.0],
            label_of(&[7.0]),
        )
        .unwrap();
        assert_eq!((r.value, r.input), (0.0, None));
        // A containing cell that is not related (ε below the half width) gives no value.
        let tight = EpsBall::euclidean(1, 0.01);
        assert!(
            initial_value(
                &dfa,
                &syn.lower,
                &syn.policy,
                &line,
                &tight,
                CellChoice::Containing,
                &[-3.1],
                label_of(&[-3.1]),
            )
            .is_none()
        );
    }
}
