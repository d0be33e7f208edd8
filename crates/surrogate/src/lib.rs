//! # surrogate: the command line
//!
//! One module per subcommand; flags are parsed with clap, results printed as text or one JSON
//! object, long syntheses show progress bars ([`progress`]). The work itself is the
//! `pipeline` crate's (model files), the `scenarios` crate's (the case studies) and the
//! `report` crate's (the reproduction's files); no crate depends on this one.
//!
//! Contract: flags and JSON keys named by the issues are public; they are added to, never
//! renamed. Every subcommand exits with code 2 and a one-line message on bad input, and 1 on
//! a failure that is not the user's input (e.g. a file that cannot be written).
//!
//! No panic escapes [`main`]: a panic is a bug, and the panic hook prints one line
//! (`surrogate: internal error: panicked at FILE:LINE:COL: message`) for the first panic of
//! the process and nothing for later ones (so that a bug met by every worker thread is not
//! reported thousands of times), and the command exits with code [`EXIT_INTERNAL`] (70, as
//! `EX_SOFTWARE` of sysexits). `SURROGATE_TEST_PANIC=main|workers` makes a command panic on
//! purpose (in the main thread, or in every worker thread), for the test of this mapping.

use clap::{Parser, Subcommand};

pub mod aware;
pub mod check;
pub mod common;
pub mod contract;
pub mod delta3;
pub mod deltas;
pub mod export;
pub mod progress;
pub mod reproduce;
pub mod simulate;
pub mod synth;

pub use common::{BadInput, bad_input};

/// Formal controller synthesis through contract-based probabilistic surrogates.
#[derive(Debug, Parser)]
#[command(name = "surrogate", version, about, long_about = None)]
pub struct Cli {
    /// Worker threads (default: all cores). Results do not depend on it.
    #[arg(long, global = true, value_parser = common::parse_threads, allow_hyphen_values = true)]
    pub threads: Option<usize>,
    /// The subcommand.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Closed-loop Monte Carlo of a scenario's concrete system.
    Simulate(simulate::Args),
    /// Robust synthesis on a scenario's abstraction.
    Synth(synth::Args),
    /// The gridding relation (ε₃, δ₃) of a scenario's grid abstraction.
    Delta3(delta3::Args),
    /// The behavioural inclusion, δ₁ and δ₂ of a scenario.
    Deltas(deltas::Args),
    /// Export a scenario's finite abstraction (Storm DRN).
    Export(export::Args),
    /// Check a model file: grid, memory, DFA, labels, the relations it allows.
    Check(check::Args),
    /// Situational awareness (Theorem 3): p* = Σ P_i p_i over the situations of a file.
    Aware(aware::Args),
    /// The paper's case study end to end (report, JSON, figures, manifest).
    Reproduce(reproduce::Args),
}

/// The exit code of an internal error (a caught panic).
pub const EXIT_INTERNAL: i32 = 70;

/// Installs the one-line panic hook (module docs).
pub fn install_panic_hook() {
    use std::sync::atomic::{AtomicBool, Ordering};
    static REPORTED: AtomicBool = AtomicBool::new(false);
    std::panic::set_hook(Box::new(|info| {
        if REPORTED.swap(true, Ordering::SeqCst) {
            return;
        }
        let location = info.location().map_or_else(
            || "an unknown place".to_string(),
            |l| format!("{}:{}:{}", l.file(), l.line(), l.column()),
        );
        let payload = info.payload();
        let message = payload
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| payload.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "(no message)".into());
        common::print_error_line(&format!(
            "internal error: panicked at {location}: {message} (a bug of surrogate; please report it with the command line)"
        ));
    }));
}

/// Parses the command line, runs it and returns the process exit code; a panic anywhere
/// in the command is caught and mapped to [`EXIT_INTERNAL`] with one line on stderr.
pub fn main() -> i32 {
    install_panic_hook();
    std::panic::catch_unwind(run_cli).unwrap_or(EXIT_INTERNAL)
}

/// A deliberate panic for the test of the panic mapping (`SURROGATE_TEST_PANIC`).
fn injected_panic() {
    match std::env::var("SURROGATE_TEST_PANIC").as_deref() {
        Ok("main") => panic!("injected panic (SURROGATE_TEST_PANIC=main)"),
        Ok("workers") => {
            use rayon::prelude::*;
            let n = rayon::current_num_threads() * 64;
            (0..n).into_par_iter().for_each(|i| {
                if i < n {
                    panic!("injected panic in a worker (SURROGATE_TEST_PANIC=workers)");
                }
            });
        }
        _ => {}
    }
}

fn run_cli() -> i32 {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => {
            use clap::error::ErrorKind;
            return match e.kind() {
                ErrorKind::DisplayHelp
                | ErrorKind::DisplayVersion
                | ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand => {
                    let _ = e.print();
                    if e.kind() == ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand {
                        2
                    } else {
                        0
                    }
                }
                _ => {
                    common::print_error_line(&e.to_string());
                    2
                }
            };
        }
    };
    if let Some(threads) = cli.threads {
        // A second initialisation can only fail if a pool exists already; keep it then.
        let _ = rayon::ThreadPoolBuilder::new().num_threads(threads).build_global();
    }
    injected_panic();
    let result = match cli.command {
        Command::Simulate(args) => simulate::run(args),
        Command::Synth(args) => synth::run(args),
        Command::Delta3(args) => delta3::run(args),
        Command::Deltas(args) => deltas::run(args),
        Command::Export(args) => export::run(args),
        Command::Check(args) => check::run(args),
        Command::Aware(args) => aware::run(args),
        Command::Reproduce(args) => reproduce::run(args),
    };
    match result {
        Ok(()) => 0,
        Err(e) => {
            common::print_error_line(&format!("error: {e:#}"));
            if common::is_input_error(&e) { 2 } else { 1 }
        }
    }
}
