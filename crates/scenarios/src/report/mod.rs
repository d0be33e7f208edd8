//! Report files: figures, Markdown tables, run manifests.

pub mod plot;
