//! `surrogate check --model FILE` on a contract file: the inclusion, δ₁, δ₂, δ₃ on the grid,
//! the memory estimate and the automaton, without synthesis.

use pipeline::DeltaSource;
use pipeline::contract::ContractFile;
use pipeline::surrogate as sc;
use serde_json::{Value, json};

use crate::common::{self, bad_input, out};
use crate::contract::{inclusion_failure, inclusion_json, theorem1};

/// `surrogate check --model FILE` on a contract file: the inclusion, δ₁, δ₂, δ₃ on the
/// grid, the memory estimate and the automaton, without synthesis.
/// A contract file's gridding relation on its grid, as `check` computes it: the cell counts,
/// the gridding and ε it was asked for (each the file's unless given) and the relation or why
/// there is none.
pub struct ContractRelation {
    /// Cells per proxy axis.
    pub counts: Vec<usize>,
    /// The gridding mode.
    pub gridding: pipeline::Gridding,
    /// The relation's ε.
    pub eps: f64,
    /// The relation (δ₃, r, the route), or the reason it does not exist at this ε.
    pub relation: Result<abstraction::GriddingRelation, abstraction::AbstractionError>,
}

/// [`ContractRelation`] of `file` with `cells`, `gridding` (`exact` or `compatible`) and
/// `eps` overriding the file's.
///
/// # Errors
/// A bad `gridding` or grid (input errors, exit 2).
pub fn contract_relation(
    file: &ContractFile,
    cells: Option<Vec<usize>>,
    gridding: Option<&str>,
    eps: Option<f64>,
) -> anyhow::Result<ContractRelation> {
    let case = &file.case;
    let counts = cells.unwrap_or_else(|| file.cells.clone());
    let eps = eps.unwrap_or(file.relation.epsilon);
    let gridding = match gridding {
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
    Ok(ContractRelation { counts, gridding, eps, relation })
}

pub fn check(args: &super::Args, file: &ContractFile) -> anyhow::Result<(Value, Vec<String>)> {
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
    let ContractRelation { counts, gridding, eps, relation } =
        contract_relation(file, args.cells.clone(), args.gridding.as_deref(), args.eps)?;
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
