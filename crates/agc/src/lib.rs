//! # agc: the assume-guarantee contract of Theorem 1 and situational awareness (Theorem 3)
//!
//! Purpose: turn proved relations into the guarantee that a controller designed on the
//! proxy `A_r × S` transfers to the concrete `A × E`, and combine guarantees across the
//! situations an awareness block reports. This crate proves nothing by itself: it only
//! *composes* certificates produced by `relations`, and its types make the wrong composition
//! unrepresentable. When not to use it: to establish relations (use `relations`), or to
//! compose relations along a chain of models (`relations::compose_transitive`).
//!
//! ## Theorem 1 (proxy)
//! Let `S(N)` be an *assumption* of `E`, i.e. `S(N) ⊒ E` via P (Definition 3). If for every
//! `n ∈ N` the antecedent `(A_r × S)(n) ⪯^δ_ε (A ×_a S)(n)` holds with relation
//! `R_a = R ∘ ×_a`, `×_a: (x^A, x^S) ↦ (F x^A, x^S)`, then the consequent
//! `(A_r × S)(N) ⪯^δ_ε A × E` holds with relation `R_b = R ∘ ×_b`,
//! `×_b: (x^A, x^E) ↦ (F x^A, P x^E)`, the same ε, δ and interface.
//!
//! [`ProxyContract::new`] takes the two premises as values that only `relations` can make:
//! an [`InclusionCertificate`] (returned only by a successful
//! [`relations::check_inclusion`]) and a [`UniformSsr`] (returned only by
//! [`UniformSsr::from_agent_reduction`], which certifies the antecedent for every adversary
//! of an ambiguity set). It checks that they speak about the same simulator, the same map F
//! and adversaries (`H_BI ⊆ H_antecedent`), and yields the consequent with `R_a` and `R_b`.
//! δ fields keep their state convention: they are read at the proxy state `(x^{A_r}, x^S)`.
//!
//! ## Theorem 3 (situational awareness)
//! With probabilities `P_i` of the situations `E_i` and robust satisfaction probabilities
//! `p_i` obtained through Theorem 1, `p* = Σ_i P_i p_i` ([`situational_awareness`]),
//! validating `P_i, p_i ∈ [0, 1]` and `Σ_i P_i ≤ 1`, rounded down.
//!
//! ## Example
//!
//! ```
//! use std::sync::Arc;
//! use gmdp_core::{AmbiguitySet, AxisBox, Covariance, Expr, ExprAdversaryFamily, ExprDynamics,
//!                 Gmdp, LinearDynamics, Noise, OutputMap};
//! use gmdp_core::dynamics::Dims;
//! use nalgebra::DMatrix;
//! use relations::{InclusionConfig, InclusionProblem, PartialMor, Projection, UniformSsr,
//!                 check_inclusion};
//! use agc::{ProxyContract, Situation, situational_awareness};
//!
//! // Agent A = (ξ, v) with ξ⁺ = 0.5 ξ, v⁺ = v + u; reduced A_r = (v).
//! let a = LinearDynamics::new(DMatrix::from_row_slice(2, 2, &[0.5, 0.0, 0.0, 1.0]))?
//!     .with_input(DMatrix::from_row_slice(2, 1, &[0.0, 1.0]))?;
//! let agent = Gmdp::builder("A", Arc::new(a), Noise::Gaussian(Covariance::from_variances(&[1e-4, 0.1])?))
//!     .state_space(AxisBox::new(vec![-0.1, 0.0], vec![0.1, 3.0])?)
//!     .input_space(AxisBox::new(vec![-1.0], vec![1.0])?)
//!     .output(OutputMap::select(2, &[1]))
//!     .build()?;
//! let ar = LinearDynamics::new(DMatrix::from_element(1, 1, 1.0))?.with_input(DMatrix::from_element(1, 1, 1.0))?;
//! let reduced = Gmdp::builder("A_r", Arc::new(ar), Noise::Gaussian(Covariance::from_variances(&[0.1])?))
//!     .state_space(AxisBox::new(vec![0.0], vec![3.0])?)
//!     .input_space(AxisBox::new(vec![-1.0], vec![1.0])?)
//!     .build()?;
//! let f = Projection::new("F", 2, vec![1])?;
//! let mor = PartialMor::new(&agent, &reduced, &f)?;
//!
//! // Environment E = (a, s) with s⁺ = s + cos(a); simulator S = (s) with s⁺ = s + d, d = cos(η).
//! let (ang, s) = (Expr::state(0), Expr::state(1));
//! let dims = Dims { state: 2, input: 0, observation: 2, disturbance: 0, param: 0 };
//! let env = Gmdp::builder("E", Arc::new(ExprDynamics::new("E", dims, vec![0.5 * &ang, &s + ang.cos()])?),
//!                         Noise::Gaussian(Covariance::from_variances(&[0.01, 0.1])?))
//!     .state_space(AxisBox::new(vec![-0.1, 0.0], vec![0.1, 5.0])?)
//!     .output(OutputMap::select(2, &[1]))
//!     .build()?;
//! let sd = LinearDynamics::new(DMatrix::from_element(1, 1, 1.0))?
//!     .with_observation(DMatrix::zeros(1, 1))?
//!     .with_disturbance(DMatrix::from_element(1, 1, 1.0))?;
//! let sim = Gmdp::builder("S", Arc::new(sd), Noise::Gaussian(Covariance::from_variances(&[0.1])?))
//!     .state_space(AxisBox::new(vec![0.0], vec![5.0])?)
//!     .build()?;
//! let family = ExprAdversaryFamily::new("cos η", 1, 1, 1, vec![Expr::hidden(0).cos()])?;
//! let set = AmbiguitySet::new(Arc::new(family), AxisBox::new(vec![-0.1], vec![0.1])?)?;
//! let p = Projection::new("P", 2, vec![1])?;
//! let witness = [Expr::state(0)];
//! let problem = InclusionProblem { concrete: &env, observation_space: Some(agent.state_space()),
//!     simulator: &sim, ambiguity: &set, state_map: &p, observation_map: &f, witness: &witness };
//! let certificate = check_inclusion(&problem, &InclusionConfig { max_boxes: 1024, search_samples: 16, seed: 0 })?
//!     .into_certificate().expect("S(N) includes E");
//!
//! // Theorem 1: the premises in, the consequent on A × E out.
//! let antecedent = UniformSsr::from_agent_reduction(&mor, &sim, &set)?;
//! let contract = ProxyContract::new(certificate, antecedent)?;
//! let consequent = contract.consequent();
//! assert_eq!(consequent.epsilon(), 0.0);
//! assert_eq!(contract.relation_b().contains(&[1.0, 2.0], &[0.05, 1.0, 0.02, 2.0]), Some(true));
//!
//! // Theorem 3.
//! let p_star = situational_awareness(&[Situation { probability: 0.7, p_robust: 0.58 },
//!                                      Situation { probability: 0.3, p_robust: 0.19 }])?;
//! assert!((p_star - (0.7 * 0.58 + 0.3 * 0.19)).abs() < 1e-15);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

#![warn(missing_docs)]

use gmdp_core::Interval;
use nalgebra::DMatrix;
use relations::{InclusionCertificate, Relation, RelationError, Ssr, UniformSsr};
use thiserror::Error;

/// A contract or a combination of guarantees could not be formed.
#[derive(Debug, Clone, PartialEq, Error)]
#[non_exhaustive]
pub enum AgcError {
    /// A relation operation failed.
    #[error(transparent)]
    Relation(#[from] RelationError),
    /// The premises of Theorem 1 do not speak about the same systems.
    #[error("the premises of Theorem 1 do not fit together: {0}")]
    PremisesMismatch(String),
    /// A probability is not in [0, 1].
    #[error("{field}[{index}] = {value} is not a probability in [0, 1]")]
    NotAProbability {
        /// Which list.
        field: &'static str,
        /// Index in it.
        index: usize,
        /// The value.
        value: f64,
    },
    /// The situation probabilities add up to more than 1.
    #[error("the situation probabilities sum to {sum} > 1")]
    SumExceedsOne {
        /// Their sum (lower bound).
        sum: f64,
    },
    /// No situations were given.
    #[error("no situations given")]
    NoSituations,
}

/// The contract of Theorem 1: assumption `S(N) ⊒ E`, guarantee `(A_r × S)(N) ⪯ A × E`.
#[derive(Clone, Debug)]
pub struct ProxyContract {
    assumption: InclusionCertificate,
    antecedent: UniformSsr,
    relation_a: Relation,
    relation_b: Relation,
    consequent: Ssr,
}

impl ProxyContract {
    /// Theorem 1 from its premises (see the crate docs for the checks).
    pub fn new(assumption: InclusionCertificate, antecedent: UniformSsr) -> Result<Self, AgcError> {
        if assumption.simulator() != antecedent.simulator_name() {
            return Err(AgcError::PremisesMismatch(format!(
                "the inclusion is about simulator '{}' but the antecedent about '{}'",
                assumption.simulator(),
                antecedent.simulator_name()
            )));
        }
        if assumption.simulator_state_dim() != antecedent.simulator_state_dim() {
            return Err(AgcError::PremisesMismatch(format!(
                "simulator state dimensions differ ({} vs {})",
                assumption.simulator_state_dim(),
                antecedent.simulator_state_dim()
            )));
        }
        if assumption.observation_map() != antecedent.agent_map() {
            return Err(AgcError::PremisesMismatch(format!(
                "the inclusion's F {:?} is not the antecedent's ×_a map F {:?}",
                assumption.observation_map().axes(),
                antecedent.agent_map().axes()
            )));
        }
        let (h_bi, h_ant) = (assumption.hidden(), antecedent.hidden());
        if h_bi.dim() != h_ant.dim() || !h_bi.is_subset_of(h_ant) {
            return Err(AgcError::PremisesMismatch(format!(
                "the inclusion needs adversaries with η ∈ {h_bi}, but the antecedent only holds \
                 for η ∈ {h_ant}"
            )));
        }
        if assumption.family() != antecedent.family() {
            return Err(AgcError::PremisesMismatch(format!(
                "adversary families differ: {} vs {}",
                assumption.family(),
                antecedent.family()
            )));
        }
        let f = antecedent.agent_map().matrix();
        let n_s = antecedent.simulator_state_dim();
        let r = antecedent.proxy_relation();
        let relation_a = r.precompose(&[f.clone(), DMatrix::identity(n_s, n_s)])?;
        let relation_b = r.precompose(&[f, assumption.state_map().matrix()])?;
        let consequent = antecedent.ssr().with_concrete(
            format!("{}×{}", antecedent.agent(), assumption.concrete()),
            relation_b.clone(),
        )?;
        Ok(Self { assumption, antecedent, relation_a, relation_b, consequent })
    }

    /// The assumption `S(N) ⊒ E`.
    pub fn assumption(&self) -> &InclusionCertificate {
        &self.assumption
    }

    /// The antecedent `∀ n ∈ N: (A_r × S)(n) ⪯ (A ×_a S)(n)`.
    pub fn antecedent(&self) -> &UniformSsr {
        &self.antecedent
    }

    /// `R_a = R ∘ ×_a` over `(x^{A_r}, x^S) × (x^A, x^S)`.
    pub fn relation_a(&self) -> &Relation {
        &self.relation_a
    }

    /// `R_b = R ∘ ×_b` over `(x^{A_r}, x^S) × (x^A, x^E)`.
    pub fn relation_b(&self) -> &Relation {
        &self.relation_b
    }

    /// The guarantee `(A_r × S)(N) ⪯^δ_ε A × E` with relation `R_b`.
    pub fn consequent(&self) -> &Ssr {
        &self.consequent
    }
}

/// One situation of Theorem 3.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Situation {
    /// `P_i`: the probability that the agent is in this situation.
    pub probability: f64,
    /// `p_i`: the robust satisfaction probability obtained via Theorem 1 for it.
    pub p_robust: f64,
}

fn check_probability(field: &'static str, index: usize, value: f64) -> Result<(), AgcError> {
    if !(0.0..=1.0).contains(&value) {
        return Err(AgcError::NotAProbability { field, index, value });
    }
    Ok(())
}

/// Theorem 3: `p* = Σ_i P_i p_i`, rounded down.
///
/// Rejects probabilities outside [0, 1] and situation probabilities whose sum is provably
/// above 1 (the sum is enclosed by interval arithmetic, so `0.7 + 0.2 + 0.1` passes).
pub fn situational_awareness(situations: &[Situation]) -> Result<f64, AgcError> {
    if situations.is_empty() {
        return Err(AgcError::NoSituations);
    }
    let mut total = Interval::point(0.0);
    let mut p_star = Interval::point(0.0);
    for (i, s) in situations.iter().enumerate() {
        check_probability("situation probability", i, s.probability)?;
        check_probability("robust satisfaction probability", i, s.p_robust)?;
        total = total + Interval::point(s.probability);
        p_star = p_star + Interval::point(s.probability) * Interval::point(s.p_robust);
    }
    if total.lo() > 1.0 {
        return Err(AgcError::SumExceedsOne { sum: total.lo() });
    }
    Ok(p_star.lo().clamp(0.0, 1.0))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    use gmdp_core::dynamics::Dims;
    use gmdp_core::{
        AmbiguitySet, AxisBox, Covariance, Expr, ExprAdversaryFamily, ExprDynamics, Gmdp,
        LinearDynamics, Noise, OutputMap,
    };
    use relations::{
        InclusionConfig, InclusionProblem, PartialMor, Projection, UniformSsr, check_inclusion,
    };
    use std::sync::Arc;

    struct Toy {
        mor: PartialMor,
        sim: Gmdp,
        set: AmbiguitySet,
        certificate: InclusionCertificate,
    }

    /// The crate example's premises.
    fn toy() -> Toy {
        let a = LinearDynamics::new(DMatrix::from_row_slice(2, 2, &[0.5, 0.0, 0.0, 1.0]))
            .unwrap()
            .with_input(DMatrix::from_row_slice(2, 1, &[0.0, 1.0]))
            .unwrap();
        let agent = Gmdp::builder(
            "A",
            Arc::new(a),
            Noise::Gaussian(Covariance::from_variances(&[1e-4, 0.1]).unwrap()),
        )
        .state_space(AxisBox::new(vec![-0.1, 0.0], vec![0.1, 3.0]).unwrap())
        .input_space(AxisBox::new(vec![-1.0], vec![1.0]).unwrap())
        .output(OutputMap::select(2, &[1]))
        .build()
        .unwrap();
        let ar = LinearDynamics::new(DMatrix::from_element(1, 1, 1.0))
            .unwrap()
            .with_input(DMatrix::from_element(1, 1, 1.0))
            .unwrap();
        let reduced = Gmdp::builder(
            "A_r",
            Arc::new(ar),
            Noise::Gaussian(Covariance::from_variances(&[0.1]).unwrap()),
        )
        .state_space(AxisBox::new(vec![0.0], vec![3.0]).unwrap())
        .input_space(AxisBox::new(vec![-1.0], vec![1.0]).unwrap())
        .build()
        .unwrap();
        let f = Projection::new("F", 2, vec![1]).unwrap();
        let mor = PartialMor::new(&agent, &reduced, &f).unwrap();
        let (ang, s) = (Expr::state(0), Expr::state(1));
        let dims = Dims { state: 2, input: 0, observation: 2, disturbance: 0, param: 0 };
        let env = Gmdp::builder(
            "E",
            Arc::new(ExprDynamics::new("E", dims, vec![0.5 * &ang, &s + ang.cos()]).unwrap()),
            Noise::Gaussian(Covariance::from_variances(&[0.01, 0.1]).unwrap()),
        )
        .state_space(AxisBox::new(vec![-0.1, 0.0], vec![0.1, 5.0]).unwrap())
        .output(OutputMap::select(2, &[1]))
        .build()
        .unwrap();
        let sd = LinearDynamics::new(DMatrix::from_element(1, 1, 1.0))
            .unwrap()
            .with_observation(DMatrix::zeros(1, 1))
            .unwrap()
            .with_disturbance(DMatrix::from_element(1, 1, 1.0))
            .unwrap();
        let sim = Gmdp::builder(
            "S",
            Arc::new(sd),
            Noise::Gaussian(Covariance::from_variances(&[0.1]).unwrap()),
        )
        .state_space(AxisBox::new(vec![0.0], vec![5.0]).unwrap())
        .build()
        .unwrap();
        let family =
            ExprAdversaryFamily::new("cos η", 1, 1, 1, vec![Expr::hidden(0).cos()]).unwrap();
        let set = AmbiguitySet::new(Arc::new(family), AxisBox::new(vec![-0.1], vec![0.1]).unwrap())
            .unwrap();
        let p = Projection::new("P", 2, vec![1]).unwrap();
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
        let config = InclusionConfig { max_boxes: 1024, search_samples: 16, seed: 0 };
        let certificate = check_inclusion(&problem, &config).unwrap().into_certificate().unwrap();
        Toy { mor, sim, set, certificate }
    }

    /// Theorem 1's consequent: R_b relates exactly the states whose (F x^A, P x^E) equal the
    /// proxy state; ε and δ are the antecedent's; R_a is the antecedent's own relation.
    #[test]
    fn contract_transports_the_antecedent_to_a_times_e() {
        let t = toy();
        let antecedent = UniformSsr::from_agent_reduction(&t.mor, &t.sim, &t.set).unwrap();
        let delta_before = antecedent.ssr().delta().sup();
        let contract = ProxyContract::new(t.certificate.clone(), antecedent.clone()).unwrap();
        assert_eq!(contract.relation_a(), antecedent.ssr().relation());
        let rb = contract.relation_b();
        assert_eq!(rb.concrete_dim(), 4);
        assert_eq!(rb.contains(&[1.0, 2.0], &[0.05, 1.0, -0.07, 2.0]), Some(true));
        assert_eq!(rb.contains(&[1.0, 2.0], &[0.05, 1.0, -0.07, 2.1]), Some(false));
        assert_eq!(rb.contains(&[1.0, 2.0], &[0.05, 1.1, -0.07, 2.0]), Some(false));
        let c = contract.consequent();
        assert_eq!(c.concrete_model(), "A×E");
        assert_eq!(c.epsilon(), antecedent.ssr().epsilon());
        assert_eq!(c.delta().sup(), delta_before);
        // δ₁ > 0 here: ξ⁺ = 0.5 ξ + w_ξ leaves [−0.1, 0.1] with positive probability.
        assert!(delta_before > 0.0 && delta_before < 1e-5);
    }

    /// The premises must fit: an antecedent proved for fewer adversaries than the
    /// inclusion needs is rejected.
    #[test]
    fn contract_rejects_mismatched_premises() {
        let t = toy();
        let fewer = t.set.with_hidden(AxisBox::new(vec![-0.05], vec![0.05]).unwrap()).unwrap();
        let antecedent = UniformSsr::from_agent_reduction(&t.mor, &t.sim, &fewer).unwrap();
        let err = ProxyContract::new(t.certificate, antecedent).unwrap_err();
        assert!(matches!(err, AgcError::PremisesMismatch(ref m) if m.contains("η ∈")), "{err}");
    }

    #[test]
    fn situational_awareness_validates() {
        assert!(matches!(situational_awareness(&[]), Err(AgcError::NoSituations)));
        let bad = [Situation { probability: 1.2, p_robust: 0.5 }];
        assert!(matches!(
            situational_awareness(&bad),
            Err(AgcError::NotAProbability { field: "situation probability", index: 0, .. })
        ));
        let bad = [Situation { probability: 0.5, p_robust: f64::NAN }];
        assert!(matches!(
            situational_awareness(&bad),
            Err(AgcError::NotAProbability { index: 0, .. })
        ));
        let over = [
            Situation { probability: 0.6, p_robust: 0.5 },
            Situation { probability: 0.5, p_robust: 0.5 },
        ];
        assert!(matches!(situational_awareness(&over), Err(AgcError::SumExceedsOne { .. })));
        let tenth = vec![Situation { probability: 0.1, p_robust: 1.0 }; 10];
        assert!(situational_awareness(&tenth).unwrap() <= 1.0);
    }

    proptest! {
        /// p* is a convex-like combination: it lies in [0, max pᵢ · ΣPᵢ] and never exceeds
        /// the exact sum.
        #[test]
        fn p_star_is_a_lower_bound_of_the_weighted_sum(
            raw in proptest::collection::vec((0.0f64..1.0, 0.0f64..1.0), 1..6),
        ) {
            let total: f64 = raw.iter().map(|r| r.0).sum();
            // Normalised with a margin for rounding: the quotients w / total can sum to
            // 1 + 2⁻⁵², which the constructor rightly refuses.
            let scale = total.max(1.0) * (1.0 + 1e-12);
            let situations: Vec<Situation> = raw
                .iter()
                .map(|(w, p)| Situation { probability: w / scale, p_robust: *p })
                .collect();
            let p = situational_awareness(&situations).unwrap();
            let exact: f64 = situations.iter().map(|s| s.probability * s.p_robust).sum();
            prop_assert!(p <= exact + 1e-15 && p >= exact - 1e-12);
            let max_p = situations.iter().map(|s| s.p_robust).fold(0.0, f64::max);
            prop_assert!(p <= max_p + 1e-15);
        }
    }
}
