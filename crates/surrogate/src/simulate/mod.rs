//! `surrogate simulate`: closed-loop Monte Carlo of a scenario's concrete system.
//!
//! ```text
//! surrogate simulate --scenario intersection --x0 1|2|vA,sA,vE,sE --controller const:U|policy:DIR
//!                    --runs N --seed S --reading variance|std-dev [--json]
//! surrogate simulate (--scenario NAME | --model FILE) [--x0 K|NAME|x1,x2,…|all]
//!                    [--controller synth|policy:DIR|const:u1,u2,…] [--runs N] [--seed S]
//!                    [--horizon H] [--theta nominal|uniform] [--cells …] [--gridding …] [--json]
//! surrogate simulate --controller policy:DIR        (a folder saved from a model file)
//! ```
//!
//! For model files the continuous model `x⁺ = A(θ) x + B u + c + w` is simulated with its
//! own noise (truncated when the file says so); leaving the state space counts as a
//! failure (as lost mass does in the abstraction), so no run is discarded. The default
//! controller `synth` runs the synthesis of the file first (its settings, `--cells` and
//! `--gridding` overriding); `policy:DIR` loads a saved one (the folder holds its model file;
//! with `--model` or `--scenario` the two must be the same). Runs, horizon and seed default
//! to the file's `[simulation]`.
//!
//! JSON keys (public): `runs, success, failure, discarded, discarded_lateral,
//! discarded_longitudinal, p_empirical, ci95, p_bounded, ci95_bounded`; `p_empirical` is the
//! paper's statistic over the runs that were not discarded, `p_bounded` the probability of
//! "ψ holds, or the environment leaves its region of validity before ψ is decided" over all
//! runs, which is what a guarantee bounds (docs/soundness.md); also `horizon_reached,
//! discarded_by_axis, discarded_undecided, discarded_satisfied, discarded_violated,
//! scenario, reading, discard_rule, theta, x0, seed, horizon, controller`, and for model
//! files `model_file, x0_name, p_robust` (the synthesis' lower bound at `x0` under its
//! initial-cell rule, when the controller is a synthesised one), `p_robust_by_initial`,
//! `guarantee`, `unrelated_steps`. With `--x0 all` the object is `{ "results": [ … ] }`, one
//! entry per initial state.

pub mod contract;

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::Context;
use gmdp_core::{ConstController, McConfig, McSummary, Par, ParamChoice, run_monte_carlo};
use serde_json::{Value, json};
use synth::{CellChoice, RefinedController};

use super::common::{self, bad_input, out};
use pipeline::ModelFile;
use pipeline::linear::{self, saved::SavedModelController};
use pipeline::saved::{self, ModelKind};
use pipeline::soundness::RefinementKind;
use scenarios::conventions::{DiscardRule, NoiseReading};
use scenarios::intersection::Intersection;
use scenarios::intersection::file::IntersectionFile;
use scenarios::registry::{self, Source};

/// Arguments of `surrogate simulate`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scenario name: intersection, carpark1d, carpark2d, carpark2d-36, package-delivery.
    #[arg(long)]
    pub scenario: Option<String>,
    /// A model file (TOML, docs/model-files.md) instead of a named scenario.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Initial state: an index into the scenario's initial states (1-based), a name, the
    /// coordinates `x1,x2,…` (intersection: `vA,sA,vE,sE`), or `all` (model files).
    #[arg(long, allow_hyphen_values = true)]
    pub x0: Option<String>,
    /// Controller: `const:U` applies the input U at every step (`u1,u2,…` for several
    /// inputs); `policy:DIR` the refined controller saved by `surrogate synth --save DIR`;
    /// `synth` (model files, the default) synthesises it first. Intersection default const:0.
    #[arg(long, allow_hyphen_values = true)]
    pub controller: Option<String>,
    /// Number of episodes (default 1000, or the file's).
    #[arg(long, value_parser = common::parse_positive_u64, allow_hyphen_values = true)]
    pub runs: Option<u64>,
    /// Seed; episode i draws from stream i (default 0, or the file's).
    #[arg(long, allow_hyphen_values = true)]
    pub seed: Option<u64>,
    /// How the paper's N(·|0, c) is read (intersection; default variance, or the file's).
    #[arg(long, value_parser = common::parse_reading)]
    pub reading: Option<NoiseReading>,
    /// Which exits of the environment's region of validity discard a run (intersection).
    #[arg(long, default_value = "all-exits", value_parser = common::parse_discard)]
    pub discard: DiscardRule,
    /// Parameters θ of the concrete system: `nominal`, `uniform` (drawn per run) or (the
    /// intersection) `tA,tE`.
    #[arg(long, default_value = "nominal")]
    pub theta: String,
    /// Step cap of an episode (undecided runs count as failures; default 200, or the file's).
    #[arg(long, value_parser = common::parse_horizon, allow_hyphen_values = true)]
    pub horizon: Option<usize>,
    /// Cells per axis of the synthesis behind `--controller synth`.
    #[arg(long, value_parser = common::parse_count_list, allow_hyphen_values = true)]
    pub cells: Option<common::CellCounts>,
    /// Gridding of the synthesis behind `--controller synth`.
    #[arg(long)]
    pub gridding: Option<String>,
    /// A fixed sweep count for the synthesis behind `--controller synth`.
    #[arg(long, value_parser = common::parse_sweeps, allow_hyphen_values = true)]
    pub sweeps: Option<usize>,
    /// Memory limit of the synthesis behind `--controller synth`, in GiB.
    #[arg(long, default_value = "8", value_parser = common::parse_gib, allow_hyphen_values = true)]
    pub memory_limit_gib: f64,
    /// How a `policy:` or `synth` controller follows the abstraction after the first step:
    /// `coupled` (the proved rule; the default of a synthesis with computed δ) or `per-step`
    /// (the best related cell again at every step; NOT a guarantee). Default: the folder's.
    #[arg(long)]
    pub refinement: Option<String>,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// Parses `--x0` for the intersection: an index into the scenario's initial states or four
/// numbers.
pub fn parse_x0(case: &Intersection, text: &str) -> anyhow::Result<[f64; 4]> {
    let states = &case.params().initial_states;
    if let Ok(k) = text.parse::<usize>() {
        return match k.checked_sub(1).and_then(|i| states.get(i)) {
            Some(s) => Ok(s.proxy),
            None => Err(bad_input(format!(
                "--x0: initial state {k} does not exist (the scenario has 1..={})",
                states.len()
            ))),
        };
    }
    let v = common::parse_number_list(text).map_err(|e| bad_input(format!("--x0: {e}")))?;
    if v.len() != 4 {
        return Err(bad_input(format!(
            "--x0: expected 1, 2 or four numbers vA,sA,vE,sE, got {} number(s) in '{text}'",
            v.len()
        )));
    }
    let x0 = [v[0], v[1], v[2], v[3]];
    let domain = case.proxy_state_space();
    if let Some(axis) = domain.first_violation(&x0) {
        let names = ["vA", "sA", "vE", "sE"];
        let (lo, hi) = domain.interval(axis);
        return Err(bad_input(format!(
            "--x0: {} = {} lies outside the domain [{lo}, {hi}]",
            names[axis], x0[axis]
        )));
    }
    Ok(x0)
}

/// Parses `--theta`.
pub fn parse_theta(case: &Intersection, text: &str) -> anyhow::Result<ParamChoice> {
    match text {
        "nominal" => Ok(ParamChoice::Fixed(case.theta_nominal())),
        "uniform" => Ok(ParamChoice::UniformPerRun(case.theta_box())),
        other => {
            let v =
                common::parse_number_list(other).map_err(|e| bad_input(format!("--theta: {e}")))?;
            let theta_box = case.theta_box();
            if v.len() != 2 || !theta_box.contains(&v) {
                return Err(bad_input(format!(
                    "--theta: expected nominal, uniform or tA,tE inside Θ = {theta_box}, got '{other}'"
                )));
            }
            Ok(ParamChoice::Fixed(v))
        }
    }
}

fn parse_const_controller(case: &Intersection, text: &str) -> anyhow::Result<f64> {
    let Some(value) = text.strip_prefix("const:") else {
        return Err(bad_input(format!(
            "--controller: unknown controller '{text}' (expected const:U or policy:DIR)"
        )));
    };
    let u = common::parse_finite(value).map_err(|e| bad_input(format!("--controller: {e}")))?;
    let [lo, hi] = case.params().agent.input_space;
    if !(lo <= u && u <= hi) {
        return Err(bad_input(format!("--controller: input {u} lies outside U = [{lo}, {hi}]")));
    }
    Ok(u)
}

/// The JSON object of a summary (public keys first).
pub fn summary_json(summary: &McSummary) -> serde_json::Value {
    let class = |name: &str| summary.discarded_by_class.get(name).copied().unwrap_or(0);
    json!({
        "runs": summary.runs,
        "success": summary.success,
        "failure": summary.failure,
        "discarded": summary.discarded,
        "discarded_lateral": class("lateral"),
        "discarded_longitudinal": class("longitudinal"),
        "p_empirical": summary.p_empirical,
        "ci95": summary.ci95.map(|(a, b)| vec![a, b]),
        "p_bounded": summary.p_bounded,
        "ci95_bounded": [summary.ci95_bounded.0, summary.ci95_bounded.1],
        "horizon_reached": summary.horizon_reached,
        "discarded_by_axis": summary.discarded_by_axis,
        "discarded_undecided": summary.discarded_undecided,
        "discarded_satisfied": summary.discarded_satisfied,
        "discarded_violated": summary.discarded_violated,
    })
}

/// The text lines of the two statistics.
fn print_statistics(
    summary_p: Option<f64>,
    ci: Option<(f64, f64)>,
    bounded: f64,
    ci_b: (f64, f64),
) {
    match (summary_p, ci) {
        (Some(p), Some((lo, hi))) => out(format!(
            "p_empirical {p:.4}  95% Wilson [{lo:.4}, {hi:.4}] over non-discarded runs (the paper's statistic)"
        )),
        _ => out("p_empirical undefined: every run was discarded"),
    }
    out(format!(
        "p_bounded   {bounded:.4}  95% Wilson [{:.4}, {:.4}] over all runs: ψ holds or the run left its region of validity undecided (what a guarantee bounds)",
        ci_b.0, ci_b.1
    ));
}

/// Runs `surrogate simulate`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let policy_dir =
        args.controller.as_deref().and_then(|c| c.strip_prefix("policy:")).map(PathBuf::from);
    let source = match (&args.scenario, &args.model, &policy_dir) {
        (None, None, Some(dir)) => {
            // The folder alone: its manifest says which kind it is (and a damaged or
            // incomplete folder is named with what is wrong).
            let refused = |e: pipeline::PipelineError| {
                bad_input(format!("--controller policy:{}: {e:#}", dir.display()))
            };
            match saved::folder_kind(dir).map_err(refused)? {
                Some(ModelKind::Linear) => None,
                Some(ModelKind::Contract) => {
                    return Err(bad_input(format!(
                        "--controller policy:{}: a contract-file controller; give --model FILE (the contract file it was synthesised for) with it",
                        dir.display()
                    )));
                }
                Some(ModelKind::Intersection) => {
                    return Err(bad_input(format!(
                        "--controller policy:{}: an intersection controller; give --scenario intersection (or --model FILE of the intersection template) with it",
                        dir.display()
                    )));
                }
                None => {
                    let folder = pipeline::folder::Verified::open(dir).map_err(refused)?;
                    let other = folder.folder_format();
                    return Err(bad_input(format!(
                        "--controller policy:{}: {}: unknown folder format {other:?}",
                        dir.display(),
                        dir.join(pipeline::folder::MANIFEST).display()
                    )));
                }
            }
        }
        _ => Some(registry::resolve(args.scenario.as_deref(), args.model.as_deref())?),
    };
    match source {
        Some(Source::Intersection(file)) => run_intersection(&args, file.as_deref()),
        Some(Source::Linear { file, text }) => run_model(&args, Some((&file, &text))),
        Some(Source::Contract(file)) => contract::simulate(&args, &file),
        None => run_model(&args, None),
    }
}

fn run_intersection(args: &Args, file: Option<&IntersectionFile>) -> anyhow::Result<()> {
    let IntersectionSim { json: v, summary, proved } = intersection_results(args, file, None)?;
    if args.json {
        out(serde_json::to_string(&v)?);
    } else {
        out(format!(
            "scenario {} | reading {} | x0 {:?} | controller {} | {} runs (seed {})",
            v["scenario"].as_str().unwrap_or("?"),
            v["reading"].as_str().unwrap_or("?"),
            v["x0"]
                .as_array()
                .map(|a| a.iter().filter_map(Value::as_f64).collect::<Vec<_>>())
                .unwrap_or_default(),
            v["controller"].as_str().unwrap_or("?"),
            summary.runs,
            v["seed"]
        ));
        out(format!(
            "success {}  failure {} (of which {} at the horizon)  discarded {} {:?}",
            summary.success,
            summary.failure,
            summary.horizon_reached,
            summary.discarded,
            summary.discarded_by_axis
        ));
        print_statistics(
            summary.p_empirical,
            summary.ci95,
            summary.p_bounded,
            summary.ci95_bounded,
        );
        if proved == Some(false) {
            out(
                "NOT A GUARANTEE: per-step refinement (the controller re-selects its cell at every step)",
            );
        }
    }
    Ok(())
}

/// A Monte Carlo of the intersection: the `--json` object, the summary, and whether the
/// refinement of a refined controller is the proved one (`None` for a constant input).
pub struct IntersectionSim {
    /// The `--json` object.
    pub json: Value,
    /// The Monte-Carlo summary.
    pub summary: McSummary,
    /// Whether the refined controller's refinement is the proved one.
    pub proved: Option<bool>,
}

/// The intersection's `simulate` without printing; with `given`, that refined controller
/// (of a synthesis already run, the Python package's) replaces `--controller`'s.
pub fn intersection_results(
    args: &Args,
    file: Option<&IntersectionFile>,
    synthesised: Option<&RefinedController>,
) -> anyhow::Result<IntersectionSim> {
    for (flag, given) in [
        ("--cells", args.cells.is_some()),
        ("--gridding", args.gridding.is_some()),
        ("--sweeps", args.sweeps.is_some()),
    ] {
        if given {
            return Err(bad_input(format!(
                "{flag}: applies to `--controller synth` of model files; for the intersection run `surrogate synth --save DIR` and pass `--controller policy:DIR`"
            )));
        }
    }
    let policy_dir = args
        .controller
        .as_deref()
        .and_then(|c| c.strip_prefix("policy:"))
        .map(std::path::PathBuf::from);
    // A saved controller brings its reading: without --reading (or a template file's reading)
    // the concrete runs use the noise the bound was computed for; a different one is refused
    // when the controller is loaded.
    let saved_reading =
        policy_dir.as_deref().and_then(scenarios::intersection::chain::saved_reading);
    let reading = args
        .reading
        .or(file.map(|f| f.reading))
        .or(saved_reading)
        .unwrap_or(NoiseReading::Variance);
    let case = match file {
        Some(f) => Intersection::new(f.params.clone(), reading),
        None => Intersection::builtin(reading),
    };
    let scenario = file.map_or("intersection".to_string(), |f| f.name.clone());
    let controller_text = args.controller.clone().unwrap_or_else(|| "const:0".into());
    let runs = args.runs.or(file.map(|f| f.runs)).unwrap_or(1000);
    let seed = args.seed.or(file.map(|f| f.seed)).unwrap_or(0);
    let horizon = args.horizon.or(file.map(|f| f.horizon)).unwrap_or(200);
    let x0 = parse_x0(&case, args.x0.as_deref().unwrap_or("1"))?;
    let refinement =
        args.refinement.as_deref().map(pipeline::soundness::parse_refinement).transpose()?;
    let loaded;
    let refined = match (synthesised, &policy_dir) {
        (Some(c), _) => Some(c),
        (None, Some(dir)) => {
            loaded = scenarios::intersection::chain::refined_controller(&case, dir, refinement)
                .map_err(|e| bad_input(format!("--controller policy:{}: {e:#}", dir.display())))?;
            Some(&loaded)
        }
        (None, None) => None,
    };
    let constant = match refined {
        Some(_) => None,
        None => Some(parse_const_controller(&case, &controller_text)?),
    };
    let theta = parse_theta(&case, &args.theta)?;
    common::check_monte_carlo(
        runs,
        horizon,
        args.memory_limit_gib,
        if args.runs.is_some() { "--runs" } else { "simulation.runs" },
        if args.horizon.is_some() { "--horizon" } else { "simulation.horizon" },
    )?;
    let system = case.closed_loop().context("building A × E")?;
    let validity = case.validity_region(args.discard);
    let config = McConfig { runs, seed, horizon, par: Par::Rayon, params: theta };
    let summary = match refined {
        Some(controller) => run_monte_carlo(
            &system,
            &case.initial_state(x0),
            controller,
            &case.monitor(),
            Some(&validity),
            &config,
        )?,
        None => run_monte_carlo(
            &system,
            &case.initial_state(x0),
            &ConstController(vec![constant.expect("parsed above")]),
            &case.monitor(),
            Some(&validity),
            &config,
        )?,
    };
    let mut v = summary_json(&summary);
    let obj = v.as_object_mut().expect("object");
    obj.insert("scenario".into(), json!(scenario));
    obj.insert("reading".into(), json!(reading.as_str()));
    obj.insert("discard_rule".into(), json!(args.discard.as_str()));
    obj.insert("theta".into(), json!(args.theta));
    obj.insert("x0".into(), json!(x0));
    obj.insert("seed".into(), json!(seed));
    obj.insert("horizon".into(), json!(horizon));
    obj.insert("controller".into(), json!(controller_text));
    if let Some(c) = refined {
        obj.insert("refinement".into(), json!(c.refinement().as_str()));
    }
    let proved = refined.map(|c| c.refinement().is_proved());
    Ok(IntersectionSim { json: v, summary, proved })
}

/// The controller of a model-file simulation.
enum ModelController {
    Refined {
        controller: Box<RefinedController>,
        /// The lower bound at a point under a convention.
        at: Box<dyn Fn(&[f64], CellChoice) -> Option<f64>>,
        rule: CellChoice,
        guarantee: bool,
    },
    Const(Vec<f64>),
}

/// Parses `--x0` for a model file: `all`, a 1-based index, a name or coordinates.
pub fn parse_model_x0(file: &ModelFile, text: &str) -> anyhow::Result<Vec<(String, Vec<f64>)>> {
    let states = &file.initial_states;
    if text == "all" {
        return Ok(states.clone());
    }
    if let Ok(k) = text.parse::<usize>() {
        return match k.checked_sub(1).and_then(|i| states.get(i)) {
            Some(s) => Ok(vec![s.clone()]),
            None => Err(bad_input(format!(
                "--x0: initial state {k} does not exist (the model has 1..={})",
                states.len()
            ))),
        };
    }
    if let Some(s) = states.iter().find(|s| s.0 == text) {
        return Ok(vec![s.clone()]);
    }
    let v = common::parse_number_list(text).map_err(|_| {
        let names: Vec<&str> = states.iter().map(|s| s.0.as_str()).collect();
        bad_input(format!(
            "--x0: '{text}' is neither all, an index, a name ({}) nor coordinates",
            names.join(", ")
        ))
    })?;
    let n = file.model.a.nrows();
    if v.len() != n {
        return Err(bad_input(format!(
            "--x0: expected {n} coordinates, got {} in '{text}'",
            v.len()
        )));
    }
    if let Some(axis) = file.model.state_space.first_violation(&v) {
        let (lo, hi) = file.model.state_space.interval(axis);
        return Err(bad_input(format!(
            "--x0: coordinate {axis} = {} lies outside the state space [{lo}, {hi}]",
            v[axis]
        )));
    }
    Ok(vec![("x0".into(), v)])
}

fn model_const(file: &ModelFile, text: &str) -> anyhow::Result<Vec<f64>> {
    let u = common::parse_number_list(text).map_err(|e| bad_input(format!("--controller: {e}")))?;
    let m = file.model.b.ncols();
    if u.len() != m {
        return Err(bad_input(format!(
            "--controller: const needs {m} input value(s), got {}",
            u.len()
        )));
    }
    if let Some(axis) = file.model.input_space.first_violation(&u) {
        let (lo, hi) = file.model.input_space.interval(axis);
        return Err(bad_input(format!(
            "--controller: input {axis} = {} lies outside U [{lo}, {hi}]",
            u[axis]
        )));
    }
    Ok(u)
}

fn load_folder(
    dir: &Path,
    given: Option<(&ModelFile, &str)>,
) -> anyhow::Result<SavedModelController> {
    // A folder that does not load is the user's input (exit code 2).
    let loaded = linear::saved::load(dir)
        .map_err(|e| bad_input(format!("--controller policy:{}: {e:#}", dir.display())))?;
    if let Some((file, text)) = given
        && saved::fingerprint(text.as_bytes()) != saved::fingerprint(loaded.text.as_bytes())
    {
        return Err(bad_input(format!(
            "--controller policy:{}: the controller was synthesised for another model file than {} (drop --model/--scenario to use the folder's own model.toml)",
            dir.display(),
            file.origin
        )));
    }
    Ok(loaded)
}

fn run_model(args: &Args, given: Option<(&ModelFile, &str)>) -> anyhow::Result<()> {
    let results = model_results(args, given)?;
    print_model_results(args, &results)
}

/// The JSON objects of `simulate` on a model file, one per initial state (`--x0 all`) or one.
pub fn model_results(args: &Args, given: Option<(&ModelFile, &str)>) -> anyhow::Result<Vec<Value>> {
    super::common::refuse_reading_for_model_file(args.reading.as_ref())?;
    let text = args.controller.clone().unwrap_or_else(|| "synth".into());
    let dir = text.strip_prefix("policy:").map(PathBuf::from);
    if dir.is_some() && (args.cells.is_some() || args.gridding.is_some() || args.sweeps.is_some()) {
        return Err(bad_input(
            "--cells, --gridding and --sweeps apply to `--controller synth`, not to a saved policy",
        ));
    }
    let loaded = match &dir {
        Some(d) => Some(load_folder(d, given)?),
        None => None,
    };
    let (file, model_text): (ModelFile, String) = match (&loaded, given) {
        (_, Some((f, t))) => (f.clone(), t.to_string()),
        (Some(l), None) => (l.file.clone(), l.text.clone()),
        (None, None) => {
            return Err(bad_input("give --scenario NAME or --model FILE"));
        }
    };
    let uniform = match args.theta.as_str() {
        "nominal" => false,
        "uniform" if file.model.params.is_some() => true,
        "uniform" => {
            return Err(bad_input(format!(
                "--theta uniform: the model {} has no parameters",
                file.origin
            )));
        }
        other => {
            return Err(bad_input(format!(
                "--theta: expected nominal or uniform for a model file, got '{other}'"
            )));
        }
    };
    // Where the numbers come from: the flag, or the file's field with its line.
    let from = |given: bool, flag: &str, field: &str| {
        if given {
            flag.to_string()
        } else {
            file.error(field, "").to_string().trim_end_matches([' ', ':']).to_string()
        }
    };
    let (runs_from, horizon_from) = (
        from(args.runs.is_some(), "--runs", "simulation.runs"),
        from(args.horizon.is_some(), "--horizon", "simulation.horizon"),
    );
    common::check_monte_carlo(
        args.runs.unwrap_or(file.simulation.runs),
        args.horizon.unwrap_or(file.simulation.horizon),
        args.memory_limit_gib,
        &runs_from,
        &horizon_from,
    )?;
    let refinement =
        args.refinement.as_deref().map(pipeline::soundness::parse_refinement).transpose()?;
    let controller = match (loaded, text.as_str()) {
        (Some(l), _) => {
            let rule = l.choice;
            let use_rule = refinement.unwrap_or(l.settings.conventions.refinement);
            let coupling = match use_rule {
                RefinementKind::Coupled => l.coupling.clone(),
                RefinementKind::PerStep => None,
            };
            let mut settings = l.settings.clone();
            settings.conventions.refinement = use_rule;
            let guarantee =
                l.header["settings"]["guarantee"].as_bool().unwrap_or(false) && coupling.is_some();
            let c = linear::refined_controller(
                &l.file,
                l.grid.clone(),
                l.dfa.clone(),
                l.values.clone(),
                l.policy.clone(),
                l.inputs.clone(),
                l.ball.clone(),
                rule,
                coupling,
            );
            let at = move |x: &[f64], choice: CellChoice| {
                linear::initial_value_at(
                    &l.file,
                    &settings,
                    &l.labels,
                    l.grid.as_ref(),
                    &l.dfa,
                    &l.values,
                    &l.policy,
                    &l.ball,
                    choice,
                    x,
                )
                .map(|v| v.value)
            };
            ModelController::Refined { controller: Box::new(c), at: Box::new(at), rule, guarantee }
        }
        (None, "synth") => {
            let mut sargs = super::synth::Args::for_source(None, None);
            sargs.cells = args.cells.clone();
            sargs.gridding = args.gridding.clone();
            sargs.sweeps = args.sweeps;
            sargs.memory_limit_gib = args.memory_limit_gib;
            sargs.refinement = args.refinement.clone();
            let (_, r) = super::synth::run_model(&sargs, &file, &model_text)?;
            let rule = r.settings.initial_cell;
            let coupling = match (r.settings.conventions.refinement, &r.delta.relation) {
                (RefinementKind::Coupled, Some(rel)) => {
                    Some(linear::coupling_rule(&file, &r.settings, &r.abstraction.grid, rel)?)
                }
                _ => None,
            };
            let guarantee = r.settings.guarantee() && coupling.is_some();
            let grid = Arc::new(r.abstraction.grid.clone());
            let dfa = Arc::new(r.dfa.clone());
            let values = Arc::new(r.synthesis.lower.clone());
            let policy = Arc::new(r.synthesis.policy.clone());
            let c = linear::refined_controller(
                &file,
                grid.clone(),
                dfa.clone(),
                values.clone(),
                policy.clone(),
                r.abstraction.inputs.points().to_vec(),
                r.ball.clone(),
                rule,
                coupling,
            );
            let (labels, ball, settings) = (r.abstraction.labels, r.ball, r.settings);
            let file_for_at = file.clone();
            let at = move |x: &[f64], choice: CellChoice| {
                linear::initial_value_at(
                    &file_for_at,
                    &settings,
                    &labels,
                    grid.as_ref(),
                    &dfa,
                    &values,
                    &policy,
                    &ball,
                    choice,
                    x,
                )
                .map(|v| v.value)
            };
            ModelController::Refined { controller: Box::new(c), at: Box::new(at), rule, guarantee }
        }
        (None, t) => match t.strip_prefix("const:") {
            Some(u) => ModelController::Const(model_const(&file, u)?),
            None => {
                return Err(bad_input(format!(
                    "--controller: unknown controller '{t}' (expected synth, policy:DIR or const:u1,u2,…)"
                )));
            }
        },
    };
    let x0s = parse_model_x0(&file, args.x0.as_deref().unwrap_or("1"))?;
    let config = McConfig {
        runs: args.runs.unwrap_or(file.simulation.runs),
        seed: args.seed.unwrap_or(file.simulation.seed),
        horizon: args.horizon.unwrap_or(file.simulation.horizon),
        par: Par::Rayon,
        params: linear::params_choice(&file, uniform),
    };
    let dfa = Arc::new(linear::automaton(&file)?);
    let mut results = Vec::new();
    for (name, x0) in &x0s {
        let summary = match &controller {
            ModelController::Refined { controller, .. } => {
                linear::monte_carlo(&file, controller.as_ref(), dfa.clone(), x0, &config)?
            }
            ModelController::Const(u) => {
                linear::monte_carlo(&file, &ConstController(u.clone()), dfa.clone(), x0, &config)?
            }
        };
        let mut v = summary_json(&summary);
        let obj = v.as_object_mut().expect("object");
        obj.insert("scenario".into(), json!(file.name));
        obj.insert("model_file".into(), json!(file.origin));
        obj.insert("x0".into(), json!(x0));
        obj.insert("x0_name".into(), json!(name));
        obj.insert("seed".into(), json!(config.seed));
        obj.insert("horizon".into(), json!(config.horizon));
        obj.insert("theta".into(), json!(args.theta));
        obj.insert("controller".into(), json!(text));
        if let ModelController::Refined { at, rule, guarantee, .. } = &controller {
            obj.insert("p_robust".into(), json!(at(x0, *rule)));
            obj.insert(
                "p_robust_by_initial".into(),
                json!({
                    "containing": at(x0, CellChoice::Containing),
                    "best-in-eps": at(x0, CellChoice::BestInEps),
                }),
            );
            obj.insert("initial".into(), json!(rule.as_str()));
            obj.insert("guarantee".into(), json!(guarantee));
        }
        results.push(v);
    }
    Ok(results)
}

fn print_model_results(args: &Args, results: &[Value]) -> anyhow::Result<()> {
    let text = args.controller.clone().unwrap_or_else(|| "synth".into());
    if args.json {
        if args.x0.as_deref() == Some("all") {
            out(serde_json::to_string(&json!({ "results": results }))?);
        } else {
            out(serde_json::to_string(&results[0])?);
        }
        return Ok(());
    }
    for v in results {
        out(format!(
            "scenario {} | x0 {} {} | controller {} | {} runs (seed {}, horizon {})",
            v["scenario"].as_str().unwrap_or("?"),
            v["x0_name"].as_str().unwrap_or("?"),
            v["x0"],
            text,
            v["runs"],
            v["seed"],
            v["horizon"]
        ));
        let failure = v["failure"].as_u64().unwrap_or(0);
        let at_horizon = v["horizon_reached"].as_u64().unwrap_or(0);
        out(format!(
            "success {}  failure {failure} (of which {at_horizon} undecided at the horizon; the rest violated the specification or left the state space)",
            v["success"]
        ));
        match (v["p_empirical"].as_f64(), v["ci95"].as_array()) {
            (Some(p), Some(ci)) => out(format!(
                "p_empirical {p:.4}  95% Wilson [{:.4}, {:.4}]",
                ci[0].as_f64().unwrap_or(f64::NAN),
                ci[1].as_f64().unwrap_or(f64::NAN)
            )),
            _ => out("p_empirical undefined"),
        }
        out(format!(
            "p_bounded {:.4}  95% Wilson [{:.4}, {:.4}] (over all runs)",
            v["p_bounded"].as_f64().unwrap_or(f64::NAN),
            v["ci95_bounded"][0].as_f64().unwrap_or(f64::NAN),
            v["ci95_bounded"][1].as_f64().unwrap_or(f64::NAN)
        ));
        if let Some(p) = v.get("p_robust") {
            out(format!(
                "p_robust (the synthesis' lower bound at x0, {}) {}{}",
                v["initial"].as_str().unwrap_or("?"),
                p.as_f64().map_or("none (no related cell)".into(), |p| format!("{p:.4}")),
                if v["guarantee"] == Value::Bool(true) {
                    ""
                } else {
                    " — NOT A GUARANTEE (δ not computed, a quirk on, uncertain parameters, interior labels or per-step refinement; see the synthesis' not_a_guarantee)"
                }
            ));
        }
    }
    Ok(())
}
