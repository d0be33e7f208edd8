//! # relations: behavioural inclusions, sub-simulation relations and coupling compensators
//!
//! This crate decides and records the relations of Schön, Haesaert and Soudjani, *Formal
//! Control for Uncertain Systems via Contract-Based Probabilistic Surrogates*:
//!
//! - [`inclusion`]: **behavioural inclusion** `S(N) ⊒ E` (Definition 3) for additive-noise
//!   models with maps P and F, *proved* over boxes: interval arithmetic for the witness
//!   `η*(X × O × Θ) ⊆ H`, a symbolic normal form for the identity
//!   `P f^E = f^S(P x, F o, n_η*)`, exact comparison of the noise laws, sets and outputs. A
//!   failure comes with a counterexample and, where possible, a refutation over all of H.
//! - [`coupling`]: **sub-probability couplings** (Definition 4): finite couplings checked
//!   condition by condition, and the maximal coupling of shifted Gaussians
//!   (`1 − TV = 2Φ(−½‖Σ^{-1/2} Δ‖)`) with a conditional sampler.
//! - [`ssr`]: **(ε, δ)-SSRs** (Definition 5) as data: weighted-norm ball relations around a
//!   map, products and compositions, interfaces, ε and δ (constant or field); the
//!   **transitive** composition `(ε₁ + ε₂, δ₁ + δ₂)` and the **local product**
//!   `(ε₁ + ε₂, 1 − (1 − δ₁)(1 − δ₂))`, each documented with when it applies.
//! - [`mor`]: **Proposition 1** (partial MOR coupling compensator) for linear-Gaussian
//!   full/reduced pairs with a projection F (the case study's δ₁(u)), and the antecedent of
//!   Theorem 1 for a shared simulator, valid for every adversary ([`mor::UniformSsr`]).
//! - [`compensator`]: the shift compensator for same-dimension linear-Gaussian pairs
//!   (the appendix's Proposition 2 with `F' = I`), with a coupled sampler.
//! - [`ambiguity`]: **Theorem 2** (ambiguity compensation)
//!   `δ(x̂, û) = 1 − 2Φ(−½ sup_{θ, η} ‖Δ‖)` as a sound [`gmdp_core::DeltaField`], with the
//!   Mahalanobis norm (default), the unweighted norm and the appendix's scalar sum.
//!
//! When not to use it: for building grids or abstractions (use `abstraction`), for the
//! assume-guarantee contract itself (`agc` builds Theorem 1 from the types here), or for
//! models whose maps are opaque closures (the inclusion check needs symbolic maps:
//! [`gmdp_core::ExprDynamics`], [`gmdp_core::LinearDynamics`],
//! [`gmdp_core::ExprAdversaryFamily`]).
//!
//! ## Soundness conventions
//! Probabilities that enter guarantees are rounded conservatively ([`bounds`]): δ up, kept
//! masses down. Suprema over boxes are interval enclosures or vertex maxima of convex
//! functions, never samples. Sampling only *searches* for counterexamples.
//!
//! ## Example
//!
//! From the convenient check to its certificate: a two-state toy whose simulator absorbs the
//! angle into an adversary.
//!
//! ```
//! use std::sync::Arc;
//! use gmdp_core::{AmbiguitySet, AxisBox, Covariance, Expr, ExprAdversaryFamily, ExprDynamics,
//!                 Gmdp, LinearDynamics, Noise, OutputMap};
//! use gmdp_core::dynamics::Dims;
//! use nalgebra::DMatrix;
//! use relations::inclusion::{InclusionConfig, InclusionProblem, check_inclusion};
//! use relations::Projection;
//!
//! // E: angle a, position s;  s⁺ = s + cos(a),  a⁺ = a/2.
//! let (a, s) = (Expr::state(0), Expr::state(1));
//! let dims = Dims { state: 2, input: 0, observation: 0, disturbance: 0, param: 0 };
//! let env = Gmdp::builder("E", Arc::new(ExprDynamics::new("E", dims, vec![0.5 * &a, &s + a.cos()])?),
//!                         Noise::Gaussian(Covariance::from_variances(&[0.01, 0.1])?))
//!     .state_space(AxisBox::new(vec![-0.1, 0.0], vec![0.1, 5.0])?)
//!     .output(OutputMap::select(2, &[1]))
//!     .build()?;
//! // S: position only, s⁺ = s + d with d = cos(η), η ∈ [−0.1, 0.1].
//! let sim = Gmdp::builder("S", Arc::new(LinearDynamics::new(DMatrix::from_element(1, 1, 1.0))?
//!                                           .with_disturbance(DMatrix::from_element(1, 1, 1.0))?),
//!                         Noise::Gaussian(Covariance::from_variances(&[0.1])?))
//!     .state_space(AxisBox::new(vec![0.0], vec![5.0])?)
//!     .build()?;
//! let family = ExprAdversaryFamily::new("cos η", 1, 0, 1, vec![Expr::hidden(0).cos()])?;
//! let set = AmbiguitySet::new(Arc::new(family), AxisBox::new(vec![-0.1], vec![0.1])?)?;
//! let (p, f) = (Projection::new("P", 2, vec![1])?, Projection::identity(0));
//! let witness = [Expr::state(0)]; // η* = a
//! let problem = InclusionProblem { concrete: &env, observation_space: None, simulator: &sim,
//!                                  ambiguity: &set, state_map: &p, observation_map: &f,
//!                                  witness: &witness };
//! let verdict = check_inclusion(&problem, &InclusionConfig { max_boxes: 1024, search_samples: 32, seed: 0 })?;
//! assert!(verdict.holds());
//! // Shrinking H refutes it: some angle cannot be produced.
//! let smaller = set.with_hidden(AxisBox::new(vec![-0.05], vec![0.05])?)?;
//! let problem = InclusionProblem { ambiguity: &smaller, ..problem };
//! let verdict = check_inclusion(&problem, &InclusionConfig { max_boxes: 1024, search_samples: 32, seed: 0 })?;
//! assert!(verdict.counterexample().is_some_and(|c| c.refutation.is_some()));
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

#![warn(missing_docs)]

pub mod ambiguity;
pub mod bounds;
pub mod compensator;
pub mod coupling;
pub mod error;
pub mod inclusion;
mod linalg;
pub mod mor;
pub mod projection;
pub mod ssr;
#[cfg(any(test, feature = "proptest"))]
pub mod testkit;

pub use ambiguity::{AmbiguityCompensation, AmbiguityProblem, DeltaNorm};
pub use compensator::ShiftCompensator;
pub use coupling::{CouplingViolation, FiniteCoupling, GaussianShiftCoupling};
pub use error::{RelationError, Result};
pub use inclusion::{
    Condition, Counterexample, Inclusion, InclusionCertificate, InclusionConfig, InclusionProblem,
    Refutation, check_inclusion,
};
pub use mor::{MorBound, MorDelta, PartialMor, UniformSsr};
pub use projection::Projection;
pub use ssr::{Ball, Interface, Relation, Ssr, compose_local, compose_transitive};
