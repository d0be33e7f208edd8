//! The intersection case study (§2, §6 and appendix C of the paper).
//!
//! | model | state | paper |
//! | --- | --- | --- |
//! | agent A | (ξ, v, s) | eq. (agent_car), C.1 |
//! | environment E | (β, dΨ, Ψ, v, s_x, s_y) | eq. (env_car), C.2 |
//! | simulator S | (v, s) | eq. (simulator_car), adversary (disturbance_model) |
//! | reduced agent A_r | (v, s) | eq. (agent_car_reduced), C.3 |
//! | nominal proxy (A_r × S)(θ̂, n̂) | (v_A, s_A, v_S, s_S) | §5–6 |
//! | closed loop A × E | (ξ, v_A, s_A, β, dΨ, Ψ, v_E, s_x, s_y) | §2 |
//!
//! Maps: `F(x^A) = (v, s)`, `P(x^E) = (v, s_x)`. Regions `P_C`, `P_T` live over the output
//! `(v_A, s_A, v_E, s_E)`; `P_S = X^A × X^E`.

pub mod chain;
pub mod contract;
pub mod deltas;
pub mod file;
pub mod gridding;
pub mod params;

use std::sync::Arc;

use anyhow::{Context, bail};
use gmdp_core::dynamics::Dims;
use gmdp_core::{
    Adversary, AmbiguitySet, AxisBox, EnvDisturbance, ExitAction, ExprDynamics, FnAdversaryFamily,
    Gmdp, Interconnection, LinearDynamics, Noise, OutputMap, ReachAvoid, TruncatedGaussian,
    ValidityAxis, ValidityRegion, interconnect,
};
use nalgebra::DMatrix;

pub use params::IntersectionParams;

use crate::conventions::{DiscardRule, NoiseReading};

/// Index of each coordinate in the 9-D closed-loop state of `A × E`.
pub mod axis {
    /// ξ^A.
    pub const XI: usize = 0;
    /// v^A.
    pub const V_A: usize = 1;
    /// s^A.
    pub const S_A: usize = 2;
    /// β^E.
    pub const BETA: usize = 3;
    /// dΨ^E.
    pub const DPSI: usize = 4;
    /// Ψ^E.
    pub const PSI: usize = 5;
    /// v^E.
    pub const V_E: usize = 6;
    /// s_x^E.
    pub const S_X: usize = 7;
    /// s_y^E.
    pub const S_Y: usize = 8;
    /// Names, in order.
    pub const NAMES: [&str; 9] = ["xi", "v_A", "s_A", "beta", "dpsi", "psi", "v_E", "s_x", "s_y"];
}

/// The case study under one noise reading.
#[derive(Clone, Debug)]
pub struct Intersection {
    params: IntersectionParams,
    reading: NoiseReading,
}

fn iv_box(field: &'static str, ivs: &[[f64; 2]]) -> anyhow::Result<AxisBox> {
    let pairs: Vec<(f64, f64)> = ivs.iter().map(|p| (p[0], p[1])).collect();
    AxisBox::from_intervals(field, &pairs).with_context(|| format!("building {field}"))
}

impl Intersection {
    /// The case study with the given parameters and noise reading.
    pub fn new(params: IntersectionParams, reading: NoiseReading) -> Self {
        Self { params, reading }
    }

    /// The built-in parameters under `reading`.
    pub fn builtin(reading: NoiseReading) -> Self {
        Self::new(IntersectionParams::builtin(), reading)
    }

    /// The parameters.
    pub fn params(&self) -> &IntersectionParams {
        &self.params
    }

    /// The noise reading.
    pub fn reading(&self) -> NoiseReading {
        self.reading
    }

    /// τ.
    pub fn tau(&self) -> f64 {
        self.params.tau
    }

    /// X^A.
    pub fn agent_state_space(&self) -> AxisBox {
        iv_box("agent.state_space", &self.params.agent.state_space).expect("validated")
    }

    /// X^E.
    pub fn env_state_space(&self) -> AxisBox {
        iv_box("environment.state_space", &self.params.environment.state_space).expect("validated")
    }

    /// The agent A: `x⁺ = A(θ^A) x + B u + w`, `y = (v, s)`.
    pub fn agent(&self) -> anyhow::Result<Gmdp> {
        let a = &self.params.agent;
        let tau = self.params.tau;
        #[rustfmt::skip]
        let a0 = DMatrix::from_row_slice(3, 3, &[
            a.a1, 0.0, 0.0,
            a.a2, 0.0, 0.0,
            a.a3, tau, 1.0,
        ]);
        let mut theta_term = DMatrix::zeros(3, 3);
        theta_term[(1, 1)] = 1.0;
        let dynamics = LinearDynamics::new(a0)?
            .with_param_term(theta_term)?
            .with_input(DMatrix::from_row_slice(3, 1, &[a.b, tau, 0.0]))?;
        let noise = Noise::Gaussian(self.reading.covariance(&a.noise_c).context("agent.noise_c")?);
        Ok(Gmdp::builder("A", Arc::new(dynamics), noise)
            .state_space(self.agent_state_space())
            .input_space(AxisBox::new(vec![a.input_space[0]], vec![a.input_space[1]])?)
            .params(AxisBox::new(vec![a.theta[0]], vec![a.theta[1]])?)
            .output(OutputMap::select(3, &[1, 2]))
            .build()?)
    }

    /// The environment E (single-track model, truncated noise), `o^E = x^A`, `y = (v, s_x)`.
    ///
    /// The dynamics are the expressions of [`deltas::environment_exprs`], compiled into an
    /// `ExprDynamics`, so that the behavioural-inclusion proof of `deltas` covers the map
    /// that simulates.
    pub fn environment(&self) -> anyhow::Result<Gmdp> {
        let e = &self.params.environment;
        let dims = Dims { state: 6, input: 0, observation: 3, disturbance: 0, param: 1 };
        let dynamics =
            ExprDynamics::new("single-track", dims, deltas::environment_exprs(&self.params))?;
        let cov = self.reading.covariance(&e.noise_c).context("environment.noise_c")?;
        let support = iv_box("environment.noise_support", &e.noise_support)?;
        let noise =
            Noise::Truncated(TruncatedGaussian::new(cov, support).context("environment noise")?);
        Ok(Gmdp::builder("E", Arc::new(dynamics), noise)
            .state_space(self.env_state_space())
            .params(AxisBox::new(vec![e.theta[0]], vec![e.theta[1]])?)
            .output(OutputMap::select(6, &[3, 4]))
            .build()?)
    }

    /// The map `P: x^E ↦ (v, s_x)`.
    pub fn map_p(&self) -> DMatrix<f64> {
        OutputMap::select(6, &[3, 4]).matrix().clone()
    }

    /// The map `F: x^A ↦ (v, s)`.
    pub fn map_f(&self) -> DMatrix<f64> {
        OutputMap::select(3, &[1, 2]).matrix().clone()
    }

    /// The adversary family `n_{β,Ψ}(x^S, o^S) = [0, τ v^S cos(β + Ψ)]` of eq. (disturbance_model).
    pub fn adversary_family(&self) -> Arc<FnAdversaryFamily> {
        let tau = self.params.tau;
        Arc::new(FnAdversaryFamily::new(
            "lateral (β, Ψ)",
            2,
            2,
            2,
            2,
            Arc::new(move |x: &[f64], _o: &[f64], h: &[f64], out: &mut [f64]| {
                out[0] = 0.0;
                out[1] = tau * x[0] * (h[0] + h[1]).cos();
            }),
        ))
    }

    /// The ambiguity set `N` with `(β, Ψ) ∈ X_β^E × X_Ψ^E`.
    pub fn ambiguity_set(&self) -> anyhow::Result<AmbiguitySet> {
        let x = &self.params.environment.state_space;
        Ok(AmbiguitySet::new(self.adversary_family(), iv_box("adversary (β, Ψ)", &[x[0], x[2]])?)?)
    }

    /// The nominal adversary `n̂(x^S) = [0, τ v^S]` (β = Ψ = 0).
    pub fn nominal_adversary(&self) -> anyhow::Result<Adversary> {
        Ok(Adversary::standalone(self.adversary_family(), vec![0.0, 0.0])?)
    }

    /// The simulator S: `x⁺ = diag(θ^E, 1) x + E o + d + w`, `o^S = F(x^A)`, `w` the
    /// (v, s_x) marginal of E's truncated noise.
    ///
    /// The paper writes the observation gain as `[[a₄, 0, 0], [a₅, 0, 0]]` acting on `x^A`,
    /// but `o^S = F(x^A) = (v^A, s^A)` does not contain ξ^A; a reduced-order proxy therefore
    /// needs `a₄ = a₅ = 0` (which the paper chooses), and this constructor insists on it.
    pub fn simulator(&self) -> anyhow::Result<Gmdp> {
        let e = &self.params.environment;
        if e.a4 != 0.0 || e.a5 != 0.0 {
            bail!(
                "the simulator observes F(x^A) = (v^A, s^A), which does not contain ξ^A: it needs \
                 environment.a4 = environment.a5 = 0 (got {}, {})",
                e.a4,
                e.a5
            );
        }
        let mut theta_term = DMatrix::zeros(2, 2);
        theta_term[(0, 0)] = 1.0;
        let dynamics = LinearDynamics::new(DMatrix::from_row_slice(2, 2, &[0.0, 0.0, 0.0, 1.0]))?
            .with_param_term(theta_term)?
            .with_observation(DMatrix::zeros(2, 2))?
            .with_disturbance(DMatrix::identity(2, 2))?;
        let env_noise = self.environment()?.noise().clone();
        let noise = env_noise.marginal(&[3, 4]).context("marginal of the environment noise")?;
        let x = &e.state_space;
        Ok(Gmdp::builder("S", Arc::new(dynamics), noise)
            .state_space(iv_box("simulator state space", &[x[3], x[4]])?)
            .params(AxisBox::new(vec![e.theta[0]], vec![e.theta[1]])?)
            .build()?)
    }

    /// The reduced agent A_r: `x⁺ = [[θ^A, 0], [τ, 1]] x + [τ, 0]ᵀ u + w`.
    pub fn reduced_agent(&self) -> anyhow::Result<Gmdp> {
        let a = &self.params.agent;
        let tau = self.params.tau;
        let mut theta_term = DMatrix::zeros(2, 2);
        theta_term[(0, 0)] = 1.0;
        let dynamics = LinearDynamics::new(DMatrix::from_row_slice(2, 2, &[0.0, 0.0, tau, 1.0]))?
            .with_param_term(theta_term)?
            .with_input(DMatrix::from_row_slice(2, 1, &[tau, 0.0]))?;
        let noise = Noise::Gaussian(
            self.reading.covariance(&a.noise_c[1..]).context("agent.noise_c (v, s)")?,
        );
        Ok(Gmdp::builder("A_r", Arc::new(dynamics), noise)
            .state_space(iv_box("reduced agent state space", &a.state_space[1..])?)
            .input_space(AxisBox::new(vec![a.input_space[0]], vec![a.input_space[1]])?)
            .params(AxisBox::new(vec![a.theta[0]], vec![a.theta[1]])?)
            .build()?)
    }

    /// The closed loop `A × E` (9-D, `o^E = x^A`).
    pub fn closed_loop(&self) -> anyhow::Result<Gmdp> {
        Ok(interconnect(
            &self.agent()?,
            &self.environment()?,
            &Interconnection::standard(),
            EnvDisturbance::External,
        )?)
    }

    /// The state space of the 4-D proxy over (v_A, s_A, v_S, s_S).
    pub fn proxy_state_space(&self) -> AxisBox {
        let a = &self.params.agent.state_space;
        let e = &self.params.environment.state_space;
        iv_box("proxy state space", &[a[1], a[2], e[3], e[4]]).expect("validated")
    }

    /// The nominal proxy `(A_r × S)(θ̂, n̂)`: linear, 4-D, with the nominal adversary absorbed
    /// (`s_S⁺ = s_S + τ v_S`) and noise `diag(c_vA, c_sA, c_vE, c_sx)` under the reading.
    pub fn proxy_nominal(&self) -> anyhow::Result<Gmdp> {
        let tau = self.params.tau;
        let ta = self.params.agent.theta_nominal;
        let te = self.params.environment.theta_nominal;
        #[rustfmt::skip]
        let a = DMatrix::from_row_slice(4, 4, &[
            ta, 0.0, 0.0, 0.0,
            tau, 1.0, 0.0, 0.0,
            0.0, 0.0, te, 0.0,
            0.0, 0.0, tau, 1.0,
        ]);
        let dynamics = LinearDynamics::new(a)?.with_input(DMatrix::from_row_slice(
            4,
            1,
            &[tau, 0.0, 0.0, 0.0],
        ))?;
        let noise = Noise::Gaussian(self.reading.covariance(&self.proxy_noise_c())?);
        let u = self.params.agent.input_space;
        Ok(Gmdp::builder("(A_r×S)(θ̂,n̂)", Arc::new(dynamics), noise)
            .state_space(self.proxy_state_space())
            .input_space(AxisBox::new(vec![u[0]], vec![u[1]])?)
            .build()?)
    }

    /// The `c` entries of the proxy noise, (v_A, s_A, v_S, s_S).
    pub fn proxy_noise_c(&self) -> [f64; 4] {
        let a = &self.params.agent.noise_c;
        let e = &self.params.environment.noise_c;
        [a[1], a[2], e[3], e[4]]
    }

    /// The gridded inputs: `n_inputs` points over U^A, endpoints included.
    pub fn input_points(&self) -> Vec<f64> {
        let [lo, hi] = self.params.agent.input_space;
        let n = self.params.proxy.n_inputs;
        if n == 1 {
            return vec![0.5 * (lo + hi)];
        }
        (0..n).map(|i| lo + (hi - lo) * i as f64 / (n - 1) as f64).collect()
    }

    /// P_C over (v_A, s_A, v_E, s_E).
    pub fn collision_region(&self) -> AxisBox {
        iv_box("regions.collision", &self.params.regions.collision).expect("validated")
    }

    /// P_T over (v_A, s_A, v_E, s_E).
    pub fn target_region(&self) -> AxisBox {
        iv_box("regions.target", &self.params.regions.target).expect("validated")
    }

    /// The reach-avoid monitor of ψ over the closed-loop output `(v_A, s_A, v_E, s_E)`;
    /// the output part of `P_S` is the proxy domain.
    pub fn monitor(&self) -> ReachAvoid {
        ReachAvoid {
            target: self.target_region(),
            avoid: vec![self.collision_region()],
            safe: Some(self.proxy_state_space()),
        }
    }

    /// The region of validity of the Monte Carlo on `A × E`: E's lateral coordinates always
    /// discard; its longitudinal ones discard (paper) or fail (`LateralOnly`); A's
    /// coordinates fail (they leave `P_S`).
    pub fn validity_region(&self, rule: DiscardRule) -> ValidityRegion {
        let xa = &self.params.agent.state_space;
        let xe = &self.params.environment.state_space;
        let mut axes = Vec::new();
        let mut push = |state_axis: usize, iv: [f64; 2], class: &str, action: ExitAction| {
            axes.push(ValidityAxis {
                state_axis,
                interval: (iv[0], iv[1]),
                name: axis::NAMES[state_axis].to_string(),
                class: class.to_string(),
                action,
            })
        };
        let longitudinal = match rule {
            DiscardRule::AllExits => ExitAction::Discard,
            DiscardRule::LateralOnly => ExitAction::Fail,
        };
        push(axis::BETA, xe[0], "lateral", ExitAction::Discard);
        push(axis::DPSI, xe[1], "lateral", ExitAction::Discard);
        push(axis::PSI, xe[2], "lateral", ExitAction::Discard);
        push(axis::S_Y, xe[5], "lateral", ExitAction::Discard);
        push(axis::V_E, xe[3], "longitudinal", longitudinal);
        push(axis::S_X, xe[4], "longitudinal", longitudinal);
        push(axis::XI, xa[0], "agent", ExitAction::Fail);
        push(axis::V_A, xa[1], "agent", ExitAction::Fail);
        push(axis::S_A, xa[2], "agent", ExitAction::Fail);
        ValidityRegion { axes }
    }

    /// The 9-D initial state for a proxy point (v_A, s_A, v_E, s_E); lateral states are 0.
    pub fn initial_state(&self, proxy: [f64; 4]) -> Vec<f64> {
        let mut x = vec![0.0; 9];
        x[axis::V_A] = proxy[0];
        x[axis::S_A] = proxy[1];
        x[axis::V_E] = proxy[2];
        x[axis::S_X] = proxy[3];
        x
    }

    /// The proxy point `(F x^A, P x^E)` of a 9-D state.
    pub fn proxy_of(x: &[f64]) -> [f64; 4] {
        [x[axis::V_A], x[axis::S_A], x[axis::V_E], x[axis::S_X]]
    }

    /// The nominal parameters `(θ̂^A, θ̂^E)`.
    pub fn theta_nominal(&self) -> Vec<f64> {
        vec![self.params.agent.theta_nominal, self.params.environment.theta_nominal]
    }

    /// The parameter box `Θ^A × Θ^E`.
    pub fn theta_box(&self) -> AxisBox {
        AxisBox::from_intervals(
            "Θ",
            &[
                (self.params.agent.theta[0], self.params.agent.theta[1]),
                (self.params.environment.theta[0], self.params.environment.theta[1]),
            ],
        )
        .expect("validated")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn approx(a: f64, b: f64) {
        assert!((a - b).abs() < 1e-9, "{a} vs {b}");
    }

    /// E's one-step mean on a hand-computed point (appendix C.2 equations).
    #[test]
    fn environment_mean_matches_paper_equations() {
        let case = Intersection::builtin(NoiseReading::Variance);
        let env = case.environment().unwrap();
        let x = [0.01, 0.02, -0.01, 2.0, 1.0, 0.1];
        let mut out = [0.0; 6];
        env.mean(&x, &[], &[0.0, 0.0, 0.0], &[], &[0.8], &mut out);
        // β⁺ = 0.01 + 0.5 (−1·9.81·0.9·0.01/2 − 0.02) = −0.02207250
        approx(out[0], -0.0220725);
        // dΨ⁺ = 0.02 + 0.5 (−1·9.81·2.579·0.9·1093·0.02 / (1792·2)) = −0.0494408...
        approx(out[1], 0.02 - 0.5 * 497.752_003_3 / 3584.0);
        approx(out[1], -0.049_440_848_5);
        approx(out[2], 0.0); // Ψ⁺ = −0.01 + 0.5·0.02
        approx(out[3], 1.6); // v⁺ = 0.8·2
        approx(out[4], 2.0); // s_x⁺ = 1 + 0.5·2·cos(0)
        approx(out[5], 0.1); // s_y⁺ = 0.1 + 0.5·2·sin(0)
        // A second point with a non-zero heading.
        let x = [0.03, 0.0, 0.02, 3.0, 0.5, 0.0];
        env.mean(&x, &[], &[0.0, 0.0, 0.0], &[], &[0.79], &mut out);
        approx(out[0], 0.03 + 0.5 * (-8.829 * 0.03 / 3.0)); // = −0.014145
        approx(out[0], -0.014145);
        approx(out[3], 2.37);
        approx(out[4], 0.5 + 1.5 * (0.05f64).cos()); // 1.998125...
        approx(out[4], 1.998_125_39);
        approx(out[5], 1.5 * (0.05f64).sin()); // 0.07496876
        approx(out[5], 0.074_968_753_9);
    }

    #[test]
    fn agent_mean_and_proxy_shapes() {
        let case = Intersection::builtin(NoiseReading::StdDev);
        let agent = case.agent().unwrap();
        let mut out = [0.0; 3];
        agent.mean(&[0.01, 2.0, 1.0], &[2.0], &[], &[], &[0.8], &mut out);
        approx(out[0], 0.004);
        approx(out[1], 2.6);
        approx(out[2], 2.0);
        assert_eq!(case.closed_loop().unwrap().state_dim(), 9);
        assert_eq!(case.proxy_nominal().unwrap().state_dim(), 4);
        assert_eq!(case.input_points(), vec![-5.0, -2.5, 0.0, 2.5, 5.0]);
        let s = case.simulator().unwrap();
        assert_eq!(s.noise().diagonal_std_devs().unwrap(), vec![0.2, 0.1]);
        let v = Intersection::builtin(NoiseReading::Variance).simulator().unwrap();
        approx(v.noise().diagonal_std_devs().unwrap()[0], 0.2f64.sqrt());
    }

    #[test]
    fn closed_loop_mean_combines_both() {
        let case = Intersection::builtin(NoiseReading::Variance);
        let ae = case.closed_loop().unwrap();
        let x = case.initial_state([2.96, 1.387, 2.296, 0.014]);
        let mut out = vec![0.0; 9];
        ae.mean(&x, &[0.0], &[], &[], &[0.8, 0.8], &mut out);
        approx(out[axis::V_A], 0.8 * 2.96);
        approx(out[axis::S_A], 1.387 + 0.5 * 2.96);
        approx(out[axis::V_E], 0.8 * 2.296);
        approx(out[axis::S_X], 0.014 + 0.5 * 2.296);
        assert_eq!(Intersection::proxy_of(&x), [2.96, 1.387, 2.296, 0.014]);
    }

    #[test]
    fn bad_parameter_files_are_rejected_with_the_field() {
        let text = params::BUILTIN_TOML.replace("tau = 0.5", "tau = -0.5");
        let err = IntersectionParams::from_toml_str(&text, "x.toml").unwrap_err();
        assert!(format!("{err:#}").contains("tau"), "{err:#}");
        let text = params::BUILTIN_TOML
            .replace("noise_c = [1e-3, 0.2, 0.1]", "noise_c = [1e-3, -0.2, 0.1]");
        let err = IntersectionParams::from_toml_str(&text, "x.toml").unwrap_err();
        assert!(format!("{err:#}").contains("agent.noise_c[1]"), "{err:#}");
        let text = params::BUILTIN_TOML.replace("a1 = 0.2", "a1 = 0.2\nbogus = 1");
        assert!(IntersectionParams::from_toml_str(&text, "x.toml").is_err());
    }
}
