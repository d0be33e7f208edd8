//! Situation files (Theorem 3, situational awareness): the situations an agent may be in,
//! each with its contract file and the probability `P_i` the situational-awareness block
//! assigns to it. With `p_i` the guaranteed bound of situation `i` (Theorem 1 through its
//! contract file), `p* = Σ_i P_i p_i` bounds the probability of satisfying the
//! situation's specification for an agent that is in situation `i` with probability `P_i`
//! and runs that situation's controller (`agc::situational_awareness`).
//!
//! ```toml
//! format = 2
//! kind = "situations"
//! name = "driving"
//!
//! [[situations]]
//! name = "car-following"
//! model = "car-following.toml"     # relative to this file
//! probability = 0.7
//! initial_state = "x0"             # optional: the initial state whose bound is p_i (default: the first)
//! ```

use std::path::{Path, PathBuf};

use serde::Deserialize;
use toml::Spanned;

use crate::modelfile::ModelFileError;
use crate::modelfile::schema::Ctx;

/// The most situations a file may list.
pub const MAX_SITUATIONS: usize = 64;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSituations {
    format: Spanned<i64>,
    kind: Spanned<String>,
    name: Spanned<String>,
    #[serde(default)]
    description: String,
    situations: Spanned<Vec<Spanned<RawSituation>>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSituation {
    name: Spanned<String>,
    model: Spanned<String>,
    probability: Spanned<f64>,
    initial_state: Option<Spanned<String>>,
}

/// One situation.
#[derive(Clone, Debug, PartialEq)]
pub struct SituationEntry {
    /// Its name.
    pub name: String,
    /// Its contract file (resolved against the situation file's folder).
    pub model: PathBuf,
    /// `P_i`.
    pub probability: f64,
    /// The initial state whose bound is `p_i` (`None`: the first).
    pub initial_state: Option<String>,
    /// The line of the entry (for messages).
    pub line: usize,
}

/// A validated situation file.
#[derive(Clone, Debug, PartialEq)]
pub struct SituationFile {
    /// Where it came from.
    pub origin: String,
    /// `name`.
    pub name: String,
    /// `description`.
    pub description: String,
    /// The situations.
    pub situations: Vec<SituationEntry>,
}

/// Whether a text is a situation file (top-level `kind = "situations"`).
pub fn is_situations(text: &str) -> bool {
    let Ok(v) = toml::from_str::<toml::Table>(text) else { return false };
    v.get("kind").and_then(|k| k.as_str()) == Some("situations")
}

impl SituationFile {
    /// Parses and validates a situation file; `dir` is the folder model paths are relative to.
    ///
    /// # Errors
    /// A [`ModelFileError`] naming the file, the line and the field.
    pub fn parse(text: &str, origin: &str, dir: &Path) -> Result<Self, ModelFileError> {
        let raw: RawSituations = toml::from_str(text).map_err(|e| {
            let line = e.span().map(|s| {
                text[..s.start.min(text.len())].bytes().filter(|b| *b == b'\n').count() + 1
            });
            ModelFileError::new(origin, line, "toml", e.message().trim())
        })?;
        let cx = Ctx { text, origin };
        if *raw.format.get_ref() != super::FORMAT {
            return Err(cx.err(
                &raw.format.span(),
                "format",
                format!(
                    "unsupported format {} (this build reads format {})",
                    raw.format.get_ref(),
                    super::FORMAT
                ),
            ));
        }
        if raw.kind.get_ref() != "situations" {
            return Err(cx.err(
                &raw.kind.span(),
                "kind",
                format!("'{}': expected \"situations\"", raw.kind.get_ref()),
            ));
        }
        let list = raw.situations.get_ref();
        if list.is_empty() {
            return Err(cx.err(&raw.situations.span(), "situations", "no situation"));
        }
        if list.len() > MAX_SITUATIONS {
            return Err(cx.err(
                &raw.situations.span(),
                "situations",
                format!("{} situations; at most {MAX_SITUATIONS}", list.len()),
            ));
        }
        let mut out = Vec::with_capacity(list.len());
        let mut total = 0.0;
        for (i, s) in list.iter().enumerate() {
            let line = cx.line(&s.span());
            let s = s.get_ref();
            let p = *s.probability.get_ref();
            if !(0.0..=1.0).contains(&p) {
                return Err(cx.err(
                    &s.probability.span(),
                    format!("situations[{i}].probability"),
                    format!("{p} is not a probability in [0, 1]"),
                ));
            }
            total += p;
            let name = s.name.get_ref();
            if out.iter().any(|e: &SituationEntry| &e.name == name) {
                return Err(cx.err(
                    &s.name.span(),
                    format!("situations[{i}].name"),
                    format!("'{name}' is listed twice"),
                ));
            }
            let model = s.model.get_ref();
            if model.is_empty() {
                return Err(cx.err(&s.model.span(), format!("situations[{i}].model"), "is empty"));
            }
            out.push(SituationEntry {
                name: name.clone(),
                model: dir.join(model),
                probability: p,
                initial_state: s.initial_state.as_ref().map(|x| x.get_ref().clone()),
                line,
            });
        }
        // Σ P_i ≤ 1 (with the rounding of the sum allowed for; agc checks it exactly).
        if total > 1.0 + 1e-12 {
            return Err(cx.err(
                &raw.situations.span(),
                "situations[].probability",
                format!("the probabilities sum to {total}, above 1"),
            ));
        }
        Ok(Self {
            origin: origin.to_string(),
            name: raw.name.get_ref().clone(),
            description: raw.description,
            situations: out,
        })
    }
}
