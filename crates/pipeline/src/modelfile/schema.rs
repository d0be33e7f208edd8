//! The raw TOML schema of model files and its validation into [`ModelFile`], one function per
//! section (`[model]`, `[model.noise]`, `[regions]`, `[spec]`, `[abstraction]`, `[relation]`,
//! `[synthesis]`, `[[initial_states]]`, `[simulation]`).
//!
//! The section validators and the [`Ctx`] helpers are public: other templates of the format
//! (the intersection case study's, in `scenarios`) reuse them, so every template names its
//! errors the same way.

use std::collections::BTreeMap;
use std::ops::Range;

use abstraction::{LabelFaces, LabelNorm};
use gmdp_core::{AxisBox, Covariance, Noise};
use nalgebra::{DMatrix, DVector};
use serde::Deserialize;
use synth::CellChoice;
use toml::Spanned;

use super::{
    AbstractionSpec, DeltaSource, Gridding, HandDfa, LinearModel, MAX_MAGNITUDE, ModelFile,
    ModelFileError, RelationSpec, STD_DEV_RANGE, SimulationSpec, SpecSource, SynthesisSpec,
    build_noise,
};
use crate::limits::{MAX_HORIZON, MAX_SWEEPS};
use crate::words::parse_label_norm;

/// The supported format version.
pub const FORMAT: i64 = 1;

/// The file as written (before validation).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawModelFile {
    format: Spanned<i64>,
    name: Spanned<String>,
    #[serde(default)]
    description: String,
    model: Spanned<RawModel>,
    regions: Spanned<BTreeMap<String, Spanned<Vec<Vec<f64>>>>>,
    spec: Spanned<RawSpec>,
    abstraction: Spanned<RawAbstraction>,
    relation: Spanned<RawRelation>,
    #[serde(default)]
    synthesis: RawSynthesis,
    initial_states: Spanned<Vec<Spanned<RawInitial>>>,
    #[serde(default)]
    simulation: RawSimulation,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawModel {
    kind: Spanned<String>,
    #[serde(rename = "A")]
    a: Spanned<Vec<Vec<f64>>>,
    #[serde(rename = "B")]
    b: Spanned<Vec<Vec<f64>>>,
    #[serde(rename = "C")]
    c: Option<Spanned<Vec<Vec<f64>>>>,
    offset: Option<Spanned<Vec<f64>>>,
    state_space: Spanned<Vec<Vec<f64>>>,
    input_space: Spanned<Vec<Vec<f64>>>,
    noise: Spanned<RawNoise>,
    params: Option<Spanned<RawParams>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawParams {
    #[serde(rename = "box")]
    range: Spanned<Vec<Vec<f64>>>,
    nominal: Spanned<Vec<f64>>,
    terms: Spanned<Vec<Vec<Vec<f64>>>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawNoise {
    variances: Option<Spanned<Vec<f64>>>,
    std_devs: Option<Spanned<Vec<f64>>>,
    cov: Option<Spanned<Vec<Vec<f64>>>>,
    support: Option<Spanned<Vec<Vec<f64>>>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSpec {
    formula: Option<Spanned<String>>,
    dfa: Option<Spanned<RawDfa>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawDfa {
    states: Spanned<i64>,
    initial: Spanned<i64>,
    accepting: Spanned<Vec<i64>>,
    transitions: Vec<Spanned<RawTransition>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawTransition {
    from: i64,
    to: i64,
    when: String,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawAbstraction {
    cells: Spanned<Vec<i64>>,
    inputs_per_axis: Spanned<Vec<i64>>,
    gridding: Option<Spanned<String>>,
    truncation: Option<Spanned<f64>>,
    labels: Option<Spanned<String>>,
    label_norm: Option<Spanned<String>>,
    quirk_grid_std_devs: Option<Spanned<Vec<f64>>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
/// `[relation]` as written.
pub struct RawRelation {
    /// `epsilon`.
    pub epsilon: Spanned<f64>,
    /// `delta`: `"computed"`, `"none"` or a number.
    pub delta: Spanned<toml::Value>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
/// `[synthesis]` as written.
pub struct RawSynthesis {
    /// `max_sweeps`.
    pub max_sweeps: Option<Spanned<i64>>,
    /// `threshold`.
    pub threshold: Option<Spanned<f64>>,
    /// `fixed_sweeps`.
    pub fixed_sweeps: Option<Spanned<i64>>,
    /// `initial_cell`.
    pub initial_cell: Option<Spanned<String>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
/// One `[[initial_states]]` entry as written.
pub struct RawInitial {
    /// `name`.
    pub name: String,
    /// `state`.
    pub state: Spanned<Vec<f64>>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
/// `[simulation]` as written.
pub struct RawSimulation {
    /// `runs`.
    pub runs: Option<Spanned<i64>>,
    /// `horizon`.
    pub horizon: Option<Spanned<i64>>,
    /// `seed`.
    pub seed: Option<Spanned<i64>>,
}

/// The text being validated and its origin: errors name the file, the line and the field.
pub struct Ctx<'a> {
    /// The file's text.
    pub text: &'a str,
    /// Where it came from (for messages).
    pub origin: &'a str,
}

impl Ctx<'_> {
    /// The 1-based line of a span.
    pub fn line(&self, span: &Range<usize>) -> usize {
        let end = span.start.min(self.text.len());
        self.text[..end].bytes().filter(|b| *b == b'\n').count() + 1
    }

    /// An error about `field` at `span`.
    pub fn err(
        &self,
        span: &Range<usize>,
        field: impl Into<String>,
        message: impl Into<String>,
    ) -> ModelFileError {
        ModelFileError {
            file: self.origin.to_string(),
            line: Some(self.line(span)),
            field: field.into(),
            message: message.into(),
        }
    }

    /// Every value finite and within ±[`MAX_MAGNITUDE`].
    pub fn finite(
        &self,
        span: &Range<usize>,
        field: &str,
        values: &[f64],
    ) -> Result<(), ModelFileError> {
        self.finite_within(span, field, values, MAX_MAGNITUDE)
    }

    fn finite_within(
        &self,
        span: &Range<usize>,
        field: &str,
        values: &[f64],
        limit: f64,
    ) -> Result<(), ModelFileError> {
        for (i, v) in values.iter().enumerate() {
            if !v.is_finite() {
                return Err(self.err(
                    span,
                    format!("{field}[{i}]"),
                    format!("{v} is not a finite number"),
                ));
            }
            if v.abs() > limit {
                return Err(self.err(
                    span,
                    format!("{field}[{i}]"),
                    format!(
                        "{v:e} is beyond ±{limit:e}: rescale the model (numbers this large make the abstraction meaningless in f64)"
                    ),
                ));
            }
        }
        Ok(())
    }

    /// Strictly positive values (those that are > 0; the sign is the constructor's to
    /// report) must lie in `[lo, hi]`.
    fn positive_within(
        &self,
        span: &Range<usize>,
        field: &str,
        values: &[f64],
        (lo, hi): (f64, f64),
        what: &str,
    ) -> Result<(), ModelFileError> {
        for (i, v) in values.iter().enumerate() {
            if *v > 0.0 && !(lo <= *v && *v <= hi) {
                return Err(self.err(
                    span,
                    format!("{field}[{i}]"),
                    format!(
                        "{v:e} is outside [{lo:e}, {hi:e}]: {what} this narrow or wide makes the model meaningless in f64"
                    ),
                ));
            }
        }
        Ok(())
    }

    /// A matrix with the given shape (when given), every entry finite.
    pub fn matrix(
        &self,
        m: &Spanned<Vec<Vec<f64>>>,
        field: &str,
        rows: Option<usize>,
        cols: Option<usize>,
    ) -> Result<DMatrix<f64>, ModelFileError> {
        self.matrix_within(m, field, rows, cols, MAX_MAGNITUDE)
    }

    fn matrix_within(
        &self,
        m: &Spanned<Vec<Vec<f64>>>,
        field: &str,
        rows: Option<usize>,
        cols: Option<usize>,
        limit: f64,
    ) -> Result<DMatrix<f64>, ModelFileError> {
        let span = m.span();
        let rows_v = m.get_ref();
        if rows_v.is_empty() {
            return Err(self.err(&span, field, "matrix has no rows"));
        }
        if let Some(r) = rows
            && rows_v.len() != r
        {
            return Err(self.err(&span, field, format!("has {} rows, expected {r}", rows_v.len())));
        }
        let ncols = rows_v[0].len();
        if let Some(c) = cols
            && ncols != c
        {
            return Err(self.err(&span, field, format!("has {ncols} columns, expected {c}")));
        }
        for (i, row) in rows_v.iter().enumerate() {
            if row.len() != ncols {
                return Err(self.err(
                    &span,
                    format!("{field}[{i}]"),
                    format!("row has {} entries, expected {ncols}", row.len()),
                ));
            }
            self.finite_within(&span, &format!("{field}[{i}]"), row, limit)?;
        }
        Ok(DMatrix::from_fn(rows_v.len(), ncols, |i, j| rows_v[i][j]))
    }

    /// A box of `dim` intervals `[lo, hi]`, `lo ≤ hi` (`lo < hi` with `need_volume`).
    pub fn boxes(
        &self,
        b: &Spanned<Vec<Vec<f64>>>,
        field: &str,
        dim: usize,
        need_volume: bool,
    ) -> Result<AxisBox, ModelFileError> {
        let span = b.span();
        let ivs = b.get_ref();
        if ivs.len() != dim {
            return Err(self.err(
                &span,
                field,
                format!("has {} intervals, expected {dim}", ivs.len()),
            ));
        }
        let mut pairs = Vec::with_capacity(dim);
        for (i, iv) in ivs.iter().enumerate() {
            let f = format!("{field}[{i}]");
            if iv.len() != 2 {
                return Err(self.err(
                    &span,
                    f,
                    format!("an interval is [lo, hi], got {} numbers", iv.len()),
                ));
            }
            self.finite(&span, &f, iv)?;
            if iv[0] > iv[1] {
                return Err(self.err(
                    &span,
                    f,
                    format!("interval [{}, {}] is inverted", iv[0], iv[1]),
                ));
            }
            if need_volume && iv[0] == iv[1] {
                return Err(self.err(
                    &span,
                    f,
                    format!("interval [{}, {}] is empty", iv[0], iv[1]),
                ));
            }
            pairs.push((iv[0], iv[1]));
        }
        AxisBox::from_intervals("box", &pairs).map_err(|e| self.err(&span, field, e.to_string()))
    }

    /// An integer ≥ 1.
    pub fn positive_int(&self, v: &Spanned<i64>, field: &str) -> Result<usize, ModelFileError> {
        let x = *v.get_ref();
        if x < 1 {
            return Err(self.err(&v.span(), field, format!("must be ≥ 1, got {x}")));
        }
        Ok(x as usize)
    }
}

/// Identifiers of a propositional or scLTL text (letters, digits, `_`), without keywords.
pub fn identifiers(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut cur = String::new();
    for ch in text.chars().chain(std::iter::once(' ')) {
        if ch.is_alphanumeric() || ch == '_' {
            cur.push(ch);
        } else if !cur.is_empty() {
            let w = std::mem::take(&mut cur);
            if !matches!(w.as_str(), "true" | "false" | "U" | "X" | "F" | "G" | "R" | "W" | "M")
                && !w.chars().next().is_some_and(|c| c.is_ascii_digit())
            {
                out.push(w);
            }
        }
    }
    out
}

/// The 1-based line of the value at a dotted `path` of a TOML text (e.g.
/// `["model", "environment", "wheelbase"]`), or of its deepest parent that exists; `None`
/// when the text does not parse or not even the first key exists.
pub fn line_of_path(text: &str, path: &[&str]) -> Option<usize> {
    use toml::de::{DeTable, DeValue};
    let doc = DeTable::parse(text).ok()?;
    let mut table = doc.get_ref();
    let mut line = None;
    for key in path {
        let (_, value) = table.iter().find(|(k, _)| k.get_ref().as_ref() == *key)?;
        let at = value.span().start.min(text.len());
        line = Some(text[..at].bytes().filter(|b| *b == b'\n').count() + 1);
        match value.get_ref() {
            DeValue::Table(t) => table = t,
            _ => break,
        }
    }
    line
}

/// A text for a message: itself, or its first 60 characters and the length when longer (a
/// formula of the depth limit's size would fill the line).
pub fn abbreviate(text: &str) -> String {
    if text.chars().count() <= 80 {
        return text.to_string();
    }
    let head: String = text.chars().take(60).collect();
    format!("{head}… ({} characters)", text.chars().count())
}

/// The most transitions a hand-written DFA may list.
pub const MAX_DFA_TRANSITIONS: usize = 4096;

/// The longest guard of a hand-written DFA transition (bytes).
pub const MAX_GUARD_BYTES: usize = 4096;

/// The most guard text of a hand-written DFA in all (bytes): every guard is evaluated on
/// every letter, so this bounds the construction.
pub const MAX_GUARD_BYTES_TOTAL: usize = 64 * 1024;

/// The words of the formula syntax that cannot name a region.
pub const KEYWORDS: [&str; 9] = ["true", "false", "U", "X", "F", "G", "R", "W", "M"];

/// Checks a region name: an identifier of the formula syntax (ASCII letters, digits and
/// `_`, not starting with a digit) that is not one of its keywords.
pub fn region_name(name: &str) -> Result<(), String> {
    if KEYWORDS.contains(&name) {
        return Err(format!(
            "'{name}' is a keyword of the formula syntax ({}) and cannot name a region",
            KEYWORDS.join(", ")
        ));
    }
    if name.is_empty() || !name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_') {
        return Err(format!("'{name}': a region name is ASCII letters, digits and _"));
    }
    if name.starts_with(|c: char| c.is_ascii_digit()) {
        return Err(format!("'{name}': a region name cannot start with a digit"));
    }
    Ok(())
}

/// `model.kind` of a text, when it is TOML with such a string.
pub fn kind_of(text: &str) -> Option<String> {
    let v: toml::Table = toml::from_str(text).ok()?;
    v.get("model")?.get("kind")?.as_str().map(str::to_string)
}

/// Parses and validates a linear model file (`model.kind = "linear"`).
pub fn parse(text: &str, origin: &str) -> Result<ModelFile, ModelFileError> {
    let raw: RawModelFile = toml::from_str(text).map_err(|e| {
        let line = e
            .span()
            .map(|s| text[..s.start.min(text.len())].bytes().filter(|b| *b == b'\n').count() + 1);
        ModelFileError {
            file: origin.to_string(),
            line,
            field: "toml".into(),
            message: e.message().trim().to_string(),
        }
    })?;
    let cx = Ctx { text, origin };
    if *raw.format.get_ref() != FORMAT {
        return Err(cx.err(
            &raw.format.span(),
            "format",
            format!(
                "unsupported format {} (this build reads format {FORMAT})",
                raw.format.get_ref()
            ),
        ));
    }
    if raw.name.get_ref().trim().is_empty() {
        return Err(cx.err(&raw.name.span(), "name", "must not be empty"));
    }

    let parts = model_section(&cx, &raw.model)?;
    let n = parts.a.nrows();
    let n_in = parts.b.ncols();
    let (noise, noise_cov) = noise_section(&cx, &raw.model.get_ref().noise, n)?;
    let model = LinearModel {
        a: parts.a,
        b: parts.b,
        c: parts.c,
        offset: parts.offset,
        param_terms: parts.param_terms,
        params: parts.params,
        param_nominal: parts.param_nominal,
        state_space: parts.state_space,
        input_space: parts.input_space,
        noise,
        noise_cov,
    };
    let regions = regions_section(&cx, &raw.regions, model.c.nrows())?;
    let spec = spec_section(&cx, &raw.spec, &regions)?;
    let abstraction = abstraction_section(&cx, &raw.abstraction, n, n_in)?;
    let relation = relation_section(&cx, raw.relation.get_ref())?;
    let synthesis = synthesis_section(&cx, &raw.synthesis)?;
    let initial_states = initial_states_section(&cx, &raw.initial_states, &model.state_space)?;
    let simulation = simulation_section(&cx, &raw.simulation)?;
    let field_lines = field_lines(&cx, &raw);
    Ok(ModelFile {
        origin: origin.to_string(),
        field_lines,
        name: raw.name.get_ref().clone(),
        description: raw.description,
        model,
        regions,
        spec,
        abstraction,
        relation,
        synthesis,
        initial_states,
        simulation,
    })
}

/// The parts of `[model]` that [`model_section`] validates.
struct ModelParts {
    a: DMatrix<f64>,
    b: DMatrix<f64>,
    c: DMatrix<f64>,
    offset: DVector<f64>,
    state_space: AxisBox,
    input_space: AxisBox,
    param_terms: Vec<DMatrix<f64>>,
    params: Option<AxisBox>,
    param_nominal: Vec<f64>,
}

/// `[model]` without its noise: the kind, `A`, `B`, `C`, the offset, the spaces and the
/// parameters. Returns the matrices and boxes with the noise table for [`noise_section`].
fn model_section(
    cx: &Ctx<'_>,
    raw_model: &Spanned<RawModel>,
) -> Result<ModelParts, ModelFileError> {
    let m = raw_model.get_ref();
    if m.kind.get_ref() != "linear" {
        return Err(cx.err(
            &m.kind.span(),
            "model.kind",
            format!(
                "unknown model kind '{}' (this format supports 'linear' and the 'intersection' template)",
                m.kind.get_ref()
            ),
        ));
    }
    let a = cx.matrix(&m.a, "model.A", None, None)?;
    let n = a.nrows();
    if a.ncols() != n {
        return Err(cx.err(
            &m.a.span(),
            "model.A",
            format!("must be square, got {}×{}", n, a.ncols()),
        ));
    }
    let b = cx.matrix(&m.b, "model.B", Some(n), None)?;
    let n_in = b.ncols();
    let c = match &m.c {
        Some(c) => cx.matrix(c, "model.C", None, Some(n))?,
        None => DMatrix::identity(n, n),
    };
    let offset = match &m.offset {
        Some(o) => {
            if o.get_ref().len() != n {
                return Err(cx.err(
                    &o.span(),
                    "model.offset",
                    format!("has {} entries, expected {n}", o.get_ref().len()),
                ));
            }
            cx.finite(&o.span(), "model.offset", o.get_ref())?;
            DVector::from_column_slice(o.get_ref())
        }
        None => DVector::zeros(n),
    };
    let state_space = cx.boxes(&m.state_space, "model.state_space", n, true)?;
    if m.input_space.get_ref().is_empty() {
        return Err(cx.err(
            &m.input_space.span(),
            "model.input_space",
            "the input set is empty (no input axis)",
        ));
    }
    let input_space = cx.boxes(&m.input_space, "model.input_space", n_in, false)?;
    let (param_terms, params, param_nominal) = match &m.params {
        None => (Vec::new(), None, Vec::new()),
        Some(p) => {
            let p = p.get_ref();
            let k = p.terms.get_ref().len();
            let range = cx.boxes(&p.range, "model.params.box", k, false)?;
            if p.nominal.get_ref().len() != k {
                return Err(cx.err(
                    &p.nominal.span(),
                    "model.params.nominal",
                    format!("has {} entries, expected {k}", p.nominal.get_ref().len()),
                ));
            }
            cx.finite(&p.nominal.span(), "model.params.nominal", p.nominal.get_ref())?;
            if !range.contains(p.nominal.get_ref()) {
                return Err(cx.err(
                    &p.nominal.span(),
                    "model.params.nominal",
                    "lies outside model.params.box",
                ));
            }
            let mut terms = Vec::new();
            for (i, t) in p.terms.get_ref().iter().enumerate() {
                let sp = Spanned::new(p.terms.span(), t.clone());
                terms.push(cx.matrix(
                    &sp,
                    &format!("model.params.terms[{i}]"),
                    Some(n),
                    Some(n),
                )?);
            }
            (terms, Some(range), p.nominal.get_ref().clone())
        }
    };

    Ok(ModelParts { a, b, c, offset, state_space, input_space, param_terms, params, param_nominal })
}

/// `[model.noise]`: exactly one named form (`variances`, `std_devs` or `cov`) and an optional
/// truncation `support`.
fn noise_section(
    cx: &Ctx<'_>,
    raw_noise: &Spanned<RawNoise>,
    n: usize,
) -> Result<(Noise, Covariance), ModelFileError> {
    let noise_raw = raw_noise.get_ref();
    let nspan = raw_noise.span();
    let given =
        [noise_raw.variances.is_some(), noise_raw.std_devs.is_some(), noise_raw.cov.is_some()];
    if given.iter().filter(|g| **g).count() != 1 {
        return Err(cx.err(
            &nspan,
            "model.noise",
            "give exactly one of variances, std_devs or cov (the convention must be named)",
        ));
    }
    let cov = if let Some(v) = &noise_raw.variances {
        if v.get_ref().len() != n {
            return Err(cx.err(
                &v.span(),
                "model.noise.variances",
                format!("has {} entries, expected {n}", v.get_ref().len()),
            ));
        }
        cx.finite_within(&v.span(), "model.noise.variances", v.get_ref(), f64::MAX)?;
        let (lo, hi) = STD_DEV_RANGE;
        cx.positive_within(
            &v.span(),
            "model.noise.variances",
            v.get_ref(),
            (lo * lo, hi * hi),
            "noise",
        )?;
        Covariance::from_variances(v.get_ref())
            .map_err(|e| cx.err(&v.span(), "model.noise.variances", e.to_string()))?
    } else if let Some(s) = &noise_raw.std_devs {
        if s.get_ref().len() != n {
            return Err(cx.err(
                &s.span(),
                "model.noise.std_devs",
                format!("has {} entries, expected {n}", s.get_ref().len()),
            ));
        }
        cx.finite_within(&s.span(), "model.noise.std_devs", s.get_ref(), f64::MAX)?;
        cx.positive_within(&s.span(), "model.noise.std_devs", s.get_ref(), STD_DEV_RANGE, "noise")?;
        Covariance::from_std_devs(s.get_ref())
            .map_err(|e| cx.err(&s.span(), "model.noise.std_devs", e.to_string()))?
    } else {
        let cm = noise_raw.cov.as_ref().expect("one of three");
        let (lo, hi) = STD_DEV_RANGE;
        let mat = cx.matrix_within(cm, "model.noise.cov", Some(n), Some(n), hi * hi)?;
        let diag: Vec<f64> = (0..n).map(|i| mat[(i, i)]).collect();
        cx.positive_within(
            &cm.span(),
            "model.noise.cov (diagonal)",
            &diag,
            (lo * lo, hi * hi),
            "noise",
        )?;
        Covariance::from_matrix(mat)
            .map_err(|e| cx.err(&cm.span(), "model.noise.cov", e.to_string()))?
    };
    let support = match &noise_raw.support {
        Some(s) => Some(cx.boxes(s, "model.noise.support", n, true)?),
        None => None,
    };
    let noise =
        build_noise(cov.clone(), support).map_err(|e| cx.err(&nspan, "model.noise.support", e))?;
    Ok((noise, cov))
}

/// `[regions]`: boxes over the output `y`, in alphabetical order (the bit order of letters).
fn regions_section(
    cx: &Ctx<'_>,
    raw_regions: &Spanned<BTreeMap<String, Spanned<Vec<Vec<f64>>>>>,
    ny: usize,
) -> Result<Vec<(String, AxisBox)>, ModelFileError> {
    if raw_regions.get_ref().is_empty() {
        return Err(cx.err(
            &raw_regions.span(),
            "regions",
            "no regions: the specification needs propositions",
        ));
    }
    let mut regions = Vec::new();
    for (name, b) in raw_regions.get_ref() {
        if let Err(why) = region_name(name) {
            return Err(cx.err(&b.span(), format!("regions.{name}"), why));
        }
        regions.push((name.clone(), cx.boxes(b, &format!("regions.{name}"), ny, false)?));
    }
    if regions.len() > 10 {
        return Err(cx.err(
            &raw_regions.span(),
            "regions",
            format!(
                "{} regions; at most 10 (the ε-labels encode a cell's letters per proposition)",
                regions.len()
            ),
        ));
    }
    Ok(regions)
}

/// `[spec]`: exactly one of an scLTL `formula` over the regions or a hand-written `dfa`.
fn spec_section(
    cx: &Ctx<'_>,
    raw_spec: &Spanned<RawSpec>,
    regions: &[(String, AxisBox)],
) -> Result<SpecSource, ModelFileError> {
    let known = |id: &str| regions.iter().any(|(n, _)| n == id);
    let spec = raw_spec.get_ref();
    Ok(match (&spec.formula, &spec.dfa) {
        (Some(f), None) => {
            if f.get_ref().trim().is_empty() {
                return Err(cx.err(&f.span(), "spec.formula", "is empty"));
            }
            if let Some(bad) = identifiers(f.get_ref()).into_iter().find(|id| !known(id)) {
                return Err(cx.err(
                    &f.span(),
                    "spec.formula",
                    format!("unknown proposition '{bad}' (regions: {})", names(regions)),
                ));
            }
            if let Err(e) = synth::Formula::parse(f.get_ref()) {
                return Err(cx.err(
                    &f.span(),
                    "spec.formula",
                    format!(
                        "'{}' is not an scLTL formula: {} at column {}",
                        abbreviate(f.get_ref()),
                        e.message(),
                        e.column()
                    ),
                ));
            }
            SpecSource::Formula(f.get_ref().clone())
        }
        (None, Some(d)) => {
            let span = d.span();
            let d = d.get_ref();
            let n_states = cx.positive_int(&d.states, "spec.dfa.states")?;
            if n_states > 4096 {
                return Err(cx.err(
                    &d.states.span(),
                    "spec.dfa.states",
                    format!("{n_states} states; a hand-written DFA has at most 4096"),
                ));
            }
            let state = |v: i64, at: &Range<usize>, field: &str| -> Result<usize, ModelFileError> {
                if v < 0 || v as usize >= n_states {
                    return Err(cx.err(at, field, format!("state {v} is not in 0..{n_states}")));
                }
                Ok(v as usize)
            };
            let initial = state(*d.initial.get_ref(), &d.initial.span(), "spec.dfa.initial")?;
            let accepting = d
                .accepting
                .get_ref()
                .iter()
                .map(|s| state(*s, &d.accepting.span(), "spec.dfa.accepting"))
                .collect::<Result<Vec<_>, _>>()?;
            if accepting.is_empty() {
                return Err(cx.err(
                    &d.accepting.span(),
                    "spec.dfa.accepting",
                    "no accepting state",
                ));
            }
            if d.transitions.len() > MAX_DFA_TRANSITIONS {
                return Err(cx.err(
                    &span,
                    "spec.dfa.transitions",
                    format!(
                        "{} transitions; a hand-written DFA has at most {MAX_DFA_TRANSITIONS}",
                        d.transitions.len()
                    ),
                ));
            }
            let total: usize = d.transitions.iter().map(|t| t.get_ref().when.len()).sum();
            if total > MAX_GUARD_BYTES_TOTAL {
                return Err(cx.err(
                    &span,
                    "spec.dfa.transitions",
                    format!("{total} bytes of guards in all; at most {MAX_GUARD_BYTES_TOTAL}"),
                ));
            }
            let mut transitions = Vec::new();
            for (i, t) in d.transitions.iter().enumerate() {
                let f = format!("spec.dfa.transitions[{i}]");
                let tt = t.get_ref();
                if tt.when.len() > MAX_GUARD_BYTES {
                    return Err(cx.err(
                        &t.span(),
                        format!("{f}.when"),
                        format!("{} bytes; a guard has at most {MAX_GUARD_BYTES}", tt.when.len()),
                    ));
                }
                let from = state(tt.from, &t.span(), &format!("{f}.from"))?;
                let to = state(tt.to, &t.span(), &format!("{f}.to"))?;
                if let Some(bad) = identifiers(&tt.when).into_iter().find(|id| !known(id)) {
                    return Err(cx.err(
                        &t.span(),
                        format!("{f}.when"),
                        format!("unknown proposition '{bad}' (regions: {})", names(regions)),
                    ));
                }
                if let Err(why) = super::guard::parse_guard(&tt.when) {
                    return Err(cx.err(&t.span(), format!("{f}.when"), why));
                }
                transitions.push((from, tt.when.clone(), to));
            }
            SpecSource::Dfa(HandDfa { n_states, initial, accepting, transitions })
        }
        _ => {
            return Err(cx.err(&raw_spec.span(), "spec", "give exactly one of formula or dfa"));
        }
    })
}

/// `[abstraction]`: cells, inputs per axis, gridding, truncation, label rules and the
/// reproduction quirk.
fn abstraction_section(
    cx: &Ctx<'_>,
    raw_abstraction: &Spanned<RawAbstraction>,
    n: usize,
    n_in: usize,
) -> Result<AbstractionSpec, ModelFileError> {
    let ab = raw_abstraction.get_ref();
    if ab.cells.get_ref().len() != n {
        return Err(cx.err(
            &ab.cells.span(),
            "abstraction.cells",
            format!("has {} entries, expected one per state axis ({n})", ab.cells.get_ref().len()),
        ));
    }
    let mut cells = Vec::new();
    let mut total: u128 = 1;
    for (i, c) in ab.cells.get_ref().iter().enumerate() {
        if *c < 1 {
            return Err(cx.err(
                &ab.cells.span(),
                format!("abstraction.cells[{i}]"),
                format!("must be ≥ 1, got {c}"),
            ));
        }
        total = total.saturating_mul(*c as u128);
        cells.push(*c as usize);
    }
    if total > u32::MAX as u128 {
        return Err(cx.err(
            &ab.cells.span(),
            "abstraction.cells",
            format!("{total} cells in all; a grid addresses at most 4294967295 cells"),
        ));
    }
    if ab.inputs_per_axis.get_ref().len() != n_in {
        return Err(cx.err(
            &ab.inputs_per_axis.span(),
            "abstraction.inputs_per_axis",
            format!(
                "has {} entries, expected one per input axis ({n_in})",
                ab.inputs_per_axis.get_ref().len()
            ),
        ));
    }
    let mut inputs_per_axis = Vec::new();
    for (i, c) in ab.inputs_per_axis.get_ref().iter().enumerate() {
        if *c < 1 {
            return Err(cx.err(
                &ab.inputs_per_axis.span(),
                format!("abstraction.inputs_per_axis[{i}]"),
                format!("the input set is empty: must be ≥ 1, got {c}"),
            ));
        }
        inputs_per_axis.push(*c as usize);
    }
    let n_inputs_total: usize = inputs_per_axis.iter().product();
    if n_inputs_total > 65_536 {
        return Err(cx.err(
            &ab.inputs_per_axis.span(),
            "abstraction.inputs_per_axis",
            format!("{n_inputs_total} inputs in all; at most 65536"),
        ));
    }
    let gridding = gridding_word(cx, ab.gridding.as_ref())?;
    let truncation = match &ab.truncation {
        None => 1e-12,
        Some(t) => {
            let v = *t.get_ref();
            if !(v > 0.0 && v < 1.0) {
                return Err(cx.err(
                    &t.span(),
                    "abstraction.truncation",
                    format!("must lie in (0, 1), got {v}"),
                ));
            }
            v
        }
    };
    let labels = label_faces_word(cx, ab.labels.as_ref())?;
    let label_norm = match &ab.label_norm {
        None => LabelNorm::Inf,
        Some(w) => parse_label_norm(w.get_ref())
            .map_err(|why| cx.err(&w.span(), "abstraction.label_norm", why))?,
    };
    let quirk_grid_std_devs = match &ab.quirk_grid_std_devs {
        None => None,
        Some(s) => {
            if s.get_ref().len() != n {
                return Err(cx.err(
                    &s.span(),
                    "abstraction.quirk_grid_std_devs",
                    format!("expected {n} entries"),
                ));
            }
            cx.finite_within(&s.span(), "abstraction.quirk_grid_std_devs", s.get_ref(), f64::MAX)?;
            cx.positive_within(
                &s.span(),
                "abstraction.quirk_grid_std_devs",
                s.get_ref(),
                STD_DEV_RANGE,
                "noise",
            )?;
            Covariance::from_std_devs(s.get_ref())
                .map_err(|e| cx.err(&s.span(), "abstraction.quirk_grid_std_devs", e.to_string()))?;
            Some(s.get_ref().clone())
        }
    };
    Ok(AbstractionSpec {
        cells,
        inputs_per_axis,
        gridding,
        truncation,
        labels,
        label_norm,
        quirk_grid_std_devs,
    })
}

/// `[[initial_states]]`: named points of the state space.
fn initial_states_section(
    cx: &Ctx<'_>,
    raw_initial: &Spanned<Vec<Spanned<RawInitial>>>,
    state_space: &AxisBox,
) -> Result<Vec<(String, Vec<f64>)>, ModelFileError> {
    let n = state_space.dim();
    if raw_initial.get_ref().is_empty() {
        return Err(cx.err(&raw_initial.span(), "initial_states", "no initial state"));
    }
    let mut initial_states = Vec::new();
    for (i, s) in raw_initial.get_ref().iter().enumerate() {
        let st = &s.get_ref().state;
        let f = format!("initial_states[{i}].state");
        if st.get_ref().len() != n {
            return Err(cx.err(
                &st.span(),
                f,
                format!("has {} entries, expected {n}", st.get_ref().len()),
            ));
        }
        cx.finite(&st.span(), &f, st.get_ref())?;
        if let Some(axis) = state_space.first_violation(st.get_ref()) {
            return Err(cx.err(
                &st.span(),
                f,
                format!(
                    "coordinate {axis} = {} lies outside model.state_space",
                    st.get_ref()[axis]
                ),
            ));
        }
        initial_states.push((s.get_ref().name.clone(), st.get_ref().clone()));
    }

    Ok(initial_states)
}

/// The line of each main field (for checks after validation, which still name the line).
fn field_lines(cx: &Ctx<'_>, raw: &RawModelFile) -> BTreeMap<String, usize> {
    let m = raw.model.get_ref();
    let noise_raw = m.noise.get_ref();
    let ab = raw.abstraction.get_ref();
    let rel = raw.relation.get_ref();
    let mut field_lines = BTreeMap::new();
    let mut put = |field: &str, span: Range<usize>| {
        field_lines.insert(field.to_string(), cx.line(&span));
    };
    put("model", raw.model.span());
    put("model.A", m.a.span());
    put("model.B", m.b.span());
    if let Some(c) = &m.c {
        put("model.C", c.span());
    }
    put("model.state_space", m.state_space.span());
    put("model.input_space", m.input_space.span());
    put("model.noise", m.noise.span());
    if let Some(v) = &noise_raw.cov {
        put("model.noise.cov", v.span());
    }
    if let Some(v) = &noise_raw.support {
        put("model.noise.support", v.span());
    }
    if let Some(v) = &m.params {
        put("model.params", v.span());
    }
    put("regions", raw.regions.span());
    for (name, b) in raw.regions.get_ref() {
        put(&format!("regions.{name}"), b.span());
    }
    put("spec", raw.spec.span());
    if let Some(f) = &raw.spec.get_ref().formula {
        put("spec.formula", f.span());
    }
    if let Some(d) = &raw.spec.get_ref().dfa {
        put("spec.dfa", d.span());
    }
    put("abstraction", raw.abstraction.span());
    put("abstraction.cells", ab.cells.span());
    put("abstraction.inputs_per_axis", ab.inputs_per_axis.span());
    if let Some(q) = &ab.quirk_grid_std_devs {
        put("abstraction.quirk_grid_std_devs", q.span());
    }
    put("relation", raw.relation.span());
    put("relation.epsilon", rel.epsilon.span());
    put("relation.delta", rel.delta.span());
    put("initial_states", raw.initial_states.span());
    if let Some(v) = &raw.simulation.runs {
        put("simulation.runs", v.span());
    }
    if let Some(v) = &raw.simulation.horizon {
        put("simulation.horizon", v.span());
    }

    field_lines
}

/// `abstraction.gridding`: `exact` (default) or `compatible`.
pub fn gridding_word(
    cx: &Ctx<'_>,
    word: Option<&Spanned<String>>,
) -> Result<Gridding, ModelFileError> {
    match word {
        None => Ok(Gridding::Exact),
        Some(w) => Gridding::parse(w.get_ref())
            .map_err(|why| cx.err(&w.span(), "abstraction.gridding", why)),
    }
}

/// `abstraction.labels`: `all-faces` (default) or `interior`.
pub fn label_faces_word(
    cx: &Ctx<'_>,
    word: Option<&Spanned<String>>,
) -> Result<LabelFaces, ModelFileError> {
    match word.map(|s| (s.get_ref().as_str(), s.span())) {
        None | Some(("all-faces", _)) => Ok(LabelFaces::All),
        Some(("interior", _)) => Ok(LabelFaces::Interior),
        Some((other, span)) => Err(cx.err(
            &span,
            "abstraction.labels",
            format!("unknown label rule '{other}' (all-faces or interior)"),
        )),
    }
}

/// `[relation]`: ε ≥ 0 and the δ source.
pub fn relation_section(cx: &Ctx<'_>, rel: &RawRelation) -> Result<RelationSpec, ModelFileError> {
    let epsilon = *rel.epsilon.get_ref();
    if !(epsilon >= 0.0) || !epsilon.is_finite() {
        return Err(cx.err(
            &rel.epsilon.span(),
            "relation.epsilon",
            format!("must be finite and ≥ 0, got {epsilon}"),
        ));
    }
    if epsilon > MAX_MAGNITUDE {
        return Err(cx.err(
            &rel.epsilon.span(),
            "relation.epsilon",
            format!("{epsilon:e} is beyond {MAX_MAGNITUDE:e}"),
        ));
    }
    let delta = match rel.delta.get_ref() {
        toml::Value::String(s) if s == "computed" => DeltaSource::Computed,
        toml::Value::String(s) if s == "none" => DeltaSource::None,
        toml::Value::Float(v) if (0.0..=1.0).contains(v) => DeltaSource::Const(*v),
        toml::Value::Integer(v) if (0..=1).contains(v) => DeltaSource::Const(*v as f64),
        other => {
            return Err(cx.err(
                &rel.delta.span(),
                "relation.delta",
                format!("expected \"computed\", \"none\" or a number in [0, 1], got {other}"),
            ));
        }
    };
    Ok(RelationSpec { epsilon, delta })
}

/// `[synthesis]`: sweep cap, threshold, fixed sweeps, initial-cell rule.
pub fn synthesis_section(cx: &Ctx<'_>, sy: &RawSynthesis) -> Result<SynthesisSpec, ModelFileError> {
    let cap = |v: &Spanned<i64>, field: &str| -> Result<usize, ModelFileError> {
        let n = cx.positive_int(v, field)?;
        if n > MAX_SWEEPS {
            return Err(cx.err(
                &v.span(),
                field,
                format!("{n} sweeps exceed the cap of {}", MAX_SWEEPS),
            ));
        }
        Ok(n)
    };
    let max_sweeps = match &sy.max_sweeps {
        Some(v) => cap(v, "synthesis.max_sweeps")?,
        None => 10_000,
    };
    let threshold = match &sy.threshold {
        Some(t) => {
            let v = *t.get_ref();
            if !(v > 0.0 && v < 1.0) {
                return Err(cx.err(
                    &t.span(),
                    "synthesis.threshold",
                    format!("must lie in (0, 1), got {v}"),
                ));
            }
            v
        }
        None => 1e-6,
    };
    let fixed_sweeps = match &sy.fixed_sweeps {
        Some(v) => Some(cap(v, "synthesis.fixed_sweeps")?),
        None => None,
    };
    let initial_cell = match sy.initial_cell.as_ref().map(|s| (s.get_ref().as_str(), s.span())) {
        None | Some(("best-in-eps", _)) => CellChoice::BestInEps,
        Some(("containing", _)) => CellChoice::Containing,
        Some((other, span)) => {
            return Err(cx.err(
                &span,
                "synthesis.initial_cell",
                format!("unknown initial-cell rule '{other}' (containing or best-in-eps)"),
            ));
        }
    };
    Ok(SynthesisSpec { max_sweeps, threshold, fixed_sweeps, initial_cell })
}

/// `[simulation]`: runs, horizon, seed.
pub fn simulation_section(
    cx: &Ctx<'_>,
    si: &RawSimulation,
) -> Result<SimulationSpec, ModelFileError> {
    let runs = match &si.runs {
        Some(v) => cx.positive_int(v, "simulation.runs")? as u64,
        None => 1000,
    };
    let horizon = match &si.horizon {
        Some(v) => {
            let h = cx.positive_int(v, "simulation.horizon")?;
            if h > MAX_HORIZON {
                return Err(cx.err(
                    &v.span(),
                    "simulation.horizon",
                    format!("{h} steps exceed the cap of {}", MAX_HORIZON),
                ));
            }
            h
        }
        None => 200,
    };
    let seed = match &si.seed {
        Some(v) if *v.get_ref() >= 0 => *v.get_ref() as u64,
        Some(v) => {
            return Err(cx.err(
                &v.span(),
                "simulation.seed",
                format!("must be ≥ 0, got {}", v.get_ref()),
            ));
        }
        None => 0,
    };
    Ok(SimulationSpec { runs, horizon, seed })
}

fn names(regions: &[(String, AxisBox)]) -> String {
    regions.iter().map(|r| r.0.as_str()).collect::<Vec<_>>().join(", ")
}
