//! The generic chain, one function per step, for any linear-Gaussian system on a grid:
//!
//! 1. [`gridding_relation`]: the gridding relation `(ε, δ)` of the nominal model on the grid
//!    (an `(ε, δ)`-sub-simulation relation, Definition 5), whose ellipsoid gives the labels'
//!    reach ([`label_reach`]) and the coupling of the refined controller;
//! 2. [`build_abstraction`]: the Bellman operator (the matrix-free tensor operators when `A`
//!    has their per-axis structure, else explicit sparse rows), its memory checked against
//!    the limit before anything of the grid's size is allocated, and the ε-labels
//!    ([`labelling`]);
//! 3. [`synthesize`]: robust value iteration on the product with the DFA, with a δ field,
//!    progress through a [`synth::Observer`] and, optionally, from a checkpoint;
//! 4. [`relation_ball`] and [`initial_values`]: the lower bound at a concrete initial state
//!    under both initial-cell rules, the DFA reading the state's own letter
//!    ([`FirstLetter::Concrete`]) or the worst letter at the cell;
//! 5. [`coupling_rule`], [`refined_controller`] and [`monte_carlo`]: the concrete controller
//!    (first cell in the relation's ball, then the relation's coupling) and closed-loop runs
//!    of a concrete system monitored by the DFA.
//!
//! The model-file chain ([`crate::linear`]) and the paper's case study (`scenarios`) are both
//! assembled from these functions. Nothing here reads files or prints.

use std::sync::Arc;

use abstraction::sparse::{build_sparse_from_fn, sparse_memory_estimate};
use abstraction::{
    AbstractionError, CompatibleOperator, EpsLabelling, ExactOperator, FactoredModel, Grid,
    GridCellDelta, GriddingMode, GriddingProblem, GriddingRelation, InputGrid, LabelFaces,
    LabelNorm, LabelSpec, LmiSettings, MemoryEstimate, MemoryLimit, OperatorConfig,
};
use gmdp_core::{
    AxisBox, BellmanOperator, CellDelta, Controller, EpsBall, Gmdp, InputId, Labelling, Letter,
    McConfig, McSummary, Precision, ValidityRegion, run_monte_carlo,
};
use nalgebra::{DMatrix, DVector};
use synth::{
    AbstractMap, CellChoice, CouplingRule, Dfa, DfaMonitor, InitialValue, Observer,
    OutputLabelling, Policy, RefinedController, Refinement, SynthConfig, SynthError, SynthState,
    Synthesis, ValueField, initial_value, initial_value_unknown_letter, synthesize_from,
    synthesize_in,
};

use crate::PipelineError;
use crate::soundness::{FirstLetter, ReachSource};

#[cfg(test)]
mod precision_tests;

/// A linear-Gaussian system to abstract on a grid:
/// `x⁺ = A x + B u + c + B_w w`, `w ~ N(0, I)`, output `y = C x` with `C` a selection of
/// state axes, regions over `y` (the atomic propositions, in bit order).
#[derive(Clone, Debug)]
pub struct LinearSystem {
    /// A name for messages.
    pub name: String,
    /// `A` (at the nominal parameters θ̂).
    pub a: DMatrix<f64>,
    /// `B`.
    pub b: DMatrix<f64>,
    /// The offset `c`.
    pub offset: DVector<f64>,
    /// `B_w` with `Σ = B_w B_wᵀ` (the relation's noise input).
    pub noise_factor: DMatrix<f64>,
    /// The standard deviations the grid kernels spread with (the noise's, per axis).
    pub grid_std_devs: Vec<f64>,
    /// `C` (the relation's output).
    pub output: DMatrix<f64>,
    /// The state axes `C` selects (the ε-labels are computed per output axis).
    pub output_axes: Vec<usize>,
    /// The gridded inputs.
    pub inputs: InputGrid,
    /// The atomic propositions: `(name, box over y)`.
    pub regions: Vec<(String, AxisBox)>,
    /// The domain proposition ("the state lies in the grid's box"), appended after the
    /// regions, when the specification is taken in product with it.
    pub domain: Option<String>,
}

/// The gridding-relation problem of `system` on `grid` under `kernel` at `epsilon`.
pub fn gridding_problem(
    system: &LinearSystem,
    grid: &Grid,
    kernel: GriddingMode,
    epsilon: f64,
) -> GriddingProblem {
    GriddingProblem::new(
        system.a.clone(),
        system.noise_factor.clone(),
        system.output.clone(),
        grid,
        kernel,
        epsilon,
    )
}

/// Step 1: the gridding relation of `system` on `grid` (verified; check
/// `relation.verification.verified` before using its δ).
///
/// # Errors
/// When the line search finds no relation at ε (e.g. the grid error exceeds ε).
pub fn gridding_relation(
    system: &LinearSystem,
    grid: &Grid,
    kernel: GriddingMode,
    epsilon: f64,
    lmi: &LmiSettings,
) -> Result<GriddingRelation, AbstractionError> {
    abstraction::gridding_relation(&gridding_problem(system, grid, kernel, epsilon), lmi)
}

/// The labels' reach per state axis: the relation's `ε √((D⁻¹)_ii)` when there is a relation
/// and `source` asks for it, else `None` (ε on every axis).
pub fn label_reach(source: ReachSource, relation: Option<&GriddingRelation>) -> Option<Vec<f64>> {
    match (source, relation) {
        (ReachSource::Relation, Some(rel)) => rel.reach(),
        _ => None,
    }
}

/// How the ε-labels are computed.
#[derive(Clone, Debug, PartialEq)]
pub struct LabelConfig {
    /// ε.
    pub epsilon: f64,
    /// The ball (∞-norm box or Euclidean).
    pub norm: LabelNorm,
    /// Which faces move.
    pub faces: LabelFaces,
    /// The reach per axis ([`label_reach`]); `None`: ε.
    pub reach: Option<Vec<f64>>,
}

/// The ε-labels of the regions (and of the domain proposition, appended last) on `grid`.
///
/// # Errors
/// When a region does not fit the grid's output axes or there are too many propositions.
pub fn labelling(
    system: &LinearSystem,
    grid: &Grid,
    config: &LabelConfig,
) -> Result<EpsLabelling, AbstractionError> {
    let mut spec = LabelSpec::new(
        system.output_axes.clone(),
        system.regions.clone(),
        config.epsilon,
        config.norm,
        config.faces,
    );
    if let Some(name) = &system.domain {
        spec = spec.with_domain(name.clone());
    }
    spec.reach = config.reach.clone();
    EpsLabelling::from_spec(grid, spec)
}

/// How the abstraction is built.
#[derive(Clone, Debug)]
pub struct AbstractionConfig {
    /// The kernel (exact, or compatible with its truncation).
    pub kernel: GriddingMode,
    /// Entries below this are dropped from explicit sparse rows (lost mass).
    pub truncation: f64,
    /// The labels.
    pub labels: LabelConfig,
    /// The memory limit of the operator (and of the synthesis, with `synthesis`).
    pub limit: MemoryLimit,
    /// When given, the synthesis' value arrays are counted in the estimate checked before
    /// anything is allocated: `(active DFA states, with an upper bound)`.
    pub synthesis: Option<(usize, bool)>,
    /// The precision of the operator and the value iteration (f64 unless asked; f32 only on
    /// the tensor operators, docs/soundness.md §8, "Single precision").
    pub precision: Precision,
}

/// The Bellman operator of an abstraction, in the precision it was built in.
pub enum Operator {
    /// Double precision (every route).
    F64(Box<dyn BellmanOperator>),
    /// Single precision (the tensor operators).
    F32(Box<dyn BellmanOperator<f32>>),
}

impl Operator {
    /// Its precision.
    pub fn precision(&self) -> Precision {
        match self {
            Operator::F64(_) => Precision::F64,
            Operator::F32(_) => Precision::F32,
        }
    }

    /// The f64 operator (`None` for an f32 one).
    pub fn as_f64(&self) -> Option<&dyn BellmanOperator> {
        match self {
            Operator::F64(op) => Some(op.as_ref()),
            Operator::F32(_) => None,
        }
    }

    /// Number of states.
    pub fn n_states(&self) -> usize {
        match self {
            Operator::F64(op) => op.n_states(),
            Operator::F32(op) => op.n_states(),
        }
    }

    /// [`BellmanOperator::in_place_is_free`].
    pub fn in_place_is_free(&self) -> bool {
        match self {
            Operator::F64(op) => op.in_place_is_free(),
            Operator::F32(op) => op.in_place_is_free(),
        }
    }

    /// Whether a synthesis on it keeps its argmax in one byte per cell
    /// ([`synth::uses_narrow_argmax`]).
    pub fn narrow_argmax(&self) -> bool {
        match self {
            Operator::F64(op) => synth::uses_narrow_argmax(op.as_ref()),
            Operator::F32(op) => synth::uses_narrow_argmax(op.as_ref()),
        }
    }

    /// [`BellmanOperator::scratch_bytes`].
    pub fn scratch_bytes(&self) -> u64 {
        match self {
            Operator::F64(op) => op.scratch_bytes(),
            Operator::F32(op) => op.scratch_bytes(),
        }
    }

    /// [`BellmanOperator::held_bytes`].
    pub fn held_bytes(&self) -> u64 {
        match self {
            Operator::F64(op) => op.held_bytes(),
            Operator::F32(op) => op.held_bytes(),
        }
    }
}

/// The finite abstraction of a linear system.
pub struct Abstraction {
    /// The grid.
    pub grid: Grid,
    /// The gridded inputs.
    pub inputs: InputGrid,
    /// The Bellman operator (in the precision of [`AbstractionConfig::precision`]).
    pub operator: Operator,
    /// `tensor` (matrix-free, per-axis structure) or `sparse` (explicit rows).
    pub route: &'static str,
    /// The ε-labels.
    pub labels: EpsLabelling,
    /// The standard deviations the kernels spread with.
    pub grid_std_devs: Vec<f64>,
    /// The memory estimate that was checked.
    pub memory: MemoryEstimate,
}

/// The step of [`build_abstraction`] that failed, with the abstraction crate's error.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum BuildError {
    /// The model does not fit the grid (the operator could not be set up).
    #[error(transparent)]
    Model(AbstractionError),
    /// The estimate exceeds the memory limit (refused before allocating).
    #[error(transparent)]
    Memory(AbstractionError),
    /// The operator could not be built.
    #[error(transparent)]
    Operator(AbstractionError),
    /// The ε-labels could not be computed.
    #[error(transparent)]
    Labels(AbstractionError),
}

impl BuildError {
    /// The abstraction crate's error.
    pub fn into_inner(self) -> AbstractionError {
        match self {
            BuildError::Model(e)
            | BuildError::Memory(e)
            | BuildError::Operator(e)
            | BuildError::Labels(e) => e,
        }
    }
}

enum Route {
    Tensor(Box<FactoredModel>),
    Sparse,
}

fn memory_or_operator(e: AbstractionError) -> BuildError {
    match e {
        AbstractionError::MemoryLimit { .. } => BuildError::Memory(e),
        other => BuildError::Operator(other),
    }
}

/// Step 2: the operator and the labels of `system` on `grid` (see the module docs).
///
/// # Errors
/// [`BuildError`] names the step.
pub fn build_abstraction(
    system: &LinearSystem,
    grid: Grid,
    config: &AbstractionConfig,
) -> Result<Abstraction, BuildError> {
    let inputs = system.inputs.clone();
    let std_devs = &system.grid_std_devs;
    let op_config = OperatorConfig::with_limit(config.limit);
    let route = match FactoredModel::from_linear(
        grid.clone(),
        inputs.clone(),
        &system.a,
        &system.b,
        Some(&system.offset),
        std_devs,
    ) {
        Ok(model) => Route::Tensor(Box::new(model)),
        Err(AbstractionError::Structure { .. }) => Route::Sparse,
        Err(e) => return Err(BuildError::Model(e)),
    };
    let f32 = config.precision == Precision::F32;
    if f32 && matches!(route, Route::Sparse) {
        return Err(BuildError::Operator(AbstractionError::Invalid {
            field: "precision",
            reason: "f32 runs on the tensor operators only; this model has no per-axis \
                     structure (explicit sparse rows are f64)"
                .into(),
        }));
    }
    let operator_estimate = match (&route, config.kernel) {
        (Route::Tensor(m), GriddingMode::Exact) if f32 => {
            ExactOperator::<f32>::memory_estimate_in(m, &op_config)
        }
        (Route::Tensor(m), GriddingMode::Exact) => ExactOperator::memory_estimate(m, &op_config),
        (Route::Tensor(m), GriddingMode::Compatible { .. }) if f32 => {
            Ok(CompatibleOperator::<f32>::memory_estimate_in(m))
        }
        (Route::Tensor(m), GriddingMode::Compatible { .. }) => {
            Ok(CompatibleOperator::memory_estimate(m))
        }
        (Route::Sparse, k) => {
            Ok(sparse_memory_estimate(&grid, inputs.len(), std_devs, k, config.truncation))
        }
    }
    .map_err(BuildError::Model)?;
    let memory = match config.synthesis {
        Some((n_active, upper_bound)) => {
            // In place (no output array) on the exact operator always, on the compatible one
            // with the separable gather; the sparse operator backs up into a second array.
            let in_place = match (&route, config.kernel) {
                (Route::Tensor(_), GriddingMode::Exact) => true,
                (Route::Tensor(m), GriddingMode::Compatible { .. }) => {
                    CompatibleOperator::in_place_for(m)
                }
                (Route::Sparse, _) => false,
            };
            let mut memory = MemoryEstimate::new();
            memory.add(
                "synthesis: value arrays (twice with the upper bound), W, the output array \
                 unless in place, argmax, policy, letter cache",
                synth::memory_estimate_for(
                    grid.n_cells(),
                    inputs.len(),
                    n_active,
                    upper_bound,
                    in_place,
                    config.precision,
                    // The exact operator writes a byte argmax itself up to 256 inputs.
                    matches!((&route, config.kernel), (Route::Tensor(_), GriddingMode::Exact))
                        && inputs.len() <= 256,
                ),
            );
            memory.extend_from("operator: ", &operator_estimate);
            memory
                .check(&format!("the synthesis of '{}'", system.name), config.limit)
                .map_err(BuildError::Memory)?;
            memory
        }
        None => operator_estimate,
    };
    let (operator, route_name): (Operator, &'static str) = match route {
        Route::Tensor(model) => match config.kernel {
            GriddingMode::Exact if f32 => (
                Operator::F32(Box::new(
                    ExactOperator::<f32>::new_in(*model, &op_config).map_err(memory_or_operator)?,
                )),
                "tensor",
            ),
            GriddingMode::Exact => (
                Operator::F64(Box::new(
                    ExactOperator::new(*model, &op_config).map_err(memory_or_operator)?,
                )),
                "tensor",
            ),
            GriddingMode::Compatible { tolerance } if f32 => (
                Operator::F32(Box::new(
                    CompatibleOperator::<f32>::new_in(*model, tolerance, &op_config)
                        .map_err(memory_or_operator)?,
                )),
                "tensor",
            ),
            GriddingMode::Compatible { tolerance } => (
                Operator::F64(Box::new(
                    CompatibleOperator::new(*model, tolerance, &op_config)
                        .map_err(memory_or_operator)?,
                )),
                "tensor",
            ),
        },
        Route::Sparse => {
            let (a, b, offset) = (&system.a, &system.b, &system.offset);
            let points = inputs.points().to_vec();
            let n = grid.dim();
            let grid_ref = &grid;
            let mdp = build_sparse_from_fn(
                &grid,
                inputs.len(),
                std_devs,
                config.kernel,
                config.truncation,
                config.limit,
                |multi, input, out| {
                    let centre: Vec<f64> =
                        (0..n).map(|axis| grid_ref.axis_centre(axis, multi[axis])).collect();
                    let u = &points[input];
                    for i in 0..n {
                        let mut v = offset[i];
                        for j in 0..n {
                            v += a[(i, j)] * centre[j];
                        }
                        for (k, uk) in u.iter().enumerate() {
                            v += b[(i, k)] * uk;
                        }
                        out[i] = v;
                    }
                },
            )
            .map_err(memory_or_operator)?;
            (Operator::F64(Box::new(mdp)), "sparse")
        }
    };
    let labels = labelling(system, &grid, &config.labels).map_err(BuildError::Labels)?;
    Ok(Abstraction {
        grid,
        inputs,
        operator,
        route: route_name,
        labels,
        grid_std_devs: std_devs.clone(),
        memory,
    })
}

/// Number of active DFA states (value arrays of a synthesis).
pub fn n_active(dfa: &Dfa) -> usize {
    dfa.sweep_order().iter().map(|s| s.states.len()).sum()
}

/// Step 3: robust value iteration of `dfa` on `operator` with `labels` and δ (continued from
/// `resume` when given; progress and checkpoints through `observer`).
///
/// # Errors
/// When the inputs do not fit together or a resume state does not fit the run.
pub fn synthesize(
    operator: &Operator,
    labels: &dyn Labelling,
    dfa: &Dfa,
    delta: &dyn CellDelta,
    config: &SynthConfig,
    observer: &mut dyn Observer,
    resume: Option<SynthState>,
) -> Result<Synthesis, SynthError> {
    match operator {
        Operator::F64(op) => {
            synthesize_from(op.as_ref(), labels, dfa, delta, config, observer, resume)
        }
        Operator::F32(_) if resume.is_some() => Err(SynthError::BadResume {
            reason: "checkpoints are f64; an f32 value iteration cannot resume from one".into(),
        }),
        Operator::F32(op) => {
            synthesize_in::<f32, _, _>(op.as_ref(), labels, dfa, delta, config, observer)
        }
    }
}

/// The relation's ball in the grid's state space: the ellipsoid `zᵀ D z ≤ ε²` of a computed
/// relation's `D`, else the Euclidean ball of radius ε.
pub fn relation_ball(grid: &Grid, epsilon: f64, d: Option<&DMatrix<f64>>) -> EpsBall {
    abstraction::relation_ball(grid.dim(), epsilon, d)
}

/// What [`initial_value_at`] needs of a synthesis.
#[derive(Clone, Copy)]
pub struct ValueLookup<'a> {
    /// The automaton.
    pub dfa: &'a Dfa,
    /// The labels (for the worst first letter).
    pub labels: &'a dyn Labelling,
    /// The value field (lower or upper bound).
    pub values: &'a ValueField,
    /// The policy.
    pub policy: &'a Policy,
    /// The grid.
    pub grid: &'a Grid,
    /// The relation's ball.
    pub ball: &'a EpsBall,
    /// How the first DFA step reads the initial state.
    pub first_letter: FirstLetter,
}

/// Step 4: the value at the concrete initial point `x0` under `choice`; `letter` is the
/// letter of the concrete state `x0` (read when `first_letter` is
/// [`FirstLetter::Concrete`]). `None` when no cell is related to `x0` and the first letter
/// does not decide.
pub fn initial_value_at(
    lookup: &ValueLookup<'_>,
    choice: CellChoice,
    x0: &[f64],
    letter: Letter,
) -> Option<InitialValue> {
    let l = lookup;
    match l.first_letter {
        FirstLetter::Concrete => {
            initial_value(l.dfa, l.values, l.policy, l.grid, l.ball, choice, x0, letter)
        }
        FirstLetter::WorstOverEps => initial_value_unknown_letter(
            l.dfa, l.labels, l.values, l.policy, l.grid, l.ball, choice, x0,
        ),
    }
}

/// The values at one initial state under both initial-cell rules.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct InitialValues {
    /// The containing cell (when related).
    pub containing: Option<InitialValue>,
    /// The value-maximising related cell.
    pub best_in_eps: Option<InitialValue>,
}

impl InitialValues {
    /// The value under `choice`.
    pub fn under(&self, choice: CellChoice) -> Option<InitialValue> {
        match choice {
            CellChoice::Containing => self.containing,
            CellChoice::BestInEps => self.best_in_eps,
        }
    }
}

/// Step 4 for both rules ([`initial_value_at`]).
pub fn initial_values(lookup: &ValueLookup<'_>, x0: &[f64], letter: Letter) -> InitialValues {
    InitialValues {
        containing: initial_value_at(lookup, CellChoice::Containing, x0, letter),
        best_in_eps: initial_value_at(lookup, CellChoice::BestInEps, x0, letter),
    }
}

/// Step 5: the coupling rule of the gridding relation (docs/soundness.md): `Ā` of the verified
/// relation (`GriddingProblem::closed_loop`), the nominal mean `A x̂ + B û + c` and, for the
/// compatible kernels (`snapped`), the snap of the mean to the grid's lattice.
pub fn coupling_rule(
    system: &LinearSystem,
    a_bar: &DMatrix<f64>,
    snapped: bool,
    grid: &Grid,
) -> CouplingRule {
    let n = grid.dim();
    let (a, b, c) = (system.a.clone(), system.b.clone(), system.offset.clone());
    let mean: Arc<synth::MeanMap> = Arc::new(move |x: &[f64], u: &[f64], out: &mut [f64]| {
        for i in 0..n {
            let mut v = c[i];
            for j in 0..n {
                v += a[(i, j)] * x[j];
            }
            for (k, uk) in u.iter().enumerate() {
                v += b[(i, k)] * uk;
            }
            out[i] = v;
        }
    });
    let rows: Vec<f64> = (0..n).flat_map(|i| (0..n).map(move |j| a_bar[(i, j)])).collect();
    let rule = CouplingRule::new(n, rows, mean);
    if snapped {
        rule.with_snapped_mean(grid.domain().lower().to_vec(), grid.widths().to_vec())
    } else {
        rule
    }
}

/// `Ā` of a relation: the closed-loop error matrix of the coupling.
pub fn closed_loop(
    system: &LinearSystem,
    grid: &Grid,
    kernel: GriddingMode,
    relation: &GriddingRelation,
) -> DMatrix<f64> {
    gridding_problem(system, grid, kernel, relation.epsilon)
        .closed_loop(&relation.g, relation.k.as_ref())
}

/// The input applied when the controller has no decision: the gridded input closest to
/// `centre` (first on ties).
pub fn fallback_input(inputs: &[Vec<f64>], centre: &[f64]) -> InputId {
    let dist = |u: &[f64]| u.iter().zip(centre).map(|(a, b)| (a - b) * (a - b)).sum::<f64>();
    let best = (0..inputs.len())
        .min_by(|&i, &j| dist(&inputs[i]).total_cmp(&dist(&inputs[j])).then(i.cmp(&j)))
        .unwrap_or(0);
    InputId::new(best)
}

/// What the refined controller is made of.
pub struct ControllerParts {
    /// The automaton.
    pub dfa: Arc<Dfa>,
    /// The policy.
    pub policy: Arc<Policy>,
    /// The values (for the best-in-ε cell).
    pub values: Arc<ValueField>,
    /// The grid.
    pub grid: Arc<Grid>,
    /// The relation's ball.
    pub ball: EpsBall,
    /// The first cell's rule.
    pub choice: CellChoice,
    /// Concrete state → the point of the abstracted model.
    pub map: Arc<AbstractMap>,
    /// The letter of a concrete output.
    pub labelling: Arc<OutputLabelling>,
    /// The concrete input of each abstract input.
    pub inputs: Vec<Vec<f64>>,
    /// The input without a decision ([`fallback_input`]).
    pub fallback: InputId,
}

/// Step 5: the refined controller: the first cell under `choice` in the relation's ball, later
/// cells following `coupling` (the proved rule) or, without it, chosen again at every step
/// (NOT a guarantee); the DFA follows the concrete outputs.
pub fn refined_controller(
    parts: ControllerParts,
    coupling: Option<CouplingRule>,
) -> RefinedController {
    let p = parts;
    let controller = RefinedController::new(
        p.dfa,
        p.policy,
        p.values,
        p.grid,
        p.ball,
        p.choice,
        p.map,
        p.labelling,
        p.inputs,
        p.fallback,
    );
    match coupling {
        Some(rule) => controller.with_refinement(Refinement::Coupled(rule)),
        None => controller,
    }
}

/// Step 5: closed-loop runs of `system` from `x0` under `controller`, monitored by `dfa` on
/// the outputs' letters, stopped at the exits of `validity`.
///
/// # Errors
/// When the inputs do not fit the system.
pub fn monte_carlo<C: Controller>(
    system: &Gmdp,
    x0: &[f64],
    controller: &C,
    dfa: Arc<Dfa>,
    labelling: Arc<OutputLabelling>,
    validity: Option<&ValidityRegion>,
    config: &McConfig,
) -> Result<McSummary, gmdp_core::CoreError> {
    let monitor = DfaMonitor::new(dfa, labelling);
    run_monte_carlo(system, x0, controller, &monitor, validity, config)
}

/// Lifts the parts of δ to the cells of `grid` as a [`GridCellDelta`]:
/// `δ(x̂, û) = δ₃ + δ₁(û) + max_{û′} sup { δ₂(x, û′) : x ∈ B(x̂) }` over the gridded inputs `û′`.
///
/// δ₂ is a field over the continuous proxy state and is evaluated where the chain of relations
/// evaluates it: at the nominal proxy state `x` related to the cell centre `x̂` by the gridding
/// relation, `‖x − x̂‖_D ≤ ε₃`. The box `B(x̂)` is the bounding box of that ellipsoid,
/// `x̂_i ± ε₃ √((D⁻¹)_ii)`, enlarged to contain the cell itself; only the axes `delta2_axes`
/// on which δ₂ depends are tabulated (the others are taken over the whole domain), and the
/// supremum is [`gmdp_core::DeltaField::sup_over_box`], a sound upper bound.
///
/// # Errors
/// If `d` is not positive definite or a part lies outside [0, 1].
#[allow(clippy::too_many_arguments)]
pub fn lift_delta(
    grid: &Grid,
    d: &nalgebra::DMatrix<f64>,
    eps3: f64,
    delta3: f64,
    delta1: &[f64],
    delta2: &dyn gmdp_core::DeltaField,
    delta2_axes: &[usize],
    inputs: &[Vec<f64>],
) -> Result<GridCellDelta, PipelineError> {
    let d_inv = d.clone().try_inverse().ok_or_else(|| {
        PipelineError::Failed("the gridding relation's D is not invertible".into())
    })?;
    let dim = grid.dim();
    let mut reach = Vec::with_capacity(dim);
    for i in 0..dim {
        let v = d_inv[(i, i)];
        if !(v > 0.0) {
            return Err(PipelineError::Failed(format!(
                "the gridding relation's D is not positive definite (D⁻¹[{i}][{i}] = {v})"
            )));
        }
        reach.push((eps3 * v.sqrt()).next_up().max(0.5 * grid.widths()[i]));
    }
    let domain = grid.domain();
    let counts: Vec<usize> = delta2_axes.iter().map(|&a| grid.counts()[a]).collect();
    let n_table: usize = counts.iter().product();
    let mut table = Vec::with_capacity(n_table);
    let mut multi = vec![0usize; delta2_axes.len()];
    for _ in 0..n_table {
        let mut lower = domain.lower().to_vec();
        let mut upper = domain.upper().to_vec();
        for (t, &a) in delta2_axes.iter().enumerate() {
            let c = grid.axis_centre(a, multi[t]);
            lower[a] = c - reach[a];
            upper[a] = c + reach[a];
        }
        let region =
            AxisBox::new(lower, upper).map_err(|e| PipelineError::core("δ₂ lifting box", e))?;
        let sup = inputs.iter().map(|u| delta2.sup_over_box(&region, u)).fold(0.0, f64::max);
        table.push(sup.min(1.0));
        // Next multi-index, last table axis fastest.
        for t in (0..multi.len()).rev() {
            multi[t] += 1;
            if multi[t] < counts[t] {
                break;
            }
            multi[t] = 0;
        }
    }
    // δ₂ that reads no state axis is one number (the supremum over the domain): it joins the
    // constant part, rounded up.
    let (constant, table) = if delta2_axes.is_empty() {
        (relations::bounds::add_up(delta3, table[0]).min(1.0), Vec::new())
    } else {
        (delta3, table)
    };
    GridCellDelta::new(grid, constant, delta1.to_vec(), delta2_axes.to_vec(), table)
        .map_err(|e| PipelineError::abstraction("δ lifted to the cells", e))
}
