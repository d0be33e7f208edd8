//! Errors of the vocabulary crate: every variant names the field and the offending value.

use thiserror::Error;

/// A parameter given to a constructor of this crate was invalid.
///
/// The variants locate the failure (which field, which index, which value) so that a
/// caller can turn them into a one-line message without extra context.
#[derive(Debug, Clone, PartialEq, Error)]
#[non_exhaustive]
pub enum CoreError {
    /// A number was NaN or infinite.
    #[error("{field}[{index}] is not finite: {value}")]
    NotFinite {
        /// The field that held the value.
        field: &'static str,
        /// Index inside the field.
        index: usize,
        /// The value.
        value: f64,
    },
    /// Two sizes that must agree do not.
    #[error("{field} has dimension {got}, expected {expected}")]
    DimensionMismatch {
        /// The field with the wrong size.
        field: &'static str,
        /// The size it should have.
        expected: usize,
        /// The size it has.
        got: usize,
    },
    /// A box has lower > upper on some axis.
    #[error("{field}: axis {axis} is inverted (lower {lower} > upper {upper})")]
    InvertedBox {
        /// The field holding the box.
        field: &'static str,
        /// The axis.
        axis: usize,
        /// Lower bound on that axis.
        lower: f64,
        /// Upper bound on that axis.
        upper: f64,
    },
    /// A box or set that must have positive volume is empty or degenerate.
    #[error("{field}: axis {axis} is empty (lower {lower} = upper {upper})")]
    EmptyBox {
        /// The field holding the box.
        field: &'static str,
        /// The axis.
        axis: usize,
        /// Lower bound on that axis.
        lower: f64,
        /// Upper bound on that axis.
        upper: f64,
    },
    /// A variance or standard deviation was not strictly positive.
    #[error("{field}[{index}] must be > 0, got {value}")]
    NotPositive {
        /// The field.
        field: &'static str,
        /// Index inside the field.
        index: usize,
        /// The value.
        value: f64,
    },
    /// A finite value whose use in f64 overflows or underflows (e.g. a standard deviation
    /// whose square, the variance, is 0 or ∞ in f64).
    #[error("{field}[{index}] = {value:e}: {reason}")]
    Unrepresentable {
        /// The field.
        field: &'static str,
        /// Index inside the field.
        index: usize,
        /// The value as given.
        value: f64,
        /// What goes wrong.
        reason: &'static str,
    },
    /// A covariance matrix is not symmetric.
    #[error(
        "covariance is not symmetric: entry ({row}, {col}) = {upper} but ({col}, {row}) = {lower}"
    )]
    NotSymmetric {
        /// Row of the upper entry.
        row: usize,
        /// Column of the upper entry.
        col: usize,
        /// Value at (row, col).
        upper: f64,
        /// Value at (col, row).
        lower: f64,
    },
    /// A covariance matrix is not positive definite: the Cholesky factorisation broke down.
    #[error("covariance is not positive definite (Cholesky pivot {pivot} is {value:e})")]
    NotPositiveDefinite {
        /// Index of the failing pivot.
        pivot: usize,
        /// The value of the pivot (≤ 0 or not finite).
        value: f64,
    },
    /// A number lies outside the range it must lie in.
    #[error("{field} = {value} is outside {range}")]
    OutOfRange {
        /// The field.
        field: &'static str,
        /// The value.
        value: f64,
        /// A human-readable description of the allowed range, e.g. `[0, 1]`.
        range: &'static str,
    },
    /// A truncated Gaussian has (numerically) no mass on its support.
    #[error("truncated noise has no mass on its support on axis {axis} (mass {mass:e})")]
    NoMassOnSupport {
        /// The axis.
        axis: usize,
        /// The computed mass.
        mass: f64,
    },
    /// A set of probabilities is invalid (e.g. the situation probabilities of Theorem 3).
    #[error("{field}: {reason}")]
    InvalidProbabilities {
        /// The field.
        field: &'static str,
        /// What is wrong.
        reason: String,
    },
}

/// Result alias of this crate.
pub type Result<T, E = CoreError> = std::result::Result<T, E>;

pub(crate) fn check_finite(field: &'static str, values: &[f64]) -> Result<()> {
    for (index, &value) in values.iter().enumerate() {
        if !value.is_finite() {
            return Err(CoreError::NotFinite { field, index, value });
        }
    }
    Ok(())
}

pub(crate) fn check_dim(field: &'static str, expected: usize, got: usize) -> Result<()> {
    if expected != got {
        return Err(CoreError::DimensionMismatch { field, expected, got });
    }
    Ok(())
}
