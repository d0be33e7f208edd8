//! Timings of the kernels the pipeline calls: Theorem 2's δ₂ bound over one grid cell (the
//! synthesis lifts δ₂ to every (v_A, v_S) cell with it), Proposition 1's δ₁ bound for one
//! input, and one behavioural-inclusion check.
//!
//! The models are shaped like the case study (4-D proxy offset with cos(β + Ψ), a 3-D agent
//! reduced to 2-D, a 3-D environment with a lateral angle) but built here, since only
//! `scenarios` knows the case study. Run: `cargo bench -p relations --bench relations`.

use std::hint::black_box;
use std::sync::Arc;

use criterion::{Criterion, criterion_group, criterion_main};
use gmdp_core::dynamics::Dims;
use gmdp_core::{
    AmbiguitySet, AxisBox, Covariance, DeltaField, Expr, ExprAdversaryFamily, ExprDynamics, Gmdp,
    LinearDynamics, Noise, OutputMap,
};
use nalgebra::DMatrix;
use relations::{
    AmbiguityCompensation, AmbiguityProblem, DeltaNorm, InclusionConfig, InclusionProblem,
    PartialMor, Projection, check_inclusion,
};

fn delta2_field() -> AmbiguityCompensation {
    let x = Expr::state;
    let (ta, te) = (Expr::param(0), Expr::param(1));
    let heading = (Expr::hidden(0) + Expr::hidden(1)).cos();
    let family = vec![
        &ta * x(0) + 0.5 * Expr::input(0),
        0.5 * x(0) + x(1),
        &te * x(2),
        x(3) + 0.5 * x(2) * heading,
    ];
    let nominal =
        vec![0.8 * x(0) + 0.5 * Expr::input(0), 0.5 * x(0) + x(1), 0.8 * x(2), x(3) + 0.5 * x(2)];
    let params = AxisBox::new(vec![0.79, 0.79], vec![0.81, 0.81]).unwrap();
    let hidden = AxisBox::new(vec![-0.05, -0.05], vec![0.05, 0.05]).unwrap();
    let space = AxisBox::new(vec![0.0, 0.0, 0.75, 0.0], vec![3.0, 3.5, 3.75, 5.5]).unwrap();
    let inputs = AxisBox::new(vec![-5.0], vec![5.0]).unwrap();
    let noise = Noise::Gaussian(Covariance::from_variances(&[0.2, 0.1, 0.2, 0.1]).unwrap());
    AmbiguityCompensation::new(
        &AmbiguityProblem {
            family: &family,
            nominal: &nominal,
            params: Some(&params),
            hidden: Some(&hidden),
            state_space: &space,
            input_space: Some(&inputs),
            nominal_noise: &noise,
            family_noise: &noise,
        },
        DeltaNorm::Mahalanobis,
    )
    .unwrap()
}

fn agents() -> (Gmdp, Gmdp) {
    #[rustfmt::skip]
    let a0 = DMatrix::from_row_slice(3, 3, &[0.2, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.5, 1.0]);
    let mut theta = DMatrix::zeros(3, 3);
    theta[(1, 1)] = 1.0;
    let full = LinearDynamics::new(a0)
        .unwrap()
        .with_param_term(theta)
        .unwrap()
        .with_input(DMatrix::from_row_slice(3, 1, &[0.001, 0.5, 0.0]))
        .unwrap();
    let full = Gmdp::builder(
        "A",
        Arc::new(full),
        Noise::Gaussian(Covariance::from_variances(&[1e-3, 0.2, 0.1]).unwrap()),
    )
    .state_space(AxisBox::new(vec![-0.05, 0.0, 0.0], vec![0.05, 3.0, 3.5]).unwrap())
    .input_space(AxisBox::new(vec![-5.0], vec![5.0]).unwrap())
    .params(AxisBox::new(vec![0.79], vec![0.81]).unwrap())
    .output(OutputMap::select(3, &[1, 2]))
    .build()
    .unwrap();
    let mut theta_r = DMatrix::zeros(2, 2);
    theta_r[(0, 0)] = 1.0;
    let red = LinearDynamics::new(DMatrix::from_row_slice(2, 2, &[0.0, 0.0, 0.5, 1.0]))
        .unwrap()
        .with_param_term(theta_r)
        .unwrap()
        .with_input(DMatrix::from_row_slice(2, 1, &[0.5, 0.0]))
        .unwrap();
    let red = Gmdp::builder(
        "A_r",
        Arc::new(red),
        Noise::Gaussian(Covariance::from_variances(&[0.2, 0.1]).unwrap()),
    )
    .state_space(AxisBox::new(vec![0.0, 0.0], vec![3.0, 3.5]).unwrap())
    .input_space(AxisBox::new(vec![-5.0], vec![5.0]).unwrap())
    .params(AxisBox::new(vec![0.79], vec![0.81]).unwrap())
    .build()
    .unwrap();
    (full, red)
}

fn bench(c: &mut Criterion) {
    let field = delta2_field();
    let cell = AxisBox::new(vec![2.9, 1.0, 3.6, 2.0], vec![3.0, 1.1, 3.75, 2.1]).unwrap();
    c.bench_function("delta2_sup_over_cell", |b| {
        b.iter(|| field.sup_over_box(black_box(&cell), &[0.0]))
    });

    let (full, red) = agents();
    let mor = PartialMor::new(&full, &red, &Projection::new("F", 3, vec![1, 2]).unwrap()).unwrap();
    c.bench_function("delta1_bound_for_input", |b| {
        b.iter(|| mor.bound_for_input(black_box(&[5.0])))
    });

    // E = (a, v, s): a⁺ = a/2, v⁺ = θ v, s⁺ = s + v cos(a); S = (v, s) with d = v cos(η).
    let (a, v, s) = (Expr::state(0), Expr::state(1), Expr::state(2));
    let dims = Dims { state: 3, input: 0, observation: 0, disturbance: 0, param: 1 };
    let env_dyn =
        ExprDynamics::new("E", dims, vec![0.5 * &a, Expr::param(0) * &v, &s + 0.5 * &v * a.cos()])
            .unwrap();
    let env = Gmdp::builder(
        "E",
        Arc::new(env_dyn),
        Noise::Gaussian(Covariance::from_variances(&[0.01, 0.2, 0.1]).unwrap()),
    )
    .state_space(AxisBox::new(vec![-0.1, 0.75, 0.0], vec![0.1, 3.75, 5.5]).unwrap())
    .params(AxisBox::new(vec![0.79], vec![0.81]).unwrap())
    .output(OutputMap::select(3, &[1, 2]))
    .build()
    .unwrap();
    let mut theta = DMatrix::zeros(2, 2);
    theta[(0, 0)] = 1.0;
    let sim_dyn = LinearDynamics::new(DMatrix::from_row_slice(2, 2, &[0.0, 0.0, 0.0, 1.0]))
        .unwrap()
        .with_param_term(theta)
        .unwrap()
        .with_disturbance(DMatrix::from_row_slice(2, 1, &[0.0, 1.0]))
        .unwrap();
    let sim = Gmdp::builder(
        "S",
        Arc::new(sim_dyn),
        Noise::Gaussian(Covariance::from_variances(&[0.2, 0.1]).unwrap()),
    )
    .state_space(AxisBox::new(vec![0.75, 0.0], vec![3.75, 5.5]).unwrap())
    .params(AxisBox::new(vec![0.79], vec![0.81]).unwrap())
    .build()
    .unwrap();
    let family = ExprAdversaryFamily::new(
        "v cos η",
        2,
        0,
        1,
        vec![0.5 * Expr::state(0) * Expr::hidden(0).cos()],
    )
    .unwrap();
    let set =
        AmbiguitySet::new(Arc::new(family), AxisBox::new(vec![-0.1], vec![0.1]).unwrap()).unwrap();
    let (p, f) = (Projection::new("P", 3, vec![1, 2]).unwrap(), Projection::identity(0));
    let witness = [Expr::state(0)];
    let config = InclusionConfig { max_boxes: 4096, search_samples: 256, seed: 0 };
    c.bench_function("inclusion_check_holds", |b| {
        b.iter(|| {
            let problem = InclusionProblem {
                concrete: &env,
                observation_space: None,
                simulator: &sim,
                ambiguity: &set,
                state_map: &p,
                observation_map: &f,
                witness: &witness,
            };
            check_inclusion(black_box(&problem), &config).unwrap().holds()
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
