//! The scenarios the command line knows by name.

use std::fmt;

use crate::cli::bad_input;

/// A named scenario.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ScenarioName {
    /// The paper's intersection case study.
    Intersection,
}

impl ScenarioName {
    /// Every known scenario, in listing order.
    pub const ALL: [ScenarioName; 1] = [ScenarioName::Intersection];

    /// The command-line name.
    pub fn as_str(self) -> &'static str {
        match self {
            ScenarioName::Intersection => "intersection",
        }
    }

    /// Looks a name up; the error lists the known names (exit code 2).
    pub fn parse(name: &str) -> anyhow::Result<Self> {
        Self::ALL.iter().copied().find(|s| s.as_str() == name).ok_or_else(|| {
            let known: Vec<&str> = Self::ALL.iter().map(|s| s.as_str()).collect();
            bad_input(format!(
                "--scenario: unknown scenario '{name}' (known: {})",
                known.join(", ")
            ))
        })
    }
}

impl fmt::Display for ScenarioName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}
