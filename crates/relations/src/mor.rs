//! Proposition 1 (partial MOR coupling compensator) for linear-Gaussian full/reduced pairs
//! with a projection F, and the antecedent of Theorem 1 built from it.
//!
//! ## The construction
//! Full model `x⁺ = A(θ) x + B u + w`, `w ~ N(0, Σ)`; reduced model
//! `x_r⁺ = A_r(θ) x_r + B_r u_r + w_r`, `w_r ~ N(0, Σ_r)`; `F = x[K]` selects the kept axes
//! K, the others (D) are dropped; interface `u = u_r`; relation
//! `R_r = { (x_r, x) : F x = x_r }` (`ε_r`-ball of radius 0). Requirements:
//! `Σ[K, K] = Σ_r`, `Σ[K, D] = 0`, `Σ[D, D]` diagonal.
//!
//! From a related pair, the kept successor means differ by
//! `γ(x, u, θ) = (F A(θ) − A_r(θ) F) x + (F B − B_r) u`; the maximal coupling of the kept
//! noises makes `F x⁺ = x_r⁺` with probability `1 − TV(‖Σ_r^{-1/2} γ‖)`. Independently, the
//! dropped coordinates must stay in their domain `X_D` (the reduced model cannot see them
//! leave): per axis `d`, with probability `N(X_d | m_d(x, u, θ), Σ_dd)`, where
//! `m_d = (A(θ) x + B u)_d`. The product coupling therefore has mass on `R_r` of at least
//! `(1 − TV) · Π_d N(X_d | m_d, Σ_dd)`, and
//!
//! `δ_r(x, u_r) = 1 − (1 − TV(‖Σ_r^{-1/2} γ(x, u_r, θ)‖)) · Π_d N(X_d | m_d(x, u_r, θ), Σ_dd)`,
//!
//! maximised over θ ∈ Θ. Exits of the kept axes happen in both models at once and are left to
//! the synthesis (the safe set contains the domain), as in the paper's appendix C.3.
//!
//! For the case study (`a₂ = … = a₅ = 0`) `γ ≡ 0` and
//! `δ₁(u) = 1 − inf_{ξ ∈ X_ξ} N(X_ξ | a₁ ξ + b u, σ_ξ²)`.
//!
//! ## Soundness of the suprema
//! `‖γ‖` is convex in `(x, u)` for fixed θ and in θ for fixed `(x, u)`, so its maximum over
//! the box `X × U × Θ` is attained at a vertex; `m_d` is bilinear, so its range is spanned by
//! the vertices; and `m ↦ N(X_d | m, σ²)` is log-concave (hence quasi-concave), so its
//! minimum over an interval of means is at an endpoint. Vertex values are computed in
//! interval arithmetic, masses rounded down, δ rounded up.

use std::sync::Arc;

use gmdp_core::{
    AmbiguitySet, AxisBox, Delta, DeltaField, EpsDelta, Gmdp, Interval, LinearDynamics, Noise,
};
use nalgebra::DMatrix;

use crate::bounds::{independent_loss_upper, normal_leave_upper, tv_upper};
use crate::error::{RelationError, Result, check_dim};
use crate::linalg::{mean_row, norm_upper, vertices, whitened_norm_upper};
use crate::projection::Projection;
use crate::ssr::{Interface, Relation, Ssr, compose_local};

#[derive(Debug)]
struct MorData {
    full: LinearDynamics,
    reduced: LinearDynamics,
    kept: Vec<usize>,
    dropped: Vec<usize>,
    kept_chol: DMatrix<f64>,
    dropped_std: Vec<f64>,
    full_space: AxisBox,
    inputs: Option<AxisBox>,
    params: Option<AxisBox>,
    state_independent: bool,
}

/// The worst case of Proposition 1's bound over a region.
#[derive(Clone, Debug, PartialEq)]
pub struct MorBound {
    /// Upper bound of `‖Σ_r^{-1/2} γ‖`.
    pub shift_upper: f64,
    /// Per dropped axis: the range of the successor mean `m_d` (an enclosure).
    pub dropped_mean: Vec<Interval>,
    /// Per dropped axis: an upper bound of the probability of leaving `X_d`.
    pub dropped_leave_upper: Vec<f64>,
    /// The resulting δ (rounded up).
    pub delta: f64,
}

impl MorData {
    /// The box of full states related to reduced states in `kept_region`: kept axes
    /// `kept_region ∩ X[K]`, dropped axes `X[D]`; `None` if nothing is related. When δ is
    /// state independent the kept axes are pinned to one related point.
    fn full_box(&self, kept_region: &AxisBox) -> Option<AxisBox> {
        let mut lower = self.full_space.lower().to_vec();
        let mut upper = self.full_space.upper().to_vec();
        for (k, &axis) in self.kept.iter().enumerate() {
            let (lo, hi) = kept_region.interval(k);
            lower[axis] = lower[axis].max(lo);
            upper[axis] = upper[axis].min(hi);
            if lower[axis] > upper[axis] {
                return None;
            }
            if self.state_independent {
                upper[axis] = lower[axis];
            }
        }
        Some(AxisBox::new(lower, upper).expect("ordered"))
    }

    /// Proposition 1's bound over full states in `x_box`, inputs in `input_region`, θ ∈ Θ;
    /// the dropped axes must stay in the model's `X[D]`.
    fn bound_over(&self, x_box: &AxisBox, input_region: Option<&AxisBox>) -> MorBound {
        let n = self.full_space.dim();
        let mut boxes: Vec<&AxisBox> = vec![x_box];
        if let Some(u) = input_region {
            boxes.push(u);
        }
        if let Some(t) = &self.params {
            boxes.push(t);
        }
        let n_u = input_region.map_or(0, AxisBox::dim);
        let mut shift_upper = 0.0f64;
        let mut dropped_mean: Vec<Option<Interval>> = vec![None; self.dropped.len()];
        for v in vertices(&boxes) {
            let (x, rest) = v.split_at(n);
            let (u, theta) = rest.split_at(n_u);
            let xr: Vec<f64> = self.kept.iter().map(|&k| x[k]).collect();
            let gamma: Vec<Interval> = (0..self.kept.len())
                .map(|i| {
                    mean_row(&self.full, theta, x, u, self.kept[i])
                        - mean_row(&self.reduced, theta, &xr, u, i)
                })
                .collect();
            shift_upper = shift_upper.max(whitened_norm_upper(&self.kept_chol, &gamma));
            for (slot, &d) in dropped_mean.iter_mut().zip(&self.dropped) {
                let m = mean_row(&self.full, theta, x, u, d);
                *slot = Some(match slot {
                    None => m,
                    Some(old) => old.hull(m),
                });
            }
        }
        let dropped_mean: Vec<Interval> =
            dropped_mean.into_iter().map(|m| m.expect("a vertex")).collect();
        // m ↦ N(X_d | m, σ²) is log-concave, so the worst mean is an endpoint of the range.
        let dropped_leave_upper: Vec<f64> = dropped_mean
            .iter()
            .zip(&self.dropped)
            .zip(&self.dropped_std)
            .map(|((m, &d), &s)| {
                let (lo, hi) = self.full_space.interval(d);
                normal_leave_upper(m.lo(), s, lo, hi).max(normal_leave_upper(m.hi(), s, lo, hi))
            })
            .collect();
        let mut losses = vec![tv_upper(shift_upper)];
        losses.extend(&dropped_leave_upper);
        MorBound {
            shift_upper,
            dropped_mean,
            dropped_leave_upper,
            delta: independent_loss_upper(&losses),
        }
    }

    fn bound(&self, kept_region: &AxisBox, input_region: Option<&AxisBox>) -> Option<MorBound> {
        Some(self.bound_over(&self.full_box(kept_region)?, input_region))
    }

    fn reduced_region_all(&self) -> AxisBox {
        self.full_space.project(&self.kept)
    }
}

/// Proposition 1's δ as a field over the **reduced** state `x_r` and input `u_r`: the
/// supremum of `δ_r(x, u_r)` over every full state `x ∈ X` with `F x = x_r`.
#[derive(Clone, Debug)]
pub struct MorDelta(Arc<MorData>);

impl MorDelta {
    /// Whether δ does not depend on the state (γ and the dropped means ignore the kept
    /// axes); then [`DeltaField::sup_over_box`] costs one vertex sweep per call.
    pub fn is_state_independent(&self) -> bool {
        self.0.state_independent
    }
}

impl DeltaField for MorDelta {
    fn at(&self, state: &[f64], input: &[f64]) -> f64 {
        let region = AxisBox::point(state).expect("finite state");
        self.sup_over_box(&region, input)
    }
    fn sup_over_box(&self, region: &AxisBox, input: &[f64]) -> f64 {
        let u = if input.is_empty() {
            None
        } else {
            Some(AxisBox::point(input).expect("finite input"))
        };
        self.0.bound(region, u.as_ref()).map_or(0.0, |b| b.delta)
    }
    fn sup(&self) -> f64 {
        self.0.bound(&self.0.reduced_region_all(), self.0.inputs.as_ref()).map_or(0.0, |b| b.delta)
    }
}

/// Proposition 1 for a linear-Gaussian full/reduced pair (see the module docs).
#[derive(Clone, Debug)]
pub struct PartialMor {
    data: Arc<MorData>,
    map: Projection,
    full_name: String,
    reduced_name: String,
    ssr: Ssr,
}

fn linear(model: &Gmdp) -> Result<&LinearDynamics> {
    let d = model.dynamics().dims();
    if d.observation != 0 || d.disturbance != 0 {
        return Err(RelationError::Unsupported {
            model: model.name().to_string(),
            what: "observations or disturbances in an agent model",
            reason: "Proposition 1 is implemented for agents that do not observe their environment"
                .into(),
        });
    }
    model.dynamics().as_linear().ok_or_else(|| RelationError::Unsupported {
        model: model.name().to_string(),
        what: "non-linear dynamics",
        reason: "Proposition 1 is implemented for linear-Gaussian models".into(),
    })
}

fn gaussian_matrix(model: &Gmdp) -> Result<DMatrix<f64>> {
    match model.noise() {
        Noise::Gaussian(c) => Ok(c.matrix().clone()),
        _ => Err(RelationError::Unsupported {
            model: model.name().to_string(),
            what: "this noise law",
            reason: "Proposition 1 is implemented for untruncated Gaussian noise".into(),
        }),
    }
}

impl PartialMor {
    /// Proposition 1 for `reduced ⪯ full` with `x_r = F x`, interface `u = u_r`.
    pub fn new(full: &Gmdp, reduced: &Gmdp, map: &Projection) -> Result<Self> {
        let lf = linear(full)?;
        let lr = linear(reduced)?;
        check_dim("projection source (full state)", full.state_dim(), map.source_dim())?;
        check_dim("projection image (reduced state)", reduced.state_dim(), map.target_dim())?;
        check_dim("reduced input", full.input_dim(), reduced.input_dim())?;
        check_dim("reduced output", full.output().output_dim(), reduced.output().output_dim())?;
        if full.params() != reduced.params() {
            return Err(RelationError::Mismatch {
                what: "the parameter boxes of the full and reduced models",
                reason: "θ is shared and must range over the same Θ".into(),
            });
        }
        let kept = map.axes().to_vec();
        let dropped = map.complement();
        let sigma = gaussian_matrix(full)?;
        let sigma_r = gaussian_matrix(reduced)?;
        for (i, &ki) in kept.iter().enumerate() {
            for (j, &kj) in kept.iter().enumerate() {
                if sigma[(ki, kj)] != sigma_r[(i, j)] {
                    return Err(RelationError::Mismatch {
                        what: "the kept noise of the full model and the reduced noise",
                        reason: format!(
                            "Σ[{ki}, {kj}] = {} but Σ_r[{i}, {j}] = {} (the maximal coupling of \
                             the kept noises needs equal covariances)",
                            sigma[(ki, kj)],
                            sigma_r[(i, j)]
                        ),
                    });
                }
            }
            for &d in &dropped {
                if sigma[(ki, d)] != 0.0 {
                    return Err(RelationError::Unsupported {
                        model: full.name().to_string(),
                        what: "noise correlated between kept and dropped axes",
                        reason: format!("Σ[{ki}, {d}] = {}", sigma[(ki, d)]),
                    });
                }
            }
        }
        for &d1 in &dropped {
            for &d2 in &dropped {
                if d1 != d2 && sigma[(d1, d2)] != 0.0 {
                    return Err(RelationError::Unsupported {
                        model: full.name().to_string(),
                        what: "correlated noise on the dropped axes",
                        reason: format!("Σ[{d1}, {d2}] = {}", sigma[(d1, d2)]),
                    });
                }
            }
        }
        let inputs = match (full.input_space(), reduced.input_space()) {
            (None, None) => None,
            (Some(u), Some(ur)) if ur.is_subset_of(u) => Some(ur.clone()),
            _ => {
                return Err(RelationError::Mismatch {
                    what: "the input spaces of the full and reduced models",
                    reason: "the interface u = u_r needs U_r ⊆ U".into(),
                });
            }
        };
        let initial = map.apply_box(full.initial_set());
        if !initial.is_subset_of(reduced.initial_set()) {
            return Err(RelationError::Mismatch {
                what: "the initial sets of the full and reduced models",
                reason: format!(
                    "F(X₀) = {initial} is not inside X_r,0 = {} (Definition 5(a))",
                    reduced.initial_set()
                ),
            });
        }
        let kept_chol = gmdp_core::Covariance::from_matrix(sigma_r)?.cholesky_lower().clone();
        let dropped_std: Vec<f64> = dropped.iter().map(|&d| sigma[(d, d)].sqrt()).collect();
        // State independence: the kept columns of F A(θ) − A_r(θ) F and of A(θ)[D, ·] vanish
        // for every parameter term.
        let columns_vanish = |m: &DMatrix<f64>, mr: &DMatrix<f64>| {
            kept.iter().enumerate().all(|(jr, &j)| {
                kept.iter().enumerate().all(|(i, &ki)| m[(ki, j)] == mr[(i, jr)])
                    && dropped.iter().all(|&d| m[(d, j)] == 0.0)
            })
        };
        let mut state_independent = columns_vanish(lf.base_state_matrix(), lr.base_state_matrix());
        for (ak, ark) in lf.param_terms().iter().zip(lr.param_terms()) {
            state_independent &= columns_vanish(ak, ark);
        }
        let data = Arc::new(MorData {
            full: lf.clone(),
            reduced: lr.clone(),
            kept,
            dropped,
            kept_chol,
            dropped_std,
            full_space: full.state_space().clone(),
            inputs,
            params: full.params().cloned(),
            state_independent,
        });
        // ε: sup over X of ‖(C − C_r F) x‖ (vertices of X; the norm is convex).
        let c_diff = full.output().matrix() - reduced.output().matrix() * map.matrix();
        let epsilon = if c_diff.iter().all(|v| *v == 0.0) {
            0.0
        } else {
            vertices(&[full.state_space()])
                .iter()
                .map(|x| {
                    let row: Vec<Interval> = (0..c_diff.nrows())
                        .map(|i| {
                            (0..x.len()).fold(Interval::point(0.0), |s, j| {
                                s + Interval::point(c_diff[(i, j)]) * x[j]
                            })
                        })
                        .collect();
                    norm_upper(&row)
                })
                .fold(0.0, f64::max)
        };
        let ssr = Ssr::new(
            reduced.name(),
            full.name(),
            reduced.state_space().clone(),
            reduced.input_dim(),
            Relation::exact(map),
            Interface::Identity,
            EpsDelta::new(epsilon, Delta::Field(Arc::new(MorDelta(Arc::clone(&data)))))?,
        )?;
        Ok(Self {
            data,
            map: map.clone(),
            full_name: full.name().to_string(),
            reduced_name: reduced.name().to_string(),
            ssr,
        })
    }

    /// The SSR `reduced ⪯ full` (ε from the output maps, δ the [`MorDelta`] field).
    pub fn ssr(&self) -> &Ssr {
        &self.ssr
    }

    /// The map F.
    pub fn map(&self) -> &Projection {
        &self.map
    }

    /// The δ field over the reduced state.
    pub fn delta_field(&self) -> MorDelta {
        MorDelta(Arc::clone(&self.data))
    }

    /// Proposition 1's `δ_r(x, u_r)` at a full state (maximised over θ).
    pub fn delta_at_full_state(&self, full_state: &[f64], input: &[f64]) -> f64 {
        self.bound_at_full_state(full_state, input).delta
    }

    /// The bound's details at a full state.
    pub fn bound_at_full_state(&self, full_state: &[f64], input: &[f64]) -> MorBound {
        let x = AxisBox::point(full_state).expect("finite state");
        let u = if input.is_empty() {
            None
        } else {
            Some(AxisBox::point(input).expect("finite input"))
        };
        self.data.bound_over(&x, u.as_ref())
    }

    /// `sup_{x ∈ X} δ_r(x, u_r)` with its details (the case study's δ₁(u)).
    pub fn bound_for_input(&self, input: &[f64]) -> MorBound {
        let u = if input.is_empty() {
            None
        } else {
            Some(AxisBox::point(input).expect("finite input"))
        };
        self.data.bound(&self.data.reduced_region_all(), u.as_ref()).expect("the domain is related")
    }

    /// Names of (full, reduced).
    pub fn names(&self) -> (&str, &str) {
        (&self.full_name, &self.reduced_name)
    }
}

/// The antecedent of Theorem 1, `∀ n ∈ N: (A_r × S)(n) ⪯ (A ×_a S)(n)`, certified for every
/// adversary of an ambiguity set.
///
/// Only [`UniformSsr::from_agent_reduction`] builds one: the agents' relation comes from
/// Proposition 1 and the simulator is *shared*, coupled by the identity. On related states
/// `F x^A = x^{A_r}`, so the simulator sees the same observation `o^S` in both systems and any
/// adversary `n(x^S, o^S)` produces the same disturbance on both sides: the two simulator
/// kernels coincide and the identity coupling loses nothing, for every `n ∈ N`. The product
/// with the agents' coupling (the kernels factorise given the state, the noises being
/// independent) gives `δ = 1 − (1 − δ₁)(1 − 0) = δ₁` and `ε = ε₁`.
#[derive(Clone, Debug)]
pub struct UniformSsr {
    ssr: Ssr,
    agent: String,
    reduced_agent: String,
    proxy_relation: Relation,
    agent_map: Projection,
    simulator_name: String,
    simulator_state_dim: usize,
    hidden: AxisBox,
    family: String,
}

impl UniformSsr {
    /// The antecedent from Proposition 1 on the agents and the shared simulator `S(N)`.
    pub fn from_agent_reduction(
        agents: &PartialMor,
        simulator: &Gmdp,
        ambiguity: &AmbiguitySet,
    ) -> Result<Self> {
        let family = ambiguity.family();
        check_dim(
            "simulator observation (o^S = F x^A)",
            agents.map.target_dim(),
            simulator.observation_dim(),
        )?;
        check_dim("adversary state", simulator.state_dim(), family.state_dim())?;
        check_dim("adversary observation", simulator.observation_dim(), family.observation_dim())?;
        check_dim("adversary disturbance", simulator.disturbance_dim(), family.disturbance_dim())?;
        let n_s = simulator.state_dim();
        let identity = Ssr::new(
            simulator.name(),
            simulator.name(),
            simulator.state_space().clone(),
            0,
            Relation::identity(n_s),
            Interface::Identity,
            EpsDelta::constant(0.0, 0.0)?,
        )?;
        let ssr = compose_local(agents.ssr(), &identity)?;
        let n_r = agents.map.target_dim();
        let proxy_relation =
            Relation::Product(vec![Relation::identity(n_r), Relation::identity(n_s)]);
        let ssr = Ssr::new(
            format!("({}×{})(N)", agents.reduced_name, simulator.name()),
            format!("({}×_a{})(N)", agents.full_name, simulator.name()),
            ssr.abstract_domain().clone(),
            ssr.abstract_input_dim(),
            ssr.relation().clone(),
            ssr.interface().clone(),
            ssr.accuracy().clone(),
        )?;
        Ok(Self {
            ssr,
            agent: agents.full_name.clone(),
            reduced_agent: agents.reduced_name.clone(),
            proxy_relation,
            agent_map: agents.map.clone(),
            simulator_name: simulator.name().to_string(),
            simulator_state_dim: n_s,
            hidden: ambiguity.hidden().clone(),
            family: crate::inclusion::family_fingerprint(&**family),
        })
    }

    /// The SSR `(A_r × S)(n) ⪯ (A ×_a S)(n)` with relation `R_a`.
    pub fn ssr(&self) -> &Ssr {
        &self.ssr
    }
    /// The full agent's name (A).
    pub fn agent(&self) -> &str {
        &self.agent
    }
    /// The reduced agent's name (A_r).
    pub fn reduced_agent(&self) -> &str {
        &self.reduced_agent
    }
    /// The relation R on the proxy space with `R_a = R ∘ ×_a`.
    pub fn proxy_relation(&self) -> &Relation {
        &self.proxy_relation
    }
    /// F (agent state → reduced agent state).
    pub fn agent_map(&self) -> &Projection {
        &self.agent_map
    }
    /// The simulator's name.
    pub fn simulator_name(&self) -> &str {
        &self.simulator_name
    }
    /// The simulator's state dimension.
    pub fn simulator_state_dim(&self) -> usize {
        self.simulator_state_dim
    }
    /// The hidden box H of the ambiguity set the antecedent holds for.
    pub fn hidden(&self) -> &AxisBox {
        &self.hidden
    }
    /// A description of the adversary family.
    pub fn family(&self) -> &str {
        &self.family
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use gmdp_core::Covariance;

    fn agent(a1: f64, a2: f64, var_xi: f64) -> (Gmdp, Gmdp) {
        agent_with(a1, a2, var_xi, 0.5)
    }

    fn agent_with(a1: f64, a2: f64, var_xi: f64, tau_reduced: f64) -> (Gmdp, Gmdp) {
        let tau = 0.5;
        #[rustfmt::skip]
        let a0 = DMatrix::from_row_slice(3, 3, &[a1, 0.0, 0.0, a2, 0.0, 0.0, 0.0, tau, 1.0]);
        let mut theta = DMatrix::zeros(3, 3);
        theta[(1, 1)] = 1.0;
        let full = LinearDynamics::new(a0)
            .unwrap()
            .with_param_term(theta)
            .unwrap()
            .with_input(DMatrix::from_row_slice(3, 1, &[0.001, tau, 0.0]))
            .unwrap();
        let full = Gmdp::builder(
            "A",
            Arc::new(full),
            Noise::Gaussian(Covariance::from_variances(&[var_xi, 0.2, 0.1]).unwrap()),
        )
        .state_space(AxisBox::new(vec![-0.05, 0.0, 0.0], vec![0.05, 3.0, 3.5]).unwrap())
        .input_space(AxisBox::new(vec![-5.0], vec![5.0]).unwrap())
        .params(AxisBox::new(vec![0.79], vec![0.81]).unwrap())
        .output(gmdp_core::OutputMap::select(3, &[1, 2]))
        .build()
        .unwrap();
        let mut theta_r = DMatrix::zeros(2, 2);
        theta_r[(0, 0)] = 1.0;
        let red = LinearDynamics::new(DMatrix::from_row_slice(2, 2, &[0.0, 0.0, tau_reduced, 1.0]))
            .unwrap()
            .with_param_term(theta_r)
            .unwrap()
            .with_input(DMatrix::from_row_slice(2, 1, &[tau, 0.0]))
            .unwrap();
        let red = Gmdp::builder(
            "A_r",
            Arc::new(red),
            Noise::Gaussian(Covariance::from_variances(&[0.2, 0.1]).unwrap()),
        )
        .state_space(AxisBox::new(vec![0.0, 0.0], vec![3.0, 3.5]).unwrap())
        .input_space(AxisBox::new(vec![-5.0], vec![5.0]).unwrap())
        .params(AxisBox::new(vec![0.79], vec![0.81]).unwrap())
        .build()
        .unwrap();
        (full, red)
    }

    #[test]
    fn decoupled_reduction_loses_only_the_dropped_mass() {
        let (full, red) = agent(0.2, 0.0, 1e-3);
        let f = Projection::new("F", 3, vec![1, 2]).unwrap();
        let mor = PartialMor::new(&full, &red, &f).unwrap();
        assert!(mor.delta_field().is_state_independent());
        let b = mor.bound_for_input(&[5.0]);
        assert_eq!(b.shift_upper, 0.0);
        // Worst ξ = 0.05: mean 0.2·0.05 + 0.001·5 = 0.015.
        let exact = 1.0 - gmdp_core::normal::normal_interval(0.015, 1e-3f64.sqrt(), -0.05, 0.05);
        assert!(b.delta >= exact && b.delta - exact < 1e-12, "{} vs {exact}", b.delta);
        assert!(b.dropped_mean[0].contains(0.015) && b.dropped_mean[0].contains(-0.005));
        // Pointwise at ξ = 0 the mean is 0.005: a smaller δ.
        let at0 = mor.delta_at_full_state(&[0.0, 1.0, 1.0], &[5.0]);
        assert!(at0 < b.delta);
        assert_eq!(mor.ssr().epsilon(), 0.0);
        assert!((mor.ssr().delta().sup() - b.delta).abs() < 1e-15);
    }

    #[test]
    fn coupled_reduction_adds_the_shift() {
        let (full, red) = agent(0.2, 0.5, 1e-3);
        let f = Projection::new("F", 3, vec![1, 2]).unwrap();
        let mor = PartialMor::new(&full, &red, &f).unwrap();
        // γ = (a₂ ξ, 0): |γ| ≤ 0.5·0.05 = 0.025, whitened by √0.2.
        let b = mor.bound_for_input(&[0.0]);
        let expected = 0.025 / 0.2f64.sqrt();
        assert!(b.shift_upper >= expected && b.shift_upper < expected + 1e-12);
        // γ reads only the dropped ξ: δ does not depend on the reduced state.
        assert!(mor.delta_field().is_state_independent());
        // A reduced model with a different τ in s⁺ = s + τ v: γ = (0, 0.1 v) reads v.
        let (full2, red2) = agent_with(0.2, 0.0, 1e-3, 0.4);
        let mor2 = PartialMor::new(&full2, &red2, &f).unwrap();
        assert!(!mor2.delta_field().is_state_independent());
        let field = mor2.delta_field();
        let slow = field.at(&[0.5, 1.0], &[0.0]);
        let fast = field.at(&[3.0, 1.0], &[0.0]);
        assert!(slow < fast, "{slow} vs {fast}");
        let cell = AxisBox::new(vec![0.5, 0.0], vec![3.0, 1.0]).unwrap();
        assert!(field.sup_over_box(&cell, &[0.0]) >= fast);
        let (_, red_bad) = agent(0.2, 0.0, 1e-3);
        let bad_map = Projection::new("F", 3, vec![2, 1]).unwrap();
        // Swapped axes: the covariances still agree only if Σ_v = Σ_s, which they do not.
        assert!(PartialMor::new(&full, &red_bad, &bad_map).is_err());
    }
}
