//! The parameter file of the intersection case study (`data/intersection.toml`).

use anyhow::Context;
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

    pub(crate) fn validate(&self) -> Result<(), ParamError> {
        let bad = |field: String, message: String| Err(ParamError { field, message });
        // Every number: finite and of a magnitude that keeps the model meaningful in f64.
        let num = |field: &str, v: f64| -> Result<(), ParamError> {
            if !v.is_finite() {
                return bad(field.into(), format!("{v} is not a finite number"));
            }
            if v.abs() > MAX_MAGNITUDE {
                return bad(
                    field.into(),
                    format!(
                        "{v:e} is beyond ±{MAX_MAGNITUDE:e}: rescale the model (numbers this large make it meaningless in f64)"
                    ),
                );
            }
            Ok(())
        };
        let interval = |field: &str, iv: [f64; 2]| -> Result<(), ParamError> {
            num(field, iv[0])?;
            num(field, iv[1])?;
            if iv[0] > iv[1] {
                return bad(field.into(), format!("[{}, {}] is inverted", iv[0], iv[1]));
            }
            Ok(())
        };
        // Strictly positive physical quantities: within [1e-9, 1e9].
        let positive = |field: &str, v: f64| -> Result<(), ParamError> {
            num(field, v)?;
            if !(v > 0.0) {
                return bad(field.into(), format!("{v} must be > 0"));
            }
            if v < MIN_POSITIVE {
                return bad(
                    field.into(),
                    format!(
                        "{v:e} is below {MIN_POSITIVE:e}: rescale the model (a quantity this small makes it meaningless in f64)"
                    ),
                );
            }
            Ok(())
        };
        positive("tau", self.tau)?;
        for (f, v) in [
            ("agent.a1", self.agent.a1),
            ("agent.a2", self.agent.a2),
            ("agent.a3", self.agent.a3),
            ("agent.b", self.agent.b),
            ("environment.a4", self.environment.a4),
            ("environment.a5", self.environment.a5),
        ] {
            num(f, v)?;
        }
        interval("agent.theta", self.agent.theta)?;
        interval("environment.theta", self.environment.theta)?;
        num("agent.theta_nominal", self.agent.theta_nominal)?;
        num("environment.theta_nominal", self.environment.theta_nominal)?;
        if !(self.agent.theta[0] <= self.agent.theta_nominal
            && self.agent.theta_nominal <= self.agent.theta[1])
        {
            return bad(
                "agent.theta_nominal".into(),
                format!("{} is outside agent.theta", self.agent.theta_nominal),
            );
        }
        if !(self.environment.theta[0] <= self.environment.theta_nominal
            && self.environment.theta_nominal <= self.environment.theta[1])
        {
            return bad(
                "environment.theta_nominal".into(),
                format!("{} is outside environment.theta", self.environment.theta_nominal),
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
        // The constants of the environment's expressions (deltas::environment_exprs).
        let e = &self.environment;
        let k_beta = e.cornering * e.gravity * e.friction;
        let k_psi = e.cornering * e.gravity * e.wheelbase * e.friction * e.mass / e.yaw_inertia;
        for (name, v) in [("C g μ", k_beta), ("C g l μ m / I_z", k_psi)] {
            if !(v.abs() <= MAX_MAGNITUDE) || v == 0.0 {
                return bad(
                    "environment".into(),
                    format!(
                        "the product {name} = {v:e} of its parameters is 0, not finite or beyond ±{MAX_MAGNITUDE:e}: rescale the parameters"
                    ),
                );
            }
        }
        if self.environment.state_space[3][0] <= 0.0 {
            return bad(
                "environment.state_space[3]".into(),
                format!(
                    "the velocity must stay > 0, got lower bound {}",
                    self.environment.state_space[3][0]
                ),
            );
        }
        if self.proxy.n_inputs < 1 || self.proxy.n_inputs > 65_536 {
            return bad(
                "proxy.n_inputs".into(),
                format!("{} must be in 1..=65536", self.proxy.n_inputs),
            );
        }
        for (i, iv) in self.regions.collision.iter().enumerate() {
            interval(&format!("regions.collision[{i}]"), *iv)?;
        }
        for (i, iv) in self.regions.target.iter().enumerate() {
            interval(&format!("regions.target[{i}]"), *iv)?;
        }
        if self.initial_states.is_empty() {
            return bad("initial_states".into(), "is empty".into());
        }
        for (k, s) in self.initial_states.iter().enumerate() {
            for v in s.proxy {
                num(&format!("initial_states[{k}].state"), v)?;
            }
        }
        Ok(())
    }
}

/// The largest magnitude of a parameter (as for linear model files).
pub const MAX_MAGNITUDE: f64 = pipeline::modelfile::MAX_MAGNITUDE;

/// The smallest strictly positive physical quantity (τ, noise, C, g, μ, l, m, I_z).
pub const MIN_POSITIVE: f64 = 1e-9;

/// An invalid parameter: the field (e.g. `environment.wheelbase`) and what is wrong.
#[derive(Clone, Debug, PartialEq)]
pub struct ParamError {
    /// The field, relative to the parameter file's top level.
    pub field: String,
    /// What is wrong, with the value.
    pub message: String,
}

impl std::fmt::Display for ParamError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.field, self.message)
    }
}

impl std::error::Error for ParamError {}
