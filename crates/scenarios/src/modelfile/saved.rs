//! Saved controllers of model files (`surrogate synth --model FILE --save DIR`) and their
//! loading back (`surrogate simulate --controller policy:DIR`).
//!
//! Folder, written as a unit ([`crate::folder`]: a temporary sibling swapped into place,
//! sealed by `manifest.json` with every file's size and checksum, the model fingerprint and
//! the grid; loading verifies all of it, then the value ranges and the policy entries):
//!
//! | file | content |
//! | --- | --- |
//! | `header.json` | format tag, the model's name and fingerprint, formula (or `null` for a hand DFA), propositions, DFA kinds, grid, inputs, settings, the relation's `D`, stopping data, `delta`, `p_robust`, file names |
//! | `model.toml` | the model file itself (the folder is self-contained) |
//! | `value_q{q}.f64` | `V_q` per cell for each active DFA state `q`, little-endian f64 |
//! | `policy_q{q}.u64` | the packed policy of `q`, little-endian u64 words |
//! | `p_initial.f64` | per cell, the value with the DFA in its initial state before reading the cell's label |
//! | `report.md` | the run in words: model, settings, δ, sweeps, the values at the initial states |
//! | `manifest.json` | the seal: format, folder format, model fingerprint, grid, each file's size and checksum |
//!
//! The header is read by key: keys it does not know are ignored, so later versions may add
//! fields (the format tag changes only when a known key changes its meaning).
//!
//! The value and policy files have the layout of the intersection's folders
//! ([`crate::intersection::synthesis`]), so `xtask/storm_check.py` reads both.

use std::path::Path;
use std::sync::Arc;

use abstraction::grid::Grid;
use anyhow::{Context, bail};
use gmdp_core::DfaStateId;
use serde_json::{Value, json};
use synth::{CellChoice, Dfa, EpsBall, PackedInputs, Policy, StateKind, ValueField};

use super::pipeline::{self, Run, Settings};
use super::{ModelFile, SpecSource};
use crate::cli::bad_input;
use crate::folder::{Staging, Verified};

/// The format tag of model-file folders.
pub const SAVE_FORMAT: &str = "surrogate-model-synth/1";

/// A 64-bit FNV-1a hash of `bytes`, as 16 hex digits (a fingerprint, not a security hash).
pub fn fingerprint(bytes: &[u8]) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in bytes {
        h ^= *b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    format!("{h:016x}")
}

/// Refuses to write into an existing, non-empty folder unless `force` (the `--force` rule).
pub fn check_output_dir(dir: &Path, flag: &str, force: bool) -> anyhow::Result<()> {
    if force {
        return Ok(());
    }
    match std::fs::read_dir(dir) {
        Ok(mut entries) => {
            if entries.next().is_some() {
                return Err(bad_input(format!(
                    "{flag} {}: the folder exists and is not empty; pass --force to overwrite it",
                    dir.display()
                )));
            }
            Ok(())
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::NotADirectory => {
            Err(bad_input(format!("{flag} {}: exists and is not a folder", dir.display())))
        }
        Err(e) => Err(anyhow::Error::new(e).context(format!("{flag} {}", dir.display()))),
    }
}

fn kinds_json(dfa: &Dfa) -> Vec<&'static str> {
    (0..dfa.n_states())
        .map(|q| match dfa.kind(DfaStateId::new(q)) {
            StateKind::Accepting => "accepting",
            StateKind::Sink => "sink",
            StateKind::Active => "active",
        })
        .collect()
}

/// The settings part of the header.
pub fn settings_json(settings: &Settings) -> Value {
    json!({
        "cells": settings.cells,
        "gridding": pipeline::gridding_name(settings.gridding),
        "truncation": settings.truncation,
        "eps": settings.epsilon,
        "delta_source": pipeline::delta_source_name(settings.delta),
        "initial": pipeline::initial_cell_name(settings.initial_cell),
        "stopping": format!("{:?}", settings.stopping),
        "quirk_grid_std_devs": settings.quirk_grid_std_devs,
        "guarantee": settings.guarantee(),
        "not_a_guarantee": settings.voids(),
        "labels": crate::soundness::faces_name(settings.conventions.faces),
        "label_reach": settings.conventions.reach.as_str(),
        "first_letter": settings.conventions.first_letter.as_str(),
        "refinement": settings.conventions.refinement.as_str(),
        "notes": settings.notes,
        "fingerprint": settings.fingerprint(),
    })
}

/// Saves a run through `stage` (from [`Staging::prepare`], before the run) and puts the
/// folder in place; `text` is the model file's text and `summary` the JSON summary of the
/// run (merged as `summary`).
pub fn save(
    stage: Staging,
    file: &ModelFile,
    text: &str,
    run: &Run,
    summary: &Value,
) -> anyhow::Result<()> {
    let mut stage = stage;
    let grid = &run.abstraction.grid;
    let dfa = &run.dfa;
    let result = &run.synthesis;
    let n = grid.n_cells();
    let (value_files, policy_files) = crate::intersection::synthesis::write_arrays(
        &mut stage,
        n,
        &run.abstraction.labels,
        dfa,
        result,
    )?;
    stage.write("model.toml", |w| w.write_all(text.as_bytes()))?;
    let formula = match &file.spec {
        SpecSource::Formula(f) => json!(f),
        SpecSource::Dfa(_) => Value::Null,
    };
    let domain = grid.domain();
    let header = json!({
        "format": SAVE_FORMAT,
        "byte_order": "little-endian",
        "scenario": file.name,
        "model_file": file.origin,
        "model_fingerprint": fingerprint(text.as_bytes()),
        "formula": formula,
        "propositions": dfa.propositions(),
        "dfa": { "n_states": dfa.n_states(), "initial": dfa.initial().index(), "kinds": kinds_json(dfa) },
        "grid": { "lower": domain.lower(), "upper": domain.upper(), "counts": grid.counts() },
        "n_cells": n,
        "n_inputs": run.abstraction.inputs.len(),
        "inputs": run.abstraction.inputs.points(),
        "bits_per_input": synth::bits_per_input(run.abstraction.inputs.len()),
        "settings": settings_json(&run.settings),
        "relation_d": run.delta.relation.as_ref().map(|r| pipeline::matrix_rows(&r.d)),
        "coupling_a_bar": run.delta.relation.as_ref().map(|r| {
            let problem = pipeline::gridding_problem(file, &run.settings, grid);
            pipeline::matrix_rows(&problem.closed_loop(&r.g, r.k.as_ref()))
        }),
        "label_reach_values": run.abstraction.labels.reach(),
        "delta": run.delta.delta,
        "sweeps": result.sweeps,
        "residual": result.stop.residual(),
        "stop_reason": result.stop.as_str(),
        "files": { "values": value_files, "policy": policy_files, "p_initial": "p_initial.f64" },
        "summary": summary,
    });
    stage.write("header.json", |w| {
        w.write_all(
            serde_json::to_string_pretty(&header).map_err(std::io::Error::other)?.as_bytes(),
        )
    })?;
    let report = report_markdown(file, run, summary);
    stage.write("report.md", |w| w.write_all(report.as_bytes()))?;
    let grid_json = crate::intersection::synthesis::grid_json(grid);
    stage.commit(SAVE_FORMAT, &fingerprint(text.as_bytes()), grid_json, n)
}

/// The run in words (the folder's `report.md`).
pub fn report_markdown(file: &ModelFile, run: &Run, summary: &Value) -> String {
    let s = &run.settings;
    let mut md = String::new();
    md.push_str(&format!("# Synthesis report: {}\n\n", file.name));
    if !file.description.is_empty() {
        md.push_str(&format!("{}\n\n", file.description));
    }
    md.push_str(&format!("- model file: `{}`\n", file.origin));
    md.push_str(&format!(
        "- grid: {:?} = {} cells, {} inputs, gridding `{}` ({} operator)\n",
        run.abstraction.grid.counts(),
        run.abstraction.grid.n_cells(),
        run.abstraction.inputs.len(),
        pipeline::gridding_name(s.gridding),
        run.abstraction.route
    ));
    md.push_str(&format!(
        "- specification: {} ({} DFA states)\n",
        match &file.spec {
            SpecSource::Formula(f) => format!("`{f}`"),
            SpecSource::Dfa(_) => "hand-written DFA".into(),
        },
        run.dfa.n_states()
    ));
    md.push_str(&format!(
        "- ε = {}, δ = {:.6} ({})\n",
        s.epsilon,
        run.delta.delta,
        pipeline::delta_source_name(s.delta)
    ));
    if let Some(r) = &run.delta.relation {
        md.push_str(&format!(
            "- gridding relation: route {}, r = {:.6}, verified {} (invariance ratio {:.6}, output margin {:.3e})\n",
            r.route.name(),
            r.r,
            r.verification.verified,
            r.verification.invariance_ratio,
            r.verification.output_margin
        ));
    }
    md.push_str(&format!(
        "- value iteration: {} sweeps, {} (residual {:.3e})\n",
        run.synthesis.sweeps,
        run.synthesis.stop.as_str(),
        run.synthesis.stop.residual()
    ));
    md.push_str(&format!(
        "- conventions: labels {}, label reach {} {:?}, first letter {}, refinement {}\n",
        crate::soundness::faces_name(s.conventions.faces),
        s.conventions.reach.as_str(),
        run.abstraction.labels.reach(),
        s.conventions.first_letter.as_str(),
        s.conventions.refinement.as_str()
    ));
    let voids = summary
        .get("not_a_guarantee")
        .and_then(Value::as_array)
        .map(|a| a.iter().filter_map(Value::as_str).map(str::to_string).collect::<Vec<_>>())
        .unwrap_or_else(|| s.voids());
    if voids.is_empty() {
        md.push_str(
            "- guarantee for the model: yes — P(ψ holds with the state inside X until it is decided) ≥ p_robust under the refined controller (docs/soundness.md)\n",
        );
    }
    for v in &voids {
        md.push_str(&format!("- NOT A GUARANTEE: {v}\n"));
    }
    for n in &s.notes {
        md.push_str(&format!("- note: {n}\n"));
    }
    md.push_str("\n| initial state | x₀ | p (containing cell) | p (best cell within ε) |\n|---|---|---|---|\n");
    for r in &run.initial {
        let f = |v: Option<synth::InitialValue>| {
            v.map_or("no related cell".into(), |v| format!("{:.6}", v.value))
        };
        md.push_str(&format!(
            "| {} | {:?} | {} | {} |\n",
            r.name,
            r.x0,
            f(r.containing),
            f(r.best_in_eps)
        ));
    }
    md.push_str(&format!(
        "\n`p_robust` follows `{}`: {}\n",
        pipeline::initial_cell_name(s.initial_cell),
        summary.get("p_robust").map_or("-".into(), |v| v.to_string())
    ));
    md
}

/// A saved controller, loaded back.
pub struct SavedModelController {
    /// The header.
    pub header: Value,
    /// The model file text stored in the folder.
    pub text: String,
    /// The model file, parsed.
    pub file: ModelFile,
    /// The grid.
    pub grid: Arc<Grid>,
    /// The automaton.
    pub dfa: Arc<Dfa>,
    /// The lower-bound values.
    pub values: Arc<ValueField>,
    /// The policy.
    pub policy: Arc<Policy>,
    /// The concrete inputs.
    pub inputs: Vec<Vec<f64>>,
    /// The ε-ball of the best-in-ε rule.
    pub ball: EpsBall,
    /// The cell-choice rule of the run.
    pub choice: CellChoice,
    /// The ε-labels of the run's grid (for the values at initial states).
    pub labels: abstraction::labels::EpsLabelling,
    /// The settings of the run, as far as the folder records them.
    pub settings: Settings,
    /// The coupling of the gridding relation, when δ was computed (the proved refinement).
    pub coupling: Option<synth::CouplingRule>,
}

fn num_list(v: &Value, what: &str) -> anyhow::Result<Vec<f64>> {
    v.as_array()
        .with_context(|| format!("{what} is not a list"))?
        .iter()
        .map(|x| x.as_f64().with_context(|| format!("{what}: {x} is not a number")))
        .collect()
}

/// Whether `dir` holds a model-file folder (as opposed to an intersection folder), by its
/// manifest's folder format.
pub fn is_model_folder(dir: &Path) -> bool {
    Verified::open(dir).is_ok_and(|v| v.folder_format() == Some(SAVE_FORMAT))
}

/// Loads a folder written by [`save`]: the manifest and every file's size and checksum
/// ([`Verified`]), the format, the model's fingerprint, the grid, the sizes, the automaton,
/// the value ranges and the policy entries.
pub fn load(dir: &Path) -> anyhow::Result<SavedModelController> {
    let mut folder = Verified::open(dir)?;
    let hp = dir.join("header.json");
    let header: Value = serde_json::from_str(&folder.read_text("header.json")?)
        .map_err(|e| anyhow::anyhow!("{}: not valid JSON ({e})", hp.display()))?;
    if header["format"].as_str() != Some(SAVE_FORMAT) {
        bail!("{}: format {}, expected '{SAVE_FORMAT}'", hp.display(), header["format"]);
    }
    let mp = dir.join("model.toml");
    let text = folder.read_text("model.toml")?;
    if header["model_fingerprint"].as_str() != Some(fingerprint(text.as_bytes()).as_str()) {
        bail!(
            "{}: does not match the fingerprint in header.json (edited after saving?)",
            mp.display()
        );
    }
    let file =
        ModelFile::parse(&text, &mp.display().to_string()).map_err(|e| anyhow::anyhow!("{e}"))?;
    let g = &header["grid"];
    let counts = crate::intersection::synthesis::count_list(&g["counts"], "grid.counts")
        .with_context(|| format!("{}", hp.display()))?;
    let grid = Grid::new(file.model.state_space.clone(), counts.clone())
        .map_err(|e| anyhow::anyhow!("{}: grid: {e}", hp.display()))?;
    if num_list(&g["lower"], "grid.lower")? != grid.domain().lower()
        || num_list(&g["upper"], "grid.upper")? != grid.domain().upper()
    {
        bail!("{}: the grid's box differs from the model's state space", hp.display());
    }
    let n = grid.n_cells();
    if header["n_cells"].as_u64() != Some(n as u64) {
        bail!("{}: n_cells = {} but the grid has {n} cells", hp.display(), header["n_cells"]);
    }
    let model_fp = fingerprint(text.as_bytes());
    folder.expect(g, n, Some((&model_fp, "model.toml")))?;
    let inputs: Vec<Vec<f64>> = header["inputs"]
        .as_array()
        .context("header inputs is not a list")?
        .iter()
        .map(|u| num_list(u, "inputs[k]"))
        .collect::<anyhow::Result<_>>()?;
    if inputs != file.input_points() {
        bail!("{}: the inputs differ from the model file's gridded inputs", hp.display());
    }
    let dfa = pipeline::automaton(&file)?;
    if header["dfa"]["n_states"].as_u64() != Some(dfa.n_states() as u64) {
        bail!(
            "{}: the saved automaton has {} states, the model's has {}",
            hp.display(),
            header["dfa"]["n_states"],
            dfa.n_states()
        );
    }
    let kinds: Vec<StateKind> = (0..dfa.n_states()).map(|q| dfa.kind(DfaStateId::new(q))).collect();
    let bits = synth::bits_per_input(inputs.len());
    let n_words = (n as u64 * bits as u64).div_ceil(64) as usize;
    let mut arrays = vec![None; dfa.n_states()];
    let mut tables = vec![None; dfa.n_states()];
    for q in 0..dfa.n_states() {
        let key = q.to_string();
        if let Some(name) = header["files"]["values"].get(&key).and_then(Value::as_str) {
            let bytes = folder.read(name)?;
            arrays[q] = Some(crate::folder::f64_array(&dir.join(name), &bytes, n)?);
        }
        if let Some(name) = header["files"]["policy"].get(&key).and_then(Value::as_str) {
            let bytes = folder.read(name)?;
            let words = crate::folder::u64_array(&dir.join(name), &bytes, n_words)?;
            tables[q] = Some(
                PackedInputs::try_from_words(n, inputs.len(), words, q)
                    .map_err(|e| anyhow::anyhow!("{}: {e}", dir.join(name).display()))?,
            );
        }
        if kinds[q] == StateKind::Active && (arrays[q].is_none()) != (tables[q].is_none()) {
            bail!(
                "{}: DFA state {q} has a value file but no policy file, or the reverse",
                hp.display()
            );
        }
    }
    // Every active state reachable from the initial one has its arrays (the saver writes
    // them all): the grid's size is then vouched for by files of that size, and nothing
    // is allocated for cells that no file backs.
    for scc in dfa.sweep_order() {
        for q in scc.states {
            if arrays[q.index()].is_none() || tables[q.index()].is_none() {
                bail!(
                    "{}: DFA state {} is active but has no value or policy file",
                    hp.display(),
                    q.index()
                );
            }
        }
    }
    folder.finish()?;
    let values = ValueField::from_arrays(n, kinds, arrays, 0.0);
    let policy = Policy::try_from_tables(n, inputs.len(), tables)
        .map_err(|e| anyhow::anyhow!("{}: {e}", hp.display()))?;
    let settings = &header["settings"];
    let eps = settings["eps"].as_f64().context("header settings.eps")?;
    let choice = match settings["initial"].as_str() {
        Some("containing") => CellChoice::Containing,
        Some("best-in-eps") => CellChoice::BestInEps,
        other => bail!("{}: unknown initial rule {other:?}", hp.display()),
    };
    let ball = match header["relation_d"].as_array() {
        Some(rows) => {
            let rows: Vec<Vec<f64>> =
                rows.iter().map(|r| num_list(r, "relation_d")).collect::<anyhow::Result<_>>()?;
            let dim = grid.dim();
            if rows.len() != dim || rows.iter().any(|r| r.len() != dim) {
                bail!("{}: relation_d is not {dim} × {dim}", hp.display());
            }
            let d = nalgebra::DMatrix::from_fn(dim, dim, |i, j| rows[i][j]);
            pipeline::relation_ball(&grid, eps, Some(&d))
        }
        None => EpsBall::euclidean(grid.dim(), eps),
    };
    let gridding = settings["gridding"]
        .as_str()
        .map(pipeline::parse_gridding)
        .transpose()
        .map_err(anyhow::Error::msg)?
        .with_context(|| format!("{}: settings.gridding", hp.display()))?;
    let word = |key: &str| settings[key].as_str();
    let overrides = pipeline::Overrides {
        cells: Some(counts),
        gridding: Some(gridding),
        epsilon: Some(eps),
        initial_cell: Some(pipeline::initial_cell_of(choice)),
        // Folders written before the soundness review recorded none of these: they ran the
        // per-step rule with the ε box and the worst first letter.
        refinement: Some(match word("refinement") {
            Some(r) => crate::soundness::parse_refinement(r)?,
            None => crate::soundness::RefinementKind::PerStep,
        }),
        label_reach: Some(match word("label_reach") {
            Some(r) => crate::soundness::parse_reach(r)?,
            None => crate::soundness::ReachSource::Epsilon,
        }),
        first_letter: Some(match word("first_letter") {
            Some(f) => crate::soundness::parse_first_letter(f)?,
            None => crate::soundness::FirstLetter::WorstOverEps,
        }),
        ..pipeline::Overrides::default()
    };
    let run_settings = Settings::resolve(&file, &overrides)?;
    let axes = pipeline::output_axes(&file)?;
    let reach = match header["label_reach_values"].as_array() {
        Some(_) => Some(num_list(&header["label_reach_values"], "label_reach_values")?),
        None => None,
    };
    let labels = pipeline::labelling(&file, &run_settings, &grid, &axes, reach)?;
    let coupling = match header["coupling_a_bar"].as_array() {
        Some(rows) => {
            let rows: Vec<Vec<f64>> = rows
                .iter()
                .map(|r| num_list(r, "coupling_a_bar"))
                .collect::<anyhow::Result<_>>()?;
            let dim = grid.dim();
            if rows.len() != dim
                || rows.iter().any(|r| r.len() != dim || r.iter().any(|v| !v.is_finite()))
            {
                bail!("{}: coupling_a_bar is not a finite {dim} × {dim} matrix", hp.display());
            }
            let a_bar = nalgebra::DMatrix::from_fn(dim, dim, |i, j| rows[i][j]);
            Some(pipeline::coupling_rule_from(&file, gridding, &grid, &a_bar))
        }
        None => None,
    };
    Ok(SavedModelController {
        labels,
        coupling,
        settings: run_settings,
        header,
        text,
        file,
        grid: Arc::new(grid),
        dfa: Arc::new(dfa),
        values: Arc::new(values),
        policy: Arc::new(policy),
        inputs,
        ball,
        choice,
    })
}
