//! Errors of the abstraction crate: every variant names the field or quantity and the value.

use gmdp_core::CoreError;
use thiserror::Error;

const GIB: f64 = 1024.0 * 1024.0 * 1024.0;

/// What went wrong while building a grid, an operator, a labelling, a relation or an export.
#[derive(Debug, Clone, PartialEq, Error)]
#[non_exhaustive]
pub enum AbstractionError {
    /// A parameter is invalid (a parameter error: the caller can fix it).
    #[error("{field}: {reason}")]
    Invalid {
        /// The field or argument.
        field: &'static str,
        /// What is wrong, with the offending value.
        reason: String,
    },
    /// The memory estimate of an operator or a synthesis exceeds the configured limit.
    #[error(
        "{what}: estimated memory {estimate_bytes} bytes ({:.2} GiB) exceeds the limit of {limit_bytes} bytes ({:.2} GiB)",
        *estimate_bytes as f64 / GIB,
        *limit_bytes as f64 / GIB
    )]
    MemoryLimit {
        /// What was about to be allocated.
        what: String,
        /// The estimate in bytes.
        estimate_bytes: u64,
        /// The limit in bytes (a setting).
        limit_bytes: u64,
    },
    /// The dynamics do not have the per-axis structure an operator needs.
    #[error("unsupported dynamics structure: {reason}")]
    Structure {
        /// Which coupling breaks the structure.
        reason: String,
    },
    /// A vocabulary-level validation failed.
    #[error(transparent)]
    Core(#[from] CoreError),
    /// The gridding relation could not be established (a run error).
    #[error("gridding relation: {reason}")]
    Relation {
        /// Why.
        reason: String,
    },
    /// A numerical routine (SVD, symmetric eigen-decomposition, Cholesky, the SDP) failed or
    /// produced a non-finite result on the named quantity (e.g. entries so large that
    /// products overflow).
    #[error("numerical failure in {what}: {reason}")]
    Numeric {
        /// The quantity (matrix) the routine ran on.
        what: &'static str,
        /// What happened, with the offending value when there is one.
        reason: String,
    },
    /// A DRN file could not be parsed.
    #[error("DRN line {line}: {reason}")]
    Drn {
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        reason: String,
    },
    /// Writing an export failed; the I/O error is kept as the source.
    #[error("writing the export failed: {0}")]
    Io(#[source] IoSource),
}

/// The I/O error behind [`AbstractionError::Io`]: shared, so that the error stays `Clone`, and
/// compared by kind and message.
#[derive(Clone, Debug)]
pub struct IoSource(std::sync::Arc<std::io::Error>);

impl IoSource {
    /// The I/O error.
    pub fn get(&self) -> &std::io::Error {
        &self.0
    }
}

impl From<std::io::Error> for IoSource {
    fn from(e: std::io::Error) -> Self {
        Self(std::sync::Arc::new(e))
    }
}

impl PartialEq for IoSource {
    fn eq(&self, other: &Self) -> bool {
        self.0.kind() == other.0.kind() && self.0.to_string() == other.0.to_string()
    }
}

impl std::fmt::Display for IoSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        self.0.fmt(f)
    }
}

impl std::error::Error for IoSource {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        self.0.source()
    }
}

impl From<std::io::Error> for AbstractionError {
    fn from(e: std::io::Error) -> Self {
        AbstractionError::Io(e.into())
    }
}

/// Result alias of this crate.
pub type Result<T, E = AbstractionError> = std::result::Result<T, E>;

pub(crate) fn invalid(field: &'static str, reason: impl Into<String>) -> AbstractionError {
    AbstractionError::Invalid { field, reason: reason.into() }
}
