//! Shared benchmark fixtures and the machine roofline (peak FMA throughput, stream bandwidth).
//!
//! The performance targets of this project are stated as fractions of what the machine can
//! do, measured in the same run: [`roofline::peak_fma_gflops`] times a register-resident FMA
//! kernel, [`roofline::stream_triad_gbs`] a STREAM-style triad over arrays far larger than the
//! caches.

pub mod roofline;
