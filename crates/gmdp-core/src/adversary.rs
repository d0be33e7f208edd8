//! Adversaries and ambiguity sets.
//!
//! The paper's adversaries are deterministic disturbance maps `d = n(x, o)` drawn from a
//! family indexed by a box of hidden parameters η (the case study hides the slip and yaw
//! angles, η = (β, Ψ)): `N = { n_η : η ∈ H }`. An [`AmbiguitySet`] is such a family with its
//! box `H`; an [`Adversary`] is one member, i.e. the family at a fixed η. Where the paper
//! lets the adversary be chosen anew at every state ("there exists n ∈ N" per state), the
//! caller picks η per step.

use std::fmt;
use std::sync::Arc;

use crate::error::{CoreError, Result, check_dim};
use crate::region::AxisBox;

/// A family of deterministic disturbance maps `n_η(x, o)`.
pub trait AdversaryFamily: Send + Sync + fmt::Debug {
    /// Dimension of the state x the map reads.
    fn state_dim(&self) -> usize;
    /// Dimension of the observation o the map reads.
    fn observation_dim(&self) -> usize;
    /// Dimension of the disturbance d it produces.
    fn disturbance_dim(&self) -> usize;
    /// Dimension of the hidden parameter η.
    fn hidden_dim(&self) -> usize;
    /// Writes `n_η(x, o)` into `out`.
    fn disturbance(&self, x: &[f64], o: &[f64], hidden: &[f64], out: &mut [f64]);

    /// The components of `n_η(x, o)` as symbolic expressions over the slots `State`,
    /// `Observation` and `Hidden`, when the family has them
    /// ([`crate::expr::ExprAdversaryFamily`]).
    fn exprs(&self) -> Option<Vec<crate::expr::Expr>> {
        None
    }
}

/// The signature of an adversary function: `(x, o, η, out)`.
pub type AdversaryFn = dyn Fn(&[f64], &[f64], &[f64], &mut [f64]) + Send + Sync;

/// An adversary family given by a Rust function.
#[derive(Clone)]
pub struct FnAdversaryFamily {
    name: String,
    state_dim: usize,
    observation_dim: usize,
    disturbance_dim: usize,
    hidden_dim: usize,
    f: Arc<AdversaryFn>,
}

impl FnAdversaryFamily {
    /// Wraps `f`; `name` appears in debug output.
    pub fn new(
        name: impl Into<String>,
        state_dim: usize,
        observation_dim: usize,
        disturbance_dim: usize,
        hidden_dim: usize,
        f: Arc<AdversaryFn>,
    ) -> Self {
        Self { name: name.into(), state_dim, observation_dim, disturbance_dim, hidden_dim, f }
    }
}

impl fmt::Debug for FnAdversaryFamily {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("FnAdversaryFamily")
            .field("name", &self.name)
            .field("disturbance_dim", &self.disturbance_dim)
            .field("hidden_dim", &self.hidden_dim)
            .finish()
    }
}

impl AdversaryFamily for FnAdversaryFamily {
    fn state_dim(&self) -> usize {
        self.state_dim
    }
    fn observation_dim(&self) -> usize {
        self.observation_dim
    }
    fn disturbance_dim(&self) -> usize {
        self.disturbance_dim
    }
    fn hidden_dim(&self) -> usize {
        self.hidden_dim
    }
    fn disturbance(&self, x: &[f64], o: &[f64], hidden: &[f64], out: &mut [f64]) {
        assert_eq!(x.len(), self.state_dim, "x dimension");
        assert_eq!(o.len(), self.observation_dim, "o dimension");
        assert_eq!(hidden.len(), self.hidden_dim, "η dimension");
        assert_eq!(out.len(), self.disturbance_dim, "d dimension");
        (self.f)(x, o, hidden, out)
    }
}

/// An ambiguity set `N = { n_η : η ∈ H }`.
#[derive(Clone, Debug)]
pub struct AmbiguitySet {
    family: Arc<dyn AdversaryFamily>,
    hidden: AxisBox,
}

impl AmbiguitySet {
    /// The family with hidden parameters ranging over `hidden`.
    pub fn new(family: Arc<dyn AdversaryFamily>, hidden: AxisBox) -> Result<Self> {
        check_dim("adversary hidden box", family.hidden_dim(), hidden.dim())?;
        Ok(Self { family, hidden })
    }

    /// The family.
    pub fn family(&self) -> &Arc<dyn AdversaryFamily> {
        &self.family
    }

    /// The box H of hidden parameters.
    pub fn hidden(&self) -> &AxisBox {
        &self.hidden
    }

    /// The member `n_η`; fails when η ∉ H.
    pub fn adversary(&self, hidden: &[f64]) -> Result<Adversary> {
        check_dim("adversary hidden parameter", self.hidden.dim(), hidden.len())?;
        if let Some(axis) = self.hidden.first_violation(hidden) {
            return Err(CoreError::OutOfRange {
                field: "adversary hidden parameter",
                value: hidden[axis],
                range: "the ambiguity set's hidden box",
            });
        }
        Ok(Adversary { family: Arc::clone(&self.family), hidden: hidden.to_vec() })
    }

    /// The set with a different hidden box (e.g. to test that a smaller set fails).
    pub fn with_hidden(&self, hidden: AxisBox) -> Result<Self> {
        Self::new(Arc::clone(&self.family), hidden)
    }
}

/// One deterministic adversary `n_η`.
#[derive(Clone, Debug)]
pub struct Adversary {
    family: Arc<dyn AdversaryFamily>,
    hidden: Vec<f64>,
}

impl Adversary {
    /// An adversary outside any ambiguity set (e.g. the paper's nominal adversary n̂).
    pub fn standalone(family: Arc<dyn AdversaryFamily>, hidden: Vec<f64>) -> Result<Self> {
        check_dim("adversary hidden parameter", family.hidden_dim(), hidden.len())?;
        Ok(Self { family, hidden })
    }

    /// The hidden parameter η.
    pub fn hidden(&self) -> &[f64] {
        &self.hidden
    }

    /// The family.
    pub fn family(&self) -> &Arc<dyn AdversaryFamily> {
        &self.family
    }

    /// Dimension of d.
    pub fn disturbance_dim(&self) -> usize {
        self.family.disturbance_dim()
    }

    /// Writes `d = n_η(x, o)` into `out`.
    pub fn disturbance(&self, x: &[f64], o: &[f64], out: &mut [f64]) {
        self.family.disturbance(x, o, &self.hidden, out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn members_must_lie_in_hidden_box() {
        let family = Arc::new(FnAdversaryFamily::new(
            "shift",
            1,
            0,
            1,
            1,
            Arc::new(|x: &[f64], _o: &[f64], h: &[f64], out: &mut [f64]| out[0] = h[0] * x[0]),
        ));
        let set = AmbiguitySet::new(family, AxisBox::new(vec![-1.0], vec![1.0]).unwrap()).unwrap();
        let adv = set.adversary(&[0.5]).unwrap();
        let mut d = [0.0];
        adv.disturbance(&[2.0], &[], &mut d);
        assert_eq!(d, [1.0]);
        assert!(matches!(set.adversary(&[2.0]), Err(CoreError::OutOfRange { .. })));
    }
}
