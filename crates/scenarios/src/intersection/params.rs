//! The parameter file of the intersection case study (`data/intersection.toml`).

use anyhow::{Context, bail};
use serde::Deserialize;

/// The built-in parameter file.
pub const BUILTIN_TOML: &str = include_str!("../../data/intersection.toml");

/// All parameters of the case study, as written in the data file.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IntersectionParams {
    /// Scenario name.
    pub name: String,
    /// Time step τ.
    pub tau: f64,
    /// The agent A.
    pub agent: AgentParams,
    /// The environment E.
    pub environment: EnvParams,
    /// The nominal proxy.
    pub proxy: ProxyParams,
    /// Output regions.
    pub regions: Regions,
    /// The specification.
    pub spec: SpecParams,
    /// The initial states of §6.
    pub initial_states: Vec<InitialState>,
    /// The paper's stated numbers (reports only).
    pub paper: PaperNumbers,
}

/// Agent parameters (appendix C.1).
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AgentParams {
    /// a₁ (ξ⁺ = a₁ ξ + b u).
    pub a1: f64,
    /// a₂ (coupling of ξ into v).
    pub a2: f64,
    /// a₃ (coupling of ξ into s).
    pub a3: f64,
    /// b.
    pub b: f64,
    /// Θ^A.
    pub theta: [f64; 2],
    /// θ̂^A.
    pub theta_nominal: f64,
    /// X^A over (ξ, v, s).
    pub state_space: [[f64; 2]; 3],
    /// U^A.
    pub input_space: [f64; 2],
    /// N(·|0, c) entries for (ξ, v, s).
    pub noise_c: [f64; 3],
}

/// Environment parameters (appendix C.2).
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EnvParams {
    /// a₄ (coupling of ξ^A into v^E).
    pub a4: f64,
    /// a₅ (coupling of ξ^A into s_x^E).
    pub a5: f64,
    /// Θ^E.
    pub theta: [f64; 2],
    /// θ̂^E.
    pub theta_nominal: f64,
    /// X^E over (β, dΨ, Ψ, v, s_x, s_y).
    pub state_space: [[f64; 2]; 6],
    /// N(·|0, c) entries.
    pub noise_c: [f64; 6],
    /// W^E.
    pub noise_support: [[f64; 2]; 6],
    /// C.
    pub cornering: f64,
    /// g.
    pub gravity: f64,
    /// μ.
    pub friction: f64,
    /// l.
    pub wheelbase: f64,
    /// m.
    pub mass: f64,
    /// I_z.
    pub yaw_inertia: f64,
}

/// The nominal proxy.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProxyParams {
    /// Number of gridded inputs (endpoints included).
    pub n_inputs: usize,
}

/// Output regions over (v_A, s_A, v_E, s_E).
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Regions {
    /// P_C.
    pub collision: [[f64; 2]; 4],
    /// P_T.
    pub target: [[f64; 2]; 4],
}

/// The specification.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SpecParams {
    /// scLTL text over the propositions `safe`, `collision`, `target`.
    pub formula: String,
}

/// One initial state.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InitialState {
    /// Name.
    pub name: String,
    /// (v_A, s_A, v_E, s_E).
    pub proxy: [f64; 4],
}

/// The paper's stated numbers.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PaperNumbers {
    /// Grid size of the proxy abstraction.
    pub grid_cells: f64,
    /// Gridded inputs.
    pub n_inputs: usize,
    /// δ₁.
    pub delta1: f64,
    /// max δ₂.
    pub delta2_max: f64,
    /// ε₃.
    pub eps3: f64,
    /// δ₃.
    pub delta3: f64,
    /// max δ.
    pub delta_max: f64,
    /// Robust satisfaction probabilities at the two initial states.
    pub p_robust: [f64; 2],
    /// Empirical satisfaction probabilities.
    pub p_real: [f64; 2],
}

impl IntersectionParams {
    /// The built-in parameters.
    pub fn builtin() -> Self {
        Self::from_toml_str(BUILTIN_TOML, "data/intersection.toml")
            .expect("the built-in intersection parameters are valid")
    }

    /// Parses and validates a parameter file; `origin` names it in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> anyhow::Result<Self> {
        let p: IntersectionParams =
            toml::from_str(text).with_context(|| format!("{origin}: malformed parameter file"))?;
        p.validate().with_context(|| format!("{origin}: invalid parameters"))?;
        Ok(p)
    }

    pub(crate) fn validate(&self) -> anyhow::Result<()> {
        fn interval(field: &str, iv: [f64; 2]) -> anyhow::Result<()> {
            if !iv[0].is_finite() || !iv[1].is_finite() {
                bail!("{field} = [{}, {}] has a non-finite bound", iv[0], iv[1]);
            }
            if iv[0] > iv[1] {
                bail!("{field} = [{}, {}] is inverted", iv[0], iv[1]);
            }
            Ok(())
        }
        fn positive(field: &str, v: f64) -> anyhow::Result<()> {
            if !(v > 0.0) || !v.is_finite() {
                bail!("{field} = {v} must be finite and > 0");
            }
            Ok(())
        }
        positive("tau", self.tau)?;
        interval("agent.theta", self.agent.theta)?;
        interval("environment.theta", self.environment.theta)?;
        if !(self.agent.theta[0] <= self.agent.theta_nominal
            && self.agent.theta_nominal <= self.agent.theta[1])
        {
            bail!("agent.theta_nominal = {} is outside agent.theta", self.agent.theta_nominal);
        }
        if !(self.environment.theta[0] <= self.environment.theta_nominal
            && self.environment.theta_nominal <= self.environment.theta[1])
        {
            bail!(
                "environment.theta_nominal = {} is outside environment.theta",
                self.environment.theta_nominal
            );
        }
        for (i, iv) in self.agent.state_space.iter().enumerate() {
            interval(&format!("agent.state_space[{i}]"), *iv)?;
        }
        interval("agent.input_space", self.agent.input_space)?;
        for (i, c) in self.agent.noise_c.iter().enumerate() {
            positive(&format!("agent.noise_c[{i}]"), *c)?;
        }
        for (i, iv) in self.environment.state_space.iter().enumerate() {
            interval(&format!("environment.state_space[{i}]"), *iv)?;
        }
        for (i, c) in self.environment.noise_c.iter().enumerate() {
            positive(&format!("environment.noise_c[{i}]"), *c)?;
        }
        for (i, iv) in self.environment.noise_support.iter().enumerate() {
            interval(&format!("environment.noise_support[{i}]"), *iv)?;
        }
        for (name, v) in [
            ("environment.cornering", self.environment.cornering),
            ("environment.gravity", self.environment.gravity),
            ("environment.friction", self.environment.friction),
            ("environment.wheelbase", self.environment.wheelbase),
            ("environment.mass", self.environment.mass),
            ("environment.yaw_inertia", self.environment.yaw_inertia),
        ] {
            positive(name, v)?;
        }
        if self.environment.state_space[3][0] <= 0.0 {
            bail!(
                "environment.state_space[3] (velocity) must stay > 0, got lower bound {}",
                self.environment.state_space[3][0]
            );
        }
        if self.proxy.n_inputs < 1 {
            bail!("proxy.n_inputs = {} must be ≥ 1", self.proxy.n_inputs);
        }
        for (i, iv) in self.regions.collision.iter().enumerate() {
            interval(&format!("regions.collision[{i}]"), *iv)?;
        }
        for (i, iv) in self.regions.target.iter().enumerate() {
            interval(&format!("regions.target[{i}]"), *iv)?;
        }
        if self.initial_states.is_empty() {
            bail!("initial_states is empty");
        }
        for s in &self.initial_states {
            if s.proxy.iter().any(|v| !v.is_finite()) {
                bail!("initial state '{}' has a non-finite coordinate", s.name);
            }
        }
        Ok(())
    }
}
