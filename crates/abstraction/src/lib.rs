//! abstraction (docs below).
#![warn(missing_docs)]

pub(crate) mod contract;
pub mod error;
pub mod grid;
pub mod kernel;
pub mod memory;
pub mod model;
pub mod sparse;
pub mod tensor;
pub mod delta;
pub mod labels;
pub mod relation;
#[cfg(feature = "sdp")]
pub(crate) mod sdp;
pub mod drn;
