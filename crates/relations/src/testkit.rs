//! Proptest strategies for relation tests (feature `proptest`): random stable
//! linear-Gaussian chains `M₁, M₂, M₃` that a shift compensator relates.
//!
//! The three models share the state matrix `A` (spectral norm `κ < 1`) and the noise
//! `N(0, s² I)`; they differ in input matrices and offsets, so each link has a bounded mean
//! offset `g = supᵤ ‖((B' − B) u + c' − c)/s‖` and the compensator of radius
//! `r = (g − ρ)/(1 − κ)` loses at most `δ = 1 − 2Φ(−ρ/2)`.

use std::sync::Arc;

use gmdp_core::{AxisBox, Covariance, Gmdp, LinearDynamics, Noise};
use nalgebra::{DMatrix, DVector};
use proptest::prelude::*;

/// The parameters of a chain `M₁, M₂, M₃`.
#[derive(Clone, Debug)]
pub struct ChainSpec {
    /// State dimension.
    pub n: usize,
    /// `A` (row-major), scaled to spectral norm `contraction`.
    pub a: Vec<f64>,
    /// `‖A‖₂`.
    pub contraction: f64,
    /// Noise standard deviation s (Σ = s² I).
    pub std_dev: f64,
    /// `B₁, B₂, B₃` (n × 1 each).
    pub b: [Vec<f64>; 3],
    /// `c₁, c₂, c₃`.
    pub c: [Vec<f64>; 3],
    /// Target residual shifts `ρ₁, ρ₂` of the two links (whitened).
    pub rho: [f64; 2],
    /// Seed of the Monte Carlo.
    pub seed: u64,
}

impl ChainSpec {
    /// The three models over the state box `[−5, 5]ⁿ` with inputs `[−1, 1]`.
    pub fn models(&self) -> [Gmdp; 3] {
        let n = self.n;
        let make = |k: usize| {
            let dynamics = LinearDynamics::new(DMatrix::from_row_slice(n, n, &self.a))
                .expect("finite A")
                .with_input(DMatrix::from_column_slice(n, 1, &self.b[k]))
                .expect("finite B")
                .with_offset(DVector::from_column_slice(&self.c[k]))
                .expect("finite c");
            Gmdp::builder(
                format!("M{}", k + 1),
                Arc::new(dynamics),
                Noise::Gaussian(Covariance::from_std_devs(&vec![self.std_dev; n]).expect("s > 0")),
            )
            .state_space(AxisBox::new(vec![-5.0; n], vec![5.0; n]).expect("box"))
            .input_space(AxisBox::new(vec![-1.0], vec![1.0]).expect("box"))
            .build()
            .expect("consistent model")
        };
        [make(0), make(1), make(2)]
    }
}

/// Chains with `n ∈ 1..=3`, `κ ∈ [0.2, 0.6]`, `s ∈ [0.3, 1]`, whitened link offsets of
/// at least 1.5 (the links genuinely differ) and target shifts `ρ ∈ [0, 0.3]`.
pub fn stable_chain() -> impl Strategy<Value = ChainSpec> {
    (1usize..=3).prop_flat_map(|n| {
        (
            proptest::collection::vec(-1.0f64..1.0, n * n),
            0.2f64..0.6,
            0.3f64..1.0,
            proptest::collection::vec(-1.0f64..1.0, 3 * n),
            proptest::collection::vec(-0.5f64..0.5, 3 * n),
            (1.5f64..2.5, 1.5f64..2.5),
            (0.0f64..0.3, 0.0f64..0.3),
            any::<u64>(),
        )
            .prop_map(move |(a, contraction, std_dev, b, c, (g1, g2), (r1, r2), seed)| {
                let m = DMatrix::from_row_slice(n, n, &a);
                let norm = m.clone().svd(false, false).singular_values.max();
                let a = if norm > 1e-9 {
                    (m * (contraction / norm)).transpose().as_slice().to_vec()
                } else {
                    let mut d = vec![0.0; n * n];
                    for i in 0..n {
                        d[i * n + i] = contraction;
                    }
                    d
                };
                let split = |v: &[f64]| -> [Vec<f64>; 3] {
                    [v[..n].to_vec(), v[n..2 * n].to_vec(), v[2 * n..].to_vec()]
                };
                let mut b = split(&b);
                let c = split(&c);
                // Rescale each link's input difference so that its whitened offset sup is
                // exactly g (the offsets' difference counts too).
                for (k, g) in [(1usize, g1), (2, g2)] {
                    let db: Vec<f64> = (0..n).map(|i| b[k][i] - b[k - 1][i]).collect();
                    let dc: Vec<f64> = (0..n).map(|i| c[k][i] - c[k - 1][i]).collect();
                    let at = |u: f64, scale: f64| -> f64 {
                        (0..n).map(|i| (scale * db[i] * u + dc[i]).powi(2)).sum::<f64>().sqrt()
                            / std_dev
                    };
                    // Find the scale with max(at(1), at(−1)) = g by bisection (monotone).
                    let (mut lo, mut hi) = (0.0f64, 1.0f64);
                    while at(1.0, hi).max(at(-1.0, hi)) < g {
                        hi *= 2.0;
                    }
                    for _ in 0..100 {
                        let mid = 0.5 * (lo + hi);
                        if at(1.0, mid).max(at(-1.0, mid)) < g { lo = mid } else { hi = mid }
                    }
                    b[k] = (0..n).map(|i| b[k - 1][i] + hi * db[i]).collect();
                }
                ChainSpec { n, a, contraction, std_dev, b, c, rho: [r1, r2], seed }
            })
    })
}
