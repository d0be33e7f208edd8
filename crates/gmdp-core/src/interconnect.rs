//! Interconnection of an agent and an environment.
//!
//! `A × E` feeds each system the other's state: `o^E = x^A`, `o^A = x^E`. The variant
//! `A ×_a S` feeds the simulator a map of the agent's state, `o^S = F(x^A)`, which lets a
//! reduced-order agent stand in for the full one (Theorem 1). [`interconnect`] builds the
//! composed gMDP with state `(x^A, x^E)`, input `u^A`, parameters `(θ^A, θ^E)`, output
//! `(y^A, y^E)` and independent noise blocks.

use std::sync::Arc;

use nalgebra::DMatrix;

use crate::adversary::Adversary;
use crate::dynamics::{Dims, Dynamics};
use crate::error::{CoreError, Result, check_dim};
use crate::gmdp::{Gmdp, OutputMap};
use crate::noise::Noise;

/// How the two systems observe each other: `o^E = M_E x^A`, `o^A = M_A x^E`.
#[derive(Clone, Debug, PartialEq)]
pub struct Interconnection {
    env_observes: Option<DMatrix<f64>>,
    agent_observes: Option<DMatrix<f64>>,
}

impl Interconnection {
    /// The standard `×`: `o^E = x^A` and `o^A = x^E` (identity maps).
    pub fn standard() -> Self {
        Self { env_observes: None, agent_observes: None }
    }

    /// `×_a` with a linear map F: `o^E = F x^A`, `o^A = x^E`.
    pub fn with_map(f: DMatrix<f64>) -> Self {
        Self { env_observes: Some(f), agent_observes: None }
    }

    /// The map applied to `x^A` to form `o^E` (`None`: identity).
    pub fn env_observation_map(&self) -> Option<&DMatrix<f64>> {
        self.env_observes.as_ref()
    }

    fn observation(map: &Option<DMatrix<f64>>, x: &[f64], dim: usize, out: &mut [f64]) {
        if dim == 0 {
            return;
        }
        match map {
            None => out.copy_from_slice(x),
            Some(m) => {
                for i in 0..m.nrows() {
                    out[i] = (0..m.ncols()).map(|j| m[(i, j)] * x[j]).sum();
                }
            }
        }
    }
}

/// Where the environment's disturbance `d` comes from in the composed system.
#[derive(Clone, Debug)]
pub enum EnvDisturbance {
    /// `d` stays an argument of the composed dynamics.
    External,
    /// `d = n(x^E, o^E)` for a fixed adversary.
    Adversary(Adversary),
}

#[derive(Debug)]
struct Composed {
    agent: Arc<dyn Dynamics>,
    env: Arc<dyn Dynamics>,
    link: Interconnection,
    disturbance: EnvDisturbance,
    dims: Dims,
}

impl Dynamics for Composed {
    fn dims(&self) -> Dims {
        self.dims
    }

    fn eval(&self, x: &[f64], u: &[f64], _o: &[f64], d: &[f64], theta: &[f64], out: &mut [f64]) {
        let da = self.agent.dims();
        let de = self.env.dims();
        let (xa, xe) = x.split_at(da.state);
        let (ta, te) = theta.split_at(da.param);
        let mut oa = vec![0.0; da.observation];
        let mut oe = vec![0.0; de.observation];
        Interconnection::observation(&self.link.agent_observes, xe, da.observation, &mut oa);
        Interconnection::observation(&self.link.env_observes, xa, de.observation, &mut oe);
        let (outa, oute) = out.split_at_mut(da.state);
        let (dagent, denv_ext) = d.split_at(da.disturbance);
        self.agent.eval(xa, u, &oa, dagent, ta, outa);
        match &self.disturbance {
            EnvDisturbance::External => self.env.eval(xe, &[], &oe, denv_ext, te, oute),
            EnvDisturbance::Adversary(adv) => {
                let mut de_vec = vec![0.0; de.disturbance];
                adv.disturbance(xe, &oe, &mut de_vec);
                self.env.eval(xe, &[], &oe, &de_vec, te, oute)
            }
        }
    }
}

/// The composed gMDP `A × E` (or `A ×_a S`) with state `(x^A, x^E)`.
///
/// The agent's observation dimension must be 0 or the environment's state dimension (it
/// sees `x^E`); the environment's must be 0, the agent's state dimension (standard), or the
/// row count of `F` (`×_a`). The environment must be autonomous.
pub fn interconnect(
    agent: &Gmdp,
    env: &Gmdp,
    link: &Interconnection,
    disturbance: EnvDisturbance,
) -> Result<Gmdp> {
    let da = agent.dynamics().dims();
    let de = env.dynamics().dims();
    if de.input != 0 {
        return Err(CoreError::DimensionMismatch {
            field: "environment input",
            expected: 0,
            got: de.input,
        });
    }
    if da.observation != 0 {
        check_dim("agent observation (o^A = x^E)", de.state, da.observation)?;
    }
    if de.observation != 0 {
        match &link.env_observes {
            None => check_dim("environment observation (o^E = x^A)", da.state, de.observation)?,
            Some(f) => {
                check_dim("map F columns", da.state, f.ncols())?;
                check_dim("environment observation (o^E = F x^A)", f.nrows(), de.observation)?;
            }
        }
    }
    let env_dist = match &disturbance {
        EnvDisturbance::External => de.disturbance,
        EnvDisturbance::Adversary(adv) => {
            check_dim("adversary disturbance", de.disturbance, adv.disturbance_dim())?;
            0
        }
    };
    let dims = Dims {
        state: da.state + de.state,
        input: da.input,
        observation: 0,
        disturbance: da.disturbance + env_dist,
        param: da.param + de.param,
    };
    let composed = Composed {
        agent: Arc::clone(agent.dynamics()),
        env: Arc::clone(env.dynamics()),
        link: link.clone(),
        disturbance,
        dims,
    };
    let ya = agent.output().matrix();
    let ye = env.output().matrix();
    let mut h = DMatrix::zeros(ya.nrows() + ye.nrows(), dims.state);
    h.view_mut((0, 0), (ya.nrows(), da.state)).copy_from(ya);
    h.view_mut((ya.nrows(), da.state), (ye.nrows(), de.state)).copy_from(ye);
    let mut builder = Gmdp::builder(
        format!("{}×{}", agent.name(), env.name()),
        Arc::new(composed),
        Noise::Product(vec![agent.noise().clone(), env.noise().clone()]),
    )
    .state_space(agent.state_space().product(env.state_space()))
    .initial_set(agent.initial_set().product(env.initial_set()))
    .output(OutputMap::linear(h)?);
    if let Some(u) = agent.input_space() {
        builder = builder.input_space(u.clone());
    }
    let params = match (agent.params(), env.params()) {
        (Some(a), Some(e)) => Some(a.product(e)),
        (Some(a), None) => Some(a.clone()),
        (None, Some(e)) => Some(e.clone()),
        (None, None) => None,
    };
    if let Some(p) = params {
        builder = builder.params(p);
    }
    builder.build()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dynamics::LinearDynamics;
    use crate::noise::Covariance;
    use crate::region::AxisBox;

    #[test]
    fn standard_interconnection_feeds_states() {
        // Agent: x⁺ = x + u + 0·o (observes the env). Env: x⁺ = 0.5 x + 2 o.
        let agent = Gmdp::builder(
            "a",
            Arc::new(
                LinearDynamics::new(DMatrix::from_element(1, 1, 1.0))
                    .unwrap()
                    .with_input(DMatrix::from_element(1, 1, 1.0))
                    .unwrap()
                    .with_observation(DMatrix::zeros(1, 1))
                    .unwrap(),
            ),
            Noise::Gaussian(Covariance::from_variances(&[1.0]).unwrap()),
        )
        .state_space(AxisBox::new(vec![0.0], vec![1.0]).unwrap())
        .input_space(AxisBox::new(vec![-1.0], vec![1.0]).unwrap())
        .build()
        .unwrap();
        let env = Gmdp::builder(
            "e",
            Arc::new(
                LinearDynamics::new(DMatrix::from_element(1, 1, 0.5))
                    .unwrap()
                    .with_observation(DMatrix::from_element(1, 1, 2.0))
                    .unwrap(),
            ),
            Noise::Zero(1),
        )
        .state_space(AxisBox::new(vec![0.0], vec![1.0]).unwrap())
        .build()
        .unwrap();
        let ae = interconnect(&agent, &env, &Interconnection::standard(), EnvDisturbance::External)
            .unwrap();
        assert_eq!(ae.state_dim(), 2);
        let mut out = [0.0; 2];
        ae.mean(&[0.3, 0.4], &[0.1], &[], &[], &[], &mut out);
        assert!((out[0] - 0.4).abs() < 1e-15);
        assert!((out[1] - (0.2 + 0.6)).abs() < 1e-15);
        assert_eq!(ae.output().output_dim(), 2);
    }
}
