//! `surrogate synth`: robust synthesis on a scenario's abstraction.
//!
//! ```text
//! surrogate synth --scenario intersection --cells a,b,c,d --reading variance|std-dev
//!                 --gridding exact|compatible --labels all-faces|interior --eps E
//!                 --delta none|computed|const:X --initial containing|best-in-eps
//!                 [--sweeps N | --threshold T --max-sweeps N] [--upper-bound]
//!                 [--save DIR] [--json]
//! ```
//!
//! JSON keys (public): `p_robust` (one entry per initial state of the scenario, the lower
//! bound under `--initial`), `first_input` (the concrete input the policy applies there),
//! `sweeps`, `residual`, `stop_reason` (`converged`, `iteration-cap`, `sweep-count`),
//! `delta_range` (`[min, max]` of δ(x̂, û)), `wall_s`; also `scenario, reading, gridding,
//! labels, eps, delta, initial, cells, n_cells, n_inputs, formula, initial_states,
//! p_upper, memory_bytes, build_s, synth_s, sccs`.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use gmdp_core::{CellDelta, ConstCellDelta, Par};
use serde_json::{Value, json};
use synth::{CellChoice, Dfa, EpsBall, Stopping, SynthConfig, initial_value, synthesize};

use super::common::{self, bad_input, out};
use crate::conventions::NoiseReading;
use crate::intersection::Intersection;
use crate::intersection::synthesis::{self as glue, SaveInfo};
use crate::registry::ScenarioName;

/// Per-axis cell counts (an alias so that clap parses `a,b,c,d` as one value).
pub type Counts = Vec<usize>;

/// Arguments of `surrogate synth`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scenario name (intersection).
    #[arg(long)]
    pub scenario: String,
    /// Cells per axis, `a,b,c,d` (overrides the scenario's grid).
    #[arg(long, value_parser = common::parse_count_list)]
    pub cells: Option<Counts>,
    /// How the paper's N(·|0, c) is read.
    #[arg(long, default_value = "variance", value_parser = common::parse_reading)]
    pub reading: NoiseReading,
    /// Transition probabilities: `exact` cell integrals (error ±h/2) or the reference
    /// toolbox's `compatible` snapped-mean kernels (error ±h).
    #[arg(long, default_value = "exact")]
    pub gridding: String,
    /// Which region faces move by ε when labelling cells: `all-faces` or `interior`.
    #[arg(long, default_value = "all-faces")]
    pub labels: String,
    /// The output error ε of the relation (labels and the best-in-ε initial cell).
    #[arg(long, default_value = "0.2", value_parser = common::parse_nonnegative)]
    pub eps: f64,
    /// δ subtracted in every backup: `none`, `computed` (δ₁ + δ₂ + δ₃ of the case study)
    /// or `const:X`.
    #[arg(long, default_value = "computed")]
    pub delta: String,
    /// The norm of Theorem 2's offset in δ₂ (with `--delta computed`): `mahalanobis` (sound),
    /// `euclidean` or `appendix` (the paper's formulas, for comparison).
    #[arg(long, default_value = "mahalanobis")]
    pub delta2_norm: relations::ambiguity::DeltaNorm,
    /// Initial abstract state: `containing` cell or `best-in-eps` (value-maximising within ε).
    #[arg(long, default_value = "best-in-eps")]
    pub initial: String,
    /// A fixed number of sweeps (the reference tutorials use 60) instead of a threshold.
    #[arg(long, value_parser = common::parse_positive_usize)]
    pub sweeps: Option<usize>,
    /// Convergence threshold on the sup-norm change of a sweep.
    #[arg(long, default_value = "1e-6", value_parser = common::parse_nonnegative)]
    pub threshold: f64,
    /// Sweep cap when iterating to the threshold (reaching it is reported, never silent).
    #[arg(long, default_value = "10000", value_parser = common::parse_positive_usize)]
    pub max_sweeps: usize,
    /// Also compute an upper bound (interval iteration).
    #[arg(long)]
    pub upper_bound: bool,
    /// Memory limit of the operator and synthesis, in GiB.
    #[arg(long, default_value = "8", value_parser = common::parse_nonnegative)]
    pub memory_limit_gib: f64,
    /// Write the value field, the policy and grid metadata into this folder.
    #[arg(long)]
    pub save: Option<PathBuf>,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// Parses `--initial`.
pub fn parse_initial(text: &str) -> anyhow::Result<CellChoice> {
    match text {
        "containing" => Ok(CellChoice::Containing),
        "best-in-eps" | "best" => Ok(CellChoice::BestInEps),
        other => Err(bad_input(format!(
            "--initial: unknown convention '{other}' (expected containing or best-in-eps)"
        ))),
    }
}

/// `--delta`, parsed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum DeltaChoice {
    /// δ = 0.
    None,
    /// δ₁ + δ₂ + δ₃ of the case study.
    Computed,
    /// A constant.
    Const(f64),
}

impl DeltaChoice {
    /// The text form.
    pub fn describe(&self) -> String {
        match self {
            DeltaChoice::None => "none".into(),
            DeltaChoice::Computed => "computed".into(),
            DeltaChoice::Const(x) => format!("const:{x}"),
        }
    }
}

/// Parses `--delta`.
pub fn parse_delta(text: &str) -> anyhow::Result<DeltaChoice> {
    match text {
        "none" => Ok(DeltaChoice::None),
        "computed" => Ok(DeltaChoice::Computed),
        other => match other.strip_prefix("const:") {
            Some(v) => common::parse_probability(v)
                .map(DeltaChoice::Const)
                .map_err(|e| bad_input(format!("--delta: {e}"))),
            None => Err(bad_input(format!(
                "--delta: unknown δ '{other}' (expected none, computed or const:X with X in [0, 1])"
            ))),
        },
    }
}

/// Runs `surrogate synth`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let start = Instant::now();
    match ScenarioName::parse(&args.scenario)? {
        ScenarioName::Intersection => {}
    }
    let choice = parse_initial(&args.initial)?;
    let delta_choice = parse_delta(&args.delta)?;
    let case = Intersection::builtin(args.reading);
    let setup = glue::AbstractionSetup::parse(
        &case,
        &args.cells,
        &args.gridding,
        &args.labels,
        args.eps,
        args.memory_limit_gib,
    )?;
    let abs = glue::build_abstraction(&case, &setup).context("building the abstraction")?;
    let dfa = Dfa::from_formula_text(&case.params().spec.formula, abs.labels.propositions())
        .with_context(|| format!("the specification '{}'", case.params().spec.formula))?;
    let (delta, delta_parts): (Box<dyn CellDelta>, Value) = match delta_choice {
        DeltaChoice::None => (Box::new(ConstCellDelta(0.0)), Value::Null),
        DeltaChoice::Const(x) => (Box::new(ConstCellDelta(x)), Value::Null),
        DeltaChoice::Computed => glue::computed_delta(&case, &setup, &abs, args.delta2_norm)?,
    };
    let build_s = start.elapsed().as_secs_f64();
    let stopping = match args.sweeps {
        Some(n) => Stopping::Sweeps(n),
        None => Stopping::Converge { threshold: args.threshold, max_sweeps: args.max_sweeps },
    };
    let config = SynthConfig { stopping, upper_bound: args.upper_bound, par: Par::Rayon };
    let n_active = dfa.sweep_order().iter().map(|s| s.states.len()).sum();
    let memory_bytes =
        synth::memory_estimate(abs.grid.n_cells(), abs.inputs.len(), n_active, args.upper_bound)
            + abs.operator.scratch_bytes();
    let limit_bytes = (args.memory_limit_gib * (1u64 << 30) as f64) as u64;
    if memory_bytes > limit_bytes {
        return Err(bad_input(format!(
            "synthesis needs about {memory_bytes} bytes ({:.2} GiB) beyond the labelling, over the limit of {limit_bytes} bytes (--memory-limit-gib {})",
            memory_bytes as f64 / (1u64 << 30) as f64,
            args.memory_limit_gib
        )));
    }
    let t_synth = Instant::now();
    let result = synthesize(
        abs.operator.as_ref(),
        abs.labels.as_ref(),
        &dfa,
        delta.as_ref(),
        &config,
        &mut synth::NoObserver,
    )?;
    let synth_s = t_synth.elapsed().as_secs_f64();

    let ball = EpsBall::euclidean(abs.grid.dim(), args.eps);
    let mut initial_states = Vec::new();
    let mut p_robust = Vec::new();
    let mut p_upper = Vec::new();
    let mut first_input = Vec::new();
    for s in &case.params().initial_states {
        let iv = initial_value(
            &dfa,
            abs.labels.as_ref(),
            &result.lower,
            &result.policy,
            &abs.grid,
            &ball,
            choice,
            &s.proxy,
        );
        let up = result.upper.as_ref().and_then(|u| {
            initial_value(
                &dfa,
                abs.labels.as_ref(),
                u,
                &result.policy,
                &abs.grid,
                &ball,
                choice,
                &s.proxy,
            )
        });
        let u = iv.and_then(|v| v.input).map(|i| abs.inputs[i.index()].clone());
        p_robust.push(iv.map(|v| v.value));
        p_upper.push(up.map(|v| v.value));
        first_input.push(u.as_ref().map(|u| u[0]));
        initial_states.push(json!({
            "name": s.name,
            "x0": s.proxy,
            "cell": iv.map(|v| v.cell.index()),
            "cell_centre": iv.map(|v| glue::centre_of(&abs.grid, v.cell)),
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
            .map(|s| {
                initial_value(
                    &dfa,
                    abs.labels.as_ref(),
                    &result.lower,
                    &result.policy,
                    &abs.grid,
                    &ball,
                    c,
                    &s.proxy,
                )
                .map(|v| v.value)
            })
            .collect();
        by_convention.insert(c.as_str().to_string(), json!(values));
    }
    let sccs: Vec<Value> = result
        .lower_sccs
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
        .collect();
    let settings = json!({
        "reading": args.reading.as_str(),
        "gridding": args.gridding,
        "labels": args.labels,
        "eps": args.eps,
        "delta": delta_choice.describe(),
        "delta_parts": delta_parts,
        "initial": choice.as_str(),
        "delta_range": [delta.min(), delta.max()],
    });
    if let Some(dir) = &args.save {
        let info = SaveInfo {
            scenario: args.scenario.clone(),
            formula: case.params().spec.formula.clone(),
            settings: settings.clone(),
        };
        glue::save(dir, &info, &abs.grid, &abs.inputs, abs.labels.as_ref(), &dfa, &result)
            .with_context(|| format!("--save {}", dir.display()))?;
    }
    let wall_s = start.elapsed().as_secs_f64();
    if args.json {
        let v = json!({
            "p_robust": p_robust,
            "first_input": first_input,
            "sweeps": result.sweeps,
            "residual": result.stop.residual(),
            "stop_reason": result.stop.as_str(),
            "delta_range": [delta.min(), delta.max()],
            "wall_s": wall_s,
            "delta_parts": delta_parts,
            "p_robust_by_initial": by_convention,
            "scenario": args.scenario,
            "reading": args.reading.as_str(),
            "gridding": args.gridding,
            "labels": args.labels,
            "eps": args.eps,
            "delta": delta_choice.describe(),
            "initial": choice.as_str(),
            "cells": abs.grid.counts(),
            "n_cells": abs.grid.n_cells(),
            "n_inputs": abs.inputs.len(),
            "formula": case.params().spec.formula,
            "propositions": dfa.propositions(),
            "initial_states": initial_states,
            "p_upper": if args.upper_bound { json!(p_upper) } else { Value::Null },
            "memory_bytes": memory_bytes,
            "build_s": build_s,
            "synth_s": synth_s,
            "sccs": sccs,
            "saved": args.save.as_ref().map(|d| d.display().to_string()),
        });
        out(serde_json::to_string(&v)?);
    } else {
        out(format!(
            "scenario {} | reading {} | gridding {} | labels {} | ε {} | δ {} ∈ [{:.4}, {:.4}] | initial {}",
            args.scenario,
            args.reading,
            args.gridding,
            args.labels,
            args.eps,
            delta_choice.describe(),
            delta.min(),
            delta.max(),
            choice.as_str()
        ));
        out(format!(
            "grid {:?} = {} cells × {} inputs | {} sweeps, {} (residual {:.3e}) | build {:.2} s, synthesis {:.2} s",
            abs.grid.counts(),
            abs.grid.n_cells(),
            abs.inputs.len(),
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
                    s.name, s.proxy, args.eps
                )),
            }
        }
        if let Some(dir) = &args.save {
            out(format!("saved to {}", dir.display()));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flag_parsers() {
        assert_eq!(parse_initial("containing").unwrap(), CellChoice::Containing);
        assert_eq!(parse_initial("best-in-eps").unwrap(), CellChoice::BestInEps);
        assert!(parse_initial("nearest").unwrap_err().to_string().contains("--initial"));
        assert_eq!(parse_delta("none").unwrap(), DeltaChoice::None);
        assert_eq!(parse_delta("computed").unwrap(), DeltaChoice::Computed);
        assert_eq!(parse_delta("const:0.15").unwrap(), DeltaChoice::Const(0.15));
        let e = parse_delta("const:1.5").unwrap_err();
        assert!(e.to_string().contains("--delta") && e.to_string().contains("1.5"), "{e}");
        assert!(parse_delta("big").unwrap_err().to_string().contains("'big'"));
    }
}
