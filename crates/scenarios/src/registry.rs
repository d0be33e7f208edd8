//! The scenarios the command line knows by name, and the resolution of `--scenario NAME` /
//! `--model FILE` into a model.
//!
//! Besides the paper's intersection case study, the reference toolbox's tutorials are
//! shipped as model files (`data/*.toml`, compiled into the binary so that they resolve on
//! any machine): `carpark1d`, `carpark2d`, `carpark2d-36`, `package-delivery`.

use std::fmt;
use std::path::Path;

use pipeline::contract::ContractFile;
use pipeline::modelfile::{ModelFile, ModelFileError, read_model_text, schema};
use pipeline::{InputError, PipelineError};

use crate::intersection::file::{self as intersection_file, IntersectionFile};

/// A model file of any template: linear (`kind = "linear"`), the intersection case study
/// (`kind = "intersection"`) or a contract file (top-level `kind = "contract"`).
#[derive(Clone, Debug)]
pub enum AnyModelFile {
    /// A linear-Gaussian system.
    Linear(Box<ModelFile>),
    /// The intersection template.
    Intersection(Box<IntersectionFile>),
    /// A contract file (`kind = "contract"`, format 2).
    Contract(Box<ContractFile>),
}

impl AnyModelFile {
    /// Reads ([`read_model_text`]) and validates a file of any template.
    pub fn load(path: &Path) -> Result<(Self, String), ModelFileError> {
        let text = read_model_text(path)?;
        Ok((Self::parse(&text, &path.display().to_string())?, text))
    }

    /// Parses text of any template; `model.kind` decides.
    pub fn parse(text: &str, origin: &str) -> Result<Self, ModelFileError> {
        if pipeline::contract::is_contract(text) {
            Ok(Self::Contract(Box::new(ContractFile::parse(text, origin)?)))
        } else if schema::kind_of(text).as_deref() == Some("intersection") {
            Ok(Self::Intersection(Box::new(intersection_file::parse(text, origin)?)))
        } else {
            Ok(Self::Linear(Box::new(ModelFile::parse(text, origin)?)))
        }
    }
}

/// A named scenario.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ScenarioName {
    /// The paper's intersection case study.
    Intersection,
    /// SySCoRe's CarPark1D tutorial (`data/carpark1d.toml`).
    CarPark1d,
    /// SySCoRe's CarPark2D tutorial, 9 inputs (`data/carpark2d.toml`).
    CarPark2d,
    /// SySCoRe's CarPark2D tutorial, 36 inputs (`data/carpark2d-36.toml`).
    CarPark2d36,
    /// SySCoRe's PackageDelivery tutorial (`data/package-delivery.toml`).
    PackageDelivery,
}

impl ScenarioName {
    /// Every known scenario, in listing order.
    pub const ALL: [ScenarioName; 5] = [
        ScenarioName::Intersection,
        ScenarioName::CarPark1d,
        ScenarioName::CarPark2d,
        ScenarioName::CarPark2d36,
        ScenarioName::PackageDelivery,
    ];

    /// The command-line name.
    pub fn as_str(self) -> &'static str {
        match self {
            ScenarioName::Intersection => "intersection",
            ScenarioName::CarPark1d => "carpark1d",
            ScenarioName::CarPark2d => "carpark2d",
            ScenarioName::CarPark2d36 => "carpark2d-36",
            ScenarioName::PackageDelivery => "package-delivery",
        }
    }

    /// The shipped model file of a tutorial scenario: `(path in the repository, text)`.
    pub fn model_file(self) -> Option<(&'static str, &'static str)> {
        match self {
            ScenarioName::Intersection => None,
            ScenarioName::CarPark1d => {
                Some(("data/carpark1d.toml", include_str!("../data/carpark1d.toml")))
            }
            ScenarioName::CarPark2d => {
                Some(("data/carpark2d.toml", include_str!("../data/carpark2d.toml")))
            }
            ScenarioName::CarPark2d36 => {
                Some(("data/carpark2d-36.toml", include_str!("../data/carpark2d-36.toml")))
            }
            ScenarioName::PackageDelivery => {
                Some(("data/package-delivery.toml", include_str!("../data/package-delivery.toml")))
            }
        }
    }

    /// Looks a name up; the error lists the known names.
    pub fn parse(name: &str) -> Result<Self, InputError> {
        Self::ALL.iter().copied().find(|s| s.as_str() == name).ok_or_else(|| {
            let known: Vec<&str> = Self::ALL.iter().map(|s| s.as_str()).collect();
            InputError::setting(
                "--scenario",
                format!("unknown scenario '{name}' (known: {})", known.join(", ")),
            )
        })
    }

    /// The error of a subcommand that only knows the intersection.
    pub fn intersection_only(self, what: &str) -> InputError {
        InputError::setting(
            format!("--scenario {self}"),
            format!(
                "{what} exists for the intersection case study only (try `surrogate check --scenario {self}`)"
            ),
        )
    }
}

impl fmt::Display for ScenarioName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// What `--scenario NAME` or `--model FILE` resolves to.
#[derive(Clone, Debug)]
pub enum Source {
    /// The intersection case study: the built-in parameters (`--scenario intersection`) or
    /// a `kind = "intersection"` model file.
    Intersection(Option<Box<IntersectionFile>>),
    /// A linear model file (shipped or the user's), with its text.
    Linear {
        /// The validated file.
        file: Box<ModelFile>,
        /// Its text (saved with controllers, fingerprinted by checkpoints).
        text: String,
    },
    /// A contract file: the surrogate chain on the user's agent, environment and simulator.
    Contract(Box<ContractFile>),
}

impl Source {
    /// The scenario's name.
    pub fn name(&self) -> String {
        match self {
            Source::Intersection(None) => "intersection".into(),
            Source::Intersection(Some(f)) => f.name.clone(),
            Source::Linear { file, .. } => file.name.clone(),
            Source::Contract(f) => f.name.clone(),
        }
    }
}

/// Resolves exactly one of `--scenario NAME` and `--model FILE`.
///
/// # Errors
/// An input error: neither or both given, an unknown name, a model file that does not load.
pub fn resolve(scenario: Option<&str>, model: Option<&Path>) -> Result<Source, PipelineError> {
    match (scenario, model) {
        (Some(_), Some(_)) => {
            Err(InputError::Invalid("give either --scenario NAME or --model FILE, not both".into())
                .into())
        }
        (None, None) => {
            Err(InputError::Invalid("give --scenario NAME or --model FILE".into()).into())
        }
        (Some(name), None) => {
            let s = ScenarioName::parse(name)?;
            match s.model_file() {
                None => Ok(Source::Intersection(None)),
                Some((path, text)) => {
                    let file = ModelFile::parse(text, path)?;
                    Ok(Source::Linear { file: Box::new(file), text: text.to_string() })
                }
            }
        }
        (None, Some(path)) => {
            let (any, text) = AnyModelFile::load(path)?;
            Ok(match any {
                AnyModelFile::Linear(file) => Source::Linear { file, text },
                AnyModelFile::Intersection(f) => Source::Intersection(Some(f)),
                AnyModelFile::Contract(f) => Source::Contract(f),
            })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_shipped_scenario_resolves() {
        for s in ScenarioName::ALL {
            let src = resolve(Some(s.as_str()), None).unwrap();
            assert_eq!(src.name(), s.as_str());
        }
        let e = resolve(Some("carpark3d"), None).unwrap_err();
        assert!(e.to_string().contains("known: intersection, carpark1d"), "{e}");
        assert!(resolve(None, None).is_err());
        assert!(resolve(Some("carpark2d"), Some(Path::new("x.toml"))).is_err());
    }
}
