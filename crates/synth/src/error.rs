//! The errors of synthesis: parameter errors (bad configuration or mismatched inputs).
//!
//! Parse errors of formulas have their own type, [`crate::scltl::ParseError`], because they
//! carry a position and a caret line.

use crate::scltl::ParseError;

/// What can go wrong when building an automaton or running a synthesis.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum SynthError {
    /// The formula did not parse (or lies outside scLTL).
    #[error(transparent)]
    Parse(#[from] ParseError),
    /// The formula names a proposition the labelling does not know.
    #[error(
        "the formula uses proposition '{name}', which is not among the labelling's propositions [{known}]"
    )]
    UnknownProposition {
        /// The unknown name.
        name: String,
        /// The known names, comma-separated.
        known: String,
    },
    /// Too many propositions for an explicit alphabet.
    #[error("{count} atomic propositions: an explicit DFA alphabet supports at most {max}")]
    TooManyPropositions {
        /// How many were given.
        count: usize,
        /// The limit.
        max: usize,
    },
    /// A formula tree nests deeper than the parser's limit (built by hand, not parsed).
    #[error("the formula nests {depth} levels deep; at most {max}")]
    FormulaTooDeep {
        /// Its depth.
        depth: usize,
        /// The limit ([`crate::scltl::MAX_DEPTH`]).
        max: usize,
    },
    /// A formula's automaton would exceed the caps.
    #[error(
        "the formula's automaton needs more than {max_states} states or {max_transitions} transitions (reached {states} states; formula of {formula_size} operators and atoms over {propositions} propositions): simplify the formula or split it"
    )]
    AutomatonTooLarge {
        /// States constructed when the cap was reached.
        states: usize,
        /// The state cap ([`crate::dfa::MAX_STATES`]).
        max_states: usize,
        /// The transition cap ([`crate::dfa::MAX_TRANSITIONS`]).
        max_transitions: usize,
        /// Nodes of the formula tree.
        formula_size: usize,
        /// Propositions of the alphabet.
        propositions: usize,
    },
    /// A policy table holds an entry that is not an input index (e.g. a damaged file).
    #[error(
        "policy table {table}: cell {cell} holds input {entry}, but there are {n_inputs} inputs"
    )]
    InvalidPolicy {
        /// The DFA state of the table.
        table: usize,
        /// The cell.
        cell: usize,
        /// The entry.
        entry: u32,
        /// Number of inputs.
        n_inputs: usize,
    },
    /// A hand-written automaton is malformed.
    #[error("DFA: {what}")]
    BadAutomaton {
        /// What is wrong.
        what: String,
    },
    /// Two inputs of a synthesis disagree in size.
    #[error("{field}: expected {expected}, got {got}")]
    SizeMismatch {
        /// Which quantity.
        field: &'static str,
        /// The size the other inputs imply.
        expected: usize,
        /// The size given.
        got: usize,
    },
    /// The labelling and the automaton do not use the same propositions.
    #[error("the labelling's propositions [{labelling}] differ from the automaton's [{automaton}]")]
    PropositionMismatch {
        /// The labelling's propositions.
        labelling: String,
        /// The automaton's propositions.
        automaton: String,
    },
    /// A labelling letter uses a proposition bit the automaton does not have.
    #[error(
        "letter {letter:#b} of letter set {set} uses a proposition bit beyond the automaton's {n_props}"
    )]
    LetterOutOfAlphabet {
        /// The letter.
        letter: u32,
        /// The letter-set id.
        set: usize,
        /// Number of propositions of the automaton.
        n_props: usize,
    },
    /// A checkpoint given to resume from does not fit the synthesis.
    #[error("cannot resume: {reason}")]
    BadResume {
        /// What does not fit.
        reason: String,
    },
    /// The observer could not take a checkpoint (e.g. writing it failed).
    #[error("checkpoint failed: {reason}")]
    Checkpoint {
        /// The observer's message.
        reason: String,
    },
    /// A configuration value is out of range.
    #[error("{field} = {value} is out of range (expected {range})")]
    OutOfRange {
        /// Which setting.
        field: &'static str,
        /// The value given.
        value: f64,
        /// The admissible range.
        range: &'static str,
    },
}
