//! Named, seeded random streams for callers that do not depend on `rand` themselves.
//!
//! The same `(seed, stream)` gives the same sequence on every machine and thread count
//! (ChaCha8, as the Monte-Carlo engine uses).

use rand::{Rng, RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The generator for `seed`, positioned on `stream`.
pub fn seeded(seed: u64, stream: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(stream);
    rng
}

/// A uniform draw from `[lo, hi)`.
pub fn uniform<R: Rng + ?Sized>(rng: &mut R, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * rng.random::<f64>()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_are_reproducible_and_distinct() {
        let a: Vec<f64> = (0..4)
            .map({
                let mut r = seeded(7, 1);
                move |_| uniform(&mut r, 0.0, 1.0)
            })
            .collect();
        let b: Vec<f64> = (0..4)
            .map({
                let mut r = seeded(7, 1);
                move |_| uniform(&mut r, 0.0, 1.0)
            })
            .collect();
        let c: Vec<f64> = (0..4)
            .map({
                let mut r = seeded(7, 2);
                move |_| uniform(&mut r, 0.0, 1.0)
            })
            .collect();
        assert_eq!(a, b);
        assert_ne!(a, c);
        assert!(a.iter().all(|x| (0.0..1.0).contains(x)));
    }
}
