//! # report: the files of a reproduction
//!
//! Writes what `surrogate reproduce` leaves in `results/<name>/` ([`reproduce::run`]):
//! `results.json` (the numbers of `scenarios::reproduce`), `report.md` (the tables of
//! [`tables`], the conventions, the gaps and the figures), the figures ([`figures`]: the
//! analogues of the paper's Fig. 4 and Fig. 5, PNG and SVG through [`plot`] with a bundled
//! DejaVu Sans, no system font library) and `manifest.json` ([`manifest`]: commit, toolchain,
//! seeds, threads, stage times, peak memory).
//!
//! It sits above `scenarios` and below the command line; nothing below it draws or writes
//! report files.

pub mod figures;
pub mod manifest;
pub mod plot;
pub mod reproduce;
pub mod tables;

#[cfg(test)]
mod reproduce_tests;
