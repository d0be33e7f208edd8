//! Theorem 2 (ambiguity compensation): the δ that compensates parametric and adversarial
//! ambiguity, as a sound [`DeltaField`].
//!
//! The family `(A_r × S)(θ, n_η)` and the nominal `(A_r × S)(θ̂, n̂)` are related by the
//! identity relation, interface `u = û` and ε = 0. Their successor means differ by the
//! offset of eq. (Delta),
//!
//! `Δ(x̂, û; θ, η) = f(x̂, û; θ) + n_η(x̂) − f̂(x̂, û; θ̂) − n̂(x̂)`,
//!
//! and the maximal coupling of `N(f̂ + n̂, Σ)` and `N(f + n_η, Σ)` keeps the pair equal with
//! probability `1 − TV`, so
//!
//! `δ(x̂, û) = 1 − 2Φ(−½ sup_{θ ∈ Θ, η ∈ H} ‖Δ(x̂, û; θ, η)‖)`.
//!
//! ## The norm
//! For non-unit noise the total-variation distance of two Gaussians with covariance Σ is
//! `1 − 2Φ(−½‖Σ^{-1/2} Δ‖)`: [`DeltaNorm::Mahalanobis`] is the valid bound and the default.
//! [`DeltaNorm::Euclidean`] (the theorem's unweighted `‖Δ‖`) is valid only for Σ = I, and
//! [`DeltaNorm::AppendixSum`] (the appendix's literal scalar `|Σₖ Δₖ|`) is not a norm of the
//! offset vector at all; both are offered for comparison with the paper.
//!
//! ## Soundness of the supremum
//! Δ is kept as canonical polynomials ([`gmdp_core::expr::Poly`]); each component is
//! enclosed by interval arithmetic over `x̂ ∈ region`, `û`, `θ ∈ Θ`, `η ∈ H`, grouping terms
//! by the state variables first (so that `θ v − θ̂ v` is evaluated as `v (θ − θ̂)`), and the
//! norm is bounded over the box of component enclosures. When every variable occurs once
//! per group (the case study: `(θ^A − θ̂^A) v̂_A`, `(θ^E − θ̂^E) v̂_S`,
//! `τ v̂_S (cos(β + Ψ) − 1)`) the enclosures are the exact ranges up to rounding, so the
//! bound equals the supremum; otherwise it over-approximates it. The monotonicity argument
//! of the case study is the same fact in words: each `|Δₖ|` grows with `|v̂|` and with
//! `|θ − θ̂|` or `|β + Ψ|`, so the supremum sits at a corner.
//!
//! Truncated noise (the simulator's `W^E` marginal) is not exactly Gaussian: the bound adds
//! `TV(N_W, N) = 1 − N(W)` for each model whose noise is truncated (rounded up, never 0).

use gmdp_core::expr::{Poly, Slot, Var};
use gmdp_core::{AxisBox, Covariance, DeltaField, Expr, Interval, Noise};
use nalgebra::DMatrix;

use crate::bounds::{add_up, normal_tail_upper, tv_upper};
use crate::error::{RelationError, Result, check_dim};
use crate::linalg::{norm_upper, whitened_norm_upper};

/// How ‖Δ‖ is measured in Theorem 2.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DeltaNorm {
    /// `‖Σ^{-1/2} Δ‖`: the total-variation bound for noise covariance Σ (default, sound).
    Mahalanobis,
    /// `‖Δ‖₂`: the theorem as printed; valid only for Σ = I (comparison only).
    Euclidean,
    /// `|Σₖ Δₖ|`: the appendix's scalar sum (comparison only).
    AppendixSum,
}

impl DeltaNorm {
    /// The command-line name (`mahalanobis`, `euclidean`, `appendix`).
    pub fn as_str(self) -> &'static str {
        match self {
            DeltaNorm::Mahalanobis => "mahalanobis",
            DeltaNorm::Euclidean => "euclidean",
            DeltaNorm::AppendixSum => "appendix",
        }
    }

    /// Whether δ computed with this norm is a valid bound for the given covariance.
    pub fn is_sound_for(self, cov: &Covariance) -> bool {
        match self {
            DeltaNorm::Mahalanobis => true,
            DeltaNorm::Euclidean => {
                let m = cov.matrix();
                (0..m.nrows())
                    .all(|i| (0..m.ncols()).all(|j| m[(i, j)] == if i == j { 1.0 } else { 0.0 }))
            }
            DeltaNorm::AppendixSum => false,
        }
    }
}

impl std::str::FromStr for DeltaNorm {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "mahalanobis" => Ok(DeltaNorm::Mahalanobis),
            "euclidean" => Ok(DeltaNorm::Euclidean),
            "appendix" => Ok(DeltaNorm::AppendixSum),
            other => Err(format!(
                "unknown δ₂ norm '{other}' (expected mahalanobis, euclidean or appendix)"
            )),
        }
    }
}

/// The untruncated covariance of a noise law and an upper bound of its total-variation
/// distance to the untruncated Gaussian.
pub fn gaussian_part(model: &str, noise: &Noise) -> Result<(DMatrix<f64>, f64)> {
    match noise {
        Noise::Zero(_) => Err(RelationError::Unsupported {
            model: model.to_string(),
            what: "noise-free models",
            reason: "Theorem 2 couples Gaussian noises".into(),
        }),
        Noise::Gaussian(c) => Ok((c.matrix().clone(), 0.0)),
        Noise::Truncated(t) => {
            let mut slack = 0.0;
            for (axis, s) in t.cov().std_devs().iter().enumerate() {
                let (lo, hi) = t.support().interval(axis);
                slack = add_up(slack, normal_tail_upper(*s, lo, hi));
            }
            Ok((t.cov().matrix().clone(), slack))
        }
        Noise::Product(blocks) => {
            let parts: Vec<(DMatrix<f64>, f64)> =
                blocks.iter().map(|b| gaussian_part(model, b)).collect::<Result<_>>()?;
            let n: usize = parts.iter().map(|p| p.0.nrows()).sum();
            let mut m = DMatrix::zeros(n, n);
            let mut slack = 0.0;
            let mut o = 0;
            for (p, s) in parts {
                let k = p.nrows();
                m.view_mut((o, o), (k, k)).copy_from(&p);
                o += k;
                slack = add_up(slack, s);
            }
            Ok((m, slack))
        }
    }
}

/// Theorem 2's δ field (see the module docs).
#[derive(Clone, Debug)]
pub struct AmbiguityCompensation {
    offsets: Vec<Poly>,
    raw_offsets: Vec<Expr>,
    exact: bool,
    sum: Poly,
    raw_sum: Expr,
    order: Vec<Var>,
    cov: Covariance,
    truncation_slack: f64,
    params: Option<AxisBox>,
    hidden: Option<AxisBox>,
    state_space: AxisBox,
    input_space: Option<AxisBox>,
    norm: DeltaNorm,
}

/// The data of Theorem 2 for one family/nominal pair.
#[derive(Clone, Debug)]
pub struct AmbiguityProblem<'a> {
    /// `f(x̂, û; θ) + n_η(x̂)` over `State`, `Input`, `Param`, `Hidden`.
    pub family: &'a [Expr],
    /// `f̂(x̂, û; θ̂) + n̂(x̂)` over `State`, `Input`.
    pub nominal: &'a [Expr],
    /// Θ (`None` without parameters).
    pub params: Option<&'a AxisBox>,
    /// H (`None` without adversary).
    pub hidden: Option<&'a AxisBox>,
    /// X̂.
    pub state_space: &'a AxisBox,
    /// Û (`None` without inputs).
    pub input_space: Option<&'a AxisBox>,
    /// The nominal model's noise.
    pub nominal_noise: &'a Noise,
    /// The family's noise.
    pub family_noise: &'a Noise,
}

impl AmbiguityCompensation {
    /// Builds the field; fails on mismatched sizes, different untruncated covariances, or a
    /// nominal map that reads parameters or hidden variables.
    pub fn new(problem: &AmbiguityProblem<'_>, norm: DeltaNorm) -> Result<Self> {
        let n = problem.state_space.dim();
        check_dim("family components", n, problem.family.len())?;
        check_dim("nominal components", n, problem.nominal.len())?;
        let dim_of = |b: Option<&AxisBox>| b.map_or(0, AxisBox::dim);
        for e in problem.nominal {
            if e.vars().iter().any(|v| matches!(v.slot, Slot::Param | Slot::Hidden)) {
                return Err(RelationError::Unsupported {
                    model: "nominal model".into(),
                    what: "uncertain parameters or hidden variables in the nominal map",
                    reason: "the nominal model fixes θ̂ and n̂".into(),
                });
            }
        }
        for e in problem.family.iter().chain(problem.nominal) {
            for v in e.vars() {
                let limit = match v.slot {
                    Slot::State => n,
                    Slot::Input => dim_of(problem.input_space),
                    Slot::Param => dim_of(problem.params),
                    Slot::Hidden => dim_of(problem.hidden),
                    _ => 0,
                };
                if v.idx() >= limit {
                    return Err(RelationError::Unsupported {
                        model: "ambiguity family".into(),
                        what: "a variable outside the declared spaces",
                        reason: format!(
                            "{v} is not a state, input, parameter or hidden variable of the problem"
                        ),
                    });
                }
            }
        }
        let (cov_nominal, slack_nominal) = gaussian_part("nominal model", problem.nominal_noise)?;
        let (cov_family, slack_family) = gaussian_part("ambiguity family", problem.family_noise)?;
        check_dim("noise", n, cov_nominal.nrows())?;
        if cov_nominal != cov_family {
            return Err(RelationError::Mismatch {
                what: "the nominal and family noise laws",
                reason: "Theorem 2 couples Gaussians with the same (untruncated) covariance".into(),
            });
        }
        let cov = Covariance::from_matrix(cov_nominal)?;
        let raw_offsets: Vec<Expr> =
            problem.family.iter().zip(problem.nominal).map(|(f, g)| f - g).collect();
        let mut exact = true;
        let offsets: Vec<Poly> = raw_offsets
            .iter()
            .map(|e| {
                let c = e.canonical();
                exact &= c.exact;
                c.poly
            })
            .collect();
        let raw_sum = Expr::sum(raw_offsets.iter().cloned());
        let c = raw_sum.canonical();
        exact &= c.exact;
        let sum = c.poly;
        let mut order: Vec<Var> = (0..n).map(|i| Var::new(Slot::State, i)).collect();
        order.extend((0..dim_of(problem.input_space)).map(|i| Var::new(Slot::Input, i)));
        Ok(Self {
            offsets,
            raw_offsets,
            exact,
            sum,
            raw_sum,
            order,
            cov,
            truncation_slack: add_up(slack_nominal, slack_family),
            params: problem.params.cloned(),
            hidden: problem.hidden.cloned(),
            state_space: problem.state_space.clone(),
            input_space: problem.input_space.cloned(),
            norm,
        })
    }

    /// The offset Δ in canonical form, one polynomial per state component.
    pub fn offsets(&self) -> &[Poly] {
        &self.offsets
    }

    /// The state axes the bound reads: the canonical offsets' when their coefficients are
    /// exact (then they are the bound's expressions), else the raw offsets' (the bound falls
    /// back to them).
    pub fn state_axes(&self) -> Vec<usize> {
        let mut axes = std::collections::BTreeSet::new();
        let mut add = |vars: std::collections::BTreeSet<Var>| {
            axes.extend(vars.into_iter().filter(|v| v.slot == Slot::State).map(|v| v.idx()));
        };
        if self.exact {
            self.offsets.iter().for_each(|p| add(p.vars()));
        } else {
            self.raw_offsets.iter().for_each(|e| add(e.vars()));
        }
        axes.into_iter().collect()
    }

    /// The norm.
    pub fn norm(&self) -> DeltaNorm {
        self.norm
    }

    /// The noise covariance Σ.
    pub fn cov(&self) -> &Covariance {
        &self.cov
    }

    /// The added bound for truncated noise.
    pub fn truncation_slack(&self) -> f64 {
        self.truncation_slack
    }

    fn env<'a>(
        &'a self,
        state: &'a AxisBox,
        input: &'a [Interval],
    ) -> impl Fn(Var) -> Interval + 'a {
        move |v: Var| {
            let (lo, hi) = match v.slot {
                Slot::State => state.interval(v.idx()),
                Slot::Input => return input[v.idx()],
                Slot::Param => self.params.as_ref().expect("checked").interval(v.idx()),
                Slot::Hidden => self.hidden.as_ref().expect("checked").interval(v.idx()),
                _ => unreachable!("checked in new"),
            };
            Interval::new(lo, hi)
        }
    }

    fn enclose(&self, poly: &Poly, raw: &Expr, env: &dyn Fn(Var) -> Interval) -> Interval {
        let raw_iv = raw.eval_interval(env).unwrap_or_else(|_| Interval::entire());
        if !self.exact {
            // Rounded coefficients: only the raw expression is a sound enclosure.
            return raw_iv;
        }
        match poly.eval_interval(env, &self.order) {
            // Both are enclosures of the same real function: intersect.
            Ok(g) => {
                let (lo, hi) = (g.lo().max(raw_iv.lo()), g.hi().min(raw_iv.hi()));
                if lo <= hi { Interval::new(lo, hi) } else { g }
            }
            Err(_) => raw_iv,
        }
    }

    /// Enclosures of `Δₖ` over `x̂ ∈ state`, `û ∈ input`, θ ∈ Θ, η ∈ H.
    pub fn offset_enclosure(&self, state: &AxisBox, input: &[Interval]) -> Vec<Interval> {
        let env = self.env(state, input);
        self.offsets.iter().zip(&self.raw_offsets).map(|(p, r)| self.enclose(p, r, &env)).collect()
    }

    /// An upper bound of `sup ‖Δ‖` over `x̂ ∈ state`, `û ∈ input`, θ ∈ Θ, η ∈ H.
    pub fn norm_upper(&self, state: &AxisBox, input: &[Interval]) -> f64 {
        match self.norm {
            DeltaNorm::Mahalanobis => {
                whitened_norm_upper(self.cov.cholesky_lower(), &self.offset_enclosure(state, input))
            }
            DeltaNorm::Euclidean => norm_upper(&self.offset_enclosure(state, input)),
            DeltaNorm::AppendixSum => {
                let env = self.env(state, input);
                self.enclose(&self.sum, &self.raw_sum, &env).mag()
            }
        }
    }

    /// δ over a box of states and inputs (rounded up).
    pub fn delta_over(&self, state: &AxisBox, input: &[Interval]) -> f64 {
        add_up(tv_upper(self.norm_upper(state, input)), self.truncation_slack)
    }

    fn input_point(&self, input: &[f64]) -> Vec<Interval> {
        input.iter().map(|u| Interval::point(*u)).collect()
    }
}

impl DeltaField for AmbiguityCompensation {
    fn at(&self, state: &[f64], input: &[f64]) -> f64 {
        let region = AxisBox::point(state).expect("finite state");
        self.delta_over(&region, &self.input_point(input))
    }
    fn sup_over_box(&self, region: &AxisBox, input: &[f64]) -> f64 {
        self.delta_over(region, &self.input_point(input))
    }
    fn sup(&self) -> f64 {
        let input: Vec<Interval> = match &self.input_space {
            None => vec![],
            Some(u) => {
                (0..u.dim()).map(|i| Interval::new(u.interval(i).0, u.interval(i).1)).collect()
            }
        };
        self.delta_over(&self.state_space, &input)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 2-D toy: x⁺ = θ x + η (family) vs 0.8 x (nominal), Σ = diag(s²).
    fn toy(norm: DeltaNorm, var: f64) -> AmbiguityCompensation {
        let family = vec![Expr::param(0) * Expr::state(0), Expr::state(1) + Expr::hidden(0)];
        let nominal = vec![0.8 * Expr::state(0), Expr::state(1)];
        let params = AxisBox::new(vec![0.79], vec![0.81]).unwrap();
        let hidden = AxisBox::new(vec![-0.1], vec![0.05]).unwrap();
        let space = AxisBox::new(vec![0.0, 0.0], vec![3.0, 1.0]).unwrap();
        let noise = Noise::Gaussian(Covariance::from_variances(&[var, var]).unwrap());
        AmbiguityCompensation::new(
            &AmbiguityProblem {
                family: &family,
                nominal: &nominal,
                params: Some(&params),
                hidden: Some(&hidden),
                state_space: &space,
                input_space: None,
                nominal_noise: &noise,
                family_noise: &noise,
            },
            norm,
        )
        .unwrap()
    }

    #[test]
    fn supremum_is_the_corner_value() {
        for (norm, r) in [
            (DeltaNorm::Euclidean, (0.03f64.powi(2) + 0.1f64.powi(2)).sqrt()),
            (DeltaNorm::Mahalanobis, (0.03f64.powi(2) + 0.1f64.powi(2)).sqrt() / 0.5),
            (DeltaNorm::AppendixSum, 0.13),
        ] {
            let field = toy(norm, 0.25);
            let d = field.sup();
            let exact = gmdp_core::normal::tv_shifted_unit_gaussians(r);
            assert!(d >= exact && d - exact < 1e-9, "{norm:?}: {d} vs {exact}");
            // Pointwise at x = (1, 0): |Δ₁| ≤ 0.01.
            let at = field.at(&[1.0, 0.5], &[]);
            assert!(at < d);
        }
        assert!(!DeltaNorm::Euclidean.is_sound_for(toy(DeltaNorm::Euclidean, 0.25).cov()));
        assert!(DeltaNorm::Euclidean.is_sound_for(toy(DeltaNorm::Euclidean, 1.0).cov()));
    }

    #[test]
    fn cell_bounds_are_tight_thanks_to_grouping() {
        let field = toy(DeltaNorm::Euclidean, 1.0);
        let cell = AxisBox::new(vec![2.9, 0.0], vec![3.0, 0.1]).unwrap();
        let enc = field.offset_enclosure(&cell, &[]);
        // Δ₁ = x (θ − 0.8) on x ∈ [2.9, 3]: exactly [−0.03, 0.03] up to rounding.
        assert!(enc[0].mag() < 0.0300001, "{}", enc[0]);
    }
}
