//! `cargo xtask python-test`: builds the Python package into a virtual environment and runs
//! its pytest suite.
//!
//! ```text
//! cargo xtask python-test [--python PYTHON] [-- PYTEST_ARGS...]
//! ```
//!
//! The virtual environment lives in `target/python-venv` (created on first use with
//! `python3.11 -m venv`, falling back to `python3`); PyPI `maturin` (the build backend),
//! `numpy` and `pytest` are installed into it, then `pip install ./python` builds the
//! extension module (release, into the same target directory as the workspace) and pytest
//! runs `python/tests` against the release `surrogate` binary (`SURROGATE_BIN`), whose
//! `--json` output the tests compare with the package's numbers bit for bit.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use crate::{Result, XtaskError, cargo, root, run_step, scenario_features, target_dir};

/// The build backend and the test tools (maturin pinned to the major version the package
/// supports; tqdm for the test of the default progress bar).
const TOOLS: &[&str] = &["maturin>=1.16,<2", "numpy", "pytest", "tqdm"];

fn ensure_venv(root: &Path, python: Option<&str>) -> Result<PathBuf> {
    let venv = root.join("target/python-venv");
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
        run_step(
            &format!("python-test: creating {} with {base}", venv.display()),
            Command::new(&base).args(["-m", "venv"]).arg(&venv),
        )?;
    }
    let has_tools = Command::new(&py)
        .args(["-c", "import maturin, numpy, pytest, tqdm"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !has_tools {
        run_step(
            &format!("python-test: pip install {}", TOOLS.join(" ")),
            Command::new(&py).args(["-m", "pip", "install", "--quiet"]).args(TOOLS),
        )?;
    }
    Ok(py)
}

/// `PATH` with the virtual environment's `bin` first (pip runs the `maturin` binary of the
/// build backend without activating the environment).
fn venv_path(py: &Path) -> std::ffi::OsString {
    let bin = py.parent().map(Path::to_path_buf).unwrap_or_default();
    let rest = std::env::var_os("PATH").unwrap_or_default();
    std::env::join_paths(std::iter::once(bin).chain(std::env::split_paths(&rest))).unwrap_or(rest)
}

/// Runs the check; `args` are the arguments after `python-test`.
pub(crate) fn run(args: &[String]) -> Result {
    let mut python = None;
    let mut pytest_args = Vec::new();
    let mut it = args.iter();
    while let Some(a) = it.next() {
        match a.as_str() {
            "--python" => {
                let v =
                    it.next().ok_or_else(|| XtaskError::Usage("--python needs a value".into()))?;
                python = Some(v.clone());
            }
            "--" => pytest_args.extend(it.by_ref().cloned()),
            other => {
                return Err(XtaskError::Usage(format!(
                    "python-test: unknown argument '{other}' (expected --python PYTHON, -- PYTEST_ARGS)"
                )));
            }
        }
    }
    let start = Instant::now();
    let root = root();
    let py = ensure_venv(&root, python.as_deref())?;
    // The package links the SDP route (default features): it needs the system LAPACK, which
    // `scenario_features` installs when it can (else it asks for `--no-default-features`).
    if !scenario_features().is_empty() {
        return Err(XtaskError::Failed(
            "python-test: the package is built with the default features (the SDP route of δ); install libopenblas-dev liblapack-dev libgfortran-12-dev first".into(),
        ));
    }
    run_step(
        "python-test: building surrogate (release, the reference of the comparisons)",
        cargo().args(["build", "--release", "--quiet", "-p", "surrogate", "--bin", "surrogate"]),
    )?;
    run_step(
        "python-test: pip install ./python (maturin, release)",
        Command::new(&py)
            .args([
                "-m",
                "pip",
                "install",
                "--quiet",
                "--no-build-isolation",
                "--force-reinstall",
                "--no-deps",
            ])
            .arg(root.join("python"))
            .env("CARGO_TARGET_DIR", target_dir())
            .env("PATH", venv_path(&py)),
    )?;
    run_step(
        "python-test: pytest python/tests",
        Command::new(&py)
            .args(["-m", "pytest", "-q"])
            .arg(root.join("python/tests"))
            .args(&pytest_args)
            .env("SURROGATE_BIN", target_dir().join("release/surrogate"))
            .current_dir(&root),
    )?;
    eprintln!("python-test: passed in {:.0} s", start.elapsed().as_secs_f64());
    Ok(())
}
