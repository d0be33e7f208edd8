//! (ε, δ)-sub-simulation relations (Definition 5) as data, and their two compositions.
//!
//! An [`Ssr`] `M̂ ⪯^δ_ε M` records the relation `R ⊆ X̂ × X`, the interface
//! `u ~ i(· | x̂, x, û)` and the pair `(ε, δ)`. Relations are weighted-norm balls around a
//! linear map, `R = { (x̂, x) : ‖M x − x̂‖_D ≤ r }` ([`Ball`]), products of relations, and
//! compositions of relations (`∃` a middle state).
//!
//! ## State convention of δ fields
//! A field `δ(x̂, û)` is evaluated at the **abstract** state and input of its own relation
//! (for Theorem 2, `δ₂(x̂, û)` over the nominal model's state; for Proposition 1 the field
//! of the reduced model's state, i.e. the supremum of `δ_r(x, u_r)` over every full state
//! `x` related to it).
//!
//! ## Transitivity ([`compose_transitive`])
//! `M₁ ⪯^{δ₁}_{ε₁} M₂` and `M₂ ⪯^{δ₂}_{ε₂} M₃` give `M₁ ⪯^{δ₁+δ₂}_{ε₁+ε₂} M₃` over
//! `R₁ ∘ R₂ = { (x₁, x₃) : ∃ x₂, (x₁, x₂) ∈ R₁, (x₂, x₃) ∈ R₂ }` (Schön et al. 2024,
//! Theorem 3; the paper uses it for `δ = δ₁ + δ₂ + δ₃`). The couplings are glued through the
//! middle model and a union bound counts the mass lost by either; ε adds by the triangle
//! inequality. It applies to *any* chain, dependent or not. The lower δ is a function of the
//! middle state `x₂`; at a top state `x₁` it is replaced by its supremum over a box that
//! encloses every middle state related to `x₁` (kept axes of a selection map: `x₁ ± r·√(D⁻¹)ᵢᵢ`;
//! everything else: the middle model's whole domain). That is sound for any middle state
//! the composed relation may hold.
//!
//! ## Local products ([`compose_local`])
//! `M̂₁ ⪯^{δ₁}_{ε₁} M₁` and `M̂₂ ⪯^{δ₂}_{ε₂} M₂` give `M̂₁ × M̂₂ ⪯ M₁ × M₂` with
//! `ε₁ + ε₂` and `δ = 1 − (1 − δ₁)(1 − δ₂)` (the paper's remark on reduced conservatism,
//! Schön et al. 2023, Theorem 1). The product of the two couplings is a coupling of the
//! product kernels and keeps both relations with probability `(1 − δ₁)(1 − δ₂)`. It applies
//! when each one-step kernel of the composed system factorises given the current state
//! (independent noises) and each local relation holds whatever the other subsystem does
//! (the "worst case of the other system"); it does not apply to a chain.

use std::fmt;
use std::sync::Arc;

use gmdp_core::{AxisBox, Covariance, Delta, DeltaField, EpsDelta};
use nalgebra::DMatrix;

use crate::bounds::{add_up, independent_loss_upper};
use crate::error::{RelationError, Result, check_dim};
use crate::projection::Projection;

/// `R = { (x̂, x) : ‖M x − x̂‖_D ≤ r }` with `D` positive definite.
#[derive(Clone, Debug, PartialEq)]
pub struct Ball {
    map: DMatrix<f64>,
    weight: DMatrix<f64>,
    radius: f64,
    selection: Option<Projection>,
}

impl Ball {
    /// The map M (concrete → abstract).
    pub fn map(&self) -> &DMatrix<f64> {
        &self.map
    }
    /// The weight D.
    pub fn weight(&self) -> &DMatrix<f64> {
        &self.weight
    }
    /// The radius r.
    pub fn radius(&self) -> f64 {
        self.radius
    }

    fn distance(&self, abstract_state: &[f64], concrete_state: &[f64]) -> f64 {
        assert_eq!(abstract_state.len(), self.map.nrows(), "abstract state dimension");
        assert_eq!(concrete_state.len(), self.map.ncols(), "concrete state dimension");
        let z: Vec<f64> = (0..self.map.nrows())
            .map(|i| {
                (0..self.map.ncols()).map(|j| self.map[(i, j)] * concrete_state[j]).sum::<f64>()
                    - abstract_state[i]
            })
            .collect();
        let mut q = 0.0;
        for i in 0..z.len() {
            for j in 0..z.len() {
                q += z[i] * self.weight[(i, j)] * z[j];
            }
        }
        q.max(0.0).sqrt()
    }
}

/// A relation between an abstract and a concrete state space.
#[derive(Clone, Debug, PartialEq)]
pub enum Relation {
    /// A weighted ball around a linear map.
    Ball(Ball),
    /// The product of relations over consecutive blocks of both states.
    Product(Vec<Relation>),
    /// `upper ∘ lower`: related through some middle state.
    Composed {
        /// `R₁ ⊆ X₁ × X₂`.
        upper: Box<Relation>,
        /// `R₂ ⊆ X₂ × X₃`.
        lower: Box<Relation>,
    },
}

impl Relation {
    /// `‖M x − x̂‖_D ≤ r`; D must be symmetric positive definite, r finite and ≥ 0.
    pub fn ball(map: DMatrix<f64>, weight: DMatrix<f64>, radius: f64) -> Result<Self> {
        check_dim("relation weight", map.nrows(), weight.nrows())?;
        Covariance::from_matrix(weight.clone())?;
        if !(radius >= 0.0) || !radius.is_finite() {
            return Err(RelationError::OutOfRange {
                field: "relation radius",
                value: radius,
                range: "[0, ∞)",
            });
        }
        let selection = Projection::from_matrix("relation map", &map).ok();
        Ok(Relation::Ball(Ball { map, weight, radius, selection }))
    }

    /// `x̂ = F x` (radius 0, unit weight), the relation of an exact projection.
    pub fn exact(map: &Projection) -> Self {
        let k = map.target_dim();
        Relation::Ball(Ball {
            map: map.matrix(),
            weight: DMatrix::identity(k, k),
            radius: 0.0,
            selection: Some(map.clone()),
        })
    }

    /// `x̂ = x` on `ℝⁿ`.
    pub fn identity(n: usize) -> Self {
        Self::exact(&Projection::identity(n))
    }

    /// Dimension of x̂.
    pub fn abstract_dim(&self) -> usize {
        match self {
            Relation::Ball(b) => b.map.nrows(),
            Relation::Product(fs) => fs.iter().map(Relation::abstract_dim).sum(),
            Relation::Composed { upper, .. } => upper.abstract_dim(),
        }
    }

    /// Dimension of x.
    pub fn concrete_dim(&self) -> usize {
        match self {
            Relation::Ball(b) => b.map.ncols(),
            Relation::Product(fs) => fs.iter().map(Relation::concrete_dim).sum(),
            Relation::Composed { lower, .. } => lower.concrete_dim(),
        }
    }

    /// Whether `(x̂, x) ∈ R`; `None` for a composition (use [`Relation::contains_via`]).
    pub fn contains(&self, abstract_state: &[f64], concrete_state: &[f64]) -> Option<bool> {
        match self {
            Relation::Ball(b) => {
                Some(b.distance(abstract_state, concrete_state) <= b.radius * (1.0 + 1e-12))
            }
            Relation::Product(fs) => {
                let (mut ia, mut ic) = (0, 0);
                for f in fs {
                    let (da, dc) = (f.abstract_dim(), f.concrete_dim());
                    if !f.contains(&abstract_state[ia..ia + da], &concrete_state[ic..ic + dc])? {
                        return Some(false);
                    }
                    ia += da;
                    ic += dc;
                }
                Some(true)
            }
            Relation::Composed { .. } => None,
        }
    }

    /// Whether `(x̂, x) ∈ R` with the given middle states as witnesses of the compositions
    /// (outermost first); `None` if a witness is missing.
    pub fn contains_via(
        &self,
        abstract_state: &[f64],
        middles: &[&[f64]],
        concrete_state: &[f64],
    ) -> Option<bool> {
        match self {
            Relation::Composed { upper, lower } => {
                let (mid, rest) = middles.split_first()?;
                Some(
                    upper.contains_via(abstract_state, &[], mid)?
                        && lower.contains_via(mid, rest, concrete_state)?,
                )
            }
            other => other.contains(abstract_state, concrete_state),
        }
    }

    /// The relation `R ∘ blockdiag(maps)`: the concrete state `x` is replaced by
    /// `blockdiag(maps) x` (for Theorem 1's `R_a = R ∘ ×_a` and `R_b = R ∘ ×_b`). A ball
    /// takes one block (the block-diagonal matrix of all maps), a product one per factor.
    pub fn precompose(&self, maps: &[DMatrix<f64>]) -> Result<Relation> {
        match self {
            Relation::Ball(b) => {
                let m = block_diag(maps);
                check_dim("precomposed map rows", b.map.ncols(), m.nrows())?;
                Relation::ball(&b.map * m, b.weight.clone(), b.radius)
            }
            Relation::Product(fs) => {
                check_dim("precomposition blocks", fs.len(), maps.len())?;
                Ok(Relation::Product(
                    fs.iter()
                        .zip(maps)
                        .map(|(f, m)| f.precompose(std::slice::from_ref(m)))
                        .collect::<Result<_>>()?,
                ))
            }
            Relation::Composed { upper, lower } => Ok(Relation::Composed {
                upper: upper.clone(),
                lower: Box::new(lower.precompose(maps)?),
            }),
        }
    }

    /// A box enclosing `{ x ∈ domain : (x̂, x) ∈ R for some x̂ ∈ region }`.
    pub fn concrete_enclosure(&self, region: &AxisBox, domain: &AxisBox) -> AxisBox {
        assert_eq!(region.dim(), self.abstract_dim(), "abstract region dimension");
        assert_eq!(domain.dim(), self.concrete_dim(), "concrete domain dimension");
        match self {
            Relation::Ball(b) => {
                let Some(sel) = &b.selection else { return domain.clone() };
                let Ok(inv) = Covariance::from_matrix(b.weight.clone()) else {
                    return domain.clone();
                };
                // ‖z‖_D ≤ r ⇒ |zᵢ| ≤ r √((D⁻¹)ᵢᵢ); D⁻¹ from the Cholesky factor of D.
                let Some(d_inv) = inv.matrix().clone().try_inverse() else {
                    return domain.clone();
                };
                let mut lower = domain.lower().to_vec();
                let mut upper = domain.upper().to_vec();
                for (k, &axis) in sel.axes().iter().enumerate() {
                    let half = (b.radius * d_inv[(k, k)].abs().sqrt() * (1.0 + 1e-12)).next_up();
                    let (lo, hi) = region.interval(k);
                    lower[axis] = lower[axis].max((lo - half).next_down());
                    upper[axis] = upper[axis].min((hi + half).next_up());
                    if lower[axis] > upper[axis] {
                        // Nothing related inside the domain: any degenerate box will do.
                        upper[axis] = lower[axis];
                    }
                }
                AxisBox::new(lower, upper).expect("ordered bounds")
            }
            Relation::Product(fs) => {
                let (mut ia, mut ic) = (0, 0);
                let mut out: Option<AxisBox> = None;
                for f in fs {
                    let (da, dc) = (f.abstract_dim(), f.concrete_dim());
                    let r = region.project(&(ia..ia + da).collect::<Vec<_>>());
                    let d = domain.project(&(ic..ic + dc).collect::<Vec<_>>());
                    let part = f.concrete_enclosure(&r, &d);
                    out = Some(match out {
                        None => part,
                        Some(o) => o.product(&part),
                    });
                    ia += da;
                    ic += dc;
                }
                out.unwrap_or_else(|| domain.clone())
            }
            Relation::Composed { .. } => domain.clone(),
        }
    }
}

fn block_diag(maps: &[DMatrix<f64>]) -> DMatrix<f64> {
    let rows: usize = maps.iter().map(|m| m.nrows()).sum();
    let cols: usize = maps.iter().map(|m| m.ncols()).sum();
    let mut out = DMatrix::zeros(rows, cols);
    let (mut r, mut c) = (0, 0);
    for m in maps {
        out.view_mut((r, c), (m.nrows(), m.ncols())).copy_from(m);
        r += m.nrows();
        c += m.ncols();
    }
    out
}

/// The interface function `u ~ i(· | x̂, x, û)`.
#[derive(Clone, Debug, PartialEq)]
pub enum Interface {
    /// `u = û`.
    Identity,
    /// `u = û + K (x − x̂)` (same state dimension).
    Feedback {
        /// The gain K.
        gain: DMatrix<f64>,
    },
    /// The inputs of a chain: the middle input is computed by the upper interface, the
    /// concrete one by the lower interface.
    Chain(Box<Interface>, Box<Interface>),
    /// Independent interfaces of a product, inputs concatenated.
    Product(Vec<Interface>),
}

/// An (ε, δ)-sub-simulation relation `M̂ ⪯^δ_ε M` (Definition 5) as data.
///
/// The relation is *recorded*, not re-proved: a value of this type comes from a coupling
/// compensator of this crate, a composition, or a caller who has proved it.
#[derive(Clone, Debug)]
pub struct Ssr {
    abstract_model: String,
    concrete_model: String,
    abstract_domain: AxisBox,
    abstract_input_dim: usize,
    relation: Relation,
    interface: Interface,
    accuracy: EpsDelta,
}

impl Ssr {
    /// An SSR between the named models; `abstract_domain` is X̂ (used to lift δ fields) and
    /// `abstract_input_dim` the dimension of û.
    pub fn new(
        abstract_model: impl Into<String>,
        concrete_model: impl Into<String>,
        abstract_domain: AxisBox,
        abstract_input_dim: usize,
        relation: Relation,
        interface: Interface,
        accuracy: EpsDelta,
    ) -> Result<Self> {
        check_dim("abstract domain", relation.abstract_dim(), abstract_domain.dim())?;
        Ok(Self {
            abstract_model: abstract_model.into(),
            concrete_model: concrete_model.into(),
            abstract_domain,
            abstract_input_dim,
            relation,
            interface,
            accuracy,
        })
    }

    /// Name of M̂.
    pub fn abstract_model(&self) -> &str {
        &self.abstract_model
    }
    /// Name of M.
    pub fn concrete_model(&self) -> &str {
        &self.concrete_model
    }
    /// X̂.
    pub fn abstract_domain(&self) -> &AxisBox {
        &self.abstract_domain
    }
    /// Dimension of û.
    pub fn abstract_input_dim(&self) -> usize {
        self.abstract_input_dim
    }
    /// R.
    pub fn relation(&self) -> &Relation {
        &self.relation
    }
    /// The interface.
    pub fn interface(&self) -> &Interface {
        &self.interface
    }
    /// (ε, δ).
    pub fn accuracy(&self) -> &EpsDelta {
        &self.accuracy
    }
    /// ε.
    pub fn epsilon(&self) -> f64 {
        self.accuracy.epsilon()
    }
    /// δ.
    pub fn delta(&self) -> &Delta {
        self.accuracy.delta()
    }

    /// The same relation between other models (used by Theorem 1, which transports an SSR
    /// to a consequent with a precomposed relation).
    pub fn with_concrete(
        &self,
        concrete_model: impl Into<String>,
        relation: Relation,
    ) -> Result<Ssr> {
        check_dim("relation abstract side", self.relation.abstract_dim(), relation.abstract_dim())?;
        Ssr::new(
            self.abstract_model.clone(),
            concrete_model,
            self.abstract_domain.clone(),
            self.abstract_input_dim,
            relation,
            self.interface.clone(),
            self.accuracy.clone(),
        )
    }
}

impl fmt::Display for Ssr {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let delta = match self.delta() {
            Delta::Const(d) => format!("{d:.6e}"),
            Delta::Field(field) => format!("field (sup {:.6e})", field.sup()),
        };
        write!(
            f,
            "{} ⪯ {} with ε = {}, δ = {}",
            self.abstract_model,
            self.concrete_model,
            self.epsilon(),
            delta
        )
    }
}

/// `δ(x̂, û) = δ_upper(x̂, û) + sup { δ_lower(x₂, û) : x₂ in the box related to x̂ }`.
#[derive(Debug)]
pub struct ChainDelta {
    upper: Delta,
    lower: Delta,
    relation: Relation,
    middle_domain: AxisBox,
    same_input: bool,
}

impl ChainDelta {
    fn lower_sup(&self, region: &AxisBox, input: &[f64]) -> f64 {
        if !self.same_input {
            return self.lower.sup();
        }
        let middle = self.relation.concrete_enclosure(region, &self.middle_domain);
        self.lower.sup_over_box(&middle, input)
    }
}

impl DeltaField for ChainDelta {
    fn at(&self, state: &[f64], input: &[f64]) -> f64 {
        let point = AxisBox::point(state).expect("finite state");
        add_up(self.upper.at(state, input), self.lower_sup(&point, input))
    }
    fn sup_over_box(&self, region: &AxisBox, input: &[f64]) -> f64 {
        add_up(self.upper.sup_over_box(region, input), self.lower_sup(region, input))
    }
    fn sup(&self) -> f64 {
        add_up(self.upper.sup(), self.lower.sup())
    }
}

/// `δ(x̂, û) = 1 − (1 − δ₁(x̂₁, û₁)) (1 − δ₂(x̂₂, û₂))` over split states and inputs.
#[derive(Debug)]
pub struct ProductDelta {
    first: Delta,
    second: Delta,
    state_split: usize,
    input_split: usize,
}

fn product_loss(d1: f64, d2: f64) -> f64 {
    independent_loss_upper(&[d1.clamp(0.0, 1.0), d2.clamp(0.0, 1.0)])
}

impl DeltaField for ProductDelta {
    fn at(&self, state: &[f64], input: &[f64]) -> f64 {
        let (s1, s2) = state.split_at(self.state_split);
        let (u1, u2) = input.split_at(self.input_split.min(input.len()));
        product_loss(self.first.at(s1, u1), self.second.at(s2, u2))
    }
    fn sup_over_box(&self, region: &AxisBox, input: &[f64]) -> f64 {
        let n = region.dim();
        let r1 = region.project(&(0..self.state_split).collect::<Vec<_>>());
        let (u1, u2) = input.split_at(self.input_split.min(input.len()));
        let d2 = if self.state_split < n {
            let r2 = region.project(&(self.state_split..n).collect::<Vec<_>>());
            self.second.sup_over_box(&r2, u2)
        } else {
            self.second.sup()
        };
        product_loss(self.first.sup_over_box(&r1, u1), d2)
    }
    fn sup(&self) -> f64 {
        product_loss(self.first.sup(), self.second.sup())
    }
}

/// Transitivity: `upper: M₁ ⪯ M₂` and `lower: M₂ ⪯ M₃` give `M₁ ⪯ M₃` with `ε₁ + ε₂` and
/// `δ₁ + δ₂` over `R₁ ∘ R₂` (see the module docs for the state at which each δ is read).
///
/// # Errors
/// [`RelationError::Mismatch`] when the chain does not meet in one middle model: the upper
/// relation's concrete model and the lower relation's abstract model must be the same model
/// (by name, so that `M₁ ⪯ M₂` and `M₂′ ⪯ M₃` are not composed by mistake or in the wrong
/// order), and their state dimensions must agree.
pub fn compose_transitive(upper: &Ssr, lower: &Ssr) -> Result<Ssr> {
    if upper.concrete_model != lower.abstract_model {
        return Err(RelationError::Mismatch {
            what: "the two links of a chain",
            reason: format!(
                "the upper relation {} ⪯ {} ends in '{}' but the lower relation {} ⪯ {} starts \
                 from '{}': transitivity needs one middle model (are the links in the order \
                 upper, lower?)",
                upper.abstract_model,
                upper.concrete_model,
                upper.concrete_model,
                lower.abstract_model,
                lower.concrete_model,
                lower.abstract_model
            ),
        });
    }
    if upper.relation.concrete_dim() != lower.relation.abstract_dim() {
        return Err(RelationError::Mismatch {
            what: "the two links of a chain",
            reason: format!(
                "the upper relation's concrete side has dimension {} but the lower relation's \
                 abstract side {}",
                upper.relation.concrete_dim(),
                lower.relation.abstract_dim()
            ),
        });
    }
    let epsilon = {
        let s = upper.epsilon() + lower.epsilon();
        if s == 0.0 { 0.0 } else { s.next_up() }
    };
    let delta = match (upper.delta(), lower.delta()) {
        (Delta::Const(a), Delta::Const(b)) => Delta::Const(add_up(*a, *b)),
        (a, b) => Delta::Field(Arc::new(ChainDelta {
            upper: a.clone(),
            lower: b.clone(),
            relation: upper.relation.clone(),
            middle_domain: lower.abstract_domain.clone(),
            same_input: upper.interface == Interface::Identity,
        })),
    };
    let interface = match (&upper.interface, &lower.interface) {
        (Interface::Identity, Interface::Identity) => Interface::Identity,
        (a, b) => Interface::Chain(Box::new(a.clone()), Box::new(b.clone())),
    };
    Ssr::new(
        upper.abstract_model.clone(),
        lower.concrete_model.clone(),
        upper.abstract_domain.clone(),
        upper.abstract_input_dim,
        Relation::Composed {
            upper: Box::new(upper.relation.clone()),
            lower: Box::new(lower.relation.clone()),
        },
        interface,
        EpsDelta::new(epsilon, delta)?,
    )
}

/// Local product: `M̂₁ ⪯ M₁` and `M̂₂ ⪯ M₂` give `M̂₁ × M̂₂ ⪯ M₁ × M₂` with `ε₁ + ε₂` and
/// `1 − (1 − δ₁)(1 − δ₂)` (see the module docs for when it applies). States and inputs are
/// concatenated in the order (first, second).
pub fn compose_local(first: &Ssr, second: &Ssr) -> Result<Ssr> {
    let epsilon = {
        let s = first.epsilon() + second.epsilon();
        if s == 0.0 { 0.0 } else { s.next_up() }
    };
    let delta = match (first.delta(), second.delta()) {
        (Delta::Const(a), Delta::Const(b)) => Delta::Const(product_loss(*a, *b)),
        (a, b) => Delta::Field(Arc::new(ProductDelta {
            first: a.clone(),
            second: b.clone(),
            state_split: first.relation.abstract_dim(),
            input_split: first.abstract_input_dim,
        })),
    };
    let interface = match (&first.interface, &second.interface) {
        (Interface::Identity, Interface::Identity) => Interface::Identity,
        (a, b) => Interface::Product(vec![a.clone(), b.clone()]),
    };
    Ssr::new(
        format!("{}×{}", first.abstract_model, second.abstract_model),
        format!("{}×{}", first.concrete_model, second.concrete_model),
        first.abstract_domain.product(&second.abstract_domain),
        first.abstract_input_dim + second.abstract_input_dim,
        Relation::Product(vec![first.relation.clone(), second.relation.clone()]),
        interface,
        EpsDelta::new(epsilon, delta)?,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn ssr(eps: f64, delta: f64, n: usize) -> Ssr {
        ssr_between("a", "b", eps, delta, n)
    }

    fn ssr_between(upper: &str, lower: &str, eps: f64, delta: f64, n: usize) -> Ssr {
        let domain = AxisBox::new(vec![-1.0; n], vec![1.0; n]).unwrap();
        Ssr::new(
            upper,
            lower,
            domain,
            1,
            Relation::ball(DMatrix::identity(n, n), DMatrix::identity(n, n), eps).unwrap(),
            Interface::Identity,
            EpsDelta::constant(eps, delta).unwrap(),
        )
        .unwrap()
    }

    #[derive(Debug)]
    struct Linear;
    impl DeltaField for Linear {
        fn at(&self, state: &[f64], _input: &[f64]) -> f64 {
            0.1 * state[0].abs().min(1.0)
        }
        fn sup_over_box(&self, region: &AxisBox, _input: &[f64]) -> f64 {
            let (lo, hi) = region.interval(0);
            0.1 * lo.abs().max(hi.abs()).min(1.0)
        }
        fn sup(&self) -> f64 {
            0.1
        }
    }

    proptest! {
        /// The composition formulas: ε adds in both, δ adds in a chain and combines as
        /// 1 − (1 − δ₁)(1 − δ₂) in a product, never below the exact value.
        #[test]
        fn composition_matches_formulas(e1 in 0.0f64..2.0, e2 in 0.0f64..2.0, d1 in 0.0f64..0.45, d2 in 0.0f64..0.45) {
            let a = ssr(e1, d1, 2);
            let b = ssr_between("b", "c", e2, d2, 2);
            let chain = compose_transitive(&a, &b).unwrap();
            prop_assert!(chain.epsilon() >= e1 + e2 && chain.epsilon() <= (e1 + e2) * (1.0 + 1e-15) + 1e-300);
            prop_assert!(chain.delta().sup() >= d1 + d2 && chain.delta().sup() - (d1 + d2) < 1e-15);
            let prod = compose_local(&a, &b).unwrap();
            let exact = 1.0 - (1.0 - d1) * (1.0 - d2);
            prop_assert!(prod.delta().sup() >= exact - 1e-16 && prod.delta().sup() - exact < 1e-15);
            prop_assert!(prod.delta().sup() <= chain.delta().sup() + 1e-15);
            prop_assert_eq!(prod.relation().abstract_dim(), 4);
        }
    }

    /// Transitivity, checked by simulation (issue 3's acceptance test).
    ///
    /// Random stable linear-Gaussian `M₁, M₂, M₃` (testkit); `M₁ ⪯ M₂` and `M₂ ⪯ M₃` from
    /// the shift compensator with radii chosen for residual shifts `ρ₁, ρ₂`, so δᵢ is known;
    /// their composition `(ε₁ + ε₂, δ₁ + δ₂)`. A seeded Monte Carlo glues the two couplings
    /// (draw `x₃⁺`, then `x₂⁺ | x₃⁺`, then `x₁⁺ | x₂⁺`) from random related triples and random
    /// inputs, and counts the steps after which `(x₁⁺, x₃⁺)` is related through `x₂⁺` with
    /// outputs within `ε₁ + ε₂`. That frequency must be at least `1 − (δ₁ + δ₂)` minus the
    /// one-sided Hoeffding margin `√(ln(1/α)/(2N))`, α = 10⁻⁶.
    ///
    /// Negative control: the claim with `ε₁` replaced by `ε₁' = ε₁ (1 − κ)/2` and the same
    /// δ. From `x₁ = x₂ = x₃` at the input maximising the first link's offset g₁, *no*
    /// coupling keeps `‖x₂⁺ − x₁⁺‖ ≤ r₁'` (whitened) with probability above
    /// `1 − TV(g₁ − r₁')` (the optimal-transport bound of shifted Gaussians, which the
    /// compensator attains), and `TV(g₁ − r₁') = TV(½(g₁ + ρ₁)) ≥ TV(0.75)` exceeds
    /// `δ₁ + δ₂ ≤ 2·TV(0.3)` by more than the margin: the simulation must reject the claim.
    mod transitivity {
        use super::super::*;
        use crate::compensator::ShiftCompensator;
        use crate::testkit::{ChainSpec, stable_chain};
        use proptest::prelude::*;
        use proptest::test_runner::{Config, RngSeed};
        use rand::{RngExt, SeedableRng};
        use rand_chacha::ChaCha8Rng;

        const SAMPLES: usize = 6000;

        fn margin() -> f64 {
            ((1e6f64).ln() / (2.0 * SAMPLES as f64)).sqrt()
        }

        fn radius(g: f64, rho: f64, kappa: f64) -> f64 {
            ((g - rho) / (1.0 - kappa)).max(0.0)
        }

        /// The input vertex where the link's whitened offset is largest.
        fn worst_input(spec: &ChainSpec, link: usize) -> f64 {
            let at = |u: f64| -> f64 {
                (0..spec.n)
                    .map(|i| {
                        ((spec.b[link + 1][i] - spec.b[link][i]) * u + spec.c[link + 1][i]
                            - spec.c[link][i])
                            .powi(2)
                    })
                    .sum::<f64>()
            };
            if at(1.0) >= at(-1.0) { 1.0 } else { -1.0 }
        }

        struct Run {
            kept: usize,
        }

        /// One coupled step per sample from related triples produced by `start`.
        fn simulate(
            models: &[gmdp_core::Gmdp; 3],
            c12: &ShiftCompensator,
            c23: &ShiftCompensator,
            composed: &Relation,
            epsilon: f64,
            seed: u64,
            start: &dyn Fn(&mut ChaCha8Rng) -> ([Vec<f64>; 3], f64),
        ) -> Run {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let n = models[0].state_dim();
            let mut kept = 0usize;
            for _ in 0..SAMPLES {
                let ([x1, x2, x3], u) = start(&mut rng);
                let mut x3n = vec![0.0; n];
                models[2].sample_next(&x3, &[u], &[], &[], &[], &mut rng, &mut x3n);
                let (x2n, _) =
                    c23.sample_abstract_given_concrete(&mut rng, &x2, &x3, &[u], &[], &x3n);
                let (x1n, _) =
                    c12.sample_abstract_given_concrete(&mut rng, &x1, &x2, &[u], &[], &x2n);
                let related = composed.contains_via(&x1n, &[&x2n], &x3n).expect("witness given");
                let dist = x1n.iter().zip(&x3n).map(|(a, b)| (a - b) * (a - b)).sum::<f64>().sqrt();
                if related && dist <= epsilon * (1.0 + 1e-12) {
                    kept += 1;
                }
            }
            Run { kept }
        }

        /// A point of the whitened ball of radius r (uniform direction, radius ∝ U^{1/n}).
        fn in_ball(rng: &mut ChaCha8Rng, n: usize, r: f64, s: f64) -> Vec<f64> {
            let z: Vec<f64> = (0..n).map(|_| gmdp_core::normal::sample_std_normal(rng)).collect();
            let norm = z.iter().map(|v| v * v).sum::<f64>().sqrt().max(1e-300);
            let rad = r * rng.random::<f64>().powf(1.0 / n as f64);
            z.iter().map(|v| v / norm * rad * s).collect()
        }

        proptest! {
            #![proptest_config(Config { cases: 12, rng_seed: RngSeed::Fixed(0x0005_eed3), failure_persistence: None, ..Config::default() })]

            #[test]
            fn composed_relation_holds_by_monte_carlo(spec in stable_chain()) {
                let models = spec.models();
                let s = spec.std_dev;
                let kappa_bound = spec.contraction;
                // g as the compensators compute it (upper bounds), radii for the target ρ.
                let probe12 = ShiftCompensator::new(&models[0], &models[1], 0.0).unwrap();
                let probe23 = ShiftCompensator::new(&models[1], &models[2], 0.0).unwrap();
                let kappa = probe12.contraction();
                prop_assert!(kappa <= kappa_bound * (1.0 + 1e-9) + 1e-12);
                let r1 = radius(probe12.offset(), spec.rho[0], kappa);
                let r2 = radius(probe23.offset(), spec.rho[1], kappa);
                let c12 = ShiftCompensator::new(&models[0], &models[1], r1).unwrap();
                let c23 = ShiftCompensator::new(&models[1], &models[2], r2).unwrap();
                let composed = compose_transitive(c12.ssr(), c23.ssr()).unwrap();
                let (d1, d2) = (c12.delta(), c23.delta());
                prop_assert!(d1 <= gmdp_core::normal::tv_shifted_unit_gaussians(spec.rho[0]) + 1e-9);
                let delta = composed.delta().sup();
                prop_assert!(delta >= d1 + d2 - 1e-15);
                let eps = composed.epsilon();
                let n = spec.n;
                let start = |rng: &mut ChaCha8Rng| {
                    let x3: Vec<f64> = (0..n).map(|_| -3.0 + 6.0 * rng.random::<f64>()).collect();
                    let e2 = in_ball(rng, n, r2, s);
                    let x2: Vec<f64> = x3.iter().zip(&e2).map(|(a, e)| a - e).collect();
                    let e1 = in_ball(rng, n, r1, s);
                    let x1: Vec<f64> = x2.iter().zip(&e1).map(|(a, e)| a - e).collect();
                    let u = -1.0 + 2.0 * rng.random::<f64>();
                    ([x1, x2, x3], u)
                };
                let run = simulate(&models, &c12, &c23, composed.relation(), eps, spec.seed, &start);
                let freq = run.kept as f64 / SAMPLES as f64;
                prop_assert!(freq >= 1.0 - delta - margin(),
                    "kept {freq} < 1 − δ − margin = {}", 1.0 - delta - margin());
                // Worst-case starts: both errors on their balls' boundaries along the top
                // right singular vector of A, signed to push along the link's offset, at the
                // first link's worst input (tight for n = 1, where the bound is attained).
                let a = nalgebra::DMatrix::from_row_slice(n, n, &spec.a);
                let svd = a.clone().svd(true, true);
                let top = svd.singular_values.imax();
                let v1: Vec<f64> = svd.v_t.as_ref().expect("v_t").row(top).iter().copied().collect();
                let av1 = &a * nalgebra::DVector::from_column_slice(&v1);
                let u_star = worst_input(&spec, 0);
                let sign = |link: usize| {
                    let g: f64 = (0..n)
                        .map(|i| av1[i] * ((spec.b[link + 1][i] - spec.b[link][i]) * u_star + spec.c[link + 1][i] - spec.c[link][i]))
                        .sum();
                    if g >= 0.0 { 1.0 } else { -1.0 }
                };
                let (s1, s2) = (sign(0), sign(1));
                let worst_start = |rng: &mut ChaCha8Rng| {
                    let x3: Vec<f64> = (0..n).map(|_| -3.0 + 6.0 * rng.random::<f64>()).collect();
                    let x2: Vec<f64> = (0..n).map(|i| x3[i] - s * r2 * s2 * v1[i]).collect();
                    let x1: Vec<f64> = (0..n).map(|i| x2[i] - s * r1 * s1 * v1[i]).collect();
                    ([x1, x2, x3], u_star)
                };
                let hard = simulate(&models, &c12, &c23, composed.relation(), eps, spec.seed ^ 2, &worst_start);
                let hard_freq = hard.kept as f64 / SAMPLES as f64;
                prop_assert!(hard_freq >= 1.0 - delta - margin(),
                    "worst starts: kept {hard_freq} < 1 − δ − margin = {}", 1.0 - delta - margin());

                // Negative control: ε₁ too small, δ unchanged.
                let r1_small = r1 * (1.0 - kappa) / 2.0;
                let c12_small = ShiftCompensator::new(&models[0], &models[1], r1_small).unwrap();
                let claim = compose_transitive(c12_small.ssr(), c23.ssr()).unwrap();
                let u_worst = worst_input(&spec, 0);
                let worst = |rng: &mut ChaCha8Rng| {
                    let x: Vec<f64> = (0..n).map(|_| -3.0 + 6.0 * rng.random::<f64>()).collect();
                    ([x.clone(), x.clone(), x], u_worst)
                };
                let bad = simulate(&models, &c12_small, &c23, claim.relation(), claim.epsilon(), spec.seed ^ 1, &worst);
                let bad_freq = bad.kept as f64 / SAMPLES as f64;
                prop_assert!(bad_freq < 1.0 - delta - margin(),
                    "the too-small ε was not detected: kept {bad_freq} ≥ {}", 1.0 - delta - margin());
                // The honest δ for the small radius does cover what happened.
                prop_assert!(bad_freq >= 1.0 - claim.delta().sup() - margin());
            }
        }
    }

    #[test]
    fn chain_field_lifts_the_lower_delta_over_related_middle_states() {
        let domain = AxisBox::new(vec![-1.0], vec![1.0]).unwrap();
        let upper = Ssr::new(
            "m1",
            "m2",
            domain.clone(),
            1,
            Relation::ball(DMatrix::identity(1, 1), DMatrix::from_element(1, 1, 4.0), 0.5).unwrap(),
            Interface::Identity,
            EpsDelta::constant(0.25, 0.0).unwrap(),
        )
        .unwrap();
        let lower = Ssr::new(
            "m2",
            "m3",
            domain,
            1,
            Relation::identity(1),
            Interface::Identity,
            EpsDelta::new(0.0, Delta::Field(Arc::new(Linear))).unwrap(),
        )
        .unwrap();
        let chain = compose_transitive(&upper, &lower).unwrap();
        // The links in the wrong order (m2 ⪯ m3 above m1 ⪯ m2) are refused: no middle model.
        let e = compose_transitive(&lower, &upper).unwrap_err();
        assert!(e.to_string().contains("one middle model"), "{e}");
        // ‖x₂ − x₁‖ with weight 4 ≤ 0.5 ⇒ |x₂ − x₁| ≤ 0.25: at x₁ = 0.5 the middle state can be
        // 0.75, where δ_lower = 0.075.
        let d = chain.delta().at(&[0.5], &[0.0]);
        assert!((d - 0.075).abs() < 1e-9, "{d}");
        assert_eq!(chain.relation().contains(&[0.0], &[0.0]), None);
        assert_eq!(chain.relation().contains_via(&[0.0], &[&[0.2]], &[0.2]), Some(true));
        assert_eq!(chain.relation().contains_via(&[0.0], &[&[0.3]], &[0.3]), Some(false));
    }

    #[test]
    fn precomposition_and_validation() {
        let r = Relation::identity(2);
        let f = Projection::new("F", 3, vec![1, 2]).unwrap();
        let ra = r.precompose(&[f.matrix()]).unwrap();
        assert_eq!(ra.contains(&[2.0, 1.0], &[0.01, 2.0, 1.0]), Some(true));
        assert_eq!(ra.contains(&[2.0, 1.0], &[0.01, 2.0, 1.1]), Some(false));
        assert!(Relation::ball(DMatrix::identity(2, 2), DMatrix::identity(2, 2), -1.0).is_err());
        assert!(Relation::ball(DMatrix::identity(2, 2), -DMatrix::identity(2, 2), 1.0).is_err());
    }
}
