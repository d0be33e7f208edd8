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
//! 2. [`build_abstraction`] ([`crate::chain::build_abstraction`] on [`system`]): the grid, the gridded inputs, the Bellman operator (the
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
//! 5. [`synthesize_run`] ([`crate::chain::synthesize`]): robust value iteration on the DFA product (converged or a fixed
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
//!
//! Errors are [`PipelineError`]s: a field of the file ([`crate::ModelFileError`], with its line), a
//! setting of the [`Overrides`] (named by its command-line flag, e.g. `--cells`), or a run
//! failure of a step.

pub mod saved;

use std::sync::Arc;
use std::time::Instant;

use abstraction::{
    EpsLabelling, Grid, GriddingMode, GriddingRelation, InputGrid, LabelFaces, LabelNorm,
    LmiSettings, MemoryLimit,
};
use gmdp_core::{
    AxisBox, ConstCellDelta, EpsBall, ExitAction, Gmdp, Letter, McConfig, McSummary, Noise,
    OutputMap, Par, ParamChoice, ValidityAxis, ValidityRegion,
};
use nalgebra::DMatrix;
use synth::{
    CellChoice, CouplingRule, Dfa, InitialValue, Observer, OutputLabelling, Policy,
    RefinedController, Stopping, SynthConfig, SynthState, Synthesis, ValueField,
};

use crate::chain::{
    self, Abstraction, AbstractionConfig, BuildError, ControllerParts, LabelConfig, LinearSystem,
    ValueLookup,
};
use crate::error::{PipelineError, Result};
use crate::modelfile::{DeltaSource, Gridding, ModelFile, SpecSource};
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
    pub gridding: Option<Gridding>,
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
    pub initial_cell: Option<CellChoice>,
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
    pub gridding: Gridding,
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
    pub initial_cell: CellChoice,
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
    pub fn resolve(file: &ModelFile, overrides: &Overrides) -> Result<Settings> {
        let n = file.model.a.nrows();
        let cells = match &overrides.cells {
            Some(c) if c.len() != n => {
                return Err(PipelineError::setting(
                    "--cells",
                    format!(
                        "{} has {} count(s), the model '{}' has {n} state axes",
                        c.iter().map(|v| v.to_string()).collect::<Vec<_>>().join(","),
                        c.len(),
                        file.name
                    ),
                ));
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
            (Some(q), Gridding::Exact) => {
                notes.push(format!(
                    "abstraction.quirk_grid_std_devs = {q:?} ignored: the quirk exists in the compatible mode only"
                ));
                None
            }
            (Some(q), Gridding::Compatible) => {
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
            faces: file.abstraction.labels,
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
    pub fn kernel(&self) -> GriddingMode {
        self.gridding.kernel(self.truncation)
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
                self.delta.name()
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
            "cells={:?};gridding={:?};truncation={:e};labels={};label_norm={};reach={:?};eps={:e};delta={:?};stopping={:?};upper={};quirk={:?}",
            self.cells,
            self.gridding,
            self.truncation,
            match self.labels {
                LabelFaces::All => "AllFaces",
                LabelFaces::Interior => "Interior",
            },
            match self.label_norm {
                LabelNorm::Inf => "Inf",
                LabelNorm::Euclidean => "Two",
            },
            self.conventions.reach,
            self.epsilon,
            self.delta,
            self.stopping,
            self.upper_bound,
            self.quirk_grid_std_devs
        )
    }
}

fn file_error(file: &ModelFile, field: &str, message: impl Into<String>) -> PipelineError {
    file.error(field, message).into()
}

/// The state axes that form the output: `C` must select axes (one 1 per row, distinct
/// columns), since the ε-labels are computed per output axis.
pub fn output_axes(file: &ModelFile) -> Result<Vec<usize>> {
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
pub fn grid_std_devs(file: &ModelFile, settings: &Settings) -> Result<Vec<f64>> {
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

/// The grid over the state space with the settings' cells.
pub fn grid(file: &ModelFile, settings: &Settings) -> Result<Grid> {
    Grid::new(file.model.state_space.clone(), settings.cells.clone())
        .map_err(|e| file_error(file, "abstraction.cells", e.to_string()))
}

/// The gridded inputs of the file.
pub fn inputs(file: &ModelFile) -> Result<InputGrid> {
    InputGrid::from_points(file.model.b.ncols(), file.input_points())
        .map_err(|e| file_error(file, "abstraction.inputs_per_axis", e.to_string()))
}

/// The nominal model of the file as the chain's [`LinearSystem`]: `A(θ̂)`, `B`, the offset,
/// `B_w = L` with `Σ = L Lᵀ` the model's noise covariance (not the quirk's), `C` and its
/// output axes, the kernels' standard deviations ([`grid_std_devs`]), the gridded inputs, the
/// regions and the domain proposition [`DOMAIN_PROPOSITION`].
pub fn system(file: &ModelFile, settings: &Settings) -> Result<LinearSystem> {
    Ok(LinearSystem {
        name: file.name.clone(),
        a: file.model.nominal_a(),
        b: file.model.b.clone(),
        offset: file.model.offset.clone(),
        noise_factor: file.model.noise_cov.cholesky_lower().clone(),
        grid_std_devs: grid_std_devs(file, settings)?,
        output: file.model.c.clone(),
        output_axes: output_axes(file)?,
        inputs: inputs(file)?,
        regions: file.regions.clone(),
        domain: Some(DOMAIN_PROPOSITION.to_string()),
    })
}

fn build_error(
    file: &ModelFile,
    settings: &Settings,
    e: BuildError,
    limit: MemoryLimit,
) -> PipelineError {
    match e {
        BuildError::Memory(e) => {
            let what = format!(
                "{e} (refused before allocating; use fewer cells or raise --memory-limit-gib, now {:.4} GiB)",
                limit.bytes as f64 / (1u64 << 30) as f64
            );
            if settings.cells == file.abstraction.cells {
                file_error(file, "abstraction.cells", format!("{:?}: {what}", settings.cells))
            } else {
                let cells: Vec<String> = settings.cells.iter().map(|c| c.to_string()).collect();
                PipelineError::setting(format!("--cells {}", cells.join(",")), what)
            }
        }
        BuildError::Model(e) => file_error(file, "model", e.to_string()),
        BuildError::Operator(e) => file_error(file, "abstraction", e.to_string()),
        BuildError::Labels(e) => file_error(file, "regions", e.to_string()),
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
) -> Result<Abstraction> {
    let system = system(file, settings)?;
    let grid = grid(file, settings)?;
    let config = AbstractionConfig {
        kernel: settings.kernel(),
        truncation: settings.truncation,
        labels: label_config(settings, reach),
        limit,
        synthesis: Some((n_active, settings.upper_bound)),
        precision: gmdp_core::Precision::F64,
    };
    chain::build_abstraction(&system, grid, &config)
        .map_err(|e| build_error(file, settings, e, limit))
}

fn label_config(settings: &Settings, reach: Option<Vec<f64>>) -> LabelConfig {
    LabelConfig {
        epsilon: settings.epsilon,
        norm: settings.label_norm,
        faces: settings.conventions.faces,
        reach,
    }
}

/// The ε-labels of the regions and of the domain ([`DOMAIN_PROPOSITION`], appended last) on
/// `grid`, grown and shrunk by `reach` per axis (`None`: ε).
pub fn labelling(
    file: &ModelFile,
    settings: &Settings,
    grid: &Grid,
    reach: Option<Vec<f64>>,
) -> Result<EpsLabelling> {
    let system = system(file, settings)?;
    chain::labelling(&system, grid, &label_config(settings, reach))
        .map_err(|e| file_error(file, "regions", e.to_string()))
}

/// The labels' reach per state axis: the relation's `ε √((D⁻¹)_ii)` when δ was computed
/// and the settings ask for it, else `None` (ε on every axis).
pub fn label_reach(settings: &Settings, delta: &DeltaOutcome) -> Option<Vec<f64>> {
    chain::label_reach(settings.conventions.reach, delta.relation.as_ref())
}

/// The specification automaton over the regions (in their bit order), in product with the
/// invariant [`DOMAIN_PROPOSITION`] (its bit follows the regions').
pub fn automaton(file: &ModelFile) -> Result<Dfa> {
    let props = file.proposition_names();
    let spec = match &file.spec {
        SpecSource::Formula(text) => Dfa::from_formula_text(text, &props)
            .map_err(|e| file_error(file, "spec.formula", format!("{e}")))?,
        SpecSource::Dfa(d) => crate::modelfile::guard::hand_dfa(d, &props)
            .map_err(|e| file_error(file, "spec.dfa", e))?,
    };
    spec.with_invariant(DOMAIN_PROPOSITION).map_err(|e| file_error(file, "spec", format!("{e}")))
}

/// δ and, when computed, the gridding relation it comes from.
#[derive(Clone, Debug)]
pub struct DeltaOutcome {
    /// δ subtracted in every backup.
    pub delta: f64,
    /// The verified gridding relation (δ computed).
    pub relation: Option<GriddingRelation>,
}

/// The gridding relation on `grid` at the settings' ε (verified, or an error naming ε).
pub fn relation(file: &ModelFile, settings: &Settings, grid: &Grid) -> Result<GriddingRelation> {
    let system = system(file, settings)?;
    let rel = chain::gridding_relation(
        &system,
        grid,
        settings.kernel(),
        settings.epsilon,
        &LmiSettings::DEFAULT,
    )
    .map_err(|e| {
        file_error(
            file,
            "relation.epsilon",
            format!(
                "no gridding relation at ε = {} on cells {:?} ({} mode): {e}",
                settings.epsilon,
                settings.cells,
                settings.gridding.name()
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
pub fn delta(file: &ModelFile, settings: &Settings, grid: &Grid) -> Result<DeltaOutcome> {
    Ok(match settings.delta {
        DeltaSource::None => DeltaOutcome { delta: 0.0, relation: None },
        DeltaSource::Const(d) => DeltaOutcome { delta: d, relation: None },
        DeltaSource::Computed => {
            let rel = relation(file, settings, grid)?;
            DeltaOutcome { delta: rel.delta, relation: Some(rel) }
        }
    })
}

/// Robust synthesis on the abstraction (continued from `resume` when given).
///
/// # Errors
/// [`PipelineError::Synth`]; a resume state that does not fit is
/// [`synth::SynthError::BadResume`] behind it.
pub fn synthesize_run(
    abs: &Abstraction,
    dfa: &Dfa,
    settings: &Settings,
    delta: f64,
    observer: &mut dyn Observer,
    resume: Option<SynthState>,
) -> Result<Synthesis> {
    chain::synthesize(
        &abs.operator,
        &abs.labels,
        dfa,
        &ConstCellDelta(delta),
        &settings.synth_config(),
        observer,
        resume,
    )
    .map_err(|e| PipelineError::synth("synthesis", e))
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
    pub fn under(&self, rule: CellChoice) -> Option<InitialValue> {
        match rule {
            CellChoice::Containing => self.containing,
            CellChoice::BestInEps => self.best_in_eps,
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
            let at = |values: &ValueField, rule: CellChoice| {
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
                containing: at(&result.lower, CellChoice::Containing),
                best_in_eps: at(&result.lower, CellChoice::BestInEps),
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
/// convention ([`chain::initial_value_at`]).
pub fn initial_value_at(
    file: &ModelFile,
    settings: &Settings,
    labels: &EpsLabelling,
    grid: &Grid,
    dfa: &Dfa,
    values: &ValueField,
    policy: &Policy,
    ball: &EpsBall,
    rule: CellChoice,
    x0: &[f64],
) -> Option<InitialValue> {
    let lookup = ValueLookup {
        dfa,
        labels,
        values,
        policy,
        grid,
        ball,
        first_letter: settings.conventions.first_letter,
    };
    chain::initial_value_at(&lookup, rule, x0, state_letter(file, x0))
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

/// The coupling rule of the gridding relation on `grid` (docs/soundness.md): `Ā = A + B_w G`
/// of the verified relation, the nominal mean `A(θ̂) x̂ + B û + c` and, for the compatible
/// kernels, the snap of the mean to the grid's lattice.
pub fn coupling_rule(
    file: &ModelFile,
    settings: &Settings,
    grid: &Grid,
    relation: &GriddingRelation,
) -> Result<CouplingRule> {
    let system = system(file, settings)?;
    let a_bar = chain::closed_loop(&system, grid, settings.kernel(), relation);
    Ok(chain::coupling_rule(&system, &a_bar, settings.gridding == Gridding::Compatible, grid))
}

/// The refined controller: the concrete state is its own abstract point, the first cell is
/// chosen under `choice` in the ε-ball, later cells follow `coupling` (the proved rule) or,
/// without it, are chosen again at every step; the DFA follows the concrete outputs.
pub fn refined_controller(
    file: &ModelFile,
    grid: Arc<Grid>,
    dfa: Arc<Dfa>,
    values: Arc<ValueField>,
    policy: Arc<Policy>,
    inputs: Vec<Vec<f64>>,
    ball: EpsBall,
    choice: CellChoice,
    coupling: Option<CouplingRule>,
) -> RefinedController {
    let fallback = chain::fallback_input(&inputs, &file.model.input_space.centre());
    let map: Arc<synth::AbstractMap> =
        Arc::new(|x: &[f64], out: &mut [f64]| out.copy_from_slice(x));
    let parts = ControllerParts {
        dfa,
        policy,
        values,
        grid,
        ball,
        choice,
        map,
        labelling: output_labelling(file),
        inputs,
        fallback,
    };
    chain::refined_controller(parts, coupling)
}

/// The continuous model `x⁺ = A(θ) x + B u + c + w`, `y = C x` with the file's noise.
pub fn concrete_system(file: &ModelFile) -> Result<Gmdp> {
    let m = &file.model;
    let output = OutputMap::linear(m.c.clone()).map_err(|e| PipelineError::core("model.C", e))?;
    let mut b = Gmdp::builder(file.name.clone(), Arc::new(m.dynamics()), m.noise.clone())
        .state_space(m.state_space.clone())
        .input_space(m.input_space.clone())
        .output(output);
    if let Some(p) = &m.params {
        b = b.params(p.clone());
    }
    b.build().map_err(|e| PipelineError::core(format!("{}: building the model", file.origin), e))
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

/// Closed-loop runs of the continuous model from `x0`, monitored by `dfa` on the outputs
/// ([`chain::monte_carlo`]).
pub fn monte_carlo<C: gmdp_core::Controller>(
    file: &ModelFile,
    controller: &C,
    dfa: Arc<Dfa>,
    x0: &[f64],
    config: &McConfig,
) -> Result<McSummary> {
    let system = concrete_system(file)?;
    chain::monte_carlo(
        &system,
        x0,
        controller,
        dfa,
        output_labelling(file),
        Some(&validity(file)),
        config,
    )
    .map_err(|e| PipelineError::core("Monte Carlo", e))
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
    /// Notes on the labels: regions that vanish or cover everything under the labels' reach
    /// (values that need such a region are 0, or it decides nothing).
    pub region_notes: Vec<String>,
    /// Stage times.
    pub timings: Timings,
}

impl Run {
    /// `Ā` of the coupling when δ was computed (recorded in saved folders).
    pub fn coupling_a_bar(&self, file: &ModelFile) -> Result<Option<DMatrix<f64>>> {
        match &self.delta.relation {
            None => Ok(None),
            Some(rel) => {
                let system = system(file, &self.settings)?;
                Ok(Some(chain::closed_loop(
                    &system,
                    &self.abstraction.grid,
                    self.settings.kernel(),
                    rel,
                )))
            }
        }
    }
}

/// Resolves, builds, computes δ, synthesises and evaluates the initial states.
pub fn run(
    file: &ModelFile,
    settings: Settings,
    limit: MemoryLimit,
    observer: &mut dyn Observer,
    resume: Option<SynthState>,
) -> Result<Run> {
    let t = Instant::now();
    let dfa = automaton(file)?;
    // What the abstraction needs of the model, checked before the relation is sought.
    let _ = system(file, &settings)?;
    let grid = grid(file, &settings)?;
    let delta = delta(file, &settings, &grid)?;
    let relation_s = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let reach = label_reach(&settings, &delta);
    let abstraction = build_abstraction(file, &settings, chain::n_active(&dfa), limit, reach)?;
    let build_s = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let synthesis = synthesize_run(&abstraction, &dfa, &settings, delta.delta, observer, resume)?;
    let synth_s = t.elapsed().as_secs_f64();
    let ball = chain::relation_ball(
        &abstraction.grid,
        settings.epsilon,
        delta.relation.as_ref().map(|r| &r.d),
    );
    let initial = initial_values(file, &settings, &abstraction, &dfa, &synthesis, &ball);
    let region_notes = abstraction.labels.region_notes();
    Ok(Run {
        settings,
        abstraction,
        dfa,
        delta,
        synthesis,
        ball,
        initial,
        region_notes,
        timings: Timings { build_s, relation_s, synth_s },
    })
}

/// A matrix as rows (for reports and saved headers).
pub fn matrix_rows(m: &DMatrix<f64>) -> Vec<Vec<f64>> {
    (0..m.nrows()).map(|i| (0..m.ncols()).map(|j| m[(i, j)]).collect()).collect()
}
