//! Memory estimates of operators and of a synthesis run on them, checked before allocating.
//!
//! Every operator of this crate has a `memory_estimate` that can be computed from the grid
//! sizes alone; its constructor compares the estimate with a [`MemoryLimit`] (a setting) and
//! refuses with [`AbstractionError::MemoryLimit`] *before* it allocates. The synthesis'
//! own arrays (values, W, argmax, policy) are estimated by `synth::memory_estimate_with`;
//! callers add the two.

use crate::error::{AbstractionError, Result};

/// An upper limit on the bytes an operation may allocate (a setting, not a tolerance).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MemoryLimit {
    /// The limit in bytes.
    pub bytes: u64,
}

impl MemoryLimit {
    /// No limit.
    pub const UNLIMITED: MemoryLimit = MemoryLimit { bytes: u64::MAX };

    /// A limit of `gib` GiB (rounded down to whole bytes).
    pub fn gib(gib: f64) -> Self {
        MemoryLimit { bytes: (gib.max(0.0) * 1024.0 * 1024.0 * 1024.0) as u64 }
    }
}

/// A memory estimate: named parts in bytes.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct MemoryEstimate {
    /// `(what, bytes)`, in the order they were added.
    pub parts: Vec<(String, u64)>,
}

impl MemoryEstimate {
    /// An empty estimate.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds a part (saturating).
    pub fn add(&mut self, what: impl Into<String>, bytes: u64) -> &mut Self {
        self.parts.push((what.into(), bytes));
        self
    }

    /// Adds every part of `other`, prefixed.
    pub fn extend_from(&mut self, prefix: &str, other: &MemoryEstimate) -> &mut Self {
        for (w, b) in &other.parts {
            self.parts.push((format!("{prefix}{w}"), *b));
        }
        self
    }

    /// The total in bytes (saturating).
    pub fn total(&self) -> u64 {
        self.parts.iter().fold(0u64, |acc, (_, b)| acc.saturating_add(*b))
    }

    /// `Ok` when the total is within `limit`, else [`AbstractionError::MemoryLimit`] naming
    /// `what`, the estimate and the limit.
    pub fn check(&self, what: &str, limit: MemoryLimit) -> Result<()> {
        let total = self.total();
        if total > limit.bytes {
            return Err(AbstractionError::MemoryLimit {
                what: what.to_string(),
                estimate_bytes: total,
                limit_bytes: limit.bytes,
            });
        }
        Ok(())
    }
}

/// Bytes of `count` values of `bytes_each` (saturating).
pub(crate) fn bytes_of(count: u128, bytes_each: u128) -> u64 {
    u64::try_from(count.saturating_mul(bytes_each)).unwrap_or(u64::MAX)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn limit_error_names_estimate_and_limit() {
        let mut e = MemoryEstimate::new();
        e.add("a", 3 << 30).add("b", 1 << 30);
        assert_eq!(e.total(), 4 << 30);
        let err = e.check("exact operator", MemoryLimit::gib(2.0)).unwrap_err();
        let text = err.to_string();
        assert!(text.contains("exact operator"), "{text}");
        assert!(text.contains("4294967296"), "{text}");
        assert!(text.contains("2147483648"), "{text}");
        assert!(e.check("x", MemoryLimit::gib(4.0)).is_ok());
        let mut s = MemoryEstimate::new();
        s.add("c", 5).extend_from("op: ", &e);
        assert_eq!(s.total(), 5 + (4 << 30));
        assert_eq!(s.parts[1].0, "op: a");
    }
}
