//! `cargo xtask fuzz`: bounded runs of the cargo-fuzz targets in `fuzz/`.
//!
//! Installs cargo-fuzz when it is missing. The stable toolchain is used with
//! `RUSTC_BOOTSTRAP=1` (cargo-fuzz passes `-Z` flags) and no sanitizer, so the targets find
//! panics and aborts, not memory errors (the project has no unsafe code in the fuzzed paths).
//! Every run is bounded the way the tool must be on bad input: an input that runs longer than
//! 10 s (`-timeout=10`) or makes the process's memory exceed 2 GiB (`-rss_limit_mb=2048`) is
//! a failure like a crash. Each run's statistics (executions per
//! second, peak memory, corpus size) are printed at the end.
//!
//! Targets: `scltl` (formula parser and DFA construction), `modelfile` (the model-file
//! loader), `saved` (the saved-controller loaders, from an archive of the folder's files),
//! `checkpoint` (the checkpoint decoder and its content check) and `cli` (the command line's
//! argument parser and the checks before any work).

use std::process::Command;

use crate::{Result, XtaskError, root, run_step};

const TARGETS: [&str; 6] = ["scltl", "modelfile", "saved", "checkpoint", "cli", "expr"];

/// Runs each target for the given number of seconds.
pub(crate) fn run(args: &[String]) -> Result {
    let mut seconds: u64 = 60;
    let mut targets: Vec<String> = Vec::new();
    let mut it = args.iter();
    while let Some(a) = it.next() {
        match a.as_str() {
            "--seconds" => {
                let v =
                    it.next().ok_or_else(|| XtaskError::Usage("--seconds needs a value".into()))?;
                seconds = v.parse().ok().filter(|s| *s > 0).ok_or_else(|| {
                    XtaskError::Usage(format!("--seconds: '{v}' is not a positive integer"))
                })?;
            }
            t if TARGETS.contains(&t) => targets.push(t.to_string()),
            other => {
                return Err(XtaskError::Usage(format!(
                    "fuzz: unknown option or target '{other}' (targets: {})",
                    TARGETS.join(", ")
                )));
            }
        }
    }
    if targets.is_empty() {
        targets = TARGETS.iter().map(|t| t.to_string()).collect();
    }
    let have = Command::new("cargo")
        .args(["fuzz", "--version"])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false);
    if !have {
        run_step(
            "install cargo-fuzz",
            Command::new("cargo").args(["install", "cargo-fuzz", "--locked"]),
        )?;
    }
    let fuzz_dir = root().join("fuzz");
    for t in &targets {
        let corpus = fuzz_dir.join("corpus").join(t);
        std::fs::create_dir_all(&corpus)
            .map_err(|e| XtaskError::Failed(format!("{}: {e}", corpus.display())))?;
        let seeds = fuzz_dir.join("seeds").join(t);
        let mut cmd = Command::new("cargo");
        cmd.current_dir(&fuzz_dir)
            .env("RUSTC_BOOTSTRAP", "1")
            .args(["fuzz", "run", "--sanitizer", "none", t])
            .arg(&corpus);
        if seeds.is_dir() {
            cmd.arg(&seeds);
        }
        cmd.args([
            "--",
            &format!("-max_total_time={seconds}"),
            "-timeout=10",
            "-rss_limit_mb=2048",
            "-print_final_stats=1",
        ]);
        run_step(&format!("fuzz {t} for {seconds} s"), &mut cmd)?;
        let n = std::fs::read_dir(&corpus).map(|d| d.count()).unwrap_or(0);
        eprintln!("xtask: fuzz {t}: corpus now {n} inputs");
    }
    Ok(())
}
