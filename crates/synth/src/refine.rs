//! Refinement: from an abstract policy to a controller of the concrete system, the value at
//! an initial state, and a DFA monitor for Monte Carlo.
//!
//! The concrete state `x = (x^A, x^E)` is mapped to the abstract point `x̂ = (F x^A, P x^E)`
//! by a caller-given map, then to a cell of the abstraction related to it:
//!
//! - [`CellChoice::Containing`]: the cell whose box contains `x̂`;
//! - [`CellChoice::BestInEps`]: among the cells whose centre `c` satisfies `‖c − x̂‖ ≤ ε`
//!   (the relation `R = {(x̂, x) : ‖x̂ − x‖ ≤ ε}`), the one of largest value (first cell on
//!   ties). This is how the reference toolbox quotes its satisfaction probabilities.
//!
//! The controller keeps the DFA state, updated from the concrete outputs by a caller-given
//! labelling, and applies the policy's input of the current DFA state at the chosen cell
//! (interface `u = û`).

use std::sync::Arc;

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

/// The ε-ball of the relation in the abstract space: `{z : ‖z‖ ≤ ε}` for the Euclidean norm,
/// or `{z : zᵀ D z ≤ ε²}` for a weight matrix `D`.
#[derive(Clone, Debug, PartialEq)]
pub struct EpsBall {
    epsilon: f64,
    weight: Option<Vec<f64>>,
    half_widths: Vec<f64>,
}

impl EpsBall {
    /// The Euclidean ball of radius `epsilon` in `dim` dimensions.
    ///
    /// # Panics
    /// If `epsilon` is negative or not finite (caller bug: validated at the input).
    pub fn euclidean(dim: usize, epsilon: f64) -> Self {
        assert!(epsilon >= 0.0 && epsilon.is_finite(), "ε must be finite and ≥ 0");
        Self { epsilon, weight: None, half_widths: vec![epsilon; dim] }
    }

    /// The ellipsoid `zᵀ D z ≤ ε²` with `D` row-major `dim × dim` (positive definite) and the
    /// half widths of its bounding box, `ε √((D⁻¹)_ii)` (the caller computes them).
    ///
    /// # Panics
    /// If the sizes disagree or ε is negative.
    pub fn weighted(weight: Vec<f64>, half_widths: Vec<f64>, epsilon: f64) -> Self {
        let dim = half_widths.len();
        assert_eq!(weight.len(), dim * dim, "D must be dim × dim");
        assert!(epsilon >= 0.0 && epsilon.is_finite(), "ε must be finite and ≥ 0");
        Self { epsilon, weight: Some(weight), half_widths }
    }

    /// ε.
    pub fn epsilon(&self) -> f64 {
        self.epsilon
    }

    /// Half widths of the bounding box.
    pub fn half_widths(&self) -> &[f64] {
        &self.half_widths
    }

    /// Whether `z` (a difference of points) lies in the ball (boundary included).
    pub fn contains(&self, z: &[f64]) -> bool {
        let q = match &self.weight {
            None => z.iter().map(|v| v * v).sum::<f64>(),
            Some(d) => {
                let n = z.len();
                let mut s = 0.0;
                for i in 0..n {
                    for j in 0..n {
                        s += z[i] * d[i * n + j] * z[j];
                    }
                }
                s
            }
        };
        q <= self.epsilon * self.epsilon
    }
}

/// Scratch buffers for cell lookups.
#[derive(Clone, Debug, Default)]
pub struct LookupScratch {
    candidates: Vec<StateId>,
    centre: Vec<f64>,
    diff: Vec<f64>,
}

/// The cell for `point` under `choice`; `score(cell)` ranks the candidates of
/// [`CellChoice::BestInEps`]. `None` when no cell is related to the point.
pub fn choose_cell(
    locator: &dyn CellLocator,
    ball: &EpsBall,
    choice: CellChoice,
    point: &[f64],
    score: &dyn Fn(StateId) -> f64,
    scratch: &mut LookupScratch,
) -> Option<StateId> {
    match choice {
        CellChoice::Containing => locator.containing_cell(point),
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
    /// The cell chosen.
    pub cell: StateId,
    /// `min_{a ∈ L_ε(cell)} V(τ(q₀, a), cell)`: the lower bound.
    pub value: f64,
    /// The DFA state after reading the cell's worst-case letter.
    pub dfa_state: DfaStateId,
    /// The policy's input there (`None` when the DFA is already accepting or in a sink).
    pub input: Option<InputId>,
}

/// The value at the abstract point `point` of a concrete initial state: the DFA starts in its
/// initial state and reads the label of the chosen cell (worst case over the letters possible
/// there). `None` when no cell is related to the point.
pub fn initial_value(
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
    Some(InitialValue { cell, value: worst.0, dfa_state: worst.1, input })
}

/// Maps a concrete state to its abstract point, e.g. `(F x^A, P x^E)`.
pub type AbstractMap = dyn Fn(&[f64], &mut [f64]) + Send + Sync;

/// The letter of a concrete output `y`.
pub type OutputLabelling = dyn Fn(&[f64]) -> Letter + Send + Sync;

/// A concrete controller refined from an abstract policy ([`gmdp_core::Controller`]).
///
/// Memory: the DFA state before the current output is read. Each step it reads the label of
/// the output, maps the state to a cell ([`CellChoice`]; with `BestInEps` the score is the
/// value of the current DFA state), and applies the policy's input. When no cell is related
/// to the state (it left the grid) or the DFA is no longer active, it applies `fallback`.
pub struct RefinedController {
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
    abstract_dim: usize,
}

/// Per-episode memory of a [`RefinedController`].
#[derive(Clone, Debug)]
pub struct RefinedMemory {
    /// The DFA state before the current output is read.
    pub dfa_state: DfaStateId,
    /// Steps at which no cell was related to the state.
    pub unrelated_steps: u64,
    point: Vec<f64>,
    scratch: LookupScratch,
}

impl RefinedController {
    /// A refined controller.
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
            abstract_map,
            output_label,
            inputs,
            fallback,
            abstract_dim,
        }
    }

    /// The abstract input for state `x` with the DFA in `q` (after reading the output).
    pub fn decide(
        &self,
        q: DfaStateId,
        x: &[f64],
        memory: &mut RefinedMemory,
    ) -> Option<(StateId, InputId)> {
        if self.dfa.kind(q) != StateKind::Active {
            return None;
        }
        (self.abstract_map)(x, &mut memory.point);
        let values = &self.values;
        let score = |cell: StateId| values.get(q, cell);
        let cell = choose_cell(
            self.locator.as_ref(),
            &self.ball,
            self.choice,
            &memory.point,
            &score,
            &mut memory.scratch,
        )?;
        self.policy.input(q, cell).map(|u| (cell, u))
    }
}

impl Controller for RefinedController {
    type Memory = RefinedMemory;

    fn start(&self, _x: &[f64], _y: &[f64]) -> RefinedMemory {
        RefinedMemory {
            dfa_state: self.dfa.initial(),
            unrelated_steps: 0,
            point: vec![0.0; self.abstract_dim],
            scratch: LookupScratch::default(),
        }
    }

    fn input(&self, memory: &mut RefinedMemory, x: &[f64], y: &[f64], u: &mut [f64]) {
        let q = self.dfa.next(memory.dfa_state, (self.output_label)(y));
        memory.dfa_state = q;
        let input = match self.decide(q, x, memory) {
            Some((_, input)) => input,
            None => {
                if self.dfa.kind(q) == StateKind::Active {
                    memory.unrelated_steps += 1;
                }
                self.fallback
            }
        };
        u.copy_from_slice(&self.inputs[input.index()]);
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

    #[test]
    fn refined_controller_attains_the_abstract_value_in_monte_carlo() {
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
        let x0 = [-4.1];
        let ball = EpsBall::euclidean(1, 0.0);
        let init = initial_value(
            &dfa,
            &labels,
            &syn.lower,
            &syn.policy,
            &line,
            &ball,
            CellChoice::Containing,
            &x0,
        )
        .unwrap();
        assert_eq!(init.cell, StateId::new(11));
        assert!(init.value > 0.3 && init.value < 0.999, "{}", init.value);
        let values = Arc::new(syn.lower.clone());
        let policy = Arc::new(syn.policy.clone());
        let label: Arc<OutputLabelling> = Arc::new(label_of);
        let controller = RefinedController::new(
            dfa.clone(),
            policy,
            values,
            Arc::new(Line { lo: -10.0, h: 0.5, n: 40 }),
            ball,
            CellChoice::Containing,
            Arc::new(|x: &[f64], out: &mut [f64]| out[0] = x[0]),
            label.clone(),
            INPUTS.iter().map(|&u| vec![u]).collect(),
            InputId::new(1),
        );
        let monitor = DfaMonitor::new(dfa, label);
        let runs = 4000;
        let config = McConfig {
            runs,
            seed: 7,
            horizon: 400,
            par: Par::Rayon,
            params: ParamChoice::Fixed(vec![]),
        };
        let summary = run_monte_carlo(&system, &x0, &controller, &monitor, None, &config).unwrap();
        let p = summary.p_empirical.unwrap();
        let se = (init.value * (1.0 - init.value) / runs as f64).sqrt();
        assert!(
            (p - init.value).abs() < 4.0 * se,
            "Monte Carlo {p} vs value {} (4σ = {})",
            init.value,
            4.0 * se
        );
        // A constant controller does worse than the synthesised one.
        let worst = run_monte_carlo(
            &system,
            &x0,
            &gmdp_core::ConstController(vec![-1.0]),
            &monitor,
            None,
            &config,
        )
        .unwrap();
        assert!(worst.p_empirical.unwrap() < p - 0.1);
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
                &labels,
                &syn.lower,
                &syn.policy,
                &line,
                &ball,
                CellChoice::Containing,
                &[x],
            )
            .unwrap();
            let b = initial_value(
                &dfa,
                &labels,
                &syn.lower,
                &syn.policy,
                &line,
                &ball,
                CellChoice::BestInEps,
                &[x],
            )
            .unwrap();
            assert!(b.value >= c.value, "x = {x}: best {} < containing {}", b.value, c.value);
        }
        // Starting inside the target is worth 1 without any decision.
        let ball = EpsBall::euclidean(1, 0.0);
        let t = initial_value(
            &dfa,
            &labels,
            &syn.lower,
            &syn.policy,
            &line,
            &ball,
            CellChoice::Containing,
            &[4.8],
        )
        .unwrap();
        assert_eq!((t.value, t.input), (1.0, None));
    }
}
