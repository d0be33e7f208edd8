//! Integration tests of the `surrogate` binary (one test binary, modules by topic).

mod bad_inputs;
mod checkpoint;
mod contract;
mod internal_error;
mod save_unit;
mod soundness;
mod support;
mod walkthrough;
