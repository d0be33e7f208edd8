//! The shift coupling compensator for linear-Gaussian models of the same dimension
//! (the appendix's Proposition 2 with `F' = I`, the construction SySCoRe uses).
//!
//! For `M̂: x̂⁺ = A(θ) x̂ + B̂ u + ĉ + ŵ` and `M: x⁺ = A(θ) x + B u + c + w`, with the same
//! state matrix, the same noise `N(0, Σ)`, the interface `u = û` and the relation
//! `R = { ‖L⁻¹(x − x̂)‖ ≤ r }` (Σ = L Lᵀ), the error of the means is
//! `e_pre = A(θ) e + (B − B̂) u + (c − ĉ)` for `e = x − x̂`. The coupling `w = ŵ + γ` with
//! `γ` moving `e_pre` back onto the ball keeps the pair related whenever the two noises
//! coincide, which the maximal coupling achieves with probability `1 − TV(‖L⁻¹γ‖)`, and
//! `‖L⁻¹γ‖ ≤ max(0, κ r + g − r)` with `κ = sup_θ ‖L⁻¹ A(θ) L‖₂` and
//! `g = sup_u ‖L⁻¹((B − B̂) u + c − ĉ)‖` (both suprema of convex functions over boxes, taken
//! at vertices). Hence `M̂ ⪯^δ_ε M` with `δ = 1 − 2Φ(−½ max(0, κ r + g − r))` and
//! `ε = r ‖C L‖₂`.
//!
//! The models may differ in input matrix and offset; their state matrices must agree,
//! because a difference `(A − Â) x̂` is unbounded on `ℝⁿ`.

use gmdp_core::{Covariance, EpsDelta, Gmdp, Interval, LinearDynamics, Noise};
use nalgebra::DMatrix;
use rand::Rng;

use crate::bounds::tv_upper;
use crate::coupling::GaussianShiftCoupling;
use crate::error::{RelationError, Result, check_dim};
use crate::linalg::{mean_row, spectral_norm_upper, vertices, whitened_norm_upper};
use crate::ssr::{Interface, Relation, Ssr};

/// The shift compensator between two linear-Gaussian models (see the module docs).
#[derive(Clone, Debug)]
pub struct ShiftCompensator {
    abstract_dynamics: LinearDynamics,
    concrete_dynamics: LinearDynamics,
    cov: Covariance,
    radius: f64,
    contraction: f64,
    offset: f64,
    shift_bound: f64,
    coupling: GaussianShiftCoupling,
    ssr: Ssr,
}

fn linear(model: &Gmdp) -> Result<&LinearDynamics> {
    model.dynamics().as_linear().ok_or_else(|| RelationError::Unsupported {
        model: model.name().to_string(),
        what: "non-linear dynamics",
        reason: "the shift compensator needs linear dynamics".into(),
    })
}

fn gaussian_cov(model: &Gmdp) -> Result<&Covariance> {
    match model.noise() {
        Noise::Gaussian(c) => Ok(c),
        _ => Err(RelationError::Unsupported {
            model: model.name().to_string(),
            what: "this noise law",
            reason: "the shift compensator needs untruncated Gaussian noise".into(),
        }),
    }
}

impl ShiftCompensator {
    /// The compensator for `abstract_model ⪯ concrete_model` with whitened radius `radius`.
    pub fn new(abstract_model: &Gmdp, concrete_model: &Gmdp, radius: f64) -> Result<Self> {
        if !(radius >= 0.0) || !radius.is_finite() {
            return Err(RelationError::OutOfRange {
                field: "radius",
                value: radius,
                range: "[0, ∞)",
            });
        }
        let la = linear(abstract_model)?;
        let lc = linear(concrete_model)?;
        let n = abstract_model.state_dim();
        check_dim("concrete state", n, concrete_model.state_dim())?;
        check_dim("concrete input", abstract_model.input_dim(), concrete_model.input_dim())?;
        for (m, name) in [(abstract_model, "abstract"), (concrete_model, "concrete")] {
            if m.observation_dim() != 0 || m.disturbance_dim() != 0 {
                return Err(RelationError::Unsupported {
                    model: m.name().to_string(),
                    what: "observations or disturbances",
                    reason: format!("the {name} model of a shift compensator must be closed"),
                });
            }
        }
        if la.base_state_matrix() != lc.base_state_matrix() || la.param_terms() != lc.param_terms()
        {
            return Err(RelationError::Mismatch {
                what: "the state matrices of a shift compensator",
                reason: "A(θ) must agree (a difference (A − Â) x̂ is unbounded)".into(),
            });
        }
        let cov = gaussian_cov(abstract_model)?.clone();
        if gaussian_cov(concrete_model)? != &cov {
            return Err(RelationError::Mismatch {
                what: "the noise laws of a shift compensator",
                reason: "both models need the same covariance".into(),
            });
        }
        if abstract_model.output() != concrete_model.output() {
            return Err(RelationError::Mismatch {
                what: "the output maps of a shift compensator",
                reason: "h and ĥ must agree".into(),
            });
        }
        if abstract_model.params() != concrete_model.params() {
            return Err(RelationError::Mismatch {
                what: "the parameter boxes of a shift compensator",
                reason: "θ is shared and must range over the same Θ".into(),
            });
        }
        let inputs = match (abstract_model.input_space(), concrete_model.input_space()) {
            (None, None) => None,
            (Some(ua), Some(uc)) if ua.is_subset_of(uc) => Some(ua.clone()),
            _ => {
                return Err(RelationError::Mismatch {
                    what: "the input spaces of a shift compensator",
                    reason: "the interface u = û needs Û ⊆ U".into(),
                });
            }
        };
        let l = cov.cholesky_lower().clone();
        let l_inv = l.clone().try_inverse().expect("Cholesky factor is invertible");
        // κ = sup_θ ‖L⁻¹ A(θ) L‖₂ at the vertices of Θ (the norm is convex in θ).
        let theta_vertices = match abstract_model.params() {
            None => vec![vec![]],
            Some(t) => vertices(&[t]),
        };
        let mut contraction = 0.0f64;
        for theta in &theta_vertices {
            let a = la.state_matrix(theta);
            contraction = contraction.max(spectral_norm_upper(&(&l_inv * a * &l)));
        }
        // g = sup_u ‖L⁻¹((B − B̂) u + c − ĉ)‖ at the vertices of Û (convex in u).
        let u_vertices = match &inputs {
            None => vec![vec![]],
            Some(u) => vertices(&[u]),
        };
        let zero = vec![0.0; n];
        let theta0 = theta_vertices[0].clone();
        let mut offset = 0.0f64;
        for u in &u_vertices {
            let diff: Vec<Interval> = (0..n)
                .map(|i| mean_row(lc, &theta0, &zero, u, i) - mean_row(la, &theta0, &zero, u, i))
                .collect();
            offset = offset.max(whitened_norm_upper(&l, &diff));
        }
        let shift = Interval::point(contraction) * radius + offset - Interval::point(radius);
        let shift_bound = shift.hi().max(0.0);
        let delta = tv_upper(shift_bound);
        let c = abstract_model.output().matrix();
        let epsilon = if radius == 0.0 {
            0.0
        } else {
            (Interval::point(spectral_norm_upper(&(c * &l))) * radius).hi()
        };
        let weight = &l_inv.transpose() * &l_inv;
        let weight = (&weight + weight.transpose()) * 0.5;
        let relation = Relation::ball(DMatrix::identity(n, n), weight, radius)?;
        let ssr = Ssr::new(
            abstract_model.name(),
            concrete_model.name(),
            abstract_model.state_space().clone(),
            abstract_model.input_dim(),
            relation,
            Interface::Identity,
            EpsDelta::constant(epsilon, delta)?,
        )?;
        Ok(Self {
            abstract_dynamics: la.clone(),
            concrete_dynamics: lc.clone(),
            coupling: GaussianShiftCoupling::new(cov.clone()),
            cov,
            radius,
            contraction,
            offset,
            shift_bound,
            ssr,
        })
    }

    /// The SSR this compensator establishes.
    pub fn ssr(&self) -> &Ssr {
        &self.ssr
    }

    /// δ.
    pub fn delta(&self) -> f64 {
        self.ssr.delta().sup()
    }

    /// The whitened radius r.
    pub fn radius(&self) -> f64 {
        self.radius
    }

    /// κ = sup_θ ‖L⁻¹ A(θ) L‖₂ (upper bound).
    pub fn contraction(&self) -> f64 {
        self.contraction
    }

    /// g = sup_u ‖L⁻¹((B − B̂) u + c − ĉ)‖ (upper bound).
    pub fn offset(&self) -> f64 {
        self.offset
    }

    /// The bound `max(0, κ r + g − r)` of the whitened shift.
    pub fn shift_bound(&self) -> f64 {
        self.shift_bound
    }

    /// The coupled abstract successor given the concrete one: from related `(x̂, x)` under
    /// input `u = û` and parameters θ, and a concrete successor `x⁺ ~ t(· | x, u)`, draws
    /// `x̂⁺ ~ t̂(· | x̂, û)` from the compensator's coupling; `true` when the noises
    /// coincided (then `(x̂⁺, x⁺) ∈ R`).
    pub fn sample_abstract_given_concrete<R: Rng + ?Sized>(
        &self,
        rng: &mut R,
        abstract_state: &[f64],
        concrete_state: &[f64],
        input: &[f64],
        theta: &[f64],
        concrete_next: &[f64],
    ) -> (Vec<f64>, bool) {
        let n = abstract_state.len();
        let mut mu_hat = vec![0.0; n];
        let mut mu = vec![0.0; n];
        gmdp_core::Dynamics::eval(
            &self.abstract_dynamics,
            abstract_state,
            input,
            &[],
            &[],
            theta,
            &mut mu_hat,
        );
        gmdp_core::Dynamics::eval(
            &self.concrete_dynamics,
            concrete_state,
            input,
            &[],
            &[],
            theta,
            &mut mu,
        );
        let e_pre: Vec<f64> = mu.iter().zip(&mu_hat).map(|(a, b)| a - b).collect();
        let white = self.cov.whiten(&e_pre);
        let norm = white.iter().map(|z| z * z).sum::<f64>().sqrt();
        let scale = if norm > self.radius { self.radius / norm } else { 1.0 };
        let e_target: Vec<f64> = e_pre.iter().map(|e| e * scale).collect();
        let y: Vec<f64> = concrete_next.iter().zip(&e_target).map(|(x, e)| x - e).collect();
        let a: Vec<f64> = mu.iter().zip(&e_target).map(|(m, e)| m - e).collect();
        self.coupling.sample_second_given_first(rng, &a, &mu_hat, &y)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use gmdp_core::AxisBox;
    use std::sync::Arc;

    fn model(name: &str, a: f64, b: f64, c: f64) -> Gmdp {
        let dynamics = LinearDynamics::new(DMatrix::from_element(1, 1, a))
            .unwrap()
            .with_input(DMatrix::from_element(1, 1, b))
            .unwrap()
            .with_offset(nalgebra::DVector::from_element(1, c))
            .unwrap();
        Gmdp::builder(
            name,
            Arc::new(dynamics),
            Noise::Gaussian(Covariance::from_variances(&[1.0]).unwrap()),
        )
        .state_space(AxisBox::new(vec![-10.0], vec![10.0]).unwrap())
        .input_space(AxisBox::new(vec![-1.0], vec![1.0]).unwrap())
        .build()
        .unwrap()
    }

    /// The closed form of the isotropic case (toolbox-semantics §5): r* = max(0, g − (1 − a) ε).
    #[test]
    fn isotropic_closed_form() {
        let m_hat = model("m̂", 0.9, 0.5, 0.0);
        let m = model("m", 0.9, 0.7, 0.1);
        for eps in [0.0, 0.5, 1.0, 3.0, 10.0] {
            let c = ShiftCompensator::new(&m_hat, &m, eps).unwrap();
            let g: f64 = 0.3;
            let expected = (g - (1.0 - 0.9) * eps).max(0.0);
            assert!((c.shift_bound() - expected).abs() < 1e-9, "{} vs {expected}", c.shift_bound());
            assert!(c.delta() >= gmdp_core::normal::tv_shifted_unit_gaussians(expected));
        }
        assert!(ShiftCompensator::new(&m_hat, &model("m", 0.8, 0.5, 0.0), 1.0).is_err());
    }
}
