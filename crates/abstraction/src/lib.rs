//! # abstraction: grids, tensor-structured transition operators, ε-labels and δ₃
//!
//! Finite abstractions of continuous-state models for robust synthesis: uniform grids over
//! state boxes with gridded inputs ([`grid`]), Bellman operators that apply one backup
//! without storing the transition matrix ([`tensor`]), an explicit CSR builder for small or
//! general models and as the oracle of the matrix-free ones ([`sparse`]), ε-labels
//! ([`labels`]), structured δ fields ([`delta`]), the gridding relation `(ε, δ₃)`
//! ([`relation`]), memory estimates checked before allocating ([`memory`]) and Storm DRN
//! export ([`drn`]). It does no file I/O and prints nothing.
//!
//! **When not to use it:** for models whose noise is not additive diagonal Gaussian, or whose
//! dynamics couple every axis to many others, the tensor operators do not apply; build an
//! explicit model ([`sparse::build_sparse_from_fn`] or your own [`gmdp_core::FiniteMdp`])
//! instead. Synthesis itself lives in `synth`.
//!
//! ## The mathematics
//!
//! The abstraction of a gMDP (Definition 1 of Schön, Haesaert, Soudjani, *Formal Control for
//! Uncertain Systems via Contract-Based Probabilistic Surrogates*) on a grid with cell centres
//! `x̂` and inputs `û` has the kernel `P(x̂' | x̂, û) = Πᵢ kᵢ(x̂'_i | mean_i(x̂, û))` for
//! `x⁺ = f(x, u) + w`, `w ~ N(0, diag(σ²))`, with per-axis means
//! `mean_i = a_ii x_i + a_ip x_p + b_i · u + c_i` ([`model`]). Two kernels:
//!
//! - *exact*: `kᵢ(j | m) = Φ((e_{j+1} − m)/σᵢ) − Φ((e_j − m)/σᵢ)` (grid error ±h/2);
//! - *compatible* with the reference toolbox SySCoRe: the mean snapped to its cell `k`,
//!   `kᵢ(j | k) = c(|j − k|)`, `c(d) = Φ((d + ½)h/σ) − Φ((d − ½)h/σ)`, entries below a
//!   tolerance zeroed (grid error ±h).
//!
//! Mass leaving the grid is lost and valued at `w_outside` (0 for a lower bound: failure).
//! Kernel entries are rounded down, so lower bounds stay lower bounds.
//!
//! The gridding relation is an `(ε, δ)`-sub-simulation relation (Definition 5) between the
//! abstraction and the nominal model, `R = {‖x − x̂‖_D ≤ ε}`, found by the coupling-compensator
//! LMIs of the reference toolbox (feature `sdp`) or a norm bound, and re-verified; its δ₃
//! composes with δ₁, δ₂ by the transitivity the paper uses in §6 (δ = δ₁ + δ₂ + δ₃).
//!
//! ## Features
//!
//! - `sdp` (default): the LMI route of [`relation::gridding_relation`] through clarabel's
//!   PSD cones. It links the system OpenBLAS/LAPACK (Debian: `libopenblas-dev
//!   liblapack-dev libgfortran-12-dev`). Without it δ₃ comes from the norm-bound route and
//!   [`relation::GriddingRelation::route`] says so.
//!
//! ## Example
//!
//! ```
//! use abstraction::grid::{Grid, InputGrid};
//! use abstraction::memory::MemoryLimit;
//! use abstraction::model::FactoredModel;
//! use abstraction::tensor::{ExactOperator, OperatorConfig};
//! use gmdp_core::{AxisBox, BellmanOperator, ConstCellDelta, Par};
//! use nalgebra::DMatrix;
//!
//! // v⁺ = 0.8 v + 0.5 u + w_v, s⁺ = s + 0.5 v + w_s on [0, 3] × [0, 3.5], 20 × 24 cells.
//! let grid = Grid::new(AxisBox::new(vec![0.0, 0.0], vec![3.0, 3.5])?, vec![20, 24])?;
//! let inputs = InputGrid::linspace(&AxisBox::new(vec![-5.0], vec![5.0])?, &[5])?;
//! let a = DMatrix::from_row_slice(2, 2, &[0.8, 0.0, 0.5, 1.0]);
//! let b = DMatrix::from_row_slice(2, 1, &[0.5, 0.0]);
//! let model = FactoredModel::from_linear(grid, inputs, &a, &b, None, &[0.45, 0.32])?;
//! let op = ExactOperator::new(model, &OperatorConfig::with_limit(MemoryLimit::gib(1.0)))?;
//!
//! // One backup of W = 1 on the upper half of s (a reach step), lower bound (w_outside = 0).
//! let n = op.n_states();
//! let mut w: Vec<f64> = (0..n).map(|s| if s % 24 >= 12 { 1.0 } else { 0.0 }).collect();
//! let (mut value, mut policy) = (vec![0.0; n], vec![0u16; n]);
//! op.backup(&mut w, 0.0, &ConstCellDelta(0.02), Par::Rayon, &mut value, Some(&mut policy));
//! assert!(value.iter().all(|v| *v <= 1.0 - 0.02 + 1e-12));
//! # Ok::<(), abstraction::error::AbstractionError>(())
//! ```

#![warn(missing_docs)]

pub(crate) mod contract;
pub mod delta;
pub mod drn;
pub mod error;
pub mod grid;
pub mod kernel;
pub mod labels;
pub mod memory;
pub mod model;
pub mod relation;
#[cfg(feature = "sdp")]
pub(crate) mod sdp;
mod shared;
pub mod sparse;
pub mod tensor;

pub use delta::GridCellDelta;
pub use drn::{DrnModel, read_drn, write_drn};
pub use error::{AbstractionError, IoSource, Result};
pub use grid::{Grid, GridSpec, InputGrid};
pub use kernel::GriddingMode;
pub use labels::{EpsLabelling, LabelFaces, LabelNorm, LabelSpec, RegionStatus};
pub use memory::{MemoryEstimate, MemoryLimit};
pub use model::FactoredModel;
pub use relation::{
    GriddingProblem, GriddingRelation, LmiSettings, Route, gridding_relation, relation_ball,
};
pub use sparse::{build_sparse, build_sparse_from_fn};
pub use tensor::{CompatibleOperator, ExactOperator, OperatorConfig};
