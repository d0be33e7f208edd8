//! Theorem 1 from its premises (a behavioural-inclusion certificate and an antecedent
//! sub-simulation relation) to the consequent on A × E, and Theorem 3 (situational awareness).
//!
//! `cargo run -p agc --example contract` (run by `cargo xtask ci`).

#![allow(clippy::print_stdout)]

use agc::{ProxyContract, Situation, situational_awareness};
use gmdp_core::dynamics::Dims;
use gmdp_core::{
    AmbiguitySet, AxisBox, Covariance, Expr, ExprAdversaryFamily, ExprDynamics, Gmdp,
    LinearDynamics, Noise, OutputMap,
};
use nalgebra::DMatrix;
use relations::{
    InclusionConfig, InclusionProblem, PartialMor, Projection, UniformSsr, check_inclusion,
};
use std::sync::Arc;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    // Agent A = (ξ, v) with ξ⁺ = 0.5 ξ, v⁺ = v + u; reduced A_r = (v).
    let a = LinearDynamics::new(DMatrix::from_row_slice(2, 2, &[0.5, 0.0, 0.0, 1.0]))?
        .with_input(DMatrix::from_row_slice(2, 1, &[0.0, 1.0]))?;
    let agent =
        Gmdp::builder("A", Arc::new(a), Noise::Gaussian(Covariance::from_variances(&[1e-4, 0.1])?))
            .state_space(AxisBox::new(vec![-0.1, 0.0], vec![0.1, 3.0])?)
            .input_space(AxisBox::new(vec![-1.0], vec![1.0])?)
            .output(OutputMap::select(2, &[1]))
            .build()?;
    let ar = LinearDynamics::new(DMatrix::from_element(1, 1, 1.0))?
        .with_input(DMatrix::from_element(1, 1, 1.0))?;
    let reduced =
        Gmdp::builder("A_r", Arc::new(ar), Noise::Gaussian(Covariance::from_variances(&[0.1])?))
            .state_space(AxisBox::new(vec![0.0], vec![3.0])?)
            .input_space(AxisBox::new(vec![-1.0], vec![1.0])?)
            .build()?;
    let f = Projection::new("F", 2, vec![1])?;
    let mor = PartialMor::new(&agent, &reduced, &f)?;

    // Environment E = (a, s) with s⁺ = s + cos(a); simulator S = (s) with s⁺ = s + d, d = cos(η).
    let (ang, s) = (Expr::state(0), Expr::state(1));
    let dims = Dims { state: 2, input: 0, observation: 2, disturbance: 0, param: 0 };
    let env = Gmdp::builder(
        "E",
        Arc::new(ExprDynamics::new("E", dims, vec![0.5 * &ang, &s + ang.cos()])?),
        Noise::Gaussian(Covariance::from_variances(&[0.01, 0.1])?),
    )
    .state_space(AxisBox::new(vec![-0.1, 0.0], vec![0.1, 5.0])?)
    .output(OutputMap::select(2, &[1]))
    .build()?;
    let sd = LinearDynamics::new(DMatrix::from_element(1, 1, 1.0))?
        .with_observation(DMatrix::zeros(1, 1))?
        .with_disturbance(DMatrix::from_element(1, 1, 1.0))?;
    let sim =
        Gmdp::builder("S", Arc::new(sd), Noise::Gaussian(Covariance::from_variances(&[0.1])?))
            .state_space(AxisBox::new(vec![0.0], vec![5.0])?)
            .build()?;
    let family = ExprAdversaryFamily::new("cos η", 1, 1, 1, vec![Expr::hidden(0).cos()])?;
    let set = AmbiguitySet::new(Arc::new(family), AxisBox::new(vec![-0.1], vec![0.1])?)?;
    let p = Projection::new("P", 2, vec![1])?;
    let witness = [Expr::state(0)];
    let problem = InclusionProblem {
        concrete: &env,
        observation_space: Some(agent.state_space()),
        simulator: &sim,
        ambiguity: &set,
        state_map: &p,
        observation_map: &f,
        witness: &witness,
    };
    let certificate = check_inclusion(
        &problem,
        &InclusionConfig { max_boxes: 1024, search_samples: 16, seed: 0 },
    )?
    .into_certificate()
    .expect("S(N) includes E");

    // Theorem 1: the premises in, the consequent on A × E out.
    let antecedent = UniformSsr::from_agent_reduction(&mor, &sim, &set)?;
    let contract = ProxyContract::new(certificate, antecedent)?;
    let consequent = contract.consequent();
    assert_eq!(consequent.epsilon(), 0.0);
    assert_eq!(contract.relation_b().contains(&[1.0, 2.0], &[0.05, 1.0, 0.02, 2.0]), Some(true));

    // Theorem 3.
    let p_star = situational_awareness(&[
        Situation { probability: 0.7, p_robust: 0.58 },
        Situation { probability: 0.3, p_robust: 0.19 },
    ])?;
    assert!((p_star - (0.7 * 0.58 + 0.3 * 0.19)).abs() < 1e-15);
    println!("consequent on A × E: ε = {}; Theorem 3: p* = {p_star:.4}", consequent.epsilon(),);
    Ok(())
}
