//! A one-dimensional gMDP (x⁺ = 0.9 x + 0.5 u + w) and a seeded Monte Carlo of a
//! reach-avoid specification under a constant input.
//!
//! `cargo run -p gmdp-core --example monte_carlo` (run by `cargo xtask ci`).

#![allow(clippy::print_stdout)]

use gmdp_core::{
    AxisBox, ConstController, Covariance, Gmdp, LinearDynamics, McConfig, Noise, Par, ParamChoice,
    ReachAvoid, run_monte_carlo,
};
use nalgebra::DMatrix;
use std::sync::Arc;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    // x⁺ = 0.9 x + 0.5 u + w,  w ~ N(0, 1) (given as a variance).
    let dynamics = LinearDynamics::new(DMatrix::from_element(1, 1, 0.9))?
        .with_input(DMatrix::from_element(1, 1, 0.5))?;
    let model = Gmdp::builder(
        "carpark1d",
        Arc::new(dynamics),
        Noise::Gaussian(Covariance::from_variances(&[1.0])?),
    )
    .state_space(AxisBox::new(vec![-10.0], vec![10.0])?)
    .input_space(AxisBox::new(vec![-1.0], vec![1.0])?)
    .build()?;
    let spec = ReachAvoid {
        target: AxisBox::new(vec![4.75], vec![6.0])?,
        avoid: vec![AxisBox::new(vec![6.0], vec![10.0])?],
        safe: Some(model.state_space().clone()),
    };
    let config = McConfig {
        runs: 100,
        seed: 1,
        horizon: 50,
        par: Par::Seq,
        params: ParamChoice::Fixed(vec![]),
    };
    let summary =
        run_monte_carlo(&model, &[0.0], &ConstController(vec![1.0]), &spec, None, &config)?;
    assert_eq!(summary.success + summary.failure, 100);
    println!(
        "carpark1d, constant input 1, {} runs: {} satisfied, {} failed",
        config.runs, summary.success, summary.failure
    );
    Ok(())
}
