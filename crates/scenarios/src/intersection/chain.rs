//! The case study's chain: the generic contract-based chain of [`pipeline::surrogate`] on the
//! case study's models ([`super::contract::surrogate_case`]), with what is specific to it —
//! initial states given as proxy points, the discard rules of the paper's Monte Carlo, the
//! noise reading of saved controllers. Called by both `surrogate synth --scenario
//! intersection` and the reproduction:
//!
//! 1. [`automaton`]: the DFA of the formula over [`PROPOSITIONS`];
//! 2. [`prepare`]: the gridding relation (ε₃, δ₃) on the proxy grid (when δ is computed), the
//!    abstraction of the nominal proxy (labels grown and shrunk by the relation's reach under
//!    the sound conventions), δ(x̂, û) = δ₁(û) + sup δ₂ + δ₃ lifted to the cells
//!    ([`lift_delta`]), the relation's ball and the coupling's `Ā`;
//! 3. [`synthesize`] and [`value_at`]: robust value iteration with the lifted δ, and the
//!    bound at a proxy initial state with the DFA reading its own letter;
//! 4. [`controller`]: the refined controller of the 9-D closed loop `A × E`, and
//!    [`monte_carlo`] of it;
//! 5. [`save`] and [`refined_controller`]: the saved folder ([`pipeline::saved`], the one
//!    format of every model kind) and the controller loaded back from it.

use std::path::Path;
use std::sync::Arc;

use abstraction::{Grid, GridCellDelta, GriddingMode, GriddingRelation};
use anyhow::{Context, bail};
use gmdp_core::{CellDelta, EpsBall, Labelling, Letter, McConfig, McSummary, Par};
use nalgebra::DMatrix;
use pipeline::chain::{self, Abstraction, ValueLookup};
use pipeline::folder::Staging;
use pipeline::saved::{self, ModelKind, SavedFolder};
use pipeline::{FirstLetter, PipelineError};
use relations::ambiguity::DeltaNorm;
use serde_json::Value;
use synth::{
    CellChoice, Dfa, InitialValue, Observer, Policy, RefinedController, SynthConfig, SynthState,
    Synthesis, ValueField,
};

pub use super::gridding::PROPOSITIONS;
use super::{Intersection, gridding};
use crate::conventions::{DiscardRule, NoiseReading};

/// The letter of a concrete output `y = (v_A, s_A, v_E, s_E)` (closed boxes, as the
/// Monte-Carlo monitor reads them).
pub fn output_letter(case: &Intersection, y: &[f64], propositions: &[String]) -> Letter {
    let mut letter = 0;
    for (bit, name) in propositions.iter().enumerate() {
        let holds = match name.as_str() {
            "safe" => case.proxy_state_space().contains(y),
            "collision" => case.collision_region().contains(y),
            "target" => case.target_region().contains(y),
            _ => false,
        };
        if holds {
            letter |= 1 << bit;
        }
    }
    letter
}

/// The fingerprint of the case study's parameters (what the manifest of an intersection
/// folder records as its model).
pub fn params_fingerprint(case: &Intersection) -> String {
    saved::fingerprint(format!("{:?}", case.params()).as_bytes())
}

/// The cell centre of `cell` (for reports).
pub fn centre_of(grid: &Grid, cell: gmdp_core::StateId) -> Vec<f64> {
    use gmdp_core::CellLocator;
    let mut c = vec![0.0; grid.dim()];
    grid.cell_centre(cell, &mut c);
    c
}

/// The default grid of `surrogate synth` when `--cells` is not given: the coarse grid of
/// [`gridding::COARSE_COUNTS`] (3.5·10⁶ cells) over (v_A, s_A, v_S, s_S).
pub const DEFAULT_CELLS: [usize; 4] = gridding::COARSE_COUNTS;

/// The kernel of a gridding word (the compatible kernels with the reference tolerance 10⁻⁶).
pub use pipeline::surrogate::kernel;

/// The settings of one run of the chain.
pub use pipeline::surrogate::CaseSettings;

/// The automaton of the case study's formula over [`PROPOSITIONS`].
///
/// # Errors
/// When the formula does not parse or its automaton exceeds the caps.
pub fn automaton(case: &Intersection) -> Result<Dfa, synth::SynthError> {
    let propositions: Vec<String> = PROPOSITIONS.iter().map(|p| p.to_string()).collect();
    Dfa::from_formula_text(&case.params().spec.formula, &propositions)
}

/// Everything the synthesis of one run needs (step 2 of the module docs).
pub use pipeline::surrogate::Prepared;

/// Step 2 of the module docs: [`pipeline::surrogate::prepare`] on the case study's
/// [`super::contract::surrogate_case`].
///
/// # Errors
/// When the grid does not fit the proxy, no relation exists at ε₃, the operator exceeds the
/// memory limit, or a part of δ cannot be computed.
pub fn prepare(case: &Intersection, settings: &CaseSettings) -> anyhow::Result<Prepared> {
    Ok(pipeline::surrogate::prepare(&super::contract::surrogate_case(case)?, settings)?)
}

/// Step 3: robust value iteration of `dfa` on the prepared abstraction with `labels` (the
/// abstraction's, or another labelling of the same grid) and δ.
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
) -> Result<Synthesis, PipelineError> {
    pipeline::surrogate::synthesize(prepared, labels, dfa, delta, config, observer, resume)
}

/// Step 3: the bound at the proxy initial state `x0` under `choice` ([`chain::initial_value_at`]):
/// the DFA reads the letter of `x0` ([`FirstLetter::Concrete`]) or the worst letter under ε
/// at the cell.
pub fn value_at(
    case: &Intersection,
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
    chain::initial_value_at(&lookup, choice, x0, output_letter(case, x0, dfa.propositions()))
}

/// Lifts the parts of δ to the cells of `grid` ([`chain::lift_delta`]).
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
) -> anyhow::Result<GridCellDelta> {
    Ok(chain::lift_delta(grid, d, eps3, delta3, delta1, delta2, delta2_axes, inputs)?)
}

/// δ(x̂, û) = δ₁(û) + δ₂(x̂) + δ₃ of the case study on the abstraction's grid
/// ([`pipeline::surrogate::computed_delta`]: δ₃ and D from the gridding relation, δ₁ per
/// input, the δ₂ field under `norm` lifted over the axes its offsets read, v_A and v_S).
/// Returns the field and a JSON record of its parts.
///
/// # Errors
/// When a part cannot be computed.
pub fn computed_delta(
    case: &Intersection,
    relation: &GriddingRelation,
    abs: &Abstraction,
    norm: DeltaNorm,
) -> anyhow::Result<(GridCellDelta, Value)> {
    Ok(pipeline::surrogate::computed_delta(
        &super::contract::surrogate_case(case)?,
        relation,
        abs,
        norm,
    )?)
}

/// The coupling rule of the proxy's gridding relation (docs/soundness.md) from a recorded
/// `Ā` ([`pipeline::surrogate::coupling_rule`]).
///
/// # Errors
/// When `Ā` does not fit the proxy.
pub fn coupling_rule(
    case: &Intersection,
    a_bar: &DMatrix<f64>,
    mode: GriddingMode,
    grid: &Grid,
) -> anyhow::Result<synth::CouplingRule> {
    Ok(pipeline::surrogate::coupling_rule(
        &super::contract::surrogate_case(case)?,
        a_bar,
        mode,
        grid,
    )?)
}

/// Step 4: the refined controller of the case study for the 9-D closed loop `A × E`: the
/// concrete state maps to `(F x^A, P x^E) = (v_A, s_A, v_E, s_x)`, the first cell is chosen
/// under `choice` in the relation's ball, later cells follow `coupling` (the proved
/// refinement) or, without it, are chosen again at every step (NOT a guarantee); the DFA
/// follows the concrete outputs, and the fallback (no related cell, or the DFA already
/// decided) is the input closest to 0.
pub fn controller(
    case: &Intersection,
    dfa: Arc<Dfa>,
    policy: Arc<Policy>,
    values: Arc<ValueField>,
    grid: Arc<Grid>,
    ball: EpsBall,
    choice: CellChoice,
    inputs: Vec<Vec<f64>>,
    coupling: Option<synth::CouplingRule>,
) -> anyhow::Result<RefinedController> {
    Ok(pipeline::surrogate::controller(
        &super::contract::surrogate_case(case)?,
        dfa,
        policy,
        values,
        grid,
        ball,
        choice,
        inputs,
        coupling,
    )?)
}

/// The letter of a concrete output for the controller and the monitor ([`output_letter`]).
pub fn output_labelling(
    case: &Intersection,
    propositions: &[String],
) -> Arc<synth::OutputLabelling> {
    let case = case.clone();
    let propositions = propositions.to_vec();
    Arc::new(move |y: &[f64]| output_letter(&case, y, &propositions))
}

/// Step 4: Monte Carlo of the concrete closed loop `A × E` from the proxy point `x0` (the
/// lateral state at rest) under `controller`, monitored by `dfa` on the outputs, with the
/// discard rule `rule`.
///
/// # Errors
/// When the closed loop cannot be built or the inputs do not fit it.
pub fn monte_carlo<C: gmdp_core::Controller>(
    case: &Intersection,
    controller: &C,
    dfa: Arc<Dfa>,
    x0: [f64; 4],
    rule: DiscardRule,
    config: &McConfig,
) -> anyhow::Result<McSummary> {
    let system = case.closed_loop()?;
    let labelling = output_labelling(case, dfa.propositions());
    let validity = case.validity_region(rule);
    Ok(chain::monte_carlo(
        &system,
        &case.initial_state(x0),
        controller,
        dfa,
        labelling,
        Some(&validity),
        config,
    )?)
}

/// A Monte-Carlo configuration of the case study: `runs` episodes of at most `horizon` steps
/// at the nominal θ.
pub fn mc_config(case: &Intersection, runs: u64, seed: u64, horizon: usize) -> McConfig {
    McConfig {
        runs,
        seed,
        horizon,
        par: Par::Rayon,
        params: gmdp_core::ParamChoice::Fixed(case.theta_nominal()),
    }
}

/// What a saved intersection folder records besides the synthesis itself.
#[derive(Clone, Debug)]
pub struct SaveInfo {
    /// Scenario name.
    pub scenario: String,
    /// Conventions and settings (the header's `settings`).
    pub settings: Value,
}

/// Step 5: saves the synthesis of a run into the staging folder and puts it in place, in the
/// one saved-controller format ([`pipeline::saved`]).
///
/// # Errors
/// When a file cannot be written.
pub fn save(
    stage: Staging,
    case: &Intersection,
    info: &SaveInfo,
    prepared: &Prepared,
    dfa: &Dfa,
    result: &Synthesis,
) -> Result<(), PipelineError> {
    let sc_case = super::contract::surrogate_case(case)
        .map_err(|e| PipelineError::Failed(format!("{e:#}")))?;
    let info = pipeline::surrogate::SaveInfo {
        kind: ModelKind::Intersection,
        scenario: &info.scenario,
        model_file: None,
        settings: info.settings.clone(),
    };
    pipeline::surrogate::save(stage, &sc_case, &info, prepared, dfa, result)
}

/// The noise reading a saved intersection controller was synthesised under
/// (`settings.reading` of its verified header, through [`SavedFolder::open`], without
/// reading the arrays); `None` when the folder does not open (the full load in
/// [`refined_controller`] then reports what is wrong).
pub fn saved_reading(dir: &Path) -> Option<NoiseReading> {
    let folder = SavedFolder::open(dir).ok()?;
    folder.header["settings"]["reading"].as_str()?.parse().ok()
}

/// Step 5: the refined controller of a saved folder ([`controller`]): the first cell under the
/// saved `initial` convention and ε, then the saved `refinement` (`coupled` with the saved
/// `Ā`, or `per-step`). `refinement` overrides the saved rule.
///
/// # Errors
/// When the folder does not verify, holds a controller of another model, or was synthesised
/// for other parameters.
pub fn refined_controller(
    case: &Intersection,
    dir: &Path,
    refinement: Option<pipeline::RefinementKind>,
) -> anyhow::Result<RefinedController> {
    use pipeline::RefinementKind;
    let folder = SavedFolder::open(dir)?;
    if folder.kind != ModelKind::Intersection {
        bail!(
            "{}: a controller of a model file, not of the intersection case study (drop --scenario/--model to use the folder's own model.toml)",
            folder.header_path().display()
        );
    }
    if folder.model_fingerprint != params_fingerprint(case) {
        bail!(
            "{}: the controller was synthesised for other intersection parameters (fingerprint {}, these {})",
            dir.join(pipeline::folder::MANIFEST).display(),
            folder.model_fingerprint,
            params_fingerprint(case)
        );
    }
    let hp = folder.header_path();
    // The bound holds for the noise it was computed with: a controller of the std-dev reading
    // says nothing about runs under the variance reading (the fingerprint covers the
    // parameters, not the reading).
    if let Some(saved_reading) = folder.header["settings"]["reading"].as_str()
        && saved_reading != case.reading().as_str()
    {
        bail!(
            "{}: the controller was synthesised under the {saved_reading} reading, not {} (give --reading {saved_reading}, or leave --reading out)",
            hp.display(),
            case.reading().as_str()
        );
    }
    let formula =
        folder.formula.clone().with_context(|| format!("{}: no formula", hp.display()))?;
    let dfa = Dfa::from_formula_text(&formula, &folder.propositions)
        .map_err(|e| anyhow::anyhow!("{}: formula: {e}", hp.display()))?;
    let ball = folder.ball();
    let choice = folder.choice;
    let coupling = match refinement.unwrap_or(folder.refinement) {
        RefinementKind::PerStep => None,
        RefinementKind::Coupled => {
            let a_bar = folder.coupling_a_bar.clone().with_context(|| {
                format!(
                    "{}: the folder has no coupling (δ was not computed): --refinement coupled needs the gridding relation",
                    dir.display()
                )
            })?;
            Some(coupling_rule(case, &a_bar, kernel(folder.gridding), &folder.grid)?)
        }
    };
    let grid = Arc::new(folder.grid.clone());
    let inputs = folder.inputs.clone();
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
mod tests {
    use super::*;
    use crate::conventions::NoiseReading;
    use gmdp_core::{AxisBox, CellLocator, StateId};
    use pipeline::{Conventions, DeltaSource, Gridding};
    use serde_json::json;
    use synth::{NoObserver, Stopping};

    fn small() -> (Intersection, Prepared, Dfa) {
        let case = Intersection::builtin(NoiseReading::Variance);
        let settings = CaseSettings {
            counts: vec![4, 6, 4, 6],
            margin: 0,
            gridding: Gridding::Exact,
            epsilon: 0.2,
            relation_epsilon: 0.2,
            delta: DeltaSource::Const(0.01),
            delta2_norm: DeltaNorm::Mahalanobis,
            conventions: Conventions::PAPER_LIKE,
            memory_limit_gib: 1.0,
            precision: gmdp_core::Precision::F64,
        };
        let prepared = prepare(&case, &settings).unwrap();
        let dfa = automaton(&case).unwrap();
        (case, prepared, dfa)
    }

    /// The value iteration distributed over 2 and 4 ranks (threads standing in for MPI
    /// ranks) gives bitwise the single-process values, upper bounds, policy and SCC reports,
    /// with the computed (per-cell) δ, at 1 and several threads per rank.
    #[test]
    fn distributed_synthesis_is_bitwise_the_single_process_one() {
        use abstraction::tensor::ThreadTransport;
        let case = Intersection::builtin(NoiseReading::Variance);
        let settings = CaseSettings {
            counts: vec![8, 12, 8, 12],
            margin: 0,
            gridding: Gridding::Exact,
            epsilon: 1.0,
            relation_epsilon: 1.0,
            delta: DeltaSource::Computed,
            delta2_norm: DeltaNorm::Mahalanobis,
            conventions: Conventions::PAPER_LIKE,
            memory_limit_gib: 1.0,
            precision: gmdp_core::Precision::F64,
        };
        let prepared = prepare(&case, &settings).unwrap();
        let dfa = automaton(&case).unwrap();
        let abs = &prepared.abstraction;
        let op = abs
            .operator
            .as_f64()
            .and_then(|o| o.as_any())
            .and_then(|a| a.downcast_ref::<abstraction::ExactOperator>())
            .expect("the exact operator");
        assert!(prepared.delta.max() > prepared.delta.min(), "a per-cell δ");
        for par in [Par::Seq, Par::Rayon] {
            // A fixed sweep count: on this coarse grid the lower bound converges at once, the
            // upper bound keeps moving, so the comparison covers several sweeps of real work.
            let cfg = SynthConfig { stopping: Stopping::Sweeps(6), upper_bound: true, par };
            let single = synthesize(
                &prepared,
                &abs.labels,
                &dfa,
                prepared.delta.as_ref(),
                &cfg,
                &mut NoObserver,
                None,
            )
            .unwrap();
            let upper0 = single.upper.as_ref().and_then(|u| u.array(dfa.initial())).unwrap();
            assert!(
                upper0.iter().any(|&v| v > 0.0 && v < 1.0),
                "the upper bound must be non-trivial somewhere for the comparison to mean anything"
            );
            for ranks in [2usize, 4] {
                let group = ThreadTransport::group(ranks);
                let results: Vec<_> = std::thread::scope(|s| {
                    let hs: Vec<_> = group
                        .iter()
                        .map(|comm| {
                            let (labels, dfa, delta) = (&abs.labels, &dfa, prepared.delta.as_ref());
                            s.spawn(move || {
                                pipeline::distributed::synthesize(
                                    op,
                                    labels,
                                    dfa,
                                    delta,
                                    &cfg,
                                    &mut NoObserver,
                                    None,
                                    comm,
                                )
                                .unwrap()
                            })
                        })
                        .collect();
                    hs.into_iter().map(|h| h.join().unwrap()).collect()
                });
                let n = abs.grid.n_cells();
                assert!(results[1..].iter().all(|r| r.synthesis.is_none()));
                assert!(results.iter().all(|r| r.local_cells == n / ranks && r.stats.backups > 0));
                let got = results[0].synthesis.as_ref().unwrap();
                let bits = |f: &ValueField| -> Vec<Vec<u64>> {
                    (0..dfa.n_states())
                        .filter_map(|q| f.array(gmdp_core::DfaStateId::new(q)))
                        .map(|a| a.iter().map(|v| v.to_bits()).collect())
                        .collect()
                };
                assert_eq!(bits(&got.lower), bits(&single.lower), "{ranks} ranks, {par:?}");
                assert_eq!(bits(got.upper.as_ref().unwrap()), bits(single.upper.as_ref().unwrap()));
                assert_eq!(got.policy, single.policy);
                assert_eq!(got.lower_sccs, single.lower_sccs);
                assert_eq!(got.upper_sccs, single.upper_sccs);
                assert_eq!(got.sweeps, single.sweeps);
            }
        }
    }

    #[test]
    fn save_and_load_round_trip() {
        let (case, prepared, dfa) = small();
        let cfg = SynthConfig {
            stopping: Stopping::Converge { threshold: 1e-10, max_sweeps: 1000 },
            upper_bound: false,
            par: Par::Seq,
        };
        let abs = &prepared.abstraction;
        let result = synthesize(
            &prepared,
            &abs.labels,
            &dfa,
            prepared.delta.as_ref(),
            &cfg,
            &mut NoObserver,
            None,
        )
        .unwrap();
        let dir = std::env::temp_dir().join(format!("synth-save-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let info = SaveInfo {
            scenario: "intersection".into(),
            settings: json!({ "eps": 0.2, "initial": "containing", "gridding": "exact" }),
        };
        let stage = Staging::prepare(&dir, "--save", false).unwrap();
        save(stage, &case, &info, &prepared, &dfa, &result).unwrap();
        let folder = SavedFolder::open(&dir).unwrap();
        assert_eq!(folder.kind, ModelKind::Intersection);
        assert_eq!(folder.inputs, abs.inputs.points());
        assert_eq!(folder.grid.counts(), abs.grid.counts());
        let arrays = folder.arrays(&dfa).unwrap();
        assert_eq!(arrays.values, result.lower);
        assert_eq!(arrays.policy, result.policy);
        // The initial-state field is the value before reading each cell's label.
        let bytes = std::fs::read(dir.join("p_initial.f64")).unwrap();
        let mut expected = vec![0.0; abs.grid.n_cells()];
        saved::initial_field_chunk(&dfa, &abs.labels, &result.lower, 0, &mut expected);
        let got = pipeline::folder::f64_array(&dir, &bytes, abs.grid.n_cells()).unwrap();
        assert_eq!(got, expected);
        assert!(got.iter().any(|&v| v > 0.0));
        // No temporary file or folder is left behind.
        assert!(
            std::fs::read_dir(&dir).unwrap().all(|e| !e
                .unwrap()
                .file_name()
                .to_string_lossy()
                .ends_with(".tmp"))
        );
        // The refined controller builds from the folder; a damaged folder is an error; a
        // folder of other parameters is refused.
        refined_controller(&case, &dir, None).unwrap();
        let mut other = case.params().clone();
        other.tau *= 2.0;
        let other = Intersection::new(other, NoiseReading::Variance);
        let err = refined_controller(&other, &dir, None).err().unwrap();
        assert!(format!("{err:#}").contains("other intersection parameters"), "{err:#}");
        // The manifest is checked on opening, every array when it is read.
        std::fs::write(dir.join("value_q0.f64"), [0u8; 12]).unwrap();
        let err = SavedFolder::open(&dir)
            .and_then(|folder| folder.arrays(&automaton(&case).unwrap()).map(|_| ()))
            .err()
            .unwrap();
        assert!(format!("{err:#}").contains("12 bytes"), "{err:#}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// The best-in-ε ball of a computed relation is its D-ellipsoid, not the Euclidean ball:
    /// a Euclidean-ball cell outside the ellipsoid is not related and carries no guarantee.
    #[test]
    fn the_ball_of_a_relation_is_its_ellipsoid() {
        let d = DMatrix::from_row_slice(2, 2, &[4.0, 1.0, 1.0, 2.0]);
        let grid =
            Grid::new(AxisBox::new(vec![0.0, 0.0], vec![1.0, 1.0]).unwrap(), vec![4, 4]).unwrap();
        let ball = chain::relation_ball(&grid, 0.5, Some(&d));
        // zᵀ D z with z = (0.3, 0): 0.36 > 0.25, although ‖z‖ = 0.3 < 0.5.
        assert!(!ball.contains(&[0.3, 0.0]));
        assert!(EpsBall::euclidean(2, 0.5).contains(&[0.3, 0.0]));
        assert!(ball.contains(&[0.2, 0.0]));
        // The bounding box contains the ellipsoid: its half-widths are ε √((D⁻¹)_ii).
        let dinv = d.clone().try_inverse().unwrap();
        for (i, h) in ball.half_widths().iter().enumerate() {
            assert!((h - 0.5 * dinv[(i, i)].sqrt()).abs() < 1e-12);
        }
    }

    /// δ₂(x) = 0.01 |x₀| + 0.02 |x₂| (monotone in |x₀|, |x₂|), with an exact box supremum.
    #[derive(Debug)]
    struct Linear2;

    impl gmdp_core::DeltaField for Linear2 {
        fn at(&self, x: &[f64], _u: &[f64]) -> f64 {
            0.01 * x[0].abs() + 0.02 * x[2].abs()
        }
        fn sup_over_box(&self, b: &AxisBox, _u: &[f64]) -> f64 {
            let m = |a: usize| b.interval(a).0.abs().max(b.interval(a).1.abs());
            0.01 * m(0) + 0.02 * m(2)
        }
        fn sup(&self) -> f64 {
            1.0
        }
    }

    /// A δ₂ that reads no state axis (here 0.01|x₀| + 0.02|x₂| lifted over no axes: its
    /// supremum over the whole domain) joins the constant part.
    #[test]
    fn lifted_delta_without_state_axes_is_a_constant() {
        use gmdp_core::{CellDelta, DeltaField};
        let case = Intersection::builtin(NoiseReading::Variance);
        let grid = gridding::proxy_grid(&case, &[4, 3, 5, 3]).unwrap();
        let d = nalgebra::DMatrix::identity(4, 4);
        let inputs = vec![vec![0.0]];
        let lifted = lift_delta(&grid, &d, 0.1, 0.05, &[0.02], &Linear2, &[], &inputs).unwrap();
        let sup = Linear2.sup_over_box(grid.domain(), &[0.0]);
        assert!(lifted.max() >= 0.05 + sup + 0.02 && lifted.max() <= 0.05 + sup + 0.02 + 1e-15);
        assert_eq!(lifted.min(), lifted.max());
    }

    #[test]
    fn lifted_delta_bounds_the_field_on_the_related_ellipsoid() {
        use gmdp_core::{CellDelta, DeltaField, InputId};
        let case = Intersection::builtin(NoiseReading::Variance);
        let grid = gridding::proxy_grid(&case, &[4, 3, 5, 3]).unwrap();
        let d = nalgebra::DMatrix::from_diagonal(&nalgebra::DVector::from_row_slice(&[
            4.0, 1.0, 1.0, 2.0,
        ]));
        let eps = 0.3;
        let inputs = vec![vec![-1.0], vec![1.0]];
        let lifted =
            lift_delta(&grid, &d, eps, 0.05, &[0.0, 0.02], &Linear2, &[0, 2], &inputs).unwrap();
        let mut centre = vec![0.0; 4];
        for cell in 0..grid.n_cells() {
            grid.cell_centre(StateId::new(cell), &mut centre);
            // Points of the ε-ellipsoid along each axis: x = c ± ε / √D_ii e_i.
            for axis in 0..4 {
                for sign in [-1.0, 1.0] {
                    let mut x = centre.clone();
                    x[axis] += sign * eps / d[(axis, axis)].sqrt();
                    for (u, du) in [(0, 0.0), (1, 0.02)] {
                        let lifted_value = lifted.delta(StateId::new(cell), InputId::new(u));
                        let point = 0.05 + du + Linear2.at(&x, &inputs[u]);
                        assert!(
                            lifted_value >= point - 1e-15,
                            "cell {cell}: {lifted_value} < {point}"
                        );
                    }
                }
            }
        }
        // The lowest cell: v_A box [0, 0.75] (the cell is wider than the ellipsoid), v_S box
        // [0.75, 1.35]; no input part.
        assert!(
            (lifted.min() - (0.05 + 0.01 * 0.75 + 0.02 * 1.35)).abs() < 1e-12,
            "{}",
            lifted.min()
        );
    }

    /// The coupled refinement on the 9-D closed loop: the environment's true θ and witness
    /// (β, Ψ) differ from the nominal proxy, but the rule reads the nominal noise off the
    /// concrete step, so the relation's invariance keeps its cell related at every step in
    /// which it lies in the grid. Followed over runs of up to 40 steps under constant inputs,
    /// on a grid extended past P_S (a wrong Ā, mean or state map makes the error leave the
    /// ellipsoid within a few steps: checked with Ā = A).
    #[test]
    fn coupled_cells_stay_related_on_the_concrete_closed_loop() {
        let case = Intersection::builtin(NoiseReading::StdDev);
        let counts = [20, 17, 20, 32];
        let quick =
            abstraction::relation::LmiSettings { lambda_grid: 8, refine_steps: 8, tighten: 1e-6 };
        let mode = GriddingMode::Exact;
        let rel = gridding::delta3_with(&case, &counts, mode, 0.2, &quick).unwrap();
        // Ten more cells beyond every face, so that runs can be followed past P_S.
        let grid = gridding::proxy_grid_with_margin(&case, &counts, 10).unwrap();
        let problem = gridding::gridding_problem(&case, &grid, mode, 0.2).unwrap();
        let ball = rel.ball();
        let system = case.closed_loop().unwrap();
        let follow = |a_bar: &nalgebra::DMatrix<f64>| -> (usize, usize) {
            let rule = coupling_rule(&case, a_bar, mode, &grid).unwrap();
            let (mut steps, mut lost) = (0, 0);
            for run in 0..40u64 {
                let mut rng = gmdp_core::rng::seeded(5, run);
                let u = &[-1.0, -0.5, 0.0, 0.5, 1.0][run as usize % 5];
                let r = |k: u64| ((run * 7 + k * 13) % 10) as f64 / 10.0;
                let x0 = [0.3 + 2.4 * r(1), 0.2 + 2.0 * r(2), 1.5 + 2.0 * r(3), 0.2 + 3.0 * r(4)];
                let mut x = case.initial_state(x0);
                let mut z = Intersection::proxy_of(&x);
                let mut cell = grid.containing_cell(&z).unwrap();
                let mut next = vec![0.0; x.len()];
                let mut target = [0.0; 4];
                for _ in 0..40 {
                    system.sample_next(&x, &[*u], &[], &[], &[0.79, 0.81], &mut rng, &mut next);
                    std::mem::swap(&mut x, &mut next);
                    let z1 = Intersection::proxy_of(&x);

                    rule.successor_point(&centre_of(&grid, cell), &z, &[*u], &z1, &mut target);
                    let Some(c1) = grid.containing_cell(&target) else { break };
                    let diff: Vec<f64> =
                        centre_of(&grid, c1).iter().zip(&z1).map(|(a, b)| a - b).collect();
                    if !ball.contains_with_slack(&diff) {
                        lost += 1;
                        break;
                    }
                    (z, cell) = (z1, c1);
                    steps += 1;
                }
            }
            (steps, lost)
        };
        let (steps, lost) = follow(&problem.closed_loop(&rel.g, rel.k.as_ref()));
        assert!(steps > 80, "{steps} coupled steps");
        assert_eq!(lost, 0, "the coupled cell left the relation");
        // The same with G = 0 (Ā = A): the error is no longer kept in the ellipsoid.
        let (_, lost_wrong) = follow(&problem.a);
        assert!(lost_wrong > 0, "a wrong Ā went unnoticed");
    }

    #[test]
    fn output_letters_follow_the_regions() {
        let case = Intersection::builtin(NoiseReading::Variance);
        let props: Vec<String> = PROPOSITIONS.iter().map(|s| s.to_string()).collect();
        // Inside P_C (s_A, s_E ∈ [1.5, 2.5]).
        assert_eq!(output_letter(&case, &[1.0, 2.0, 2.0, 2.0], &props), 0b011);
        // In P_T (s_A ∈ [2.5, 3.5]).
        assert_eq!(output_letter(&case, &[1.0, 3.0, 2.0, 0.5], &props), 0b101);
        // Outside the proxy domain (v_A > 3).
        assert_eq!(output_letter(&case, &[3.2, 0.5, 2.0, 0.5], &props), 0b000);
    }
}
