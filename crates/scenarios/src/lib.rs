//! # scenarios: the case studies
//!
//! The only crate that knows concrete dynamics. It builds the paper's intersection case study
//! from `data/intersection.toml` (agent, environment, simulator, reduced agent, nominal proxy,
//! regions, initial states), applies the paper's open conventions as explicit switches
//! ([`conventions`]), assembles the case study's chain from the generic steps of the
//! `pipeline` crate ([`intersection::chain`]), computes the reproduction ([`reproduce`]) and
//! names the shipped scenarios: the intersection and the reference toolbox's tutorials as
//! model files ([`registry`], `data/*.toml`). The contract files of the method on other
//! systems are data too: the intersection as a contract file ([`intersection::contract`]) and
//! the car-following situation ([`car_following`]), with `data/situations.toml` combining
//! both (Theorem 3).
//!
//! The command line (`surrogate`) and the report files (figures, tables, manifests) are the
//! `cli` and `report` crates on top of this one; nothing here prints or draws.

pub mod car_following;
pub mod conventions;
pub mod intersection;
pub mod registry;
pub mod reproduce;
#[cfg(test)]
mod tutorials;

pub use conventions::{DiscardRule, NoiseReading};
pub use intersection::{Intersection, IntersectionParams};
pub use registry::{AnyModelFile, ScenarioName, Source};
