//! Argument parsers and error plumbing shared by the subcommands.

use std::fmt;

use crate::conventions::{DiscardRule, NoiseReading};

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

/// `--gridding` of a model-file or scenario run, parsed (`exact` or `compatible`).
pub fn parse_gridding_arg(
    text: Option<&str>,
) -> anyhow::Result<Option<crate::modelfile::GriddingMode>> {
    text.map(|g| {
        crate::modelfile::pipeline::parse_gridding(g)
            .map_err(|e| bad_input(format!("--gridding: {e}")))
    })
    .transpose()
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

/// A comma-separated list of positive integers (grid cell counts per axis).
pub fn parse_count_list(s: &str) -> Result<Vec<usize>, String> {
    s.split(',')
        .map(|p| {
            let p = p.trim();
            match p.parse::<usize>() {
                Ok(0) => Err(format!("cell count 0 in '{s}': every axis needs at least one cell")),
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

/// A non-negative finite number (ε).
pub fn parse_nonnegative(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v >= 0.0 => Ok(v),
        _ => Err(format!("'{s}' is not a finite number ≥ 0")),
    }
}
