//! A linear model file (TOML, format 1; docs/model-files.md) from text to its guaranteed
//! lower bound: parse and validate it once, resolve its settings, run the generic chain.
//!
//! `cargo run -p pipeline --example model_file` (run by `cargo xtask ci`).

#![allow(clippy::print_stdout)]

use abstraction::MemoryLimit;
use pipeline::linear::{self, Overrides, Settings};
use pipeline::modelfile::ModelFile;

fn main() -> Result<(), pipeline::PipelineError> {
    let text = r#"
    format = 1
    name = "rail"
    [model]
    kind = "linear"
    A = [[0.9]]
    B = [[0.5]]
    state_space = [[-10.0, 10.0]]
    input_space = [[-1.0, 1.0]]
    [model.noise]
    std_devs = [0.5]
    [regions]
    goal = [[4.0, 6.0]]
    [spec]
    formula = "F goal"
    [abstraction]
    cells = [200]
    inputs_per_axis = [3]
    [relation]
    epsilon = 0.1
    delta = "computed"
    [[initial_states]]
    name = "start"
    state = [0.0]
    "#;
    let file = ModelFile::parse(text, "rail.toml")?;
    let settings = Settings::resolve(&file, &Overrides::default())?;
    let run = linear::run(&file, settings, MemoryLimit::gib(1.0), &mut synth::NoObserver, None)?;
    let p = run.initial[0].best_in_eps.expect("a related cell").value;
    assert!(p > 0.0 && p <= 1.0 && run.settings.guarantee());
    println!(
        "{}: P(F goal) ≥ {p:.4} from {:?}, guarantee: {}",
        file.name,
        file.initial_states[0].1,
        run.settings.guarantee()
    );
    Ok(())
}
