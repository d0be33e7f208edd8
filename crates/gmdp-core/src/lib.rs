//! # gmdp-core: the vocabulary of contract-based surrogate synthesis
//!
//! This crate holds the types every other crate of the workspace speaks: axis-aligned boxes,
//! Gaussian and truncated Gaussian noise with explicit covariance conventions, uncertain
//! additive-noise dynamics, adversaries and ambiguity sets, the general Markov decision
//! process (gMDP) of Definition 1, interconnections `A × E` and `A ×_a S`, the `(ε, δ)` of
//! sub-simulation relations, the Bellman-backup trait that synthesis runs on, explicit finite
//! MDPs, and a deterministic closed-loop Monte-Carlo engine.
//!
//! It does no file I/O and prints nothing. Use it directly when you model your own systems;
//! use `relations`, `abstraction` and `synth` for relations, grids and controllers.
//!
//! ## The mathematics
//!
//! A gMDP (Definition 1 of Schön, Haesaert, Soudjani, *Formal Control for Uncertain Systems
//! via Contract-Based Probabilistic Surrogates*) is a tuple `(X, X₀, U, O, D, t, Y, h)`. For
//! additive noise the kernel is `t(dx⁺ | x, u, o, d; θ) = ∫ δ_{f(x,u,o,d;θ)+w}(dx⁺) p_w(dw)`,
//! with `p_w = N(0, Σ)` or its truncation `N_W(0, Σ)` to a box `W`. Parameters range over a
//! box Θ; adversaries `d = n_η(x, o)` over an ambiguity set `N = { n_η : η ∈ H }`.
//!
//! | paper | here |
//! | --- | --- |
//! | `X`, `U`, `Θ`, `W`, regions | [`AxisBox`] |
//! | `N(·|0, Σ)`, `N_W(·|0, Σ)` | [`Noise`], [`Covariance`], [`TruncatedGaussian`] |
//! | `f(x, u, o, d; θ)` | [`Dynamics`], [`LinearDynamics`], [`FnDynamics`] |
//! | `n ∈ N` | [`Adversary`], [`AmbiguitySet`] |
//! | gMDP | [`Gmdp`] |
//! | `A × E`, `A ×_a S` | [`interconnect()`], [`Interconnection`] |
//! | `(ε, δ)` | [`EpsDelta`], [`Delta`], [`DeltaField`], [`CellDelta`] |
//! | Bellman backup `max_u E[W] − δ` | [`BellmanOperator`] |
//! | labels `L(x̂)` under ε, cell lookup | [`Labelling`], [`CellLocator`] |
//! | symbolic `f`, `n_η` (for proofs of relations) | [`Expr`], [`ExprDynamics`], [`ExprAdversaryFamily`], [`expr::Poly`] |
//! | sound enclosures | [`Interval`] |
//!
//! ## Conventions
//!
//! - Covariance vs standard deviation is named in every constructor:
//!   [`Covariance::from_variances`], [`Covariance::from_std_devs`], [`Covariance::from_rows`].
//! - Kernels are sub-probabilities; mass that leaves a finite model is valued explicitly
//!   (`w_outside`: 0 for lower bounds).
//! - Determinism: the same inputs and seed give bitwise-identical results at any thread count.
//!
//! ## Example
//!
//! ```
//! use std::sync::Arc;
//! use gmdp_core::{AxisBox, ConstController, Covariance, Gmdp, LinearDynamics, McConfig, Noise,
//!                 ParamChoice, Par, ReachAvoid, run_monte_carlo};
//! use nalgebra::DMatrix;
//!
//! // x⁺ = 0.9 x + 0.5 u + w,  w ~ N(0, 1) (given as a variance).
//! let dynamics = LinearDynamics::new(DMatrix::from_element(1, 1, 0.9))?
//!     .with_input(DMatrix::from_element(1, 1, 0.5))?;
//! let model = Gmdp::builder("carpark1d", Arc::new(dynamics),
//!                           Noise::Gaussian(Covariance::from_variances(&[1.0])?))
//!     .state_space(AxisBox::new(vec![-10.0], vec![10.0])?)
//!     .input_space(AxisBox::new(vec![-1.0], vec![1.0])?)
//!     .build()?;
//! let spec = ReachAvoid {
//!     target: AxisBox::new(vec![4.75], vec![6.0])?,
//!     avoid: vec![AxisBox::new(vec![6.0], vec![10.0])?],
//!     safe: Some(model.state_space().clone()),
//! };
//! let config = McConfig { runs: 100, seed: 1, horizon: 50, par: Par::Seq,
//!                         params: ParamChoice::Fixed(vec![]) };
//! let summary = run_monte_carlo(&model, &[0.0], &ConstController(vec![1.0]), &spec, None, &config)?;
//! assert_eq!(summary.success + summary.failure, 100);
//! # Ok::<(), gmdp_core::CoreError>(())
//! ```

#![warn(missing_docs)]

pub mod adversary;
pub mod ball;
pub mod bellman;
pub mod discrete;
pub mod dynamics;
pub mod epsdelta;
pub mod error;
pub mod expr;
pub mod finite;
pub mod gmdp;
pub mod ids;
pub mod interconnect;
pub mod interval;
pub mod noise;
pub mod normal;
pub mod real;
pub mod region;
pub mod rng;
pub mod sim;
pub mod simd;

pub use adversary::{Adversary, AdversaryFamily, AmbiguitySet, FnAdversaryFamily};
pub use ball::EpsBall;
pub use bellman::{ArgmaxIndex, BellmanOperator, NarrowArgmax, Par};
pub use discrete::{CellLocator, LabelTable, Labelling, Letter, LetterSetId};
pub use dynamics::{Dims, Dynamics, FnDynamics, LinearDynamics};
pub use epsdelta::{CellDelta, ConstCellDelta, Delta, DeltaField, EpsDelta, TableCellDelta};
pub use error::{CoreError, Result};
pub use expr::{Expr, ExprAdversaryFamily, ExprDynamics, Slot, Var};
pub use finite::{Csr, FiniteMdp};
pub use gmdp::{Gmdp, GmdpBuilder, OutputMap};
pub use ids::{DfaStateId, InputId, ProductState, StateId};
pub use interconnect::{EnvDisturbance, Interconnection, interconnect};
pub use interval::Interval;
pub use noise::{Covariance, Noise, TruncatedGaussian};
pub use real::{Precision, Real};
pub use region::{AxisBox, Faces};
pub use sim::{
    ConstController, Controller, ExitAction, FnController, McConfig, McSummary, Monitor, Outcome,
    ParamChoice, ReachAvoid, Trajectory, ValidityAxis, ValidityRegion, Verdict, run_monte_carlo,
    simulate_trajectory, wilson_interval,
};
