//! The words of the settings, each with one parser and one name: model files, the command
//! line, saved headers and reports spell them alike.
//!
//! | setting | words |
//! | --- | --- |
//! | gridding ([`Gridding`]) | `exact`, `compatible` |
//! | label faces ([`abstraction::LabelFaces`]) | `all-faces`, `interior` ([`crate::soundness::faces_name`]) |
//! | label norm ([`abstraction::LabelNorm`]) | `inf`, `two` |
//! | δ ([`DeltaSource`]) | `computed`, `none`, `const:X` |
//! | initial cell ([`synth::CellChoice`]) | `containing`, `best-in-eps` |

use abstraction::LabelNorm;
use synth::CellChoice;

/// How the transition probabilities of a grid abstraction are computed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Gridding {
    /// Gaussian cell integrals around the exact mean (grid error ±h/2).
    Exact,
    /// The reference toolbox's snapped-mean tensor gridding (grid error ±h).
    Compatible,
}

impl Gridding {
    /// `exact` or `compatible`.
    pub fn name(self) -> &'static str {
        match self {
            Gridding::Exact => "exact",
            Gridding::Compatible => "compatible",
        }
    }

    /// Parses `exact` or `compatible`.
    pub fn parse(text: &str) -> Result<Self, String> {
        match text {
            "exact" => Ok(Gridding::Exact),
            "compatible" => Ok(Gridding::Compatible),
            other => Err(format!("unknown gridding '{other}' (expected exact or compatible)")),
        }
    }

    /// The kernel of the abstraction crate; `tolerance` is the compatible kernels' truncation.
    pub fn kernel(self, tolerance: f64) -> abstraction::GriddingMode {
        match self {
            Gridding::Exact => abstraction::GriddingMode::Exact,
            Gridding::Compatible => abstraction::GriddingMode::Compatible { tolerance },
        }
    }

    /// The gridding of a kernel.
    pub fn of_kernel(mode: abstraction::GriddingMode) -> Self {
        match mode {
            abstraction::GriddingMode::Exact => Gridding::Exact,
            abstraction::GriddingMode::Compatible { .. } => Gridding::Compatible,
        }
    }

    /// The error of the abstraction's means: `error ±h/2` or `error ±h`.
    pub fn error(self) -> &'static str {
        match self {
            Gridding::Exact => "error ±h/2",
            Gridding::Compatible => "error ±h",
        }
    }
}

impl std::fmt::Display for Gridding {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// `inf` or `two`.
pub fn label_norm_name(norm: LabelNorm) -> &'static str {
    match norm {
        LabelNorm::Inf => "inf",
        LabelNorm::Euclidean => "two",
    }
}

/// Parses `inf` or `two`.
pub fn parse_label_norm(text: &str) -> Result<LabelNorm, String> {
    match text {
        "inf" => Ok(LabelNorm::Inf),
        "two" => Ok(LabelNorm::Euclidean),
        other => Err(format!("unknown norm '{other}' (inf or two)")),
    }
}

/// Where δ comes from.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum DeltaSource {
    /// Computed from the relations (a model file: the gridding relation's δ; the intersection:
    /// δ₁ + δ₂ + δ₃).
    Computed,
    /// δ = 0 (plain reachability; no guarantee transfers to the concrete model).
    None,
    /// A given constant.
    Const(f64),
}

impl DeltaSource {
    /// `computed`, `none` or `const:X`.
    pub fn name(self) -> String {
        match self {
            DeltaSource::Computed => "computed".into(),
            DeltaSource::None => "none".into(),
            DeltaSource::Const(x) => format!("const:{x}"),
        }
    }

    /// Parses `none`, `computed` or `const:X` with X in [0, 1].
    pub fn parse(text: &str) -> Result<Self, String> {
        match text {
            "none" => Ok(DeltaSource::None),
            "computed" => Ok(DeltaSource::Computed),
            other => match other.strip_prefix("const:") {
                Some(v) => match v.parse::<f64>() {
                    Ok(x) if (0.0..=1.0).contains(&x) => Ok(DeltaSource::Const(x)),
                    _ => Err(format!("'{v}' is not a number in [0, 1]")),
                },
                None => Err(format!(
                    "unknown δ '{other}' (expected none, computed or const:X with X in [0, 1])"
                )),
            },
        }
    }
}

/// Parses an initial-cell rule: `containing` or `best-in-eps` (also `best`).
pub fn parse_cell_choice(text: &str) -> Result<CellChoice, String> {
    match text {
        "containing" => Ok(CellChoice::Containing),
        "best-in-eps" | "best" => Ok(CellChoice::BestInEps),
        other => Err(format!("unknown convention '{other}' (expected containing or best-in-eps)")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_word_round_trips() {
        for g in [Gridding::Exact, Gridding::Compatible] {
            assert_eq!(Gridding::parse(g.name()), Ok(g));
            assert_eq!(Gridding::of_kernel(g.kernel(1e-6)), g);
        }
        assert!(Gridding::parse("tensor").unwrap_err().contains("unknown gridding 'tensor'"));
        for n in [LabelNorm::Inf, LabelNorm::Euclidean] {
            assert_eq!(parse_label_norm(label_norm_name(n)), Ok(n));
        }
        for d in [DeltaSource::Computed, DeltaSource::None, DeltaSource::Const(0.15)] {
            assert_eq!(DeltaSource::parse(&d.name()), Ok(d));
        }
        assert!(DeltaSource::parse("const:1.5").unwrap_err().contains("1.5"));
        assert!(DeltaSource::parse("big").unwrap_err().contains("'big'"));
        for c in [CellChoice::Containing, CellChoice::BestInEps] {
            assert_eq!(parse_cell_choice(c.as_str()), Ok(c));
        }
    }
}
