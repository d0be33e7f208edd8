//! # synth: scLTL automata, robust value iteration, policies and refinement
//!
//! This crate turns a finite abstraction (anything implementing
//! [`gmdp_core::BellmanOperator`]) and a specification in syntactically co-safe LTL into a
//! robust controller with a sound lower bound on its satisfaction probability. It knows no
//! grid and no dynamics: the operator, the labelling ([`gmdp_core::Labelling`]), the δ field
//! ([`gmdp_core::CellDelta`]) and the cell lookup ([`gmdp_core::CellLocator`]) come from the
//! caller (crate `abstraction` for grids, [`gmdp_core::FiniteMdp`] for explicit models).
//!
//! Do not use it for specifications outside scLTL (safety with `G`, general LTL): the
//! automaton construction rejects them, and a reachability value iteration would not be the
//! right algorithm for them. It does no file I/O and prints nothing; progress goes to an
//! [`Observer`].
//!
//! ## The mathematics
//!
//! - [`scltl`]: the grammar of §2.2 of Schön, Haesaert, Soudjani, *Formal Control for
//!   Uncertain Systems via Contract-Based Probabilistic Surrogates*:
//!   `ψ ::= true | p | ¬p | ψ ∨ ψ | ψ ∧ ψ | ψ U ψ | X ψ` (plus `F ψ = true U ψ`), and the
//!   good-prefix semantics on finite words.
//! - [`dfa`]: the minimal DFA of the good prefixes, by formula progression and Moore
//!   minimisation; accepting (value 1) and sink (value 0) states identified; the active
//!   states grouped into SCCs in reverse topological order.
//! - [`value`]: robust value iteration on the product with the abstraction,
//!   `W_q(x̂′) = min_{a ∈ L_ε(x̂′)} V(τ(q, a), x̂′)` and
//!   `V_q(x̂) ← clip_[0,1](max_û E[W_q | x̂, û] − δ(x̂, û))`. With an `(ε, δ)`
//!   sub-simulation relation between the abstraction and the concrete system (§6: the δ of
//!   the three relations summed by transitivity), the lower bound computed here bounds the
//!   concrete satisfaction probability of the refined controller from below (Theorem 1 and
//!   the robust synthesis of the paper's §6). Lower bounds are sound after every sweep.
//!   A run can be checkpointed through its [`Observer`] ([`Checkpoint`], [`SynthState`]) and
//!   continued bit-identically with [`synthesize_from`].
//! - [`policy`]: the stationary policy per DFA state, bit-packed.
//! - [`refine`]: the concrete controller (concrete state → abstract point → related cell
//!   at the first step, then the cell the gridding relation's coupling gives → policy input,
//!   DFA updated from concrete outputs), the value at an initial state under the
//!   containing-cell and best-cell-within-ε conventions with the concrete first letter, and a
//!   DFA monitor. docs/soundness.md has the proof that the bound holds for this controller.
//!
//! ## Features
//!
//! None; parallelism is chosen per call through [`gmdp_core::Par`] and results are bitwise
//! identical at any thread count.
//!
//! ## Example
//!
//! From a formula and an explicit model to a value, a policy and the allocation-free pieces:
//!
//! ```
//! use gmdp_core::{ConstCellDelta, FiniteMdp, LabelTable, Par, StateId};
//! use synth::{Dfa, Stopping, SynthConfig, NoObserver, synthesize};
//!
//! // Three cells on a line; input 0 waits, input 1 moves right w.p. 0.8 (0.2 is lost).
//! let mdp = FiniteMdp::from_rows(3, 2, |s, u| match (s.index(), u.index()) {
//!     (2, _) => vec![(StateId::new(2), 1.0)],
//!     (i, 0) => vec![(StateId::new(i), 1.0)],
//!     (i, _) => vec![(StateId::new(i + 1), 0.8)],
//! })?;
//! let props = vec!["goal".to_string()];
//! let labels = LabelTable::from_cells(props.clone(), vec![vec![0], vec![0], vec![1]]);
//! let dfa = Dfa::from_formula_text("F goal", &props)?;
//! let config = SynthConfig {
//!     stopping: Stopping::Converge { threshold: 1e-12, max_sweeps: 1000 },
//!     upper_bound: false,
//!     par: Par::Seq,
//! };
//! let result = synthesize(&mdp, &labels, &dfa, &ConstCellDelta(0.05), &config, &mut NoObserver)?;
//! let q = dfa.initial();
//! // V(1) = 0.8 − 0.05 = 0.75, V(0) = 0.8 · 0.75 − 0.05 = 0.55.
//! assert!((result.lower.get(q, StateId::new(0)) - 0.55).abs() < 1e-12);
//! assert_eq!(result.policy.input(q, StateId::new(0)).unwrap().index(), 1);
//! assert_eq!(result.stop.as_str(), "converged");
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

#![warn(missing_docs)]

pub mod dfa;
pub mod error;
pub mod policy;
pub mod refine;
pub mod scltl;
pub mod value;

pub use dfa::{Dfa, Scc, StateKind};
pub use error::SynthError;
pub use policy::{PackedInputs, Policy, bits_per_input};
pub use refine::{
    AbstractMap, CellChoice, CouplingRule, DfaMonitor, EpsBall, InitialValue, LookupScratch,
    MeanMap, OutputLabelling, RefinedController, RefinedMemory, Refinement, choose_cell,
    initial_value, initial_value_unknown_letter,
};
pub use scltl::{Formula, ParseError};
pub use value::{
    Bound, Checkpoint, NoObserver, Observer, SccReport, StopReason, Stopping, SweepEvent,
    SynthConfig, SynthState, Synthesis, ValueField, ValueReal, check_resume_state, memory_estimate,
    memory_estimate_for, memory_estimate_in, memory_estimate_with, synthesize, synthesize_from,
    synthesize_in, uses_narrow_argmax,
};
