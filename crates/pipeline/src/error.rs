//! Errors of the pipeline: input errors (the caller can fix them: a model file, a setting, a
//! saved folder or checkpoint) apart from run failures (a library step or I/O that failed).
//!
//! Every input error names where it comes from: a model file's file, line and field
//! ([`ModelFileError`]), a setting (e.g. the command-line flag `--cells`), or a folder or file
//! and what is wrong with it. A caller tells them apart with [`PipelineError::is_input`]
//! (the `surrogate` binary exits with code 2 for them, 1 for run failures).

use std::path::PathBuf;

use abstraction::AbstractionError;
use gmdp_core::CoreError;
use synth::SynthError;

pub use crate::modelfile::ModelFileError;

/// A wrong input: what the caller gave cannot be used.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum InputError {
    /// A field of a model file (file, line when known, field, what is wrong).
    #[error(transparent)]
    File(#[from] ModelFileError),
    /// A setting given by the caller, named as the caller knows it (a command-line flag such
    /// as `--cells`, or a field of an options struct).
    #[error("{setting}: {message}")]
    Setting {
        /// The setting (e.g. `--cells`).
        setting: String,
        /// What is wrong, with the value.
        message: String,
    },
    /// Inputs that cannot be used together, said in one line (e.g. no gridding relation
    /// exists for the given ε on the given grid).
    #[error("{0}")]
    Invalid(String),
    /// A saved controller folder, a checkpoint or another file given by path that cannot be
    /// used; `message` names the file inside it and what differs.
    #[error("{message}")]
    Folder {
        /// The folder (or file).
        path: PathBuf,
        /// What is wrong (one line, naming the file).
        message: String,
    },
}

impl InputError {
    /// A [`InputError::Setting`].
    pub fn setting(setting: impl Into<String>, message: impl Into<String>) -> Self {
        InputError::Setting { setting: setting.into(), message: message.into() }
    }

    /// A [`InputError::Folder`].
    pub fn folder(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        InputError::Folder { path: path.into(), message: message.into() }
    }
}

/// An error of the pipeline (see the module docs).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PipelineError {
    /// The input is wrong.
    #[error(transparent)]
    Input(#[from] InputError),
    /// A step of the abstraction failed (the step is named).
    #[error("{step}")]
    Abstraction {
        /// The step, e.g. `building the abstraction`.
        step: String,
        /// What failed.
        #[source]
        source: AbstractionError,
    },
    /// The synthesis failed.
    #[error("{step}")]
    Synth {
        /// The step.
        step: String,
        /// What failed.
        #[source]
        source: SynthError,
    },
    /// A model could not be built or simulated.
    #[error("{step}")]
    Core {
        /// The step.
        step: String,
        /// What failed.
        #[source]
        source: CoreError,
    },
    /// Reading or writing a file failed.
    #[error("{context}")]
    Io {
        /// What was done, with the file (`writing /tmp/x/value_q0.f64`).
        context: String,
        /// The file.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// Encoding or decoding JSON failed.
    #[error("JSON: {0}")]
    Json(#[from] serde_json::Error),
    /// A run failure without a library error behind it (one line).
    #[error("{0}")]
    Failed(String),
}

impl PipelineError {
    /// Whether the error is the caller's input ([`PipelineError::Input`]).
    pub fn is_input(&self) -> bool {
        matches!(self, PipelineError::Input(_))
    }

    /// An [`InputError::Setting`].
    pub fn setting(setting: impl Into<String>, message: impl Into<String>) -> Self {
        InputError::setting(setting, message).into()
    }

    /// An [`InputError::Folder`].
    pub fn folder(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        InputError::folder(path, message).into()
    }

    /// A [`PipelineError::Io`]: `context` says what was done with the file, e.g.
    /// `creating /tmp/x/header.json`.
    pub fn io(
        context: impl Into<String>,
        path: impl Into<PathBuf>,
        source: std::io::Error,
    ) -> Self {
        PipelineError::Io { context: context.into(), path: path.into(), source }
    }

    /// A [`PipelineError::Abstraction`] at `step`.
    pub fn abstraction(step: impl Into<String>, source: AbstractionError) -> Self {
        PipelineError::Abstraction { step: step.into(), source }
    }

    /// A [`PipelineError::Synth`] at `step`.
    pub fn synth(step: impl Into<String>, source: SynthError) -> Self {
        PipelineError::Synth { step: step.into(), source }
    }

    /// A [`PipelineError::Core`] at `step`.
    pub fn core(step: impl Into<String>, source: CoreError) -> Self {
        PipelineError::Core { step: step.into(), source }
    }
}

impl From<ModelFileError> for PipelineError {
    fn from(e: ModelFileError) -> Self {
        PipelineError::Input(InputError::File(e))
    }
}

/// The result type of the pipeline.
pub type Result<T, E = PipelineError> = std::result::Result<T, E>;
