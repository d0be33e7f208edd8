//! # pipeline: from a linear-Gaussian model to a refined controller, as a library
//!
//! The generic chain of the toolkit, one function per step ([`chain`]): the grid, the
//! gridding relation `(ε, δ)` (Definition 5 of Schön, Haesaert and Soudjani, *Formal Control
//! for Uncertain Systems via Contract-Based Probabilistic Surrogates*), the Bellman operator
//! and the ε-labels, the specification automaton, robust value iteration with δ, the lower
//! bound at the initial states, the refined controller and the Monte Carlo of the concrete
//! closed loop. On top of it:
//!
//! - [`modelfile`]: the model-file format (TOML, format 1; `docs/model-files.md`), validated
//!   once with errors that name the file, the line and the field;
//! - [`linear`]: the chain of a linear model file (settings with overrides, one [`linear::run`]);
//! - [`surrogate`]: the contract-based surrogate chain for any agent A, environment E and
//!   simulator S with an adversary (inclusion, δ₁, δ₂, δ₃, synthesis, refinement, Monte Carlo
//!   of `A × E`), and [`contract`]: contract files (TOML, format 2) that build it;
//! - [`soundness`]: the conventions that decide whether a bound is a guarantee
//!   (`guarantee` / `not_a_guarantee`, docs/soundness.md);
//! - [`saved`] and [`folder`]: the saved-controller format (one for every model kind, written
//!   as a unit and verified whole on loading), [`checkpoint`]: checkpoints of long value
//!   iterations, and [`rank_checkpoint`]: those of the distributed one (a file per rank and a
//!   manifest).
//!
//! The paper's case study (`scenarios`) is assembled from the same [`chain`] functions. Every
//! error is a [`PipelineError`]: input errors ([`InputError`]: a model file's field, a setting,
//! a folder) apart from run failures. Files are read and written only at paths the caller
//! gives; progress goes through [`synth::Observer`]; nothing prints.
//!
//! **When not to use it:** for models that are not linear-Gaussian on a box (use the library
//! crates `abstraction` and `synth` directly with your own operator), or for the paper's
//! intersection case study (`scenarios`).
//!
//! ## Features
//!
//! - `sdp` (default): the LMI route of the gridding relation (system OpenBLAS/LAPACK);
//!   without it δ comes from the sound norm-bound route.
//!
//! ## Example
//!
//! ```
//! use pipeline::linear::{self, Overrides, Settings};
//! use pipeline::modelfile::ModelFile;
//! use abstraction::MemoryLimit;
//!
//! let text = r#"
//! format = 1
//! name = "rail"
//! [model]
//! kind = "linear"
//! A = [[0.9]]
//! B = [[0.5]]
//! state_space = [[-10.0, 10.0]]
//! input_space = [[-1.0, 1.0]]
//! [model.noise]
//! std_devs = [0.5]
//! [regions]
//! goal = [[4.0, 6.0]]
//! [spec]
//! formula = "F goal"
//! [abstraction]
//! cells = [200]
//! inputs_per_axis = [3]
//! [relation]
//! epsilon = 0.1
//! delta = "computed"
//! [[initial_states]]
//! name = "start"
//! state = [0.0]
//! "#;
//! let file = ModelFile::parse(text, "rail.toml")?;
//! let settings = Settings::resolve(&file, &Overrides::default())?;
//! let run = linear::run(&file, settings, MemoryLimit::gib(1.0), &mut synth::NoObserver, None)?;
//! let p = run.initial[0].best_in_eps.expect("a related cell").value;
//! assert!(p > 0.0 && p <= 1.0 && run.settings.guarantee());
//! # Ok::<(), pipeline::PipelineError>(())
//! ```

#![warn(missing_docs)]

pub mod chain;
pub mod checkpoint;
pub mod contract;
pub mod distributed;
pub mod error;
pub mod folder;
pub mod limits;
pub mod linear;
pub mod modelfile;
pub mod rank_checkpoint;
pub mod saved;
pub mod soundness;
pub mod surrogate;
pub mod words;

pub use chain::{Abstraction, LinearSystem};
pub use error::{InputError, PipelineError, Result};
pub use linear::{Overrides, Run, Settings};
pub use modelfile::{ModelFile, ModelFileError};
pub use saved::{ModelKind, SavedFolder};
pub use soundness::{Conventions, FirstLetter, ReachSource, RefinementKind};
pub use words::{DeltaSource, Gridding};
