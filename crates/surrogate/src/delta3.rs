//! `surrogate delta3`: the gridding relation (ε₃, δ₃) of a scenario's grid abstraction.
//!
//! ```text
//! surrogate delta3 --scenario intersection --cells a,b,c,d --gridding exact|compatible
//!                  --reading variance|std-dev --eps E [--route auto|norm-bound] [--json]
//! ```
//!
//! JSON keys (public): `delta3, r, lambda, D, G, verified`; also `route, cells, widths,
//! error_half_widths, eps, reading, gridding, scenario, r_solver, invariance_ratio,
//! invariance_ratio_attained, output_margin, verification, solves, paper_delta3, wall_s`.

use std::time::Instant;

use abstraction::kernel::GriddingMode;
use abstraction::relation::{GriddingRelation, norm_bound_relation};
use nalgebra::DMatrix;
use serde_json::json;

use super::common::{self, bad_input, out};
use scenarios::conventions::NoiseReading;
use scenarios::intersection::Intersection;
use scenarios::intersection::gridding::{self, PAPER_COUNTS};
use scenarios::registry::ScenarioName;

/// Arguments of `surrogate delta3`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scenario name (intersection).
    #[arg(long)]
    pub scenario: String,
    /// Cells per axis `a,b,c,d` (default: the paper-size grid 125,105,125,200).
    #[arg(long, value_parser = common::parse_count_list, allow_hyphen_values = true)]
    pub cells: Option<common::CellCounts>,
    /// Gridding error: `exact` (±h/2, cell integrals) or `compatible` (±h, snapped mean).
    #[arg(long, default_value = "exact")]
    pub gridding: String,
    /// How the paper's N(·|0, c) is read.
    #[arg(long, default_value = "variance", value_parser = common::parse_reading)]
    pub reading: NoiseReading,
    /// ε₃ (output distance).
    #[arg(long, default_value = "0.2", value_parser = common::parse_nonnegative, allow_hyphen_values = true)]
    pub eps: f64,
    /// `auto` (the LMI route when built with it, else the norm bound) or `norm-bound`.
    #[arg(long, default_value = "auto")]
    pub route: String,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// Parses `--gridding`.
pub fn parse_gridding(text: &str) -> anyhow::Result<GriddingMode> {
    Ok(scenarios::intersection::chain::kernel(common::parse_gridding(text)?))
}

fn matrix_json(m: &DMatrix<f64>) -> serde_json::Value {
    json!(
        (0..m.nrows())
            .map(|i| (0..m.ncols()).map(|j| m[(i, j)]).collect::<Vec<f64>>())
            .collect::<Vec<_>>()
    )
}

/// The JSON object of a relation (public keys first).
pub fn relation_json(rel: &GriddingRelation) -> serde_json::Value {
    json!({
        "delta3": rel.delta,
        "r": rel.r,
        "lambda": rel.lambda,
        "D": matrix_json(&rel.d),
        "G": matrix_json(&rel.g),
        "verified": rel.verification.verified,
        "route": rel.route.name(),
        "r_solver": rel.r_solver,
        "invariance_ratio": rel.verification.invariance_ratio,
        "invariance_ratio_attained": rel.verification.invariance_ratio_attained,
        "output_margin": rel.verification.output_margin,
        "verification": rel.verification.method,
        "solves": rel.solves,
    })
}

/// Runs `surrogate delta3`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let v = compute_json(&args)?;
    if args.json {
        out(serde_json::to_string(&v)?);
    } else {
        out(format!(
            "{} | cells {:?} ({} total) | {} gridding | reading {} | ε₃ {} → δ₃ {:.4} % (paper {:.2} %) | r {:.6} | λ {} | route {} | verified {} | {:.2} s",
            v["scenario"].as_str().unwrap_or("?"),
            v["cells"]
                .as_array()
                .map(|a| a.iter().filter_map(serde_json::Value::as_u64).collect::<Vec<_>>())
                .unwrap_or_default(),
            v["n_cells"],
            v["gridding"].as_str().unwrap_or("?"),
            v["reading"].as_str().unwrap_or("?"),
            args.eps,
            100.0 * v["delta3"].as_f64().unwrap_or(f64::NAN),
            100.0 * v["paper_delta3"].as_f64().unwrap_or(f64::NAN),
            v["r"].as_f64().unwrap_or(f64::NAN),
            v["lambda"].as_f64().map_or("-".to_string(), |l| format!("{l:.4}")),
            v["route"].as_str().unwrap_or("?"),
            v["verified"],
            v["wall_s"].as_f64().unwrap_or(0.0)
        ));
    }
    Ok(())
}

/// The `--json` object of `surrogate delta3` (no output).
pub fn compute_json(args: &Args) -> anyhow::Result<serde_json::Value> {
    let scenario = ScenarioName::parse(&args.scenario)?;
    let case = match scenario {
        ScenarioName::Intersection => Intersection::builtin(args.reading),
        other => return Err(other.intersection_only("`surrogate delta3`").into()),
    };
    if !(args.eps > 0.0) {
        return Err(bad_input("--eps: ε₃ must be > 0"));
    }
    let mode = parse_gridding(&args.gridding)?;
    let counts = args.cells.clone().unwrap_or_else(|| PAPER_COUNTS.to_vec());
    let grid = gridding::proxy_grid(&case, &counts)?;
    let start = Instant::now();
    let rel = match args.route.as_str() {
        "auto" => gridding::delta3(&case, &counts, mode, args.eps)?,
        "norm-bound" => {
            let p = gridding::gridding_problem(&case, &grid, mode, args.eps)?;
            norm_bound_relation(&p).map_err(|e| bad_input(format!("{e}")))?
        }
        other => {
            return Err(bad_input(format!(
                "--route: unknown route '{other}' (expected auto or norm-bound)"
            )));
        }
    };
    let wall = start.elapsed().as_secs_f64();
    let paper = case.params().paper.delta3;
    let mut v = relation_json(&rel);
    let o = v.as_object_mut().expect("object");
    o.insert("scenario".into(), json!(scenario.as_str()));
    o.insert("cells".into(), json!(counts));
    o.insert("n_cells".into(), json!(grid.n_cells()));
    o.insert("widths".into(), json!(grid.widths()));
    o.insert("error_half_widths".into(), json!(mode.error_half_widths(&grid)));
    o.insert("eps".into(), json!(args.eps));
    o.insert("reading".into(), json!(args.reading.as_str()));
    o.insert("gridding".into(), json!(mode.name()));
    o.insert("paper_delta3".into(), json!(paper));
    o.insert("wall_s".into(), json!(wall));
    Ok(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(cells: Option<Vec<usize>>, gridding: &str, eps: f64) -> Args {
        Args {
            scenario: "intersection".into(),
            cells,
            gridding: gridding.into(),
            reading: NoiseReading::StdDev,
            eps,
            route: "auto".into(),
            json: true,
        }
    }

    fn is_bad_input(e: &anyhow::Error) -> bool {
        crate::common::is_input_error(e)
    }

    #[test]
    fn bad_input_is_reported_as_such() {
        let e = run(args(Some(vec![10, 10, 10]), "exact", 0.2)).unwrap_err();
        assert!(is_bad_input(&e) && format!("{e:#}").contains("4 axes"), "{e:#}");
        let e = run(args(Some(vec![10; 4]), "tensor", 0.2)).unwrap_err();
        assert!(is_bad_input(&e) && format!("{e:#}").contains("--gridding"), "{e:#}");
        let e = run(args(Some(vec![10; 4]), "exact", 0.0)).unwrap_err();
        assert!(is_bad_input(&e), "{e:#}");
        // A grid far too coarse for ε: the relation cannot be established.
        let e = run(args(Some(vec![2, 2, 2, 2]), "compatible", 0.2)).unwrap_err();
        assert!(is_bad_input(&e) && format!("{e:#}").contains("β"), "{e:#}");
    }

    #[test]
    fn json_has_the_public_keys() {
        let case = Intersection::builtin(NoiseReading::Variance);
        let quick =
            abstraction::relation::LmiSettings { lambda_grid: 8, refine_steps: 8, tighten: 1e-6 };
        let rel =
            gridding::delta3_with(&case, &[60, 60, 60, 100], GriddingMode::Exact, 0.2, &quick)
                .unwrap();
        let v = relation_json(&rel);
        for key in ["delta3", "r", "lambda", "D", "G", "verified"] {
            assert!(v.get(key).is_some(), "missing {key}");
        }
        assert_eq!(v["D"].as_array().unwrap().len(), 4);
        assert_eq!(v["verified"], json!(true));
    }
}
