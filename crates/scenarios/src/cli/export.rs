//! `surrogate export`: a scenario's finite abstraction as a Storm DRN file.
//!
//! ```text
//! surrogate export --scenario NAME [--cells a,b,c,d] [--gridding exact|compatible]
//!                  --format drn --out FILE [--reading …] [--eps E] [--init 1|2|vA,sA,vE,sE]
//!                  [--min-entry P] [--memory-limit-gib G] [--json]
//! ```
//!
//! The file has one state per cell plus an absorbing `outside` state that receives the mass
//! leaving the grid; labels `safe`, `collision`, `target` (ε-labels; `*_possible` where a
//! proposition is possible but not certain) and `init` on the cell containing `--init`; the
//! header comments give the grid, the numbering and the inputs. JSON keys: `out, format,
//! states, choices, transitions, cells, gridding, reading, eps, init_cell`.

use std::fs::File;
use std::io::{BufWriter, Write};

use abstraction::drn::{grid_metadata, labels_of, write_drn};
use abstraction::kernel::GriddingMode;
use abstraction::labels::{LabelFaces, LabelNorm};
use abstraction::memory::MemoryLimit;
use abstraction::sparse::build_sparse;
use anyhow::Context;
use gmdp_core::{BellmanOperator, CellLocator};
use serde_json::json;

use super::common::{self, bad_input, out};
use super::delta3::parse_gridding;
use super::simulate::parse_x0;
use crate::conventions::NoiseReading;
use crate::intersection::Intersection;
use crate::intersection::gridding;
use crate::registry::ScenarioName;

/// Arguments of `surrogate export`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scenario name (intersection).
    #[arg(long)]
    pub scenario: String,
    /// Cells per axis (default 6,6,6,6: explicit rows are dense, keep exports small).
    #[arg(long, value_parser = common::parse_count_list)]
    pub cells: Option<common::CellCounts>,
    /// `exact` (cell integrals) or `compatible` (snapped mean, Toeplitz, tolerance 1e-6).
    #[arg(long, default_value = "exact")]
    pub gridding: String,
    /// Output format (drn).
    #[arg(long)]
    pub format: String,
    /// Output file.
    #[arg(long)]
    pub out: std::path::PathBuf,
    /// How the paper's N(·|0, c) is read.
    #[arg(long, default_value = "variance", value_parser = common::parse_reading)]
    pub reading: NoiseReading,
    /// ε of the labels (0: plain labels).
    #[arg(long, default_value = "0", value_parser = common::parse_nonnegative)]
    pub eps: f64,
    /// The initial state: 1, 2 or `vA,sA,vE,sE`; `init` labels the cell containing it.
    #[arg(long, default_value = "1")]
    pub init: String,
    /// Transitions below this probability are dropped (lost mass goes to `outside`).
    #[arg(long, default_value = "1e-12", value_parser = common::parse_probability)]
    pub min_entry: f64,
    /// Refuse to build when the explicit model would need more memory than this (GiB).
    #[arg(long, default_value = "4", value_parser = common::parse_nonnegative)]
    pub memory_limit_gib: f64,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// Runs `surrogate export`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let scenario = ScenarioName::parse(&args.scenario)?;
    if args.format != "drn" {
        return Err(bad_input(format!(
            "--format: unknown format '{}' (expected drn)",
            args.format
        )));
    }
    #[allow(unreachable_patterns)]
    let case = match scenario {
        ScenarioName::Intersection => Intersection::builtin(args.reading),
        other => {
            return Err(bad_input(format!(
                "--scenario: {other} has no grid abstraction to export yet"
            )));
        }
    };
    let mode = parse_gridding(&args.gridding)?;
    let counts = args.cells.clone().unwrap_or_else(|| vec![6, 6, 6, 6]);
    let grid = gridding::proxy_grid(&case, &counts)?;
    let x0 = parse_x0(&case, &args.init)?;
    let init = grid.containing_cell(&x0).ok_or_else(|| {
        bad_input(format!("--init: {x0:?} lies on the upper boundary of the grid"))
    })?;
    let model = gridding::factored_model(&case, grid.clone())?;
    let mdp = build_sparse(&model, mode, args.min_entry, MemoryLimit::gib(args.memory_limit_gib))
        .map_err(|e| {
        bad_input(format!("{e} (use fewer --cells or a larger --memory-limit-gib)"))
    })?;
    let labelling = gridding::labelling(&case, &grid, args.eps, LabelNorm::Inf, LabelFaces::All)?;
    let gname = match mode {
        GriddingMode::Exact => "exact".to_string(),
        GriddingMode::Compatible { tolerance } => format!("compatible (tolerance {tolerance:e})"),
    };
    let mut meta = vec![
        format!("scenario: {} (nominal proxy, state (v_A, s_A, v_S, s_S))", scenario.as_str()),
        format!("reading: {}", args.reading),
        format!("labels: eps {} (inf-norm, all faces)", args.eps),
        format!("min_entry: {:e}", args.min_entry),
    ];
    meta.extend(grid_metadata(&grid, model.inputs(), &gname));
    let file =
        File::create(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let mut w = BufWriter::new(file);
    write_drn(&mut w, &mdp, &|s| labels_of(&labelling, s), &[init], &meta)
        .with_context(|| format!("writing {}", args.out.display()))?;
    w.flush().with_context(|| format!("writing {}", args.out.display()))?;
    let summary = json!({
        "out": args.out.display().to_string(),
        "format": "drn",
        "states": grid.n_cells() + 1,
        "choices": grid.n_cells() * mdp.n_inputs() + 1,
        "transitions": mdp.n_transitions(),
        "cells": counts,
        "gridding": mode.name(),
        "reading": args.reading.as_str(),
        "eps": args.eps,
        "init_cell": init.index(),
    });
    if args.json {
        out(serde_json::to_string(&summary)?);
    } else {
        out(format!(
            "wrote {} ({} states, {} transitions, init cell {})",
            args.out.display(),
            grid.n_cells() + 1,
            mdp.n_transitions(),
            init.index()
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use abstraction::drn::read_drn;

    #[test]
    fn export_writes_a_drn_file_that_reads_back() {
        let path =
            std::env::temp_dir().join(format!("surrogate-export-test-{}.drn", std::process::id()));
        let args = Args {
            scenario: "intersection".into(),
            cells: Some(vec![3, 3, 3, 4]),
            gridding: "compatible".into(),
            format: "drn".into(),
            out: path.clone(),
            reading: NoiseReading::StdDev,
            eps: 0.0,
            init: "1".into(),
            min_entry: 1e-12,
            memory_limit_gib: 1.0,
            json: true,
        };
        run(args).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        let _ = std::fs::remove_file(&path);
        let m = read_drn(&text).unwrap();
        assert_eq!(m.labels.len(), 3 * 3 * 3 * 4 + 1);
        assert_eq!(m.states_with_label("init").len(), 1);
        assert!(!m.states_with_label("target").is_empty());
        assert!(m.metadata.iter().any(|l| l.starts_with("axis 3: lower")));
        assert!(m.choices[0].len() == 5);
    }

    #[test]
    fn bad_format_and_oversized_exports_are_refused() {
        let base = |format: &str, cells: Vec<usize>| Args {
            scenario: "intersection".into(),
            cells: Some(cells),
            gridding: "exact".into(),
            format: format.into(),
            out: std::env::temp_dir().join("never-written.drn"),
            reading: NoiseReading::Variance,
            eps: 0.0,
            init: "1".into(),
            min_entry: 0.0,
            memory_limit_gib: 0.001,
            json: false,
        };
        let e = run(base("prism", vec![3; 4])).unwrap_err();
        assert!(format!("{e:#}").contains("--format"));
        let e = run(base("drn", vec![30; 4])).unwrap_err();
        assert!(format!("{e:#}").contains("exceeds the limit"), "{e:#}");
    }
}
