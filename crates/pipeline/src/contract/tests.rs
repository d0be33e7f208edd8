//! Tests of contract files: validation, the inclusion (proved with the right adversary,
//! refuted one notch too small), and the nominal proxy as the composition it stands for.

use gmdp_core::AdversaryFamily;
use proptest::prelude::*;
use relations::Inclusion;

use super::ContractFile;

/// The paper's case study as a contract file (the scenarios crate ships it).
const INTERSECTION: &str = include_str!("../../../scenarios/data/intersection-contract.toml");

fn parsed(text: &str) -> ContractFile {
    ContractFile::parse(text, "intersection-contract.toml").unwrap()
}

#[test]
fn the_intersection_contract_file_validates() {
    let f = parsed(INTERSECTION);
    let c = &f.case;
    assert_eq!(c.proxy_axis_names(), ["v_A", "s_A", "v_S", "s_S"]);
    assert_eq!(c.agent.state_dim(), 3);
    assert_eq!(c.environment.state_dim(), 6);
    assert_eq!(c.simulator.state_dim(), 2);
    assert_eq!(c.inputs.points(), &[vec![-5.0], vec![-2.5], vec![0.0], vec![2.5], vec![5.0]]);
    assert_eq!(c.propositions(), ["safe", "collision", "target"]);
    assert_eq!(c.theta_nominal, vec![0.8, 0.8]);
    assert_eq!(f.initial_states.len(), 2);
    assert_eq!(f.initial_states[0].concrete().len(), 9);
    // k_β = C g μ from the constants, evaluated in f64 as written.
    let x = [0.01, 0.0, 0.0, 2.0, 1.0, 0.0];
    let mut out = [0.0; 6];
    c.environment.mean(&x, &[], &[0.0, 2.0, 1.0], &[], &[0.8], &mut out);
    assert_eq!(out[0], 0.01 + 0.5 * (-(1.0 * 9.81 * 0.9) * 0.01 / 2.0 - 0.0));
}

/// With H = X_β × X_Ψ the inclusion is proved with the witness (β, Ψ); one notch smaller
/// (H = [−0.049, 0.049]²) it fails with a counterexample at which no member of N works
/// (cos(β + Ψ) = cos(0.1) is out of reach when |η₁ + η₂| ≤ 0.098).
#[test]
fn an_adversary_one_notch_too_small_is_refuted() {
    let f = parsed(INTERSECTION);
    let verdict = f.case.check_inclusion().unwrap();
    assert!(verdict.holds(), "{verdict:?}");
    let c = verdict.certificate().unwrap();
    assert_eq!(c.witness().len(), 2);
    let small = INTERSECTION.replace(
        "box = [[-0.05, 0.05], [-0.05, 0.05]]   # H",
        "box = [[-0.049, 0.049], [-0.049, 0.049]]   # H",
    );
    assert_ne!(small, INTERSECTION);
    let verdict = parsed(&small).case.check_inclusion().unwrap();
    match verdict {
        Inclusion::Fails { counterexample, .. } => {
            assert!(counterexample.state.is_some(), "{counterexample:?}");
            assert!(counterexample.refutation.is_some(), "{counterexample:?}");
        }
        other => panic!("expected a refutation, got {other:?}"),
    }
}

#[test]
fn bad_contract_files_name_the_field_and_line() {
    let cases = [
        ("\"psi + tau*dpsi\"", "\"psi + tau*q\"", "environment.dynamics[2]"),
        (
            "witness = [\"beta\", \"psi\"]",
            "witness = [\"beta\", \"eta_psi\"]",
            "adversary.witness[1]",
        ),
        ("reduced = [\"v_A\", \"s_A\"]", "reduced = [\"v_A\", \"v_A\"]", "agent.reduced[1]"),
        ("project = [\"v_E\", \"s_x\"]", "project = [\"v_E\", \"s_q\"]", "simulator.project[1]"),
        ("inputs_per_axis = [5]", "inputs_per_axis = [0]", "agent.inputs_per_axis[0]"),
        ("cells = [40, 34, 40, 64]", "cells = [40, 34, 40]", "abstraction.cells"),
    ];
    for (from, to, field) in cases {
        assert!(INTERSECTION.contains(from), "{from}");
        let e = ContractFile::parse(&INTERSECTION.replacen(from, to, 1), "f.toml").unwrap_err();
        assert_eq!(e.field, field, "{e}");
        assert!(e.line.is_some(), "{e}");
    }
}

proptest! {
    /// The nominal proxy is `(A_r × S)(θ̂, n̂)`: its mean at (x_r, x_S, u) is A_r's mean at θ̂
    /// followed by S's mean at θ̂ with the observation x_r and the disturbance n_η̂(x_S, x_r).
    #[test]
    fn the_nominal_proxy_composes_the_reduced_agent_and_the_simulator(
        x in proptest::collection::vec(0.0f64..3.0, 4),
        u in -5.0f64..5.0,
    ) {
        let f = parsed(INTERSECTION);
        let c = &f.case;
        let mut proxy = [0.0; 4];
        c.proxy_nominal.mean(&x, &[u], &[], &[], &[], &mut proxy);
        let mut ar = [0.0; 2];
        c.reduced_agent.mean(&x[..2], &[u], &[], &[], &c.theta_nominal[..1], &mut ar);
        let mut d = [0.0; 2];
        c.family.disturbance(&x[2..], &x[..2], &c.nominal_hidden, &mut d);
        let mut s = [0.0; 2];
        c.simulator.mean(&x[2..], &[], &x[..2], &d, &c.theta_nominal[1..], &mut s);
        for (a, b) in proxy.iter().zip(ar.iter().chain(s.iter())) {
            prop_assert!((a - b).abs() <= 1e-12 * (1.0 + b.abs()), "{proxy:?} vs {ar:?} {s:?}");
        }
    }
}
