//! Errors of the relations crate: invalid problems, never failed relations.
//!
//! A relation that does not hold is a *verdict* with a counterexample (see
//! [`crate::inclusion::Inclusion`]), not an error. Errors report problems that cannot be
//! checked as posed: sizes that do not fit, models outside the supported class, bad numbers.

use gmdp_core::CoreError;
use thiserror::Error;

/// A relation problem could not be checked as posed.
#[derive(Debug, Clone, PartialEq, Error)]
#[non_exhaustive]
pub enum RelationError {
    /// A vocabulary constructor rejected a value.
    #[error(transparent)]
    Core(#[from] CoreError),
    /// Two sizes that must agree do not.
    #[error("{field} has dimension {got}, expected {expected}")]
    Dimension {
        /// What has the wrong size.
        field: &'static str,
        /// The size it should have.
        expected: usize,
        /// The size it has.
        got: usize,
    },
    /// A model lies outside the class a check supports.
    #[error("{model}: {what} is not supported here ({reason})")]
    Unsupported {
        /// The model's name.
        model: String,
        /// The unsupported feature.
        what: &'static str,
        /// Why, and what is supported instead.
        reason: String,
    },
    /// A number lies outside its range.
    #[error("{field} = {value} is outside {range}")]
    OutOfRange {
        /// The field.
        field: &'static str,
        /// The value.
        value: f64,
        /// The allowed range.
        range: &'static str,
    },
    /// A map is not a coordinate selection.
    #[error("{field}: {reason}")]
    NotASelection {
        /// The map.
        field: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// Two relations or contracts that must fit together do not.
    #[error("{what} do not fit together: {reason}")]
    Mismatch {
        /// What was combined.
        what: &'static str,
        /// Why it does not fit.
        reason: String,
    },
}

/// Result alias of this crate.
pub type Result<T, E = RelationError> = std::result::Result<T, E>;

pub(crate) fn check_dim(field: &'static str, expected: usize, got: usize) -> Result<()> {
    if expected != got {
        return Err(RelationError::Dimension { field, expected, got });
    }
    Ok(())
}
