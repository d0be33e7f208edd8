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
use abstraction::sparse::{build_sparse, build_sparse_from_fn};
use anyhow::Context;
use gmdp_core::{BellmanOperator, CellLocator};
use serde_json::json;

use super::common::{self, bad_input, out};
use super::delta3::parse_gridding;
use super::simulate::parse_x0;
use pipeline::ModelFile;
use pipeline::linear::{self, Overrides, Settings};
use scenarios::conventions::NoiseReading;
use scenarios::intersection::Intersection;
use scenarios::intersection::gridding;
use scenarios::registry::{self, Source};

/// Arguments of `surrogate export`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scenario name: intersection, carpark1d, carpark2d, carpark2d-36, package-delivery.
    #[arg(long)]
    pub scenario: Option<String>,
    /// A model file (TOML, docs/model-files.md) instead of a named scenario.
    #[arg(long)]
    pub model: Option<std::path::PathBuf>,
    /// Cells per axis (intersection default 6,6,6,6: explicit rows are dense, keep exports
    /// small; model files: the file's grid).
    #[arg(long, value_parser = common::parse_count_list, allow_hyphen_values = true)]
    pub cells: Option<common::CellCounts>,
    /// `exact` (cell integrals) or `compatible` (snapped mean, Toeplitz; tolerance 1e-6 for
    /// the intersection, `abstraction.truncation` for model files). Default: exact, or the
    /// model file's.
    #[arg(long)]
    pub gridding: Option<String>,
    /// Output format (drn).
    #[arg(long)]
    pub format: String,
    /// Output file.
    #[arg(long)]
    pub out: std::path::PathBuf,
    /// How the paper's N(·|0, c) is read (intersection; default variance).
    #[arg(long, value_parser = common::parse_reading)]
    pub reading: Option<NoiseReading>,
    /// ε of the labels (0: plain labels).
    #[arg(long, default_value = "0", value_parser = common::parse_nonnegative, allow_hyphen_values = true)]
    pub eps: f64,
    /// The initial state: an index (1-based), a name of the model file's initial states, or
    /// coordinates (intersection `vA,sA,vE,sE`); `init` labels the cell containing it.
    #[arg(long, default_value = "1", allow_hyphen_values = true)]
    pub init: String,
    /// Transitions below this probability are dropped (lost mass goes to `outside`).
    #[arg(long, default_value = "1e-12", value_parser = common::parse_probability, allow_hyphen_values = true)]
    pub min_entry: f64,
    /// Refuse to build when the explicit model would need more memory than this (GiB).
    #[arg(long, default_value = "4", value_parser = common::parse_gib, allow_hyphen_values = true)]
    pub memory_limit_gib: f64,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// Runs `surrogate export`.
pub fn run(args: Args) -> anyhow::Result<()> {
    if args.format != "drn" {
        return Err(bad_input(format!(
            "--format: unknown format '{}' (expected drn)",
            args.format
        )));
    }
    let case = match registry::resolve(args.scenario.as_deref(), args.model.as_deref())? {
        Source::Intersection(None) => {
            Intersection::builtin(args.reading.unwrap_or(NoiseReading::Variance))
        }
        Source::Intersection(Some(f)) => {
            Intersection::new(f.params.clone(), args.reading.unwrap_or(f.reading))
        }
        Source::Linear { file, .. } => return run_model(&args, &file),
        Source::Contract(file) => return run_contract(&args, &file),
    };
    let scenario_name = args.scenario.clone().unwrap_or_else(|| "intersection".into());
    let reading = case.reading();
    let mode = parse_gridding(args.gridding.as_deref().unwrap_or("exact"))?;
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
    let labelling =
        gridding::labelling(&case, &grid, args.eps, None, LabelNorm::Inf, LabelFaces::All)?;
    let gname = match mode {
        GriddingMode::Exact => "exact".to_string(),
        GriddingMode::Compatible { tolerance } => format!("compatible (tolerance {tolerance:e})"),
    };
    let mut meta = vec![
        format!("scenario: {scenario_name} (nominal proxy, state (v_A, s_A, v_S, s_S))"),
        format!("reading: {reading}"),
        format!("labels: eps {} (inf-norm, all faces)", args.eps),
        format!("min_entry: {:e}", args.min_entry),
    ];
    meta.extend(grid_metadata(&grid, model.inputs(), &gname));
    let file =
        File::create(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let mut w = BufWriter::new(file);
    // The domain proposition is not a label of the DRN: its `outside` state models leaving
    // the grid (lost mass), which the formula's Pmax counts as failure.
    let regions_only = |s| {
        let mut l = labels_of(&labelling, s);
        l.retain(|name| name != linear::DOMAIN_PROPOSITION);
        l
    };
    write_drn(&mut w, &mdp, &regions_only, &[init], &meta)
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
        "reading": reading.as_str(),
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

/// The export of a linear model file: the explicit abstraction of the nominal model with
/// the file's kernels (the compatible mode truncated at `abstraction.truncation`, the
/// reference quirk when the file has one), ε-labels of the regions at `--eps`.
fn run_model(args: &Args, file: &ModelFile) -> anyhow::Result<()> {
    super::common::refuse_reading_for_model_file(args.reading.as_ref())?;
    let gridding = super::common::parse_gridding_arg(args.gridding.as_deref())?;
    let overrides = Overrides {
        cells: args.cells.clone(),
        gridding,
        epsilon: Some(args.eps),
        ..Overrides::default()
    };
    let settings = Settings::resolve(file, &overrides)?;
    let grid = linear::grid(file, &settings)?;
    let inputs = linear::inputs(file)?;
    linear::output_axes(file)?;
    let std_devs = linear::grid_std_devs(file, &settings)?;
    let x0 = super::simulate::parse_model_x0(file, &args.init).map_err(|e| {
        bad_input(format!("--init: {}", e.to_string().trim_start_matches("--x0: ")))
    })?;
    let init = grid.containing_cell(&x0[0].1).ok_or_else(|| {
        bad_input(format!("--init: {:?} lies on the upper boundary of the grid", x0[0].1))
    })?;
    let kernel = settings.kernel();
    let a = file.model.nominal_a();
    let b = &file.model.b;
    let points = inputs.points().to_vec();
    let n = grid.dim();
    let g = &grid;
    let mdp = build_sparse_from_fn(
        &grid,
        points.len(),
        &std_devs,
        kernel,
        args.min_entry,
        MemoryLimit::gib(args.memory_limit_gib),
        |multi, input, out| {
            for i in 0..n {
                let mut v = file.model.offset[i];
                for j in 0..n {
                    v += a[(i, j)] * g.axis_centre(j, multi[j]);
                }
                for (k, uk) in points[input].iter().enumerate() {
                    v += b[(i, k)] * uk;
                }
                out[i] = v;
            }
        },
    )
    .map_err(|e| bad_input(format!("{e} (use fewer --cells or a larger --memory-limit-gib)")))?;
    let labelling = linear::labelling(file, &settings, &grid, None)?;
    let gname = match kernel {
        GriddingMode::Exact => "exact".to_string(),
        GriddingMode::Compatible { tolerance } => format!("compatible (tolerance {tolerance:e})"),
    };
    let mut meta = vec![
        format!("scenario: {} (model file {})", file.name, file.origin),
        format!("labels: eps {} ({:?}, {:?})", args.eps, settings.label_norm, settings.labels),
        format!("min_entry: {:e}", args.min_entry),
    ];
    meta.extend(settings.notes.iter().cloned());
    meta.extend(grid_metadata(&grid, &inputs, &gname));
    let f = File::create(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let mut w = BufWriter::new(f);
    // The domain proposition is not a label of the DRN: its `outside` state models leaving
    // the grid (lost mass), which the formula's Pmax counts as failure.
    let regions_only = |s| {
        let mut l = labels_of(&labelling, s);
        l.retain(|name| name != linear::DOMAIN_PROPOSITION);
        l
    };
    write_drn(&mut w, &mdp, &regions_only, &[init], &meta)
        .with_context(|| format!("writing {}", args.out.display()))?;
    w.flush().with_context(|| format!("writing {}", args.out.display()))?;
    let summary = json!({
        "out": args.out.display().to_string(),
        "format": "drn",
        "states": grid.n_cells() + 1,
        "choices": grid.n_cells() * mdp.n_inputs() + 1,
        "transitions": mdp.n_transitions(),
        "cells": grid.counts(),
        "gridding": settings.gridding.name(),
        "scenario": file.name,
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

/// The export of a contract file: the explicit abstraction of the nominal proxy
/// `(A_r × S)(θ̂, n̂)` on `--cells` (default: the file's grid), ε-labels of the regions at
/// `--eps`; `--init` selects an initial state of the file (index or name), whose proxy point
/// labels its cell `init`.
fn run_contract(args: &Args, file: &pipeline::contract::ContractFile) -> anyhow::Result<()> {
    if args.reading.is_some() {
        return Err(bad_input(
            "--reading: applies to the intersection case study; a contract file names its noise convention",
        ));
    }
    let case = &file.case;
    let mode = parse_gridding(args.gridding.as_deref().unwrap_or(file.gridding.name()))?;
    let counts = args.cells.clone().unwrap_or_else(|| file.cells.clone());
    let grid = case.grid(&counts, 0)?;
    let k = match args.init.parse::<usize>() {
        Ok(k) if (1..=file.initial_states.len()).contains(&k) => k - 1,
        _ => file.initial_states.iter().position(|s| s.name == args.init).ok_or_else(|| {
            bad_input(format!(
                "--init: '{}' is neither an index (1..={}) nor a name of the file's initial states",
                args.init,
                file.initial_states.len()
            ))
        })?,
    };
    let y0 = case.proxy_of(&file.initial_states[k].concrete());
    let init = grid.containing_cell(&y0).ok_or_else(|| {
        bad_input(format!(
            "--init: the proxy point {y0:?} lies outside the grid or on its upper boundary"
        ))
    })?;
    let system = case.system()?;
    let model = abstraction::FactoredModel::from_linear(
        grid.clone(),
        system.inputs.clone(),
        &system.a,
        &system.b,
        Some(&system.offset),
        &system.grid_std_devs,
    )?;
    let mdp = build_sparse(&model, mode, args.min_entry, MemoryLimit::gib(args.memory_limit_gib))
        .map_err(|e| {
        bad_input(format!("{e} (use fewer --cells or a larger --memory-limit-gib)"))
    })?;
    let config = pipeline::chain::LabelConfig {
        epsilon: args.eps,
        norm: LabelNorm::Inf,
        faces: LabelFaces::All,
        reach: None,
    };
    let labelling = pipeline::chain::labelling(&system, &grid, &config)?;
    let mut meta = vec![
        format!(
            "scenario: {} (contract file {}; nominal proxy over ({}))",
            file.name,
            file.origin,
            case.proxy_axis_names().join(", ")
        ),
        format!("labels: eps {} (inf-norm, all faces)", args.eps),
        format!("min_entry: {:e}", args.min_entry),
    ];
    meta.extend(grid_metadata(&grid, model.inputs(), mode.name()));
    let f = File::create(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let mut w = BufWriter::new(f);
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
        "scenario": file.name,
        "kind": "contract",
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
            scenario: Some("intersection".into()),
            model: None,
            cells: Some(vec![3, 3, 3, 4]),
            gridding: Some("compatible".into()),
            format: "drn".into(),
            out: path.clone(),
            reading: Some(NoiseReading::StdDev),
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
    fn a_tutorial_exports_with_its_regions_as_labels() {
        let path = std::env::temp_dir()
            .join(format!("surrogate-export-carpark-{}.drn", std::process::id()));
        let args = Args {
            scenario: Some("carpark2d".into()),
            model: None,
            cells: Some(vec![8, 8]),
            gridding: Some("compatible".into()),
            format: "drn".into(),
            out: path.clone(),
            reading: None,
            eps: 0.0,
            init: "x0".into(),
            min_entry: 0.0,
            memory_limit_gib: 1.0,
            json: true,
        };
        run(args).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        let _ = std::fs::remove_file(&path);
        let m = read_drn(&text).unwrap();
        assert_eq!(m.labels.len(), 8 * 8 + 1);
        assert_eq!(m.choices[0].len(), 9);
        // x₀ = (−4, −5): cell (2, 2) of the 8 × 8 grid over [−10, 10]² (width 2.5).
        assert_eq!(m.states_with_label("init"), vec![2 * 8 + 2]);
        assert!(!m.states_with_label("p1").is_empty() && !m.states_with_label("p2").is_empty());
    }

    #[test]
    fn bad_format_and_oversized_exports_are_refused() {
        let base = |format: &str, cells: Vec<usize>| Args {
            scenario: Some("intersection".into()),
            model: None,
            cells: Some(cells),
            gridding: Some("exact".into()),
            format: format.into(),
            out: std::env::temp_dir().join("never-written.drn"),
            reading: Some(NoiseReading::Variance),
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
