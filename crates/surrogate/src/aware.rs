//! `surrogate aware --file SITUATIONS.toml`: situational awareness (Theorem 3).
//!
//! ```text
//! surrogate aware --file FILE [--runs N] [--seed S] [--memory-limit-gib G] [--save DIR] [--json]
//! ```
//!
//! For each situation of the file (docs/model-files.md, "Situation files"): the chain of its
//! contract file (the inclusion, δ, synthesis; `surrogate synth --model`), the bound `p_i` at
//! its initial state, and a Monte Carlo of its concrete closed loop under its refined
//! controller; then `p* = Σ_i P_i p_i` (rounded down, `agc::situational_awareness`) beside
//! the Monte-Carlo counterpart `Σ_i P_i p_bounded,i`. `p*` is a guarantee when every
//! situation's bound is one.
//!
//! JSON keys (public): `p_star`, `guarantee`, `p_star_empirical`, `situations[]` (`name`,
//! `model`, `probability`, `initial_state`, `p_robust`, `guarantee`, `monte_carlo` with the
//! keys of `simulate`), `file`, `name`.

use std::path::PathBuf;
use std::sync::Arc;

use pipeline::contract::situations::SituationFile;
use pipeline::modelfile::read_model_text;
use pipeline::soundness::RefinementKind;
use pipeline::surrogate as sc;
use scenarios::registry::AnyModelFile;
use serde_json::json;

use super::common::{self, bad_input, out};

/// Arguments of `surrogate aware`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The situation file (TOML, `kind = "situations"`).
    #[arg(long)]
    pub file: PathBuf,
    /// Monte-Carlo episodes per situation (default: each contract file's).
    #[arg(long, value_parser = common::parse_positive_u64, allow_hyphen_values = true)]
    pub runs: Option<u64>,
    /// Seed of the Monte Carlo (default: each contract file's).
    #[arg(long, allow_hyphen_values = true)]
    pub seed: Option<u64>,
    /// Memory limit of each synthesis, in GiB.
    #[arg(long, default_value = "8", value_parser = common::parse_gib, allow_hyphen_values = true)]
    pub memory_limit_gib: f64,
    /// Save each situation's controller into `DIR/NAME` (NAME: the situation's name).
    #[arg(long)]
    pub save: Option<PathBuf>,
    /// Replace existing saved controllers.
    #[arg(long)]
    pub force: bool,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// Runs `surrogate aware`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let text = read_model_text(&args.file)?;
    let origin = args.file.display().to_string();
    let dir = args.file.parent().map(PathBuf::from).unwrap_or_default();
    let sa = SituationFile::parse(&text, &origin, &dir)?;
    let mut rows = Vec::new();
    let mut situations = Vec::new();
    let mut all_guaranteed = true;
    let mut empirical = 0.0;
    for s in &sa.situations {
        let (any, _) = AnyModelFile::load(&s.model)
            .map_err(|e| bad_input(format!("{origin}:{}: situations '{}': {e}", s.line, s.name)))?;
        let AnyModelFile::Contract(file) = any else {
            return Err(bad_input(format!(
                "{origin}:{}: situations '{}': {} is not a contract file (kind = \"contract\")",
                s.line,
                s.name,
                s.model.display()
            )));
        };
        let k = match &s.initial_state {
            None => 0,
            Some(n) => file.initial_states.iter().position(|x| &x.name == n).ok_or_else(|| {
                bad_input(format!(
                    "{origin}:{}: situations '{}': initial_state '{n}' is not an initial state of {}",
                    s.line,
                    s.name,
                    s.model.display()
                ))
            })?,
        };
        let mut sargs = crate::synth::Args::for_source(None, Some(&s.model));
        sargs.memory_limit_gib = args.memory_limit_gib;
        sargs.save = args.save.as_ref().map(|d| d.join(&s.name));
        sargs.force = args.force;
        if let Some(d) = &args.save {
            std::fs::create_dir_all(d)
                .map_err(|e| bad_input(format!("--save {}: {e}", d.display())))?;
        }
        let chain = crate::synth::contract::run_chain(&sargs, &file)?;
        let p_i = chain.summary["initial_states"][k]["p_robust"].as_f64();
        all_guaranteed &= chain.guarantee && p_i.is_some();
        let case = &file.case;
        let abs = &chain.prepared.abstraction;
        let coupling = match chain.settings.case.conventions.refinement {
            RefinementKind::Coupled => chain.prepared.coupling(chain.settings.case.gridding),
            RefinementKind::PerStep => None,
        };
        let controller = sc::controller(
            case,
            Arc::new(chain.dfa.clone()),
            Arc::new(chain.result.policy.clone()),
            Arc::new(chain.result.lower.clone()),
            Arc::new(abs.grid.clone()),
            chain.prepared.ball.clone(),
            chain.settings.initial,
            abs.inputs.points().to_vec(),
            coupling,
        )?;
        let runs = args.runs.unwrap_or(file.simulation.runs);
        let seed = args.seed.unwrap_or(file.simulation.seed);
        let horizon = file.simulation.horizon;
        common::check_monte_carlo(
            runs,
            horizon,
            args.memory_limit_gib,
            "--runs",
            "simulation.horizon",
        )?;
        let config = sc::mc_config(case, runs, seed, horizon);
        let x0 = file.initial_states[k].concrete();
        let mc = sc::monte_carlo(case, &controller, Arc::new(chain.dfa.clone()), &x0, &config)?;
        empirical += s.probability * mc.p_bounded;
        situations
            .push(agc::Situation { probability: s.probability, p_robust: p_i.unwrap_or(0.0) });
        let mut mcj = crate::simulate::summary_json(&mc);
        mcj["x0"] = json!(x0);
        rows.push(json!({
            "name": s.name,
            "model": s.model.display().to_string(),
            "probability": s.probability,
            "initial_state": file.initial_states[k].name,
            "p_robust": p_i,
            "guarantee": chain.guarantee,
            "not_a_guarantee": chain.summary["not_a_guarantee"],
            "delta_range": chain.summary["delta_range"],
            "cells": chain.summary["cells"],
            "sweeps": chain.summary["sweeps"],
            "first_input": chain.summary["initial_states"][k]["first_input"],
            "saved": chain.summary["saved"],
            "monte_carlo": mcj,
        }));
    }
    let p_star = agc::situational_awareness(&situations)
        .map_err(|e| bad_input(format!("{origin}: situations: {e}")))?;
    let v = json!({
        "file": origin,
        "name": sa.name,
        "p_star": p_star,
        "guarantee": all_guaranteed,
        "p_star_empirical": empirical,
        "situations": rows,
    });
    if args.json {
        out(serde_json::to_string(&v)?);
        return Ok(());
    }
    out(format!("situational awareness {} ({} situations)", sa.name, rows.len()));
    for r in &rows {
        out(format!(
            "  {}: P = {} | p = {} at {} | Monte Carlo p_bounded {:.4} [{:.4}, {:.4}] over {} runs{}",
            r["name"].as_str().unwrap_or("?"),
            r["probability"],
            r["p_robust"].as_f64().map_or("none (no related cell)".into(), |p| format!("{p:.4}")),
            r["initial_state"].as_str().unwrap_or("?"),
            r["monte_carlo"]["p_bounded"].as_f64().unwrap_or(f64::NAN),
            r["monte_carlo"]["ci95_bounded"][0].as_f64().unwrap_or(f64::NAN),
            r["monte_carlo"]["ci95_bounded"][1].as_f64().unwrap_or(f64::NAN),
            r["monte_carlo"]["runs"],
            if r["guarantee"] == json!(true) { "" } else { " (NOT A GUARANTEE)" }
        ));
    }
    out(format!(
        "p* = Σ P_i p_i = {p_star:.4}{} | Monte Carlo Σ P_i p_bounded,i = {empirical:.4}",
        if all_guaranteed {
            " (guarantee, Theorem 3)"
        } else {
            " — NOT A GUARANTEE: a situation's bound is not one"
        }
    ));
    Ok(())
}
