//! Model files: users' own systems without writing Rust (format 1, TOML).
//!
//! A model file describes a linear-Gaussian system `x⁺ = A(θ) x + B u + c + w`, `y = C x`,
//! with its noise (named: `variances`, `std_devs` or `cov`; optionally truncated to a box),
//! output regions (the atomic propositions), an scLTL formula or a hand-written DFA, the
//! abstraction grid, the gridding relation's ε and δ source, synthesis settings, initial
//! states and Monte-Carlo settings. `docs/model-files.md` documents the schema with worked
//! examples; the tutorial scenarios in `data/` are model files.
//!
//! Validation happens once, here: every error names the file, the line and the field.

pub mod guard;
pub mod schema;

use std::collections::BTreeMap;
use std::fmt;
use std::path::Path;

use abstraction::{LabelFaces, LabelNorm};
use gmdp_core::{AxisBox, Covariance, LinearDynamics, Noise, TruncatedGaussian};
use nalgebra::{DMatrix, DVector};
use synth::CellChoice;

pub use schema::RawModelFile;

pub use crate::words::{DeltaSource, Gridding};

/// An error in a model file: file, line (when known), field and what is wrong.
#[derive(Clone, Debug, PartialEq)]
#[non_exhaustive]
pub struct ModelFileError {
    /// The file (as given).
    pub file: String,
    /// 1-based line, when the format knows it.
    pub line: Option<usize>,
    /// The field, e.g. `model.noise.variances[1]`.
    pub field: String,
    /// What is wrong.
    pub message: String,
}

impl fmt::Display for ModelFileError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.line {
            Some(line) => write!(f, "{}:{}: {}: {}", self.file, line, self.field, self.message),
            None => write!(f, "{}: {}: {}", self.file, self.field, self.message),
        }
    }
}

impl std::error::Error for ModelFileError {}

impl ModelFileError {
    /// An error about `field` of `file` at `line`.
    pub fn new(
        file: impl Into<String>,
        line: Option<usize>,
        field: impl Into<String>,
        message: impl Into<String>,
    ) -> Self {
        Self { file: file.into(), line, field: field.into(), message: message.into() }
    }
}

/// A hand-written DFA: states `0..n_states`, transitions guarded by propositional formulas
/// over the regions (`p1`, `!p2`, `p1 & !p2`, `true`), checked in order.
#[derive(Clone, Debug, PartialEq)]
pub struct HandDfa {
    /// Number of states.
    pub n_states: usize,
    /// Initial state.
    pub initial: usize,
    /// Accepting states.
    pub accepting: Vec<usize>,
    /// `(from, guard, to)`; the first matching guard wins; no match means stay.
    pub transitions: Vec<(usize, String, usize)>,
}

/// The specification.
#[derive(Clone, Debug, PartialEq)]
pub enum SpecSource {
    /// scLTL text over the region names.
    Formula(String),
    /// A hand-written DFA.
    Dfa(HandDfa),
}

/// A validated linear-Gaussian model.
#[derive(Clone, Debug)]
pub struct LinearModel {
    /// A₀.
    pub a: DMatrix<f64>,
    /// B.
    pub b: DMatrix<f64>,
    /// C.
    pub c: DMatrix<f64>,
    /// Offset.
    pub offset: DVector<f64>,
    /// Parameter terms Aₖ (A(θ) = A₀ + Σ θₖ Aₖ).
    pub param_terms: Vec<DMatrix<f64>>,
    /// Θ (when there are parameters).
    pub params: Option<AxisBox>,
    /// θ̂ used by the nominal model.
    pub param_nominal: Vec<f64>,
    /// X.
    pub state_space: AxisBox,
    /// U.
    pub input_space: AxisBox,
    /// The noise law.
    pub noise: Noise,
    /// Covariance of the (untruncated) noise.
    pub noise_cov: Covariance,
}

impl LinearModel {
    /// The dynamics.
    pub fn dynamics(&self) -> LinearDynamics {
        let mut d = LinearDynamics::new(self.a.clone())
            .and_then(|d| d.with_input(self.b.clone()))
            .and_then(|d| d.with_offset(self.offset.clone()))
            .expect("validated");
        for t in &self.param_terms {
            d = d.with_param_term(t.clone()).expect("validated");
        }
        d
    }

    /// The state matrix at the nominal parameters.
    pub fn nominal_a(&self) -> DMatrix<f64> {
        self.dynamics().state_matrix(&self.param_nominal)
    }
}

/// The abstraction settings.
#[derive(Clone, Debug, PartialEq)]
pub struct AbstractionSpec {
    /// Cells per state axis.
    pub cells: Vec<usize>,
    /// Gridded points per input axis (endpoints included).
    pub inputs_per_axis: Vec<usize>,
    /// Gridding mode.
    pub gridding: Gridding,
    /// Kernel truncation tolerance (entries below it are dropped: lost mass).
    pub truncation: f64,
    /// Label faces.
    pub labels: LabelFaces,
    /// Label norm.
    pub label_norm: LabelNorm,
    /// The reference toolbox's recorded-run quirk: spread the grid with these standard
    /// deviations instead of the model's noise. Breaks the guarantee; reproduction only.
    pub quirk_grid_std_devs: Option<Vec<f64>>,
}

/// The relation settings.
#[derive(Clone, Debug, PartialEq)]
pub struct RelationSpec {
    /// ε.
    pub epsilon: f64,
    /// δ source.
    pub delta: DeltaSource,
}

/// Synthesis settings.
#[derive(Clone, Debug, PartialEq)]
pub struct SynthesisSpec {
    /// Sweep cap.
    pub max_sweeps: usize,
    /// Convergence threshold on the sup-norm change.
    pub threshold: f64,
    /// A fixed number of sweeps (the reference tutorials), overriding convergence.
    pub fixed_sweeps: Option<usize>,
    /// Initial-cell convention.
    pub initial_cell: CellChoice,
}

/// Monte-Carlo settings.
#[derive(Clone, Debug, PartialEq)]
pub struct SimulationSpec {
    /// Episodes.
    pub runs: u64,
    /// Horizon cap.
    pub horizon: usize,
    /// Seed.
    pub seed: u64,
}

/// A validated model file.
#[derive(Clone, Debug)]
pub struct ModelFile {
    /// Where it came from (for messages).
    pub origin: String,
    /// The line of each main field (`model.noise`, `abstraction.cells`, …), so that checks
    /// after validation (the pipeline's) can still name the line.
    pub field_lines: BTreeMap<String, usize>,
    /// Name.
    pub name: String,
    /// Description.
    pub description: String,
    /// The model.
    pub model: LinearModel,
    /// Atomic propositions: `(name, box over y)`, in file order (bit order of letters).
    pub regions: Vec<(String, AxisBox)>,
    /// The specification.
    pub spec: SpecSource,
    /// Abstraction settings.
    pub abstraction: AbstractionSpec,
    /// Relation settings.
    pub relation: RelationSpec,
    /// Synthesis settings.
    pub synthesis: SynthesisSpec,
    /// Initial states `(name, x₀)`.
    pub initial_states: Vec<(String, Vec<f64>)>,
    /// Monte-Carlo settings.
    pub simulation: SimulationSpec,
}

/// The largest model file (bytes): a model file is a page of TOML; anything near this size
/// is a mistake (e.g. `--model /dev/zero` or a data file).
pub const MAX_MODEL_FILE_BYTES: u64 = 16 << 20;

/// The largest magnitude of any number in a model file: beyond it products of a few
/// entries lose all precision or overflow in f64, and the abstraction is meaningless.
pub const MAX_MAGNITUDE: f64 = 1e9;

/// The range of standard deviations (`std_devs`, `quirk_grid_std_devs`): narrower or wider
/// noise than this makes the Gaussian cell masses all 0/1 or all lost, and its square leaves
/// the precision of f64 arithmetic with the other numbers.
pub const STD_DEV_RANGE: (f64, f64) = (1e-9, 1e9);

/// Reads a model file's text: a regular file (not a device, FIFO or folder: those would
/// block or never end) of at most [`MAX_MODEL_FILE_BYTES`], in UTF-8.
pub fn read_model_text(path: &Path) -> Result<String, ModelFileError> {
    use std::io::Read;
    let origin = path.display().to_string();
    let err = |message: String| ModelFileError {
        file: origin.clone(),
        line: None,
        field: "file".into(),
        message,
    };
    let meta = std::fs::metadata(path).map_err(|e| err(format!("cannot read: {e}")))?;
    if !meta.is_file() {
        let kind = if meta.is_dir() { "a folder" } else { "a device, FIFO or socket" };
        return Err(err(format!("cannot read: {kind}, not a regular file")));
    }
    if meta.len() > MAX_MODEL_FILE_BYTES {
        return Err(err(format!(
            "{} bytes: model files are at most {MAX_MODEL_FILE_BYTES} bytes (16 MiB)",
            meta.len()
        )));
    }
    let mut bytes = Vec::new();
    std::fs::File::open(path)
        .and_then(|f| f.take(MAX_MODEL_FILE_BYTES + 1).read_to_end(&mut bytes))
        .map_err(|e| err(format!("cannot read: {e}")))?;
    if bytes.len() as u64 > MAX_MODEL_FILE_BYTES {
        return Err(err(format!(
            "more than {MAX_MODEL_FILE_BYTES} bytes: model files are at most 16 MiB"
        )));
    }
    String::from_utf8(bytes)
        .map_err(|e| err(format!("not UTF-8 text (byte {})", e.utf8_error().valid_up_to())))
}

impl ModelFile {
    /// Reads ([`read_model_text`]) and validates a file.
    pub fn load(path: &Path) -> Result<Self, ModelFileError> {
        let text = read_model_text(path)?;
        Self::parse(&text, &path.display().to_string())
    }

    /// Parses and validates text; `origin` names it in errors.
    pub fn parse(text: &str, origin: &str) -> Result<Self, ModelFileError> {
        schema::parse(text, origin)
    }

    /// The output dimension.
    pub fn output_dim(&self) -> usize {
        self.model.c.nrows()
    }

    /// The gridded input points (row-major over input axes, first axis slowest).
    pub fn input_points(&self) -> Vec<Vec<f64>> {
        let u = &self.model.input_space;
        let mut pts = vec![Vec::new()];
        for (axis, &n) in self.abstraction.inputs_per_axis.iter().enumerate() {
            let (lo, hi) = u.interval(axis);
            let vals: Vec<f64> = if n == 1 {
                vec![0.5 * (lo + hi)]
            } else {
                (0..n).map(|i| lo + (hi - lo) * i as f64 / (n - 1) as f64).collect()
            };
            pts = pts
                .into_iter()
                .flat_map(|p| {
                    vals.iter().map(move |v| {
                        let mut q = p.clone();
                        q.push(*v);
                        q
                    })
                })
                .collect();
        }
        pts
    }

    /// Names of the atomic propositions.
    pub fn proposition_names(&self) -> Vec<String> {
        self.regions.iter().map(|r| r.0.clone()).collect()
    }

    /// An error about `field` of this file, with the line of the field (or of its closest
    /// recorded parent, e.g. `model.noise` for `model.noise.std_devs`).
    pub fn error(&self, field: &str, message: impl Into<String>) -> ModelFileError {
        let mut key = field;
        let line = loop {
            if let Some(l) = self.field_lines.get(key) {
                break Some(*l);
            }
            match key.rfind(['.', '[']) {
                Some(i) => key = &key[..i],
                None => break None,
            }
        };
        ModelFileError {
            file: self.origin.clone(),
            line,
            field: field.to_string(),
            message: message.into(),
        }
    }
}

/// Builds a noise law from its named parts (shared by the schema and tests).
pub fn build_noise(cov: Covariance, support: Option<AxisBox>) -> Result<Noise, String> {
    match support {
        None => Ok(Noise::Gaussian(cov)),
        Some(s) => TruncatedGaussian::new(cov, s).map(Noise::Truncated).map_err(|e| e.to_string()),
    }
}

#[cfg(test)]
mod tests;
