//! The paper's intersection case study as data: the behavioural inclusion `S(N) ⊒ E`
//! (Definition 3) proved on its region of validity, δ₁ of the agent reduction (Proposition 1)
//! per gridded input, and the tutorials' model files the crate ships.
//!
//! `cargo run -p scenarios --example intersection` (run by `cargo xtask ci`).

#![allow(clippy::print_stdout)]

use pipeline::ModelFile;
use scenarios::intersection::deltas::{InclusionSetup, delta1_per_input};
use scenarios::{Intersection, NoiseReading, ScenarioName};

fn main() -> anyhow::Result<()> {
    for reading in [NoiseReading::Variance, NoiseReading::StdDev] {
        let case = Intersection::builtin(reading);
        let verdict = InclusionSetup::new(&case)?.check()?;
        let rows = delta1_per_input(&case)?;
        let delta1 = rows.iter().map(|r| r.delta1).fold(0.0, f64::max);
        println!(
            "{} reading: S(N) ⊒ E {}, δ₁ ≤ {delta1:.3e} over {} inputs",
            reading.as_str(),
            if verdict.holds() { "holds" } else { "is refuted" },
            rows.len()
        );
        anyhow::ensure!(verdict.holds(), "the case study's inclusion must hold");
    }
    for name in ScenarioName::ALL {
        if let Some((path, text)) = name.model_file() {
            let file = ModelFile::parse(text, path)?;
            println!("{}: {path} ({})", name.as_str(), file.name);
        }
    }
    Ok(())
}
