//! `cargo xtask`: the project's automation (CI, the main reproduction job, benchmarks, Storm).
//!
//! xtask links no workspace crate: it shells out to cargo (through `$CARGO`) and to the
//! `surrogate` binary, so it compiles in seconds.

// A terminal tool: its progress and its errors go to stdout/stderr by design.
#![allow(clippy::print_stdout, clippy::print_stderr)]

use std::env;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode};

mod bench;
mod fuzz;
mod mpi;
mod python;
mod storm;
mod tidy;

const USAGE: &str = "\
usage: cargo xtask <command> [options]

commands:
  ci                      fmt --check, clippy -D warnings, the tests, the examples, the docs
  reproduce [--full] [--name NAME] [--force] [--quiet] [--threads N]
                          the paper's case study end to end into results/<name>/
  storm-check [--quick]   compare our maximal reachability with Storm's (creates a Python venv)
  python-test [--python PYTHON] [-- PYTEST_ARGS...]
                          build the Python package into target/python-venv and run its pytest
                          suite (numbers compared with the CLI's --json bit for bit)
  mpi-check [--cells a,b,c,d]
                          `synth --distributed` under mpirun -np 2 and 4 against one process,
                          byte for byte, and the kill test (installs OpenMPI when missing)
  bench [--vs-storm] [--full] [--no-criterion] [--storm-only] [--scaling-max N] [--out DIR]
        [--mpi [--mpi-cells a,b,c,d] [--mpi-sweeps N]]
                          criterion suites and large runs into bench/results.{json,md}
  fuzz [--seconds N] [TARGET...]
                          run the cargo-fuzz targets (scltl, modelfile, saved, checkpoint,
                          cli) for N seconds each (10 s and 2 GiB per input at most)
  help                    this text
";

fn main() -> ExitCode {
    let args: Vec<String> = env::args().skip(1).collect();
    let Some((cmd, rest)) = args.split_first() else {
        eprint!("{USAGE}");
        return ExitCode::from(2);
    };
    // OpenBLAS (linked for clarabel's tiny SDPs only) starts a thread pool at load time that
    // spins on `sched_yield` for its first ~0.1 s and takes a core from rayon; measured on the
    // 100 × 100 car park: 0.078–0.105 s per solve with the pool, 0.078 s steadily without.
    // The children this process starts (surrogate, bench_large, the tests) inherit the setting.
    if env::var_os("OPENBLAS_NUM_THREADS").is_none() {
        // SAFETY: at the top of main, before this process starts any thread.
        unsafe { env::set_var("OPENBLAS_NUM_THREADS", "1") };
    }
    let result = match cmd.as_str() {
        "ci" => ci(rest),
        "reproduce" => reproduce(rest),
        "storm-check" => storm::run(rest),
        "python-test" => python::run(rest),
        "mpi-check" => mpi::check(rest),
        "bench" => bench::run(rest),
        "fuzz" => fuzz::run(rest),
        "help" | "--help" | "-h" => {
            print!("{USAGE}");
            Ok(())
        }
        other => Err(XtaskError::Usage(format!("unknown command '{other}'"))),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(XtaskError::Usage(msg)) => {
            eprintln!("xtask: {msg}");
            eprint!("{USAGE}");
            ExitCode::from(2)
        }
        Err(XtaskError::Failed(msg)) => {
            eprintln!("xtask: {msg}");
            ExitCode::FAILURE
        }
    }
}

/// Errors of xtask commands.
#[derive(Debug)]
pub(crate) enum XtaskError {
    /// Bad command line (exit 2).
    Usage(String),
    /// A step failed (exit 1).
    Failed(String),
}

pub(crate) type Result<T = ()> = std::result::Result<T, XtaskError>;

/// The workspace root.
pub(crate) fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("xtask lives in the workspace")
        .to_path_buf()
}

/// Where cargo puts the binaries it builds for us: `$CARGO_TARGET_DIR` when set, else
/// `target/` of the workspace.
pub(crate) fn target_dir() -> PathBuf {
    env::var_os("CARGO_TARGET_DIR")
        .map(PathBuf::from)
        .map(|p| if p.is_absolute() { p } else { root().join(p) })
        .unwrap_or_else(|| root().join("target"))
}

/// The cargo that runs us.
pub(crate) fn cargo() -> Command {
    let mut c = Command::new(env::var("CARGO").unwrap_or_else(|_| "cargo".into()));
    c.current_dir(root());
    c
}

/// Runs a command, failing with its description when it does not succeed.
pub(crate) fn run_step(what: &str, cmd: &mut Command) -> Result {
    eprintln!("xtask: {what}");
    let status =
        cmd.status().map_err(|e| XtaskError::Failed(format!("{what}: cannot start: {e}")))?;
    if status.success() {
        Ok(())
    } else {
        Err(XtaskError::Failed(format!("{what}: failed ({status})")))
    }
}

/// The Debian packages that provide the LAPACK clarabel's PSD cones link against.
pub(crate) const LAPACK_PACKAGES: [&str; 3] =
    ["libopenblas-dev", "liblapack-dev", "libgfortran-12-dev"];

/// Whether the system LAPACK that clarabel's SDP cones need is installed.
pub(crate) fn have_system_lapack() -> bool {
    let lib = ["/usr/lib/x86_64-linux-gnu", "/usr/lib/aarch64-linux-gnu", "/usr/lib"];
    let has = |name: &str| lib.iter().any(|d| Path::new(d).join(name).exists());
    has("libopenblas.so")
        && has("liblapack.so")
        && (has("libgfortran.so.5") || has("libgfortran.so"))
}

/// Makes sure the system LAPACK is there, installing the Debian packages when we are root and
/// apt-get exists. Returns the cargo arguments for the build: none (the default `sdp` feature,
/// the LMI route of δ₃) or `--no-default-features` (the sound norm-bound route), and says so.
pub(crate) fn scenario_features() -> Vec<String> {
    if have_system_lapack() {
        return Vec::new();
    }
    let is_root =
        Command::new("id").arg("-u").output().map(|o| o.stdout.starts_with(b"0")).unwrap_or(false);
    let has_apt = Path::new("/usr/bin/apt-get").exists();
    if is_root && has_apt {
        eprintln!(
            "xtask: installing {} (LAPACK for the SDP route of δ₃)",
            LAPACK_PACKAGES.join(" ")
        );
        let _ = Command::new("apt-get").args(["update", "-qq"]).status();
        let _ = Command::new("apt-get")
            .env("DEBIAN_FRONTEND", "noninteractive")
            .args(["install", "-y", "-qq"])
            .args(LAPACK_PACKAGES)
            .status();
        if have_system_lapack() {
            return Vec::new();
        }
    }
    eprintln!(
        "xtask: no system LAPACK ({}): building without the `sdp` feature; δ₃ comes from the \
         norm-bound route (sound, looser) and the reports say so",
        LAPACK_PACKAGES.join(" ")
    );
    vec!["--no-default-features".into()]
}

/// The example programs CI runs, one or more per library crate: `(package, example)`.
/// (`tidy` checks that every file under `crates/*/examples/` is listed.)
pub(crate) const EXAMPLES: [(&str, &str); 9] = [
    ("gmdp-core", "monte_carlo"),
    ("relations", "inclusion"),
    ("agc", "contract"),
    ("abstraction", "one_backup"),
    ("synth", "explicit_mdp"),
    ("pipeline", "model_file"),
    ("pipeline", "end_to_end"),
    ("scenarios", "intersection"),
    ("report", "heatmap"),
];

fn ci(args: &[String]) -> Result {
    if let Some(a) = args.first() {
        return Err(XtaskError::Usage(format!("ci takes no arguments, got '{a}'")));
    }
    run_step("cargo fmt --check", cargo().args(["fmt", "--all", "--", "--check"]))?;
    let features = scenario_features();
    run_step(
        "cargo clippy (warnings denied)",
        cargo()
            .args(["clippy", "--workspace", "--all-targets", "--locked"])
            .args(&features)
            .args(["--", "-D", "warnings"]),
    )?;
    run_step(
        "cargo test --workspace",
        cargo().args(["test", "--workspace", "--locked"]).args(&features),
    )?;
    // The kernels' unit and oracle tests once more on the portable routes (the first run
    // took the widest vector routes the CPU has; the route tests also call every supported
    // route directly, whatever the switches).
    run_step(
        "cargo test -p abstraction -p synth (portable routes: SURROGATE_NO_AVX512=1 SURROGATE_NO_AVX2=1)",
        cargo()
            .args(["test", "-p", "abstraction", "-p", "synth", "--locked", "--lib"])
            .args(&features)
            .env("SURROGATE_NO_AVX512", "1")
            .env("SURROGATE_NO_AVX2", "1"),
    )?;
    for (package, example) in EXAMPLES {
        run_step(
            &format!("cargo run -p {package} --example {example}"),
            cargo()
                .args(["run", "--quiet", "--locked", "-p", package, "--example", example])
                .args(&features),
        )?;
    }
    run_step(
        "cargo doc (warnings denied)",
        cargo()
            .args(["doc", "--workspace", "--no-deps", "--locked"])
            .env("RUSTDOCFLAGS", "-D warnings"),
    )?;
    Ok(())
}

fn reproduce(args: &[String]) -> Result {
    // Validate our own flags here; everything is forwarded to `surrogate reproduce`.
    let mut forwarded = Vec::new();
    let mut it = args.iter();
    while let Some(a) = it.next() {
        match a.as_str() {
            "--full" | "--force" | "--quiet" => forwarded.push(a.clone()),
            "--name" | "--threads" | "--seed" | "--runs" => {
                let v = it.next().ok_or_else(|| XtaskError::Usage(format!("{a} needs a value")))?;
                forwarded.push(a.clone());
                forwarded.push(v.clone());
            }
            other => return Err(XtaskError::Usage(format!("reproduce: unknown option '{other}'"))),
        }
    }
    let features = scenario_features();
    run_step(
        "build surrogate (release)",
        cargo()
            .args(["build", "--release", "--locked", "-p", "surrogate", "--bin", "surrogate"])
            .args(&features),
    )?;
    let bin = target_dir().join("release/surrogate");
    run_step(
        "surrogate reproduce",
        Command::new(bin)
            .current_dir(root())
            .arg("reproduce")
            .args(["--results", "results"])
            .args(&forwarded),
    )
}
