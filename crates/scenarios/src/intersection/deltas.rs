//! The case study's relations: the inclusion `S(N) ⊒ E`, δ₁ (Proposition 1), δ₂ (Theorem 2)
//! and the contract of Theorem 1 that joins them.
//!
//! - The environment's dynamics are *expressions* ([`environment_exprs`]) compiled into the
//!   `ExprDynamics` that [`Intersection::environment`] simulates with, and the adversary
//!   family `n_{β,Ψ}(x^S) = [0, τ v^S cos(β + Ψ)]` is an expression family
//!   ([`adversary_family`]); the inclusion check proves the identity on those very maps.
//! - Witness: `η* = (β, Ψ)`, read off the environment's state.
//! - δ₁ from Proposition 1 for `A_r ⪯ A` with `F = (v, s)` (γ ≡ 0 because a₂ = a₃ = 0, so
//!   δ₁(u) is the worst mass of ξ⁺ leaving `X_ξ`).
//! - δ₂ from Theorem 2 with `Δ = (f + n_η) − (f̂ + n̂)` built from the models' own maps.

use std::io::Write;
use std::sync::Arc;

use agc::ProxyContract;
use anyhow::Context;
use gmdp_core::expr::{Slot, Var};
use gmdp_core::{AmbiguitySet, AxisBox, DeltaField, Expr, ExprAdversaryFamily, Gmdp, Noise};
use relations::{
    AmbiguityCompensation, AmbiguityProblem, DeltaNorm, Inclusion, InclusionConfig,
    InclusionProblem, PartialMor, Projection, UniformSsr, check_inclusion,
};

use super::{Intersection, IntersectionParams};

/// Names of E's state variables (for rendering).
pub const ENV_STATE_NAMES: [&str; 6] = ["β", "dΨ", "Ψ", "v", "s_x", "s_y"];
/// Names of the proxy's state variables (v_A, s_A, v_S, s_S).
pub const PROXY_STATE_NAMES: [&str; 4] = ["v_A", "s_A", "v_S", "s_S"];

/// `f^E(x, o; θ)` of eq. (env_car) over `State(0..6) = (β, dΨ, Ψ, v, s_x, s_y)`,
/// `Observation(0..3) = x^A = (ξ, v_A, s_A)` and `Param(0) = θ^E`.
pub fn environment_exprs(params: &IntersectionParams) -> Vec<Expr> {
    let e = &params.environment;
    let tau = params.tau;
    let k_beta = e.cornering * e.gravity * e.friction;
    let k_psi = e.cornering * e.gravity * e.wheelbase * e.friction * e.mass / e.yaw_inertia;
    let x = Expr::state;
    let (beta, dpsi, psi, v, sx, sy) = (x(0), x(1), x(2), x(3), x(4), x(5));
    let xi_a = Expr::observation(0);
    let theta = Expr::param(0);
    // Written in the operation order of the paper's formulas (and of the closure this
    // replaced), so that the compiled map rounds exactly as before.
    let beta_dot = -k_beta * &beta / &v - &dpsi;
    let psi_ddot = -k_psi * &dpsi / &v;
    let heading = &beta + &psi;
    vec![
        &beta + tau * beta_dot,
        &dpsi + tau * psi_ddot,
        &psi + tau * &dpsi,
        &theta * &v + e.a4 * &xi_a,
        &sx + tau * &v * heading.cos() + e.a5 * &xi_a,
        &sy + tau * &v * heading.sin(),
    ]
}

/// The adversary family `n_{β,Ψ}(x^S, o^S) = [0, τ v^S cos(β + Ψ)]` (eq. disturbance_model)
/// as expressions over `State(0..2) = (v^S, s^S)`, `Observation(0..2)`, `Hidden(0..2) = (β, Ψ)`.
pub fn adversary_family(tau: f64) -> ExprAdversaryFamily {
    let d2 = tau * Expr::state(0) * (Expr::hidden(0) + Expr::hidden(1)).cos();
    ExprAdversaryFamily::new("lateral (β, Ψ)", 2, 2, 2, vec![Expr::constant(0.0), d2])
        .expect("variables within the declared sizes")
}

/// The witness `η*(x^E) = (β, Ψ)`.
pub fn witness() -> Vec<Expr> {
    vec![Expr::state(0), Expr::state(2)]
}

/// Everything the inclusion check of the case study needs.
#[derive(Clone, Debug)]
pub struct InclusionSetup {
    /// E.
    pub environment: Gmdp,
    /// S.
    pub simulator: Gmdp,
    /// N with the expression family.
    pub ambiguity: AmbiguitySet,
    /// O^E = X^A.
    pub observation_space: AxisBox,
    /// P: x^E ↦ (v, s_x).
    pub state_map: Projection,
    /// F: x^A ↦ (v, s).
    pub observation_map: Projection,
    /// η* = (β, Ψ).
    pub witness: Vec<Expr>,
}

impl InclusionSetup {
    /// The case study's setup with H = X_β^E × X_Ψ^E.
    pub fn new(case: &Intersection) -> anyhow::Result<Self> {
        let x = &case.params().environment.state_space;
        let hidden =
            AxisBox::from_intervals("adversary (β, Ψ)", &[(x[0][0], x[0][1]), (x[2][0], x[2][1])])?;
        Ok(Self {
            environment: case.environment()?,
            simulator: case.simulator()?,
            ambiguity: AmbiguitySet::new(Arc::new(adversary_family(case.tau())), hidden)?,
            observation_space: case.agent_state_space(),
            state_map: Projection::from_matrix("P", &case.map_p())?,
            observation_map: Projection::from_matrix("F", &case.map_f())?,
            witness: witness(),
        })
    }

    /// The same setup with another hidden box H (e.g. a smaller (β, Ψ) range).
    pub fn with_hidden(mut self, hidden: AxisBox) -> anyhow::Result<Self> {
        self.ambiguity = self.ambiguity.with_hidden(hidden)?;
        Ok(self)
    }

    /// The same setup with the simulator's parameter box Θ^S replaced.
    pub fn with_simulator_params(mut self, theta: AxisBox) -> anyhow::Result<Self> {
        let s = &self.simulator;
        self.simulator = Gmdp::builder(s.name(), Arc::clone(s.dynamics()), s.noise().clone())
            .state_space(s.state_space().clone())
            .initial_set(s.initial_set().clone())
            .output(s.output().clone())
            .params(theta)
            .build()?;
        Ok(self)
    }

    /// Runs the check with the default effort (4096 boxes, 256 samples, seed 0).
    pub fn check(&self) -> anyhow::Result<Inclusion> {
        let problem = InclusionProblem {
            concrete: &self.environment,
            observation_space: Some(&self.observation_space),
            simulator: &self.simulator,
            ambiguity: &self.ambiguity,
            state_map: &self.state_map,
            observation_map: &self.observation_map,
            witness: &self.witness,
        };
        Ok(check_inclusion(
            &problem,
            &InclusionConfig { max_boxes: 4096, search_samples: 256, seed: 0 },
        )?)
    }
}

/// Proposition 1 for `A_r ⪯ A` with `F = (v, s)`.
pub fn agent_reduction(case: &Intersection) -> anyhow::Result<PartialMor> {
    let f = Projection::from_matrix("F", &case.map_f())?;
    Ok(PartialMor::new(&case.agent()?, &case.reduced_agent()?, &f)?)
}

/// δ₁ at one gridded input.
#[derive(Clone, Debug, PartialEq)]
pub struct Delta1Row {
    /// The input u.
    pub u: f64,
    /// δ₁(u) (rounded up).
    pub delta1: f64,
    /// The range of the successor mean `a₁ ξ + b u` of ξ over `ξ ∈ X_ξ`, θ ∈ Θ.
    pub xi_mean: (f64, f64),
}

/// δ₁(u) on the gridded inputs (Proposition 1, worst ξ ∈ X_ξ).
pub fn delta1_per_input(case: &Intersection) -> anyhow::Result<Vec<Delta1Row>> {
    let mor = agent_reduction(case)?;
    Ok(case
        .input_points()
        .into_iter()
        .map(|u| {
            let b = mor.bound_for_input(&[u]);
            let m = b.dropped_mean[0];
            Delta1Row { u, delta1: b.delta, xi_mean: (m.lo(), m.hi()) }
        })
        .collect())
}

/// The proxy family `(A_r × S)(θ, n_η)` as expressions over `State(0..4) = (v_A, s_A, v_S,
/// s_S)`, `Input(0)`, `Param(0..2) = (θ^A, θ^E)`, `Hidden(0..2) = (β, Ψ)`, built from the
/// reduced agent's and the simulator's own maps with `o^S = x^{A_r}` and `d = n_η`.
pub fn proxy_family_exprs(
    case: &Intersection,
    family: &ExprAdversaryFamily,
) -> anyhow::Result<Vec<Expr>> {
    let agent = case.reduced_agent()?.dynamics().exprs().context("the reduced agent is linear")?;
    let sim = case.simulator()?.dynamics().exprs().context("the simulator is linear")?;
    let adversary = gmdp_core::AdversaryFamily::exprs(family).context("expression family")?;
    let proxy_of_sim = |v: Var| match v.slot {
        Slot::State => Some(Expr::state(2 + v.idx())),
        Slot::Observation => Some(Expr::state(v.idx())),
        _ => None,
    };
    let disturbance: Vec<Expr> = adversary.iter().map(|d| d.substitute(&proxy_of_sim)).collect();
    let mut out = agent;
    for c in sim {
        out.push(c.substitute(&|v: Var| match v.slot {
            Slot::State => Some(Expr::state(2 + v.idx())),
            Slot::Observation => Some(Expr::state(v.idx())),
            Slot::Disturbance => Some(disturbance[v.idx()].clone()),
            Slot::Param => Some(Expr::param(1 + v.idx())),
            _ => None,
        }));
    }
    Ok(out)
}

/// Theorem 2's δ₂ field for the case study under `norm`, with H = `hidden` (default the
/// paper's X_β^E × X_Ψ^E).
pub fn delta2_field(
    case: &Intersection,
    norm: DeltaNorm,
    hidden: Option<&AxisBox>,
) -> anyhow::Result<AmbiguityCompensation> {
    let setup_hidden = match hidden {
        Some(h) => h.clone(),
        None => InclusionSetup::new(case)?.ambiguity.hidden().clone(),
    };
    let family = proxy_family_exprs(case, &adversary_family(case.tau()))?;
    let nominal_model = case.proxy_nominal()?;
    let nominal = nominal_model.dynamics().exprs().context("the nominal proxy is linear")?;
    let family_noise = Noise::Product(vec![
        case.reduced_agent()?.noise().clone(),
        case.simulator()?.noise().clone(),
    ]);
    let theta = case.theta_box();
    let state_space = case.proxy_state_space();
    let u = case.params().agent.input_space;
    let inputs = AxisBox::new(vec![u[0]], vec![u[1]])?;
    Ok(AmbiguityCompensation::new(
        &AmbiguityProblem {
            family: &family,
            nominal: &nominal,
            params: Some(&theta),
            hidden: Some(&setup_hidden),
            state_space: &state_space,
            input_space: Some(&inputs),
            nominal_noise: nominal_model.noise(),
            family_noise: &family_noise,
        },
        norm,
    )?)
}

/// Renders a proxy-space variable.
pub fn proxy_var_name(v: Var) -> String {
    match v.slot {
        Slot::State => {
            PROXY_STATE_NAMES.get(v.idx()).map_or_else(|| v.to_string(), |s| (*s).to_string())
        }
        Slot::Param => {
            ["θ^A", "θ^E"].get(v.idx()).map_or_else(|| v.to_string(), |s| (*s).to_string())
        }
        Slot::Hidden => ["β", "Ψ"].get(v.idx()).map_or_else(|| v.to_string(), |s| (*s).to_string()),
        Slot::Input => "u".to_string(),
        _ => v.to_string(),
    }
}

/// Renders an environment-space variable.
pub fn env_var_name(v: Var) -> String {
    match v.slot {
        Slot::State => {
            ENV_STATE_NAMES.get(v.idx()).map_or_else(|| v.to_string(), |s| (*s).to_string())
        }
        Slot::Observation => {
            ["ξ^A", "v^A", "s^A"].get(v.idx()).map_or_else(|| v.to_string(), |s| (*s).to_string())
        }
        Slot::Param => "θ^E".to_string(),
        _ => v.to_string(),
    }
}

/// δ₂ on a grid of (v̂_A, v̂_S) points (endpoints included); δ₂ does not read the
/// positions or the input, which are fixed at the domain's lower corner and u = 0.
#[derive(Clone, Debug, PartialEq)]
pub struct Delta2Grid {
    /// v̂_A points.
    pub v_a: Vec<f64>,
    /// v̂_S points.
    pub v_s: Vec<f64>,
    /// δ₂, row-major with v̂_A outer.
    pub values: Vec<f64>,
}

impl Delta2Grid {
    /// Evaluates `field` at `points × points` grid points.
    pub fn evaluate(case: &Intersection, field: &AmbiguityCompensation, points: usize) -> Self {
        assert!(points >= 2, "a grid needs two points per axis");
        let d = case.proxy_state_space();
        let axis = |k: usize| -> Vec<f64> {
            let (lo, hi) = d.interval(k);
            (0..points)
                .map(|i| {
                    if i + 1 == points {
                        hi
                    } else {
                        lo + (hi - lo) * i as f64 / (points - 1) as f64
                    }
                })
                .collect()
        };
        let (v_a, v_s) = (axis(0), axis(2));
        let mut values = Vec::with_capacity(points * points);
        for &va in &v_a {
            for &vs in &v_s {
                values.push(field.at(&[va, d.interval(1).0, vs, d.interval(3).0], &[0.0]));
            }
        }
        Self { v_a, v_s, values }
    }

    /// The largest grid value and its (v̂_A, v̂_S) (first maximiser).
    pub fn argmax(&self) -> (f64, [f64; 2]) {
        let mut best = (f64::NEG_INFINITY, [f64::NAN; 2]);
        for (i, &va) in self.v_a.iter().enumerate() {
            for (j, &vs) in self.v_s.iter().enumerate() {
                let v = self.values[i * self.v_s.len() + j];
                if v > best.0 {
                    best = (v, [va, vs]);
                }
            }
        }
        best
    }

    /// CSV with header `v_A,v_S,delta2`, one row per grid point.
    pub fn write_csv(&self, out: &mut impl Write) -> std::io::Result<()> {
        writeln!(out, "v_A,v_S,delta2")?;
        for (i, &va) in self.v_a.iter().enumerate() {
            for (j, &vs) in self.v_s.iter().enumerate() {
                writeln!(out, "{va},{vs},{:e}", self.values[i * self.v_s.len() + j])?;
            }
        }
        Ok(())
    }
}

/// Theorem 1 for the case study: the inclusion certificate and the antecedent from
/// Proposition 1 give `(A_r × S)(N) ⪯ A × E`. `None` when the inclusion is not proved.
pub fn proxy_contract(
    case: &Intersection,
    setup: &InclusionSetup,
) -> anyhow::Result<Option<ProxyContract>> {
    let Some(certificate) = setup.check()?.into_certificate() else { return Ok(None) };
    let antecedent = UniformSsr::from_agent_reduction(
        &agent_reduction(case)?,
        &setup.simulator,
        &setup.ambiguity,
    )?;
    Ok(Some(ProxyContract::new(certificate, antecedent)?))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::conventions::NoiseReading;
    use gmdp_core::normal::{normal_interval, std_normal_pdf};
    use gmdp_core::rng::{seeded, uniform};
    use relations::Condition;
    use relations::coupling::GaussianShiftCoupling;

    /// Issue 3: the case-study simulator includes the environment on its region of validity,
    /// with the witness η* = (β, Ψ) inside H.
    #[test]
    fn simulator_includes_environment_on_region_of_validity() {
        for reading in NoiseReading::ALL {
            let case = Intersection::builtin(reading);
            let setup = InclusionSetup::new(&case).unwrap();
            let verdict = setup.check().unwrap();
            let cert = verdict.certificate().unwrap_or_else(|| panic!("{reading}: {verdict:?}"));
            let h = setup.ambiguity.hidden();
            for (k, iv) in cert.witness_enclosure().iter().enumerate() {
                assert!(iv.lo() >= h.interval(k).0 && iv.hi() <= h.interval(k).1);
            }
            assert_eq!(cert.witness()[0].render(&env_var_name), "β");
            assert_eq!(cert.witness()[1].render(&env_var_name), "Ψ");
        }
    }

    /// Issue 3: shrinking the adversary's (β, Ψ) range makes the inclusion fail, with a
    /// counterexample at which no η of the smaller box reproduces the dynamics (refuted).
    #[test]
    fn smaller_adversary_box_fails_with_refuted_counterexample() {
        let case = Intersection::builtin(NoiseReading::Variance);
        let small = AxisBox::new(vec![-0.04, -0.04], vec![0.04, 0.04]).unwrap();
        let setup = InclusionSetup::new(&case).unwrap().with_hidden(small).unwrap();
        let verdict = setup.check().unwrap();
        let cx = verdict.counterexample().unwrap_or_else(|| panic!("{verdict:?}"));
        assert_eq!(cx.condition, Condition::WitnessRange);
        let x = cx.state.as_ref().unwrap();
        assert!((x[0] + x[2]).abs() > 0.08, "β + Ψ = {} is reachable by H", x[0] + x[2]);
        assert!(cx.refutation.is_some(), "{cx:?}");
        // Independent confirmation: at the counterexample no η on a fine grid of H matches
        // the environment's s_x mean.
        let target = x[4] + case.tau() * x[3] * (x[0] + x[2]).cos();
        let family = adversary_family(case.tau());
        let mut closest = f64::INFINITY;
        for i in 0..=200 {
            for j in 0..=200 {
                let eta = [-0.04 + 0.08 * i as f64 / 200.0, -0.04 + 0.08 * j as f64 / 200.0];
                let mut d = [0.0; 2];
                gmdp_core::AdversaryFamily::disturbance(
                    &family,
                    &[x[3], x[4]],
                    &[0.0, 0.0],
                    &eta,
                    &mut d,
                );
                closest = closest.min((x[4] + d[1] - target).abs());
            }
        }
        assert!(closest > 1e-4, "a grid η reproduces the mean ({closest})");
    }

    /// Issue 3: moving the simulator's Θ makes the inclusion fail at a parameter it does not
    /// cover, refuted over every θ^S ∈ Θ^S and η ∈ H.
    #[test]
    fn moved_theta_fails_with_refuted_counterexample() {
        let case = Intersection::builtin(NoiseReading::Variance);
        let moved = AxisBox::new(vec![0.80], vec![0.82]).unwrap();
        let setup = InclusionSetup::new(&case).unwrap().with_simulator_params(moved).unwrap();
        let verdict = setup.check().unwrap();
        let cx = verdict.counterexample().unwrap_or_else(|| panic!("{verdict:?}"));
        assert_eq!(cx.condition, Condition::Parameters);
        assert_eq!(cx.theta.as_deref(), Some(&[0.79][..]));
        assert!(cx.refutation.is_some(), "{cx:?}");
    }

    /// The expression-compiled environment and adversary agree with the paper's equations as
    /// the scenario's closure-based adversary computes them (bitwise for the adversary).
    #[test]
    fn expression_maps_agree_with_the_closures() {
        let case = Intersection::builtin(NoiseReading::Variance);
        let exprs = adversary_family(case.tau());
        let closure = case.adversary_family();
        let mut rng = seeded(3, 0);
        for _ in 0..100 {
            let x = [uniform(&mut rng, 0.75, 3.75), uniform(&mut rng, 0.0, 5.5)];
            let eta = [uniform(&mut rng, -0.05, 0.05), uniform(&mut rng, -0.05, 0.05)];
            let (mut a, mut b) = ([0.0; 2], [0.0; 2]);
            gmdp_core::AdversaryFamily::disturbance(&exprs, &x, &[1.0, 2.0], &eta, &mut a);
            gmdp_core::AdversaryFamily::disturbance(&*closure, &x, &[1.0, 2.0], &eta, &mut b);
            assert_eq!(a, b);
        }
    }

    /// The compiled environment equals, bitwise, the single-track equations of appendix C.2
    /// evaluated directly (so Monte-Carlo counts are those of a hand-written map).
    #[test]
    fn compiled_environment_is_bitwise_the_direct_formula() {
        let case = Intersection::builtin(NoiseReading::Variance);
        let env = case.environment().unwrap();
        let e = &case.params().environment;
        let tau = case.tau();
        let k_beta = e.cornering * e.gravity * e.friction;
        let k_psi = e.cornering * e.gravity * e.wheelbase * e.friction * e.mass / e.yaw_inertia;
        let mut rng = seeded(4, 0);
        for _ in 0..1000 {
            let x: Vec<f64> =
                e.state_space.iter().map(|iv| uniform(&mut rng, iv[0], iv[1])).collect();
            let o = [uniform(&mut rng, -0.05, 0.05), 1.0, 2.0];
            let theta = uniform(&mut rng, 0.79, 0.81);
            let (beta, dpsi, psi, v, sx, sy) = (x[0], x[1], x[2], x[3], x[4], x[5]);
            let beta_dot = -k_beta * beta / v - dpsi;
            let psi_ddot = -k_psi * dpsi / v;
            let direct = [
                beta + tau * beta_dot,
                dpsi + tau * psi_ddot,
                psi + tau * dpsi,
                theta * v + e.a4 * o[0],
                sx + tau * v * (beta + psi).cos() + e.a5 * o[0],
                sy + tau * v * (beta + psi).sin(),
            ];
            let mut out = [0.0; 6];
            env.mean(&x, &[], &o, &[], &[theta], &mut out);
            assert_eq!(out, direct);
        }
    }

    /// δ₁ against an independent route: Simpson integration of the Gaussian density over
    /// X_ξ, minimised over a fine grid of ξ ∈ X_ξ (not only the endpoints), and a seeded Monte
    /// Carlo of the coupled step of A and A_r (shared kept noise, so F x⁺ = x_r⁺ always; the
    /// pair leaves R_r exactly when ξ⁺ leaves X_ξ).
    #[test]
    fn delta1_matches_integration_and_monte_carlo() {
        for reading in NoiseReading::ALL {
            let case = Intersection::builtin(reading);
            let a = &case.params().agent;
            let s = reading.std_dev(a.noise_c[0]);
            let (lo, hi) = (a.state_space[0][0], a.state_space[0][1]);
            let rows = delta1_per_input(&case).unwrap();
            for row in &rows {
                // Simpson on [lo, hi] for each ξ on a 201-point grid; δ = 1 − min mass.
                let mut min_mass = f64::INFINITY;
                for i in 0..=200 {
                    let xi = lo + (hi - lo) * i as f64 / 200.0;
                    let mean = a.a1 * xi + a.b * row.u;
                    let n = 2000;
                    let h = (hi - lo) / n as f64;
                    let mut acc = 0.0;
                    for k in 0..=n {
                        let t = lo + h * k as f64;
                        let w = if k == 0 || k == n {
                            1.0
                        } else if k % 2 == 1 {
                            4.0
                        } else {
                            2.0
                        };
                        acc += w * std_normal_pdf((t - mean) / s) / s;
                    }
                    min_mass = min_mass.min(acc * h / 3.0);
                }
                let integrated = 1.0 - min_mass;
                assert!(
                    row.delta1 >= integrated - 1e-9,
                    "{reading} u={}: {} < {integrated}",
                    row.u,
                    row.delta1
                );
                assert!(
                    row.delta1 - integrated < 1e-6,
                    "{reading} u={}: {} vs {integrated}",
                    row.u,
                    row.delta1
                );
            }
            // Monte Carlo of the coupling at the worst state for the largest |u|.
            let agent = case.agent().unwrap();
            let u = *case.input_points().last().unwrap();
            let xi_worst = if a.b * u >= 0.0 { hi } else { lo };
            let x = [xi_worst, 1.5, 1.0];
            let n = 40_000;
            let mut rng = seeded(9, 0);
            let mut left = 0usize;
            let mut next = [0.0; 3];
            for _ in 0..n {
                agent.sample_next(&x, &[u], &[], &[], &[0.8], &mut rng, &mut next);
                if !(lo <= next[0] && next[0] <= hi) {
                    left += 1;
                }
            }
            let freq = left as f64 / n as f64;
            let d1 = rows.last().unwrap().delta1;
            let margin = 5.0 * (d1.max(1e-4) * (1.0 - d1) / n as f64).sqrt() + 1e-12;
            assert!((freq - d1).abs() <= margin, "{reading}: Monte Carlo {freq} vs δ₁ {d1}");
        }
    }

    /// δ₂ against an independent route: a seeded Monte Carlo of the maximal coupling between
    /// the nominal proxy's kernel and the family's kernel (both from the numerical Gmdps, not
    /// from Δ) at the corner (θ, η) estimates the TV distance, which must match Theorem 2's
    /// value there; and sampled (θ, η) never exceed δ₂(x̂).
    #[test]
    fn delta2_matches_monte_carlo_of_the_coupling() {
        let case = Intersection::builtin(NoiseReading::Variance);
        let field = delta2_field(&case, DeltaNorm::Mahalanobis, None).unwrap();
        let nominal = case.proxy_nominal().unwrap();
        let agent = case.reduced_agent().unwrap();
        let sim = case.simulator().unwrap();
        let family = case.adversary_family();
        let x = [3.0, 1.0, 3.75, 2.0];
        let mean_family = |theta: [f64; 2], eta: [f64; 2]| -> Vec<f64> {
            let mut a = [0.0; 2];
            agent.mean(&x[..2], &[1.0], &[], &[], &[theta[0]], &mut a);
            let mut d = [0.0; 2];
            gmdp_core::AdversaryFamily::disturbance(&*family, &x[2..], &x[..2], &eta, &mut d);
            let mut s = [0.0; 2];
            sim.mean(&x[2..], &[], &x[..2], &d, &[theta[1]], &mut s);
            vec![a[0], a[1], s[0], s[1]]
        };
        let mut mean_nominal = [0.0; 4];
        nominal.mean(&x, &[1.0], &[], &[], &[], &mut mean_nominal);
        let cov = gmdp_core::Covariance::from_variances(&case.proxy_noise_c()).unwrap();
        let coupling = GaussianShiftCoupling::new(cov);
        let delta2 = field.at(&x, &[1.0]);
        // The corner of Θ × H that maximises ‖Δ‖ (monotonicity: largest |θ − θ̂| and |β + Ψ|).
        let worst = mean_family([0.81, 0.81], [0.05, 0.05]);
        let tv_formula = coupling.tv(&worst, &mean_nominal);
        assert!(delta2 >= tv_formula && delta2 - tv_formula < 1e-12, "{delta2} vs {tv_formula}");
        let mut rng = seeded(5, 0);
        let n = 100_000;
        let mut apart = 0usize;
        for _ in 0..n {
            let (_, _, same) = coupling.sample_pair(&mut rng, &worst, &mean_nominal);
            apart += usize::from(!same);
        }
        let freq = apart as f64 / n as f64;
        assert!(
            (freq - delta2).abs() < 5.0 * (delta2 * (1.0 - delta2) / n as f64).sqrt(),
            "{freq} vs {delta2}"
        );
        for _ in 0..2000 {
            let theta = [uniform(&mut rng, 0.79, 0.81), uniform(&mut rng, 0.79, 0.81)];
            let eta = [uniform(&mut rng, -0.05, 0.05), uniform(&mut rng, -0.05, 0.05)];
            assert!(coupling.tv(&mean_family(theta, eta), &mean_nominal) <= delta2);
        }
        // The Gaussian mass identity behind δ₁ also holds for the proxy noise (sanity).
        assert!(normal_interval(0.0, 1.0, -1.0, 1.0) > 0.68);
    }

    /// δ₂'s cell bound (used to lift it to grid cells) dominates the pointwise values inside
    /// the cell and is close to the corner value (the enclosure is tight).
    #[test]
    fn delta2_cell_bound_is_sound_and_tight() {
        let case = Intersection::builtin(NoiseReading::StdDev);
        for norm in [DeltaNorm::Mahalanobis, DeltaNorm::Euclidean, DeltaNorm::AppendixSum] {
            let field = delta2_field(&case, norm, None).unwrap();
            let cell = AxisBox::new(vec![2.9, 1.0, 3.6, 2.0], vec![3.0, 1.1, 3.75, 2.1]).unwrap();
            let bound = field.sup_over_box(&cell, &[0.0]);
            let corner = field.at(&[3.0, 1.0, 3.75, 2.0], &[0.0]);
            assert!(bound >= corner && bound - corner < 1e-9, "{norm:?}: {bound} vs {corner}");
            for va in [2.9, 2.95, 3.0] {
                for vs in [3.6, 3.7, 3.75] {
                    assert!(field.at(&[va, 1.05, vs, 2.05], &[0.0]) <= bound);
                }
            }
            assert!((field.sup() - corner).abs() < 1e-12);
        }
    }

    /// Theorem 1 assembles: the consequent on A × E carries δ₁ as its δ and relates
    /// (F x^A, P x^E) to the proxy state.
    #[test]
    fn contract_of_the_case_study() {
        let case = Intersection::builtin(NoiseReading::Variance);
        let setup = InclusionSetup::new(&case).unwrap();
        let contract = proxy_contract(&case, &setup).unwrap().expect("the inclusion holds");
        let c = contract.consequent();
        assert_eq!(c.epsilon(), 0.0);
        let d1 = delta1_per_input(&case).unwrap();
        let max_d1 = d1.iter().map(|r| r.delta1).fold(0.0, f64::max);
        assert!((c.delta().sup() - max_d1).abs() < 1e-12, "{} vs {max_d1}", c.delta().sup());
        let x = case.initial_state([2.96, 1.387, 2.296, 0.014]);
        assert_eq!(contract.relation_b().contains(&[2.96, 1.387, 2.296, 0.014], &x), Some(true));
    }
}
