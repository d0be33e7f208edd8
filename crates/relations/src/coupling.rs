//! Sub-probability couplings (Definition 4): finite couplings as data, and the maximal
//! coupling of two Gaussians with the same covariance.
//!
//! A sub-probability measure `v` on `X̂ × X` with `v(X̂ × X) ≥ 1 − δ` is a sub-probability
//! coupling of `p̂` and `p` over `R` when (a) its mass lies on `R`, (b) `v(X̂ × A) ≤ p(A)` and
//! (c) `v(A × X) ≤ p̂(A)`. For finite distributions [`FiniteCoupling::check`] decides the
//! three conditions and the mass, and names the first violated one.
//!
//! For `p̂ = N(b, Σ)` and `p = N(a, Σ)` the largest mass a coupling can put on the diagonal
//! is `1 − TV(p̂, p) = 2Φ(−½‖a − b‖_{Σ⁻¹})`; [`GaussianShiftCoupling`] samples that coupling,
//! which is how the coupling compensators of this crate are checked by Monte Carlo.

use gmdp_core::Covariance;
use gmdp_core::normal::{sample_std_normal, tv_shifted_unit_gaussians};
use rand::{Rng, RngExt};

use crate::error::{Result, check_dim};

/// A finite sub-probability measure on `{0..n̂} × {0..n}` (row-major masses).
#[derive(Clone, Debug, PartialEq)]
pub struct FiniteCoupling {
    n_abstract: usize,
    n_concrete: usize,
    mass: Vec<f64>,
}

/// The first condition of Definition 4 a finite coupling violates.
#[derive(Clone, Debug, PartialEq)]
pub enum CouplingViolation {
    /// A mass is negative or not finite.
    InvalidMass {
        /// Abstract index.
        abstract_index: usize,
        /// Concrete index.
        concrete_index: usize,
        /// The mass.
        mass: f64,
    },
    /// (a): mass off the relation.
    OffRelation {
        /// Abstract index.
        abstract_index: usize,
        /// Concrete index.
        concrete_index: usize,
        /// The mass there.
        mass: f64,
    },
    /// (b): the concrete marginal exceeds `p`.
    ConcreteMarginal {
        /// Concrete index.
        index: usize,
        /// `v(X̂ × {j})`.
        coupled: f64,
        /// `p({j})`.
        law: f64,
    },
    /// (c): the abstract marginal exceeds `p̂`.
    AbstractMarginal {
        /// Abstract index.
        index: usize,
        /// `v({i} × X)`.
        coupled: f64,
        /// `p̂({i})`.
        law: f64,
    },
    /// The total mass is below `1 − δ`.
    InsufficientMass {
        /// `v(X̂ × X)`.
        mass: f64,
        /// `1 − δ`.
        required: f64,
    },
}

impl FiniteCoupling {
    /// The coupling with `mass[i·n + j] = v({i} × {j})`.
    pub fn new(n_abstract: usize, n_concrete: usize, mass: Vec<f64>) -> Result<Self> {
        check_dim("coupling masses", n_abstract * n_concrete, mass.len())?;
        Ok(Self { n_abstract, n_concrete, mass })
    }

    /// The coupling that puts `min(p̂ᵢ, pᵢ)` on each diagonal pair `(i, i)` (same supports):
    /// the maximal coupling on the identity relation, with mass `1 − TV(p̂, p)`.
    pub fn diagonal_maximal(abstract_law: &[f64], concrete_law: &[f64]) -> Result<Self> {
        let n = abstract_law.len();
        check_dim("concrete law", n, concrete_law.len())?;
        let mut mass = vec![0.0; n * n];
        for i in 0..n {
            mass[i * n + i] = abstract_law[i].min(concrete_law[i]);
        }
        Self::new(n, n, mass)
    }

    /// `v({i} × {j})`.
    pub fn mass(&self, abstract_index: usize, concrete_index: usize) -> f64 {
        self.mass[abstract_index * self.n_concrete + concrete_index]
    }

    /// Checks Definition 4 for `p̂`, `p`, the relation `related(i, j)` and δ, with the
    /// absolute tolerance `tol` on the marginal inequalities; returns the total mass.
    pub fn check(
        &self,
        abstract_law: &[f64],
        concrete_law: &[f64],
        related: &dyn Fn(usize, usize) -> bool,
        delta: f64,
        tol: f64,
    ) -> Result<std::result::Result<f64, CouplingViolation>> {
        check_dim("abstract law", self.n_abstract, abstract_law.len())?;
        check_dim("concrete law", self.n_concrete, concrete_law.len())?;
        let mut total = 0.0;
        for i in 0..self.n_abstract {
            for j in 0..self.n_concrete {
                let m = self.mass(i, j);
                if !(m >= 0.0) || !m.is_finite() {
                    return Ok(Err(CouplingViolation::InvalidMass {
                        abstract_index: i,
                        concrete_index: j,
                        mass: m,
                    }));
                }
                if m > 0.0 && !related(i, j) {
                    return Ok(Err(CouplingViolation::OffRelation {
                        abstract_index: i,
                        concrete_index: j,
                        mass: m,
                    }));
                }
                total += m;
            }
        }
        for j in 0..self.n_concrete {
            let coupled: f64 = (0..self.n_abstract).map(|i| self.mass(i, j)).sum();
            if coupled > concrete_law[j] + tol {
                return Ok(Err(CouplingViolation::ConcreteMarginal {
                    index: j,
                    coupled,
                    law: concrete_law[j],
                }));
            }
        }
        for i in 0..self.n_abstract {
            let coupled: f64 = (0..self.n_concrete).map(|j| self.mass(i, j)).sum();
            if coupled > abstract_law[i] + tol {
                return Ok(Err(CouplingViolation::AbstractMarginal {
                    index: i,
                    coupled,
                    law: abstract_law[i],
                }));
            }
        }
        if total < 1.0 - delta - tol {
            return Ok(Err(CouplingViolation::InsufficientMass {
                mass: total,
                required: 1.0 - delta,
            }));
        }
        Ok(Ok(total))
    }
}

/// The maximal coupling of `N(a, Σ)` and `N(b, Σ)` for a fixed covariance Σ.
#[derive(Clone, Debug)]
pub struct GaussianShiftCoupling {
    cov: Covariance,
}

impl GaussianShiftCoupling {
    /// The coupling family for covariance `cov`.
    pub fn new(cov: Covariance) -> Self {
        Self { cov }
    }

    /// Σ.
    pub fn cov(&self) -> &Covariance {
        &self.cov
    }

    /// `TV(N(a, Σ), N(b, Σ)) = 1 − 2Φ(−½‖a − b‖_{Σ⁻¹})` (rounded to nearest).
    pub fn tv(&self, a: &[f64], b: &[f64]) -> f64 {
        let diff: Vec<f64> = a.iter().zip(b).map(|(x, y)| x - y).collect();
        tv_shifted_unit_gaussians(self.cov.mahalanobis_norm(&diff))
    }

    fn log_density_ratio(
        &self,
        y: &[f64],
        numerator_mean: &[f64],
        denominator_mean: &[f64],
    ) -> f64 {
        let d1: Vec<f64> = y.iter().zip(numerator_mean).map(|(p, q)| p - q).collect();
        let d2: Vec<f64> = y.iter().zip(denominator_mean).map(|(p, q)| p - q).collect();
        let n1 = self.cov.mahalanobis_norm(&d1);
        let n2 = self.cov.mahalanobis_norm(&d2);
        -0.5 * n1 * n1 + 0.5 * n2 * n2
    }

    fn sample_gaussian<R: Rng + ?Sized>(&self, rng: &mut R, mean: &[f64]) -> Vec<f64> {
        let n = mean.len();
        let z: Vec<f64> = (0..n).map(|_| sample_std_normal(rng)).collect();
        let l = self.cov.cholesky_lower();
        (0..n).map(|i| mean[i] + (0..=i).map(|k| l[(i, k)] * z[k]).sum::<f64>()).collect()
    }

    /// Given `y ~ N(a, Σ)`, draws `z ~ N(b, Σ)` from the maximal coupling: `z = y` with
    /// probability `min(1, q(y)/p(y))`, otherwise `z` from the normalised residual
    /// `(q − min(p, q))/TV` (by rejection). Returns `z` and whether `z = y`.
    ///
    /// Marginally `z ~ N(b, Σ)` and `P(z = y) = 1 − TV`.
    pub fn sample_second_given_first<R: Rng + ?Sized>(
        &self,
        rng: &mut R,
        a: &[f64],
        b: &[f64],
        y: &[f64],
    ) -> (Vec<f64>, bool) {
        assert_eq!(a.len(), self.cov.dim(), "mean dimension");
        assert_eq!(b.len(), self.cov.dim(), "mean dimension");
        let log_ratio = self.log_density_ratio(y, b, a);
        if log_ratio >= 0.0 || rng.random::<f64>() < log_ratio.exp() {
            return (y.to_vec(), true);
        }
        loop {
            let z = self.sample_gaussian(rng, b);
            // Accept with probability max(0, 1 − p(z)/q(z)).
            let log_pq = self.log_density_ratio(&z, a, b);
            if log_pq < 0.0 && rng.random::<f64>() < 1.0 - log_pq.exp() {
                return (z, false);
            }
        }
    }

    /// Draws `y ~ N(a, Σ)` and `z ~ N(b, Σ)` from the maximal coupling.
    pub fn sample_pair<R: Rng + ?Sized>(
        &self,
        rng: &mut R,
        a: &[f64],
        b: &[f64],
    ) -> (Vec<f64>, Vec<f64>, bool) {
        let y = self.sample_gaussian(rng, a);
        let (z, same) = self.sample_second_given_first(rng, a, b, &y);
        (y, z, same)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    proptest! {
        /// The diagonal maximal coupling satisfies Definition 4 with δ = TV(p̂, p) and has
        /// exactly that mass; any smaller δ is reported as insufficient mass.
        #[test]
        fn diagonal_maximal_coupling_is_a_coupling_with_delta_tv(
            raw_a in proptest::collection::vec(0.01f64..1.0, 2..6),
            raw_b in proptest::collection::vec(0.01f64..1.0, 6),
        ) {
            let n = raw_a.len();
            let sa: f64 = raw_a.iter().sum();
            let sb: f64 = raw_b[..n].iter().sum();
            let p_hat: Vec<f64> = raw_a.iter().map(|x| x / sa).collect();
            let p: Vec<f64> = raw_b[..n].iter().map(|x| x / sb).collect();
            let tv = 0.5 * p_hat.iter().zip(&p).map(|(x, y)| (x - y).abs()).sum::<f64>();
            let v = FiniteCoupling::diagonal_maximal(&p_hat, &p).unwrap();
            let mass = v.check(&p_hat, &p, &|i, j| i == j, tv, 1e-12).unwrap().unwrap();
            prop_assert!((mass - (1.0 - tv)).abs() < 1e-12);
            if tv > 1e-6 {
                let smaller = v.check(&p_hat, &p, &|i, j| i == j, tv / 2.0, 1e-12).unwrap();
                let insufficient = matches!(smaller, Err(CouplingViolation::InsufficientMass { .. }));
                prop_assert!(insufficient);
            }
            let off = v.check(&p_hat, &p, &|_, _| false, 1.0, 1e-12).unwrap();
            let is_off = matches!(off, Err(CouplingViolation::OffRelation { .. }));
            prop_assert!(is_off);
        }
    }

    #[test]
    fn marginal_violations_are_named() {
        let v = FiniteCoupling::new(2, 2, vec![0.6, 0.0, 0.0, 0.4]).unwrap();
        let r = v.check(&[0.5, 0.5], &[0.6, 0.4], &|i, j| i == j, 0.0, 1e-12).unwrap();
        assert!(matches!(r, Err(CouplingViolation::AbstractMarginal { index: 0, .. })));
        let r = v.check(&[0.6, 0.4], &[0.5, 0.5], &|i, j| i == j, 0.0, 1e-12).unwrap();
        assert!(matches!(r, Err(CouplingViolation::ConcreteMarginal { index: 0, .. })));
    }

    /// Oracle: the sampled coincidence frequency matches 1 − TV and the second marginal
    /// has mean b (seeded Monte Carlo against the closed form).
    #[test]
    fn shift_coupling_matches_total_variation() {
        let cov = Covariance::from_variances(&[0.2, 0.1]).unwrap();
        let c = GaussianShiftCoupling::new(cov);
        let (a, b) = ([0.3, -0.1], [0.0, 0.2]);
        let tv = c.tv(&a, &b);
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let n = 40_000;
        let mut same = 0usize;
        let mut mean = [0.0; 2];
        for _ in 0..n {
            let (_, z, s) = c.sample_pair(&mut rng, &a, &b);
            same += usize::from(s);
            mean[0] += z[0];
            mean[1] += z[1];
        }
        let freq = same as f64 / n as f64;
        let margin = 5.0 * (0.25 / n as f64).sqrt();
        assert!((freq - (1.0 - tv)).abs() < margin, "{freq} vs {}", 1.0 - tv);
        assert!((mean[0] / n as f64 - b[0]).abs() < 5.0 * (0.2 / n as f64).sqrt());
        assert!((mean[1] / n as f64 - b[1]).abs() < 5.0 * (0.1 / n as f64).sqrt());
    }
}
