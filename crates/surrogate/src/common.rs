//! Argument parsers and error plumbing shared by the subcommands.

use std::fmt;

use pipeline::{Gridding, InputError, ModelFileError, PipelineError};
use scenarios::conventions::{DiscardRule, NoiseReading};

/// Marks an error as the user's input (exit code 2).
#[derive(Debug)]
pub struct BadInput(pub String);

impl fmt::Display for BadInput {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for BadInput {}

/// An `anyhow::Error` that exits with code 2.
pub fn bad_input(message: impl Into<String>) -> anyhow::Error {
    anyhow::Error::new(BadInput(message.into()))
}

/// Whether an error is the user's input (exit code 2): this crate's [`BadInput`], or an
/// input error of the libraries ([`pipeline::InputError`], a model file's error).
pub fn is_input_error(e: &anyhow::Error) -> bool {
    e.chain().any(|c| {
        c.is::<BadInput>()
            || c.is::<InputError>()
            || c.is::<ModelFileError>()
            || c.downcast_ref::<PipelineError>().is_some_and(PipelineError::is_input)
    })
}

/// `--gridding`, parsed (`exact` or `compatible`).
pub fn parse_gridding(text: &str) -> anyhow::Result<Gridding> {
    Gridding::parse(text).map_err(|e| bad_input(format!("--gridding: {e}")))
}

/// `--gridding` of a model-file or scenario run when given.
pub fn parse_gridding_arg(text: Option<&str>) -> anyhow::Result<Option<Gridding>> {
    text.map(parse_gridding).transpose()
}

/// Refuses `--reading` for a model file (the file names its own noise convention).
pub fn refuse_reading_for_model_file(reading: Option<&NoiseReading>) -> anyhow::Result<()> {
    match reading {
        Some(_) => Err(bad_input(
            "--reading: applies to the intersection case study; model files name their noise convention",
        )),
        None => Ok(()),
    }
}

/// Prints `surrogate: <message>` on one line to stderr.
pub fn print_error_line(message: &str) {
    let one_line: String = message
        .lines()
        .map(str::trim)
        .filter(|l| {
            !l.is_empty() && !l.starts_with("Usage:") && !l.starts_with("For more information")
        })
        .collect::<Vec<_>>()
        .join(" ");
    #[allow(clippy::print_stderr)]
    {
        eprintln!("surrogate: {one_line}");
    }
}

/// Prints a line to stdout (the one place the binary writes results).
pub fn out(line: impl AsRef<str>) {
    #[allow(clippy::print_stdout)]
    {
        println!("{}", line.as_ref());
    }
}

/// Cells per grid axis (`a,b,c,d`). An alias, so that clap's derive treats the parsed list as
/// one value rather than as repeated occurrences.
pub type CellCounts = Vec<usize>;

/// The most worker threads `--threads` accepts (each reserves a stack; more threads than
/// this cannot make a run faster on any machine this tool targets).
pub const MAX_THREADS: usize = 1024;

pub use pipeline::limits::{MAX_HORIZON, MAX_SIMULATED_STEPS, MAX_SWEEPS};

/// Points per axis of the δ₂ grid of `surrogate deltas --grid` (N² evaluations).
pub const MAX_DELTA2_GRID: usize = 4096;

/// `--threads`: 1 to [`MAX_THREADS`].
pub fn parse_threads(s: &str) -> Result<usize, String> {
    let n = parse_positive_usize(s)?;
    if n > MAX_THREADS {
        let cores = std::thread::available_parallelism().map_or(1, |c| c.get());
        return Err(format!(
            "{n} worker threads exceed the cap of {MAX_THREADS} (each reserves a stack of about 2 MiB, {} MiB in all; this machine has {cores} cores)",
            n.saturating_mul(2)
        ));
    }
    Ok(n)
}

/// A sweep count: 1 to [`MAX_SWEEPS`].
pub fn parse_sweeps(s: &str) -> Result<usize, String> {
    let n = parse_positive_usize(s)?;
    if n > MAX_SWEEPS {
        return Err(format!("{n} sweeps exceed the cap of {MAX_SWEEPS}"));
    }
    Ok(n)
}

/// A horizon: 1 to [`MAX_HORIZON`].
pub fn parse_horizon(s: &str) -> Result<usize, String> {
    let n = parse_positive_usize(s)?;
    if n > MAX_HORIZON {
        return Err(format!("{n} steps exceed the cap of {MAX_HORIZON}"));
    }
    Ok(n)
}

/// Refuses a Monte-Carlo run before anything is allocated ([`pipeline::limits::check_monte_carlo`]).
pub fn check_monte_carlo(
    runs: u64,
    horizon: usize,
    memory_limit_gib: f64,
    runs_from: &str,
    horizon_from: &str,
) -> anyhow::Result<()> {
    Ok(pipeline::limits::check_monte_carlo(
        runs,
        horizon,
        memory_limit_gib,
        runs_from,
        horizon_from,
    )?)
}

/// `usize ≥ 1`.
pub fn parse_positive_usize(s: &str) -> Result<usize, String> {
    match s.parse::<usize>() {
        Ok(0) => Err("must be at least 1, got 0".into()),
        Ok(n) => Ok(n),
        Err(_) => Err(format!("'{s}' is not a positive integer")),
    }
}

/// `u64 ≥ 1`.
pub fn parse_positive_u64(s: &str) -> Result<u64, String> {
    match s.parse::<u64>() {
        Ok(0) => Err("must be at least 1, got 0".into()),
        Ok(n) => Ok(n),
        Err(_) => Err(format!("'{s}' is not a positive integer")),
    }
}

/// A finite `f64`.
pub fn parse_finite(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        _ => Err(format!("'{s}' is not a finite number")),
    }
}

/// A comma-separated list of finite numbers.
pub fn parse_number_list(s: &str) -> Result<Vec<f64>, String> {
    s.split(',')
        .map(|p| {
            let p = p.trim();
            p.parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| format!("'{p}' in '{s}' is not a finite number"))
        })
        .collect()
}

/// A comma-separated list of positive integers (grid cell counts per axis, each at most
/// 4294967295; their product is checked against the memory limit where it is used).
pub fn parse_count_list(s: &str) -> Result<Vec<usize>, String> {
    s.split(',')
        .map(|p| {
            let p = p.trim();
            match p.parse::<usize>() {
                Ok(0) => Err(format!("cell count 0 in '{s}': every axis needs at least one cell")),
                Ok(n) if n > u32::MAX as usize => {
                    Err(format!("cell count {n} in '{s}' exceeds 4294967295"))
                }
                Ok(n) => Ok(n),
                Err(_) => Err(format!("'{p}' in '{s}' is not a positive integer")),
            }
        })
        .collect()
}

/// The noise reading.
pub fn parse_reading(s: &str) -> Result<NoiseReading, String> {
    s.parse()
}

/// The discard rule.
pub fn parse_discard(s: &str) -> Result<DiscardRule, String> {
    s.parse()
}

/// A probability in [0, 1].
pub fn parse_probability(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if (0.0..=1.0).contains(&v) => Ok(v),
        _ => Err(format!("'{s}' is not a number in [0, 1]")),
    }
}

/// A memory limit in GiB: a finite number ≥ 0 (at most 1 PiB).
pub fn parse_gib(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && (0.0..=1024.0 * 1024.0).contains(&v) => Ok(v),
        _ => Err(format!("'{s}' is not a number of GiB in [0, 1048576]")),
    }
}

/// `--precision`: `f64` or `f32` (exactly).
pub fn parse_precision(s: &str) -> Result<gmdp_core::Precision, String> {
    gmdp_core::Precision::parse(s).ok_or_else(|| format!("'{s}' is not a precision (f64 or f32)"))
}

/// A non-negative finite number (ε).
pub fn parse_nonnegative(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v >= 0.0 => Ok(v),
        _ => Err(format!("'{s}' is not a finite number ≥ 0")),
    }
}
