//! The saved-controller format (`surrogate synth --save DIR`), one for every model kind, and
//! its loading back (`surrogate simulate --controller policy:DIR`).
//!
//! A folder is written as a unit ([`crate::folder`]: a temporary sibling swapped into place,
//! sealed by `manifest.json` with every file's size and checksum, the model fingerprint and
//! the grid; loading verifies all of it, then the value ranges and the policy entries):
//!
//! | file | content |
//! | --- | --- |
//! | `header.json` | the format tag [`SAVE_FORMAT`], `model_kind` (`linear`, `intersection`), the scenario, the model's fingerprint, formula (`null` for a hand-written DFA), propositions, DFA kinds, grid (`lower`, `upper`, `counts`), inputs, `settings` (ε, the initial-cell rule, gridding, the conventions, `guarantee`, …), the relation's `relation_d`, the coupling's `coupling_a_bar`, `label_reach_values`, stopping data, file names, optionally the run's `summary` |
//! | `value_q{q}.f64` | `V_q` per cell for each active DFA state `q`, little-endian f64 |
//! | `policy_q{q}.u64` | the packed policy of `q` (`bits_per_input` bits per cell), little-endian u64 words |
//! | `p_initial.f64` | per cell, the value with the DFA in its initial state before reading the cell's label |
//! | `model.toml` | a model file's text (linear models: the folder is self-contained) |
//! | `report.md` | the run in words (linear models) |
//! | `manifest.json` | the seal (format, folder format, model fingerprint, grid, each file's size and checksum) |
//!
//! The header is read by key: keys it does not know are ignored, so later versions may add
//! fields (the format tag changes only when a known key changes its meaning). Folders of the
//! two formats this one replaced load as well: `surrogate-model-synth/1` (model files) and
//! `surrogate-synth/1` (the intersection, whose `relation_d` and `coupling_a_bar` were kept
//! under `settings`); folders written before the soundness review record no conventions and
//! load with the ones they ran (per-step refinement, the ε box, the worst first letter).
//!
//! Loading has two phases, so that the caller can rebuild the model and its automaton in
//! between: [`SavedFolder::open`] verifies the manifest and reads the header (and the model
//! text), [`SavedFolder::arrays`] reads the value and policy arrays for the caller's DFA and
//! checks every remaining file.

use std::io::Write;
use std::path::{Path, PathBuf};

use abstraction::{Grid, relation_ball};
use gmdp_core::{AxisBox, DfaStateId, EpsBall, Labelling, StateId};
use nalgebra::DMatrix;
use serde_json::{Value, json};
use synth::{CellChoice, Dfa, PackedInputs, Policy, StateKind, Synthesis, ValueField};

use crate::error::{PipelineError, Result};
use crate::folder::{self, Staging, Verified, refuse};
use crate::soundness::{self, FirstLetter, ReachSource, RefinementKind};
use crate::words::{Gridding, parse_cell_choice};

/// The format tag of saved folders.
pub const SAVE_FORMAT: &str = "surrogate-controller/1";

/// The tag of model-file folders before the formats were unified (still loaded).
pub const LEGACY_MODEL_FORMAT: &str = "surrogate-model-synth/1";

/// The tag of intersection folders before the formats were unified (still loaded).
pub const LEGACY_INTERSECTION_FORMAT: &str = "surrogate-synth/1";

/// Which model a folder's controller was synthesised for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ModelKind {
    /// A linear model file (`model.toml` is in the folder).
    Linear,
    /// The paper's intersection case study (its parameters' fingerprint is in the manifest).
    Intersection,
    /// A contract file (`model.toml` is in the folder).
    Contract,
}

impl ModelKind {
    /// `linear` or `intersection`.
    pub fn name(self) -> &'static str {
        match self {
            ModelKind::Linear => "linear",
            ModelKind::Intersection => "intersection",
            ModelKind::Contract => "contract",
        }
    }
}

/// The kind of the controller in a folder, from its manifest's folder format and its header
/// (without reading the arrays); `None` when the folder format is not a saved controller's.
///
/// # Errors
/// When the manifest does not verify or the header cannot be read.
pub fn folder_kind(dir: &Path) -> Result<Option<ModelKind>> {
    let mut verified = Verified::open(dir)?;
    match verified.folder_format() {
        Some(LEGACY_MODEL_FORMAT) => Ok(Some(ModelKind::Linear)),
        Some(LEGACY_INTERSECTION_FORMAT) => Ok(Some(ModelKind::Intersection)),
        Some(SAVE_FORMAT) => {
            let header = read_header(&mut verified, dir)?;
            Ok(Some(kind_of_header(&header, &dir.join("header.json"))?))
        }
        _ => Ok(None),
    }
}

/// A 64-bit FNV-1a hash of `bytes`, as 16 hex digits (a fingerprint, not a security hash).
pub fn fingerprint(bytes: &[u8]) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in bytes {
        h ^= *b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    format!("{h:016x}")
}

/// The `grid` object of headers and manifests.
pub fn grid_json(grid: &Grid) -> Value {
    let domain = grid.domain();
    json!({ "lower": domain.lower(), "upper": domain.upper(), "counts": grid.counts() })
}

/// A matrix as JSON rows.
pub fn matrix_json(m: &DMatrix<f64>) -> Value {
    json!(
        (0..m.nrows())
            .map(|i| (0..m.ncols()).map(|j| m[(i, j)]).collect::<Vec<_>>())
            .collect::<Vec<_>>()
    )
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

/// Per cell, the value with the DFA in its initial state before reading the cell's label
/// (cells `first .. first + out.len()`).
pub fn initial_field_chunk(
    dfa: &Dfa,
    labels: &dyn Labelling,
    values: &ValueField,
    first: usize,
    out: &mut [f64],
) {
    let q0 = dfa.initial();
    let sets = labels.letter_sets();
    let mut ids = vec![0; out.len()];
    labels.fill_letter_sets(StateId::new(first), &mut ids);
    for (k, o) in out.iter_mut().enumerate() {
        *o = values.before_reading(dfa, q0, &sets[ids[k] as usize], StateId::new(first + k));
    }
}

fn write_f64s(w: &mut dyn Write, values: &[f64]) -> std::io::Result<()> {
    for chunk in values.chunks(1 << 16) {
        let mut buf = Vec::with_capacity(chunk.len() * 8);
        for v in chunk {
            buf.extend_from_slice(&v.to_le_bytes());
        }
        w.write_all(&buf)?;
    }
    Ok(())
}

fn write_u64s(w: &mut dyn Write, values: &[u64]) -> std::io::Result<()> {
    for chunk in values.chunks(1 << 16) {
        let mut buf = Vec::with_capacity(chunk.len() * 8);
        for v in chunk {
            buf.extend_from_slice(&v.to_le_bytes());
        }
        w.write_all(&buf)?;
    }
    Ok(())
}

/// Writes the value arrays (`value_q{q}.f64`), the packed policy tables (`policy_q{q}.u64`)
/// and the initial-state field (`p_initial.f64`) of a synthesis into the staging folder;
/// returns the header's `files.values` and `files.policy` maps.
fn write_arrays(
    stage: &mut Staging,
    n: usize,
    labels: &dyn Labelling,
    dfa: &Dfa,
    result: &Synthesis,
) -> Result<(serde_json::Map<String, Value>, serde_json::Map<String, Value>)> {
    let mut value_files = serde_json::Map::new();
    let mut policy_files = serde_json::Map::new();
    for q in 0..dfa.n_states() {
        let qid = DfaStateId::new(q);
        // f64 on disk whatever the run's precision (f32 values convert exactly).
        if let Some(values) = result.lower.array_f64(qid) {
            let name = format!("value_q{q}.f64");
            stage.write(&name, |w| write_f64s(w, &values))?;
            value_files.insert(format!("{q}"), json!(name));
        }
        if let Some(table) = result.policy.table(qid) {
            let name = format!("policy_q{q}.u64");
            stage.write(&name, |w| write_u64s(w, table.words()))?;
            policy_files.insert(format!("{q}"), json!(name));
        }
    }
    stage.write("p_initial.f64", |w| {
        let mut buf = vec![0.0; 1 << 16];
        let mut first = 0;
        while first < n {
            let len = (n - first).min(buf.len());
            initial_field_chunk(dfa, labels, &result.lower, first, &mut buf[..len]);
            write_f64s(w, &buf[..len])?;
            first += len;
        }
        Ok(())
    })?;
    Ok((value_files, policy_files))
}

/// Everything a saved folder records (see the module docs).
pub struct SaveRecord<'a> {
    /// The model kind.
    pub kind: ModelKind,
    /// The scenario's name.
    pub scenario: &'a str,
    /// Where the model file came from (linear models).
    pub model_file: Option<&'a str>,
    /// The fingerprint of the model (the model file's text, or the case study's parameters).
    pub model_fingerprint: String,
    /// The model file's text, stored as `model.toml` (linear models).
    pub model_text: Option<&'a str>,
    /// The scLTL formula (`None` for a hand-written DFA).
    pub formula: Option<&'a str>,
    /// The grid.
    pub grid: &'a Grid,
    /// The concrete input of each abstract input.
    pub inputs: &'a [Vec<f64>],
    /// The labels of the run (for the initial-state field).
    pub labels: &'a dyn Labelling,
    /// The automaton.
    pub dfa: &'a Dfa,
    /// The synthesis.
    pub synthesis: &'a Synthesis,
    /// The run's settings (`eps`, `initial`, `gridding`, the conventions, `guarantee`, …).
    pub settings: Value,
    /// The relation's `D`, when δ was computed.
    pub relation_d: Option<&'a DMatrix<f64>>,
    /// The coupling's `Ā`, when δ was computed.
    pub coupling_a_bar: Option<&'a DMatrix<f64>>,
    /// The labels' reach per axis.
    pub label_reach_values: Option<Vec<f64>>,
    /// δ subtracted in every backup (a constant; `None` for a δ field).
    pub delta: Option<f64>,
    /// The run's JSON summary (merged as `summary`).
    pub summary: Option<&'a Value>,
    /// The run in words (`report.md`).
    pub report: Option<String>,
}

/// Saves a run through `stage` (from [`Staging::prepare`], before the run) and puts the
/// folder in place.
///
/// # Errors
/// When a file cannot be written or the folder cannot be put in place.
pub fn save(stage: Staging, record: &SaveRecord<'_>) -> Result<()> {
    let mut stage = stage;
    let r = record;
    let n = r.grid.n_cells();
    let (value_files, policy_files) = write_arrays(&mut stage, n, r.labels, r.dfa, r.synthesis)?;
    if let Some(text) = r.model_text {
        stage.write("model.toml", |w| w.write_all(text.as_bytes()))?;
    }
    let mut header = json!({
        "format": SAVE_FORMAT,
        "byte_order": "little-endian",
        "model_kind": r.kind.name(),
        "scenario": r.scenario,
        "model_file": r.model_file,
        "model_fingerprint": r.model_fingerprint,
        "formula": r.formula,
        "propositions": r.dfa.propositions(),
        "dfa": { "n_states": r.dfa.n_states(), "initial": r.dfa.initial().index(), "kinds": kinds_json(r.dfa) },
        "grid": grid_json(r.grid),
        "n_cells": n,
        "n_inputs": r.inputs.len(),
        "inputs": r.inputs,
        "bits_per_input": synth::bits_per_input(r.inputs.len()),
        "settings": r.settings,
        "relation_d": r.relation_d.map(matrix_json),
        "coupling_a_bar": r.coupling_a_bar.map(matrix_json),
        "label_reach_values": r.label_reach_values,
        "delta": r.delta,
        "sweeps": r.synthesis.sweeps,
        "residual": r.synthesis.stop.residual(),
        "stop_reason": r.synthesis.stop.as_str(),
        "files": { "values": value_files, "policy": policy_files, "p_initial": "p_initial.f64" },
    });
    if let Some(summary) = r.summary {
        header["summary"] = summary.clone();
    }
    let text = serde_json::to_string_pretty(&header)?;
    stage.write("header.json", |w| {
        w.write_all(text.as_bytes())?;
        w.write_all(b"\n")
    })?;
    if let Some(report) = &r.report {
        stage.write("report.md", |w| w.write_all(report.as_bytes()))?;
    }
    stage.commit(SAVE_FORMAT, &r.model_fingerprint, grid_json(r.grid), n)
}

/// A folder opened by [`SavedFolder::open`]: its header and model read and checked, the
/// arrays not yet read.
pub struct SavedFolder {
    dir: PathBuf,
    verified: Verified,
    /// The header as written.
    pub header: Value,
    /// The model kind.
    pub kind: ModelKind,
    /// The model fingerprint the manifest records.
    pub model_fingerprint: String,
    /// The model file's text (linear models).
    pub model_text: Option<String>,
    /// The grid of the header.
    pub grid: Grid,
    /// The concrete input of each abstract input.
    pub inputs: Vec<Vec<f64>>,
    /// The propositions, in bit order.
    pub propositions: Vec<String>,
    /// The scLTL formula (`None` for a hand-written DFA).
    pub formula: Option<String>,
    /// ε of the run.
    pub epsilon: f64,
    /// The initial-cell rule of the run.
    pub choice: CellChoice,
    /// The gridding of the run.
    pub gridding: Gridding,
    /// How the controller followed the abstraction (folders without it: per-step).
    pub refinement: RefinementKind,
    /// Where the labels' reach came from (folders without it: the ε box).
    pub label_reach: ReachSource,
    /// How the first letter was read (folders without it: the worst letter).
    pub first_letter: FirstLetter,
    /// The relation's `D` (δ computed).
    pub relation_d: Option<DMatrix<f64>>,
    /// The coupling's `Ā` (δ computed).
    pub coupling_a_bar: Option<DMatrix<f64>>,
    /// The labels' reach per axis, when recorded.
    pub label_reach_values: Option<Vec<f64>>,
}

/// The arrays of a saved synthesis.
pub struct SavedArrays {
    /// The lower-bound value fields.
    pub values: ValueField,
    /// The policy.
    pub policy: Policy,
}

fn read_header(verified: &mut Verified, dir: &Path) -> Result<Value> {
    let hp = dir.join("header.json");
    let text = verified.read_text("header.json")?;
    match serde_json::from_str(&text) {
        Ok(v) => Ok(v),
        Err(e) => refuse!(dir, "{}: not valid JSON ({e})", hp.display()),
    }
}

fn kind_of_header(header: &Value, hp: &Path) -> Result<ModelKind> {
    match header["format"].as_str() {
        Some(LEGACY_MODEL_FORMAT) => Ok(ModelKind::Linear),
        Some(LEGACY_INTERSECTION_FORMAT) => Ok(ModelKind::Intersection),
        Some(SAVE_FORMAT) => match header["model_kind"].as_str() {
            Some("linear") => Ok(ModelKind::Linear),
            Some("intersection") => Ok(ModelKind::Intersection),
            Some("contract") => Ok(ModelKind::Contract),
            other => refuse!(hp, "{}: unknown model_kind {other:?}", hp.display()),
        },
        _ => refuse!(hp, "{}: format {}, expected '{SAVE_FORMAT}'", hp.display(), header["format"]),
    }
}

fn num_list(v: &Value, what: &str, hp: &Path) -> Result<Vec<f64>> {
    let Some(list) = v.as_array() else { refuse!(hp, "{}: {what} is not a list", hp.display()) };
    list.iter()
        .map(|x| match x.as_f64() {
            Some(v) => Ok(v),
            None => refuse!(hp, "{}: {what}: {x} is not a number", hp.display()),
        })
        .collect()
}

/// A list of cell counts (positive integers).
fn count_list(v: &Value, what: &str, hp: &Path) -> Result<Vec<usize>> {
    let Some(list) = v.as_array() else { refuse!(hp, "{}: {what} is not a list", hp.display()) };
    list.iter()
        .map(|x| match x.as_u64().filter(|c| (1..=u32::MAX as u64).contains(c)) {
            Some(c) => Ok(c as usize),
            None => {
                refuse!(hp, "{}: {what}: {x} is not a cell count in 1..=4294967295", hp.display())
            }
        })
        .collect()
}

/// A finite square matrix recorded as rows, `None` when absent or null.
fn matrix_of(v: Option<&Value>, what: &str, dim: usize, hp: &Path) -> Result<Option<DMatrix<f64>>> {
    let Some(rows) = v.and_then(Value::as_array) else { return Ok(None) };
    if rows.len() != dim {
        refuse!(hp, "{}: {what} has {} rows, expected {dim}", hp.display(), rows.len());
    }
    let mut m = DMatrix::zeros(dim, dim);
    for (i, row) in rows.iter().enumerate() {
        let row = num_list(row, &format!("{what}[{i}]"), hp)?;
        if row.len() != dim || row.iter().any(|v| !v.is_finite()) {
            refuse!(hp, "{}: {what} is not a finite {dim} × {dim} matrix", hp.display());
        }
        for (j, v) in row.iter().enumerate() {
            m[(i, j)] = *v;
        }
    }
    Ok(Some(m))
}

impl SavedFolder {
    /// Opens a folder: the manifest and every listed file's size ([`Verified`]), the header's
    /// format, grid, sizes, inputs and settings, the model text and its fingerprint.
    ///
    /// # Errors
    /// [`crate::InputError::Folder`] naming the file and what is wrong.
    pub fn open(dir: &Path) -> Result<SavedFolder> {
        let mut verified = Verified::open(dir)?;
        let hp = dir.join("header.json");
        let header = read_header(&mut verified, dir)?;
        let kind = kind_of_header(&header, &hp)?;
        let model_text = if verified.lists("model.toml") {
            let mp = dir.join("model.toml");
            let text = verified.read_text("model.toml")?;
            if header["model_fingerprint"].as_str() != Some(fingerprint(text.as_bytes()).as_str()) {
                refuse!(
                    dir,
                    "{}: does not match the fingerprint in header.json (edited after saving?)",
                    mp.display()
                );
            }
            Some(text)
        } else {
            None
        };
        if matches!(kind, ModelKind::Linear | ModelKind::Contract) && model_text.is_none() {
            refuse!(dir, "{}: a model-file controller without model.toml", hp.display());
        }
        let g = &header["grid"];
        if g.is_null() {
            refuse!(dir, "{}: header.json lacks 'grid'", hp.display());
        }
        let lower = num_list(&g["lower"], "grid.lower", &hp)?;
        let upper = num_list(&g["upper"], "grid.upper", &hp)?;
        let counts = count_list(&g["counts"], "grid.counts", &hp)?;
        let grid = match AxisBox::new(lower, upper)
            .map_err(|e| e.to_string())
            .and_then(|b| Grid::new(b, counts).map_err(|e| e.to_string()))
        {
            Ok(grid) => grid,
            Err(e) => refuse!(dir, "{}: grid: {e}", hp.display()),
        };
        let n = grid.n_cells();
        if header["n_cells"].as_u64() != Some(n as u64) {
            refuse!(
                dir,
                "{}: n_cells = {} but the grid has {n} cells",
                hp.display(),
                header["n_cells"]
            );
        }
        let model_fp = model_text.as_ref().map(|t| fingerprint(t.as_bytes()));
        verified.expect(g, n, model_fp.as_deref().map(|fp| (fp, "model.toml")))?;
        let Some(input_list) = header["inputs"].as_array() else {
            refuse!(dir, "{}: inputs is not a list", hp.display())
        };
        let inputs: Vec<Vec<f64>> =
            input_list.iter().map(|u| num_list(u, "inputs[k]", &hp)).collect::<Result<_>>()?;
        if inputs.is_empty() || inputs.len() > 65_536 {
            refuse!(dir, "{}: {} inputs (expected 1 to 65536)", hp.display(), inputs.len());
        }
        let Some(prop_list) = header["propositions"].as_array() else {
            refuse!(dir, "{}: propositions is not a list", hp.display())
        };
        let mut propositions = Vec::new();
        for p in prop_list {
            match p.as_str() {
                Some(p) => propositions.push(p.to_string()),
                None => refuse!(dir, "{}: a proposition is not a string", hp.display()),
            }
        }
        let formula = header["formula"].as_str().map(str::to_string);
        let settings = &header["settings"];
        let Some(epsilon) = settings["eps"].as_f64().filter(|e| e.is_finite() && *e >= 0.0) else {
            refuse!(dir, "{}: settings.eps is not a number ≥ 0", hp.display())
        };
        let choice = match settings["initial"].as_str().map(parse_cell_choice) {
            Some(Ok(c)) => c,
            other => {
                refuse!(dir, "{}: unknown initial rule {:?}", hp.display(), other.map(|o| o.err()))
            }
        };
        let gridding = match settings["gridding"].as_str().map(Gridding::parse) {
            Some(Ok(g)) => g,
            Some(Err(e)) => refuse!(dir, "{}: settings.gridding: {e}", hp.display()),
            None => refuse!(dir, "{}: settings.gridding is missing", hp.display()),
        };
        let word = |key: &str| settings[key].as_str();
        let conventions = (|| -> std::result::Result<_, crate::InputError> {
            // Folders written before the soundness review recorded none of these: they ran
            // the per-step rule with the ε box and the worst first letter.
            Ok((
                word("refinement")
                    .map_or(Ok(RefinementKind::PerStep), soundness::parse_refinement)?,
                word("label_reach").map_or(Ok(ReachSource::Epsilon), soundness::parse_reach)?,
                word("first_letter")
                    .map_or(Ok(FirstLetter::WorstOverEps), soundness::parse_first_letter)?,
            ))
        })();
        let (refinement, label_reach, first_letter) = match conventions {
            Ok(c) => c,
            Err(e) => refuse!(dir, "{}: settings: {e}", hp.display()),
        };
        let dim = grid.dim();
        // The intersection's folders before the unified format kept D and Ā in `settings`.
        let top_or_settings = |key: &str| match header.get(key) {
            Some(v) if !v.is_null() => Some(v),
            _ => settings.get(key).filter(|v| !v.is_null()),
        };
        let relation_d = matrix_of(top_or_settings("relation_d"), "relation_d", dim, &hp)?;
        let coupling_a_bar =
            matrix_of(top_or_settings("coupling_a_bar"), "coupling_a_bar", dim, &hp)?;
        let label_reach_values = match top_or_settings("label_reach_values") {
            Some(v) => Some(num_list(v, "label_reach_values", &hp)?),
            None => None,
        };
        let model_fingerprint =
            verified.manifest["model_fingerprint"].as_str().unwrap_or("").to_string();
        Ok(SavedFolder {
            dir: dir.to_path_buf(),
            verified,
            header,
            kind,
            model_fingerprint,
            model_text,
            grid,
            inputs,
            propositions,
            formula,
            epsilon,
            choice,
            gridding,
            refinement,
            label_reach,
            first_letter,
            relation_d,
            coupling_a_bar,
            label_reach_values,
        })
    }

    /// The folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The header's path (for messages).
    pub fn header_path(&self) -> PathBuf {
        self.dir.join("header.json")
    }

    /// The relation's ball of the run: the ellipsoid of `relation_d`, or the Euclidean ball
    /// of ε when δ was not computed.
    pub fn ball(&self) -> EpsBall {
        relation_ball(self.grid.dim(), self.epsilon, self.relation_d.as_ref())
    }

    /// Whether the run reported a guarantee (`settings.guarantee`).
    pub fn guarantee(&self) -> bool {
        self.header["settings"]["guarantee"].as_bool().unwrap_or(false)
    }

    /// Reads the value and policy arrays for `dfa` (the caller's automaton of the saved
    /// model), checks them (sizes, values in [0, 1], policy entries, every active state
    /// present) and every file the folder lists.
    ///
    /// # Errors
    /// [`crate::InputError::Folder`] naming the file and what is wrong.
    pub fn arrays(mut self, dfa: &Dfa) -> Result<SavedArrays> {
        let hp = self.header_path();
        let dir = self.dir.clone();
        let header = &self.header;
        if header["dfa"]["n_states"].as_u64() != Some(dfa.n_states() as u64) {
            refuse!(
                dir,
                "{}: the saved automaton has {} states, the model's has {}",
                hp.display(),
                header["dfa"]["n_states"],
                dfa.n_states()
            );
        }
        let n = self.grid.n_cells();
        let n_inputs = self.inputs.len();
        let kinds: Vec<StateKind> =
            (0..dfa.n_states()).map(|q| dfa.kind(DfaStateId::new(q))).collect();
        let bits = synth::bits_per_input(n_inputs);
        let n_words = (n as u64 * bits as u64).div_ceil(64) as usize;
        let mut arrays = vec![None; dfa.n_states()];
        let mut tables = vec![None; dfa.n_states()];
        let files = &header["files"];
        for q in 0..dfa.n_states() {
            let key = q.to_string();
            if let Some(name) = files["values"].get(&key).and_then(Value::as_str) {
                let bytes = self.verified.read(name)?;
                arrays[q] = Some(folder::f64_array(&dir.join(name), &bytes, n)?);
            }
            if let Some(name) = files["policy"].get(&key).and_then(Value::as_str) {
                let bytes = self.verified.read(name)?;
                let words = folder::u64_array(&dir.join(name), &bytes, n_words)?;
                match PackedInputs::try_from_words(n, n_inputs, words, q) {
                    Ok(t) => tables[q] = Some(t),
                    Err(e) => refuse!(dir, "{}: {e}", dir.join(name).display()),
                }
            }
            if kinds[q] == StateKind::Active && arrays[q].is_none() != tables[q].is_none() {
                refuse!(
                    dir,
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
                    refuse!(
                        dir,
                        "{}: DFA state {} is active but has no value or policy file",
                        hp.display(),
                        q.index()
                    );
                }
            }
        }
        self.verified.finish()?;
        let values = ValueField::from_arrays(n, kinds, arrays, 0.0);
        let policy = match Policy::try_from_tables(n, n_inputs, tables) {
            Ok(p) => p,
            Err(e) => refuse!(dir, "{}: {e}", hp.display()),
        };
        Ok(SavedArrays { values, policy })
    }
}
