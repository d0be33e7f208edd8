//! The conventions that decide whether a computed bound is a guarantee (docs/soundness.md).
//!
//! A bound is reported with `guarantee: true` only when every step of the chain from the
//! finite abstraction to the concrete system is covered by the written argument:
//!
//! - δ is computed (the relations' δ, not `none` or a constant);
//! - ε-labels move **every** face of every region, the domain's included, by the relation's
//!   reach ([`LabelFaces::All`]); [`LabelFaces::Interior`] (faces on the domain boundary
//!   stay) is a comparison convention: the concrete state related to a boundary cell may lie
//!   outside the domain;
//! - the refined controller follows the gridding relation's coupling after the first step
//!   ([`RefinementKind::Coupled`]); choosing the best related cell again at every step
//!   ([`RefinementKind::PerStep`]) has no proof with a stationary value and policy;
//! - for model files: no reproduction quirk and no uncertain parameters.
//!
//! Sound but looser choices keep the guarantee: the ε box instead of the relation's reach
//! ([`ReachSource::Epsilon`]), the worst letter under ε at the initial cell instead of the
//! concrete first letter ([`FirstLetter::WorstOverEps`]), the containing cell instead of the
//! best related one (if it is related).
//!
//! Every convention that voids the guarantee is named in [`Conventions::voids`]; reports,
//! JSON (`guarantee`, `not_a_guarantee`) and the text output print them as
//! "NOT A GUARANTEE: …".

use abstraction::labels::LabelFaces;
use serde_json::{Value, json};

use crate::error::InputError;

/// Where the per-axis reach of the ε-labels comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ReachSource {
    /// `ε √((D⁻¹)_ii)` of the relation's ellipsoid, when δ is computed (the default;
    /// falls back to ε when no D is known).
    Relation,
    /// ε on every axis (the ∞-norm box of the reference toolbox; sound, looser).
    Epsilon,
}

/// How the first DFA step reads the initial state.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FirstLetter {
    /// The letter of the concrete initial output (known exactly; the default).
    Concrete,
    /// The worst letter possible at the initial cell under ε (sound, looser; the old
    /// reading).
    WorstOverEps,
}

/// How the refined controller moves its abstract state after the first step.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RefinementKind {
    /// The gridding relation's coupling (proved; the default).
    Coupled,
    /// The best related cell again at every step (the reference toolbox's rule; NOT a
    /// guarantee).
    PerStep,
}

impl RefinementKind {
    /// `coupled` or `per-step`.
    pub fn as_str(self) -> &'static str {
        match self {
            RefinementKind::Coupled => "coupled",
            RefinementKind::PerStep => "per-step",
        }
    }
}

impl ReachSource {
    /// `relation` or `epsilon`.
    pub fn as_str(self) -> &'static str {
        match self {
            ReachSource::Relation => "relation",
            ReachSource::Epsilon => "epsilon",
        }
    }
}

impl FirstLetter {
    /// `concrete` or `worst`.
    pub fn as_str(self) -> &'static str {
        match self {
            FirstLetter::Concrete => "concrete",
            FirstLetter::WorstOverEps => "worst",
        }
    }
}

/// The name of a label-face rule (`all-faces`, `interior`).
pub fn faces_name(faces: LabelFaces) -> &'static str {
    match faces {
        LabelFaces::All => "all-faces",
        LabelFaces::Interior => "interior",
    }
}

/// Parses `--labels`.
pub fn parse_faces(text: &str) -> Result<LabelFaces, InputError> {
    match text {
        "all-faces" => Ok(LabelFaces::All),
        "interior" => Ok(LabelFaces::Interior),
        other => Err(InputError::setting(
            "--labels",
            format!("unknown faces '{other}' (expected all-faces or interior)"),
        )),
    }
}

/// Parses `--refinement`.
pub fn parse_refinement(text: &str) -> Result<RefinementKind, InputError> {
    match text {
        "coupled" => Ok(RefinementKind::Coupled),
        "per-step" | "best-per-step" => Ok(RefinementKind::PerStep),
        other => Err(InputError::setting(
            "--refinement",
            format!("unknown rule '{other}' (expected coupled or per-step)"),
        )),
    }
}

/// Parses `--label-reach`.
pub fn parse_reach(text: &str) -> Result<ReachSource, InputError> {
    match text {
        "relation" => Ok(ReachSource::Relation),
        "epsilon" => Ok(ReachSource::Epsilon),
        other => Err(InputError::setting(
            "--label-reach",
            format!("unknown source '{other}' (expected relation or epsilon)"),
        )),
    }
}

/// Parses `--first-letter`.
pub fn parse_first_letter(text: &str) -> Result<FirstLetter, InputError> {
    match text {
        "concrete" => Ok(FirstLetter::Concrete),
        "worst" => Ok(FirstLetter::WorstOverEps),
        other => Err(InputError::setting(
            "--first-letter",
            format!("unknown reading '{other}' (expected concrete or worst)"),
        )),
    }
}

/// The conventions of one run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Conventions {
    /// Which label faces move.
    pub faces: LabelFaces,
    /// Where the labels' reach comes from.
    pub reach: ReachSource,
    /// How the first letter is read.
    pub first_letter: FirstLetter,
    /// How the controller follows the abstraction.
    pub refinement: RefinementKind,
}

impl Conventions {
    /// The sound defaults.
    pub const SOUND: Conventions = Conventions {
        faces: LabelFaces::All,
        reach: ReachSource::Relation,
        first_letter: FirstLetter::Concrete,
        refinement: RefinementKind::Coupled,
    };

    /// The conventions of the paper's toolbox and of this project before the soundness
    /// review: interior faces, the ε box, the worst first letter, the best cell at every step.
    pub const PAPER_LIKE: Conventions = Conventions {
        faces: LabelFaces::Interior,
        reach: ReachSource::Epsilon,
        first_letter: FirstLetter::WorstOverEps,
        refinement: RefinementKind::PerStep,
    };

    /// The reasons these conventions void the guarantee (empty: they keep it).
    pub fn voids(&self) -> Vec<String> {
        let mut v = Vec::new();
        if self.faces == LabelFaces::Interior {
            v.push(
                "labels with interior faces: region faces on the domain boundary are not shrunk, \
                 although the related concrete state may lie outside the domain"
                    .to_string(),
            );
        }
        if self.refinement == RefinementKind::PerStep {
            v.push(
                "per-step refinement: the controller re-selects its cell at every step instead \
                 of following the relation's coupling (no proof with a stationary value and policy)"
                    .to_string(),
            );
        }
        v
    }

    /// The conventions as JSON (`labels`, `label_reach`, `first_letter`, `refinement`).
    pub fn json(&self) -> Value {
        json!({
            "labels": faces_name(self.faces),
            "label_reach": self.reach.as_str(),
            "first_letter": self.first_letter.as_str(),
            "refinement": self.refinement.as_str(),
        })
    }
}

/// One line per reason: `NOT A GUARANTEE: …`.
pub fn not_a_guarantee_lines(reasons: &[String]) -> Vec<String> {
    reasons.iter().map(|r| format!("NOT A GUARANTEE: {r}")).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sound_defaults_keep_the_guarantee_and_the_paper_like_ones_do_not() {
        assert!(Conventions::SOUND.voids().is_empty());
        let v = Conventions::PAPER_LIKE.voids();
        assert_eq!(v.len(), 2);
        assert!(not_a_guarantee_lines(&v).iter().all(|l| l.starts_with("NOT A GUARANTEE: ")));
        // Sound but looser choices keep it.
        let loose = Conventions {
            reach: ReachSource::Epsilon,
            first_letter: FirstLetter::WorstOverEps,
            ..Conventions::SOUND
        };
        assert!(loose.voids().is_empty());
    }

    #[test]
    fn flag_parsers_name_the_flag() {
        assert_eq!(parse_faces("all-faces").unwrap(), LabelFaces::All);
        assert!(parse_faces("x").unwrap_err().to_string().contains("--labels"));
        assert_eq!(parse_refinement("per-step").unwrap(), RefinementKind::PerStep);
        assert!(parse_refinement("x").unwrap_err().to_string().contains("--refinement"));
        assert_eq!(parse_reach("epsilon").unwrap(), ReachSource::Epsilon);
        assert!(parse_reach("x").unwrap_err().to_string().contains("--label-reach"));
        assert_eq!(parse_first_letter("worst").unwrap(), FirstLetter::WorstOverEps);
        assert!(parse_first_letter("x").unwrap_err().to_string().contains("--first-letter"));
    }
}
