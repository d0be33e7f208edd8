//! Report files: figures, Markdown tables, run manifests.

pub mod manifest;
pub mod plot;
