//! The case study as a contract file (`data/intersection-contract.toml`): the generic chain
//! of [`pipeline::surrogate`] on that file reproduces this module's chain — the same
//! inclusion, δ₁, δ₂, δ₃, values, bounds and Monte-Carlo counts (the tests below, on a small
//! grid; docs/validation.md records the comparison on the quick grid).

use std::sync::Arc;

use anyhow::Context;
use gmdp_core::AmbiguitySet;
use pipeline::surrogate::{CaseNames, SurrogateCase};
use relations::Projection;

use super::{Intersection, axis, deltas, gridding};

/// The case study as the generic chain's [`SurrogateCase`], built from this module's own
/// models (`Intersection::agent`, `environment`, `simulator`, …): what
/// [`super::chain`] runs. The same case comes from [`CONTRACT_TOML`] through a contract file;
/// the tests check that both give the same numbers.
///
/// # Errors
/// When a model cannot be built from the parameters.
pub fn surrogate_case(case: &Intersection) -> anyhow::Result<SurrogateCase> {
    let setup = deltas::InclusionSetup::new(case)?;
    let family = Arc::new(deltas::adversary_family(case.tau()));
    let ambiguity = AmbiguitySet::new(family.clone(), setup.ambiguity.hidden().clone())?;
    let system = gridding::system(case)?;
    let names = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
    Ok(SurrogateCase {
        name: "intersection".into(),
        agent: case.agent()?,
        reduced_agent: case.reduced_agent()?,
        agent_map: Projection::from_matrix("F", &case.map_f())?,
        environment: setup.environment,
        simulator: setup.simulator,
        state_map: setup.state_map,
        family,
        ambiguity,
        witness: setup.witness,
        nominal_hidden: vec![0.0, 0.0],
        proof_boxes: pipeline::contract::DEFAULT_PROOF_BOXES,
        theta_nominal: case.theta_nominal(),
        proxy_nominal: case.proxy_nominal().context("the nominal proxy")?,
        inputs: system.inputs,
        regions: system.regions,
        formula: case.params().spec.formula.clone(),
        names: CaseNames {
            agent: names(&axis::NAMES[0..3]),
            inputs: names(&["u"]),
            environment: names(&deltas::ENV_STATE_NAMES),
            simulator: names(&["v_S", "s_S"]),
            hidden: names(&["β", "Ψ"]),
            params: names(&["θ^A", "θ^E"]),
        },
        fingerprint: super::chain::params_fingerprint(case),
    })
}

/// The text of `data/intersection-contract.toml` (the variance reading).
pub const CONTRACT_TOML: &str = include_str!("../../data/intersection-contract.toml");

/// The contract file under `reading`: the same file with the noise entries named
/// `std_devs` instead of `variances` for the std-dev reading.
pub fn contract_text(reading: crate::conventions::NoiseReading) -> String {
    match reading {
        crate::conventions::NoiseReading::Variance => CONTRACT_TOML.to_string(),
        crate::conventions::NoiseReading::StdDev => {
            CONTRACT_TOML.replace("variances = [", "std_devs = [")
        }
    }
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use super::*;
    use crate::conventions::{DiscardRule, NoiseReading};
    use crate::intersection::chain as ic;
    use crate::intersection::{Intersection, deltas, gridding};
    use gmdp_core::{CellDelta, DeltaField, InputId, StateId};
    use pipeline::contract::ContractFile;
    use pipeline::surrogate as sc;
    use pipeline::{Conventions, DeltaSource, Gridding};
    use relations::ambiguity::DeltaNorm;
    use synth::{CellChoice, NoObserver, Stopping, SynthConfig};

    fn settings(counts: &[usize], eps: f64) -> (ic::CaseSettings, sc::CaseSettings) {
        let a = ic::CaseSettings {
            counts: counts.to_vec(),
            margin: 0,
            gridding: Gridding::Exact,
            epsilon: eps,
            relation_epsilon: eps,
            delta: DeltaSource::Computed,
            delta2_norm: DeltaNorm::Mahalanobis,
            conventions: Conventions::SOUND,
            memory_limit_gib: 2.0,
            precision: gmdp_core::Precision::F64,
        };
        let b = sc::CaseSettings {
            counts: a.counts.clone(),
            margin: a.margin,
            gridding: a.gridding,
            epsilon: a.epsilon,
            relation_epsilon: a.relation_epsilon,
            delta: a.delta,
            delta2_norm: a.delta2_norm,
            conventions: a.conventions,
            memory_limit_gib: a.memory_limit_gib,
            precision: gmdp_core::Precision::F64,
        };
        (a, b)
    }

    fn bits(v: &[f64]) -> Vec<u64> {
        v.iter().map(|x| x.to_bits()).collect()
    }

    /// The models, δ₁, δ₂ and the nominal proxy of the file are the case study's, bit for bit,
    /// under both readings; the inclusion is proved on both.
    #[test]
    fn the_contract_file_has_the_case_study_models() {
        for reading in [NoiseReading::Variance, NoiseReading::StdDev] {
            let file =
                ContractFile::parse(&contract_text(reading), "intersection-contract.toml").unwrap();
            let c = &file.case;
            let case = Intersection::builtin(reading);
            assert!(c.check_inclusion().unwrap().holds(), "{reading:?}");
            assert!(deltas::InclusionSetup::new(&case).unwrap().check().unwrap().holds());
            let d1: Vec<f64> =
                deltas::delta1_per_input(&case).unwrap().iter().map(|r| r.delta1).collect();
            let d1c: Vec<f64> = c.delta1_per_input().unwrap().iter().map(|r| r.delta1).collect();
            assert_eq!(bits(&d1), bits(&d1c), "δ₁ {reading:?}");
            let sa = gridding::system(&case).unwrap();
            let sb = c.system().unwrap();
            assert_eq!(sa.a, sb.a);
            assert_eq!(sa.b, sb.b);
            assert_eq!(sa.offset, sb.offset);
            assert_eq!(bits(&sa.grid_std_devs), bits(&sb.grid_std_devs), "σ {reading:?}");
            assert_eq!(sa.regions, sb.regions);
            assert_eq!(sa.inputs.points(), sb.inputs.points());
            let fa = deltas::delta2_field(&case, DeltaNorm::Mahalanobis, None).unwrap();
            let fb = c.delta2_field(DeltaNorm::Mahalanobis, None).unwrap();
            let d = case.proxy_state_space();
            for k in 0..50 {
                let t = k as f64 / 49.0;
                let x: Vec<f64> = (0..4)
                    .map(|i| d.interval(i).0 + t * (d.interval(i).1 - d.interval(i).0))
                    .collect();
                let u = [-5.0 + 10.0 * t];
                assert_eq!(fa.at(&x, &u).to_bits(), fb.at(&x, &u).to_bits(), "δ₂ at {x:?}");
            }
            // The concrete closed loop: the same mean map on the same 9-D state.
            let la = case.closed_loop().unwrap();
            let lb = c.closed_loop().unwrap();
            let x = case.initial_state([2.96, 1.387, 2.296, 0.014]);
            let (mut ma, mut mb) = (vec![0.0; 9], vec![0.0; 9]);
            let mut y = x.clone();
            y[3] = 0.03;
            y[5] = -0.02;
            la.mean(&y, &[2.5], &[], &[], &[0.8, 0.8], &mut ma);
            lb.mean(&y, &[2.5], &[], &[], &[0.8, 0.8], &mut mb);
            assert_eq!(bits(&ma), bits(&mb));
            assert_eq!(c.proxy_of(&x), Intersection::proxy_of(&x).to_vec());
        }
    }

    /// On a small grid the whole chain gives the same δ field, values, bounds at both x₀ and
    /// Monte-Carlo counts through the contract file as through the case study's own chain.
    #[test]
    fn the_contract_chain_reproduces_the_case_study() {
        let reading = NoiseReading::StdDev;
        let file =
            ContractFile::parse(&contract_text(reading), "intersection-contract.toml").unwrap();
        let c = &file.case;
        let case = Intersection::builtin(reading);
        let (sa, sb) = settings(&[14, 12, 14, 22], 0.45);
        let pa = ic::prepare(&case, &sa).unwrap();
        let pb = sc::prepare(c, &sb).unwrap();
        assert_eq!(pa.delta_parts, pb.delta_parts);
        let (ra, rb) = (pa.relation.as_ref().unwrap(), pb.relation.as_ref().unwrap());
        assert_eq!(ra.delta.to_bits(), rb.delta.to_bits());
        assert_eq!(ra.d, rb.d);
        let n = pa.abstraction.grid.n_cells();
        let mut da = vec![0.0; n];
        let mut db = vec![0.0; n];
        for u in 0..pa.abstraction.inputs.len() {
            pa.delta.fill(InputId::new(u), StateId::new(0), &mut da);
            pb.delta.fill(InputId::new(u), StateId::new(0), &mut db);
            assert_eq!(bits(&da), bits(&db), "δ at input {u}");
        }
        let dfa_a = ic::automaton(&case).unwrap();
        let dfa_b = sc::automaton(c).unwrap();
        let cfg = SynthConfig {
            stopping: Stopping::Sweeps(12),
            upper_bound: false,
            par: gmdp_core::Par::Rayon,
        };
        let run = |p: &ic::Prepared, dfa: &synth::Dfa| {
            ic::synthesize(
                p,
                &p.abstraction.labels,
                dfa,
                p.delta.as_ref(),
                &cfg,
                &mut NoObserver,
                None,
            )
            .unwrap()
        };
        let res_a = run(&pa, &dfa_a);
        let res_b = sc::synthesize(
            &pb,
            &pb.abstraction.labels,
            &dfa_b,
            pb.delta.as_ref(),
            &cfg,
            &mut NoObserver,
            None,
        )
        .unwrap();
        assert_eq!(res_a.lower, res_b.lower);
        assert_eq!(res_a.policy, res_b.policy);
        let mut positive = false;
        for (k, s) in case.params().initial_states.iter().enumerate() {
            let va = ic::value_at(
                &case,
                &pa,
                &pa.abstraction.labels,
                &dfa_a,
                &res_a.lower,
                &res_a.policy,
                Conventions::SOUND.first_letter,
                CellChoice::BestInEps,
                &s.proxy,
            );
            let x0 = file.initial_states[k].concrete();
            assert_eq!(x0, case.initial_state(s.proxy));
            let vb = sc::value_at(
                c,
                &pb,
                &pb.abstraction.labels,
                &dfa_b,
                &res_b.lower,
                &res_b.policy,
                Conventions::SOUND.first_letter,
                CellChoice::BestInEps,
                &x0,
            );
            assert_eq!(va.map(|v| v.value.to_bits()), vb.map(|v| v.value.to_bits()));
            positive |= va.is_some_and(|v| v.value > 0.0);
        }
        assert!(positive, "a bound at some x₀ should be positive on this grid");
        // Monte Carlo of A × E under the coupled refined controller: count for count.
        let grid = Arc::new(pa.abstraction.grid.clone());
        let inputs = pa.abstraction.inputs.points().to_vec();
        let ctrl_a = ic::controller(
            &case,
            Arc::new(dfa_a.clone()),
            Arc::new(res_a.policy.clone()),
            Arc::new(res_a.lower.clone()),
            grid.clone(),
            pa.ball.clone(),
            CellChoice::BestInEps,
            inputs.clone(),
            pa.coupling(Gridding::Exact),
        )
        .unwrap();
        let ctrl_b = sc::controller(
            c,
            Arc::new(dfa_b.clone()),
            Arc::new(res_b.policy.clone()),
            Arc::new(res_b.lower.clone()),
            grid,
            pb.ball.clone(),
            CellChoice::BestInEps,
            inputs,
            pb.coupling(Gridding::Exact),
        )
        .unwrap();
        for (k, s) in case.params().initial_states.iter().enumerate() {
            let cfg = ic::mc_config(&case, 300, 7, 200);
            let ma = ic::monte_carlo(
                &case,
                &ctrl_a,
                Arc::new(dfa_a.clone()),
                s.proxy,
                DiscardRule::AllExits,
                &cfg,
            )
            .unwrap();
            let cfg_b = sc::mc_config(c, 300, 7, 200);
            let mb = sc::monte_carlo(
                c,
                &ctrl_b,
                Arc::new(dfa_b.clone()),
                &file.initial_states[k].concrete(),
                &cfg_b,
            )
            .unwrap();
            assert_eq!(
                (ma.success, ma.failure, ma.discarded, ma.horizon_reached, ma.bounded_successes()),
                (mb.success, mb.failure, mb.discarded, mb.horizon_reached, mb.bounded_successes()),
                "{}",
                s.name
            );
            assert_eq!(ma.p_bounded.to_bits(), mb.p_bounded.to_bits());
        }
        assert!(CellDelta::max(pb.delta.as_ref()) > 0.0);
    }
}
