//! The contract-based surrogate chain for any agent, environment and simulator.
//!
//! A [`SurrogateCase`] holds the models of the method of Schön, Haesaert and Soudjani
//! (*Formal Control for Uncertain Systems via Contract-Based Probabilistic Surrogates*):
//!
//! | model | what | paper |
//! | --- | --- | --- |
//! | A | the agent, linear-Gaussian, `x⁺ = A(θ^A) x + B u + w` | eq. (agent_car) |
//! | A_r | the reduced agent: A restricted to the states `F` keeps | Prop. 1 |
//! | E | the environment, any expression dynamics, observes `o^E = x^A` | eq. (env_car) |
//! | S | the simulator, linear, `x⁺ = A(θ) x + E o + D d + w`, `o^S = F x^A` | eq. (simulator_car) |
//! | N | the adversaries `d = n_η(x^S, o^S)`, `η ∈ H` (expressions) | Def. 3 |
//! | `(A_r × S)(θ̂, n̂)` | the nominal proxy: linear, gridded | §5–6 |
//! | `A × E` | the concrete closed loop the guarantee is about | §2 |
//!
//! and the chain on them, step by step:
//!
//! 1. [`SurrogateCase::check_inclusion`]: `S(N) ⊒ E` via `P` and `F` with the witness η*
//!    (Definition 3, [`relations::check_inclusion`]): a certificate or a counterexample;
//! 2. [`SurrogateCase::delta1_per_input`]: δ₁(û) of Proposition 1 for `A_r ⪯ A`;
//! 3. [`SurrogateCase::delta2_field`]: δ₂(x̂, û) of Theorem 2 (ambiguity compensation of the
//!    family `(A_r × S)(θ, n_η)` against the nominal proxy);
//! 4. [`prepare`]: the gridding relation (ε₃, δ₃) of the nominal proxy, the abstraction, the
//!    ε-labels grown and shrunk by the relation's reach, and `δ = δ₁ + δ₂ + δ₃` lifted to the
//!    cells ([`crate::chain::lift_delta`]);
//! 5. [`synthesize`] and [`value_at`]: robust value iteration and the bound at a concrete
//!    initial state (the DFA reads the letter of `x₀`);
//! 6. [`controller`] and [`monte_carlo`]: the refined controller of `A × E` (first cell in the
//!    relation's ball, later cells by the gridding relation's coupling), and its Monte Carlo
//!    with the region of validity `X^E` (runs that leave it before ψ is decided count as the
//!    guarantee's event, [`gmdp_core::McSummary::p_bounded`]);
//! 7. [`save`] and [`refined_controller`]: the saved folder and the controller loaded back.
//!
//! The guarantee (docs/soundness.md): with a proved inclusion, computed δ, a verified gridding
//! relation and the sound conventions, `P(ψ holds on A × E, or E leaves X^E before ψ is
//! decided) ≥ p` at every initial state where the bound is `p`.
//!
//! Contract files (`kind = "contract"`, [`crate::contract`]) build a case from TOML; the paper's
//! intersection case study builds the same case from its parameters (`scenarios`).

mod deltas;

use std::path::Path;
use std::sync::Arc;

use abstraction::{Grid, GridCellDelta, GriddingMode, GriddingRelation, InputGrid};
use gmdp_core::expr::{Slot, Var};
use gmdp_core::{
    AmbiguitySet, AxisBox, CellDelta, ConstCellDelta, EnvDisturbance, EpsBall, ExitAction, Expr,
    ExprAdversaryFamily, Gmdp, Interconnection, Labelling, Letter, McConfig, McSummary, Par,
    ValidityAxis, ValidityRegion, interconnect,
};
use nalgebra::{DMatrix, DVector};
use relations::{Projection, ambiguity::DeltaNorm};
use serde_json::{Value, json};
use synth::{
    CellChoice, Dfa, InitialValue, Observer, Policy, RefinedController, SynthConfig, SynthState,
    Synthesis, ValueField,
};

pub use deltas::{Delta1Row, offset_axes, proxy_family_exprs};

use crate::chain::{
    self, Abstraction, AbstractionConfig, ControllerParts, LabelConfig, LinearSystem, ValueLookup,
};
use crate::folder::Staging;
use crate::saved::{self, ModelKind, SaveRecord, SavedFolder};
use crate::{Conventions, DeltaSource, FirstLetter, Gridding, PipelineError, Result};

/// Names of every variable of a case, for rendering expressions and counterexamples.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CaseNames {
    /// A's states.
    pub agent: Vec<String>,
    /// A's inputs.
    pub inputs: Vec<String>,
    /// E's states.
    pub environment: Vec<String>,
    /// S's states.
    pub simulator: Vec<String>,
    /// The hidden variables η.
    pub hidden: Vec<String>,
    /// A's parameters, then E's (shared with S).
    pub params: Vec<String>,
}

impl CaseNames {
    /// The proxy's axis names: A_r's states (F's axes of A), then S's.
    pub fn proxy(&self, f_axes: &[usize]) -> Vec<String> {
        let mut out: Vec<String> = f_axes.iter().map(|&a| self.agent[a].clone()).collect();
        out.extend(self.simulator.iter().cloned());
        out
    }
}

/// The models of one situation (module docs), built and validated.
#[derive(Clone, Debug)]
pub struct SurrogateCase {
    /// A name for messages and folders.
    pub name: String,
    /// A.
    pub agent: Gmdp,
    /// A_r (A restricted to F's axes).
    pub reduced_agent: Gmdp,
    /// F: A's state → A_r's state (the states A_r keeps).
    pub agent_map: Projection,
    /// E (observes `x^A`).
    pub environment: Gmdp,
    /// S (observes `F x^A`; its parameters are E's).
    pub simulator: Gmdp,
    /// P: E's state → S's state.
    pub state_map: Projection,
    /// The adversary family `n_η`, symbolic.
    pub family: Arc<ExprAdversaryFamily>,
    /// `N = { n_η : η ∈ H }`.
    pub ambiguity: AmbiguitySet,
    /// The witness `η*(x^E, o, θ)` of the inclusion.
    pub witness: Vec<Expr>,
    /// η̂: the nominal adversary `n̂ = n_η̂`.
    pub nominal_hidden: Vec<f64>,
    /// The boxes one interval proof of the inclusion may visit.
    pub proof_boxes: usize,
    /// The nominal parameters: A's, then E's.
    pub theta_nominal: Vec<f64>,
    /// The nominal proxy `(A_r × S)(θ̂, n̂)` (linear).
    pub proxy_nominal: Gmdp,
    /// The gridded inputs of the proxy.
    pub inputs: InputGrid,
    /// The atomic propositions over the proxy state, in bit order.
    pub regions: Vec<(String, AxisBox)>,
    /// The scLTL formula over the region names.
    pub formula: String,
    /// Variable names.
    pub names: CaseNames,
    /// What the saved folders record as the model (a fingerprint of the models' data).
    pub fingerprint: String,
}

impl SurrogateCase {
    /// The proxy's state space `X^{A_r} × P(X^E)`.
    pub fn proxy_state_space(&self) -> &AxisBox {
        self.proxy_nominal.state_space()
    }

    /// The dimension of `A × E`'s state (A's states, then E's).
    pub fn concrete_dim(&self) -> usize {
        self.agent.state_dim() + self.environment.state_dim()
    }

    /// The proxy point `(F x^A, P x^E)` of a state of `A × E`.
    pub fn proxy_of(&self, x: &[f64]) -> Vec<f64> {
        let n_a = self.agent.state_dim();
        let mut out = self.agent_map.apply(&x[..n_a]);
        out.extend(self.state_map.apply(&x[n_a..]));
        out
    }

    /// The concrete closed loop `A × E` (`o^E = x^A`, E's parameters after A's).
    ///
    /// # Errors
    /// When the models do not fit together.
    pub fn closed_loop(&self) -> Result<Gmdp> {
        interconnect(
            &self.agent,
            &self.environment,
            &Interconnection::standard(),
            EnvDisturbance::External,
        )
        .map_err(|e| PipelineError::core("the closed loop A × E", e))
    }

    /// The region of validity of the Monte Carlo on `A × E`: E's coordinates discard (X^E,
    /// where the inclusion is proved), A's fail (they leave the proxy's domain).
    pub fn validity_region(&self) -> ValidityRegion {
        let n_a = self.agent.state_dim();
        let mut axes = Vec::new();
        let xe = self.environment.state_space();
        for i in 0..self.environment.state_dim() {
            axes.push(ValidityAxis {
                state_axis: n_a + i,
                interval: xe.interval(i),
                name: self.names.environment.get(i).cloned().unwrap_or_else(|| format!("x^E[{i}]")),
                class: "environment".into(),
                action: ExitAction::Discard,
            });
        }
        let xa = self.agent.state_space();
        for i in 0..n_a {
            axes.push(ValidityAxis {
                state_axis: i,
                interval: xa.interval(i),
                name: self.names.agent.get(i).cloned().unwrap_or_else(|| format!("x^A[{i}]")),
                class: "agent".into(),
                action: ExitAction::Fail,
            });
        }
        ValidityRegion { axes }
    }

    /// The proposition names in bit order.
    pub fn propositions(&self) -> Vec<String> {
        self.regions.iter().map(|(n, _)| n.clone()).collect()
    }

    /// The letter of a proxy point or concrete output `y = (F x^A, P x^E)` (closed boxes).
    pub fn output_letter(&self, y: &[f64], propositions: &[String]) -> Letter {
        letter_of(&self.regions, y, propositions)
    }

    /// The nominal proxy as the chain's [`LinearSystem`]: `A`, `B`, the offset, `B_w =
    /// diag(σ)` (the proxy's noise must be diagonal), `C = I`, the inputs and the regions.
    ///
    /// # Errors
    /// When the proxy's noise is not a diagonal Gaussian.
    pub fn system(&self) -> Result<LinearSystem> {
        let proxy = &self.proxy_nominal;
        let linear = proxy
            .dynamics()
            .as_linear()
            .ok_or_else(|| PipelineError::Failed("the nominal proxy is not linear".into()))?;
        let gmdp_core::Noise::Gaussian(cov) = proxy.noise() else {
            return Err(PipelineError::Failed("the nominal proxy's noise is not Gaussian".into()));
        };
        if !cov.is_diagonal() {
            return Err(PipelineError::setting(
                "noise",
                "the proxy's noise covariance (A_r's and S's) must be diagonal for the grid kernels",
            ));
        }
        let sd = cov.std_devs();
        let n = sd.len();
        Ok(LinearSystem {
            name: format!("{} proxy", self.name),
            a: linear.base_state_matrix().clone(),
            b: linear.input_matrix().clone(),
            offset: linear.offset().clone(),
            noise_factor: DMatrix::from_diagonal(&DVector::from_row_slice(&sd)),
            grid_std_devs: sd,
            output: DMatrix::identity(n, n),
            output_axes: (0..n).collect(),
            inputs: self.inputs.clone(),
            regions: self.regions.clone(),
            domain: None,
        })
    }

    /// The grid over the proxy state space with `counts` cells per axis, extended by
    /// `margin` cells of the same width beyond every face (cells beyond the domain are then
    /// labelled by the regions instead of lost mass).
    ///
    /// # Errors
    /// When the counts do not fit the proxy.
    pub fn grid(&self, counts: &[usize], margin: usize) -> Result<Grid> {
        let n = self.proxy_state_space().dim();
        if counts.len() != n {
            return Err(PipelineError::setting(
                "--cells",
                format!(
                    "the proxy has {n} axes ({}), got {} count(s)",
                    self.proxy_axis_names().join(", "),
                    counts.len()
                ),
            ));
        }
        let inner = Grid::new(self.proxy_state_space().clone(), counts.to_vec())
            .map_err(|e| PipelineError::setting(format!("--cells {counts:?}"), e.to_string()))?;
        if margin == 0 {
            return Ok(inner);
        }
        let d = inner.domain();
        let m = margin as f64;
        let lower: Vec<f64> = (0..n).map(|a| d.lower()[a] - m * inner.widths()[a]).collect();
        let upper: Vec<f64> = (0..n).map(|a| d.upper()[a] + m * inner.widths()[a]).collect();
        let counts: Vec<usize> = counts.iter().map(|c| c + 2 * margin).collect();
        let domain = AxisBox::new(lower, upper).map_err(|e| {
            PipelineError::setting(format!("--grid-margin {margin}"), e.to_string())
        })?;
        Grid::new(domain, counts)
            .map_err(|e| PipelineError::setting(format!("--grid-margin {margin}"), e.to_string()))
    }

    /// The proxy's axis names.
    pub fn proxy_axis_names(&self) -> Vec<String> {
        self.names.proxy(self.agent_map.axes())
    }

    /// The renderer of proxy-space variables (states, parameters, hidden variables, inputs).
    pub fn proxy_var_name(&self, v: Var) -> String {
        let names = self.proxy_axis_names();
        let pick = |list: &[String]| list.get(v.idx()).cloned().unwrap_or_else(|| v.to_string());
        match v.slot {
            Slot::State => pick(&names),
            Slot::Param => pick(&self.names.params),
            Slot::Hidden => pick(&self.names.hidden),
            Slot::Input => pick(&self.names.inputs),
            _ => v.to_string(),
        }
    }

    /// The renderer of E-space variables (E's states, A's states as observations, E's
    /// parameters).
    pub fn env_var_name(&self, v: Var) -> String {
        let n_pa = self.agent.param_dim();
        let pick =
            |list: &[String], i: usize| list.get(i).cloned().unwrap_or_else(|| v.to_string());
        match v.slot {
            Slot::State => pick(&self.names.environment, v.idx()),
            Slot::Observation => pick(&self.names.agent, v.idx()),
            Slot::Param => pick(&self.names.params, n_pa + v.idx()),
            _ => v.to_string(),
        }
    }
}

/// The settings of one run of the chain.
#[derive(Clone, Debug, PartialEq)]
pub struct CaseSettings {
    /// Cells per proxy axis.
    pub counts: Vec<usize>,
    /// Cells added beyond every face of the proxy domain.
    pub margin: usize,
    /// Exact or compatible kernels.
    pub gridding: Gridding,
    /// ε of the labels (and of the initial ball without a relation).
    pub epsilon: f64,
    /// ε₃ of the gridding relation.
    pub relation_epsilon: f64,
    /// Where δ comes from.
    pub delta: DeltaSource,
    /// The norm of Theorem 2's offset.
    pub delta2_norm: DeltaNorm,
    /// The soundness conventions.
    pub conventions: Conventions,
    /// Memory limit of the operator (GiB).
    pub memory_limit_gib: f64,
    /// The precision of the operator and the value iteration (docs/soundness.md §8,
    /// "Single precision"; f32 on the tensor operators only).
    pub precision: gmdp_core::Precision,
}

/// The kernel of a gridding word (the compatible kernels with tolerance 10⁻⁶).
pub fn kernel(gridding: Gridding) -> GriddingMode {
    match gridding {
        Gridding::Exact => GriddingMode::Exact,
        Gridding::Compatible => GriddingMode::COMPATIBLE_DEFAULT,
    }
}

/// The automaton of the case's formula over its regions.
///
/// # Errors
/// When the formula does not parse or its automaton exceeds the caps.
pub fn automaton(case: &SurrogateCase) -> std::result::Result<Dfa, synth::SynthError> {
    Dfa::from_formula_text(&case.formula, &case.propositions())
}

/// Everything the synthesis of one run needs.
pub struct Prepared {
    /// The nominal proxy.
    pub system: LinearSystem,
    /// The abstraction (grid, inputs, operator, labels).
    pub abstraction: Abstraction,
    /// The gridding relation (δ computed).
    pub relation: Option<GriddingRelation>,
    /// δ(x̂, û) of every backup.
    pub delta: Box<dyn CellDelta>,
    /// The parts of a computed δ (JSON; `null` otherwise).
    pub delta_parts: Value,
    /// The relation's ball (the Euclidean ε-ball without a relation).
    pub ball: EpsBall,
    /// The coupling's `Ā` (δ computed).
    pub coupling_a_bar: Option<DMatrix<f64>>,
    /// The labels' reach per axis (`None`: ε).
    pub reach: Option<Vec<f64>>,
    /// Seconds spent on the gridding relation.
    pub relation_s: f64,
    /// Seconds spent on the abstraction and δ.
    pub build_s: f64,
}

/// Step 4 of the module docs.
///
/// # Errors
/// When the grid does not fit the proxy, no relation exists at ε₃, the operator exceeds the
/// memory limit, or a part of δ cannot be computed.
pub fn prepare(case: &SurrogateCase, settings: &CaseSettings) -> Result<Prepared> {
    let system = case.system()?;
    let mode = kernel(settings.gridding);
    let t = std::time::Instant::now();
    let relation = match settings.delta {
        DeltaSource::Computed => {
            let grid = case.grid(&settings.counts, 0)?;
            Some(
                chain::gridding_relation(
                    &system,
                    &grid,
                    mode,
                    settings.relation_epsilon,
                    &abstraction::LmiSettings::DEFAULT,
                )
                .map_err(|e| crate::InputError::Invalid(format!("δ₃ (gridding relation): {e}")))?,
            )
        }
        _ => None,
    };
    let relation_s = t.elapsed().as_secs_f64();
    let t = std::time::Instant::now();
    let reach = chain::label_reach(settings.conventions.reach, relation.as_ref());
    let grid = case.grid(&settings.counts, settings.margin)?;
    let config = AbstractionConfig {
        kernel: mode,
        truncation: 1e-12,
        labels: LabelConfig {
            epsilon: settings.epsilon,
            norm: abstraction::LabelNorm::Inf,
            faces: settings.conventions.faces,
            reach: reach.clone(),
        },
        limit: abstraction::MemoryLimit::gib(settings.memory_limit_gib),
        synthesis: None,
        precision: settings.precision,
    };
    let abstraction = chain::build_abstraction(&system, grid, &config)
        .map_err(|e| PipelineError::abstraction("building the abstraction", e.into_inner()))?;
    let (delta, delta_parts): (Box<dyn CellDelta>, Value) = match (settings.delta, &relation) {
        (DeltaSource::Const(x), _) => (Box::new(ConstCellDelta(x)), Value::Null),
        (DeltaSource::Computed, Some(rel)) => {
            let (d, parts) = computed_delta(case, rel, &abstraction, settings.delta2_norm)?;
            (Box::new(d), parts)
        }
        _ => (Box::new(ConstCellDelta(0.0)), Value::Null),
    };
    let ball = match &relation {
        Some(rel) => chain::relation_ball(&abstraction.grid, rel.epsilon, Some(&rel.d)),
        None => chain::relation_ball(&abstraction.grid, settings.epsilon, None),
    };
    let coupling_a_bar =
        relation.as_ref().map(|rel| chain::closed_loop(&system, &abstraction.grid, mode, rel));
    Ok(Prepared {
        system,
        abstraction,
        relation,
        delta,
        delta_parts,
        ball,
        coupling_a_bar,
        reach,
        relation_s,
        build_s: t.elapsed().as_secs_f64(),
    })
}

impl Prepared {
    /// The coupling rule of the relation (docs/soundness.md), when δ was computed.
    pub fn coupling(&self, gridding: Gridding) -> Option<synth::CouplingRule> {
        self.coupling_a_bar.as_ref().map(|a_bar| {
            chain::coupling_rule(
                &self.system,
                a_bar,
                gridding == Gridding::Compatible,
                &self.abstraction.grid,
            )
        })
    }

    /// The memory of a synthesis on this abstraction beyond the labelling, in bytes.
    pub fn synthesis_memory_bytes(&self, dfa: &Dfa, upper_bound: bool) -> u64 {
        let abs = &self.abstraction;
        synth::memory_estimate_for(
            abs.grid.n_cells(),
            abs.inputs.len(),
            chain::n_active(dfa),
            upper_bound,
            abs.operator.in_place_is_free(),
            abs.operator.precision(),
            abs.operator.narrow_argmax(),
        ) + abs.operator.scratch_bytes()
            + abs.operator.held_bytes()
    }
}

/// δ(x̂, û) = δ₁(û) + δ₂(x̂) + δ₃ on the abstraction's grid: δ₃ and D from the gridding
/// relation, δ₁ per input (Proposition 1) and the δ₂ field under `norm` (Theorem 2), lifted by
/// [`chain::lift_delta`] over the proxy axes the δ₂ offsets read. Returns the field and a JSON
/// record of its parts.
///
/// # Errors
/// When a part cannot be computed or lies outside [0, 1].
pub fn computed_delta(
    case: &SurrogateCase,
    relation: &GriddingRelation,
    abs: &Abstraction,
    norm: DeltaNorm,
) -> Result<(GridCellDelta, Value)> {
    let delta1: Vec<f64> = case.delta1_per_input()?.iter().map(|r| r.delta1).collect();
    let field = case.delta2_field(norm, None)?;
    let axes = offset_axes(&field);
    let lifted = chain::lift_delta(
        &abs.grid,
        &relation.d,
        relation.epsilon,
        relation.delta,
        &delta1,
        &field,
        &axes,
        abs.inputs.points(),
    )?;
    let parts = json!({
        "delta1_per_input": delta1,
        "delta2_norm": norm.as_str(),
        "delta2_max_lifted": CellDelta::max(&lifted) - relation.delta - delta1.iter().copied().fold(0.0, f64::max),
        "delta3": relation.delta,
        "delta3_r": relation.r,
        "delta3_route": relation.route.name(),
        "delta3_verified": relation.verification.verified,
    });
    Ok((lifted, parts))
}

/// Step 5: robust value iteration of `dfa` on the prepared abstraction.
///
/// # Errors
/// When the inputs do not fit together or a resume state does not fit the run.
pub fn synthesize(
    prepared: &Prepared,
    labels: &dyn Labelling,
    dfa: &Dfa,
    delta: &dyn CellDelta,
    config: &SynthConfig,
    observer: &mut dyn Observer,
    resume: Option<SynthState>,
) -> Result<Synthesis> {
    chain::synthesize(&prepared.abstraction.operator, labels, dfa, delta, config, observer, resume)
        .map_err(|e| PipelineError::synth("synthesis", e))
}

/// Step 5: the bound at the concrete initial state `x0` (of `A × E`) under `choice`: the cell
/// is chosen around the proxy point `(F x^A, P x^E)` and the DFA reads the letter of `x0`
/// ([`FirstLetter::Concrete`]) or the worst letter under ε at the cell.
#[allow(clippy::too_many_arguments)]
pub fn value_at(
    case: &SurrogateCase,
    prepared: &Prepared,
    labels: &dyn Labelling,
    dfa: &Dfa,
    values: &ValueField,
    policy: &Policy,
    first_letter: FirstLetter,
    choice: CellChoice,
    x0: &[f64],
) -> Option<InitialValue> {
    let lookup = ValueLookup {
        dfa,
        labels,
        values,
        policy,
        grid: &prepared.abstraction.grid,
        ball: &prepared.ball,
        first_letter,
    };
    let y = case.proxy_of(x0);
    chain::initial_value_at(&lookup, choice, &y, case.output_letter(&y, dfa.propositions()))
}

/// The coupling rule of the proxy's gridding relation from a recorded `Ā`.
///
/// # Errors
/// When `Ā` does not fit the proxy.
pub fn coupling_rule(
    case: &SurrogateCase,
    a_bar: &DMatrix<f64>,
    mode: GriddingMode,
    grid: &Grid,
) -> Result<synth::CouplingRule> {
    let system = case.system()?;
    let n = system.a.nrows();
    if a_bar.nrows() != n || a_bar.ncols() != n {
        return Err(PipelineError::Failed(format!(
            "the coupling's Ā is {}×{}, the proxy has {n} axes",
            a_bar.nrows(),
            a_bar.ncols()
        )));
    }
    Ok(chain::coupling_rule(&system, a_bar, matches!(mode, GriddingMode::Compatible { .. }), grid))
}

/// The letter of a concrete output for the controller and the monitor.
pub fn output_labelling(
    case: &SurrogateCase,
    propositions: &[String],
) -> Arc<synth::OutputLabelling> {
    let regions = case.regions.clone();
    let propositions = propositions.to_vec();
    Arc::new(move |y: &[f64]| letter_of(&regions, y, &propositions))
}

/// The letter of `y` over `propositions`: bit `k` set when `y` lies in the (closed) region
/// named by proposition `k`.
fn letter_of(regions: &[(String, AxisBox)], y: &[f64], propositions: &[String]) -> Letter {
    let mut letter = 0;
    for (bit, name) in propositions.iter().enumerate() {
        if let Some((_, b)) = regions.iter().find(|(n, _)| n == name)
            && b.contains(y)
        {
            letter |= 1 << bit;
        }
    }
    letter
}

/// Step 6: the refined controller of `A × E`: the concrete state maps to `(F x^A, P x^E)`,
/// the first cell is chosen under `choice` in the relation's ball, later cells follow
/// `coupling` (the proved refinement) or are chosen again at every step (NOT a guarantee);
/// the fallback is the input closest to the middle of U.
///
/// # Errors
/// When there are no inputs.
#[allow(clippy::too_many_arguments)]
pub fn controller(
    case: &SurrogateCase,
    dfa: Arc<Dfa>,
    policy: Arc<Policy>,
    values: Arc<ValueField>,
    grid: Arc<Grid>,
    ball: EpsBall,
    choice: CellChoice,
    inputs: Vec<Vec<f64>>,
    coupling: Option<synth::CouplingRule>,
) -> Result<RefinedController> {
    if inputs.is_empty() {
        return Err(PipelineError::Failed("no inputs".into()));
    }
    let centre = case.agent.input_space().map_or_else(
        || vec![0.0; inputs[0].len()],
        |u| (0..u.dim()).map(|i| 0.5 * (u.interval(i).0 + u.interval(i).1)).collect(),
    );
    let fallback = chain::fallback_input(&inputs, &centre);
    let n_a = case.agent.state_dim();
    let f_axes = case.agent_map.axes().to_vec();
    let p_axes = case.state_map.axes().to_vec();
    let parts = ControllerParts {
        labelling: output_labelling(case, dfa.propositions()),
        dfa,
        policy,
        values,
        grid,
        ball,
        choice,
        map: Arc::new(move |x: &[f64], out: &mut [f64]| {
            for (k, &a) in f_axes.iter().enumerate() {
                out[k] = x[a];
            }
            for (k, &a) in p_axes.iter().enumerate() {
                out[f_axes.len() + k] = x[n_a + a];
            }
        }),
        inputs,
        fallback,
    };
    Ok(chain::refined_controller(parts, coupling))
}

/// Step 6: Monte Carlo of `A × E` from the concrete state `x0` under `controller`, monitored
/// by `dfa` on the outputs `(F x^A, P x^E)`, with the region of validity.
///
/// # Errors
/// When the closed loop cannot be built or the inputs do not fit it.
pub fn monte_carlo<C: gmdp_core::Controller>(
    case: &SurrogateCase,
    controller: &C,
    dfa: Arc<Dfa>,
    x0: &[f64],
    config: &McConfig,
) -> Result<McSummary> {
    let system = case.closed_loop()?;
    let labelling = output_labelling(case, dfa.propositions());
    let validity = case.validity_region();
    chain::monte_carlo(&system, x0, controller, dfa, labelling, Some(&validity), config)
        .map_err(|e| PipelineError::core("Monte Carlo of A × E", e))
}

/// A Monte-Carlo configuration: `runs` episodes of at most `horizon` steps at θ̂.
pub fn mc_config(case: &SurrogateCase, runs: u64, seed: u64, horizon: usize) -> McConfig {
    McConfig {
        runs,
        seed,
        horizon,
        par: Par::Rayon,
        params: gmdp_core::ParamChoice::Fixed(case.theta_nominal.clone()),
    }
}

/// What a saved folder of a case records besides the synthesis itself.
#[derive(Clone, Debug)]
pub struct SaveInfo<'a> {
    /// The model kind (a contract file, or the intersection case study).
    pub kind: ModelKind,
    /// Scenario name.
    pub scenario: &'a str,
    /// The contract file (path and text), stored as `model.toml`.
    pub model_file: Option<(&'a str, &'a str)>,
    /// Conventions and settings (the header's `settings`).
    pub settings: Value,
}

/// Step 7: saves the synthesis of a run into the staging folder and puts it in place.
///
/// # Errors
/// When a file cannot be written.
pub fn save(
    stage: Staging,
    case: &SurrogateCase,
    info: &SaveInfo<'_>,
    prepared: &Prepared,
    dfa: &Dfa,
    result: &Synthesis,
) -> Result<()> {
    let abs = &prepared.abstraction;
    let record = SaveRecord {
        kind: info.kind,
        scenario: info.scenario,
        model_file: info.model_file.map(|(path, _)| path),
        model_fingerprint: case.fingerprint.clone(),
        model_text: info.model_file.map(|(_, text)| text),
        formula: Some(&case.formula),
        grid: &abs.grid,
        inputs: abs.inputs.points(),
        labels: &abs.labels,
        dfa,
        synthesis: result,
        settings: info.settings.clone(),
        relation_d: prepared.relation.as_ref().map(|r| &r.d),
        coupling_a_bar: prepared.coupling_a_bar.as_ref(),
        label_reach_values: Some(abs.labels.reach().to_vec()),
        delta: None,
        summary: None,
        report: None,
    };
    saved::save(stage, &record)
}

/// Step 7: the refined controller of a saved folder ([`controller`]); `refinement` overrides
/// the saved rule.
///
/// # Errors
/// When the folder does not verify, or holds a controller of another model.
pub fn refined_controller(
    case: &SurrogateCase,
    dir: &Path,
    refinement: Option<crate::RefinementKind>,
) -> Result<RefinedController> {
    use crate::RefinementKind;
    let folder = SavedFolder::open(dir)?;
    let manifest = dir.join(crate::folder::MANIFEST);
    if folder.model_fingerprint != case.fingerprint {
        return Err(PipelineError::folder(
            dir,
            format!(
                "{}: the controller was synthesised for another model (fingerprint {}, this one {})",
                manifest.display(),
                folder.model_fingerprint,
                case.fingerprint
            ),
        ));
    }
    let hp = folder.header_path();
    let formula = folder
        .formula
        .clone()
        .ok_or_else(|| PipelineError::folder(dir, format!("{}: no formula", hp.display())))?;
    let dfa = Dfa::from_formula_text(&formula, &folder.propositions)
        .map_err(|e| PipelineError::folder(dir, format!("{}: formula: {e}", hp.display())))?;
    let coupling = match refinement.unwrap_or(folder.refinement) {
        RefinementKind::PerStep => None,
        RefinementKind::Coupled => {
            let a_bar = folder.coupling_a_bar.clone().ok_or_else(|| {
                PipelineError::folder(
                    dir,
                    format!(
                        "{}: the folder has no coupling (δ was not computed): --refinement coupled needs the gridding relation",
                        dir.display()
                    ),
                )
            })?;
            Some(coupling_rule(case, &a_bar, kernel(folder.gridding), &folder.grid)?)
        }
    };
    let grid = Arc::new(folder.grid.clone());
    let inputs = folder.inputs.clone();
    let (ball, choice) = (folder.ball(), folder.choice);
    let arrays = folder.arrays(&dfa)?;
    controller(
        case,
        Arc::new(dfa),
        Arc::new(arrays.policy),
        Arc::new(arrays.values),
        grid,
        ball,
        choice,
        inputs,
        coupling,
    )
}

#[cfg(test)]
mod tests;
