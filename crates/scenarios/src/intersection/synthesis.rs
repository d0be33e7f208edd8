//! Case-study glue of the synthesis: the specification automaton over the labelling's
//! propositions, the run with its initial-state values, and the saved controller
//! (value fields and policy with grid metadata) that `surrogate simulate --controller
//! policy:DIR` loads back.
//!
//! Saved folder (`surrogate synth --save DIR`), written as a unit ([`crate::folder`]: a
//! temporary sibling swapped into place, sealed by `manifest.json` with every file's size and
//! checksum, the fingerprint of the case study's parameters and the grid):
//!
//! | file | content |
//! | --- | --- |
//! | `header.json` | format tag, scenario, conventions, formula, propositions, DFA kinds, grid (lower, upper, counts), input points, stopping data, file names |
//! | `value_q{q}.f64` | `V_q` per cell for each active DFA state `q`, little-endian f64 |
//! | `policy_q{q}.u64` | the packed policy of `q` (`bits_per_input` bits per cell), little-endian u64 words |
//! | `p_initial.f64` | per cell, the value when the cell is the initial state (DFA in its initial state, the cell's label read first, worst letter under ε) |

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use crate::conventions::NoiseReading;
use abstraction::delta::GridCellDelta;
use abstraction::grid::Grid;
use anyhow::{Context, bail};
use gmdp_core::{AxisBox, CellLocator, DfaStateId, Labelling, Letter, StateId};
use serde_json::{Value, json};
use synth::{Dfa, PackedInputs, Policy, StateKind, Synthesis, ValueField};

use super::{Intersection, gridding};
use crate::folder::{Staging, Verified};

/// The format tag of saved folders.
pub const SAVE_FORMAT: &str = "surrogate-synth/1";

/// The proposition names of the case study, in the labelling's bit order: `safe` (the proxy
/// domain, the output part of `P_S`), `collision` (`P_C`), `target` (`P_T`).
pub const PROPOSITIONS: [&str; 3] = ["safe", "collision", "target"];

/// The letter of a concrete output `y = (v_A, s_A, v_E, s_E)` (closed boxes, as the
/// Monte-Carlo monitor reads them).
pub fn output_letter(case: &Intersection, y: &[f64], propositions: &[String]) -> Letter {
    let mut letter = 0;
    for (bit, name) in propositions.iter().enumerate() {
        let holds = match name.as_str() {
            "safe" => case.proxy_state_space().contains(y),
            "collision" => case.collision_region().contains(y),
            "target" => case.target_region().contains(y),
            _ => false,
        };
        if holds {
            letter |= 1 << bit;
        }
    }
    letter
}

/// Per cell, the value with the DFA in its initial state before reading the cell's label.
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

fn tmp_path(path: &Path) -> PathBuf {
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("file");
    path.with_file_name(format!(".{name}.tmp"))
}

/// Writes a file atomically: into a temporary sibling, flushed and synced, then renamed.
pub fn write_atomic(
    path: &Path,
    write: impl FnOnce(&mut BufWriter<File>) -> std::io::Result<()>,
) -> anyhow::Result<()> {
    let tmp = tmp_path(path);
    let file = File::create(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
    let mut w = BufWriter::with_capacity(1 << 20, file);
    write(&mut w).with_context(|| format!("writing {}", tmp.display()))?;
    let file = w
        .into_inner()
        .map_err(|e| e.into_error())
        .with_context(|| format!("flushing {}", tmp.display()))?;
    file.sync_all().with_context(|| format!("syncing {}", tmp.display()))?;
    std::fs::rename(&tmp, path)
        .with_context(|| format!("renaming {} to {}", tmp.display(), path.display()))?;
    Ok(())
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

/// Writes the value arrays (`value_q{q}.f64`), the packed policy tables (`policy_q{q}.u64`) and
/// the initial-state field (`p_initial.f64`) of a synthesis into the staging folder; returns
/// the header's `files.values` and `files.policy` maps. Shared by every saver.
pub fn write_arrays(
    stage: &mut Staging,
    n: usize,
    labels: &dyn Labelling,
    dfa: &Dfa,
    result: &Synthesis,
) -> anyhow::Result<(serde_json::Map<String, Value>, serde_json::Map<String, Value>)> {
    let mut value_files = serde_json::Map::new();
    let mut policy_files = serde_json::Map::new();
    for q in 0..dfa.n_states() {
        let qid = DfaStateId::new(q);
        if let Some(values) = result.lower.array(qid) {
            let name = format!("value_q{q}.f64");
            stage.write(&name, |w| write_f64s(w, values))?;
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

/// The `grid` object of headers and manifests.
pub fn grid_json(grid: &Grid) -> Value {
    let domain = grid.domain();
    json!({ "lower": domain.lower(), "upper": domain.upper(), "counts": grid.counts() })
}

/// The fingerprint of the case study's parameters (what the manifest of an intersection
/// folder records as its model).
pub fn params_fingerprint(case: &Intersection) -> String {
    crate::modelfile::saved::fingerprint(format!("{:?}", case.params()).as_bytes())
}

/// What the header records besides the synthesis itself.
#[derive(Clone, Debug)]
pub struct SaveInfo {
    /// Scenario name.
    pub scenario: String,
    /// The scLTL formula.
    pub formula: String,
    /// Conventions and settings (merged into the header as they are).
    pub settings: Value,
    /// The fingerprint of the case study's parameters ([`params_fingerprint`]).
    pub model_fingerprint: String,
}

/// Saves values, policy and the initial-state field with grid metadata into the staging
/// folder and puts it in place ([`Staging::commit`]).
pub fn save(
    stage: Staging,
    info: &SaveInfo,
    grid: &Grid,
    inputs: &[Vec<f64>],
    labels: &dyn Labelling,
    dfa: &Dfa,
    result: &Synthesis,
) -> anyhow::Result<()> {
    let mut stage = stage;
    let n = grid.n_cells();
    let (value_files, policy_files) = write_arrays(&mut stage, n, labels, dfa, result)?;
    let kinds: Vec<&str> = (0..dfa.n_states())
        .map(|q| match dfa.kind(DfaStateId::new(q)) {
            StateKind::Accepting => "accepting",
            StateKind::Sink => "sink",
            StateKind::Active => "active",
        })
        .collect();
    let header = json!({
        "format": SAVE_FORMAT,
        "byte_order": "little-endian",
        "scenario": info.scenario,
        "formula": info.formula,
        "propositions": dfa.propositions(),
        "dfa": { "n_states": dfa.n_states(), "initial": dfa.initial().index(), "kinds": kinds },
        "grid": grid_json(grid),
        "n_cells": n,
        "n_inputs": inputs.len(),
        "inputs": inputs,
        "bits_per_input": synth::bits_per_input(inputs.len()),
        "settings": info.settings,
        "sweeps": result.sweeps,
        "residual": result.stop.residual(),
        "stop_reason": result.stop.as_str(),
        "files": { "values": value_files, "policy": policy_files, "p_initial": "p_initial.f64" },
    });
    stage.write("header.json", |w| {
        w.write_all(
            serde_json::to_string_pretty(&header).map_err(std::io::Error::other)?.as_bytes(),
        )?;
        w.write_all(b"\n")
    })?;
    stage.commit(SAVE_FORMAT, &info.model_fingerprint, grid_json(grid), n)
}

/// A controller loaded from a saved folder.
pub struct SavedController {
    /// The header as written.
    pub header: Value,
    /// The model fingerprint the manifest records.
    pub manifest_fingerprint: String,
    /// The grid (a [`CellLocator`]).
    pub grid: Arc<Grid>,
    /// The automaton rebuilt from the formula.
    pub dfa: Arc<Dfa>,
    /// The lower-bound value fields.
    pub values: Arc<ValueField>,
    /// The policy.
    pub policy: Arc<Policy>,
    /// The concrete input of each abstract input.
    pub inputs: Vec<Vec<f64>>,
}

fn field<'a>(header: &'a Value, key: &str, path: &Path) -> anyhow::Result<&'a Value> {
    header.get(key).with_context(|| format!("{}: header.json lacks '{key}'", path.display()))
}

fn f64_list(v: &Value, what: &str) -> anyhow::Result<Vec<f64>> {
    v.as_array()
        .with_context(|| format!("{what} is not a list"))?
        .iter()
        .map(|x| x.as_f64().with_context(|| format!("{what}: {x} is not a number")))
        .collect()
}

/// Loads a folder written by [`save`]: verifies the manifest and every file's size and
/// checksum ([`Verified`]), then the format, sizes, the automaton, the value ranges and the
/// policy entries, and that the manifest's grid is the header's. The caller compares the
/// manifest's model fingerprint with its case ([`refined_controller`] does).
pub fn load(dir: &Path) -> anyhow::Result<SavedController> {
    let mut folder = Verified::open(dir)?;
    let header_path = dir.join("header.json");
    let text = folder.read_text("header.json")?;
    let header: Value = serde_json::from_str(&text)
        .map_err(|e| anyhow::anyhow!("{}: not valid JSON ({e})", header_path.display()))?;
    let format = field(&header, "format", &header_path)?.as_str().unwrap_or("");
    if format != SAVE_FORMAT {
        bail!("{}: format '{format}', expected '{SAVE_FORMAT}'", header_path.display());
    }
    let g = field(&header, "grid", &header_path)?;
    let lower = f64_list(&g["lower"], "grid.lower")?;
    let upper = f64_list(&g["upper"], "grid.upper")?;
    let counts = count_list(&g["counts"], "grid.counts")?;
    let grid = AxisBox::new(lower, upper)
        .map_err(anyhow::Error::from)
        .and_then(|b| Grid::new(b, counts).map_err(|e| anyhow::anyhow!("{e}")))
        .with_context(|| format!("{}: grid", header_path.display()))?;
    let n = grid.n_cells();
    let n_cells = field(&header, "n_cells", &header_path)?.as_u64().unwrap_or(0) as usize;
    if n_cells != n {
        bail!("{}: n_cells = {n_cells} but the grid has {n} cells", header_path.display());
    }
    folder.expect(g, n, None)?;
    let inputs: Vec<Vec<f64>> = field(&header, "inputs", &header_path)?
        .as_array()
        .context("inputs is not a list")?
        .iter()
        .map(|u| f64_list(u, "inputs[k]"))
        .collect::<anyhow::Result<_>>()?;
    if inputs.is_empty() || inputs.len() > 65_536 {
        bail!("{}: {} inputs (expected 1 to 65536)", header_path.display(), inputs.len());
    }
    let propositions: Vec<String> = field(&header, "propositions", &header_path)?
        .as_array()
        .context("propositions is not a list")?
        .iter()
        .map(|p| p.as_str().map(str::to_string).context("a proposition is not a string"))
        .collect::<anyhow::Result<_>>()?;
    let formula =
        field(&header, "formula", &header_path)?.as_str().context("formula is not a string")?;
    let dfa = Dfa::from_formula_text(formula, &propositions)
        .map_err(|e| anyhow::anyhow!("{}: formula: {e}", header_path.display()))?;
    let dfa_states = header["dfa"]["n_states"].as_u64().unwrap_or(0) as usize;
    if dfa_states != dfa.n_states() {
        bail!(
            "{}: the saved automaton has {dfa_states} states, the formula '{formula}' gives {}",
            header_path.display(),
            dfa.n_states()
        );
    }
    let kinds: Vec<StateKind> = (0..dfa.n_states()).map(|q| dfa.kind(DfaStateId::new(q))).collect();
    let mut arrays = vec![None; dfa.n_states()];
    let mut tables = vec![None; dfa.n_states()];
    let files = field(&header, "files", &header_path)?;
    let bits = synth::bits_per_input(inputs.len());
    let n_words = (n as u64 * bits as u64).div_ceil(64) as usize;
    for q in 0..dfa.n_states() {
        let key = format!("{q}");
        if let Some(name) = files["values"].get(&key).and_then(Value::as_str) {
            let bytes = folder.read(name)?;
            arrays[q] = Some(crate::folder::f64_array(&dir.join(name), &bytes, n)?);
        }
        if let Some(name) = files["policy"].get(&key).and_then(Value::as_str) {
            let bytes = folder.read(name)?;
            let words = crate::folder::u64_array(&dir.join(name), &bytes, n_words)?;
            tables[q] = Some(
                PackedInputs::try_from_words(n, inputs.len(), words, q)
                    .map_err(|e| anyhow::anyhow!("{}: {e}", dir.join(name).display()))?,
            );
        }
        if kinds[q] == StateKind::Active && arrays[q].is_none() != tables[q].is_none() {
            bail!(
                "{}: DFA state {q} has a value file but no policy file, or the reverse",
                header_path.display()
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
                    header_path.display(),
                    q.index()
                );
            }
        }
    }
    folder.finish()?;
    let values = ValueField::from_arrays(n, kinds, arrays, 0.0);
    let policy = Policy::try_from_tables(n, inputs.len(), tables)
        .map_err(|e| anyhow::anyhow!("{}: {e}", header_path.display()))?;
    Ok(SavedController {
        header,
        manifest_fingerprint: folder.manifest["model_fingerprint"]
            .as_str()
            .unwrap_or("")
            .to_string(),
        grid: Arc::new(grid),
        dfa: Arc::new(dfa),
        values: Arc::new(values),
        policy: Arc::new(policy),
        inputs,
    })
}

/// A list of cell counts (positive integers).
pub(crate) fn count_list(v: &Value, what: &str) -> anyhow::Result<Vec<usize>> {
    v.as_array()
        .with_context(|| format!("{what} is not a list"))?
        .iter()
        .map(|x| {
            x.as_u64()
                .filter(|c| (1..=u32::MAX as u64).contains(c))
                .map(|c| c as usize)
                .with_context(|| format!("{what}: {x} is not a cell count in 1..=4294967295"))
        })
        .collect()
}

/// The cell centre of `cell` (for reports).
pub fn centre_of(grid: &Grid, cell: StateId) -> Vec<f64> {
    let mut c = vec![0.0; grid.dim()];
    grid.cell_centre(cell, &mut c);
    c
}

/// The default grid of `surrogate synth` when `--cells` is not given: the coarse grid of
/// [`gridding::COARSE_COUNTS`] (7.1·10⁵ cells) over (v_A, s_A, v_S, s_S).
pub const DEFAULT_CELLS: [usize; 4] = gridding::COARSE_COUNTS;

/// The abstraction settings of a synthesis, validated.
#[derive(Clone, Debug)]
pub struct AbstractionSetup {
    /// Cells per axis of (v_A, s_A, v_S, s_S).
    pub counts: Vec<usize>,
    /// Exact or compatible kernels.
    pub mode: abstraction::kernel::GriddingMode,
    /// Which faces move under ε.
    pub faces: abstraction::labels::LabelFaces,
    /// ε of the labels.
    pub eps: f64,
    /// The labels' reach per axis (the relation's `ε √((D⁻¹)_ii)`); `None`: ε.
    pub reach: Option<Vec<f64>>,
    /// Cells added beyond every face of the proxy domain (0: the grid is `P_S`).
    pub margin: usize,
    /// Memory limit (GiB).
    pub memory_limit_gib: f64,
}

impl AbstractionSetup {
    /// Validates the command-line words (`--gridding`, `--labels`, `--cells`).
    pub fn parse(
        _case: &Intersection,
        cells: &Option<Vec<usize>>,
        gridding: &str,
        labels: &str,
        eps: f64,
        memory_limit_gib: f64,
    ) -> anyhow::Result<Self> {
        use crate::cli::bad_input;
        let counts = cells.clone().unwrap_or_else(|| DEFAULT_CELLS.to_vec());
        if counts.len() != 4 {
            return Err(bad_input(format!(
                "--cells: the intersection proxy has 4 axes (v_A, s_A, v_S, s_S), got {} count(s)",
                counts.len()
            )));
        }
        let mode = match gridding {
            "exact" => abstraction::kernel::GriddingMode::Exact,
            "compatible" => abstraction::kernel::GriddingMode::COMPATIBLE_DEFAULT,
            other => {
                return Err(bad_input(format!(
                    "--gridding: unknown mode '{other}' (expected exact or compatible)"
                )));
            }
        };
        let faces = crate::soundness::parse_faces(labels)?;
        Ok(Self { counts, mode, faces, eps, reach: None, margin: 0, memory_limit_gib })
    }
}

/// The finite abstraction of the nominal proxy: grid, inputs, operator and ε-labels.
pub struct Abstraction {
    /// The grid over (v_A, s_A, v_S, s_S).
    pub grid: Grid,
    /// The concrete input of each abstract input.
    pub inputs: Vec<Vec<f64>>,
    /// The Bellman operator.
    pub operator: Box<dyn gmdp_core::BellmanOperator>,
    /// The ε-labelling over [`PROPOSITIONS`].
    pub labels: Box<dyn Labelling>,
    /// Which regions vanish or cover everything under the labels' reach.
    pub region_status: Vec<abstraction::labels::RegionStatus>,
    /// The labels' reach per axis (`None`: ε).
    pub reach: Option<Vec<f64>>,
}

/// Builds the abstraction of `(A_r × S)(θ̂, n̂)` on the grid of `setup`, from the grid,
/// model and labels of [`super::gridding`] (labels grown and shrunk by the box of
/// `setup.reach`, the ∞-norm ε box when it is `None`).
pub fn build_abstraction(
    case: &Intersection,
    setup: &AbstractionSetup,
) -> anyhow::Result<Abstraction> {
    use abstraction::labels::LabelNorm;
    use abstraction::memory::MemoryLimit;
    use abstraction::tensor::{CompatibleOperator, ExactOperator, OperatorConfig};

    let grid = gridding::proxy_grid_with_margin(case, &setup.counts, setup.margin)?;
    let inputs: Vec<Vec<f64>> = gridding::proxy_inputs(case)?.points().to_vec();
    let model = gridding::factored_model(case, grid.clone())?;
    let config = OperatorConfig::with_limit(MemoryLimit::gib(setup.memory_limit_gib));
    let operator: Box<dyn gmdp_core::BellmanOperator> = match setup.mode {
        abstraction::kernel::GriddingMode::Exact => Box::new(ExactOperator::new(model, &config)?),
        abstraction::kernel::GriddingMode::Compatible { tolerance } => {
            Box::new(CompatibleOperator::new(model, tolerance, &config)?)
        }
    };
    let labels = gridding::labelling(
        case,
        &grid,
        setup.eps,
        setup.reach.clone(),
        LabelNorm::Inf,
        setup.faces,
    )?;
    let region_status = labels.region_status();
    Ok(Abstraction {
        grid,
        inputs,
        operator,
        labels: Box::new(labels),
        region_status,
        reach: setup.reach.clone(),
    })
}

/// Lifts the parts of δ to the cells of `grid` as a [`GridCellDelta`]:
/// `δ(x̂, û) = δ₃ + δ₁(û) + sup { δ₂(x, û′) : x ∈ B(x̂), û′ ∈ U }`.
///
/// δ₂ is a field over the continuous proxy state and is evaluated where the chain of relations
/// evaluates it: at the nominal proxy state `x` related to the cell centre `x̂` by the gridding
/// relation, `‖x − x̂‖_D ≤ ε₃`. The box `B(x̂)` is the bounding box of that ellipsoid,
/// `x̂_i ± ε₃ √((D⁻¹)_ii)`, enlarged to contain the cell itself; only the axes `delta2_axes`
/// on which δ₂ depends are tabulated (the others are taken over the whole domain), and the
/// supremum is [`gmdp_core::DeltaField::sup_over_box`], a sound upper bound.
///
/// # Errors
/// If `d` is not positive definite or a part lies outside [0, 1].
pub fn lift_delta(
    grid: &Grid,
    d: &nalgebra::DMatrix<f64>,
    eps3: f64,
    delta3: f64,
    delta1: &[f64],
    delta2: &dyn gmdp_core::DeltaField,
    delta2_axes: &[usize],
    inputs: &[Vec<f64>],
) -> anyhow::Result<GridCellDelta> {
    let d_inv = d.clone().try_inverse().context("the gridding relation's D is not invertible")?;
    let dim = grid.dim();
    let mut reach = Vec::with_capacity(dim);
    for i in 0..dim {
        let v = d_inv[(i, i)];
        if !(v > 0.0) {
            bail!("the gridding relation's D is not positive definite (D⁻¹[{i}][{i}] = {v})");
        }
        reach.push((eps3 * v.sqrt()).max(0.5 * grid.widths()[i]));
    }
    let domain = grid.domain();
    let counts: Vec<usize> = delta2_axes.iter().map(|&a| grid.counts()[a]).collect();
    let n_table: usize = counts.iter().product();
    let mut table = Vec::with_capacity(n_table);
    let mut multi = vec![0usize; delta2_axes.len()];
    for _ in 0..n_table {
        let mut lower = domain.lower().to_vec();
        let mut upper = domain.upper().to_vec();
        for (t, &a) in delta2_axes.iter().enumerate() {
            let c = grid.axis_centre(a, multi[t]);
            lower[a] = c - reach[a];
            upper[a] = c + reach[a];
        }
        let region = AxisBox::new(lower, upper)?;
        let sup = inputs.iter().map(|u| delta2.sup_over_box(&region, u)).fold(0.0, f64::max);
        table.push(sup.min(1.0));
        // Next multi-index, last table axis fastest.
        for t in (0..multi.len()).rev() {
            multi[t] += 1;
            if multi[t] < counts[t] {
                break;
            }
            multi[t] = 0;
        }
    }
    Ok(GridCellDelta::new(grid, delta3, delta1.to_vec(), delta2_axes.to_vec(), table)?)
}

/// δ(x̂, û) = δ₁(û) + δ₂(x̂) + δ₃ of the case study on the abstraction's grid: δ₃ and D from
/// the gridding relation at the labels' ε ([`gridding::delta3`]: ε = ε₁ + ε₂ + ε₃ with
/// ε₁ = ε₂ = 0), δ₁ per input and the δ₂ field under `norm` from [`super::deltas`], lifted by
/// [`lift_delta`] (δ₂ depends on v_A and v_S, grid axes 0 and 2).
///
/// `relation` is the gridding relation at the labels' ε ([`gridding::delta3`]).
/// Returns the field, a JSON record of its parts and the relation's `D` (the best-in-ε cell
/// of an initial state must lie in the ellipsoid `‖x − x̂‖_D ≤ ε` of the relation: cells in the
/// larger Euclidean ball are not related and would not carry the guarantee).
pub fn computed_delta(
    case: &Intersection,
    relation: &abstraction::relation::GriddingRelation,
    abs: &Abstraction,
    norm: relations::ambiguity::DeltaNorm,
) -> anyhow::Result<(Box<dyn gmdp_core::CellDelta>, Value, nalgebra::DMatrix<f64>)> {
    let delta1: Vec<f64> = super::deltas::delta1_per_input(case)
        .context("δ₁ (model-order reduction)")?
        .iter()
        .map(|r| r.delta1)
        .collect();
    let field =
        super::deltas::delta2_field(case, norm, None).context("δ₂ (ambiguity compensation)")?;
    let lifted = lift_delta(
        &abs.grid,
        &relation.d,
        relation.epsilon,
        relation.delta,
        &delta1,
        &field,
        &[0, 2],
        &abs.inputs,
    )?;
    let parts = json!({
        "delta1_per_input": delta1,
        "delta2_norm": norm.as_str(),
        "delta2_max_lifted": gmdp_core::CellDelta::max(&lifted) - relation.delta - delta1.iter().copied().fold(0.0, f64::max),
        "delta3": relation.delta,
        "delta3_r": relation.r,
        "delta3_route": relation.route.name(),
        "delta3_verified": relation.verification.verified,
    });
    Ok((Box::new(lifted), parts, relation.d.clone()))
}

/// The coupling rule of the proxy's gridding relation (docs/soundness.md): the closed-loop
/// error matrix `Ā = A + B_w G` of the verified relation, the nominal proxy's mean map
/// `f̂(x̂, û) = A x̂ + B û + c`, and for the compatible kernels the snap of the mean to the
/// grid's lattice.
pub fn coupling_rule(
    case: &Intersection,
    a_bar: &nalgebra::DMatrix<f64>,
    mode: abstraction::kernel::GriddingMode,
    grid: &Grid,
) -> anyhow::Result<synth::CouplingRule> {
    let proxy = case.proxy_nominal()?;
    let linear = proxy.dynamics().as_linear().context("the nominal proxy is linear")?;
    let a = linear.base_state_matrix();
    let n = a.nrows();
    if a_bar.nrows() != n || a_bar.ncols() != n {
        bail!("the coupling's Ā is {}×{}, the proxy has {n} axes", a_bar.nrows(), a_bar.ncols());
    }
    let c = nalgebra::DMatrix::from_column_slice(n, 1, linear.offset().as_slice());
    Ok(crate::modelfile::pipeline::linear_coupling_rule(
        a,
        linear.input_matrix(),
        &c,
        a_bar,
        matches!(mode, abstraction::kernel::GriddingMode::Compatible { .. }),
        grid,
    ))
}

/// The refined controller of the case study for the 9-D closed loop `A × E`: the concrete
/// state maps to `(F x^A, P x^E) = (v_A, s_A, v_E, s_x)`, the first cell is chosen under
/// `choice` in the relation's ball, later cells follow `coupling` (the proved refinement) or,
/// without it, are chosen again at every step (NOT a guarantee); the DFA follows the
/// concrete outputs, and the fallback (no related cell, or the DFA already decided) is the
/// input closest to 0.
#[allow(clippy::too_many_arguments)]
pub fn build_controller(
    case: &Intersection,
    dfa: Arc<Dfa>,
    policy: Arc<Policy>,
    values: Arc<ValueField>,
    grid: Arc<Grid>,
    ball: synth::EpsBall,
    choice: synth::CellChoice,
    inputs: Vec<Vec<f64>>,
    coupling: Option<synth::CouplingRule>,
) -> anyhow::Result<synth::RefinedController> {
    let propositions = dfa.propositions().to_vec();
    let case_for_labels = case.clone();
    let label: Arc<synth::OutputLabelling> =
        Arc::new(move |y: &[f64]| output_letter(&case_for_labels, y, &propositions));
    let map: Arc<synth::AbstractMap> = Arc::new(|x: &[f64], out: &mut [f64]| {
        out.copy_from_slice(&Intersection::proxy_of(x));
    });
    let fallback = inputs
        .iter()
        .enumerate()
        .min_by(|a, b| a.1[0].abs().total_cmp(&b.1[0].abs()))
        .map(|(k, _)| gmdp_core::InputId::new(k))
        .context("no inputs")?;
    let controller = synth::RefinedController::new(
        dfa, policy, values, grid, ball, choice, map, label, inputs, fallback,
    );
    Ok(match coupling {
        Some(rule) => controller.with_refinement(synth::Refinement::Coupled(rule)),
        None => controller,
    })
}

/// The refined controller of a saved folder ([`build_controller`]): the first cell under the
/// saved `initial` convention and ε, then the saved `refinement` (`coupled` with the saved
/// `Ā`, or `per-step`). `refinement` overrides the saved rule.
pub fn refined_controller(
    case: &Intersection,
    dir: &Path,
    refinement: Option<crate::soundness::RefinementKind>,
) -> anyhow::Result<synth::RefinedController> {
    use crate::soundness::RefinementKind;
    let saved = load(dir)?;
    if saved.manifest_fingerprint != params_fingerprint(case) {
        bail!(
            "{}: the controller was synthesised for other intersection parameters (fingerprint {}, these {})",
            dir.join(crate::folder::MANIFEST).display(),
            saved.manifest_fingerprint,
            params_fingerprint(case)
        );
    }
    let settings = &saved.header["settings"];
    // The bound holds for the noise it was computed with: a controller of the std-dev reading
    // says nothing about runs under the variance reading (the fingerprint covers the
    // parameters, not the reading).
    if let Some(saved_reading) = settings["reading"].as_str()
        && saved_reading != case.reading().as_str()
    {
        bail!(
            "{}: the controller was synthesised under the {saved_reading} reading, not {} (give --reading {saved_reading}, or leave --reading out)",
            dir.join("header.json").display(),
            case.reading().as_str()
        );
    }
    let eps = settings["eps"].as_f64().context("header settings.eps")?;
    let choice = match settings["initial"].as_str() {
        Some("containing") => synth::CellChoice::Containing,
        Some("best-in-eps") => synth::CellChoice::BestInEps,
        other => bail!("{}: unknown initial convention {other:?}", dir.display()),
    };
    let saved_rule = match settings["refinement"].as_str() {
        Some("coupled") => RefinementKind::Coupled,
        Some("per-step") | None => RefinementKind::PerStep,
        Some(other) => bail!("{}: unknown refinement {other:?}", dir.display()),
    };
    let d = relation_d_of(settings)?;
    let ball = crate::modelfile::pipeline::relation_ball(&saved.grid, eps, d.as_ref());
    let coupling = match refinement.unwrap_or(saved_rule) {
        RefinementKind::PerStep => None,
        RefinementKind::Coupled => {
            let a_bar = matrix_of(settings, "coupling_a_bar")?.with_context(|| {
                format!(
                    "{}: the folder has no coupling (δ was not computed): --refinement coupled needs the gridding relation",
                    dir.display()
                )
            })?;
            let mode = match settings["gridding"].as_str() {
                Some("exact") => abstraction::kernel::GriddingMode::Exact,
                Some("compatible") => abstraction::kernel::GriddingMode::COMPATIBLE_DEFAULT,
                other => bail!("{}: unknown gridding {other:?}", dir.display()),
            };
            Some(coupling_rule(case, &a_bar, mode, &saved.grid)?)
        }
    };
    build_controller(
        case,
        saved.dfa,
        saved.policy,
        saved.values,
        saved.grid,
        ball,
        choice,
        saved.inputs,
        coupling,
    )
}

/// The noise reading a saved intersection controller was synthesised under
/// (`settings.reading` of its `header.json`), read without loading the arrays; `None` when
/// the folder has no readable header (the full load then reports what is wrong).
pub fn saved_reading(dir: &Path) -> Option<NoiseReading> {
    let text = std::fs::read_to_string(dir.join("header.json")).ok()?;
    let header: serde_json::Value = serde_json::from_str(&text).ok()?;
    header["settings"]["reading"].as_str()?.parse().ok()
}

/// The relation's `D` recorded in a saved header (`settings.relation_d`, rows), when δ was
/// computed; `None` otherwise (then the ε-ball is Euclidean and no guarantee is transferred).
pub fn relation_d_of(settings: &Value) -> anyhow::Result<Option<nalgebra::DMatrix<f64>>> {
    matrix_of(settings, "relation_d")
}

/// A square matrix recorded as rows under `settings.<key>`; `None` when absent.
pub fn matrix_of(settings: &Value, key: &str) -> anyhow::Result<Option<nalgebra::DMatrix<f64>>> {
    let Some(rows) = settings.get(key).and_then(Value::as_array) else { return Ok(None) };
    let n = rows.len();
    let mut d = nalgebra::DMatrix::zeros(n, n);
    for (i, row) in rows.iter().enumerate() {
        let row = row.as_array().with_context(|| format!("settings.{key}[{i}] is not a row"))?;
        if row.len() != n {
            bail!("settings.{key}[{i}] has {} entries, expected {n}", row.len());
        }
        for (j, v) in row.iter().enumerate() {
            let v = v
                .as_f64()
                .filter(|v| v.is_finite())
                .with_context(|| format!("settings.{key}[{i}][{j}] is not a finite number"))?;
            d[(i, j)] = v;
        }
    }
    Ok(Some(d))
}

/// `D` as JSON rows (for saved headers).
pub fn relation_d_json(d: &nalgebra::DMatrix<f64>) -> Value {
    json!(
        (0..d.nrows())
            .map(|i| (0..d.ncols()).map(|j| d[(i, j)]).collect::<Vec<_>>())
            .collect::<Vec<_>>()
    )
}

#[cfg(test)]
mod tests {
    /// The best-in-ε ball of a computed relation is its D-ellipsoid, not the Euclidean ball:
    /// a Euclidean-ball cell outside the ellipsoid is not related and carries no guarantee.
    #[test]
    fn relation_d_round_trips_and_ball_is_the_ellipsoid() {
        let d = nalgebra::DMatrix::from_row_slice(2, 2, &[4.0, 1.0, 1.0, 2.0]);
        let back = relation_d_of(&json!({ "relation_d": relation_d_json(&d) })).unwrap().unwrap();
        assert_eq!(back, d);
        assert!(relation_d_of(&json!({})).unwrap().is_none());
        let grid = abstraction::grid::Grid::new(
            AxisBox::new(vec![0.0, 0.0], vec![1.0, 1.0]).unwrap(),
            vec![4, 4],
        )
        .unwrap();
        let ball = crate::modelfile::pipeline::relation_ball(&grid, 0.5, Some(&d));
        // zᵀ D z with z = (0.3, 0): 0.36 > 0.25, although ‖z‖ = 0.3 < 0.5.
        assert!(!ball.contains(&[0.3, 0.0]));
        assert!(synth::EpsBall::euclidean(2, 0.5).contains(&[0.3, 0.0]));
        assert!(ball.contains(&[0.2, 0.0]));
        // The bounding box contains the ellipsoid: its half-widths are ε √((D⁻¹)_ii).
        let dinv = d.clone().try_inverse().unwrap();
        for (i, h) in ball.half_widths().iter().enumerate() {
            assert!((h - 0.5 * dinv[(i, i)].sqrt()).abs() < 1e-12);
        }
    }

    use super::*;
    use crate::conventions::NoiseReading;
    use gmdp_core::{ConstCellDelta, Par};
    use synth::{NoObserver, Stopping, SynthConfig, synthesize};

    fn small() -> (Intersection, Abstraction) {
        let case = Intersection::builtin(NoiseReading::Variance);
        let setup =
            AbstractionSetup::parse(&case, &Some(vec![4, 6, 4, 6]), "exact", "interior", 0.2, 1.0)
                .unwrap();
        let abs = build_abstraction(&case, &setup).unwrap();
        (case, abs)
    }

    #[test]
    fn save_and_load_round_trip() {
        let (case, abs) = small();
        let dfa =
            Dfa::from_formula_text(&case.params().spec.formula, abs.labels.propositions()).unwrap();
        let cfg = SynthConfig {
            stopping: Stopping::Converge { threshold: 1e-10, max_sweeps: 1000 },
            upper_bound: false,
            par: Par::Seq,
        };
        let result = synthesize(
            abs.operator.as_ref(),
            abs.labels.as_ref(),
            &dfa,
            &ConstCellDelta(0.01),
            &cfg,
            &mut NoObserver,
        )
        .unwrap();
        let dir = std::env::temp_dir().join(format!("synth-save-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let info = SaveInfo {
            scenario: "intersection".into(),
            formula: case.params().spec.formula.clone(),
            settings: json!({ "eps": 0.2, "initial": "containing" }),
            model_fingerprint: params_fingerprint(&case),
        };
        let stage = Staging::prepare(&dir, "--save", false).unwrap();
        save(stage, &info, &abs.grid, &abs.inputs, abs.labels.as_ref(), &dfa, &result).unwrap();
        let loaded = load(&dir).unwrap();
        assert_eq!(loaded.values.as_ref(), &result.lower);
        assert_eq!(loaded.policy.as_ref(), &result.policy);
        assert_eq!(loaded.inputs, abs.inputs);
        assert_eq!(loaded.grid.counts(), abs.grid.counts());
        // The initial-state field is the value before reading each cell's label.
        let bytes = std::fs::read(dir.join("p_initial.f64")).unwrap();
        let mut expected = vec![0.0; abs.grid.n_cells()];
        initial_field_chunk(&dfa, abs.labels.as_ref(), &result.lower, 0, &mut expected);
        let got = crate::folder::f64_array(&dir, &bytes, abs.grid.n_cells()).unwrap();
        assert_eq!(got, expected);
        assert!(got.iter().any(|&v| v > 0.0));
        // No temporary file or folder is left behind.
        assert!(
            std::fs::read_dir(&dir).unwrap().all(|e| !e
                .unwrap()
                .file_name()
                .to_string_lossy()
                .ends_with(".tmp"))
        );
        // The refined controller builds from the folder; a damaged folder is an error; a
        // folder of other parameters is refused.
        refined_controller(&case, &dir, None).unwrap();
        let mut other = case.params().clone();
        other.tau *= 2.0;
        let other = Intersection::new(other, NoiseReading::Variance);
        let err = refined_controller(&other, &dir, None).err().unwrap();
        assert!(format!("{err:#}").contains("other intersection parameters"), "{err:#}");
        std::fs::write(dir.join("value_q0.f64"), [0u8; 12]).unwrap();
        let err = load(&dir).err().unwrap();
        assert!(format!("{err:#}").contains("12 bytes"), "{err:#}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// δ₂(x) = 0.01 |x₀| + 0.02 |x₂| (monotone in |x₀|, |x₂|), with an exact box supremum.
    #[derive(Debug)]
    struct Linear2;

    impl gmdp_core::DeltaField for Linear2 {
        fn at(&self, x: &[f64], _u: &[f64]) -> f64 {
            0.01 * x[0].abs() + 0.02 * x[2].abs()
        }
        fn sup_over_box(&self, b: &AxisBox, _u: &[f64]) -> f64 {
            let m = |a: usize| b.interval(a).0.abs().max(b.interval(a).1.abs());
            0.01 * m(0) + 0.02 * m(2)
        }
        fn sup(&self) -> f64 {
            1.0
        }
    }

    #[test]
    fn lifted_delta_bounds_the_field_on_the_related_ellipsoid() {
        use gmdp_core::{CellDelta, DeltaField, InputId};
        let case = Intersection::builtin(NoiseReading::Variance);
        let grid = gridding::proxy_grid(&case, &[4, 3, 5, 3]).unwrap();
        let d = nalgebra::DMatrix::from_diagonal(&nalgebra::DVector::from_row_slice(&[
            4.0, 1.0, 1.0, 2.0,
        ]));
        let eps = 0.3;
        let inputs = vec![vec![-1.0], vec![1.0]];
        let lifted =
            lift_delta(&grid, &d, eps, 0.05, &[0.0, 0.02], &Linear2, &[0, 2], &inputs).unwrap();
        let mut centre = vec![0.0; 4];
        for cell in 0..grid.n_cells() {
            grid.cell_centre(StateId::new(cell), &mut centre);
            // Points of the ε-ellipsoid along each axis: x = c ± ε / √D_ii e_i.
            for axis in 0..4 {
                for sign in [-1.0, 1.0] {
                    let mut x = centre.clone();
                    x[axis] += sign * eps / d[(axis, axis)].sqrt();
                    for (u, du) in [(0, 0.0), (1, 0.02)] {
                        let lifted_value = lifted.delta(StateId::new(cell), InputId::new(u));
                        let point = 0.05 + du + Linear2.at(&x, &inputs[u]);
                        assert!(
                            lifted_value >= point - 1e-15,
                            "cell {cell}: {lifted_value} < {point}"
                        );
                    }
                }
            }
        }
        // The lowest cell: v_A box [0, 0.75] (the cell is wider than the ellipsoid), v_S box
        // [0.75, 1.35]; no input part.
        assert!(
            (lifted.min() - (0.05 + 0.01 * 0.75 + 0.02 * 1.35)).abs() < 1e-12,
            "{}",
            lifted.min()
        );
    }

    /// The coupled refinement on the 9-D closed loop: the environment's true θ and witness
    /// (β, Ψ) differ from the nominal proxy, but the rule reads the nominal noise off the
    /// concrete step, so the relation's invariance keeps its cell related at every step in
    /// which it lies in the grid. Followed over runs of up to 40 steps under constant inputs,
    /// on a grid extended past P_S (a wrong Ā, mean or state map makes the error leave the
    /// ellipsoid within a few steps: checked with Ā = A).
    #[test]
    fn coupled_cells_stay_related_on_the_concrete_closed_loop() {
        let case = Intersection::builtin(NoiseReading::StdDev);
        let counts = [20, 17, 20, 32];
        let quick =
            abstraction::relation::LmiSettings { lambda_grid: 8, refine_steps: 8, tighten: 1e-6 };
        let mode = abstraction::kernel::GriddingMode::Exact;
        let rel = gridding::delta3_with(&case, &counts, mode, 0.2, &quick).unwrap();
        // Ten more cells beyond every face, so that runs can be followed past P_S.
        let grid = gridding::proxy_grid_with_margin(&case, &counts, 10).unwrap();
        let problem = gridding::gridding_problem(&case, &grid, mode, 0.2).unwrap();
        let ball = crate::modelfile::pipeline::relation_ball(&grid, 0.2, Some(&rel.d));
        let system = case.closed_loop().unwrap();
        let follow = |a_bar: &nalgebra::DMatrix<f64>| -> (usize, usize) {
            let rule = coupling_rule(&case, a_bar, mode, &grid).unwrap();
            let (mut steps, mut lost) = (0, 0);
            for run in 0..40u64 {
                let mut rng = gmdp_core::rng::seeded(5, run);
                let u = &[-1.0, -0.5, 0.0, 0.5, 1.0][run as usize % 5];
                let r = |k: u64| ((run * 7 + k * 13) % 10) as f64 / 10.0;
                let x0 = [0.3 + 2.4 * r(1), 0.2 + 2.0 * r(2), 1.5 + 2.0 * r(3), 0.2 + 3.0 * r(4)];
                let mut x = case.initial_state(x0);
                let mut z = Intersection::proxy_of(&x);
                let mut cell = grid.containing_cell(&z).unwrap();
                let mut next = vec![0.0; x.len()];
                let mut target = [0.0; 4];
                for _ in 0..40 {
                    system.sample_next(&x, &[*u], &[], &[], &[0.79, 0.81], &mut rng, &mut next);
                    std::mem::swap(&mut x, &mut next);
                    let z1 = Intersection::proxy_of(&x);

                    rule.successor_point(&centre_of(&grid, cell), &z, &[*u], &z1, &mut target);
                    let Some(c1) = grid.containing_cell(&target) else { break };
                    let diff: Vec<f64> =
                        centre_of(&grid, c1).iter().zip(&z1).map(|(a, b)| a - b).collect();
                    if !ball.contains_with_slack(&diff) {
                        lost += 1;
                        break;
                    }
                    (z, cell) = (z1, c1);
                    steps += 1;
                }
            }
            (steps, lost)
        };
        let (steps, lost) = follow(&problem.closed_loop(&rel.g, rel.k.as_ref()));
        assert!(steps > 80, "{steps} coupled steps");
        assert_eq!(lost, 0, "the coupled cell left the relation");
        // The same with G = 0 (Ā = A): the error is no longer kept in the ellipsoid.
        let (_, lost_wrong) = follow(&problem.a);
        assert!(lost_wrong > 0, "a wrong Ā went unnoticed");
    }

    #[test]
    fn output_letters_follow_the_regions() {
        let case = Intersection::builtin(NoiseReading::Variance);
        let props: Vec<String> = PROPOSITIONS.iter().map(|s| s.to_string()).collect();
        // Inside P_C (s_A, s_E ∈ [1.5, 2.5]).
        assert_eq!(output_letter(&case, &[1.0, 2.0, 2.0, 2.0], &props), 0b011);
        // In P_T (s_A ∈ [2.5, 3.5]).
        assert_eq!(output_letter(&case, &[1.0, 3.0, 2.0, 0.5], &props), 0b101);
        // Outside the proxy domain (v_A > 3).
        assert_eq!(output_letter(&case, &[3.2, 0.5, 2.0, 0.5], &props), 0b000);
    }

    #[test]
    fn bad_settings_are_rejected_with_the_flag() {
        let case = Intersection::builtin(NoiseReading::Variance);
        let e = AbstractionSetup::parse(&case, &Some(vec![4, 4]), "exact", "interior", 0.2, 1.0)
            .unwrap_err();
        assert!(e.to_string().contains("--cells"), "{e}");
        let e = AbstractionSetup::parse(&case, &None, "tensor", "interior", 0.2, 1.0).unwrap_err();
        assert!(e.to_string().contains("--gridding"), "{e}");
        let e = AbstractionSetup::parse(&case, &None, "exact", "some", 0.2, 1.0).unwrap_err();
        assert!(e.to_string().contains("--labels"), "{e}");
    }
}
