//! The second situation of the paper's Fig. 2, E₁: following a car at a safe distance
//! (`data/car-following.toml`, docs/car-following.md). A contract file: the lead vehicle is a
//! 4-state nonlinear model (Intelligent Driver Model, drag, rolling resistance, drivetrain
//! error), the simulator a 1-D linear model of the gap whose adversary is the lead's speed.
//! Nothing here is specific code: the file runs through [`pipeline::surrogate`].

/// The text of `data/car-following.toml`.
pub const CONTRACT_TOML: &str = include_str!("../data/car-following.toml");

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use super::*;
    use pipeline::contract::ContractFile;
    use pipeline::surrogate::{self as sc, CaseSettings};
    use pipeline::{Conventions, DeltaSource, Gridding};
    use relations::{Inclusion, ambiguity::DeltaNorm};
    use synth::{CellChoice, NoObserver, Stopping, SynthConfig};

    fn file(text: &str) -> ContractFile {
        ContractFile::parse(text, "car-following.toml").unwrap()
    }

    /// S(N) ⊒ E with the witness η* = v_L; with H one notch smaller the witness leaves it at
    /// v_L = 12.85 and no member of N works there.
    #[test]
    fn the_simulator_includes_the_lead_vehicle_and_a_smaller_box_is_refuted() {
        let f = file(CONTRACT_TOML);
        assert!(f.case.check_inclusion().unwrap().holds());
        let small = CONTRACT_TOML.replacen("box = [[12.85, 13.15]]", "box = [[12.86, 13.15]]", 1);
        assert_ne!(small, CONTRACT_TOML);
        match file(&small).case.check_inclusion().unwrap() {
            Inclusion::Fails { counterexample, .. } => {
                assert!(counterexample.refutation.is_some(), "{counterexample:?}");
                assert_eq!(counterexample.state.as_ref().unwrap()[1], 12.85);
            }
            other => panic!("expected a refutation, got {other:?}"),
        }
    }

    /// On a 160 × 320 grid: δ₁ per input, δ₂ constant (the offset reads no state), a positive
    /// guaranteed bound at x0, and the Monte Carlo of the concrete A × E under the coupled
    /// refined controller at least the bound.
    #[test]
    fn the_chain_gives_a_positive_bound_that_the_monte_carlo_confirms() {
        let f = file(CONTRACT_TOML);
        let c = &f.case;
        let d1: Vec<f64> = c.delta1_per_input().unwrap().iter().map(|r| r.delta1).collect();
        assert_eq!(d1.len(), 5);
        assert!(d1.iter().all(|d| *d > 0.0 && *d < 0.01), "{d1:?}");
        let field = c.delta2_field(DeltaNorm::Mahalanobis, None).unwrap();
        assert!(sc::offset_axes(&field).is_empty());
        let settings = CaseSettings {
            counts: vec![160, 320],
            margin: 0,
            gridding: Gridding::Exact,
            epsilon: 0.2,
            relation_epsilon: 0.2,
            delta: DeltaSource::Computed,
            delta2_norm: DeltaNorm::Mahalanobis,
            conventions: Conventions::SOUND,
            memory_limit_gib: 2.0,
            precision: gmdp_core::Precision::F64,
        };
        let p = sc::prepare(c, &settings).unwrap();
        let rel = p.relation.as_ref().unwrap();
        assert!(rel.verification.verified);
        let delta = p.delta.as_ref();
        assert!(delta.min() > 0.06 && delta.max() < 0.2, "δ ∈ [{}, {}]", delta.min(), delta.max());
        let dfa = sc::automaton(c).unwrap();
        let cfg = SynthConfig {
            stopping: Stopping::Converge { threshold: 1e-6, max_sweeps: 1000 },
            upper_bound: false,
            par: gmdp_core::Par::Rayon,
        };
        let res =
            sc::synthesize(&p, &p.abstraction.labels, &dfa, delta, &cfg, &mut NoObserver, None)
                .unwrap();
        let x0 = f.initial_states[0].concrete();
        let v = sc::value_at(
            c,
            &p,
            &p.abstraction.labels,
            &dfa,
            &res.lower,
            &res.policy,
            Conventions::SOUND.first_letter,
            CellChoice::BestInEps,
            &x0,
        )
        .expect("a related cell");
        assert!(v.value > 0.1, "bound {}", v.value);
        let ctrl = sc::controller(
            c,
            Arc::new(dfa.clone()),
            Arc::new(res.policy.clone()),
            Arc::new(res.lower.clone()),
            Arc::new(p.abstraction.grid.clone()),
            p.ball.clone(),
            CellChoice::BestInEps,
            p.abstraction.inputs.points().to_vec(),
            p.coupling(Gridding::Exact),
        )
        .unwrap();
        let mc =
            sc::monte_carlo(c, &ctrl, Arc::new(dfa), &x0, &sc::mc_config(c, 400, 3, 40)).unwrap();
        assert!(
            mc.ci95_bounded.1 >= v.value,
            "p_bounded {:?} below the bound {}",
            mc.ci95_bounded,
            v.value
        );
        assert!(mc.p_bounded >= v.value, "p_bounded {} below the bound {}", mc.p_bounded, v.value);
    }
}
