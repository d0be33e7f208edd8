//! Behavioural inclusion (Definition 3): a simulator with an adversary includes an
//! environment; shrinking the adversary's hidden set refutes it with a counterexample.
//!
//! `cargo run -p relations --example inclusion` (run by `cargo xtask ci`).

#![allow(clippy::print_stdout)]

use gmdp_core::dynamics::Dims;
use gmdp_core::{
    AmbiguitySet, AxisBox, Covariance, Expr, ExprAdversaryFamily, ExprDynamics, Gmdp,
    LinearDynamics, Noise, OutputMap,
};
use nalgebra::DMatrix;
use relations::Projection;
use relations::inclusion::{InclusionConfig, InclusionProblem, check_inclusion};
use std::sync::Arc;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    // E: angle a, position s;  s⁺ = s + cos(a),  a⁺ = a/2.
    let (a, s) = (Expr::state(0), Expr::state(1));
    let dims = Dims { state: 2, input: 0, observation: 0, disturbance: 0, param: 0 };
    let env = Gmdp::builder(
        "E",
        Arc::new(ExprDynamics::new("E", dims, vec![0.5 * &a, &s + a.cos()])?),
        Noise::Gaussian(Covariance::from_variances(&[0.01, 0.1])?),
    )
    .state_space(AxisBox::new(vec![-0.1, 0.0], vec![0.1, 5.0])?)
    .output(OutputMap::select(2, &[1]))
    .build()?;
    // S: position only, s⁺ = s + d with d = cos(η), η ∈ [−0.1, 0.1].
    let sim = Gmdp::builder(
        "S",
        Arc::new(
            LinearDynamics::new(DMatrix::from_element(1, 1, 1.0))?
                .with_disturbance(DMatrix::from_element(1, 1, 1.0))?,
        ),
        Noise::Gaussian(Covariance::from_variances(&[0.1])?),
    )
    .state_space(AxisBox::new(vec![0.0], vec![5.0])?)
    .build()?;
    let family = ExprAdversaryFamily::new("cos η", 1, 0, 1, vec![Expr::hidden(0).cos()])?;
    let set = AmbiguitySet::new(Arc::new(family), AxisBox::new(vec![-0.1], vec![0.1])?)?;
    let (p, f) = (Projection::new("P", 2, vec![1])?, Projection::identity(0));
    let witness = [Expr::state(0)]; // η* = a
    let problem = InclusionProblem {
        concrete: &env,
        observation_space: None,
        simulator: &sim,
        ambiguity: &set,
        state_map: &p,
        observation_map: &f,
        witness: &witness,
    };
    let verdict = check_inclusion(
        &problem,
        &InclusionConfig { max_boxes: 1024, search_samples: 32, seed: 0 },
    )?;
    assert!(verdict.holds());
    // Shrinking H refutes it: some angle cannot be produced.
    let smaller = set.with_hidden(AxisBox::new(vec![-0.05], vec![0.05])?)?;
    let problem = InclusionProblem { ambiguity: &smaller, ..problem };
    let verdict = check_inclusion(
        &problem,
        &InclusionConfig { max_boxes: 1024, search_samples: 32, seed: 0 },
    )?;
    assert!(verdict.counterexample().is_some_and(|c| c.refutation.is_some()));
    println!(
        "S(N) ⊒ E on the smaller hidden set: refuted ({})",
        verdict.counterexample().is_some()
    );
    Ok(())
}
