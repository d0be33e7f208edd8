//! `surrogate check`: what a model file allows to check before a synthesis.
//!
//! ```text
//! surrogate check (--scenario NAME | --model FILE) [--cells a,b,…] [--gridding exact|compatible]
//!                 [--eps E] [--memory-limit-gib G] [--json]
//! ```
//!
//! For a linear file: the file validates; the grid (cells, widths, inputs, which operator
//! applies) and the memory estimate of the synthesis against the limit; the DFA (states,
//! kinds, SCCs); the ε-labels (per proposition the cells where it surely holds, may hold,
//! surely fails); the initial states (containing cell and its possible letters); and the
//! gridding relation in **both** gridding modes with its re-verification (δ, r, route,
//! invariance ratio, output margin). Exit code 2 when the file's own configuration cannot be
//! synthesised (memory over the limit, no relation at ε while δ is computed).
//!
//! For the intersection template (and `--scenario intersection`): the behavioural inclusion
//! `S ⊒ E` (Theorem 1's premise), δ₁ and δ₂ (as `surrogate deltas`), and δ₃ of the file's
//! grid in both modes.
//!
//! JSON keys: `ok, scenario, model_file, kind`; linear: `grid, memory, dfa, labels,
//! initial_states, relation` (per mode), `problems`; intersection: `bi_holds, delta1_max,
//! delta2_max, delta3` (per mode), `problems`.

pub mod contract;

use std::path::PathBuf;

use abstraction::memory::MemoryLimit;
use abstraction::model::FactoredModel;
use gmdp_core::{CellLocator, DfaStateId, Labelling, StateId};
use serde_json::{Value, json};
use synth::StateKind;

use super::common::{self, bad_input, out};
use pipeline::chain;
use pipeline::linear::{self, Overrides, Settings};
use pipeline::{DeltaSource, Gridding, ModelFile};
use scenarios::conventions::NoiseReading;
use scenarios::intersection::Intersection;
use scenarios::intersection::chain as case_chain;
use scenarios::intersection::file::IntersectionFile;
use scenarios::registry::{self, Source};

/// Arguments of `surrogate check`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scenario name: intersection, carpark1d, carpark2d, carpark2d-36, package-delivery.
    #[arg(long)]
    pub scenario: Option<String>,
    /// A model file (TOML, docs/model-files.md).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Cells per state axis (overrides the file's grid).
    #[arg(long, value_parser = common::parse_count_list, allow_hyphen_values = true)]
    pub cells: Option<common::CellCounts>,
    /// The gridding mode the memory estimate and the verdict refer to (default: the file's).
    #[arg(long)]
    pub gridding: Option<String>,
    /// ε (overrides the file's).
    #[arg(long, value_parser = common::parse_nonnegative, allow_hyphen_values = true)]
    pub eps: Option<f64>,
    /// How the paper's N(·|0, c) is read (intersection).
    #[arg(long, value_parser = common::parse_reading)]
    pub reading: Option<NoiseReading>,
    /// Memory limit of the synthesis, in GiB.
    #[arg(long, default_value = "8", value_parser = common::parse_gib, allow_hyphen_values = true)]
    pub memory_limit_gib: f64,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// Runs `surrogate check`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let source = registry::resolve(args.scenario.as_deref(), args.model.as_deref())?;
    let contract = matches!(source, Source::Contract(_));
    let (report, problems) = match source {
        Source::Linear { file, .. } => check_linear(&args, &file)?,
        Source::Intersection(file) => check_intersection(&args, file.as_deref())?,
        Source::Contract(file) => contract::check(&args, &file)?,
    };
    if args.json {
        out(serde_json::to_string(&report)?);
    } else if contract {
        contract::print_check(&report);
    } else {
        print_report(&report);
    }
    if problems.is_empty() { Ok(()) } else { Err(bad_input(problems.join("; "))) }
}

fn relation_json(file: &ModelFile, settings: &Settings, cells: &[usize]) -> Value {
    match linear::grid(file, settings).and_then(|grid| linear::relation(file, settings, &grid)) {
        Ok(r) => json!({
            "ok": true,
            "delta": r.delta,
            "r": r.r,
            "route": r.route.name(),
            "verified": r.verification.verified,
            "invariance_ratio": r.verification.invariance_ratio,
            "invariance_ratio_attained": r.verification.invariance_ratio_attained,
            "output_margin": r.verification.output_margin,
            "lambda": r.lambda,
            "error_half_widths": settings.kernel().error_half_widths(&abstraction::grid::Grid::new(file.model.state_space.clone(), cells.to_vec()).expect("checked")),
            "method": r.verification.method,
        }),
        Err(e) => json!({ "ok": false, "error": format!("{e:#}") }),
    }
}

/// The label census: per proposition, cells where it surely holds, may hold, surely fails.
fn label_census(labels: &dyn Labelling, n_cells: usize) -> Vec<Value> {
    let sets = labels.letter_sets();
    let n_props = labels.propositions().len();
    let mut counts = vec![[0u64; 3]; n_props];
    let mut ids = vec![0; 4096.min(n_cells.max(1))];
    let mut first = 0;
    while first < n_cells {
        let len = (n_cells - first).min(ids.len());
        labels.fill_letter_sets(StateId::new(first), &mut ids[..len]);
        for &id in &ids[..len] {
            let letters = &sets[id as usize];
            for (p, c) in counts.iter_mut().enumerate() {
                let with = letters.iter().filter(|l| *l >> p & 1 == 1).count();
                let k = if with == letters.len() {
                    0
                } else if with > 0 {
                    1
                } else {
                    2
                };
                c[k] += 1;
            }
        }
        first += len;
    }
    labels
        .propositions()
        .iter()
        .zip(&counts)
        .map(|(name, c)| json!({ "proposition": name, "surely": c[0], "possibly": c[1], "never": c[2] }))
        .collect()
}

/// Grids beyond this many cells are not scanned for the label census.
const CENSUS_LIMIT: usize = 50_000_000;

/// The report of `check` on a linear model file and its problems (what `--json` prints).
pub fn check_linear(args: &Args, file: &ModelFile) -> anyhow::Result<(Value, Vec<String>)> {
    super::common::refuse_reading_for_model_file(args.reading.as_ref())?;
    let gridding = super::common::parse_gridding_arg(args.gridding.as_deref())?;
    let overrides = Overrides {
        cells: args.cells.clone(),
        gridding,
        epsilon: args.eps,
        ..Overrides::default()
    };
    let settings = Settings::resolve(file, &overrides)?;
    let mut problems = Vec::new();
    let dfa = linear::automaton(file)?;
    let sccs: Vec<Value> = dfa
        .sweep_order()
        .iter()
        .map(|s| json!({ "states": s.states.iter().map(|q| q.index()).collect::<Vec<_>>(), "cyclic": s.cyclic }))
        .collect();
    let kinds: Vec<&str> = (0..dfa.n_states())
        .map(|q| match dfa.kind(DfaStateId::new(q)) {
            StateKind::Accepting => "accepting",
            StateKind::Sink => "sink",
            StateKind::Active => "active",
        })
        .collect();
    let dfa_json = json!({
        "states": dfa.n_states(),
        "initial": dfa.initial().index(),
        "kinds": kinds,
        "descriptions": (0..dfa.n_states()).map(|q| dfa.describe(DfaStateId::new(q)).to_string()).collect::<Vec<_>>(),
        "sccs": sccs,
        "propositions": dfa.propositions(),
    });
    let grid = linear::grid(file, &settings)?;
    let inputs = linear::inputs(file)?;
    let axes = linear::output_axes(file);
    let std_devs = linear::grid_std_devs(file, &settings);
    let route = match &std_devs {
        Ok(sd) => match FactoredModel::from_linear(
            grid.clone(),
            inputs.clone(),
            &file.model.nominal_a(),
            &file.model.b,
            Some(&file.model.offset),
            sd,
        ) {
            Ok(_) => "tensor".to_string(),
            Err(abstraction::AbstractionError::Structure { .. }) => "sparse".to_string(),
            Err(e) => format!("none ({e})"),
        },
        Err(e) => format!("none ({e:#})"),
    };
    if let Err(e) = &axes {
        problems.push(format!("{e:#}"));
    }
    if let Err(e) = &std_devs {
        problems.push(format!("{e:#}"));
    }
    let limit = MemoryLimit::gib(args.memory_limit_gib);
    // The memory estimate without building anything: build_abstraction refuses before it
    // allocates, so a failure here is the estimate itself.
    let memory = if axes.is_ok() && std_devs.is_ok() {
        // The labels' reach from the relation when δ is computed (as synth does).
        let reach = linear::delta(file, &settings, &grid)
            .ok()
            .and_then(|d| linear::label_reach(&settings, &d));
        match linear::build_abstraction(file, &settings, chain::n_active(&dfa), limit, reach) {
            Ok(abs) => {
                let census = if grid.n_cells() <= CENSUS_LIMIT {
                    json!(label_census(&abs.labels, grid.n_cells()))
                } else {
                    json!(format!("not scanned: {} cells exceed {CENSUS_LIMIT}", grid.n_cells()))
                };
                Some((
                    json!({ "ok": true, "bytes": abs.memory.total(), "limit_bytes": limit.bytes, "parts": abs.memory.parts.iter().map(|(w, b)| json!([w, b])).collect::<Vec<_>>() }),
                    census,
                    Some(abs),
                ))
            }
            Err(e) => {
                problems.push(format!("{e:#}"));
                Some((
                    json!({ "ok": false, "error": format!("{e:#}"), "limit_bytes": limit.bytes }),
                    Value::Null,
                    None,
                ))
            }
        }
    } else {
        None
    };
    let (memory_json, census, abs) = memory.unwrap_or((Value::Null, Value::Null, None));
    let initial_states: Vec<Value> = file
        .initial_states
        .iter()
        .map(|(name, x0)| {
            let cell = grid.containing_cell(x0);
            let letters = match (&abs, cell) {
                (Some(a), Some(c)) => json!(a.labels.letter_sets()[a.labels.letter_set_of(c) as usize]
                    .iter()
                    .map(|l| (0..dfa.propositions().len()).filter(|p| l >> p & 1 == 1).map(|p| dfa.propositions()[p].clone()).collect::<Vec<_>>())
                    .collect::<Vec<_>>()),
                _ => Value::Null,
            };
            json!({ "name": name, "x0": x0, "containing_cell": cell.map(|c| c.index()), "possible_letters": letters })
        })
        .collect();
    let mut relation = serde_json::Map::new();
    for mode in [Gridding::Exact, Gridding::Compatible] {
        let o = Overrides { gridding: Some(mode), ..overrides.clone() };
        let s = Settings::resolve(file, &o)?;
        let r = relation_json(file, &s, &s.cells);
        if mode == settings.gridding
            && settings.delta == DeltaSource::Computed
            && r["ok"] == json!(false)
        {
            problems.push(format!(
                "relation ({} mode): {}",
                mode.name(),
                r["error"].as_str().unwrap_or("?")
            ));
        }
        relation.insert(mode.name().to_string(), r);
    }
    let report = json!({
        "ok": problems.is_empty(),
        "scenario": file.name,
        "model_file": file.origin,
        "kind": "linear",
        "state_dim": file.model.a.nrows(),
        "input_dim": file.model.b.ncols(),
        "output_dim": file.output_dim(),
        "noise_std_devs": file.model.noise_cov.std_devs(),
        "noise_diagonal": file.model.noise_cov.is_diagonal(),
        "noise_truncated": matches!(file.model.noise, gmdp_core::Noise::Truncated(_)),
        "parameters": file.model.params.as_ref().map(|p| p.to_string()),
        "gridding": settings.gridding.name(),
        "eps": settings.epsilon,
        "delta_source": settings.delta.name(),
        "guarantee": settings.guarantee(),
        "notes": settings.notes,
        "grid": {
            "cells": grid.counts(),
            "n_cells": grid.n_cells(),
            "widths": grid.widths(),
            "n_inputs": inputs.len(),
            "route": route,
        },
        "memory": memory_json,
        "dfa": dfa_json,
        "labels": census,
        "initial_states": initial_states,
        "relation": relation,
        "problems": problems,
    });
    Ok((report, problems))
}

/// The report of `check` on the intersection and its problems (what `--json` prints).
pub fn check_intersection(
    args: &Args,
    file: Option<&IntersectionFile>,
) -> anyhow::Result<(Value, Vec<String>)> {
    let reading = args.reading.or(file.map(|f| f.reading)).unwrap_or(NoiseReading::Variance);
    let case = match file {
        Some(f) => Intersection::new(f.params.clone(), reading),
        None => Intersection::builtin(reading),
    };
    let name = file.map_or("intersection".to_string(), |f| f.name.clone());
    let dargs = super::deltas::Args {
        scenario: name.clone(),
        reading,
        delta2_norm: relations::DeltaNorm::Mahalanobis,
        json: true,
        csv: None,
        no_csv: true,
        grid: 61,
        hidden: None,
    };
    let computed = super::deltas::compute_for(&case, &dargs)?;
    let deltas = super::deltas::report_json(&dargs, &computed, None);
    let cells = args
        .cells
        .clone()
        .or(file.map(|f| f.cells.clone()))
        .unwrap_or_else(|| case_chain::DEFAULT_CELLS.to_vec());
    let eps = args.eps.or(file.map(|f| f.epsilon)).unwrap_or(0.2);
    let mut problems = Vec::new();
    if deltas["bi_holds"] != json!(true) {
        problems.push("the behavioural inclusion S ⊒ E is not proved".to_string());
    }
    let mut delta3 = serde_json::Map::new();
    for gridding in [Gridding::Exact, Gridding::Compatible] {
        let name = gridding.name();
        let mode = case_chain::kernel(gridding);
        let v = match scenarios::intersection::gridding::delta3(&case, &cells, mode, eps) {
            Ok(r) => {
                json!({ "ok": true, "delta3": r.delta, "r": r.r, "route": r.route.name(), "verified": r.verification.verified, "invariance_ratio": r.verification.invariance_ratio })
            }
            Err(e) => json!({ "ok": false, "error": format!("{e:#}") }),
        };
        let own_mode = file.map_or(Gridding::Exact, |f| f.gridding);
        let own_delta = file.map_or(DeltaSource::Computed, |f| f.delta);
        if v["ok"] == json!(false) && own_delta == DeltaSource::Computed && own_mode == gridding {
            problems.push(format!("δ₃ ({name} mode): {}", v["error"].as_str().unwrap_or("?")));
        }
        delta3.insert(name.to_string(), v);
    }
    let report = json!({
        "ok": problems.is_empty(),
        "scenario": name,
        "model_file": file.map(|f| f.origin.clone()),
        "kind": "intersection",
        "reading": reading.as_str(),
        "bi_holds": deltas["bi_holds"],
        "bi_witness": deltas["bi_witness"],
        "bi_counterexample": deltas["bi_counterexample"],
        "bi_unproved": deltas["bi_unproved"],
        "delta1_max": deltas["delta1_max"],
        "delta2_max": deltas["delta2_max"],
        "delta2_norm": deltas["delta2_norm"],
        "contract": deltas["contract"],
        "cells": cells,
        "eps": eps,
        "delta3": delta3,
        "problems": problems,
    });
    Ok((report, problems))
}

fn print_report(v: &Value) {
    out(format!(
        "{} {} ({}): {}",
        v["kind"].as_str().unwrap_or("?"),
        v["scenario"].as_str().unwrap_or("?"),
        v["model_file"].as_str().unwrap_or("built in"),
        if v["ok"] == json!(true) { "OK" } else { "PROBLEMS" }
    ));
    if v["kind"] == json!("intersection") {
        out(format!(
            "behavioural inclusion S ⊒ E: {} | δ₁ max {:.6} | δ₂ max {:.6} ({})",
            if v["bi_holds"] == json!(true) { "HOLDS" } else { "NOT PROVED" },
            v["delta1_max"].as_f64().unwrap_or(f64::NAN),
            v["delta2_max"].as_f64().unwrap_or(f64::NAN),
            v["delta2_norm"].as_str().unwrap_or("?")
        ));
        for (mode, r) in v["delta3"].as_object().into_iter().flatten() {
            match r["ok"].as_bool() {
                Some(true) => out(format!(
                    "δ₃ on cells {} at ε = {} ({mode}): {:.6} (r = {:.4}, {}, verified {})",
                    v["cells"],
                    v["eps"],
                    r["delta3"].as_f64().unwrap_or(f64::NAN),
                    r["r"].as_f64().unwrap_or(f64::NAN),
                    r["route"].as_str().unwrap_or("?"),
                    r["verified"]
                )),
                _ => out(format!("δ₃ ({mode}): {}", r["error"].as_str().unwrap_or("?"))),
            }
        }
    } else {
        let g = &v["grid"];
        out(format!(
            "model: {} states, {} inputs, {} outputs; noise std devs {} (diagonal {}, truncated {})",
            v["state_dim"],
            v["input_dim"],
            v["output_dim"],
            v["noise_std_devs"],
            v["noise_diagonal"],
            v["noise_truncated"]
        ));
        out(format!(
            "grid {} = {} cells (widths {}) × {} inputs, {} operator",
            g["cells"],
            g["n_cells"],
            g["widths"],
            g["n_inputs"],
            g["route"].as_str().unwrap_or("?")
        ));
        match v["memory"]["ok"].as_bool() {
            Some(true) => out(format!(
                "memory: {:.3} GiB estimated, limit {:.3} GiB",
                v["memory"]["bytes"].as_f64().unwrap_or(0.0) / (1u64 << 30) as f64,
                v["memory"]["limit_bytes"].as_f64().unwrap_or(0.0) / (1u64 << 30) as f64
            )),
            Some(false) => out(format!("memory: {}", v["memory"]["error"].as_str().unwrap_or("?"))),
            None => {}
        }
        let d = &v["dfa"];
        out(format!(
            "DFA: {} states {} (initial {}), SCCs {}",
            d["states"], d["kinds"], d["initial"], d["sccs"]
        ));
        for l in v["labels"].as_array().into_iter().flatten() {
            out(format!(
                "label {}: surely in {} cells, possibly {}, never {}",
                l["proposition"].as_str().unwrap_or("?"),
                l["surely"],
                l["possibly"],
                l["never"]
            ));
        }
        for s in v["initial_states"].as_array().into_iter().flatten() {
            out(format!(
                "initial state {} {}: cell {} with letters {}",
                s["name"].as_str().unwrap_or("?"),
                s["x0"],
                s["containing_cell"],
                s["possible_letters"]
            ));
        }
        for (mode, r) in v["relation"].as_object().into_iter().flatten() {
            match r["ok"].as_bool() {
                Some(true) => out(format!(
                    "gridding relation ({mode}, ε = {}): δ = {:.6}, r = {:.6}, {}, verified {} (invariance ratio {:.6} ≤ 1, output margin {:.3e} ≥ 0)",
                    v["eps"],
                    r["delta"].as_f64().unwrap_or(f64::NAN),
                    r["r"].as_f64().unwrap_or(f64::NAN),
                    r["route"].as_str().unwrap_or("?"),
                    r["verified"],
                    r["invariance_ratio"].as_f64().unwrap_or(f64::NAN),
                    r["output_margin"].as_f64().unwrap_or(f64::NAN)
                )),
                _ => out(format!(
                    "gridding relation ({mode}): {}",
                    r["error"].as_str().unwrap_or("?")
                )),
            }
        }
        for n in v["notes"].as_array().into_iter().flatten() {
            out(format!("note: {}", n.as_str().unwrap_or("")));
        }
    }
}
