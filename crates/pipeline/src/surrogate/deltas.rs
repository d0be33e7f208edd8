//! The relations of a case: the inclusion `S(N) ⊒ E`, δ₁ (Proposition 1) and δ₂ (Theorem 2).

use gmdp_core::expr::{Slot, Var};
use gmdp_core::{AxisBox, Expr, Noise};
use relations::{
    AmbiguityCompensation, AmbiguityProblem, DeltaNorm, Inclusion, InclusionConfig,
    InclusionProblem, PartialMor, check_inclusion,
};

use super::SurrogateCase;
use crate::{PipelineError, Result};

fn relation_error(step: &str, e: relations::RelationError) -> PipelineError {
    PipelineError::Failed(format!("{step}: {e}"))
}

/// δ₁ at one gridded input.
#[derive(Clone, Debug, PartialEq)]
pub struct Delta1Row {
    /// The input û.
    pub u: Vec<f64>,
    /// δ₁(û) (rounded up).
    pub delta1: f64,
}

impl SurrogateCase {
    /// Definition 3: `S(N) ⊒ E` via `P` and `F` with the witness η*, over `X^E × X^A × Θ^E`
    /// (the case's proof effort in boxes, 256 samples, seed 0).
    ///
    /// # Errors
    /// When the problem is malformed (dimensions); a failed inclusion is an
    /// [`Inclusion::Fails`] or [`Inclusion::Unproved`], not an error.
    pub fn check_inclusion(&self) -> Result<Inclusion> {
        self.check_inclusion_with(&InclusionConfig {
            max_boxes: self.proof_boxes,
            search_samples: 256,
            seed: 0,
        })
    }

    /// [`SurrogateCase::check_inclusion`] with explicit effort limits.
    ///
    /// # Errors
    /// See [`SurrogateCase::check_inclusion`].
    pub fn check_inclusion_with(&self, config: &InclusionConfig) -> Result<Inclusion> {
        let observation_space = self.agent.state_space();
        let f =
            relations::Projection::new("F", self.agent.state_dim(), self.agent_map.axes().to_vec())
                .map_err(|e| relation_error("F", e))?;
        let problem = InclusionProblem {
            concrete: &self.environment,
            observation_space: Some(observation_space),
            simulator: &self.simulator,
            ambiguity: &self.ambiguity,
            state_map: &self.state_map,
            observation_map: &f,
            witness: &self.witness,
        };
        check_inclusion(&problem, config).map_err(|e| relation_error("behavioural inclusion", e))
    }

    /// Proposition 1 for `A_r ⪯ A` via `F`.
    ///
    /// # Errors
    /// When the models do not fit Proposition 1.
    pub fn agent_reduction(&self) -> Result<PartialMor> {
        PartialMor::new(&self.agent, &self.reduced_agent, &self.agent_map)
            .map_err(|e| relation_error("δ₁ (model-order reduction)", e))
    }

    /// δ₁(û) on the gridded inputs (Proposition 1, worst dropped state in its box).
    ///
    /// # Errors
    /// See [`SurrogateCase::agent_reduction`].
    pub fn delta1_per_input(&self) -> Result<Vec<Delta1Row>> {
        let mor = self.agent_reduction()?;
        Ok(self
            .inputs
            .points()
            .iter()
            .map(|u| Delta1Row { u: u.clone(), delta1: mor.bound_for_input(u).delta })
            .collect())
    }

    /// Theorem 2's δ₂ field under `norm`, with H = `hidden` (default the case's box).
    ///
    /// # Errors
    /// When a model is not symbolic or the offsets cannot be bounded.
    pub fn delta2_field(
        &self,
        norm: DeltaNorm,
        hidden: Option<&AxisBox>,
    ) -> Result<AmbiguityCompensation> {
        let hidden = hidden.unwrap_or_else(|| self.ambiguity.hidden()).clone();
        let family = proxy_family_exprs(self)?;
        let nominal =
            self.proxy_nominal.dynamics().exprs().ok_or_else(|| {
                PipelineError::Failed("the nominal proxy has no expressions".into())
            })?;
        let family_noise = Noise::Product(vec![
            self.reduced_agent.noise().clone(),
            self.simulator.noise().clone(),
        ]);
        let theta = theta_box(self)?;
        let inputs = self
            .agent
            .input_space()
            .cloned()
            .ok_or_else(|| PipelineError::Failed("the agent has no input space".into()))?;
        AmbiguityCompensation::new(
            &AmbiguityProblem {
                family: &family,
                nominal: &nominal,
                params: theta.as_ref(),
                hidden: Some(&hidden),
                state_space: self.proxy_state_space(),
                input_space: Some(&inputs),
                nominal_noise: self.proxy_nominal.noise(),
                family_noise: &family_noise,
            },
            norm,
        )
        .map_err(|e| relation_error("δ₂ (ambiguity compensation)", e))
    }
}

/// `Θ^A × Θ^E` (`None` without parameters).
fn theta_box(case: &SurrogateCase) -> Result<Option<AxisBox>> {
    let mut lower = Vec::new();
    let mut upper = Vec::new();
    for b in [case.agent.params(), case.environment.params()].into_iter().flatten() {
        lower.extend_from_slice(b.lower());
        upper.extend_from_slice(b.upper());
    }
    if lower.is_empty() {
        return Ok(None);
    }
    AxisBox::new(lower, upper).map(Some).map_err(|e| PipelineError::core("Θ", e))
}

/// The proxy family `(A_r × S)(θ, n_η)` as expressions over `State` = (A_r's states, S's
/// states), `Input`, `Param` = (A's, E's), `Hidden`, built from the reduced agent's and the
/// simulator's own maps with `o^S = x^{A_r}` and `d = n_η`.
///
/// # Errors
/// When a model has no expressions.
pub fn proxy_family_exprs(case: &SurrogateCase) -> Result<Vec<Expr>> {
    let missing = |what: &str| PipelineError::Failed(format!("{what} has no expressions"));
    let agent = case.reduced_agent.dynamics().exprs().ok_or_else(|| missing("A_r"))?;
    let sim = case.simulator.dynamics().exprs().ok_or_else(|| missing("S"))?;
    let adversary =
        gmdp_core::AdversaryFamily::exprs(case.family.as_ref()).ok_or_else(|| missing("N"))?;
    let n_r = case.reduced_agent.state_dim();
    let n_pa = case.agent.param_dim();
    let proxy_of_sim = |v: Var| match v.slot {
        Slot::State => Some(Expr::state(n_r + v.idx())),
        Slot::Observation => Some(Expr::state(v.idx())),
        _ => None,
    };
    let disturbance: Vec<Expr> = adversary.iter().map(|d| d.substitute(&proxy_of_sim)).collect();
    let mut out = agent;
    for c in sim {
        out.push(c.substitute(&|v: Var| match v.slot {
            Slot::State => Some(Expr::state(n_r + v.idx())),
            Slot::Observation => Some(Expr::state(v.idx())),
            Slot::Disturbance => Some(disturbance[v.idx()].clone()),
            Slot::Param => Some(Expr::param(n_pa + v.idx())),
            _ => None,
        }));
    }
    Ok(out)
}

/// The proxy axes the δ₂ bound reads (the axes δ₂ is tabulated over when lifted to cells;
/// [`AmbiguityCompensation::state_axes`]).
pub fn offset_axes(field: &AmbiguityCompensation) -> Vec<usize> {
    field.state_axes()
}
