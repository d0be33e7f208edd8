//! `surrogate synth`: robust synthesis on a scenario's abstraction.
//!
//! ```text
//! surrogate synth (--scenario NAME | --model FILE) [--cells a,b,…] [--gridding exact|compatible]
//!                 [--eps E] [--delta none|computed|const:X] [--initial containing|best-in-eps]
//!                 [--refinement coupled|per-step] [--label-reach relation|epsilon]
//!                 [--first-letter concrete|worst]
//!                 [--sweeps N | --threshold T --max-sweeps N] [--upper-bound]
//!                 [--memory-limit-gib G] [--precision f64|f32] [--save DIR] [--force]
//!                 [--checkpoint DIR [--checkpoint-every N] [--resume]] [--json]
//!   intersection only: [--reading variance|std-dev] [--labels all-faces|interior]
//!                      [--delta2-norm mahalanobis|euclidean|appendix]
//!   model files only:  [--ignore-quirks]
//! ```
//!
//! Settings not given on the command line come from the model file (for `--scenario
//! intersection`: exact gridding, the coarse grid, ε = 0.2, δ computed, best-in-ε, a
//! threshold of 1e-6 and at most 10000 sweeps).
//!
//! JSON keys (public): `p_robust` (one entry per initial state, the lower bound under
//! `--initial`), `sweeps`, `residual`, `stop_reason` (`converged`, `iteration-cap`,
//! `sweep-count`), `delta`, `wall_s`, `p_robust_by_initial`, `guarantee` (the bound follows
//! from docs/soundness.md) with `not_a_guarantee` (the reasons when it does not),
//! `conventions` (`labels`, `label_reach`, `first_letter`, `refinement`) and `label_reach`
//! (the reach per axis that was used), `precision` (`f64` or `f32`, the value iteration's
//! arithmetic). For the intersection `delta` is
//! the δ choice (`none`, `computed`, `const:X`) and the field's range is `delta_range`, with
//! `first_input`, `scenario, reading, gridding, labels, eps, initial, cells, n_cells,
//! n_inputs, formula, initial_states, p_upper, memory_bytes, build_s, synth_s, sccs`, and
//! `memory_resident_bytes` (the process's resident set when the estimate is checked) with
//! `memory_peak_estimate_bytes` (that plus `memory_bytes`, or the peak so far if higher:
//! the peak RSS to expect; also for contract files). For
//! model files `delta` is the number subtracted in every backup (δ of the gridding relation
//! when computed), with `delta_source`, `relation` (`r`, `route`, `verified`, …),
//! `guarantee`, `notes`, `quirk_grid_std_devs`, `scenario, model_file, gridding, cells,
//! n_cells, n_inputs, eps, initial, formula, propositions, initial_states, p_upper, route,
//! memory_bytes, build_s, relation_s, synth_s, sccs`.
//!
//! Long runs: `--checkpoint DIR` writes the complete iteration state every
//! `--checkpoint-every` sweeps (atomically: temporary file, then rename); `--resume`
//! continues from it bit-identically. `--save DIR` and `--checkpoint DIR` refuse to write
//! into an existing, non-empty folder without `--force` (`--resume` reuses its checkpoint
//! folder by design), and both are checked writable before any work. `--save` writes the
//! folder as a unit ([`pipeline::folder`]): a kill leaves the old or the new controller, never a
//! mix; `--force` replaces only a folder that holds nothing but a saved controller.

pub mod contract;
mod distributed;

use std::path::{Path, PathBuf};
use std::time::Instant;

use abstraction::{LabelFaces, MemoryLimit};
use anyhow::Context;
use gmdp_core::Par;
use pipeline::checkpoint::{self, CheckpointWriter};
use pipeline::folder::Staging;
use pipeline::linear::{self, Overrides, Run, Settings};
use pipeline::modelfile::{ModelFile, SpecSource};
use pipeline::soundness::{self, Conventions, RefinementKind};
use pipeline::words::parse_cell_choice;
use pipeline::{DeltaSource, Gridding, PipelineError, saved};
use scenarios::conventions::NoiseReading;
use scenarios::intersection::Intersection;
use scenarios::intersection::chain::{self as case_chain, CaseSettings, SaveInfo};
use scenarios::intersection::file::IntersectionFile;
use scenarios::registry::{self, Source};
use serde_json::{Value, json};
use synth::{CellChoice, Observer, Stopping, SynthConfig, SynthState, Synthesis};

use super::common::{self, bad_input, out};

/// Per-axis cell counts (an alias so that clap parses `a,b,c,d` as one value).
pub type Counts = Vec<usize>;

/// Arguments of `surrogate synth`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scenario name: intersection, carpark1d, carpark2d, carpark2d-36, package-delivery.
    #[arg(long)]
    pub scenario: Option<String>,
    /// A model file (TOML, docs/model-files.md) instead of a named scenario.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Cells per state axis, `a,b,…` (overrides the scenario's grid).
    #[arg(long, value_parser = common::parse_count_list, allow_hyphen_values = true)]
    pub cells: Option<Counts>,
    /// How the paper's N(·|0, c) is read (intersection; default: variance, or the file's).
    #[arg(long, value_parser = common::parse_reading)]
    pub reading: Option<NoiseReading>,
    /// Transition probabilities: `exact` cell integrals (error ±h/2) or the reference
    /// toolbox's `compatible` snapped-mean kernels (error ±h).
    #[arg(long)]
    pub gridding: Option<String>,
    /// Which region faces move by ε when labelling cells: `all-faces` or `interior`
    /// (intersection).
    #[arg(long)]
    pub labels: Option<String>,
    /// The output error ε of the relation (labels and the best-in-ε initial cell).
    #[arg(long, value_parser = common::parse_nonnegative, allow_hyphen_values = true)]
    pub eps: Option<f64>,
    /// δ subtracted in every backup: `none`, `computed` (intersection: δ₁ + δ₂ + δ₃; model
    /// files: δ of the gridding relation) or `const:X`.
    #[arg(long, allow_hyphen_values = true)]
    pub delta: Option<String>,
    /// The norm of Theorem 2's offset in δ₂ (intersection, `--delta computed`):
    /// `mahalanobis` (sound), `euclidean` or `appendix` (the paper's formulas, comparison).
    #[arg(long, default_value = "mahalanobis")]
    pub delta2_norm: relations::ambiguity::DeltaNorm,
    /// Initial abstract state: `containing` cell or `best-in-eps` (value-maximising within ε).
    #[arg(long)]
    pub initial: Option<String>,
    /// How the refined controller follows the abstraction after the first step: `coupled`
    /// (the gridding relation's coupling; the proved default) or `per-step` (the best related
    /// cell again at every step; NOT a guarantee). Recorded in `--save`.
    #[arg(long)]
    pub refinement: Option<String>,
    /// The reach by which ε-labels grow and shrink regions per axis: `relation` (the
    /// relation's ellipsoid, ε √((D⁻¹)_ii), when δ is computed; default) or `epsilon` (the
    /// ε box; sound, looser).
    #[arg(long)]
    pub label_reach: Option<String>,
    /// How the first DFA step reads an initial state: `concrete` (its own letter; default) or
    /// `worst` (the worst letter under ε at the initial cell; sound, looser).
    #[arg(long)]
    pub first_letter: Option<String>,
    /// Intersection: extend the grid by this many cells beyond every face of the proxy
    /// domain (the states beyond P_S become unsafe cells instead of lost mass).
    #[arg(long, default_value = "0")]
    pub grid_margin: usize,
    /// A fixed number of sweeps (the reference tutorials use 60) instead of a threshold.
    #[arg(long, value_parser = common::parse_sweeps, allow_hyphen_values = true)]
    pub sweeps: Option<usize>,
    /// Convergence threshold on the sup-norm change of a sweep.
    #[arg(long, value_parser = common::parse_nonnegative, allow_hyphen_values = true)]
    pub threshold: Option<f64>,
    /// Sweep cap when iterating to the threshold (reaching it is reported, never silent).
    #[arg(long, value_parser = common::parse_sweeps, allow_hyphen_values = true)]
    pub max_sweeps: Option<usize>,
    /// Also compute an upper bound (interval iteration).
    #[arg(long)]
    pub upper_bound: bool,
    /// Memory limit of the operator and synthesis, in GiB (checked before allocating).
    #[arg(long, default_value = "8", value_parser = common::parse_gib, allow_hyphen_values = true)]
    pub memory_limit_gib: f64,
    /// The arithmetic of the operator and the value iteration: `f64` (default) or `f32`
    /// (half the memory of the value arrays; every rounding taken the safe way,
    /// docs/soundness.md §8, "Single precision"; the intersection only).
    #[arg(long, default_value = "f64", value_parser = common::parse_precision)]
    pub precision: gmdp_core::Precision,
    /// Write the value field, the policy and grid metadata into this folder.
    #[arg(long)]
    pub save: Option<PathBuf>,
    /// Allow `--save` and `--checkpoint` to write into existing, non-empty folders.
    #[arg(long)]
    pub force: bool,
    /// Write checkpoints of the value iteration into this folder.
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    /// Sweeps between checkpoints.
    #[arg(long, default_value = "25", value_parser = common::parse_sweeps, requires = "checkpoint", allow_hyphen_values = true)]
    pub checkpoint_every: usize,
    /// Continue from the checkpoint in `--checkpoint DIR`.
    #[arg(long, requires = "checkpoint")]
    pub resume: bool,
    /// Drop the file's reproduction quirks (`abstraction.quirk_grid_std_devs`): the sound
    /// abstraction.
    #[arg(long)]
    pub ignore_quirks: bool,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
    /// Run the value iteration over MPI ranks (`mpirun -np P surrogate synth …
    /// --distributed`, the intersection with exact gridding; a binary built with the
    /// feature `mpi`): rank 0 writes the output, bitwise that of one process
    /// (docs/scaling.md).
    #[arg(long)]
    pub distributed: bool,
}

impl Args {
    /// Arguments with every option unset (for programmatic use and tests).
    pub fn for_source(scenario: Option<&str>, model: Option<&Path>) -> Self {
        Self {
            scenario: scenario.map(str::to_string),
            model: model.map(Path::to_path_buf),
            cells: None,
            reading: None,
            gridding: None,
            labels: None,
            eps: None,
            delta: None,
            delta2_norm: relations::ambiguity::DeltaNorm::Mahalanobis,
            initial: None,
            refinement: None,
            label_reach: None,
            first_letter: None,
            grid_margin: 0,
            sweeps: None,
            threshold: None,
            max_sweeps: None,
            upper_bound: false,
            memory_limit_gib: 8.0,
            precision: gmdp_core::Precision::F64,
            save: None,
            force: false,
            checkpoint: None,
            checkpoint_every: 25,
            resume: false,
            ignore_quirks: false,
            json: true,
            distributed: false,
        }
    }
}

/// Parses `--initial`.
pub fn parse_initial(text: &str) -> anyhow::Result<CellChoice> {
    parse_cell_choice(text).map_err(|e| bad_input(format!("--initial: {e}")))
}

/// Parses `--delta`.
pub fn parse_delta(text: &str) -> anyhow::Result<DeltaSource> {
    DeltaSource::parse(text).map_err(|e| bad_input(format!("--delta: {e}")))
}

fn memory_limit(gib: f64) -> MemoryLimit {
    MemoryLimit::gib(gib)
}

/// What [`prepare_outputs`] sets up before any work.
pub(crate) struct Outputs {
    /// The staging folder of `--save` (created now, so an unwritable place fails early).
    pub(crate) stage: Option<Staging>,
    /// The state to resume from (`--resume`), checked.
    pub(crate) resume: Option<SynthState>,
}

/// Checks `--save` and `--checkpoint` before any work (both must be writable: the save's
/// staging folder is created and the checkpoint folder probed), and reads and checks the
/// state to resume from against the sweep cap of `stopping`.
pub(crate) fn prepare_outputs(
    args: &Args,
    fingerprint: &str,
    stopping: Stopping,
) -> anyhow::Result<Outputs> {
    if let Some(dir) = &args.save
        && args.checkpoint.as_deref() == Some(dir.as_path())
    {
        return Err(bad_input("--save and --checkpoint must name different folders"));
    }
    // A distributed run's checkpoints are per rank (`distributed::prepare_checkpoints`).
    let resume = match args.checkpoint.as_ref().filter(|_| !args.distributed) {
        Some(dir) => {
            let cap = match stopping {
                Stopping::Sweeps(n) => n,
                Stopping::Converge { max_sweeps, .. } => max_sweeps,
            };
            if !args.resume {
                checkpoint::probe_writable(dir)?;
            }
            let state = checkpoint::prepare(dir, args.resume, args.force, fingerprint, cap)?;
            if args.resume {
                checkpoint::probe_writable(dir)?;
            }
            state
        }
        None => None,
    };
    let stage = match &args.save {
        Some(dir) => Some(Staging::prepare(dir, "--save", args.force)?),
        None => None,
    };
    Ok(Outputs { stage, resume })
}

/// A resume state that does not fit the run is the user's input (exit code 2), named with
/// the checkpoint file.
pub(crate) fn resume_error(args: &Args, e: PipelineError) -> anyhow::Error {
    match (&e, &args.checkpoint) {
        (
            PipelineError::Synth { source: source @ synth::SynthError::BadResume { .. }, .. },
            Some(dir),
        ) => bad_input(format!("--resume: {}: {source}", checkpoint::state_path(dir).display())),
        _ => e.into(),
    }
}

/// The observer of a run: counts the sweeps this process does and takes checkpoints when
/// asked for.
pub struct Progress {
    writer: Option<CheckpointWriter>,
    /// Sweeps done by this process (both bounds).
    pub sweeps: usize,
}

impl Observer for Progress {
    fn on_sweep(&mut self, event: &synth::SweepEvent) {
        self.sweeps += 1;
        if let Some(w) = &mut self.writer {
            w.on_sweep(event);
        }
    }

    fn checkpoint_every(&self) -> Option<usize> {
        self.writer.as_ref().and_then(|w| w.checkpoint_every())
    }

    fn on_checkpoint(&mut self, checkpoint: &synth::Checkpoint<'_>) -> Result<(), String> {
        match &mut self.writer {
            Some(w) => w.on_checkpoint(checkpoint),
            None => Ok(()),
        }
    }
}

pub(crate) fn observer(args: &Args, fingerprint: &str) -> anyhow::Result<Progress> {
    // A distributed run's checkpoints are written by each rank (`distributed::synthesize`).
    let writer = match args.checkpoint.as_ref().filter(|_| !args.distributed) {
        Some(dir) => {
            Some(CheckpointWriter::new(dir, args.checkpoint_every, fingerprint.to_string())?)
        }
        None => None,
    };
    Ok(Progress { writer, sweeps: 0 })
}

/// Sweeps (both bounds) a resume state had done.
fn sweeps_done(state: &SynthState) -> usize {
    let own: usize = state.reports.iter().map(|r| r.sweeps).sum::<usize>() + state.sweep;
    own + state.lower.as_ref().map_or(0, |(_, r)| r.iter().map(|r| r.sweeps).sum())
}

/// Runs `surrogate synth`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let source = registry::resolve(args.scenario.as_deref(), args.model.as_deref())?;
    if args.distributed && !matches!(source, Source::Intersection(_)) {
        return Err(bad_input("--distributed: the intersection (--scenario intersection) only"));
    }
    match source {
        Source::Intersection(file) => run_intersection(&args, file.as_deref()),
        Source::Contract(file) => contract::synth(&args, &file),
        Source::Linear { file, text } => {
            let (summary, _) = run_model(&args, &file, &text)?;
            if args.json {
                out(serde_json::to_string(&summary)?);
            } else {
                print_model_summary(&summary);
            }
            Ok(())
        }
    }
}

/// The model-file overrides of the command line.
pub fn model_overrides(args: &Args, file: &ModelFile) -> anyhow::Result<Overrides> {
    if args.precision != gmdp_core::Precision::F64 {
        return Err(bad_input(format!(
            "--precision {}: model files ({}) run in f64 only; single precision is implemented for --scenario intersection",
            args.precision.as_str(),
            file.origin
        )));
    }
    if args.reading.is_some() {
        return Err(bad_input(format!(
            "--reading: applies to the intersection case study; the model file {} names its noise convention (std_devs, variances or cov)",
            file.origin
        )));
    }
    if args.labels.is_some() {
        return Err(bad_input(format!(
            "--labels: set abstraction.labels in the model file {} instead",
            file.origin
        )));
    }
    if args.grid_margin != 0 {
        return Err(bad_input("--grid-margin: applies to the intersection case study"));
    }
    let gridding = super::common::parse_gridding_arg(args.gridding.as_deref())?;
    let initial_cell = args.initial.as_deref().map(parse_initial).transpose()?;
    if let Some(t) = args.threshold
        && !(t > 0.0 && t < 1.0)
    {
        return Err(bad_input(format!("--threshold: must lie in (0, 1), got {t}")));
    }
    Ok(Overrides {
        cells: args.cells.clone(),
        gridding,
        epsilon: args.eps,
        delta: args.delta.as_deref().map(parse_delta).transpose()?,
        sweeps: args.sweeps,
        threshold: args.threshold,
        max_sweeps: args.max_sweeps,
        initial_cell,
        ignore_quirks: args.ignore_quirks,
        upper_bound: args.upper_bound,
        refinement: args.refinement.as_deref().map(soundness::parse_refinement).transpose()?,
        label_reach: args.label_reach.as_deref().map(soundness::parse_reach).transpose()?,
        first_letter: args
            .first_letter
            .as_deref()
            .map(soundness::parse_first_letter)
            .transpose()?,
    })
}

/// The checkpoint fingerprint of a model-file run: the file's text and the settings.
pub fn model_fingerprint(text: &str, settings: &Settings) -> String {
    format!("model {} | {}", saved::fingerprint(text.as_bytes()), settings.fingerprint())
}

fn value_json(v: Option<synth::InitialValue>) -> Value {
    v.map_or(Value::Null, |v| json!(v.value))
}

/// The JSON summary of a model-file run (public keys first).
pub fn model_summary(
    file: &ModelFile,
    run: &Run,
    args: &Args,
    resumed: bool,
    wall_s: f64,
) -> Value {
    let s = &run.settings;
    let inputs = run.abstraction.inputs.points();
    let chosen: Vec<Value> =
        run.initial.iter().map(|i| value_json(i.under(s.initial_cell))).collect();
    let containing: Vec<Value> = run.initial.iter().map(|i| value_json(i.containing)).collect();
    let best: Vec<Value> = run.initial.iter().map(|i| value_json(i.best_in_eps)).collect();
    let first_input: Vec<Value> = run
        .initial
        .iter()
        .map(|i| match i.under(s.initial_cell).and_then(|v| v.input) {
            Some(u) => json!(inputs[u.index()]),
            None => Value::Null,
        })
        .collect();
    let initial_states: Vec<Value> = run
        .initial
        .iter()
        .map(|i| {
            let v = i.under(s.initial_cell);
            json!({
                "name": i.name,
                "x0": i.x0,
                "p_robust": value_json(v),
                "p_containing": value_json(i.containing),
                "p_best_in_eps": value_json(i.best_in_eps),
                "cell": v.and_then(|v| v.cell).map(|c| c.index()),
                "cell_centre": v.and_then(|v| v.cell).map(|c| case_chain::centre_of(&run.abstraction.grid, c)),
                "dfa_state": v.map(|v| v.dfa_state.index()),
                "first_input": v.and_then(|v| v.input).map(|u| inputs[u.index()].clone()),
                "p_upper": i.upper,
            })
        })
        .collect();
    let relation = run.delta.relation.as_ref().map(|r| {
        json!({
            "delta": r.delta,
            "r": r.r,
            "route": r.route.name(),
            "verified": r.verification.verified,
            "invariance_ratio": r.verification.invariance_ratio,
            "output_margin": r.verification.output_margin,
            "lambda": r.lambda,
            "D": linear::matrix_rows(&r.d),
            "G": linear::matrix_rows(&r.g),
        })
    });
    let sccs = sccs_json(&run.synthesis.lower_sccs);
    let mut voids = s.voids();
    if s.conventions.refinement == RefinementKind::Coupled && run.delta.relation.is_none() {
        voids.push("coupled refinement without a computed relation: the controller re-selects its cell at every step".into());
    }
    let regions: Vec<Value> = run
        .abstraction
        .labels
        .region_status()
        .iter()
        .map(|r| json!({ "name": r.name, "never_certain": r.never_certain, "never_excluded": r.never_excluded }))
        .collect();
    let mut summary = json!({
        "delta": run.delta.delta,
        "p_robust": chosen,
        "sweeps": run.synthesis.sweeps,
        "residual": run.synthesis.stop.residual(),
        "stop_reason": run.synthesis.stop.as_str(),
        "wall_s": wall_s,
        "p_robust_by_initial": { "containing": containing, "best-in-eps": best },
        "first_input": first_input,
        "delta_source": s.delta.name(),
        "relation": relation,
        "guarantee": voids.is_empty(),
        "not_a_guarantee": voids,
        "conventions": s.conventions.json(),
        "label_reach": run.abstraction.labels.reach(),
        "regions": regions,
        "notes": s.notes,
        "quirk_grid_std_devs": s.quirk_grid_std_devs,
        "scenario": file.name,
        "model_file": file.origin,
        "gridding": s.gridding.name(),
        "truncation": s.truncation,
        "route": run.abstraction.route,
        "cells": run.abstraction.grid.counts(),
        "n_cells": run.abstraction.grid.n_cells(),
        "n_inputs": inputs.len(),
        "eps": s.epsilon,
        "initial": s.initial_cell.as_str(),
        "initial_ball": if run.delta.relation.is_some() { "relation ellipsoid ‖x − x̂‖_D ≤ ε" } else { "Euclidean ball ‖x − x̂‖ ≤ ε" },
        "formula": match &file.spec { SpecSource::Formula(f) => json!(f), SpecSource::Dfa(_) => Value::Null },
        "dfa_states": run.dfa.n_states(),
        "propositions": run.dfa.propositions(),
        "initial_states": initial_states,
        "p_upper": if s.upper_bound { json!(run.initial.iter().map(|i| i.upper).collect::<Vec<_>>()) } else { Value::Null },
        "memory_bytes": run.abstraction.memory.total(),
        "build_s": run.timings.build_s,
        "relation_s": run.timings.relation_s,
        "synth_s": run.timings.synth_s,
        "sccs": sccs,
        "resumed": resumed,
        "checkpoint": args.checkpoint.as_ref().map(|d| d.display().to_string()),
        "saved": args.save.as_ref().map(|d| d.display().to_string()),
    });
    summary["precision"] = json!("f64");
    summary
}

/// Runs the pipeline of a model file with the command line's overrides, saves when asked,
/// and returns the JSON summary with the run.
pub fn run_model(args: &Args, file: &ModelFile, text: &str) -> anyhow::Result<(Value, Run)> {
    let start = Instant::now();
    let overrides = model_overrides(args, file)?;
    let settings = Settings::resolve(file, &overrides)?;
    let fingerprint = model_fingerprint(text, &settings);
    let Outputs { stage, resume } = prepare_outputs(args, &fingerprint, settings.stopping)?;
    let resumed_at = resume.as_ref().map(sweeps_done);
    let mut obs = observer(args, &fingerprint)?;
    let run = linear::run(file, settings, memory_limit(args.memory_limit_gib), &mut obs, resume)
        .map_err(|e| resume_error(args, e))?;
    let mut summary =
        model_summary(file, &run, args, resumed_at.is_some(), start.elapsed().as_secs_f64());
    let obj = summary.as_object_mut().expect("object");
    obj.insert("resumed_at_sweep".into(), json!(resumed_at));
    obj.insert("sweeps_this_run".into(), json!(obs.sweeps));
    obj.insert("checkpoints_written".into(), json!(obs.writer.as_ref().map(|w| w.written)));
    if let (Some(dir), Some(stage)) = (&args.save, stage) {
        linear::saved::save(stage, file, text, &run, &summary)
            .with_context(|| format!("--save {}", dir.display()))?;
    }
    Ok((summary, run))
}

fn fmt_p(v: &Value) -> String {
    v.as_f64().map_or("none (no related cell)".into(), |p| format!("{p:.4}"))
}

fn print_model_summary(v: &Value) {
    let relation = match &v["relation"] {
        Value::Null => String::new(),
        r => format!(
            ", {} r = {:.4}, verified {}",
            r["route"].as_str().unwrap_or("?"),
            r["r"].as_f64().unwrap_or(f64::NAN),
            r["verified"]
        ),
    };
    out(format!(
        "scenario {} ({}) | gridding {} | ε {} | δ {:.6} ({}{}) | initial {}",
        v["scenario"].as_str().unwrap_or("?"),
        v["model_file"].as_str().unwrap_or("?"),
        v["gridding"].as_str().unwrap_or("?"),
        v["eps"],
        v["delta"].as_f64().unwrap_or(f64::NAN),
        v["delta_source"].as_str().unwrap_or("?"),
        relation,
        v["initial"].as_str().unwrap_or("?"),
    ));
    out(format!(
        "labels {} (reach {} {}) | first letter {} | refinement {}",
        v["conventions"]["labels"].as_str().unwrap_or("?"),
        v["conventions"]["label_reach"].as_str().unwrap_or("?"),
        v["label_reach"],
        v["conventions"]["first_letter"].as_str().unwrap_or("?"),
        v["conventions"]["refinement"].as_str().unwrap_or("?"),
    ));
    out(format!(
        "grid {} = {} cells × {} inputs ({} operator) | {} sweeps, {} (residual {:.3e}) | build {:.2} s, relation {:.2} s, synthesis {:.2} s",
        v["cells"],
        v["n_cells"],
        v["n_inputs"],
        v["route"].as_str().unwrap_or("?"),
        v["sweeps"],
        v["stop_reason"].as_str().unwrap_or("?"),
        v["residual"].as_f64().unwrap_or(f64::NAN),
        v["build_s"].as_f64().unwrap_or(f64::NAN),
        v["relation_s"].as_f64().unwrap_or(f64::NAN),
        v["synth_s"].as_f64().unwrap_or(f64::NAN),
    ));
    for s in v["initial_states"].as_array().into_iter().flatten() {
        out(format!(
            "{} {}: p_robust {} (containing {}, best-in-ε {}) | first input {}",
            s["name"].as_str().unwrap_or("?"),
            s["x0"],
            fmt_p(&s["p_robust"]),
            fmt_p(&s["p_containing"]),
            fmt_p(&s["p_best_in_eps"]),
            if s["first_input"].is_null() {
                "none (decided)".to_string()
            } else {
                s["first_input"].to_string()
            },
        ));
    }
    if v["guarantee"] == json!(true) {
        out(
            "guarantee: the bounds hold for the continuous model under the refined controller (docs/soundness.md)",
        );
    }
    for r in v["not_a_guarantee"].as_array().into_iter().flatten() {
        out(format!("NOT A GUARANTEE: {}", r.as_str().unwrap_or("")));
    }
    for n in v["notes"].as_array().into_iter().flatten() {
        out(format!("note: {}", n.as_str().unwrap_or("")));
    }
    if v["resumed"] == json!(true) {
        out(format!("resumed from the checkpoint in {}", v["checkpoint"].as_str().unwrap_or("?")));
    }
    if let Some(dir) = v["saved"].as_str() {
        out(format!("saved to {dir} (report: {dir}/report.md)"));
    }
}

/// The intersection's settings: the command line over the file's (or the built-in defaults).
struct IntersectionOpts {
    case: Intersection,
    label: String,
    cells: Option<Vec<usize>>,
    gridding: Gridding,
    eps: f64,
    delta: DeltaSource,
    initial: CellChoice,
    stopping: Stopping,
    conventions: Conventions,
}

/// The soundness conventions of the command line (label faces from `labels`, the others from
/// their flags; defaults: the sound ones).
pub(crate) fn conventions_of(args: &Args, labels: LabelFaces) -> anyhow::Result<Conventions> {
    let mut c = Conventions::SOUND;
    c.faces = labels;
    if let Some(r) = args.refinement.as_deref() {
        c.refinement = soundness::parse_refinement(r)?;
    }
    if let Some(r) = args.label_reach.as_deref() {
        c.reach = soundness::parse_reach(r)?;
    }
    if let Some(f) = args.first_letter.as_deref() {
        c.first_letter = soundness::parse_first_letter(f)?;
    }
    Ok(c)
}

fn intersection_opts(
    args: &Args,
    file: Option<&IntersectionFile>,
) -> anyhow::Result<IntersectionOpts> {
    if args.ignore_quirks {
        return Err(bad_input("--ignore-quirks: the intersection has no reproduction quirks"));
    }
    let reading = args.reading.or(file.map(|f| f.reading)).unwrap_or(NoiseReading::Variance);
    let case = match file {
        Some(f) => Intersection::new(f.params.clone(), reading),
        None => Intersection::builtin(reading),
    };
    let labels = match args.labels.as_deref() {
        Some(word) => soundness::parse_faces(word)?,
        None => file.map_or(LabelFaces::All, |f| f.labels),
    };
    let delta = match args.delta.as_deref() {
        Some(d) => parse_delta(d)?,
        None => file.map_or(DeltaSource::Computed, |f| f.delta),
    };
    let initial = match args.initial.as_deref() {
        Some(i) => parse_initial(i)?,
        None => file.map_or(CellChoice::BestInEps, |f| f.initial_cell),
    };
    let threshold = args.threshold.or(file.map(|f| f.threshold)).unwrap_or(1e-6);
    let max_sweeps = args.max_sweeps.or(file.map(|f| f.max_sweeps)).unwrap_or(10_000);
    let fixed = match args.sweeps {
        Some(n) => Some(n),
        None if args.threshold.is_some() || args.max_sweeps.is_some() => None,
        None => file.and_then(|f| f.fixed_sweeps),
    };
    let stopping = match fixed {
        Some(n) => Stopping::Sweeps(n),
        None => Stopping::Converge { threshold, max_sweeps },
    };
    let conventions = conventions_of(args, labels)?;
    let gridding = match args.gridding.as_deref() {
        Some(word) => common::parse_gridding(word)?,
        None => file.map_or(Gridding::Exact, |f| f.gridding),
    };
    Ok(IntersectionOpts {
        case,
        label: file.map_or("intersection".to_string(), |f| f.name.clone()),
        cells: args.cells.clone().or(file.map(|f| f.cells.clone())),
        gridding,
        eps: args.eps.or(file.map(|f| f.epsilon)).unwrap_or(0.2),
        delta,
        initial,
        stopping,
        conventions,
    })
}

fn run_intersection(args: &Args, file: Option<&IntersectionFile>) -> anyhow::Result<()> {
    intersection_chain(args, file, None).map(|_| ())
}

/// What [`intersection_run`] returns: the `--json` object and the run's pieces.
pub struct IntersectionRun {
    /// The JSON object `synth --json` prints.
    pub summary: Value,
    /// The case study with its parameters and noise reading.
    pub case: Intersection,
    /// The abstraction, δ and the relation.
    pub prepared: case_chain::Prepared,
    /// The specification automaton.
    pub dfa: synth::Dfa,
    /// The value iteration's outcome.
    pub result: Synthesis,
}

/// `surrogate synth` on the intersection without printing (for the Python package): the
/// summary that `--json` prints and the run; `hook` sees every sweep (and may stop the run
/// from its checkpoint hook; `--checkpoint` takes precedence over its cadence).
pub fn intersection_run(
    args: &Args,
    file: Option<&IntersectionFile>,
    hook: &mut dyn Observer,
) -> anyhow::Result<IntersectionRun> {
    intersection_chain(args, file, Some(hook))?
        .ok_or_else(|| anyhow::anyhow!("internal: the intersection run returned nothing"))
}

/// The command line's observer followed by an optional hook.
pub(crate) struct Hooked<'a, 'h> {
    pub(crate) progress: &'a mut Progress,
    pub(crate) hook: Option<&'a mut (dyn Observer + 'h)>,
}

impl Observer for Hooked<'_, '_> {
    fn on_sweep(&mut self, event: &synth::SweepEvent) {
        self.progress.on_sweep(event);
        if let Some(h) = &mut self.hook {
            h.on_sweep(event);
        }
    }

    fn checkpoint_every(&self) -> Option<usize> {
        self.progress
            .checkpoint_every()
            .or_else(|| self.hook.as_ref().and_then(|h| h.checkpoint_every()))
    }

    fn on_checkpoint(&mut self, checkpoint: &synth::Checkpoint<'_>) -> Result<(), String> {
        if let Some(h) = &mut self.hook {
            h.on_checkpoint(checkpoint)?;
        }
        self.progress.on_checkpoint(checkpoint)
    }
}

fn intersection_chain(
    args: &Args,
    file: Option<&IntersectionFile>,
    hook: Option<&mut dyn Observer>,
) -> anyhow::Result<Option<IntersectionRun>> {
    let start = Instant::now();
    let want_run = hook.is_some();
    // MPI first (every rank runs this function); the other ranks write nothing.
    let session = if args.distributed {
        distributed::check_args(args)?;
        Some(distributed::Session::start()?)
    } else {
        None
    };
    let root = session.as_ref().is_none_or(|s| s.rank() == 0);
    let o = intersection_opts(args, file)?;
    if session.is_some() && !matches!(o.gridding, Gridding::Exact) {
        return Err(bad_input("--distributed: exact gridding only (drop --gridding compatible)"));
    }
    let case = &o.case;
    let choice = o.initial;
    let delta_choice = o.delta;
    let conv = o.conventions;
    let counts = o.cells.clone().unwrap_or_else(|| case_chain::DEFAULT_CELLS.to_vec());
    if counts.len() != 4 {
        return Err(bad_input(format!(
            "--cells: the intersection proxy has 4 axes (v_A, s_A, v_S, s_S), got {} count(s)",
            counts.len()
        )));
    }
    let settings = CaseSettings {
        counts,
        margin: args.grid_margin,
        gridding: o.gridding,
        epsilon: o.eps,
        relation_epsilon: o.eps,
        delta: delta_choice,
        delta2_norm: args.delta2_norm,
        conventions: conv,
        memory_limit_gib: args.memory_limit_gib,
        precision: args.precision,
    };
    if args.precision != gmdp_core::Precision::F64 && args.checkpoint.is_some() {
        return Err(bad_input(format!(
            "--precision {}: checkpoints are written in f64; drop --checkpoint or use --precision f64",
            args.precision.as_str()
        )));
    }
    let config =
        SynthConfig { stopping: o.stopping, upper_bound: args.upper_bound, par: Par::Rayon };
    let gridding = o.gridding.name();
    let labels = soundness::faces_name(conv.faces);
    let fingerprint = format!(
        "intersection {} | params {} | reading {} | cells {:?} | margin {} | gridding {} | labels {} | reach {} | eps {:e} | delta {} | delta2 {} | {:?} | upper {}",
        o.label,
        saved::fingerprint(format!("{:?}", case.params()).as_bytes()),
        case.reading().as_str(),
        settings.counts,
        settings.margin,
        gridding,
        labels,
        conv.reach.as_str(),
        o.eps,
        delta_choice.name(),
        args.delta2_norm.as_str(),
        o.stopping,
        args.upper_bound
    );
    let fingerprint = match args.precision {
        gmdp_core::Precision::F64 => fingerprint,
        p => format!("{fingerprint} | precision {}", p.as_str()),
    };
    // Per-rank checkpoints: every rank checks the folder (and reads its file on --resume)
    // together with the others, so that a refusal reaches every rank.
    let rank_checkpoints = match &session {
        Some(session) => distributed::prepare_checkpoints(session, args, &fingerprint, o.stopping)?,
        None => None,
    };
    let outputs = if root {
        prepare_outputs(args, &fingerprint, o.stopping)
    } else {
        Ok(Outputs { stage: None, resume: None })
    };
    // Rank 0 alone checks `--save`: its refusal is shared so no rank waits for it.
    let Outputs { stage, resume } = match &session {
        Some(session) => distributed::share_root_verdict(session, outputs)?,
        None => outputs?,
    };
    let rank_resume = rank_checkpoints.as_ref().and_then(|p| p.resume.as_ref());
    let resumed = resume.is_some() || rank_resume.is_some();
    let resumed_at = resume.as_ref().or(rank_resume.map(|r| &r.state)).map(sweeps_done);
    let mut obs = observer(args, &fingerprint)?;
    // The automaton first: a formula whose automaton is too large is refused before the
    // abstraction is built.
    let formula = case.params().spec.formula.clone();
    let dfa = case_chain::automaton(case).map_err(|e| {
        bad_input(format!(
            "{}: spec.formula: '{formula}': {e}",
            file.map_or("data/intersection.toml", |f| f.origin.as_str())
        ))
    })?;
    // The chain: the gridding relation (its ellipsoid gives the labels' reach and the
    // coupling), the abstraction, δ lifted to the cells, the relation's ball.
    let prepared = case_chain::prepare(case, &settings)?;
    let abs = &prepared.abstraction;
    let build_s = start.elapsed().as_secs_f64();
    let memory_bytes = prepared.synthesis_memory_bytes(&dfa, args.upper_bound);
    // What the process holds already (the labelling, δ's tables, the relation's solver, the
    // binary itself) plus what the synthesis will allocate: the peak to expect.
    let resident_bytes = report::manifest::resident_bytes();
    let peak_estimate_bytes = report::manifest::peak_estimate_bytes(memory_bytes);
    let limit_bytes = (args.memory_limit_gib * (1u64 << 30) as f64) as u64;
    if memory_bytes > limit_bytes {
        return Err(bad_input(format!(
            "synthesis needs about {memory_bytes} bytes ({:.2} GiB) beyond the labelling, over the limit of {limit_bytes} bytes (--memory-limit-gib {})",
            memory_bytes as f64 / (1u64 << 30) as f64,
            args.memory_limit_gib
        )));
    }
    let t_synth = Instant::now();
    let mut dist_json = Value::Null;
    let result: Synthesis = match &session {
        None => case_chain::synthesize(
            &prepared,
            &abs.labels,
            &dfa,
            prepared.delta.as_ref(),
            &config,
            &mut Hooked { progress: &mut obs, hook },
            resume,
        )
        .map_err(|e| resume_error(args, e))?,
        Some(session) => {
            let Some(op) = abs
                .operator
                .as_f64()
                .and_then(|o| o.as_any())
                .and_then(|a| a.downcast_ref::<abstraction::ExactOperator>())
            else {
                return Err(bad_input(
                    "--distributed: needs the exact tensor operator (exact gridding, f64)",
                ));
            };
            let (synthesis, json) = distributed::synthesize(
                session,
                op,
                &abs.labels,
                &dfa,
                prepared.delta.as_ref(),
                &config,
                &mut obs,
                args,
                &fingerprint,
                rank_checkpoints,
            )?;
            dist_json = json;
            match synthesis {
                Some(s) => s,
                // Not rank 0: its part is done.
                None => return Ok(None),
            }
        }
    };
    let synth_s = t_synth.elapsed().as_secs_f64();

    // Best-in-ε looks only at related cells: the relation's D-ellipsoid when δ is computed.
    let value_at = |values: &synth::ValueField, c: CellChoice, x0: &[f64]| {
        case_chain::value_at(
            case,
            &prepared,
            &abs.labels,
            &dfa,
            values,
            &result.policy,
            conv.first_letter,
            c,
            x0,
        )
    };
    let inputs = abs.inputs.points();
    let mut initial_states = Vec::new();
    let mut p_robust = Vec::new();
    let mut p_upper = Vec::new();
    let mut first_input = Vec::new();
    for s in &case.params().initial_states {
        let iv = value_at(&result.lower, choice, &s.proxy);
        let up = result.upper.as_ref().and_then(|u| value_at(u, choice, &s.proxy));
        let u = iv.and_then(|v| v.input).map(|i| inputs[i.index()].clone());
        let cell = iv.and_then(|v| v.cell);
        p_robust.push(iv.map(|v| v.value));
        p_upper.push(up.map(|v| v.value));
        first_input.push(u.as_ref().map(|u| u[0]));
        initial_states.push(json!({
            "name": s.name,
            "x0": s.proxy,
            "cell": cell.map(|c| c.index()),
            "cell_centre": cell.map(|c| case_chain::centre_of(&abs.grid, c)),
            "p_robust": iv.map(|v| v.value),
            "p_upper": up.map(|v| v.value),
            "dfa_state": iv.map(|v| v.dfa_state.index()),
            "first_input": u,
        }));
    }
    // Both initial-cell conventions, for reports (`p_robust` follows `--initial`).
    let mut by_convention = serde_json::Map::new();
    for c in [CellChoice::Containing, CellChoice::BestInEps] {
        let values: Vec<Option<f64>> = case
            .params()
            .initial_states
            .iter()
            .map(|s| value_at(&result.lower, c, &s.proxy).map(|v| v.value))
            .collect();
        by_convention.insert(c.as_str().to_string(), json!(values));
    }
    // The guarantee: computed δ with a verified relation and the sound conventions.
    let mut voids = conv.voids();
    match (&delta_choice, &prepared.relation) {
        (DeltaSource::Computed, Some(rel)) if rel.verification.verified => {}
        (DeltaSource::Computed, _) => voids.push("the gridding relation did not verify".into()),
        _ => voids.push(format!(
            "δ = {}: not the relations' δ, nothing transfers to the concrete system",
            delta_choice.name()
        )),
    }
    if delta_choice == DeltaSource::Computed {
        let field = scenarios::intersection::deltas::delta2_field(case, args.delta2_norm, None)?;
        voids.extend(crate::contract::delta2_norm_void(args.delta2_norm, field.cov()));
    }
    let coupled = prepared.coupling_a_bar.is_some();
    if conv.refinement == RefinementKind::Coupled && !coupled {
        voids.push(
            "coupled refinement without a computed relation: the controller falls back to per-step"
                .into(),
        );
    }
    let guarantee = voids.is_empty();
    let vanishing: Vec<Value> = regions_json(&abs.labels);
    let sccs = sccs_json(&result.lower_sccs);
    let label_reach: Vec<f64> = prepared.reach.clone().unwrap_or_else(|| vec![o.eps; 4]);
    let delta = prepared.delta.as_ref();
    let settings_json = json!({
        "reading": case.reading().as_str(),
        "gridding": gridding,
        "labels": labels,
        "label_reach": conv.reach.as_str(),
        "label_reach_values": label_reach,
        "first_letter": conv.first_letter.as_str(),
        "refinement": if coupled { conv.refinement.as_str() } else { "per-step" },
        "eps": o.eps,
        "delta": delta_choice.name(),
        "delta_parts": prepared.delta_parts,
        "initial": choice.as_str(),
        "delta_range": [delta.min(), delta.max()],
        "guarantee": guarantee,
        "not_a_guarantee": voids,
    });
    // f64 headers stay as they were; an f32 run says so.
    let mut settings_json = settings_json;
    if abs.operator.precision() != gmdp_core::Precision::F64 {
        settings_json["precision"] = json!(abs.operator.precision().as_str());
    }
    if let (Some(dir), Some(stage)) = (&args.save, stage) {
        let info = SaveInfo { scenario: o.label.clone(), settings: settings_json.clone() };
        case_chain::save(stage, case, &info, &prepared, &dfa, &result)
            .with_context(|| format!("--save {}", dir.display()))?;
    }
    let wall_s = start.elapsed().as_secs_f64();
    if args.json || want_run {
        let mut v = json!({
            "p_robust": p_robust,
            "first_input": first_input,
            "sweeps": result.sweeps,
            "residual": result.stop.residual(),
            "stop_reason": result.stop.as_str(),
            "delta_range": [delta.min(), delta.max()],
            "wall_s": wall_s,
            "delta_parts": prepared.delta_parts,
            "p_robust_by_initial": by_convention,
            "guarantee": guarantee,
            "not_a_guarantee": voids,
            "conventions": conv.json(),
            "label_reach": label_reach,
            "regions": vanishing,
            "scenario": o.label,
            "precision": abs.operator.precision().as_str(),
            "model_file": file.map(|f| f.origin.clone()),
            "reading": case.reading().as_str(),
            "gridding": gridding,
            "labels": labels,
            "eps": o.eps,
            "delta": delta_choice.name(),
            "initial": choice.as_str(),
            "cells": abs.grid.counts(),
            "grid_margin": settings.margin,
            "n_cells": abs.grid.n_cells(),
            "n_inputs": inputs.len(),
            "formula": formula,
            "propositions": dfa.propositions(),
            "initial_states": initial_states,
            "p_upper": if args.upper_bound { json!(p_upper) } else { Value::Null },
            "memory_bytes": memory_bytes,
            "build_s": build_s,
            "synth_s": synth_s,
            "sccs": sccs,
            "resumed": resumed,
            "resumed_at_sweep": resumed_at,
            "sweeps_this_run": obs.sweeps,
            "checkpoint": args.checkpoint.as_ref().map(|d| d.display().to_string()),
            "saved": args.save.as_ref().map(|d| d.display().to_string()),
        });
        v["memory_resident_bytes"] = json!(resident_bytes);
        v["memory_peak_estimate_bytes"] = json!(peak_estimate_bytes);
        if !dist_json.is_null() {
            v["distributed"] = dist_json;
        }
        let notes = abs.labels.region_notes();
        if !notes.is_empty() {
            v["region_notes"] = json!(notes);
        }
        if want_run {
            let case = case.clone();
            return Ok(Some(IntersectionRun { summary: v, case, prepared, dfa, result }));
        }
        out(serde_json::to_string(&v)?);
    } else {
        out(format!(
            "scenario {} | reading {} | gridding {} | labels {} (reach {} {:?}) | ε {} | δ {} ∈ [{:.4}, {:.4}] | initial {} | refinement {}",
            o.label,
            case.reading(),
            gridding,
            labels,
            conv.reach.as_str(),
            label_reach.iter().map(|r| (r * 1e4).round() / 1e4).collect::<Vec<_>>(),
            o.eps,
            delta_choice.name(),
            delta.min(),
            delta.max(),
            choice.as_str(),
            conv.refinement.as_str()
        ));
        out(format!(
            "grid {:?} = {} cells × {} inputs | {} | {} sweeps, {} (residual {:.3e}) | build {:.2} s, synthesis {:.2} s",
            abs.grid.counts(),
            abs.grid.n_cells(),
            inputs.len(),
            abs.operator.precision().as_str(),
            result.sweeps,
            result.stop.as_str(),
            result.stop.residual(),
            build_s,
            synth_s
        ));
        for (k, s) in case.params().initial_states.iter().enumerate() {
            match (p_robust[k], first_input[k]) {
                (Some(p), u) => out(format!(
                    "{}: p_robust {:.4}{} | first input {}",
                    s.name,
                    p,
                    p_upper[k].map(|x| format!(" (upper {x:.4})")).unwrap_or_default(),
                    u.map(|u| format!("{u}")).unwrap_or_else(|| "none (decided)".into())
                )),
                (None, _) => out(format!(
                    "{}: no cell is related to {:?} under ε = {}",
                    s.name, s.proxy, o.eps
                )),
            }
        }
        if guarantee {
            out(
                "guarantee: the bounds hold for the concrete closed loop A × E (docs/soundness.md)",
            );
        }
        for line in soundness::not_a_guarantee_lines(&voids) {
            out(line);
        }
        for n in abs.labels.region_notes() {
            out(format!("note: {n}"));
        }
        if resumed {
            out(format!(
                "resumed from the checkpoint in {}",
                args.checkpoint.as_ref().map_or(String::new(), |d| d.display().to_string())
            ));
        }
        if let Some(dir) = &args.save {
            out(format!("saved to {}", dir.display()));
        }
    }
    Ok(None)
}

/// The `regions` JSON key: per proposition whether it vanishes (no cell is surely inside)
/// or covers everything (no cell is surely outside) under the labels' reach.
fn regions_json(labels: &abstraction::EpsLabelling) -> Vec<Value> {
    labels
        .region_status()
        .iter()
        .map(|r| json!({ "name": r.name, "never_certain": r.never_certain, "never_excluded": r.never_excluded }))
        .collect()
}

/// The `sccs` JSON key: per strongly connected component of the DFA, its states, whether it
/// is cyclic, its sweeps and why it stopped.
fn sccs_json(reports: &[synth::SccReport]) -> Vec<Value> {
    reports
        .iter()
        .map(|r| {
            json!({
                "states": r.states.iter().map(|q| q.index()).collect::<Vec<_>>(),
                "cyclic": r.cyclic,
                "sweeps": r.sweeps,
                "stop_reason": r.stop.as_str(),
                "residual": r.stop.residual(),
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flag_parsers() {
        assert_eq!(parse_initial("containing").unwrap(), CellChoice::Containing);
        assert_eq!(parse_initial("best-in-eps").unwrap(), CellChoice::BestInEps);
        assert!(parse_initial("nearest").unwrap_err().to_string().contains("--initial"));
        assert_eq!(parse_delta("none").unwrap(), DeltaSource::None);
        assert_eq!(parse_delta("computed").unwrap(), DeltaSource::Computed);
        assert_eq!(parse_delta("const:0.15").unwrap(), DeltaSource::Const(0.15));
        let e = parse_delta("const:1.5").unwrap_err();
        assert!(e.to_string().contains("--delta") && e.to_string().contains("1.5"), "{e}");
        assert!(parse_delta("big").unwrap_err().to_string().contains("'big'"));
    }

    /// The public keys of issue 6 for every shipped tutorial (on a small grid).
    #[test]
    fn tutorial_summaries_have_the_public_keys() {
        for (name, cells) in [("carpark1d", vec![401]), ("carpark2d", vec![30, 30])] {
            let mut args = Args::for_source(Some(name), None);
            args.cells = Some(cells);
            args.sweeps = Some(5);
            let Source::Linear { file, text } = registry::resolve(Some(name), None).unwrap() else {
                panic!("{name} is a model file")
            };
            let (v, _) = run_model(&args, &file, &text).unwrap();
            for key in
                ["delta", "p_robust", "sweeps", "residual", "stop_reason", "p_robust_by_initial"]
            {
                assert!(!v[key].is_null(), "{name}: {key} missing in {v}");
            }
            assert_eq!(v["sweeps"], json!(5));
            assert_eq!(v["stop_reason"], json!("sweep-count"));
        }
    }

    #[test]
    fn model_only_and_intersection_only_flags_are_refused() {
        let Source::Linear { file, .. } = registry::resolve(Some("carpark2d"), None).unwrap()
        else {
            panic!()
        };
        let mut args = Args::for_source(Some("carpark2d"), None);
        args.reading = Some(NoiseReading::StdDev);
        assert!(model_overrides(&args, &file).unwrap_err().to_string().contains("--reading"));
        let mut args = Args::for_source(Some("carpark2d"), None);
        args.gridding = Some("tensor".into());
        assert!(model_overrides(&args, &file).unwrap_err().to_string().contains("--gridding"));
        let mut args = Args::for_source(Some("intersection"), None);
        args.ignore_quirks = true;
        assert!(intersection_opts(&args, None).is_err());
    }
}
