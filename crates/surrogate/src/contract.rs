//! The subcommands on contract files (`kind = "contract"`, docs/model-files.md): `synth`,
//! `check`, `simulate` and `export` run the surrogate chain of [`pipeline::surrogate`], and
//! `aware` (Theorem 3) combines several situations.
//!
//! Every run first proves the behavioural inclusion `S(N) ⊒ E`: a refuted or unproved
//! inclusion is the user's input (exit 2) with one line naming the file, the condition, the
//! state of E (by name), the observation and θ where it fails, and what fails there.
//!
//! JSON keys of `synth` (public, besides those of the intersection's `synth`): `inclusion`
//! (`holds`, `witness`, `witness_enclosure`, `hidden`, `proved`), `contract` (`theorem1`,
//! `delta1_max`, `delta2_max`, `delta3`, `delta_max`, `epsilon`), `initial_states[].x0`
//! (the state of `A × E`) and `.proxy` (its proxy point).

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use anyhow::Context;
use gmdp_core::{ConstController, McConfig, Par, ParamChoice};
use pipeline::DeltaSource;
use pipeline::contract::ContractFile;
use pipeline::saved::ModelKind;
use pipeline::soundness::{self, RefinementKind};
use pipeline::surrogate::{self as sc, CaseSettings, Prepared, SaveInfo, SurrogateCase};
use relations::{Counterexample, Inclusion};
use serde_json::{Value, json};
use synth::{CellChoice, Dfa, SynthConfig, Synthesis};

use crate::common::{self, bad_input, out};
use crate::synth::{self as synth_cmd};
use synth::Stopping;

/// The one-line refusal of a failed inclusion.
pub fn inclusion_failure(file: &ContractFile, verdict: &Inclusion) -> Option<String> {
    let case = &file.case;
    match verdict {
        Inclusion::Holds { .. } => None,
        Inclusion::Fails { counterexample, .. } => Some(format!(
            "{}: adversary: {}",
            file.origin,
            describe_counterexample(case, counterexample)
        )),
        Inclusion::Unproved { reason, .. } => Some(format!(
            "{}: adversary: the behavioural inclusion S(N) ⊒ E is not proved: {reason}",
            file.origin
        )),
    }
}

fn named(names: &[String], v: &[f64]) -> String {
    v.iter()
        .enumerate()
        .map(|(i, x)| format!("{} = {x:.6}", names.get(i).map_or("?", String::as_str)))
        .collect::<Vec<_>>()
        .join(", ")
}

/// A counterexample in words, with E's state, the observation and θ by name.
pub fn describe_counterexample(case: &SurrogateCase, cx: &Counterexample) -> String {
    let mut where_ = Vec::new();
    if let Some(x) = &cx.state {
        where_.push(format!("x^E: {}", named(&case.names.environment, x)));
    }
    if let Some(o) = &cx.observation {
        where_.push(format!("o = x^A: {}", named(&case.names.agent, o)));
    }
    if let Some(t) = &cx.theta {
        let n_pa = case.agent.param_dim();
        where_.push(format!(
            "θ^E: {}",
            named(&case.names.params[n_pa.min(case.names.params.len())..], t)
        ));
    }
    if let (Some(x), Some(o)) = (&cx.state, &cx.observation) {
        let theta = cx.theta.clone().unwrap_or_default();
        let eta: Vec<f64> = case
            .witness
            .iter()
            .map(|w| {
                w.eval(&|v| match v.slot {
                    gmdp_core::expr::Slot::State => x.get(v.idx()).copied().unwrap_or(f64::NAN),
                    gmdp_core::expr::Slot::Observation => {
                        o.get(v.idx()).copied().unwrap_or(f64::NAN)
                    }
                    gmdp_core::expr::Slot::Param => theta.get(v.idx()).copied().unwrap_or(f64::NAN),
                    _ => f64::NAN,
                })
            })
            .collect();
        where_.push(format!("η* = ({})", named(&case.names.hidden, &eta)));
    }
    let refuted = match &cx.refutation {
        Some(r) => format!(" — refuted for every η ∈ H: {}", r.statement),
        None => " — the witness fails there (no member of N was shown to work either)".into(),
    };
    format!(
        "the behavioural inclusion S(N) ⊒ E fails: {} at {}: {}{refuted}",
        cx.condition,
        if where_.is_empty() { "the models' sets".to_string() } else { where_.join("; ") },
        cx.detail
    )
}

fn counterexample_json(case: &SurrogateCase, cx: &Counterexample) -> Value {
    json!({
        "condition": cx.condition.to_string(),
        "state": cx.state,
        "observation": cx.observation,
        "theta": cx.theta,
        "detail": cx.detail,
        "refuted": cx.refutation.is_some(),
        "refutation": cx.refutation.as_ref().map(|r| r.statement.clone()),
        "message": describe_counterexample(case, cx),
    })
}

/// The `inclusion` JSON of a proved inclusion.
fn inclusion_json(case: &SurrogateCase, verdict: &Inclusion) -> Value {
    match verdict.certificate() {
        Some(c) => json!({
            "holds": true,
            "witness": c.witness().iter().map(|w| w.render(&|v| case.env_var_name(v))).collect::<Vec<_>>(),
            "witness_enclosure": c.witness_enclosure().iter().map(|i| [i.lo(), i.hi()]).collect::<Vec<_>>(),
            "hidden": (0..c.hidden().dim()).map(|i| { let (a, b) = c.hidden().interval(i); [a, b] }).collect::<Vec<_>>(),
            "hidden_names": case.names.hidden,
            "proved": c.proved(),
        }),
        None => match verdict.counterexample() {
            Some(cx) => json!({ "holds": false, "counterexample": counterexample_json(case, cx) }),
            None => json!({ "holds": false }),
        },
    }
}

/// Proves `S(N) ⊒ E` or refuses the file (exit 2).
fn proved_inclusion(file: &ContractFile) -> anyhow::Result<Inclusion> {
    let verdict = file.case.check_inclusion()?;
    if let Some(line) = inclusion_failure(file, &verdict) {
        return Err(bad_input(line));
    }
    Ok(verdict)
}

/// Theorem 1 on the case: the certificate with Proposition 1's antecedent.
fn theorem1(case: &SurrogateCase, verdict: &Inclusion) -> Result<agc::ProxyContract, String> {
    let certificate = verdict.certificate().ok_or("the inclusion is not proved")?.clone();
    let mor = case.agent_reduction().map_err(|e| e.to_string())?;
    let antecedent =
        relations::UniformSsr::from_agent_reduction(&mor, &case.simulator, &case.ambiguity)
            .map_err(|e| e.to_string())?;
    agc::ProxyContract::new(certificate, antecedent).map_err(|e| e.to_string())
}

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
        &mut obs,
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

/// `surrogate check --model FILE` on a contract file: the inclusion, δ₁, δ₂, δ₃ on the
/// grid, the memory estimate and the automaton, without synthesis.
pub fn check(
    args: &crate::check::Args,
    file: &ContractFile,
) -> anyhow::Result<(Value, Vec<String>)> {
    if args.reading.is_some() {
        return Err(bad_input(
            "--reading: applies to the intersection case study; a contract file names its noise convention",
        ));
    }
    let case = &file.case;
    let mut problems = Vec::new();
    let verdict = case.check_inclusion()?;
    if let Some(line) = inclusion_failure(file, &verdict) {
        problems.push(line);
    }
    let delta1: Vec<f64> = case.delta1_per_input()?.iter().map(|r| r.delta1).collect();
    let field = case.delta2_field(relations::DeltaNorm::Mahalanobis, None)?;
    let delta2_max = gmdp_core::DeltaField::sup(&field);
    let counts = args.cells.clone().unwrap_or_else(|| file.cells.clone());
    let eps = args.eps.unwrap_or(file.relation.epsilon);
    let gridding = match args.gridding.as_deref() {
        Some(w) => common::parse_gridding(w)?,
        None => file.gridding,
    };
    let grid = case.grid(&counts, 0)?;
    let system = case.system()?;
    let relation = pipeline::chain::gridding_relation(
        &system,
        &grid,
        sc::kernel(gridding),
        eps,
        &abstraction::LmiSettings::DEFAULT,
    );
    let delta3 = match &relation {
        Ok(r) => {
            json!({ "ok": true, "delta3": r.delta, "r": r.r, "route": r.route.name(), "verified": r.verification.verified })
        }
        Err(e) => {
            if file.delta() == DeltaSource::Computed {
                problems.push(format!("δ₃ ({} mode): {e}", gridding.name()));
            }
            json!({ "ok": false, "error": e.to_string() })
        }
    };
    let dfa = sc::automaton(case)?;
    let n_cells: usize = counts.iter().product();
    let memory = synth::memory_estimate_with(
        n_cells,
        case.inputs.len(),
        pipeline::chain::n_active(&dfa),
        false,
        true,
    );
    let limit = (args.memory_limit_gib * (1u64 << 30) as f64) as u64;
    if memory > limit {
        problems.push(format!(
            "synthesis needs about {memory} bytes ({:.2} GiB), over --memory-limit-gib {}",
            memory as f64 / (1u64 << 30) as f64,
            args.memory_limit_gib
        ));
    }
    let report = json!({
        "ok": problems.is_empty(),
        "scenario": file.name,
        "model_file": file.origin,
        "kind": "contract",
        "inclusion": inclusion_json(case, &verdict),
        "bi_holds": verdict.holds(),
        "theorem1": theorem1(case, &verdict).is_ok(),
        "delta1_per_input": delta1,
        "delta1_max": delta1.iter().copied().fold(0.0, f64::max),
        "delta2_max": delta2_max,
        "delta2_offsets": field.offsets().iter().map(|p| p.render(&|v| case.proxy_var_name(v))).collect::<Vec<_>>(),
        "delta3": delta3,
        "proxy_axes": case.proxy_axis_names(),
        "cells": counts,
        "n_cells": n_cells,
        "eps": eps,
        "gridding": gridding.name(),
        "memory_bytes": memory,
        "dfa_states": dfa.n_states(),
        "propositions": dfa.propositions(),
        "formula": case.formula,
        "problems": problems,
    });
    Ok((report, problems))
}

/// Prints a `check` report of a contract file.
pub fn print_check(report: &Value) {
    out(format!(
        "contract {} ({}) | proxy ({}) | grid {} = {} cells",
        report["scenario"].as_str().unwrap_or("?"),
        report["model_file"].as_str().unwrap_or("?"),
        report["proxy_axes"].as_array().map_or(String::new(), |a| a
            .iter()
            .filter_map(Value::as_str)
            .collect::<Vec<_>>()
            .join(", ")),
        report["cells"],
        report["n_cells"]
    ));
    let inc = &report["inclusion"];
    if inc["holds"] == json!(true) {
        out(format!(
            "inclusion S(N) ⊒ E: proved, witness {} ∈ {}",
            inc["witness"], inc["witness_enclosure"]
        ));
    } else {
        out(format!(
            "inclusion S(N) ⊒ E: NOT proved: {}",
            inc["counterexample"]["message"].as_str().unwrap_or("unproved")
        ));
    }
    out(format!(
        "δ₁ max {:.4e} | δ₂ max {:.4e} (offsets {}) | δ₃ {}",
        report["delta1_max"].as_f64().unwrap_or(0.0),
        report["delta2_max"].as_f64().unwrap_or(0.0),
        report["delta2_offsets"],
        report["delta3"]
    ));
    out(format!(
        "DFA {} states over {} | synthesis memory {} bytes",
        report["dfa_states"], report["propositions"], report["memory_bytes"]
    ));
    for p in report["problems"].as_array().into_iter().flatten() {
        out(format!("problem: {}", p.as_str().unwrap_or("?")));
    }
}

/// The initial states `--x0` selects: `all`, a 1-based index or a name.
fn select_x0(file: &ContractFile, text: Option<&str>) -> anyhow::Result<Vec<usize>> {
    let n = file.initial_states.len();
    match text {
        None | Some("all") => Ok((0..n).collect()),
        Some(t) => {
            if let Ok(k) = t.parse::<usize>() {
                return match k.checked_sub(1) {
                    Some(i) if i < n => Ok(vec![i]),
                    _ => Err(bad_input(format!(
                        "--x0: initial state {k} does not exist (the file has 1..={n})"
                    ))),
                };
            }
            file.initial_states.iter().position(|s| s.name == t).map(|i| vec![i]).ok_or_else(|| {
                let names: Vec<&str> =
                    file.initial_states.iter().map(|s| s.name.as_str()).collect();
                bad_input(format!(
                    "--x0: '{t}' is neither all, an index nor a name ({})",
                    names.join(", ")
                ))
            })
        }
    }
}

/// `surrogate simulate --model FILE` on a contract file: Monte Carlo of `A × E` under the
/// refined controller (`synth`, the default, or `policy:DIR`) or a constant input, from
/// each selected initial state, with the bound beside the statistics.
pub fn simulate(args: &crate::simulate::Args, file: &ContractFile) -> anyhow::Result<()> {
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
    let refined = if controller_text == "synth" {
        let mut sargs = synth_cmd::Args::for_source(None, Some(Path::new(&file.origin)));
        sargs.cells = args.cells.clone();
        sargs.gridding = args.gridding.clone();
        sargs.sweeps = args.sweeps;
        sargs.memory_limit_gib = args.memory_limit_gib;
        sargs.refinement = args.refinement.clone();
        let run = run_chain(&sargs, file)?;
        guarantee = run.guarantee;
        for (i, s) in run.summary["initial_states"].as_array().into_iter().flatten().enumerate() {
            bounds[i] = s["p_robust"].as_f64();
        }
        let abs = &run.prepared.abstraction;
        let coupling = match run.settings.case.conventions.refinement {
            RefinementKind::Coupled => run.prepared.coupling(run.settings.case.gridding),
            RefinementKind::PerStep => None,
        };
        Some(sc::controller(
            case,
            Arc::new(run.dfa.clone()),
            Arc::new(run.result.policy.clone()),
            Arc::new(run.result.lower.clone()),
            Arc::new(abs.grid.clone()),
            run.prepared.ball.clone(),
            run.settings.initial,
            abs.inputs.points().to_vec(),
            coupling,
        )?)
    } else if let Some(dir) = controller_text.strip_prefix("policy:") {
        let dir = PathBuf::from(dir);
        Some(
            sc::refined_controller(case, &dir, refinement)
                .map_err(|e| bad_input(format!("--controller policy:{}: {e:#}", dir.display())))?,
        )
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
        let summary = match (&refined, &constant) {
            (Some(c), _) => sc::monte_carlo(case, c, dfa.clone(), &x0, &config)?,
            (None, Some(u)) => {
                sc::monte_carlo(case, &ConstController(u.clone()), dfa.clone(), &x0, &config)?
            }
            _ => unreachable!("a controller was chosen"),
        };
        let mut v = crate::simulate::summary_json(&summary);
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
    if args.json {
        out(serde_json::to_string(&v)?);
    } else {
        out(format!(
            "contract {} | controller {} | {} runs (seed {}, horizon {})",
            file.name, controller_text, runs, seed, horizon
        ));
        for r in &rows {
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
        if !guarantee && controller_text == "synth" {
            out(
                "NOT A GUARANTEE: the synthesis behind the controller does not give one (see `surrogate synth`)",
            );
        }
    }
    Ok(())
}
