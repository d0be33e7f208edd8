//! `cargo xtask storm-check`: agreement of our value iteration with Storm on exported models.
//!
//! For each case: `surrogate export` writes the abstraction (δ = 0, ε = 0) as DRN,
//! `surrogate synth --eps 0 --delta none --force --save DIR` writes our values, and
//! `xtask/storm_check.py` (in a virtual environment with PyPI `stormpy`) asks Storm for
//! Pmax with sound value iteration at precision 1e-10 and compares every cell.
//! Fails when a difference exceeds 1e-6.
//!
//! ```text
//! cargo xtask storm-check [--quick] [--python PYTHON]
//! ```
//!
//! `--quick` skips the largest case. The virtual environment lives in `target/storm-venv`
//! (created on first use with `python3.11 -m venv`, falling back to `python3`), the files in
//! `target/storm-check/`, the summary in `target/storm-check/summary.md`.

// xtask reports progress on stderr and the summary on stdout.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use crate::{Result, XtaskError, cargo, root, scenario_features};

/// The largest difference accepted between Storm and us.
const TOLERANCE: f64 = 1e-6;

/// The pinned Storm bindings.
const STORMPY: &str = "stormpy==2.0.0";

struct Case {
    name: &'static str,
    scenario: &'static str,
    cells: &'static str,
    gridding: &'static str,
    /// Skipped by `--quick`.
    large: bool,
    note: &'static str,
}

const CASES: &[Case] = &[
    Case {
        name: "intersection-exact-4d",
        scenario: "intersection",
        cells: "5,6,5,6",
        gridding: "exact",
        large: false,
        note: "4-D proxy, exact cell integrals",
    },
    Case {
        name: "intersection-compatible-4d",
        scenario: "intersection",
        cells: "6,7,6,8",
        gridding: "compatible",
        large: false,
        note: "4-D proxy, snapped means and truncated Toeplitz kernels",
    },
    Case {
        name: "carpark2d-compatible",
        scenario: "carpark2d",
        cells: "40,40",
        gridding: "compatible",
        large: false,
        note: "2-D tutorial CarPark2D (9 inputs), snapped means and truncated Toeplitz kernels",
    },
    Case {
        name: "carpark2d-exact",
        scenario: "carpark2d",
        cells: "24,24",
        gridding: "exact",
        large: false,
        note: "2-D tutorial CarPark2D (9 inputs), exact cell integrals",
    },
    Case {
        name: "carpark2d-compatible-large",
        scenario: "carpark2d",
        cells: "60,60",
        gridding: "compatible",
        large: true,
        note: "2-D tutorial CarPark2D (9 inputs), 3600 cells",
    },
];

fn run_cmd(cmd: &mut Command, what: &str) -> Result<String> {
    let out = cmd.output().map_err(|e| XtaskError::Failed(format!("{what}: cannot start: {e}")))?;
    if !out.status.success() {
        return Err(XtaskError::Failed(format!(
            "{what} failed ({}):\n{}{}",
            out.status,
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        )));
    }
    Ok(String::from_utf8_lossy(&out.stdout).into_owned())
}

fn ensure_venv(root: &Path, python: Option<&str>) -> Result<PathBuf> {
    let venv = root.join("target/storm-venv");
    let py = venv.join("bin/python");
    if !py.exists() {
        let base = match python {
            Some(p) => p.to_string(),
            None => {
                if Command::new("python3.11")
                    .arg("--version")
                    .output()
                    .is_ok_and(|o| o.status.success())
                {
                    "python3.11".into()
                } else {
                    "python3".into()
                }
            }
        };
        eprintln!("storm-check: creating {} with {base}", venv.display());
        run_cmd(Command::new(&base).args(["-m", "venv"]).arg(&venv), "python -m venv")?;
    }
    let has_storm =
        Command::new(&py).args(["-c", "import stormpy"]).output().is_ok_and(|o| o.status.success());
    if !has_storm {
        eprintln!("storm-check: pip install {STORMPY}");
        run_cmd(
            Command::new(&py).args(["-m", "pip", "install", "--quiet", STORMPY]),
            "pip install stormpy",
        )?;
    }
    Ok(py)
}

/// The number after `"key":` in a flat JSON object (enough for our own outputs).
fn json_number(text: &str, key: &str) -> Option<f64> {
    let pat = format!("\"{key}\":");
    let at = text.find(&pat)? + pat.len();
    let rest = text[at..].trim_start();
    let end = rest.find([',', '}', ']']).unwrap_or(rest.len());
    rest[..end].trim().parse().ok()
}

/// Runs the check; `args` are the arguments after `storm-check`.
pub(crate) fn run(args: &[String]) -> Result {
    let mut quick = false;
    let mut python = None;
    let mut it = args.iter();
    while let Some(a) = it.next() {
        match a.as_str() {
            "--quick" => quick = true,
            "--python" => {
                let v =
                    it.next().ok_or_else(|| XtaskError::Usage("--python needs a value".into()))?;
                python = Some(v.clone());
            }
            other => {
                return Err(XtaskError::Usage(format!(
                    "storm-check: unknown argument '{other}' (expected --quick, --python PYTHON)"
                )));
            }
        }
    }
    let start = Instant::now();
    let root = root();
    let py = ensure_venv(&root, python.as_deref())?;
    eprintln!("storm-check: building surrogate (release)");
    run_cmd(
        cargo()
            .args(["build", "--release", "--quiet", "-p", "surrogate", "--bin", "surrogate"])
            .args(scenario_features()),
        "cargo build",
    )?;
    let surrogate = crate::target_dir().join("release/surrogate");
    let dir = root.join("target/storm-check");
    std::fs::create_dir_all(&dir)
        .map_err(|e| XtaskError::Failed(format!("creating {}: {e}", dir.display())))?;
    let script = root.join("xtask/storm_check.py");

    let mut rows = Vec::new();
    let mut failures = Vec::new();
    for case in CASES {
        if quick && case.large {
            continue;
        }
        eprintln!(
            "storm-check: {} ({} cells {}, {})",
            case.name, case.scenario, case.cells, case.gridding
        );
        let drn = dir.join(format!("{}.drn", case.name));
        let ours = dir.join(format!("{}.synth", case.name));
        let t = Instant::now();
        run_cmd(
            Command::new(&surrogate)
                .args([
                    "export",
                    "--scenario",
                    case.scenario,
                    "--cells",
                    case.cells,
                    "--gridding",
                    case.gridding,
                    "--format",
                    "drn",
                    "--min-entry",
                    "0",
                    "--out",
                ])
                .arg(&drn),
            "surrogate export",
        )?;
        let export_s = t.elapsed().as_secs_f64();
        let synth_json = run_cmd(
            Command::new(&surrogate)
                .args([
                    "synth",
                    "--scenario",
                    case.scenario,
                    "--cells",
                    case.cells,
                    "--gridding",
                    case.gridding,
                    "--eps",
                    "0",
                    "--delta",
                    "none",
                    "--initial",
                    "containing",
                    "--threshold",
                    "1e-14",
                    "--max-sweeps",
                    "100000",
                    "--json",
                    "--force",
                    "--save",
                ])
                .arg(&ours),
            "surrogate synth",
        )?;
        let ours_s = json_number(&synth_json, "wall_s").unwrap_or(f64::NAN);
        let check = run_cmd(
            Command::new(&py).arg(&script).arg("--drn").arg(&drn).arg("--ours").arg(&ours),
            "storm_check.py",
        )?;
        let diff = json_number(&check, "max_abs_diff").unwrap_or(f64::NAN);
        let transitions = json_number(&check, "transitions").unwrap_or(f64::NAN);
        let states = json_number(&check, "states").unwrap_or(f64::NAN);
        let build = json_number(&check, "storm_build_s").unwrap_or(f64::NAN);
        let checked = json_number(&check, "storm_check_s").unwrap_or(f64::NAN);
        let storm_init = json_number(&check, "storm_init").unwrap_or(f64::NAN);
        let ours_init = json_number(&check, "ours_init").unwrap_or(f64::NAN);
        let ok = diff <= TOLERANCE;
        if !ok {
            failures.push(format!("{}: max |Storm − ours| = {diff:e} > {TOLERANCE:e}", case.name));
        }
        eprintln!(
            "storm-check: {}: max abs diff {diff:.3e} over {states} states, {transitions} transitions",
            case.name
        );
        rows.push(format!(
            "| {} | {} | {} | {} | {states} | {transitions} | {storm_init:.9} | {ours_init:.9} | {diff:.2e} | {export_s:.1} | {ours_s:.2} | {build:.1} | {checked:.1} | {} |",
            case.name, case.cells, case.gridding, case.note, if ok { "ok" } else { "FAIL" }
        ));
    }
    let mut md = String::from(
        "| case | cells | gridding | model | states | transitions | Storm Pmax(init) | ours (init) | max abs diff (all cells) | export s | our synth s | Storm build s | Storm check s | verdict |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for r in &rows {
        md.push_str(r);
        md.push('\n');
    }
    md.push_str(&format!(
        "\nStorm: stormpy 2.0.0, sound value iteration, absolute precision 1e-10. Ours: lower-bound value iteration to a residual of 1e-14. Total wall time {:.0} s.\n",
        start.elapsed().as_secs_f64()
    ));
    std::fs::write(dir.join("summary.md"), &md)
        .map_err(|e| XtaskError::Failed(format!("writing summary: {e}")))?;
    println!("{md}");
    if failures.is_empty() { Ok(()) } else { Err(XtaskError::Failed(failures.join("\n"))) }
}
