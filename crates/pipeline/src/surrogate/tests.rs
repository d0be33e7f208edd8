//! Tests of the surrogate chain (on contract files, see `crate::contract`).
