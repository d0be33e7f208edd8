//! # scenarios: case studies, the `surrogate` command line and reports
//!
//! The only crate that knows concrete dynamics. It builds the paper's intersection case study
//! from `data/intersection.toml` (agent, environment, simulator, reduced agent, nominal proxy,
//! regions, initial states), applies the paper's open conventions as explicit switches
//! ([`conventions`]), and hosts the `surrogate` binary.

pub mod cli;
pub mod conventions;
pub mod folder;
pub mod intersection;
pub mod modelfile;
pub mod registry;
pub mod report;
pub mod reproduce;
pub mod soundness;

pub use conventions::{DiscardRule, NoiseReading};
pub use intersection::{Intersection, IntersectionParams};
