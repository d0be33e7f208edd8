//! The caps of counts that size a run, shared by model files and the command line (a count
//! beyond its cap is refused before anything is allocated; docs/model-files.md, "Limits").

/// The most sweeps a run may ask for (`--sweeps`, `--max-sweeps`, `--checkpoint-every`, the
/// model file's `synthesis.max_sweeps` / `fixed_sweeps`); a checkpoint claiming more is
/// implausible and refused.
pub const MAX_SWEEPS: usize = 100_000_000;

/// The longest Monte-Carlo episode (`--horizon`, `simulation.horizon`).
pub const MAX_HORIZON: usize = 1_000_000_000;

/// The most simulated steps (runs × horizon) of one Monte-Carlo call: at about 10⁷ steps per
/// second and thread, more is hours of computation.
pub const MAX_SIMULATED_STEPS: u128 = 10_000_000_000;

/// Refuses a Monte-Carlo run before anything is allocated when its outcomes would not fit
/// in `memory_limit_gib` (one [`gmdp_core::Outcome`] is kept per episode) or it would
/// simulate more than [`MAX_SIMULATED_STEPS`] steps; `runs_from` and `horizon_from` name
/// where the numbers came from (a flag or the model file's field, as the error's setting).
pub fn check_monte_carlo(
    runs: u64,
    horizon: usize,
    memory_limit_gib: f64,
    runs_from: &str,
    horizon_from: &str,
) -> Result<(), crate::InputError> {
    let per_run = std::mem::size_of::<gmdp_core::Outcome>() as u128;
    let bytes = runs as u128 * per_run;
    let limit = (memory_limit_gib * (1u64 << 30) as f64) as u128;
    if bytes > limit {
        return Err(crate::InputError::setting(
            format!("{runs_from} {runs}"),
            format!(
                "the outcomes need about {bytes} bytes ({:.1} GiB, {per_run} bytes per run), over the memory limit of {limit} bytes; refused before allocating (lower the runs or raise --memory-limit-gib)",
                bytes as f64 / (1u64 << 30) as f64
            ),
        ));
    }
    let steps = runs as u128 * horizon as u128;
    if steps > MAX_SIMULATED_STEPS {
        return Err(crate::InputError::setting(
            format!("{runs_from} {runs} × {horizon_from} {horizon}"),
            format!(
                "{steps} simulated steps exceed the cap of {MAX_SIMULATED_STEPS} (at about 10⁷ steps per second and thread that is hours); lower the runs or the horizon"
            ),
        ));
    }
    Ok(())
}
