//! `surrogate reproduce`: the paper's case study end to end (called by `cargo xtask reproduce`).
//!
//! ```text
//! surrogate reproduce [--full] [--cells a,b,c,d] [--gridding exact|compatible] [--results DIR]
//!                     [--name NAME] [--force] [--quiet] [--runs N] [--seed S]
//! ```

use std::path::PathBuf;

use report::reproduce::{self, Options};
use scenarios::intersection::gridding::PAPER_COUNTS;

use super::common::{self, bad_input, out};
use crate::progress::Bars;

/// The quick grid of the default run: the paper-size shape [`PAPER_COUNTS`] halved per axis,
/// 62 × 52 × 62 × 100 ≈ 2.0·10⁷ cells (1/16 of the paper's), half a minute on 2 cores.
pub const QUICK_COUNTS: [usize; 4] = [62, 52, 62, 100];

/// Arguments of `surrogate reproduce`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The paper-size grid (125 × 105 × 125 × 200 ≈ 3.28·10⁸ cells) instead of the quick one.
    #[arg(long)]
    pub full: bool,
    /// Cells per axis of (v_A, s_A, v_S, s_S); overrides --full.
    #[arg(long, value_parser = common::parse_count_list, allow_hyphen_values = true)]
    pub cells: Option<common::CellCounts>,
    /// Gridding of the transition probabilities.
    #[arg(long, default_value = "exact")]
    pub gridding: String,
    /// Folder holding one sub-folder per run.
    #[arg(long, default_value = "results")]
    pub results: PathBuf,
    /// Name of this run's folder (default: a UTC timestamp).
    #[arg(long)]
    pub name: Option<String>,
    /// Overwrite an existing run folder of the same name.
    #[arg(long)]
    pub force: bool,
    /// No progress bars.
    #[arg(long)]
    pub quiet: bool,
    /// Monte-Carlo episodes per initial state.
    #[arg(long, default_value = "1000", value_parser = common::parse_positive_u64, allow_hyphen_values = true)]
    pub runs: u64,
    /// Seed of the Monte Carlo.
    #[arg(long, default_value = "0", allow_hyphen_values = true)]
    pub seed: u64,
    /// Memory limit of abstraction and synthesis, GiB.
    #[arg(long, default_value = "16", value_parser = common::parse_gib, allow_hyphen_values = true)]
    pub memory_limit_gib: f64,
}

/// Runs `surrogate reproduce`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let cells = match (&args.cells, args.full) {
        (Some(c), _) => c.clone(),
        (None, true) => PAPER_COUNTS.to_vec(),
        (None, false) => QUICK_COUNTS.to_vec(),
    };
    if cells.len() != 4 {
        return Err(bad_input(format!(
            "--cells: the proxy has 4 axes, got {} count(s)",
            cells.len()
        )));
    }
    let gridding = common::parse_gridding(&args.gridding)?;
    if !(args.memory_limit_gib > 0.0) || !args.memory_limit_gib.is_finite() {
        return Err(bad_input(format!(
            "--memory-limit-gib: {} must be > 0",
            args.memory_limit_gib
        )));
    }
    // The Monte Carlo of every reading and initial state runs `--runs` episodes of 200 steps.
    common::check_monte_carlo(args.runs, 200, args.memory_limit_gib, "--runs", "horizon")?;
    let opts = Options {
        results_root: args.results.clone(),
        name: args.name.clone(),
        force: args.force,
        command: std::env::args().collect(),
        computation: scenarios::reproduce::Options {
            cells,
            runs: args.runs,
            seed: args.seed,
            gridding,
            memory_limit_gib: args.memory_limit_gib,
        },
    };
    let (dir, results) = reproduce::run(&opts, &Bars { quiet: args.quiet })?;
    out(format!("wrote {}", dir.display()));
    for (key, r) in &results.readings {
        out(format!(
            "{key:9} δ₁ {:.4}  δ₂ {:.4}  δ₃ {:.4}  δ max {:.4}",
            r.delta1_max, r.delta2_max, r.delta3, r.delta_max,
        ));
        for (name, c) in [("sound", &r.sound), ("paper-like", &r.paper_like)] {
            out(format!(
                "  {name:10} p {:?}  p_empirical {:?}  p_bounded {:?}  discarded {:?}  {}",
                c.p_robust,
                c.p_empirical,
                c.p_bounded,
                c.discarded,
                if c.guarantee { "guarantee" } else { "NOT A GUARANTEE" }
            ));
        }
    }
    Ok(())
}
