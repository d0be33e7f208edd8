//! Contract files: the method on the user's own agent, environment and simulator, without
//! Rust (format 2, `kind = "contract"`; `docs/model-files.md` documents the schema and
//! `docs/own-system.md` walks through writing one).
//!
//! A contract file names every variable and gives
//!
//! - `[agent]`: A, linear-Gaussian (`A`, `B`, parameter terms, noise), its boxes, the gridded
//!   inputs and `reduced` (the states A_r keeps: the projection F);
//! - `[environment]`: E, one expression per state over E's states, the agent's states (E
//!   observes `x^A`), E's parameters and the constants; its noise (optionally truncated) and
//!   its state box, the region of validity X^E;
//! - `[simulator]`: S, linear (`A`, parameter terms over E's parameters, observation gain `E`
//!   over A_r's states, disturbance gain `D`), and `project` (P: the E state each S state
//!   copies); S's noise is the marginal of E's on P;
//! - `[adversary]`: the hidden variables η and their box H, the family `n_η` (one expression
//!   per S state over S's states, A_r's states and η), the witness η* (over E's states, the
//!   agent's and E's parameters) and the nominal η̂ (`n̂ = n_η̂`, which must be affine);
//! - `[[regions]]` over the proxy state (A_r's states, then S's), `[spec]`, `[abstraction]`,
//!   `[relation]`, `[synthesis]`, `[[initial_states]]` (states of A and E) and `[simulation]`
//!   as in linear model files.
//!
//! [`ContractFile::parse`] validates the file once into a [`crate::surrogate::SurrogateCase`]
//! and the run settings; every error names the file, the line and the field, and for an
//! expression the column.

mod schema;
pub mod situations;

use abstraction::LabelFaces;
use synth::CellChoice;

pub use schema::{DEFAULT_PROOF_BOXES, FORMAT, MAX_PROOF_BOXES, is_contract};

use crate::modelfile::{ModelFileError, RelationSpec, SimulationSpec, SynthesisSpec};
use crate::surrogate::SurrogateCase;
use crate::{DeltaSource, Gridding};

/// A named initial state of `A × E`.
#[derive(Clone, Debug, PartialEq)]
pub struct ContractInitial {
    /// The name.
    pub name: String,
    /// A's state.
    pub agent: Vec<f64>,
    /// E's state.
    pub environment: Vec<f64>,
}

impl ContractInitial {
    /// The state of `A × E` (A's, then E's).
    pub fn concrete(&self) -> Vec<f64> {
        let mut x = self.agent.clone();
        x.extend_from_slice(&self.environment);
        x
    }
}

/// A validated contract file.
#[derive(Clone, Debug)]
pub struct ContractFile {
    /// Where it came from.
    pub origin: String,
    /// Its text.
    pub text: String,
    /// `name`.
    pub name: String,
    /// `description`.
    pub description: String,
    /// The models.
    pub case: SurrogateCase,
    /// `abstraction.cells`.
    pub cells: Vec<usize>,
    /// `abstraction.gridding`.
    pub gridding: Gridding,
    /// `abstraction.labels`.
    pub labels: LabelFaces,
    /// `[relation]`.
    pub relation: RelationSpec,
    /// `[synthesis]`.
    pub synthesis: SynthesisSpec,
    /// `[[initial_states]]`.
    pub initial_states: Vec<ContractInitial>,
    /// `[simulation]`.
    pub simulation: SimulationSpec,
}

impl ContractFile {
    /// Parses and validates a contract file.
    ///
    /// # Errors
    /// A [`ModelFileError`] naming the file, the line and the field.
    pub fn parse(text: &str, origin: &str) -> Result<Self, ModelFileError> {
        schema::parse(text, origin)
    }

    /// The δ source of `[relation]`.
    pub fn delta(&self) -> DeltaSource {
        self.relation.delta
    }

    /// The initial-cell rule of `[synthesis]`.
    pub fn initial_cell(&self) -> CellChoice {
        self.synthesis.initial_cell
    }
}

#[cfg(test)]
mod tests;
