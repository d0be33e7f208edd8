//! Fuzz target: the command line's argument parser and its value parsers never panic. The
//! input is the argument list, split at NUL bytes; a parsed command line goes through the
//! checks that run before any work (flag words, the Monte-Carlo estimate).
#![no_main]

use clap::Parser;
use libfuzzer_sys::fuzz_target;
use surrogate::{Cli, Command, common, synth};

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    if text.len() > 4096 {
        return;
    }
    let args = std::iter::once("surrogate").chain(text.split('\0'));
    let Ok(cli) = Cli::try_parse_from(args) else { return };
    match &cli.command {
        Command::Synth(a) => {
            if let Some(d) = &a.delta {
                let _ = synth::parse_delta(d);
            }
            if let Some(i) = &a.initial {
                let _ = synth::parse_initial(i);
            }
            let _ = common::parse_gridding_arg(a.gridding.as_deref());
        }
        Command::Simulate(a) => {
            let _ = common::check_monte_carlo(
                a.runs.unwrap_or(1000),
                a.horizon.unwrap_or(200),
                a.memory_limit_gib,
                "--runs",
                "--horizon",
            );
            let _ = common::parse_gridding_arg(a.gridding.as_deref());
            if let Some(c) = a.controller.as_deref().and_then(|c| c.strip_prefix("const:")) {
                let _ = common::parse_number_list(c);
            }
        }
        _ => {}
    }
    let _ = format!("{cli:?}");
});
