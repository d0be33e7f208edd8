//! `surrogate reproduce`: the paper's case study end to end, for both noise readings.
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
//! 10. figures and the report.

pub mod figures;
pub mod results;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context, bail};
use gmdp_core::{CellDelta, McConfig, Par, ParamChoice, run_monte_carlo, simulate_trajectory};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use relations::ambiguity::DeltaNorm;
use synth::{CellChoice, Dfa, DfaMonitor, Stopping, SynthConfig, initial_value, synthesize};

use crate::soundness::{Conventions, FirstLetter};

use crate::cli::bad_input;
use crate::conventions::{DiscardRule, NoiseReading};
use crate::intersection::{Intersection, deltas, gridding, synthesis as glue};
use crate::report::manifest::{
    Manifest, StageClock, git_commit, peak_rss_bytes, utc_now_rfc3339, utc_stamp,
};
use results::{ConventionRun, GridInfo, McRecord, ReadingResults, Results};

/// Settings of a reproduction.
#[derive(Clone, Debug)]
pub struct Options {
    /// The folder that holds one sub-folder per run (`results/`).
    pub results_root: PathBuf,
    /// Name of this run's folder (default: a UTC timestamp).
    pub name: Option<String>,
    /// Overwrite an existing folder of the same name.
    pub force: bool,
    /// No progress bars.
    pub quiet: bool,
    /// Cells per proxy axis.
    pub cells: Vec<usize>,
    /// Monte-Carlo episodes per initial state.
    pub runs: u64,
    /// Seed of the Monte Carlo.
    pub seed: u64,
    /// Gridding mode.
    pub gridding: abstraction::kernel::GriddingMode,
    /// Memory limit (GiB) of the abstraction and synthesis.
    pub memory_limit_gib: f64,
    /// The command line, for the manifest.
    pub command: Vec<String>,
}

/// ε of the chain: ε₁ = ε₂ = 0 and the paper's ε₃ = 0.2.
pub const EPSILON: f64 = 0.2;

/// Trajectories drawn per figure.
pub const TRAJECTORIES: u64 = 10;

struct Progress {
    quiet: bool,
}

impl Progress {
    fn bar(&self, len: u64, msg: &str) -> ProgressBar {
        let pb = ProgressBar::new(len);
        if self.quiet || !std::io::IsTerminal::is_terminal(&std::io::stderr()) {
            pb.set_draw_target(ProgressDrawTarget::hidden());
        }
        pb.set_style(
            ProgressStyle::with_template("{spinner} {msg:40} [{bar:30}] {pos}/{len} {elapsed}")
                .expect("valid template")
                .progress_chars("=> "),
        );
        pb.set_message(msg.to_string());
        pb
    }
}

struct SweepBar<'a>(&'a ProgressBar);

impl synth::Observer for SweepBar<'_> {
    fn on_sweep(&mut self, event: &synth::SweepEvent) {
        self.0.set_position(event.sweep as u64);
        self.0.set_message(format!("synthesis: residual {:.2e}", event.residual));
    }
}

/// The output folder of a run; refuses to reuse one without `force`.
pub fn prepare_output(root: &Path, name: Option<&str>, force: bool) -> anyhow::Result<PathBuf> {
    let name = name.map(str::to_string).unwrap_or_else(utc_stamp);
    if name.is_empty() || name.contains('/') || name == "." || name == ".." {
        return Err(bad_input(format!("--name: '{name}' is not a plain folder name")));
    }
    let dir = root.join(&name);
    if dir.exists() {
        if !force {
            return Err(bad_input(format!(
                "{} exists: pass --force to overwrite it or choose another --name",
                dir.display()
            )));
        }
        std::fs::remove_dir_all(&dir).with_context(|| format!("removing {}", dir.display()))?;
    }
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    Ok(dir)
}

/// What one reading produced, beyond the table numbers (for figures).
struct ReadingArtefacts {
    results: ReadingResults,
    figures: Vec<figures::ValueSlice>,
    delta2: deltas::Delta2Grid,
}

#[allow(clippy::too_many_lines)]
fn run_reading(
    reading: NoiseReading,
    opts: &Options,
    clock: &mut StageClock,
    progress: &Progress,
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

    // 5: the grid and its relation (first: its ellipsoid gives the labels' reach).
    let relation = clock.time(&format!("{tag}: δ₃ (gridding relation)"), || {
        gridding::delta3(&case, &opts.cells, opts.gridding, EPSILON - eps1)
    })?;
    if !relation.verification.verified {
        bail!(
            "{tag}: the gridding relation could not be verified on {:?} at ε = {EPSILON}",
            opts.cells
        );
    }
    let eps = eps1 + 0.0 + relation.epsilon;
    let abs_setup = glue::AbstractionSetup {
        counts: opts.cells.clone(),
        mode: opts.gridding,
        faces: abstraction::labels::LabelFaces::All,
        eps: EPSILON,
        reach: relation.reach(),
        margin: 0,
        memory_limit_gib: opts.memory_limit_gib,
    };
    let abs = clock
        .time(&format!("{tag}: abstraction"), || glue::build_abstraction(&case, &abs_setup))?;
    // The paper-like labels on the same grid: interior faces, the ε box.
    let paper_labels = gridding::labelling(
        &case,
        &abs.grid,
        EPSILON,
        None,
        abstraction::labels::LabelNorm::Inf,
        abstraction::labels::LabelFaces::Interior,
    )?;

    // 6: transitivity, δ lifted to the cells.
    let lifted = glue::lift_delta(
        &abs.grid,
        &relation.d,
        relation.epsilon,
        relation.delta,
        &delta1_values,
        &delta2,
        &[0, 2],
        &abs.inputs,
    )?;
    let delta2_max_lifted = lifted.max() - relation.delta - delta1_max;
    let dfa =
        Arc::new(Dfa::from_formula_text(&case.params().spec.formula, abs.labels.propositions())?);
    // Best-in-ε and the refined controller look only at related cells (the D-ellipsoid).
    let ball =
        crate::modelfile::pipeline::relation_ball(&abs.grid, relation.epsilon, Some(&relation.d));
    let problem = gridding::gridding_problem(&case, &abs.grid, opts.gridding, relation.epsilon)?;
    let a_bar = problem.closed_loop(&relation.g, relation.k.as_ref());
    let coupling = glue::coupling_rule(&case, &a_bar, opts.gridding, &abs.grid)?;
    let x0s: Vec<[f64; 4]> = case.params().initial_states.iter().map(|s| s.proxy).collect();
    if x0s.len() < 2 {
        bail!("the scenario needs two initial states, it has {}", x0s.len());
    }
    let shared = Shared {
        case: &case,
        tag,
        abs: &abs,
        lifted: &lifted,
        dfa: &dfa,
        ball: &ball,
        x0s: &x0s,
        opts,
        progress,
    };

    // 7–10 under the sound conventions (with figures), then under the paper-like ones.
    let (sound, slices) = run_convention(
        &shared,
        Conventions::SOUND,
        abs.labels.as_ref(),
        Some(coupling),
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
    abs: &'a glue::Abstraction,
    lifted: &'a abstraction::delta::GridCellDelta,
    dfa: &'a Arc<Dfa>,
    ball: &'a synth::EpsBall,
    x0s: &'a [[f64; 4]],
    opts: &'a Options,
    progress: &'a Progress,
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
    let (case, abs, dfa, opts) = (sh.case, sh.abs, sh.dfa, sh.opts);
    let name = if conv == Conventions::SOUND { "sound" } else { "paper-like" };
    let tag = format!("{} {name}", sh.tag);
    let config = SynthConfig {
        stopping: Stopping::Converge { threshold: 1e-6, max_sweeps: 10_000 },
        upper_bound: false,
        par: Par::Rayon,
    };
    // The nominal (δ = 0) policy, kept only as the controller's fallback where the robust bound
    // is 0 (`Policy::with_fallback`: no guarantee is claimed there, none is weakened elsewhere).
    let nominal = clock.time(&format!("{tag}: nominal synthesis (fallback policy)"), || {
        synthesize(
            abs.operator.as_ref(),
            labels,
            dfa,
            &gmdp_core::ConstCellDelta(0.0),
            &config,
            &mut synth::NoObserver,
        )
    })?;
    let nominal_policy = nominal.policy;
    // The same at δ = 0 on the same labels (no guarantee: what δ costs, for the report).
    let p_nominal: [Option<f64>; 2] = std::array::from_fn(|k| {
        initial_value(
            dfa,
            &nominal.lower,
            &nominal_policy,
            &abs.grid,
            sh.ball,
            CellChoice::BestInEps,
            &sh.x0s[k],
            glue::output_letter(case, &sh.x0s[k], dfa.propositions()),
        )
        .map(|v| v.value)
    });
    drop(nominal.lower);

    let bar = sh.progress.bar(100, &format!("{tag}: synthesis"));
    let result = clock.time(&format!("{tag}: synthesis"), || {
        synthesize(abs.operator.as_ref(), labels, dfa, sh.lifted, &config, &mut SweepBar(&bar))
    })?;
    bar.finish_and_clear();
    let (sweeps, stop) = (result.sweeps, result.stop);
    // The value field and the policy are the largest arrays of the run: share them, never copy.
    let lower = Arc::new(result.lower);
    let policy = Arc::new(result.policy);
    let controller_policy = Arc::new(policy.with_fallback(&lower, &nominal_policy));
    drop(nominal_policy);

    // 8: values at the initial states.
    let props = dfa.propositions().to_vec();
    let value_at = |choice: CellChoice, x0: &[f64; 4]| match conv.first_letter {
        FirstLetter::Concrete => initial_value(
            dfa,
            &lower,
            &policy,
            &abs.grid,
            sh.ball,
            choice,
            x0,
            glue::output_letter(case, x0, &props),
        ),
        FirstLetter::WorstOverEps => synth::initial_value_unknown_letter(
            dfa, labels, &lower, &policy, &abs.grid, sh.ball, choice, x0,
        ),
    };
    let mut p_best = [None, None];
    let mut p_cont = [None, None];
    let mut first_input = [None, None];
    for k in 0..2 {
        let best = value_at(CellChoice::BestInEps, &sh.x0s[k]);
        p_best[k] = best.map(|v| v.value);
        p_cont[k] = value_at(CellChoice::Containing, &sh.x0s[k]).map(|v| v.value);
        first_input[k] = best.and_then(|v| v.input).map(|i| abs.inputs[i.index()][0]);
    }

    // 9: Monte Carlo of A × E under the refined controller.
    let controller = glue::build_controller(
        case,
        Arc::clone(dfa),
        controller_policy,
        Arc::clone(&lower),
        Arc::new(abs.grid.clone()),
        sh.ball.clone(),
        CellChoice::BestInEps,
        abs.inputs.clone(),
        coupling,
    )?;
    let propositions = dfa.propositions().to_vec();
    let case_for_labels = case.clone();
    let label: Arc<synth::OutputLabelling> =
        Arc::new(move |y: &[f64]| glue::output_letter(&case_for_labels, y, &propositions));
    let monitor = DfaMonitor::new(Arc::clone(dfa), label);
    let system = case.closed_loop()?;
    let validity = case.validity_region(DiscardRule::AllExits);
    let params = ParamChoice::Fixed(case.theta_nominal());
    let mc_config = McConfig {
        runs: opts.runs,
        seed: opts.seed,
        horizon: 200,
        par: Par::Rayon,
        params: params.clone(),
    };
    let mut monte_carlo = Vec::new();
    let mut trajectories = Vec::new();
    for (k, x0) in sh.x0s.iter().take(2).enumerate() {
        let x9 = case.initial_state(*x0);
        let summary = clock.time(&format!("{tag}: Monte Carlo x0_{}", k + 1), || {
            run_monte_carlo(&system, &x9, &controller, &monitor, Some(&validity), &mc_config)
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
            let mut runs = Vec::new();
            for run in 0..TRAJECTORIES {
                let t = simulate_trajectory(
                    &system,
                    &x9,
                    &controller,
                    &monitor,
                    Some(&validity),
                    200,
                    &params,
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
        crate::soundness::ReachSource::Relation => {
            sh.abs_reach().unwrap_or_else(|| vec![EPSILON; 4])
        }
        crate::soundness::ReachSource::Epsilon => vec![EPSILON; 4],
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

impl Shared<'_> {
    /// The reach of the sound labels (the relation's, as the abstraction was built with).
    fn abs_reach(&self) -> Option<Vec<f64>> {
        self.abs.reach.clone()
    }
}

/// Runs the reproduction and writes every file into a new folder under `opts.results_root`;
/// returns the folder and the results.
pub fn run(opts: &Options) -> anyhow::Result<(PathBuf, Results)> {
    let started = utc_now_rfc3339();
    let dir = prepare_output(&opts.results_root, opts.name.as_deref(), opts.force)?;
    let progress = Progress { quiet: opts.quiet };
    let mut clock = StageClock::default();
    let mut readings = BTreeMap::new();
    let mut artefacts = Vec::new();
    for reading in NoiseReading::ALL {
        let a = run_reading(reading, opts, &mut clock, &progress)?;
        readings.insert(reading.json_key().to_string(), a.results.clone());
        artefacts.push((reading, a));
    }
    let case = Intersection::builtin(NoiseReading::Variance);
    let cells: u64 = opts.cells.iter().map(|&c| c as u64).product();
    let mut conventions = BTreeMap::new();
    conventions
        .insert("noise_reading".into(), "both: variance and std-dev, every N(·|0, c) alike".into());
    conventions.insert("state_order".into(), "(v_A, s_A, v_S, s_S)".into());
    conventions.insert("delta2_norm".into(), "mahalanobis (Σ^(-1/2)-weighted 2-norm of Δ)".into());
    conventions.insert(
        "gridding".into(),
        format!(
            "{} ({})",
            gridding_name(opts.gridding),
            if matches!(opts.gridding, abstraction::kernel::GriddingMode::Exact) {
                "error ±h/2"
            } else {
                "error ±h"
            }
        ),
    );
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
    let results = Results {
        grid: GridInfo {
            cells,
            per_axis: opts.cells.clone(),
            n_inputs: case.input_points().len(),
            gridding: gridding_name(opts.gridding).into(),
            labels: "all-faces (sound) | interior (paper-like)".into(),
            initial: "best-in-eps".into(),
        },
        paper: (&case.params().paper).into(),
        readings,
        conventions,
    };
    clock.time("figures", || -> anyhow::Result<()> {
        for (reading, a) in &artefacts {
            for (k, slice) in a.figures.iter().enumerate() {
                slice.render(
                    &case,
                    &dir.join(format!("fig5_{}_x0_{}", reading.json_key(), k + 1)),
                    *reading,
                )?;
            }
            figures::render_delta2(
                &a.delta2,
                &dir.join(format!("fig4_delta2_{}", reading.json_key())),
                *reading,
            )?;
        }
        Ok(())
    })?;
    let json = serde_json::to_string_pretty(&results)?;
    std::fs::write(dir.join("results.json"), json + "\n")?;
    std::fs::write(
        dir.join("report.md"),
        figures::report_markdown(&results, &artefacts_names(&artefacts)),
    )?;
    let manifest = Manifest {
        commit: git_commit(),
        rustc: crate::report::manifest::RUSTC_VERSION.into(),
        command: opts.command.clone(),
        seeds: [("monte_carlo".to_string(), opts.seed), ("inclusion_search".to_string(), 0)]
            .into_iter()
            .collect(),
        threads: rayon::current_num_threads(),
        wall_s: clock.stages().to_vec(),
        wall_total_s: clock.total(),
        peak_rss_bytes: peak_rss_bytes(),
        started_utc: started,
    };
    std::fs::write(dir.join("manifest.json"), serde_json::to_string_pretty(&manifest)? + "\n")?;
    Ok((dir, results))
}

fn artefacts_names(artefacts: &[(NoiseReading, ReadingArtefacts)]) -> Vec<(NoiseReading, usize)> {
    artefacts.iter().map(|(r, a)| (*r, a.figures.len())).collect()
}

/// The command-line name of a gridding mode.
pub fn gridding_name(mode: abstraction::kernel::GriddingMode) -> &'static str {
    match mode {
        abstraction::kernel::GriddingMode::Exact => "exact",
        abstraction::kernel::GriddingMode::Compatible { .. } => "compatible",
    }
}

#[cfg(test)]
mod tests;
