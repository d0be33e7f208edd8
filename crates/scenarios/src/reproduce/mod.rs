//! The reproduction's computation: the paper's case study end to end, for both noise
//! readings (the `report` crate writes its files; `surrogate reproduce` runs both).
//!
//! The chain, per reading:
//! 1. behavioural inclusion `S(N) ⊒ E` on the region of validity (a proof, with its witness);
//! 2. Proposition 1 for `A_r ⪯ A`: δ₁(u), ε₁ = 0;
//! 3. Theorem 1: the contract turns 1–2 into `(A_r × S)(N) ⪯ A × E` with (ε₁, δ₁);
//! 4. Theorem 2: `(A_r × S)(θ̂, n̂) ⪯ (A_r × S)(Θ, N)` with ε₂ = 0 and the field δ₂(x̂);
//! 5. the gridding relation `(A_r × S)_f ⪯ (A_r × S)(θ̂, n̂)` with (ε₃, δ₃) on the chosen grid;
//! 6. transitivity: ε = ε₁ + ε₂ + ε₃ and δ(x̂, û) = δ₁(û) + sup δ₂ over the cell's relation
//!    ellipsoid + δ₃;
//! 7. robust synthesis on the grid with that δ and ε-labels;
//! 8. the robust satisfaction probability at both initial states of §6;
//! 9. Monte Carlo of the concrete 9-D closed loop under the refined controller with the paper's
//!    discard rule;
//! 10. the figure data.
//!
//! Steps 5–9 are the case study's chain ([`crate::intersection::chain`]), the one
//! `surrogate synth --scenario intersection` runs too.

pub mod figures;
pub mod results;

use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, bail};
use gmdp_core::simulate_trajectory;
use pipeline::{Conventions, DeltaSource, FirstLetter, Gridding, ReachSource};
use relations::ambiguity::DeltaNorm;
use synth::{CellChoice, Dfa, Observer, Stopping, SynthConfig};

use crate::conventions::{DiscardRule, NoiseReading};
use crate::intersection::chain::{self as case_chain, CaseSettings, Prepared};
use crate::intersection::{Intersection, deltas, gridding};
use results::{ConventionRun, GridInfo, McRecord, ReadingResults, Results};

/// Settings of a reproduction.
#[derive(Clone, Debug)]
pub struct Options {
    /// Cells per proxy axis.
    pub cells: Vec<usize>,
    /// Monte-Carlo episodes per initial state.
    pub runs: u64,
    /// Seed of the Monte Carlo.
    pub seed: u64,
    /// Gridding mode.
    pub gridding: Gridding,
    /// Memory limit (GiB) of the abstraction and synthesis.
    pub memory_limit_gib: f64,
}

/// ε of the chain: ε₁ = ε₂ = 0 and the paper's ε₃ = 0.2.
pub const EPSILON: f64 = 0.2;

/// Trajectories drawn per figure.
pub const TRAJECTORIES: u64 = 10;

/// Progress of a reproduction: an observer of each synthesis (e.g. a progress bar).
pub trait Progress {
    /// The observer of the synthesis named `what` (e.g. `variance sound: synthesis`); it is
    /// dropped when the synthesis ends.
    fn synthesis(&self, what: &str) -> Box<dyn Observer + '_>;
}

/// No progress reports.
#[derive(Clone, Copy, Debug, Default)]
pub struct Quiet;

impl Progress for Quiet {
    fn synthesis(&self, _what: &str) -> Box<dyn Observer + '_> {
        Box::new(synth::NoObserver)
    }
}

/// Wall-clock times of named stages, in order.
#[derive(Clone, Debug, Default)]
pub struct StageClock {
    stages: Vec<(String, f64)>,
}

impl StageClock {
    /// Runs `f` as stage `name` and records its wall time.
    pub fn time<T>(&mut self, name: &str, f: impl FnOnce() -> T) -> T {
        let start = Instant::now();
        let out = f();
        self.stages.push((name.to_string(), start.elapsed().as_secs_f64()));
        out
    }

    /// The recorded stages.
    pub fn stages(&self) -> &[(String, f64)] {
        &self.stages
    }

    /// Records a stage timed elsewhere.
    pub fn record(&mut self, name: &str, seconds: f64) {
        self.stages.push((name.to_string(), seconds));
    }

    /// Total recorded seconds.
    pub fn total(&self) -> f64 {
        self.stages.iter().map(|s| s.1).sum()
    }
}

/// What one reading produced, beyond the table numbers (for figures).
pub struct ReadingArtefacts {
    /// The numbers.
    pub results: ReadingResults,
    /// The value slices of the sound run (one per initial state).
    pub figures: Vec<figures::ValueSlice>,
    /// The δ₂ field on a grid (Fig. 4).
    pub delta2: deltas::Delta2Grid,
}

/// A reproduction's results with its figure data.
pub struct Reproduction {
    /// The numbers (`results.json`).
    pub results: Results,
    /// Per reading, in report order, what the figures show.
    pub readings: Vec<(NoiseReading, ReadingArtefacts)>,
}

/// The chain's settings of one reading under the sound conventions.
fn case_settings(opts: &Options, relation_epsilon: f64) -> CaseSettings {
    CaseSettings {
        counts: opts.cells.clone(),
        margin: 0,
        gridding: opts.gridding,
        epsilon: EPSILON,
        relation_epsilon,
        delta: DeltaSource::Computed,
        delta2_norm: DeltaNorm::Mahalanobis,
        conventions: Conventions::SOUND,
        memory_limit_gib: opts.memory_limit_gib,
        precision: gmdp_core::Precision::F64,
    }
}

fn run_reading(
    reading: NoiseReading,
    opts: &Options,
    clock: &mut StageClock,
    progress: &dyn Progress,
) -> anyhow::Result<ReadingArtefacts> {
    let case = Intersection::builtin(reading);
    let tag = reading.as_str();

    // 1–3: inclusion, Proposition 1, Theorem 1.
    let setup = deltas::InclusionSetup::new(&case)?;
    let inclusion = clock.time(&format!("{tag}: behavioural inclusion"), || setup.check())?;
    let bi_holds = inclusion.holds();
    let bi_witness = inclusion.certificate().map(|c| {
        let names: Vec<String> =
            c.witness().iter().map(|e| e.render(&deltas::env_var_name)).collect();
        format!("η* = ({})", names.join(", "))
    });
    let contract = clock
        .time(&format!("{tag}: contract (Theorem 1)"), || deltas::proxy_contract(&case, &setup))?
        .with_context(|| {
            format!("{tag}: the behavioural inclusion S ⊒ E is not proved, so Theorem 1 gives no guarantee")
        })?;
    let delta1 = deltas::delta1_per_input(&case)?;
    let delta1_values: Vec<f64> = delta1.iter().map(|r| r.delta1).collect();
    let delta1_max = delta1_values.iter().copied().fold(0.0, f64::max);
    let eps1 = contract.consequent().epsilon();

    // 4: Theorem 2 under every norm (the Mahalanobis one is used).
    let mut delta2_max_by_norm = BTreeMap::new();
    for norm in [DeltaNorm::Mahalanobis, DeltaNorm::Euclidean, DeltaNorm::AppendixSum] {
        let f = deltas::delta2_field(&case, norm, None)?;
        delta2_max_by_norm.insert(norm.as_str().to_string(), gmdp_core::DeltaField::sup(&f));
    }
    let delta2 = clock.time(&format!("{tag}: δ₂ (Theorem 2)"), || {
        deltas::delta2_field(&case, DeltaNorm::Mahalanobis, None)
    })?;
    let delta2_grid = deltas::Delta2Grid::evaluate(&case, &delta2, 61);
    let (_, delta2_argmax) = delta2_grid.argmax();
    let delta2_max = gmdp_core::DeltaField::sup(&delta2);

    // 5–6: the grid, its relation, the abstraction and δ lifted to the cells (the chain).
    let settings = case_settings(opts, EPSILON - eps1);
    let prepared = case_chain::prepare(&case, &settings)?;
    clock.record(&format!("{tag}: δ₃ (gridding relation)"), prepared.relation_s);
    clock.record(&format!("{tag}: abstraction"), prepared.build_s);
    let relation = prepared.relation.as_ref().expect("δ is computed");
    if !relation.verification.verified {
        bail!(
            "{tag}: the gridding relation could not be verified on {:?} at ε = {EPSILON}",
            opts.cells
        );
    }
    let eps = eps1 + 0.0 + relation.epsilon;
    let abs = &prepared.abstraction;
    // The paper-like labels on the same grid: interior faces, the ε box.
    let paper_labels = gridding::labelling(
        &case,
        &abs.grid,
        EPSILON,
        None,
        abstraction::LabelNorm::Inf,
        abstraction::LabelFaces::Interior,
    )?;
    let lifted = prepared.delta.as_ref();
    let delta2_max_lifted = lifted.max() - relation.delta - delta1_max;
    let dfa = Arc::new(case_chain::automaton(&case)?);
    let x0s: Vec<[f64; 4]> = case.params().initial_states.iter().map(|s| s.proxy).collect();
    if x0s.len() < 2 {
        bail!("the scenario needs two initial states, it has {}", x0s.len());
    }
    let shared =
        Shared { case: &case, tag, prepared: &prepared, dfa: &dfa, x0s: &x0s, opts, progress };

    // 7–10 under the sound conventions (with figures), then under the paper-like ones.
    let (sound, slices) = run_convention(
        &shared,
        Conventions::SOUND,
        &abs.labels,
        prepared.coupling(opts.gridding),
        clock,
        true,
    )?;
    let (paper_like, _) =
        run_convention(&shared, Conventions::PAPER_LIKE, &paper_labels, None, clock, false)?;
    Ok(ReadingArtefacts {
        results: ReadingResults {
            bi_holds,
            bi_witness,
            delta1_max,
            delta1_per_input: delta1_values,
            delta2_max,
            delta2_argmax,
            delta2_max_lifted,
            delta2_norm: DeltaNorm::Mahalanobis.as_str().to_string(),
            delta2_max_by_norm,
            eps,
            delta3: relation.delta,
            delta3_route: relation.route.name().to_string(),
            delta3_verified: relation.verification.verified,
            delta_max: lifted.max(),
            delta_min: lifted.min(),
            sound,
            paper_like,
        },
        figures: slices,
        delta2: delta2_grid,
    })
}

/// What every convention of one reading shares.
struct Shared<'a> {
    case: &'a Intersection,
    tag: &'a str,
    prepared: &'a Prepared,
    dfa: &'a Arc<Dfa>,
    x0s: &'a [[f64; 4]],
    opts: &'a Options,
    progress: &'a dyn Progress,
}

/// Steps 7–10 of the chain under one set of conventions: the nominal synthesis (fallback
/// policy), the robust synthesis, the bounds at both initial states, the Monte Carlo of the
/// concrete closed loop under the refined controller and, when asked, the figure data.
fn run_convention(
    sh: &Shared<'_>,
    conv: Conventions,
    labels: &dyn gmdp_core::Labelling,
    coupling: Option<synth::CouplingRule>,
    clock: &mut StageClock,
    with_figures: bool,
) -> anyhow::Result<(ConventionRun, Vec<figures::ValueSlice>)> {
    let (case, prepared, dfa, opts) = (sh.case, sh.prepared, sh.dfa, sh.opts);
    let abs = &prepared.abstraction;
    let name = if conv == Conventions::SOUND { "sound" } else { "paper-like" };
    let tag = format!("{} {name}", sh.tag);
    let config = SynthConfig {
        stopping: Stopping::Converge { threshold: 1e-6, max_sweeps: 10_000 },
        upper_bound: false,
        par: gmdp_core::Par::Rayon,
    };
    // The nominal (δ = 0) policy, kept only as the controller's fallback where the robust bound
    // is 0 (`Policy::with_fallback`: no guarantee is claimed there, none is weakened elsewhere).
    let nominal = clock.time(&format!("{tag}: nominal synthesis (fallback policy)"), || {
        case_chain::synthesize(
            prepared,
            labels,
            dfa,
            &gmdp_core::ConstCellDelta(0.0),
            &config,
            &mut synth::NoObserver,
            None,
        )
    })?;
    let nominal_policy = nominal.policy;
    // The same at δ = 0 on the same labels (no guarantee: what δ costs, for the report).
    let p_nominal: [Option<f64>; 2] = std::array::from_fn(|k| {
        case_chain::value_at(
            case,
            prepared,
            labels,
            dfa,
            &nominal.lower,
            &nominal_policy,
            FirstLetter::Concrete,
            CellChoice::BestInEps,
            &sh.x0s[k],
        )
        .map(|v| v.value)
    });
    drop(nominal.lower);

    let result = {
        let mut observer = sh.progress.synthesis(&format!("{tag}: synthesis"));
        clock.time(&format!("{tag}: synthesis"), || {
            case_chain::synthesize(
                prepared,
                labels,
                dfa,
                prepared.delta.as_ref(),
                &config,
                observer.as_mut(),
                None,
            )
        })?
    };
    let (sweeps, stop) = (result.sweeps, result.stop);
    // The value field and the policy are the largest arrays of the run: share them, never copy.
    let lower = Arc::new(result.lower);
    let policy = Arc::new(result.policy);
    let controller_policy = Arc::new(policy.with_fallback(&lower, &nominal_policy));
    drop(nominal_policy);

    // 8: values at the initial states.
    let value_at = |choice: CellChoice, x0: &[f64; 4]| {
        case_chain::value_at(
            case,
            prepared,
            labels,
            dfa,
            &lower,
            &policy,
            conv.first_letter,
            choice,
            x0,
        )
    };
    let mut p_best = [None, None];
    let mut p_cont = [None, None];
    let mut first_input = [None, None];
    for k in 0..2 {
        let best = value_at(CellChoice::BestInEps, &sh.x0s[k]);
        p_best[k] = best.map(|v| v.value);
        p_cont[k] = value_at(CellChoice::Containing, &sh.x0s[k]).map(|v| v.value);
        first_input[k] = best.and_then(|v| v.input).map(|i| abs.inputs.points()[i.index()][0]);
    }

    // 9: Monte Carlo of A × E under the refined controller.
    let controller = case_chain::controller(
        case,
        Arc::clone(dfa),
        controller_policy,
        Arc::clone(&lower),
        Arc::new(abs.grid.clone()),
        prepared.ball.clone(),
        CellChoice::BestInEps,
        abs.inputs.points().to_vec(),
        coupling,
    )?;
    let mc_config = case_chain::mc_config(case, opts.runs, opts.seed, 200);
    let mut monte_carlo = Vec::new();
    let mut trajectories = Vec::new();
    for (k, x0) in sh.x0s.iter().take(2).enumerate() {
        let summary = clock.time(&format!("{tag}: Monte Carlo x0_{}", k + 1), || {
            case_chain::monte_carlo(
                case,
                &controller,
                Arc::clone(dfa),
                *x0,
                DiscardRule::AllExits,
                &mc_config,
            )
        })?;
        let class = |n: &str| summary.discarded_by_class.get(n).copied().unwrap_or(0);
        monte_carlo.push(McRecord {
            runs: summary.runs,
            success: summary.success,
            failure: summary.failure,
            discarded: summary.discarded,
            discarded_lateral: class("lateral"),
            discarded_longitudinal: class("longitudinal"),
            p_empirical: summary.p_empirical,
            ci95: summary.ci95,
            discarded_undecided: summary.discarded_undecided,
            discarded_satisfied: summary.discarded_satisfied,
            p_bounded: summary.p_bounded,
            ci95_bounded: summary.ci95_bounded,
            margin: Some(summary.ci95_bounded.1 - summary.p_bounded),
        });
        if with_figures {
            let system = case.closed_loop()?;
            let validity = case.validity_region(DiscardRule::AllExits);
            let monitor = synth::DfaMonitor::new(
                Arc::clone(dfa),
                case_chain::output_labelling(case, dfa.propositions()),
            );
            let x9 = case.initial_state(*x0);
            let mut runs = Vec::new();
            for run in 0..TRAJECTORIES {
                let t = simulate_trajectory(
                    &system,
                    &x9,
                    &controller,
                    &monitor,
                    Some(&validity),
                    200,
                    &mc_config.params,
                    opts.seed,
                    run,
                )?;
                runs.push(t);
            }
            trajectories.push(runs);
        }
    }
    // The guarantee: p_bounded ≥ p_robust up to Monte-Carlo error. With the Wilson interval
    // [lo, hi] of the bounded statistic, the bound is violated only if hi < p.
    let bound_check: Vec<Option<bool>> =
        (0..2).map(|k| p_best[k].map(|p| monte_carlo[k].ci95_bounded.1 >= p)).collect();

    // 10: the figure data (the bound over the plane of initial positions).
    let slices = if with_figures {
        clock.time(&format!("{tag}: figure data"), || {
            (0..2)
                .map(|k| {
                    figures::ValueSlice::compute(
                        case,
                        &abs.grid,
                        &|p: &[f64; 4]| value_at(CellChoice::BestInEps, p).map_or(0.0, |v| v.value),
                        sh.x0s[k],
                        &trajectories[k],
                        60,
                    )
                })
                .collect::<Vec<_>>()
        })
    } else {
        Vec::new()
    };
    let mc: [McRecord; 2] = [monte_carlo[0].clone(), monte_carlo[1].clone()];
    let voids = conv.voids();
    let label_reach = match conv.reach {
        ReachSource::Relation => prepared.reach.clone().unwrap_or_else(|| vec![EPSILON; 4]),
        ReachSource::Epsilon => vec![EPSILON; 4],
    };
    Ok((
        ConventionRun {
            conventions: conv.json(),
            guarantee: voids.is_empty(),
            not_a_guarantee: voids,
            label_reach,
            p_robust: p_best,
            p_robust_containing: p_cont,
            p_robust_best_in_eps: p_best,
            p_nominal,
            first_input,
            p_empirical: [mc[0].p_empirical, mc[1].p_empirical],
            p_bounded: [mc[0].p_bounded, mc[1].p_bounded],
            discarded: [mc[0].discarded, mc[1].discarded],
            monte_carlo: mc,
            sweeps,
            residual: stop.residual(),
            stop_reason: stop.as_str().to_string(),
            bound_check: [bound_check[0], bound_check[1]],
        },
        slices,
    ))
}

/// The conventions of the run, in words (`results.json`'s `conventions`).
fn conventions_text(opts: &Options) -> BTreeMap<String, String> {
    let mut conventions = BTreeMap::new();
    conventions
        .insert("noise_reading".into(), "both: variance and std-dev, every N(·|0, c) alike".into());
    conventions.insert("state_order".into(), "(v_A, s_A, v_S, s_S)".into());
    conventions.insert("delta2_norm".into(), "mahalanobis (Σ^(-1/2)-weighted 2-norm of Δ)".into());
    conventions
        .insert("gridding".into(), format!("{} ({})", opts.gridding.name(), opts.gridding.error()));
    conventions.insert(
        "labels".into(),
        "sound: every face shrinks by the relation's reach ε √((D⁻¹)_ii) (the domain's too); paper-like: ∞-norm ε box, interior faces (domain faces stay; NOT a guarantee)".into(),
    );
    conventions.insert(
        "first_letter".into(),
        "sound: the DFA reads the initial state's own letter; paper-like: the worst letter under ε at the initial cell".into(),
    );
    conventions.insert(
        "refinement".into(),
        "sound: the abstract state follows the gridding relation's coupling after the first step; paper-like: the best related cell at every step (NOT a guarantee)".into(),
    );
    conventions.insert(
        "statistics".into(),
        "p_real (p_empirical) over the non-discarded runs (the paper's); p_bounded over all runs, a discarded run counting as a success when ψ was still undecided at its exit (what the theorems bound)".into(),
    );
    conventions.insert(
        "initial_cell".into(),
        "best-in-eps (value-maximising cell in the D-ellipsoid of the relation)".into(),
    );
    conventions.insert(
        "discard".into(),
        "all exits of X^E discard (the paper's rule); leaving X^A fails".into(),
    );
    conventions.insert("lateral_initial_state".into(), "ξ = β = dΨ = Ψ = s_y = 0".into());
    conventions.insert("theta_in_simulation".into(), "nominal (0.8, 0.8)".into());
    conventions.insert(
        "controller_fallback".into(),
        "where the robust bound is 0 the controller applies the nominal (δ = 0) policy; no guarantee is claimed there".into(),
    );
    conventions
}

/// Runs the reproduction's computation (both readings) and returns its results with the
/// figure data; the stages' wall times go to `clock`, the synthesis progress to `progress`.
///
/// # Errors
/// When a step of the chain fails (e.g. the inclusion is not proved or the relation does not
/// verify).
pub fn compute(
    opts: &Options,
    clock: &mut StageClock,
    progress: &dyn Progress,
) -> anyhow::Result<Reproduction> {
    let mut readings = BTreeMap::new();
    let mut artefacts = Vec::new();
    for reading in NoiseReading::ALL {
        let a = run_reading(reading, opts, clock, progress)?;
        readings.insert(reading.json_key().to_string(), a.results.clone());
        artefacts.push((reading, a));
    }
    let case = Intersection::builtin(NoiseReading::Variance);
    let cells: u64 = opts.cells.iter().map(|&c| c as u64).product();
    let results = Results {
        grid: GridInfo {
            cells,
            per_axis: opts.cells.clone(),
            n_inputs: case.input_points().len(),
            gridding: opts.gridding.name().into(),
            labels: "all-faces (sound) | interior (paper-like)".into(),
            initial: "best-in-eps".into(),
        },
        paper: (&case.params().paper).into(),
        readings,
        conventions: conventions_text(opts),
    };
    Ok(Reproduction { results, readings: artefacts })
}
