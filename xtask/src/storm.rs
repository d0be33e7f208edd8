//! `cargo xtask storm-check`: agreement of our maximal reachability with Storm's.
//!
//! Owned by the synthesis work (issue 5); until it lands this command reports that it is
//! not available rather than pretending to check anything.

use crate::{Result, XtaskError};

/// Runs the Storm comparison.
pub(crate) fn run(_args: &[String]) -> Result {
    Err(XtaskError::Failed("storm-check is not available in this build yet (issue 5)".into()))
}
