//! Saved controllers of model files (`surrogate synth --model FILE --save DIR`) in the one
//! saved-controller format ([`crate::saved`]), and their loading back (`surrogate simulate
//! --controller policy:DIR`): the folder holds the model file (`model.toml`), so a loaded
//! controller needs nothing else.

use std::path::Path;
use std::sync::Arc;

use abstraction::{EpsLabelling, Grid};
use gmdp_core::EpsBall;
use serde_json::{Value, json};
use synth::{CellChoice, CouplingRule, Dfa, Policy, ValueField};

use super::{Overrides, Run, Settings};
use crate::error::{PipelineError, Result};
use crate::folder::{Staging, refuse};
use crate::modelfile::{ModelFile, SpecSource};
use crate::saved::{self, ModelKind, SaveRecord, SavedFolder};
use crate::soundness::{self, RefinementKind};

/// The settings part of the header.
pub fn settings_json(settings: &Settings) -> Value {
    json!({
        "cells": settings.cells,
        "gridding": settings.gridding.name(),
        "truncation": settings.truncation,
        "eps": settings.epsilon,
        "delta_source": settings.delta.name(),
        "initial": settings.initial_cell.as_str(),
        "stopping": format!("{:?}", settings.stopping),
        "quirk_grid_std_devs": settings.quirk_grid_std_devs,
        "guarantee": settings.guarantee(),
        "not_a_guarantee": settings.voids(),
        "labels": soundness::faces_name(settings.conventions.faces),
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
///
/// # Errors
/// When a file cannot be written or the folder cannot be put in place.
pub fn save(
    stage: Staging,
    file: &ModelFile,
    text: &str,
    run: &Run,
    summary: &Value,
) -> Result<()> {
    let a_bar = run.coupling_a_bar(file)?;
    let formula = match &file.spec {
        SpecSource::Formula(f) => Some(f.as_str()),
        SpecSource::Dfa(_) => None,
    };
    let record = SaveRecord {
        kind: ModelKind::Linear,
        scenario: &file.name,
        model_file: Some(&file.origin),
        model_fingerprint: saved::fingerprint(text.as_bytes()),
        model_text: Some(text),
        formula,
        grid: &run.abstraction.grid,
        inputs: run.abstraction.inputs.points(),
        labels: &run.abstraction.labels,
        dfa: &run.dfa,
        synthesis: &run.synthesis,
        settings: settings_json(&run.settings),
        relation_d: run.delta.relation.as_ref().map(|r| &r.d),
        coupling_a_bar: a_bar.as_ref(),
        label_reach_values: Some(run.abstraction.labels.reach().to_vec()),
        delta: Some(run.delta.delta),
        summary: Some(summary),
        report: Some(report_markdown(file, run, summary)),
    };
    saved::save(stage, &record)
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
        s.gridding.name(),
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
    md.push_str(&format!("- ε = {}, δ = {:.6} ({})\n", s.epsilon, run.delta.delta, s.delta.name()));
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
        soundness::faces_name(s.conventions.faces),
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
        s.initial_cell.as_str(),
        summary.get("p_robust").map_or("-".into(), |v| v.to_string())
    ));
    md
}

/// A saved model-file controller, loaded back.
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
    pub labels: EpsLabelling,
    /// The settings of the run, as far as the folder records them.
    pub settings: Settings,
    /// The coupling of the gridding relation, when δ was computed (the proved refinement).
    pub coupling: Option<CouplingRule>,
    /// Whether the run reported a guarantee.
    pub guarantee: bool,
}

/// Loads a folder written by [`save`] (or by a version with the older model-file format):
/// the manifest and every file's size and checksum, the format, the model's fingerprint, the
/// grid (the model's state space), the inputs (the model's), the automaton, the value ranges
/// and the policy entries.
///
/// # Errors
/// [`crate::InputError::Folder`] naming the file and what is wrong (also when the folder
/// holds a controller of another model kind).
pub fn load(dir: &Path) -> Result<SavedModelController> {
    let folder = SavedFolder::open(dir)?;
    let hp = folder.header_path();
    if folder.kind != ModelKind::Linear {
        refuse!(
            dir,
            "{}: a controller of the {} case study, not of a model file",
            hp.display(),
            folder.kind.name()
        );
    }
    let text = folder.model_text.clone().expect("checked by SavedFolder::open");
    let mp = dir.join("model.toml");
    let file = ModelFile::parse(&text, &mp.display().to_string())
        .map_err(|e| PipelineError::folder(dir, e.to_string()))?;
    let grid = &folder.grid;
    if grid.domain() != &file.model.state_space {
        refuse!(dir, "{}: the grid's box differs from the model's state space", hp.display());
    }
    if folder.inputs != file.input_points() {
        refuse!(dir, "{}: the inputs differ from the model file's gridded inputs", hp.display());
    }
    let dfa = super::automaton(&file).map_err(|e| PipelineError::folder(dir, e.to_string()))?;
    let overrides = Overrides {
        cells: Some(grid.counts().to_vec()),
        gridding: Some(folder.gridding),
        epsilon: Some(folder.epsilon),
        initial_cell: Some(folder.choice),
        refinement: Some(folder.refinement),
        label_reach: Some(folder.label_reach),
        first_letter: Some(folder.first_letter),
        ..Overrides::default()
    };
    let settings = Settings::resolve(&file, &overrides)?;
    let labels = super::labelling(&file, &settings, grid, folder.label_reach_values.clone())?;
    let coupling = match &folder.coupling_a_bar {
        Some(a_bar) => {
            let system = super::system(&file, &settings)?;
            Some(crate::chain::coupling_rule(
                &system,
                a_bar,
                folder.gridding == crate::Gridding::Compatible,
                grid,
            ))
        }
        None => None,
    };
    let ball = folder.ball();
    let choice = folder.choice;
    let guarantee = folder.guarantee();
    let header = folder.header.clone();
    let grid = folder.grid.clone();
    let inputs = folder.inputs.clone();
    let arrays = folder.arrays(&dfa)?;
    Ok(SavedModelController {
        header,
        text,
        file,
        grid: Arc::new(grid),
        dfa: Arc::new(dfa),
        values: Arc::new(arrays.values),
        policy: Arc::new(arrays.policy),
        inputs,
        ball,
        choice,
        labels,
        settings,
        coupling,
        guarantee,
    })
}

impl SavedModelController {
    /// The coupling under `refinement` (the folder's rule when `None`): the saved coupling
    /// for [`RefinementKind::Coupled`], none for per-step.
    pub fn coupling_for(&self, refinement: Option<RefinementKind>) -> Option<CouplingRule> {
        match refinement.unwrap_or(self.settings.conventions.refinement) {
            RefinementKind::Coupled => self.coupling.clone(),
            RefinementKind::PerStep => None,
        }
    }
}
