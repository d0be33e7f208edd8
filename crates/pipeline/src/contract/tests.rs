//! Tests of contract files.
