//! The paper's open conventions, each an explicit switch (docs/reproduction.md explains them).

use std::fmt;
use std::str::FromStr;

use gmdp_core::{CoreError, Covariance};

/// How to read the `c` of the paper's `N(· | 0, c)`.
///
/// The appendix writes `Σ = diag(0.2, 0.1, 0.2, 0.1)` and `σ_ξ² = 10⁻³` (variances), yet
/// some headline numbers (δ₁ = 0 %) only fit a standard-deviation reading. The reading is
/// applied to every noise entry of a scenario alike.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum NoiseReading {
    /// `c` is a variance σ².
    Variance,
    /// `c` is a standard deviation σ.
    StdDev,
}

impl NoiseReading {
    /// Both readings, in report order.
    pub const ALL: [NoiseReading; 2] = [NoiseReading::Variance, NoiseReading::StdDev];

    /// The covariance `diag(c)` under this reading.
    pub fn covariance(self, c: &[f64]) -> Result<Covariance, CoreError> {
        match self {
            NoiseReading::Variance => Covariance::from_variances(c),
            NoiseReading::StdDev => Covariance::from_std_devs(c),
        }
    }

    /// The standard deviation of one entry under this reading.
    pub fn std_dev(self, c: f64) -> f64 {
        match self {
            NoiseReading::Variance => c.sqrt(),
            NoiseReading::StdDev => c,
        }
    }

    /// The name used on the command line and in JSON (`variance`, `std-dev`).
    pub fn as_str(self) -> &'static str {
        match self {
            NoiseReading::Variance => "variance",
            NoiseReading::StdDev => "std-dev",
        }
    }

    /// The JSON key of this reading in reports (`variance`, `std_dev`).
    pub fn json_key(self) -> &'static str {
        match self {
            NoiseReading::Variance => "variance",
            NoiseReading::StdDev => "std_dev",
        }
    }
}

impl fmt::Display for NoiseReading {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for NoiseReading {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "variance" | "var" => Ok(NoiseReading::Variance),
            "std-dev" | "std_dev" | "stddev" | "std" => Ok(NoiseReading::StdDev),
            other => Err(format!("unknown noise reading '{other}' (expected variance or std-dev)")),
        }
    }
}

/// Which exits of the environment's region of validity discard a Monte-Carlo run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DiscardRule {
    /// The paper's rule (§6): any exit of `X^E` stops and discards the run.
    AllExits,
    /// Only lateral exits (β, dΨ, Ψ, s_y) discard; a longitudinal exit (v, s_x) leaves the
    /// safe set `P_S = X^A × X^E` and counts as a failure, as the specification says.
    LateralOnly,
}

impl DiscardRule {
    /// The command-line name.
    pub fn as_str(self) -> &'static str {
        match self {
            DiscardRule::AllExits => "all-exits",
            DiscardRule::LateralOnly => "lateral-only",
        }
    }
}

impl FromStr for DiscardRule {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "all-exits" | "paper" => Ok(DiscardRule::AllExits),
            "lateral-only" => Ok(DiscardRule::LateralOnly),
            other => {
                Err(format!("unknown discard rule '{other}' (expected all-exits or lateral-only)"))
            }
        }
    }
}
