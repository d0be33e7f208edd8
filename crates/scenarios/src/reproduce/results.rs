//! The numbers of a reproduction run and their JSON form (the report's tables are the
//! `report` crate's).
//!
//! `results.json` keys (public): top level `grid` (with `cells`), `paper`, and
//! `readings.variance` / `readings.std_dev`, each with `delta1_max, delta2_max, eps, delta3,
//! delta_max, p_robust[2], first_input[2], p_empirical[2], discarded[2]` and `p_bounded[2]`
//! (the bounded Monte-Carlo statistic that the guarantee bounds), `guarantee` and
//! `not_a_guarantee`; these are the numbers of the sound conventions. `paper_like` holds the
//! same numbers under the paper-like conventions (interior faces, the ε box, the worst first
//! letter, the best cell at every step), which are NOT a guarantee. Further keys are
//! additions.

use serde::{Deserialize, Serialize};

use crate::intersection::params::PaperNumbers;

/// The grid of the run.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct GridInfo {
    /// Number of cells.
    pub cells: u64,
    /// Cells per axis of (v_A, s_A, v_S, s_S).
    pub per_axis: Vec<usize>,
    /// Gridded inputs.
    pub n_inputs: usize,
    /// Gridding mode (`exact` or `compatible`).
    pub gridding: String,
    /// Label faces (`interior` or `all-faces`).
    pub labels: String,
    /// Initial-cell convention of `p_robust` (`best-in-eps` or `containing`).
    pub initial: String,
}

/// The Monte-Carlo record of one initial state.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct McRecord {
    /// Episodes.
    pub runs: u64,
    /// Successes.
    pub success: u64,
    /// Failures (including horizon).
    pub failure: u64,
    /// Discarded episodes.
    pub discarded: u64,
    /// Discards that left laterally.
    pub discarded_lateral: u64,
    /// Discards that left longitudinally.
    pub discarded_longitudinal: u64,
    /// `success / (success + failure)` (the paper's statistic).
    pub p_empirical: Option<f64>,
    /// 95 % Wilson interval.
    pub ci95: Option<(f64, f64)>,
    /// Of the discarded runs, those whose exit step left ψ undecided (they count for
    /// `p_bounded`); the others were decided at that step and count with their verdict.
    #[serde(default)]
    pub discarded_undecided: u64,
    /// Of the discarded runs, those whose exit step satisfied ψ (they count for `p_bounded`).
    #[serde(default)]
    pub discarded_satisfied: u64,
    /// `(success + discarded while undecided + discarded at a satisfied step) / runs`.
    #[serde(default)]
    pub p_bounded: f64,
    /// 95 % Wilson interval of `p_bounded`.
    #[serde(default)]
    pub ci95_bounded: (f64, f64),
    /// The Monte-Carlo margin used in the bound check: the upper half-width of the Wilson
    /// interval of `p_bounded` (the bound is violated only when the interval's top lies below
    /// it).
    pub margin: Option<f64>,
}

/// The synthesis, bounds and Monte Carlo of one reading under one set of conventions.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ConventionRun {
    /// The conventions (`labels`, `label_reach`, `first_letter`, `refinement`).
    pub conventions: serde_json::Value,
    /// Whether the bound follows from docs/soundness.md.
    pub guarantee: bool,
    /// Why not, when it does not.
    pub not_a_guarantee: Vec<String>,
    /// The labels' reach per proxy axis.
    pub label_reach: Vec<f64>,
    /// Robust satisfaction probability at the two initial states (the report's convention).
    pub p_robust: [Option<f64>; 2],
    /// The same at the containing cell.
    pub p_robust_containing: [Option<f64>; 2],
    /// The same at the best cell within ε.
    pub p_robust_best_in_eps: [Option<f64>; 2],
    /// The value of the δ = 0 synthesis on the same labels at the best cell within ε (NOT a
    /// bound of anything concrete: it shows what δ costs).
    #[serde(default)]
    pub p_nominal: [Option<f64>; 2],
    /// The controller's first input at the two initial states.
    pub first_input: [Option<f64>; 2],
    /// Empirical satisfaction probability (non-discarded runs; the paper's statistic).
    pub p_empirical: [Option<f64>; 2],
    /// The bounded statistic (all runs; what the guarantee bounds).
    pub p_bounded: [f64; 2],
    /// Discarded runs.
    pub discarded: [u64; 2],
    /// The full Monte-Carlo records.
    pub monte_carlo: [McRecord; 2],
    /// Sweeps of the value iteration.
    pub sweeps: usize,
    /// Residual of the last sweep.
    pub residual: f64,
    /// Why it stopped.
    pub stop_reason: String,
    /// Whether every bounded empirical probability is at least its bound minus the margin.
    pub bound_check: [Option<bool>; 2],
}

/// Everything computed under one noise reading.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ReadingResults {
    /// Behavioural inclusion S ⊒ E proved.
    pub bi_holds: bool,
    /// The witness of the inclusion, rendered (e.g. `η = (β, Ψ)`).
    pub bi_witness: Option<String>,
    /// max δ₁ over the inputs.
    pub delta1_max: f64,
    /// δ₁ per input.
    pub delta1_per_input: Vec<f64>,
    /// max δ₂ over the proxy domain (the field, not lifted).
    pub delta2_max: f64,
    /// Where δ₂ is largest, (v̂_A, v̂_S).
    pub delta2_argmax: [f64; 2],
    /// max δ₂ after lifting to cells (sup over each cell's relation box).
    pub delta2_max_lifted: f64,
    /// The δ₂ norm convention.
    pub delta2_norm: String,
    /// max δ₂ under every norm convention (for the gap explanation).
    pub delta2_max_by_norm: std::collections::BTreeMap<String, f64>,
    /// ε of the whole chain (ε₁ + ε₂ + ε₃).
    pub eps: f64,
    /// δ₃ of the gridding relation.
    pub delta3: f64,
    /// The route that computed δ₃ and whether it was re-verified.
    pub delta3_route: String,
    /// Whether the gridding relation was re-verified after solving.
    pub delta3_verified: bool,
    /// max over cells and inputs of the total δ subtracted in synthesis.
    pub delta_max: f64,
    /// min of the total δ.
    pub delta_min: f64,
    /// The run under the sound conventions (its keys sit at the reading's level).
    #[serde(flatten)]
    pub sound: ConventionRun,
    /// The run under the paper-like conventions (NOT a guarantee).
    pub paper_like: ConventionRun,
}

/// A whole reproduction.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Results {
    /// The grid.
    pub grid: GridInfo,
    /// The paper's numbers.
    pub paper: PaperJson,
    /// Per reading (`variance`, `std_dev`).
    pub readings: std::collections::BTreeMap<String, ReadingResults>,
    /// Names and values of the conventions used.
    pub conventions: std::collections::BTreeMap<String, String>,
}

/// The paper's numbers in the JSON layout of the readings.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct PaperJson {
    /// Grid cells.
    pub grid_cells: f64,
    /// Gridded inputs.
    pub n_inputs: usize,
    /// δ₁.
    pub delta1_max: f64,
    /// max δ₂.
    pub delta2_max: f64,
    /// ε.
    pub eps: f64,
    /// δ₃.
    pub delta3: f64,
    /// max δ.
    pub delta_max: f64,
    /// p at x₀¹, x₀².
    pub p_robust: [f64; 2],
    /// p_real at x₀¹, x₀².
    pub p_empirical: [f64; 2],
}

impl From<&PaperNumbers> for PaperJson {
    fn from(p: &PaperNumbers) -> Self {
        Self {
            grid_cells: p.grid_cells,
            n_inputs: p.n_inputs,
            delta1_max: p.delta1,
            delta2_max: p.delta2_max,
            eps: p.eps3,
            delta3: p.delta3,
            delta_max: p.delta_max,
            p_robust: p.p_robust,
            p_empirical: p.p_real,
        }
    }
}
