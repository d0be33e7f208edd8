//! `surrogate simulate`: closed-loop Monte Carlo of a scenario's concrete system.
//!
//! ```text
//! surrogate simulate --scenario intersection --x0 1|2|vA,sA,vE,sE --controller const:U|policy:DIR
//!                    --runs N --seed S --reading variance|std-dev [--json]
//! ```
//!
//! JSON keys (public): `runs, success, failure, discarded, discarded_lateral,
//! discarded_longitudinal, p_empirical, ci95`; also `horizon_reached, discarded_by_axis,
//! scenario, reading, discard_rule, theta, x0, seed, horizon, controller`.

use anyhow::Context;
use gmdp_core::{ConstController, McConfig, McSummary, Par, ParamChoice, run_monte_carlo};
use serde_json::json;

use super::common::{self, bad_input, out};
use crate::conventions::{DiscardRule, NoiseReading};
use crate::intersection::Intersection;
use crate::registry::ScenarioName;

/// Arguments of `surrogate simulate`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scenario name (intersection).
    #[arg(long)]
    pub scenario: String,
    /// Initial state: 1 or 2 (the paper's x₀¹, x₀²) or `vA,sA,vE,sE`.
    #[arg(long, default_value = "1")]
    pub x0: String,
    /// Controller: `const:U` applies the input U at every step; `policy:DIR` the refined
    /// controller saved by `surrogate synth --save DIR`.
    #[arg(long, default_value = "const:0")]
    pub controller: String,
    /// Number of episodes.
    #[arg(long, default_value = "1000", value_parser = common::parse_positive_u64)]
    pub runs: u64,
    /// Seed; episode i draws from stream i.
    #[arg(long, default_value = "0")]
    pub seed: u64,
    /// How the paper's N(·|0, c) is read.
    #[arg(long, default_value = "variance", value_parser = common::parse_reading)]
    pub reading: NoiseReading,
    /// Which exits of the environment's region of validity discard a run.
    #[arg(long, default_value = "all-exits", value_parser = common::parse_discard)]
    pub discard: DiscardRule,
    /// Parameters θ of the concrete system: `nominal`, `uniform` (drawn per run) or `tA,tE`.
    #[arg(long, default_value = "nominal")]
    pub theta: String,
    /// Step cap of an episode (undecided runs count as failures).
    #[arg(long, default_value = "200", value_parser = common::parse_positive_usize)]
    pub horizon: usize,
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
        "horizon_reached": summary.horizon_reached,
        "discarded_by_axis": summary.discarded_by_axis,
    })
}

/// Runs `surrogate simulate`.
pub fn run(args: Args) -> anyhow::Result<()> {
    match ScenarioName::parse(&args.scenario)? {
        ScenarioName::Intersection => {}
    }
    let case = Intersection::builtin(args.reading);
    let x0 = parse_x0(&case, &args.x0)?;
    let policy_dir = args.controller.strip_prefix("policy:").map(std::path::PathBuf::from);
    let refined = match &policy_dir {
        Some(dir) => Some(
            crate::intersection::synthesis::refined_controller(&case, dir)
                .with_context(|| format!("--controller policy:{}", dir.display()))?,
        ),
        None => None,
    };
    let constant = match refined {
        Some(_) => None,
        None => Some(parse_const_controller(&case, &args.controller)?),
    };
    let theta = parse_theta(&case, &args.theta)?;
    let system = case.closed_loop().context("building A × E")?;
    let validity = case.validity_region(args.discard);
    let config = McConfig {
        runs: args.runs,
        seed: args.seed,
        horizon: args.horizon,
        par: Par::Rayon,
        params: theta,
    };
    let summary = match &refined {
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
    if args.json {
        let mut v = summary_json(&summary);
        let obj = v.as_object_mut().expect("object");
        obj.insert("scenario".into(), json!(args.scenario));
        obj.insert("reading".into(), json!(args.reading.as_str()));
        obj.insert("discard_rule".into(), json!(args.discard.as_str()));
        obj.insert("theta".into(), json!(args.theta));
        obj.insert("x0".into(), json!(x0));
        obj.insert("seed".into(), json!(args.seed));
        obj.insert("horizon".into(), json!(args.horizon));
        obj.insert("controller".into(), json!(args.controller));
        out(serde_json::to_string(&v)?);
    } else {
        out(format!(
            "scenario {} | reading {} | x0 {:?} | controller {} | {} runs (seed {})",
            args.scenario, args.reading, x0, args.controller, summary.runs, args.seed
        ));
        out(format!(
            "success {}  failure {} (of which {} at the horizon)  discarded {} {:?}",
            summary.success,
            summary.failure,
            summary.horizon_reached,
            summary.discarded,
            summary.discarded_by_axis
        ));
        match (summary.p_empirical, summary.ci95) {
            (Some(p), Some((lo, hi))) => out(format!(
                "p_empirical {p:.4}  95% Wilson [{lo:.4}, {hi:.4}] over non-discarded runs"
            )),
            _ => out("p_empirical undefined: every run was discarded"),
        }
    }
    Ok(())
}
