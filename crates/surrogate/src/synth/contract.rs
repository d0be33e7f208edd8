//! `surrogate synth --model FILE` on a contract file: the inclusion, δ, synthesis and the
//! bounds at the file's initial states (`run_chain`, shared with `simulate` and `aware`).

use std::time::Instant;

use anyhow::Context;
use gmdp_core::Par;
use pipeline::DeltaSource;
use pipeline::contract::ContractFile;
use pipeline::saved::ModelKind;
use pipeline::soundness::{self, RefinementKind};
use pipeline::surrogate::{self as sc, CaseSettings, Prepared, SaveInfo};
use serde_json::{Value, json};
use synth::{CellChoice, Dfa, Stopping, SynthConfig, Synthesis};

use crate::common::{self, bad_input, out};
use crate::contract::{inclusion_json, proved_inclusion, theorem1};

use super::{self as synth_cmd};

/// The settings of a run from the command line over the file.
pub struct RunSettings {
    /// The chain's settings.
    pub case: CaseSettings,
    /// The initial-cell rule.
    pub initial: CellChoice,
    /// Stopping rule.
    pub stopping: Stopping,
}

/// `synth`'s settings for a contract file (intersection-only flags are refused).
pub fn run_settings(args: &synth_cmd::Args, file: &ContractFile) -> anyhow::Result<RunSettings> {
    if args.reading.is_some() {
        return Err(bad_input(format!(
            "--reading: applies to the intersection case study; the contract file {} names its noise convention (std_devs, variances or cov)",
            file.origin
        )));
    }
    if args.ignore_quirks {
        return Err(bad_input("--ignore-quirks: a contract file has no reproduction quirks"));
    }
    if args.precision != gmdp_core::Precision::F64 {
        return Err(bad_input(format!(
            "--precision {}: contract files ({}) run in f64 only; single precision is implemented for --scenario intersection",
            args.precision.as_str(),
            file.origin
        )));
    }
    let labels = match args.labels.as_deref() {
        Some(word) => soundness::parse_faces(word)?,
        None => file.labels,
    };
    let conventions = synth_cmd::conventions_of(args, labels)?;
    let delta = match args.delta.as_deref() {
        Some(d) => synth_cmd::parse_delta(d)?,
        None => file.delta(),
    };
    let initial = match args.initial.as_deref() {
        Some(i) => synth_cmd::parse_initial(i)?,
        None => file.initial_cell(),
    };
    let sy = &file.synthesis;
    let fixed = match args.sweeps {
        Some(n) => Some(n),
        None if args.threshold.is_some() || args.max_sweeps.is_some() => None,
        None => sy.fixed_sweeps,
    };
    let stopping = match fixed {
        Some(n) => Stopping::Sweeps(n),
        None => Stopping::Converge {
            threshold: args.threshold.unwrap_or(sy.threshold),
            max_sweeps: args.max_sweeps.unwrap_or(sy.max_sweeps),
        },
    };
    let gridding = match args.gridding.as_deref() {
        Some(word) => common::parse_gridding(word)?,
        None => file.gridding,
    };
    let counts = args.cells.clone().unwrap_or_else(|| file.cells.clone());
    let n = file.case.proxy_state_space().dim();
    if counts.len() != n {
        return Err(bad_input(format!(
            "--cells: the proxy of {} has {n} axes ({}), got {} count(s)",
            file.origin,
            file.case.proxy_axis_names().join(", "),
            counts.len()
        )));
    }
    let eps = args.eps.unwrap_or(file.relation.epsilon);
    Ok(RunSettings {
        case: CaseSettings {
            counts,
            margin: args.grid_margin,
            gridding,
            epsilon: eps,
            relation_epsilon: eps,
            delta,
            delta2_norm: args.delta2_norm,
            conventions,
            memory_limit_gib: args.memory_limit_gib,
            precision: gmdp_core::Precision::F64,
        },
        initial,
        stopping,
    })
}

/// A synthesis of a contract file, with what `simulate` and `aware` need of it.
pub struct ChainRun {
    /// The prepared abstraction.
    pub prepared: Prepared,
    /// The automaton.
    pub dfa: Dfa,
    /// The synthesis.
    pub result: Synthesis,
    /// The JSON summary (`synth --json`).
    pub summary: Value,
    /// Whether the bounds are guarantees.
    pub guarantee: bool,
    /// The settings.
    pub settings: RunSettings,
}

/// Runs the chain of a contract file (inclusion, δ, synthesis, bounds; `--save`).
pub fn run_chain(args: &synth_cmd::Args, file: &ContractFile) -> anyhow::Result<ChainRun> {
    run_chain_with(args, file, None)
}

/// [`run_chain`] with a hook that sees every sweep after the command line's observer (and
/// may stop the run from its checkpoint hook), for the Python package.
pub fn run_chain_with(
    args: &synth_cmd::Args,
    file: &ContractFile,
    hook: Option<&mut dyn synth::Observer>,
) -> anyhow::Result<ChainRun> {
    let start = Instant::now();
    let case = &file.case;
    let rs = run_settings(args, file)?;
    let settings = &rs.case;
    let conv = settings.conventions;
    let verdict = proved_inclusion(file)?;
    let contract = theorem1(case, &verdict);
    let labels = soundness::faces_name(conv.faces);
    let fingerprint = format!(
        "contract {} | model {} | cells {:?} | margin {} | gridding {} | labels {} | reach {} | eps {:e} | delta {} | delta2 {} | {:?} | upper {}",
        file.name,
        case.fingerprint,
        settings.counts,
        settings.margin,
        settings.gridding.name(),
        labels,
        conv.reach.as_str(),
        settings.epsilon,
        settings.delta.name(),
        settings.delta2_norm.as_str(),
        rs.stopping,
        args.upper_bound
    );
    let outputs = synth_cmd::prepare_outputs(args, &fingerprint, rs.stopping)?;
    let resumed = outputs.resume.is_some();
    let mut obs = synth_cmd::observer(args, &fingerprint)?;
    let dfa = sc::automaton(case).map_err(|e| {
        bad_input(format!("{}: spec.formula: '{}': {e}", file.origin, case.formula))
    })?;
    let prepared = sc::prepare(case, settings)?;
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
    let config =
        SynthConfig { stopping: rs.stopping, upper_bound: args.upper_bound, par: Par::Rayon };
    let t_synth = Instant::now();
    let result = sc::synthesize(
        &prepared,
        &abs.labels,
        &dfa,
        prepared.delta.as_ref(),
        &config,
        &mut synth_cmd::Hooked { progress: &mut obs, hook },
        outputs.resume,
    )
    .map_err(|e| synth_cmd::resume_error(args, e))?;
    let synth_s = t_synth.elapsed().as_secs_f64();
    let value_at = |values: &synth::ValueField, c: CellChoice, x0: &[f64]| {
        sc::value_at(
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
    let mut first_input = Vec::new();
    let mut by_convention = serde_json::Map::new();
    for c in [CellChoice::Containing, CellChoice::BestInEps] {
        let values: Vec<Option<f64>> = file
            .initial_states
            .iter()
            .map(|s| value_at(&result.lower, c, &s.concrete()).map(|v| v.value))
            .collect();
        by_convention.insert(c.as_str().to_string(), json!(values));
    }
    for s in &file.initial_states {
        let x0 = s.concrete();
        let iv = value_at(&result.lower, rs.initial, &x0);
        let up = result.upper.as_ref().and_then(|u| value_at(u, rs.initial, &x0));
        let u = iv.and_then(|v| v.input).map(|i| inputs[i.index()].clone());
        p_robust.push(iv.map(|v| v.value));
        first_input.push(u.clone());
        initial_states.push(json!({
            "name": s.name,
            "x0": x0,
            "proxy": case.proxy_of(&x0),
            "cell": iv.and_then(|v| v.cell).map(|c| c.index()),
            "p_robust": iv.map(|v| v.value),
            "p_upper": up.map(|v| v.value),
            "dfa_state": iv.map(|v| v.dfa_state.index()),
            "first_input": u,
        }));
    }
    let mut voids = conv.voids();
    match (&settings.delta, &prepared.relation) {
        (DeltaSource::Computed, Some(rel)) if rel.verification.verified => {}
        (DeltaSource::Computed, _) => voids.push("the gridding relation did not verify".into()),
        _ => voids.push(format!(
            "δ = {}: not the relations' δ, nothing transfers to the concrete system",
            settings.delta.name()
        )),
    }
    if let Err(e) = &contract {
        voids.push(format!("Theorem 1 does not compose the relations: {e}"));
    }
    if settings.delta == DeltaSource::Computed {
        let field = case.delta2_field(settings.delta2_norm, None)?;
        voids.extend(crate::contract::delta2_norm_void(settings.delta2_norm, field.cov()));
    }
    let coupled = prepared.coupling_a_bar.is_some();
    if conv.refinement == RefinementKind::Coupled && !coupled {
        voids.push(
            "coupled refinement without a computed relation: the controller falls back to per-step"
                .into(),
        );
    }
    let guarantee = voids.is_empty();
    let delta = prepared.delta.as_ref();
    let label_reach: Vec<f64> =
        prepared.reach.clone().unwrap_or_else(|| vec![settings.epsilon; abs.grid.dim()]);
    let parts = &prepared.delta_parts;
    let contract_json = json!({
        "theorem1": match &contract {
            Ok(_) => "(A_r × S)(N) ⪯ A × E: the inclusion S(N) ⊒ E (assumption) and A_r ⪯ A (Proposition 1, antecedent)".to_string(),
            Err(e) => format!("not composed: {e}"),
        },
        "epsilon": settings.epsilon,
        "delta1_max": parts["delta1_per_input"].as_array().map(|a| a.iter().filter_map(Value::as_f64).fold(0.0, f64::max)),
        "delta2_max": parts["delta2_max_lifted"],
        "delta3": parts["delta3"],
        "delta_max": delta.max(),
    });
    let settings_json = json!({
        "gridding": settings.gridding.name(),
        "labels": labels,
        "label_reach": conv.reach.as_str(),
        "label_reach_values": label_reach,
        "first_letter": conv.first_letter.as_str(),
        "refinement": if coupled { conv.refinement.as_str() } else { "per-step" },
        "eps": settings.epsilon,
        "delta": settings.delta.name(),
        "delta_parts": parts,
        "initial": rs.initial.as_str(),
        "delta_range": [delta.min(), delta.max()],
        "guarantee": guarantee,
        "not_a_guarantee": voids,
    });
    if let (Some(dir), Some(stage)) = (&args.save, outputs.stage) {
        let info = SaveInfo {
            kind: ModelKind::Contract,
            scenario: &file.name,
            model_file: Some((&file.origin, &file.text)),
            settings: settings_json.clone(),
        };
        sc::save(stage, case, &info, &prepared, &dfa, &result)
            .with_context(|| format!("--save {}", dir.display()))?;
    }
    let summary = json!({
        "p_robust": p_robust,
        "first_input": first_input,
        "sweeps": result.sweeps,
        "residual": result.stop.residual(),
        "stop_reason": result.stop.as_str(),
        "delta_range": [delta.min(), delta.max()],
        "wall_s": start.elapsed().as_secs_f64(),
        "delta_parts": parts,
        "p_robust_by_initial": by_convention,
        "guarantee": guarantee,
        "not_a_guarantee": voids,
        "conventions": conv.json(),
        "label_reach": label_reach,
        "inclusion": inclusion_json(case, &verdict),
        "contract": contract_json,
        "scenario": file.name,
        "kind": "contract",
        "model_file": file.origin,
        "precision": "f64",
        "gridding": settings.gridding.name(),
        "labels": labels,
        "eps": settings.epsilon,
        "delta": settings.delta.name(),
        "initial": rs.initial.as_str(),
        "cells": abs.grid.counts(),
        "grid_margin": settings.margin,
        "proxy_axes": case.proxy_axis_names(),
        "n_cells": abs.grid.n_cells(),
        "n_inputs": inputs.len(),
        "formula": case.formula,
        "propositions": dfa.propositions(),
        "initial_states": initial_states,
        "memory_bytes": memory_bytes,
        "memory_resident_bytes": resident_bytes,
        "memory_peak_estimate_bytes": peak_estimate_bytes,
        "build_s": build_s,
        "relation_s": prepared.relation_s,
        "synth_s": synth_s,
        "resumed": resumed,
        "sweeps_this_run": obs.sweeps,
        "saved": args.save.as_ref().map(|d| d.display().to_string()),
    });
    Ok(ChainRun { prepared, dfa, result, summary, guarantee, settings: rs })
}

/// `surrogate synth --model FILE` on a contract file.
pub fn synth(args: &synth_cmd::Args, file: &ContractFile) -> anyhow::Result<()> {
    let run = run_chain(args, file)?;
    let v = &run.summary;
    if args.json {
        out(serde_json::to_string(v)?);
        return Ok(());
    }
    out(format!(
        "contract {} | proxy ({}) | gridding {} | ε {} | δ {} ∈ [{:.4}, {:.4}] | initial {}",
        file.name,
        file.case.proxy_axis_names().join(", "),
        v["gridding"].as_str().unwrap_or("?"),
        v["eps"],
        v["delta"].as_str().unwrap_or("?"),
        v["delta_range"][0].as_f64().unwrap_or(f64::NAN),
        v["delta_range"][1].as_f64().unwrap_or(f64::NAN),
        v["initial"].as_str().unwrap_or("?"),
    ));
    let inc = &v["inclusion"];
    out(format!(
        "inclusion S(N) ⊒ E proved: witness η* = ({}) ∈ {}",
        inc["witness"].as_array().map_or(String::new(), |w| w
            .iter()
            .filter_map(Value::as_str)
            .collect::<Vec<_>>()
            .join(", ")),
        inc["witness_enclosure"]
    ));
    out(format!(
        "δ₁ max {:.4e} | δ₂ max {:.4e} | δ₃ {:.4e} | {}",
        v["contract"]["delta1_max"].as_f64().unwrap_or(0.0),
        v["contract"]["delta2_max"].as_f64().unwrap_or(0.0),
        v["contract"]["delta3"].as_f64().unwrap_or(0.0),
        v["contract"]["theorem1"].as_str().unwrap_or("")
    ));
    out(format!(
        "grid {} = {} cells × {} inputs | {} sweeps, {} (residual {:.3e}) | build {:.2} s, synthesis {:.2} s",
        v["cells"],
        v["n_cells"],
        v["n_inputs"],
        v["sweeps"],
        v["stop_reason"].as_str().unwrap_or("?"),
        v["residual"].as_f64().unwrap_or(f64::NAN),
        v["build_s"].as_f64().unwrap_or(0.0),
        v["synth_s"].as_f64().unwrap_or(0.0)
    ));
    for s in v["initial_states"].as_array().into_iter().flatten() {
        match s["p_robust"].as_f64() {
            Some(p) => out(format!(
                "{}: p_robust {p:.4} | first input {}",
                s["name"].as_str().unwrap_or("?"),
                s["first_input"]
            )),
            None => out(format!(
                "{}: no cell is related to the proxy point {}",
                s["name"].as_str().unwrap_or("?"),
                s["proxy"]
            )),
        }
    }
    if run.guarantee {
        out(
            "guarantee: the bounds hold for the concrete closed loop A × E: P(ψ, or E leaves X^E before ψ is decided) ≥ p (docs/soundness.md)",
        );
    }
    let voids: Vec<String> = v["not_a_guarantee"]
        .as_array()
        .into_iter()
        .flatten()
        .filter_map(|s| s.as_str().map(str::to_string))
        .collect();
    for line in soundness::not_a_guarantee_lines(&voids) {
        out(line);
    }
    if let Some(dir) = &args.save {
        out(format!("saved to {}", dir.display()));
    }
    Ok(())
}
