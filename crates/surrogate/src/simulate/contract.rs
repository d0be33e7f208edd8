//! `surrogate simulate --model FILE` on a contract file.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use gmdp_core::{ConstController, McConfig, Par, ParamChoice};
use pipeline::contract::ContractFile;
use pipeline::soundness::RefinementKind;
use pipeline::surrogate as sc;
use serde_json::json;

use crate::common::{self, bad_input, out};
use crate::contract::select_x0;
use crate::synth as synth_cmd;

/// `surrogate simulate --model FILE` on a contract file: Monte Carlo of `A × E` under the
/// refined controller (`synth`, the default, or `policy:DIR`) or a constant input, from
/// each selected initial state, with the bound beside the statistics.
pub fn simulate(args: &super::Args, file: &ContractFile) -> anyhow::Result<()> {
    let v = results(args, file, None, None)?;
    if args.json {
        out(serde_json::to_string(&v)?);
        return Ok(());
    }
    let controller_text = v["controller"].as_str().unwrap_or("?");
    out(format!(
        "contract {} | controller {} | {} runs (seed {}, horizon {})",
        file.name, controller_text, v["runs"], v["seed"], v["horizon"]
    ));
    for r in v["initial_states"].as_array().into_iter().flatten() {
        out(format!(
            "{}: success {} failure {} discarded {} (undecided {}) | p_bounded {:.4} [{:.4}, {:.4}] | bound {}",
            r["name"].as_str().unwrap_or("?"),
            r["success"],
            r["failure"],
            r["discarded"],
            r["discarded_undecided"],
            r["p_bounded"].as_f64().unwrap_or(f64::NAN),
            r["ci95_bounded"][0].as_f64().unwrap_or(f64::NAN),
            r["ci95_bounded"][1].as_f64().unwrap_or(f64::NAN),
            r["p_robust"].as_f64().map_or("-".into(), |p| format!("{p:.4}"))
        ));
    }
    if v["guarantee"] != json!(true) && controller_text == "synth" {
        out(
            "NOT A GUARANTEE: the synthesis behind the controller does not give one (see `surrogate synth`)",
        );
    }
    Ok(())
}

/// The refined controller of a synthesis already run (the Python package's result object):
/// what `--controller synth` would synthesise, with its bounds at the file's initial states.
pub struct Synthesised {
    /// The refined controller.
    pub controller: synth::RefinedController,
    /// The lower bound at each of the file's initial states.
    pub bounds: Vec<Option<f64>>,
    /// Whether the synthesis gives a guarantee.
    pub guarantee: bool,
}

/// The refined controller of a contract-file run ([`synth_cmd::contract::run_chain`]),
/// built as `--controller synth` builds it.
pub fn synthesised(
    file: &ContractFile,
    run: &synth_cmd::contract::ChainRun,
) -> anyhow::Result<Synthesised> {
    let mut bounds: Vec<Option<f64>> = vec![None; file.initial_states.len()];
    for (i, s) in run.summary["initial_states"].as_array().into_iter().flatten().enumerate() {
        bounds[i] = s["p_robust"].as_f64();
    }
    let abs = &run.prepared.abstraction;
    let coupling = match run.settings.case.conventions.refinement {
        RefinementKind::Coupled => run.prepared.coupling(run.settings.case.gridding),
        RefinementKind::PerStep => None,
    };
    let controller = sc::controller(
        &file.case,
        Arc::new(run.dfa.clone()),
        Arc::new(run.result.policy.clone()),
        Arc::new(run.result.lower.clone()),
        Arc::new(abs.grid.clone()),
        run.prepared.ball.clone(),
        run.settings.initial,
        abs.inputs.points().to_vec(),
        coupling,
    )?;
    Ok(Synthesised { controller, bounds, guarantee: run.guarantee })
}

/// The `--json` object of `surrogate simulate --model FILE` on a contract file; with
/// `given`, the `synth` controller is that one instead of a new synthesis; `hook` sees the
/// sweeps of that synthesis when one is run ([`synth_cmd::contract::run_chain_with`]).
pub fn results(
    args: &super::Args,
    file: &ContractFile,
    given: Option<&Synthesised>,
    hook: Option<&mut dyn synth::Observer>,
) -> anyhow::Result<serde_json::Value> {
    if args.reading.is_some() {
        return Err(bad_input(
            "--reading: applies to the intersection case study; a contract file names its noise convention",
        ));
    }
    let case = &file.case;
    let controller_text = args.controller.clone().unwrap_or_else(|| "synth".into());
    let runs = args.runs.unwrap_or(file.simulation.runs);
    let seed = args.seed.unwrap_or(file.simulation.seed);
    let horizon = args.horizon.unwrap_or(file.simulation.horizon);
    common::check_monte_carlo(
        runs,
        horizon,
        args.memory_limit_gib,
        if args.runs.is_some() { "--runs" } else { "simulation.runs" },
        if args.horizon.is_some() { "--horizon" } else { "simulation.horizon" },
    )?;
    let params = match args.theta.as_str() {
        "nominal" => ParamChoice::Fixed(case.theta_nominal.clone()),
        "uniform" => match case.closed_loop()?.params() {
            Some(b) => ParamChoice::UniformPerRun(b.clone()),
            None => ParamChoice::Fixed(vec![]),
        },
        other => {
            return Err(bad_input(format!(
                "--theta: '{other}' (a contract file takes nominal or uniform)"
            )));
        }
    };
    let refinement =
        args.refinement.as_deref().map(pipeline::soundness::parse_refinement).transpose()?;
    let selected = select_x0(file, args.x0.as_deref())?;
    let config = McConfig { runs, seed, horizon, par: Par::Rayon, params };
    // The controller, and the bound at each initial state when it comes from a synthesis.
    let mut bounds: Vec<Option<f64>> = vec![None; file.initial_states.len()];
    let mut guarantee = false;
    let (fresh, loaded);
    let refined: Option<&synth::RefinedController> = if controller_text == "synth" {
        let made = match given {
            Some(made) => made,
            None => {
                let mut sargs = synth_cmd::Args::for_source(None, Some(Path::new(&file.origin)));
                sargs.cells = args.cells.clone();
                sargs.gridding = args.gridding.clone();
                sargs.sweeps = args.sweeps;
                sargs.memory_limit_gib = args.memory_limit_gib;
                sargs.refinement = args.refinement.clone();
                let run = synth_cmd::contract::run_chain_with(&sargs, file, hook)?;
                fresh = synthesised(file, &run)?;
                &fresh
            }
        };
        guarantee = made.guarantee;
        bounds.clone_from(&made.bounds);
        Some(&made.controller)
    } else if let Some(dir) = controller_text.strip_prefix("policy:") {
        let dir = PathBuf::from(dir);
        loaded = sc::refined_controller(case, &dir, refinement)
            .map_err(|e| bad_input(format!("--controller policy:{}: {e:#}", dir.display())))?;
        Some(&loaded)
    } else {
        None
    };
    let constant = match &refined {
        Some(_) => None,
        None => {
            let text = controller_text.strip_prefix("const:").ok_or_else(|| {
                bad_input(format!(
                    "--controller: '{controller_text}' (expected synth, policy:DIR or const:U)"
                ))
            })?;
            let u = common::parse_number_list(text)
                .map_err(|e| bad_input(format!("--controller: {e}")))?;
            let ua = case.agent.input_space().expect("the agent has inputs");
            if u.len() != ua.dim() || !ua.contains(&u) {
                return Err(bad_input(format!(
                    "--controller: const:{text} is not an input of U of {} ({} component(s) in {:?})",
                    file.origin,
                    ua.dim(),
                    (0..ua.dim()).map(|i| ua.interval(i)).collect::<Vec<_>>()
                )));
            }
            Some(u)
        }
    };
    let dfa = Arc::new(sc::automaton(case)?);
    let mut rows = Vec::new();
    for &i in &selected {
        let s = &file.initial_states[i];
        let x0 = s.concrete();
        let summary = match (refined, &constant) {
            (Some(c), _) => sc::monte_carlo(case, c, dfa.clone(), &x0, &config)?,
            (None, Some(u)) => {
                sc::monte_carlo(case, &ConstController(u.clone()), dfa.clone(), &x0, &config)?
            }
            _ => unreachable!("a controller was chosen"),
        };
        let mut v = super::summary_json(&summary);
        let obj = v.as_object_mut().expect("object");
        obj.insert("name".into(), json!(s.name));
        obj.insert("x0".into(), json!(x0));
        obj.insert("p_robust".into(), json!(bounds[i]));
        obj.insert("discarded_by_class".into(), json!(summary.discarded_by_class));
        obj.insert("bound_holds".into(), json!(bounds[i].map(|p| summary.ci95_bounded.1 >= p)));
        rows.push(v);
    }
    let v = json!({
        "scenario": file.name,
        "kind": "contract",
        "model_file": file.origin,
        "controller": controller_text,
        "runs": runs,
        "seed": seed,
        "horizon": horizon,
        "theta": args.theta,
        "guarantee": guarantee,
        "initial_states": rows,
    });
    Ok(v)
}
