//! The generic pipeline of a linear model file, from the validated [`ModelFile`] to a refined
//! controller and a Monte Carlo of the continuous model under it.
//!
//! Steps, each a function so that callers (the `surrogate` subcommands, tests) can stop
//! after any of them:
//!
//! 1. [`Settings::resolve`]: the file's settings with command-line [`Overrides`] applied
//!    (grid, gridding mode, ε, δ source, stopping rule, initial-cell rule). The reference
//!    toolbox's recorded-run quirk `abstraction.quirk_grid_std_devs` applies in the
//!    compatible mode only, and every time it applies the settings say so
//!    ([`Settings::notes`], [`Settings::guarantee`]).
//! 2. [`build_abstraction`]: the grid, the gridded inputs, the Bellman operator (the
//!    matrix-free tensor operators of `abstraction` when `A` has their per-axis structure —
//!    exact cell integrals, or the compatible snapped-mean kernels truncated at
//!    `abstraction.truncation` —, else the explicit sparse abstraction with entries below
//!    `abstraction.truncation` dropped), and the ε-labels of the regions. The memory estimate
//!    of the operator and of the synthesis is checked against the limit **before** anything
//!    of the size of the grid is allocated.
//! 3. [`automaton`]: the DFA of the scLTL formula (formula progression) or of the
//!    hand-written DFA, in product with the invariant "inside the state space"
//!    ([`DOMAIN_PROPOSITION`], [`synth::Dfa::with_invariant`]): leaving the state space is a
//!    violation, as the Monte Carlo counts it.
//! 4. [`delta`]: δ of the gridding relation `R = {‖x − x̂‖_D ≤ ε}` between the nominal
//!    model and its grid abstraction (docs/toolbox-semantics.md; an `(ε, δ)`-sub-simulation
//!    relation, Definition 5 of the paper), from the coupling-compensator LMI and
//!    re-verified; or none, or a constant. Its ellipsoid gives the labels' reach per axis.
//! 5. [`synthesize_run`]: robust value iteration on the DFA product (converged or a fixed
//!    sweep count), optionally continued from a checkpoint.
//! 6. [`initial_values`]: the lower bound at each initial state under the containing-cell
//!    and the best-cell-within-ε conventions (the relation's ellipsoid when δ was computed),
//!    with the DFA reading the initial state's own letter.
//! 7. [`refined_controller`] and [`monte_carlo`]: the concrete controller (first cell in the
//!    relation's ball, then the relation's coupling) and closed-loop runs of the continuous
//!    model `x⁺ = A(θ) x + B u + c + w` (with its possibly truncated noise), monitored by the
//!    DFA on `y = C x`. Leaving the state space counts as a failure, as the domain
//!    proposition does in the abstraction.
//!
//! Soundness (docs/soundness.md): the abstraction is of the nominal model `A(θ̂)`; δ covers
//! the gridding relation only. The bound is reported as a guarantee (`guarantee: true`) only
//! with a computed δ, no quirk, no uncertain parameters and the sound conventions
//! ([`crate::soundness::Conventions`]); every other run says NOT A GUARANTEE and why.

use std::sync::Arc;
use std::time::Instant;

use abstraction::grid::{Grid, InputGrid};
use abstraction::kernel::GriddingMode as Kernel;
use abstraction::labels::{EpsLabelling, LabelFaces as AbsFaces, LabelNorm as AbsNorm, LabelSpec};
use abstraction::memory::{MemoryEstimate, MemoryLimit};
use abstraction::model::FactoredModel;
use abstraction::relation::{GriddingProblem, GriddingRelation, LmiSettings, gridding_relation};
use abstraction::sparse::{build_sparse_from_fn, sparse_memory_estimate};
use abstraction::tensor::{CompatibleOperator, ExactOperator, OperatorConfig};
use abstraction::{AbstractionError, error::Result as AbsResult};
use anyhow::Context;
use gmdp_core::{
    AxisBox, BellmanOperator, CellDelta, ConstCellDelta, ExitAction, Gmdp, InputId, Letter,
    McConfig, McSummary, Noise, OutputMap, Par, ParamChoice, ValidityAxis, ValidityRegion,
    run_monte_carlo,
};
use nalgebra::DMatrix;
use synth::{
    CellChoice, Dfa, DfaMonitor, EpsBall, InitialValue, Observer, OutputLabelling, Policy,
    RefinedController, Stopping, SynthConfig, SynthState, Synthesis, ValueField, initial_value,
    synthesize_from,
};

use super::{DeltaSource, GriddingMode, InitialCell, LabelFaces, LabelNorm, ModelFile, SpecSource};
use crate::cli::bad_input;
use crate::soundness::{Conventions, FirstLetter, ReachSource, RefinementKind};

/// The name of the domain proposition of model files: "the state lies in the state space"
/// (not a valid region name, so it never clashes with one).
pub const DOMAIN_PROPOSITION: &str = "@domain";

/// Command-line overrides of a model file's settings (`None`: the file's value).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Overrides {
    /// `--cells`.
    pub cells: Option<Vec<usize>>,
    /// `--gridding`.
    pub gridding: Option<GriddingMode>,
    /// `--eps`.
    pub epsilon: Option<f64>,
    /// `--delta`.
    pub delta: Option<DeltaSource>,
    /// `--sweeps` (a fixed sweep count).
    pub sweeps: Option<usize>,
    /// `--threshold`.
    pub threshold: Option<f64>,
    /// `--max-sweeps`.
    pub max_sweeps: Option<usize>,
    /// `--initial`.
    pub initial_cell: Option<InitialCell>,
    /// `--ignore-quirks`: drop `abstraction.quirk_grid_std_devs`.
    pub ignore_quirks: bool,
    /// `--upper-bound`.
    pub upper_bound: bool,
    /// `--refinement`.
    pub refinement: Option<RefinementKind>,
    /// `--label-reach`.
    pub label_reach: Option<ReachSource>,
    /// `--first-letter`.
    pub first_letter: Option<FirstLetter>,
}

/// The settings of one run: the file's, with the overrides applied.
#[derive(Clone, Debug, PartialEq)]
pub struct Settings {
    /// Cells per state axis.
    pub cells: Vec<usize>,
    /// Gridding mode.
    pub gridding: GriddingMode,
    /// Kernel truncation (compatible kernels; sparse rows).
    pub truncation: f64,
    /// Label faces.
    pub labels: LabelFaces,
    /// Label norm.
    pub label_norm: LabelNorm,
    /// ε.
    pub epsilon: f64,
    /// δ source.
    pub delta: DeltaSource,
    /// The stopping rule of the value iteration.
    pub stopping: Stopping,
    /// Which initial-cell convention `p_robust` follows.
    pub initial_cell: InitialCell,
    /// Also compute an upper bound.
    pub upper_bound: bool,
    /// The grid standard deviations of the quirk, when it applies.
    pub quirk_grid_std_devs: Option<Vec<f64>>,
    /// Remarks for the report (quirks applied or dropped, uncertain parameters).
    pub notes: Vec<String>,
    /// The model has uncertain parameters θ (the abstraction is of `A(θ̂)` only).
    pub uncertain_params: bool,
    /// The soundness conventions (labels, reach, first letter, refinement).
    pub conventions: Conventions,
}

impl Settings {
    /// The file's settings with `overrides` applied; the errors name the flag.
    pub fn resolve(file: &ModelFile, overrides: &Overrides) -> anyhow::Result<Settings> {
        let n = file.model.a.nrows();
        let cells = match &overrides.cells {
            Some(c) if c.len() != n => {
                return Err(bad_input(format!(
                    "--cells: {} has {} count(s), the model '{}' has {n} state axes",
                    c.iter().map(|v| v.to_string()).collect::<Vec<_>>().join(","),
                    c.len(),
                    file.name
                )));
            }
            Some(c) => c.clone(),
            None => file.abstraction.cells.clone(),
        };
        let gridding = overrides.gridding.unwrap_or(file.abstraction.gridding);
        let epsilon = overrides.epsilon.unwrap_or(file.relation.epsilon);
        let delta = overrides.delta.unwrap_or(file.relation.delta);
        // --sweeps wins; an explicit --threshold or --max-sweeps wins over the file's fixed
        // sweep count.
        let converge = Stopping::Converge {
            threshold: overrides.threshold.unwrap_or(file.synthesis.threshold),
            max_sweeps: overrides.max_sweeps.unwrap_or(file.synthesis.max_sweeps),
        };
        let stopping = match (overrides.sweeps, file.synthesis.fixed_sweeps) {
            (Some(count), _) => Stopping::Sweeps(count),
            _ if overrides.threshold.is_some() || overrides.max_sweeps.is_some() => converge,
            (None, Some(count)) => Stopping::Sweeps(count),
            (None, None) => converge,
        };
        let mut notes = Vec::new();
        let quirk_grid_std_devs = match (&file.abstraction.quirk_grid_std_devs, gridding) {
            (None, _) => None,
            (Some(q), _) if overrides.ignore_quirks => {
                notes.push(format!(
                    "abstraction.quirk_grid_std_devs = {q:?} dropped (--ignore-quirks): the grid uses the model's noise"
                ));
                None
            }
            (Some(q), GriddingMode::Exact) => {
                notes.push(format!(
                    "abstraction.quirk_grid_std_devs = {q:?} ignored: the quirk exists in the compatible mode only"
                ));
                None
            }
            (Some(q), GriddingMode::Compatible) => {
                notes.push(format!(
                    "QUIRK: the grid is spread with standard deviations {q:?} (abstraction.quirk_grid_std_devs), \
                     not with the model's noise: the reference toolbox's recorded run; the bound is NOT a guarantee \
                     for the model (pass --ignore-quirks for the sound abstraction)"
                ));
                Some(q.clone())
            }
        };
        let uncertain_params = file.model.params.is_some();
        if uncertain_params {
            notes.push(
                "the model has uncertain parameters: the abstraction and δ are those of the nominal A(θ̂);                  no guarantee for other θ ∈ Θ (the ambiguity's δ₂ exists for the intersection template)"
                    .to_string(),
            );
        }
        let conventions = Conventions {
            faces: match file.abstraction.labels {
                LabelFaces::AllFaces => AbsFaces::All,
                LabelFaces::Interior => AbsFaces::Interior,
            },
            reach: overrides.label_reach.unwrap_or(ReachSource::Relation),
            first_letter: overrides.first_letter.unwrap_or(FirstLetter::Concrete),
            refinement: overrides.refinement.unwrap_or(RefinementKind::Coupled),
        };
        Ok(Settings {
            uncertain_params,
            conventions,
            cells,
            gridding,
            truncation: file.abstraction.truncation,
            labels: file.abstraction.labels,
            label_norm: file.abstraction.label_norm,
            epsilon,
            delta,
            stopping,
            initial_cell: overrides.initial_cell.unwrap_or(file.synthesis.initial_cell),
            upper_bound: overrides.upper_bound,
            quirk_grid_std_devs,
            notes,
        })
    }

    /// The kernel of the abstraction crate.
    pub fn kernel(&self) -> Kernel {
        match self.gridding {
            GriddingMode::Exact => Kernel::Exact,
            GriddingMode::Compatible => Kernel::Compatible { tolerance: self.truncation },
        }
    }

    /// Whether the computed value transfers to the model: a computed δ, no quirk, no
    /// uncertain parameters and the sound conventions (docs/soundness.md).
    pub fn guarantee(&self) -> bool {
        self.voids().is_empty()
    }

    /// Why the value does not transfer to the model (empty: it does).
    pub fn voids(&self) -> Vec<String> {
        let mut v = Vec::new();
        if self.delta != DeltaSource::Computed {
            v.push(format!(
                "δ = {}: not the gridding relation's δ, nothing transfers to the model",
                delta_source_name(self.delta)
            ));
        }
        if let Some(q) = &self.quirk_grid_std_devs {
            v.push(format!("the reproduction quirk abstraction.quirk_grid_std_devs = {q:?} is on"));
        }
        if self.uncertain_params {
            v.push(
                "uncertain parameters: the abstraction and δ are those of the nominal A(θ̂)".into(),
            );
        }
        v.extend(self.conventions.voids());
        v
    }

    /// The synthesis configuration.
    pub fn synth_config(&self) -> SynthConfig {
        SynthConfig { stopping: self.stopping, upper_bound: self.upper_bound, par: Par::Rayon }
    }

    /// A stable text of everything that influences the value iteration (for checkpoints).
    pub fn fingerprint(&self) -> String {
        format!(
            "cells={:?};gridding={:?};truncation={:e};labels={:?};label_norm={:?};reach={:?};eps={:e};delta={:?};stopping={:?};upper={};quirk={:?}",
            self.cells,
            self.gridding,
            self.truncation,
            self.labels,
            self.label_norm,
            self.conventions.reach,
            self.epsilon,
            self.delta,
            self.stopping,
            self.upper_bound,
            self.quirk_grid_std_devs
        )
    }
}

/// Name of a gridding mode (`exact`, `compatible`).
pub fn gridding_name(mode: GriddingMode) -> &'static str {
    match mode {
        GriddingMode::Exact => "exact",
        GriddingMode::Compatible => "compatible",
    }
}

/// Parses a gridding mode name.
pub fn parse_gridding(text: &str) -> Result<GriddingMode, String> {
    match text {
        "exact" => Ok(GriddingMode::Exact),
        "compatible" => Ok(GriddingMode::Compatible),
        other => Err(format!("unknown gridding '{other}' (expected exact or compatible)")),
    }
}

/// Name of an initial-cell rule.
pub fn initial_cell_name(rule: InitialCell) -> &'static str {
    match rule {
        InitialCell::Containing => "containing",
        InitialCell::BestInEps => "best-in-eps",
    }
}

/// The refinement's cell choice of an initial-cell rule.
pub fn cell_choice(rule: InitialCell) -> CellChoice {
    match rule {
        InitialCell::Containing => CellChoice::Containing,
        InitialCell::BestInEps => CellChoice::BestInEps,
    }
}

/// The initial-cell rule of a refinement cell choice.
pub fn initial_cell_of(choice: CellChoice) -> InitialCell {
    match choice {
        CellChoice::Containing => InitialCell::Containing,
        CellChoice::BestInEps => InitialCell::BestInEps,
    }
}

/// Text of a δ source (`computed`, `none`, `const:X`).
pub fn delta_source_name(d: DeltaSource) -> String {
    match d {
        DeltaSource::Computed => "computed".into(),
        DeltaSource::None => "none".into(),
        DeltaSource::Const(x) => format!("const:{x}"),
    }
}

fn file_error(file: &ModelFile, field: &str, message: impl Into<String>) -> anyhow::Error {
    bad_input(file.error(field, message).to_string())
}

/// The state axes that form the output: `C` must select axes (one 1 per row, distinct
/// columns), since the ε-labels are computed per output axis.
pub fn output_axes(file: &ModelFile) -> anyhow::Result<Vec<usize>> {
    let c = &file.model.c;
    let mut axes = Vec::with_capacity(c.nrows());
    for i in 0..c.nrows() {
        let nz: Vec<usize> = (0..c.ncols()).filter(|&j| c[(i, j)] != 0.0).collect();
        match nz.as_slice() {
            [j] if c[(i, *j)] == 1.0 && !axes.contains(j) => axes.push(*j),
            _ => {
                return Err(file_error(
                    file,
                    "model.C",
                    format!(
                        "row {i} is not a selection of one state axis: the grid's ε-labels need y to be a subset of the state coordinates"
                    ),
                ));
            }
        }
    }
    Ok(axes)
}

/// The standard deviations the grid kernels spread with: the quirk's, or the model's
/// (the noise must be untruncated and diagonal for the gridded kernels).
pub fn grid_std_devs(file: &ModelFile, settings: &Settings) -> anyhow::Result<Vec<f64>> {
    if let Some(q) = &settings.quirk_grid_std_devs {
        return Ok(q.clone());
    }
    match &file.model.noise {
        Noise::Gaussian(cov) => {
            if !cov.is_diagonal() {
                return Err(file_error(
                    file,
                    "model.noise.cov",
                    "the grid abstraction needs independent noise per axis (a diagonal covariance)",
                ));
            }
            Ok(cov.std_devs())
        }
        _ => Err(file_error(
            file,
            "model.noise.support",
            "the grid abstraction needs untruncated Gaussian noise (truncated noise is simulated, not abstracted)",
        )),
    }
}

/// The grid over the state space and the gridded inputs.
pub fn grid_and_inputs(file: &ModelFile, settings: &Settings) -> anyhow::Result<(Grid, InputGrid)> {
    let grid = Grid::new(file.model.state_space.clone(), settings.cells.clone())
        .map_err(|e| file_error(file, "abstraction.cells", e.to_string()))?;
    let inputs = InputGrid::from_points(file.model.b.ncols(), file.input_points())
        .map_err(|e| file_error(file, "abstraction.inputs_per_axis", e.to_string()))?;
    Ok((grid, inputs))
}

/// The finite abstraction of the nominal model.
pub struct Abstraction {
    /// The grid over the state space.
    pub grid: Grid,
    /// The gridded inputs.
    pub inputs: InputGrid,
    /// The Bellman operator.
    pub operator: Box<dyn BellmanOperator>,
    /// `tensor` (matrix-free, per-axis structure) or `sparse` (explicit rows).
    pub route: &'static str,
    /// The ε-labels of the regions.
    pub labels: EpsLabelling,
    /// The standard deviations the kernels spread with.
    pub grid_std_devs: Vec<f64>,
    /// The memory estimate that was checked (operator and synthesis).
    pub memory: MemoryEstimate,
}

enum Route {
    Tensor(Box<FactoredModel>),
    Sparse,
}

fn memory_error(
    file: &ModelFile,
    settings: &Settings,
    e: AbstractionError,
    limit: MemoryLimit,
) -> anyhow::Error {
    match e {
        AbstractionError::MemoryLimit { .. } => {
            let what = format!(
                "{e} (refused before allocating; use fewer cells or raise --memory-limit-gib, now {:.4} GiB)",
                limit.bytes as f64 / (1u64 << 30) as f64
            );
            if settings.cells == file.abstraction.cells {
                file_error(file, "abstraction.cells", format!("{:?}: {what}", settings.cells))
            } else {
                let cells: Vec<String> = settings.cells.iter().map(|c| c.to_string()).collect();
                bad_input(format!("--cells {}: {what}", cells.join(",")))
            }
        }
        other => file_error(file, "abstraction", other.to_string()),
    }
}

/// Builds the abstraction (see the module docs); `n_active` is the number of active DFA
/// states (value arrays of the synthesis, for the memory estimate); `reach` the labels'
/// reach per axis ([`label_reach`]).
pub fn build_abstraction(
    file: &ModelFile,
    settings: &Settings,
    n_active: usize,
    limit: MemoryLimit,
    reach: Option<Vec<f64>>,
) -> anyhow::Result<Abstraction> {
    let axes = output_axes(file)?;
    let std_devs = grid_std_devs(file, settings)?;
    let (grid, inputs) = grid_and_inputs(file, settings)?;
    let kernel = settings.kernel();
    let a = file.model.nominal_a();
    let config = OperatorConfig::with_limit(limit);
    let route = match FactoredModel::from_linear(
        grid.clone(),
        inputs.clone(),
        &a,
        &file.model.b,
        Some(&file.model.offset),
        &std_devs,
    ) {
        Ok(model) => Route::Tensor(Box::new(model)),
        Err(AbstractionError::Structure { .. }) => Route::Sparse,
        Err(e) => return Err(file_error(file, "model", e.to_string())),
    };
    let operator_estimate: AbsResult<MemoryEstimate> = match (&route, kernel) {
        (Route::Tensor(m), Kernel::Exact) => ExactOperator::memory_estimate(m, &config),
        (Route::Tensor(m), Kernel::Compatible { .. }) => Ok(CompatibleOperator::memory_estimate(m)),
        (Route::Sparse, k) => {
            Ok(sparse_memory_estimate(&grid, inputs.len(), &std_devs, k, settings.truncation))
        }
    };
    let operator_estimate =
        operator_estimate.map_err(|e| file_error(file, "model", e.to_string()))?;
    // In place (no output array) on the exact operator always, on the compatible one with
    // the separable gather; the sparse operator backs up into a second array.
    let in_place = match (&route, kernel) {
        (Route::Tensor(_), Kernel::Exact) => true,
        (Route::Tensor(m), Kernel::Compatible { .. }) => CompatibleOperator::in_place_for(m),
        (Route::Sparse, _) => false,
    };
    let mut memory = MemoryEstimate::new();
    memory.add(
        "synthesis: value arrays (twice with the upper bound), W, the output array unless in \
         place, argmax, policy, letter cache",
        synth::memory_estimate_with(
            grid.n_cells(),
            inputs.len(),
            n_active,
            settings.upper_bound,
            in_place,
        ),
    );
    memory.extend_from("operator: ", &operator_estimate);
    memory
        .check(&format!("the synthesis of '{}'", file.name), limit)
        .map_err(|e| memory_error(file, settings, e, limit))?;
    let (operator, route_name): (Box<dyn BellmanOperator>, &'static str) = match route {
        Route::Tensor(model) => match kernel {
            Kernel::Exact => (
                Box::new(
                    ExactOperator::new(*model, &config)
                        .map_err(|e| memory_error(file, settings, e, limit))?,
                ),
                "tensor",
            ),
            Kernel::Compatible { tolerance } => (
                Box::new(
                    CompatibleOperator::new(*model, tolerance, &config)
                        .map_err(|e| memory_error(file, settings, e, limit))?,
                ),
                "tensor",
            ),
        },
        Route::Sparse => {
            let b = file.model.b.clone();
            let offset = file.model.offset.clone();
            let points = inputs.points().to_vec();
            let n = grid.dim();
            let grid_ref = &grid;
            let mdp = build_sparse_from_fn(
                &grid,
                inputs.len(),
                &std_devs,
                kernel,
                settings.truncation,
                limit,
                |multi, input, out| {
                    // A stack buffer for the centre (the closure is `Fn`).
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
            .map_err(|e| memory_error(file, settings, e, limit))?;
            (Box::new(mdp), "sparse")
        }
    };
    let labels = labelling(file, settings, &grid, &axes, reach)?;
    Ok(Abstraction {
        grid,
        inputs,
        operator,
        route: route_name,
        labels,
        grid_std_devs: std_devs,
        memory,
    })
}

/// The ε-labels of the regions and of the domain ([`DOMAIN_PROPOSITION`], appended last) on
/// `grid` (output axes `axes`), grown and shrunk by `reach` per axis (`None`: ε).
pub fn labelling(
    file: &ModelFile,
    settings: &Settings,
    grid: &Grid,
    axes: &[usize],
    reach: Option<Vec<f64>>,
) -> anyhow::Result<EpsLabelling> {
    let norm = match settings.label_norm {
        LabelNorm::Inf => AbsNorm::Inf,
        LabelNorm::Two => AbsNorm::Euclidean,
    };
    let mut spec = LabelSpec::new(
        axes.to_vec(),
        file.regions.clone(),
        settings.epsilon,
        norm,
        settings.conventions.faces,
    )
    .with_domain(DOMAIN_PROPOSITION);
    spec.reach = reach;
    EpsLabelling::from_spec(grid, spec).map_err(|e| file_error(file, "regions", e.to_string()))
}

/// The labels' reach per state axis: the relation's `ε √((D⁻¹)_ii)` when δ was computed
/// and the settings ask for it, else `None` (ε on every axis).
pub fn label_reach(settings: &Settings, delta: &DeltaOutcome) -> Option<Vec<f64>> {
    match (settings.conventions.reach, &delta.relation) {
        (ReachSource::Relation, Some(rel)) => rel.reach(),
        _ => None,
    }
}

/// The specification automaton over the regions (in their bit order), in product with the
/// invariant [`DOMAIN_PROPOSITION`] (its bit follows the regions').
pub fn automaton(file: &ModelFile) -> anyhow::Result<Dfa> {
    let props = file.proposition_names();
    let spec = match &file.spec {
        SpecSource::Formula(text) => Dfa::from_formula_text(text, &props)
            .map_err(|e| file_error(file, "spec.formula", format!("{e}")))?,
        SpecSource::Dfa(d) => super::guard::hand_dfa(d, &props)
            .map_err(|e| file_error(file, "spec.dfa", format!("{e:#}")))?,
    };
    spec.with_invariant(DOMAIN_PROPOSITION).map_err(|e| file_error(file, "spec", format!("{e}")))
}

/// Number of active DFA states (value arrays of a synthesis).
pub fn n_active(dfa: &Dfa) -> usize {
    dfa.sweep_order().iter().map(|s| s.states.len()).sum()
}

/// δ and, when computed, the gridding relation it comes from.
#[derive(Clone, Debug)]
pub struct DeltaOutcome {
    /// δ subtracted in every backup.
    pub delta: f64,
    /// The verified gridding relation (δ computed).
    pub relation: Option<GriddingRelation>,
}

/// The gridding-relation problem of the nominal model on `grid`: `B_w = L` with
/// `Σ = L Lᵀ` the model's noise covariance (not the quirk's), output `C`, error box `±h/2`
/// (exact) or `±h` (compatible).
pub fn gridding_problem(file: &ModelFile, settings: &Settings, grid: &Grid) -> GriddingProblem {
    GriddingProblem {
        a: file.model.nominal_a(),
        b_w: file.model.noise_cov.cholesky_lower().clone(),
        c: file.model.c.clone(),
        error_half_widths: settings.kernel().error_half_widths(grid),
        epsilon: settings.epsilon,
        feedback: None,
    }
}

/// The gridding relation on `grid` at the settings' ε (verified, or an error naming ε).
pub fn relation(
    file: &ModelFile,
    settings: &Settings,
    grid: &Grid,
) -> anyhow::Result<GriddingRelation> {
    let problem = gridding_problem(file, settings, grid);
    let rel = gridding_relation(&problem, &LmiSettings::DEFAULT).map_err(|e| {
        file_error(
            file,
            "relation.epsilon",
            format!(
                "no gridding relation at ε = {} on cells {:?} ({} mode): {e}",
                settings.epsilon,
                settings.cells,
                gridding_name(settings.gridding)
            ),
        )
    })?;
    if !rel.verification.verified {
        return Err(file_error(
            file,
            "relation.epsilon",
            format!(
                "the gridding relation at ε = {} did not verify (invariance ratio {:.6}, output margin {:.3e})",
                settings.epsilon, rel.verification.invariance_ratio, rel.verification.output_margin
            ),
        ));
    }
    Ok(rel)
}

/// δ from the settings' source.
pub fn delta(file: &ModelFile, settings: &Settings, grid: &Grid) -> anyhow::Result<DeltaOutcome> {
    Ok(match settings.delta {
        DeltaSource::None => DeltaOutcome { delta: 0.0, relation: None },
        DeltaSource::Const(d) => DeltaOutcome { delta: d, relation: None },
        DeltaSource::Computed => {
            let rel = relation(file, settings, grid)?;
            DeltaOutcome { delta: rel.delta, relation: Some(rel) }
        }
    })
}

/// The ε-ball of the relation in the state space: the ellipsoid `zᵀ D z ≤ ε²` of the
/// computed relation's `D`, else the Euclidean ball.
pub fn relation_ball(grid: &Grid, epsilon: f64, d: Option<&DMatrix<f64>>) -> EpsBall {
    match d.and_then(|d| d.clone().try_inverse().map(|inv| (d, inv))) {
        Some((d, d_inv)) => {
            let n = d.nrows();
            let half: Vec<f64> = (0..n).map(|i| epsilon * d_inv[(i, i)].max(0.0).sqrt()).collect();
            let weight: Vec<f64> = (0..n).flat_map(|i| (0..n).map(move |j| d[(i, j)])).collect();
            EpsBall::weighted(weight, half, epsilon)
        }
        None => EpsBall::euclidean(grid.dim(), epsilon),
    }
}

/// Robust synthesis on the abstraction (continued from `resume` when given).
pub fn synthesize_run(
    abs: &Abstraction,
    dfa: &Dfa,
    settings: &Settings,
    delta: f64,
    observer: &mut dyn Observer,
    resume: Option<SynthState>,
) -> anyhow::Result<Synthesis> {
    let field: Box<dyn CellDelta> = Box::new(ConstCellDelta(delta));
    let r = synthesize_from(
        abs.operator.as_ref(),
        &abs.labels,
        dfa,
        field.as_ref(),
        &settings.synth_config(),
        observer,
        resume,
    )?;
    Ok(r)
}

/// The values at one initial state.
#[derive(Clone, Debug)]
pub struct InitialResult {
    /// Its name in the file.
    pub name: String,
    /// The state.
    pub x0: Vec<f64>,
    /// Under the containing-cell convention.
    pub containing: Option<InitialValue>,
    /// Under the best-cell-within-ε convention.
    pub best_in_eps: Option<InitialValue>,
    /// The upper bound under the settings' convention (with `--upper-bound`).
    pub upper: Option<f64>,
}

impl InitialResult {
    /// The value under `rule`.
    pub fn under(&self, rule: InitialCell) -> Option<InitialValue> {
        match rule {
            InitialCell::Containing => self.containing,
            InitialCell::BestInEps => self.best_in_eps,
        }
    }
}

/// The letter of a concrete state `x` of the model: its regions (over `y = C x`) and the
/// domain bit when `x` lies in the state space.
pub fn state_letter(file: &ModelFile, x: &[f64]) -> Letter {
    let y = &file.model.c * nalgebra::DVector::from_column_slice(x);
    let mut letter = region_letter(file, y.as_slice());
    if file.model.state_space.contains(x) {
        letter |= domain_bit(file);
    }
    letter
}

/// The bit of [`DOMAIN_PROPOSITION`] (after the regions').
pub fn domain_bit(file: &ModelFile) -> Letter {
    1 << file.regions.len()
}

fn region_letter(file: &ModelFile, y: &[f64]) -> Letter {
    let mut letter: Letter = 0;
    for (bit, r) in file.regions.iter().enumerate() {
        if r.1.contains(y) {
            letter |= 1 << bit;
        }
    }
    letter
}

/// The values at the file's initial states under both conventions, with the DFA reading the
/// initial state's own letter (or, with [`FirstLetter::WorstOverEps`], the worst letter at
/// the cell).
pub fn initial_values(
    file: &ModelFile,
    settings: &Settings,
    abs: &Abstraction,
    dfa: &Dfa,
    result: &Synthesis,
    ball: &EpsBall,
) -> Vec<InitialResult> {
    file.initial_states
        .iter()
        .map(|(name, x0)| {
            let at = |values: &ValueField, rule: InitialCell| {
                initial_value_at(
                    file,
                    settings,
                    &abs.labels,
                    &abs.grid,
                    dfa,
                    values,
                    &result.policy,
                    ball,
                    rule,
                    x0,
                )
            };
            InitialResult {
                name: name.clone(),
                x0: x0.clone(),
                containing: at(&result.lower, InitialCell::Containing),
                best_in_eps: at(&result.lower, InitialCell::BestInEps),
                upper: result
                    .upper
                    .as_ref()
                    .and_then(|u| at(u, settings.initial_cell))
                    .map(|v| v.value),
            }
        })
        .collect()
}

/// The value at one concrete initial state `x0` under `rule` and the settings' first-letter
/// convention.
#[allow(clippy::too_many_arguments)]
pub fn initial_value_at(
    file: &ModelFile,
    settings: &Settings,
    labels: &EpsLabelling,
    grid: &Grid,
    dfa: &Dfa,
    values: &ValueField,
    policy: &Policy,
    ball: &EpsBall,
    rule: InitialCell,
    x0: &[f64],
) -> Option<InitialValue> {
    match settings.conventions.first_letter {
        FirstLetter::Concrete => initial_value(
            dfa,
            values,
            policy,
            grid,
            ball,
            cell_choice(rule),
            x0,
            state_letter(file, x0),
        ),
        FirstLetter::WorstOverEps => synth::initial_value_unknown_letter(
            dfa,
            labels,
            values,
            policy,
            grid,
            ball,
            cell_choice(rule),
            x0,
        ),
    }
}

/// The letter of a concrete output `y` for the controller and the monitor: its regions
/// (closed boxes, bit `i` = region `i`) and the domain bit, set: a run that leaves the state
/// space ends there as a failure ([`validity`]), so the DFA only reads outputs of states
/// inside it.
pub fn output_labelling(file: &ModelFile) -> Arc<OutputLabelling> {
    let regions: Vec<AxisBox> = file.regions.iter().map(|r| r.1.clone()).collect();
    let domain = domain_bit(file);
    Arc::new(move |y: &[f64]| {
        let mut letter: Letter = domain;
        for (bit, r) in regions.iter().enumerate() {
            if r.contains(y) {
                letter |= 1 << bit;
            }
        }
        letter
    })
}

/// The input applied when the controller has no decision: the gridded input closest to
/// the centre of U (first on ties).
pub fn fallback_input(file: &ModelFile, inputs: &[Vec<f64>]) -> InputId {
    let centre = file.model.input_space.centre();
    let dist = |u: &[f64]| u.iter().zip(&centre).map(|(a, b)| (a - b) * (a - b)).sum::<f64>();
    let best = (0..inputs.len())
        .min_by(|&i, &j| dist(&inputs[i]).total_cmp(&dist(&inputs[j])).then(i.cmp(&j)))
        .unwrap_or(0);
    InputId::new(best)
}

/// The coupling rule of the gridding relation on `grid` (docs/soundness.md): `Ā = A + B_w G`
/// of the verified relation, the nominal mean `A(θ̂) x̂ + B û + c` and, for the compatible
/// kernels, the snap of the mean to the grid's lattice.
pub fn coupling_rule(
    file: &ModelFile,
    settings: &Settings,
    grid: &Grid,
    relation: &GriddingRelation,
) -> synth::CouplingRule {
    let problem = gridding_problem(file, settings, grid);
    let a_bar = problem.closed_loop(&relation.g, relation.k.as_ref());
    coupling_rule_from(file, settings.gridding, grid, &a_bar)
}

/// [`coupling_rule`] from a recorded `Ā`.
pub fn coupling_rule_from(
    file: &ModelFile,
    gridding: GriddingMode,
    grid: &Grid,
    a_bar: &DMatrix<f64>,
) -> synth::CouplingRule {
    let c = DMatrix::from_column_slice(file.model.offset.len(), 1, file.model.offset.as_slice());
    linear_coupling_rule(
        &file.model.nominal_a(),
        &file.model.b,
        &c,
        a_bar,
        gridding == GriddingMode::Compatible,
        grid,
    )
}

/// The coupling rule of a linear abstraction with mean `A x̂ + B û + c` (`c` a column) and
/// closed-loop error matrix `a_bar`; `snapped`: the kernel spreads around the lattice cell
/// centre of the mean (compatible kernels).
pub fn linear_coupling_rule(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    c: &DMatrix<f64>,
    a_bar: &DMatrix<f64>,
    snapped: bool,
    grid: &Grid,
) -> synth::CouplingRule {
    let n = grid.dim();
    let (a, b, c) = (a.clone(), b.clone(), c.clone());
    let mean: Arc<synth::MeanMap> = Arc::new(move |x: &[f64], u: &[f64], out: &mut [f64]| {
        for i in 0..n {
            let mut v = c[(i, 0)];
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
    let rule = synth::CouplingRule::new(n, rows, mean);
    if snapped {
        rule.with_snapped_mean(grid.domain().lower().to_vec(), grid.widths().to_vec())
    } else {
        rule
    }
}

/// The refined controller: the concrete state is its own abstract point, the first cell is
/// chosen under `choice` in the ε-ball, later cells follow `coupling` (the proved rule) or,
/// without it, are chosen again at every step; the DFA follows the concrete outputs.
#[allow(clippy::too_many_arguments)]
pub fn refined_controller(
    file: &ModelFile,
    grid: Arc<Grid>,
    dfa: Arc<Dfa>,
    values: Arc<ValueField>,
    policy: Arc<Policy>,
    inputs: Vec<Vec<f64>>,
    ball: EpsBall,
    choice: CellChoice,
    coupling: Option<synth::CouplingRule>,
) -> RefinedController {
    let fallback = fallback_input(file, &inputs);
    let map: Arc<synth::AbstractMap> =
        Arc::new(|x: &[f64], out: &mut [f64]| out.copy_from_slice(x));
    let controller = RefinedController::new(
        dfa,
        policy,
        values,
        grid,
        ball,
        choice,
        map,
        output_labelling(file),
        inputs,
        fallback,
    );
    match coupling {
        Some(rule) => controller.with_refinement(synth::Refinement::Coupled(rule)),
        None => controller,
    }
}

/// The continuous model `x⁺ = A(θ) x + B u + c + w`, `y = C x` with the file's noise.
pub fn concrete_system(file: &ModelFile) -> anyhow::Result<Gmdp> {
    let m = &file.model;
    let mut b = Gmdp::builder(file.name.clone(), Arc::new(m.dynamics()), m.noise.clone())
        .state_space(m.state_space.clone())
        .input_space(m.input_space.clone())
        .output(OutputMap::linear(m.c.clone()).context("model.C")?);
    if let Some(p) = &m.params {
        b = b.params(p.clone());
    }
    b.build().with_context(|| format!("{}: building the model", file.origin))
}

/// The region of validity: leaving the state space counts as a failure (the abstraction
/// values lost mass at 0).
pub fn validity(file: &ModelFile) -> ValidityRegion {
    let x = &file.model.state_space;
    ValidityRegion {
        axes: (0..x.dim())
            .map(|i| ValidityAxis {
                state_axis: i,
                interval: x.interval(i),
                name: format!("x{i}"),
                class: "state space".into(),
                action: ExitAction::Fail,
            })
            .collect(),
    }
}

/// The parameter choice of the Monte Carlo: the nominal θ̂ (what the abstraction models),
/// or θ drawn uniformly per run.
pub fn params_choice(file: &ModelFile, uniform: bool) -> ParamChoice {
    match (&file.model.params, uniform) {
        (Some(b), true) => ParamChoice::UniformPerRun(b.clone()),
        _ => ParamChoice::Fixed(file.model.param_nominal.clone()),
    }
}

/// Closed-loop runs of the continuous model from `x0`, monitored by `dfa` on the outputs.
pub fn monte_carlo<C: gmdp_core::Controller>(
    file: &ModelFile,
    controller: &C,
    dfa: Arc<Dfa>,
    x0: &[f64],
    config: &McConfig,
) -> anyhow::Result<McSummary> {
    let system = concrete_system(file)?;
    let monitor = DfaMonitor::new(dfa, output_labelling(file));
    Ok(run_monte_carlo(&system, x0, controller, &monitor, Some(&validity(file)), config)?)
}

/// Wall-clock times of a run's stages, in seconds.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Timings {
    /// Abstraction (grid, operator, labels).
    pub build_s: f64,
    /// The automaton and the gridding relation.
    pub relation_s: f64,
    /// The value iteration.
    pub synth_s: f64,
}

/// Steps 1–6 of the module docs in one call.
pub struct Run {
    /// The resolved settings.
    pub settings: Settings,
    /// The abstraction.
    pub abstraction: Abstraction,
    /// The automaton.
    pub dfa: Dfa,
    /// δ and its relation.
    pub delta: DeltaOutcome,
    /// The synthesis.
    pub synthesis: Synthesis,
    /// The ball of the best-in-ε convention.
    pub ball: EpsBall,
    /// Values at the initial states.
    pub initial: Vec<InitialResult>,
    /// Stage times.
    pub timings: Timings,
}

/// Resolves, builds, computes δ, synthesises and evaluates the initial states.
pub fn run(
    file: &ModelFile,
    settings: Settings,
    limit: MemoryLimit,
    observer: &mut dyn Observer,
    resume: Option<SynthState>,
) -> anyhow::Result<Run> {
    let t = Instant::now();
    let dfa = automaton(file)?;
    // What the abstraction needs of the model, checked before the relation is sought.
    output_axes(file)?;
    grid_std_devs(file, &settings)?;
    let (grid, _) = grid_and_inputs(file, &settings)?;
    let delta = delta(file, &settings, &grid)?;
    let relation_s = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let reach = label_reach(&settings, &delta);
    let abstraction = build_abstraction(file, &settings, n_active(&dfa), limit, reach)?;
    let build_s = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let synthesis = synthesize_run(&abstraction, &dfa, &settings, delta.delta, observer, resume)?;
    let synth_s = t.elapsed().as_secs_f64();
    let ball =
        relation_ball(&abstraction.grid, settings.epsilon, delta.relation.as_ref().map(|r| &r.d));
    let initial = initial_values(file, &settings, &abstraction, &dfa, &synthesis, &ball);
    Ok(Run {
        settings,
        abstraction,
        dfa,
        delta,
        synthesis,
        ball,
        initial,
        timings: Timings { build_s, relation_s, synth_s },
    })
}

/// The relation's `D` as rows (for reports).
pub fn matrix_rows(m: &DMatrix<f64>) -> Vec<Vec<f64>> {
    (0..m.nrows()).map(|i| (0..m.ncols()).map(|j| m[(i, j)]).collect()).collect()
}
