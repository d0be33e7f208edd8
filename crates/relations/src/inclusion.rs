//! Behavioural inclusion (Definition 3) for additive-noise models, proved over boxes.
//!
//! `S(N) ⊒ E` via `P` and `F` asks, for the relation `R = { (P x, x) }`:
//!
//! - (a) `X̂₀ = P(X₀)`;
//! - (b) for every `x ∈ X`, `o ∈ O` there is `n ∈ N` with
//!   `t̂(Q̂ | P x, F o, n(P x, F o)) = t(P⁻¹(Q̂) | x, o)` for every event `Q̂`;
//! - (c) `h(x) = ĥ(P x)`.
//!
//! For additive noise, `t(P⁻¹ · | x, o)` is the law of `P f^E(x, o) + P w^E` and
//! `t̂(· | x̂, ô, d)` the law of `f^S(x̂, ô, d) + w^S`; (b) holds when the noise laws agree and
//! the means agree for some η ∈ H.
//!
//! ## How (b) is proved
//! The caller supplies a **witness** `η*(x, o, θ)` (for the case study `η* = (β, Ψ)`, read
//! off the environment's state). Then
//! 1. `η*(X × O × Θ) ⊆ H` is proved by interval arithmetic with bisection;
//! 2. the residual `R = P f^E(x, o; θ) − f^S(P x, F o, n_{η*}(P x, F o); θ)` is normalised
//!    symbolically ([`gmdp_core::expr::Poly`]); the zero form (with exact coefficient
//!    arithmetic) proves `R ≡ 0`. The expressions are read from the models' own dynamics
//!    ([`gmdp_core::Dynamics::exprs`], [`gmdp_core::AdversaryFamily::exprs`]), which are
//!    compiled into the code that simulates them, so the proof is about that code's maps;
//! 3. the law of `P w^E` (a marginal, e.g. of a product-truncated Gaussian) is compared
//!    exactly with the law of `w^S` (covariance entries and supports).
//!
//! Parameters are shared: the simulator is `S(θ, N)` at the environment's θ, which needs
//! `Θ^E ⊆ Θ^S`. Observations range over a box `O` given by the caller (`X^A` in `A × E`).
//!
//! ## Failures
//! A failed condition yields a [`Counterexample`] (state, observation, parameter, the
//! condition) and, where possible, a [`Refutation`]: a proof that *no* member of `N`
//! works at that point, by interval evaluation of the residual over all of `H` (and of
//! `Θ^S`) with bisection, each sub-box having a component that excludes 0. Without a
//! refutation the counterexample only shows that the supplied witness fails there. Points
//! come from the interval proof, the corners of the domain and a seeded sample.
//! A check that can neither prove nor refute ends [`Inclusion::Unproved`].

use std::collections::BTreeSet;
use std::fmt;

use gmdp_core::expr::{Slot, Var};
use gmdp_core::{AmbiguitySet, AxisBox, Expr, Gmdp, Interval, Noise};
use nalgebra::DMatrix;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::error::{RelationError, Result, check_dim};
use crate::projection::Projection;

/// The data of a behavioural-inclusion check `S(N) ⊒ E`.
#[derive(Clone, Copy, Debug)]
pub struct InclusionProblem<'a> {
    /// E: autonomous, dynamics over `State`, `Observation`, `Param`.
    pub concrete: &'a Gmdp,
    /// O, the range of E's observation (`None` when E observes nothing).
    pub observation_space: Option<&'a AxisBox>,
    /// S: dynamics over `State`, `Observation`, `Disturbance`, `Param`.
    pub simulator: &'a Gmdp,
    /// N = { n_η : η ∈ H }, with a symbolic family.
    pub ambiguity: &'a AmbiguitySet,
    /// P: E's state → S's state.
    pub state_map: &'a Projection,
    /// F: E's observation → S's observation.
    pub observation_map: &'a Projection,
    /// η*(x, o, θ), one expression per hidden parameter, over E's `State`, `Observation`,
    /// `Param`.
    pub witness: &'a [Expr],
}

/// Effort limits of the check.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct InclusionConfig {
    /// Most boxes one interval proof (witness range, one refutation) may visit.
    pub max_boxes: usize,
    /// Random points of the counterexample search (besides the domain's corners).
    pub search_samples: usize,
    /// Seed of the search.
    pub seed: u64,
}

/// A condition of Definition 3 (or a prerequisite of its proof).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Condition {
    /// (a) `X̂₀ = P(X₀)`.
    InitialSet,
    /// `P(X) ⊆ X̂` (the relation lies in `X̂ × X`).
    StateSpace,
    /// (c) `h = ĥ ∘ P`.
    Output,
    /// (b), noise part: `law(P w^E) = law(w^S)`.
    NoiseLaw,
    /// (b), parameters: `Θ^E ⊆ Θ^S`.
    Parameters,
    /// E's dynamics are defined on `X × O × Θ`.
    WellDefined,
    /// (b), witness: `η*(X × O × Θ) ⊆ H`.
    WitnessRange,
    /// (b), mean part: `P f^E = f^S ∘ (P, F, n_{η*})`.
    Dynamics,
}

impl fmt::Display for Condition {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Condition::InitialSet => "(a) initial sets X̂₀ = P(X₀)",
            Condition::StateSpace => "P(X) ⊆ X̂",
            Condition::Output => "(c) outputs h = ĥ ∘ P",
            Condition::NoiseLaw => "(b) noise law(P w^E) = law(w^S)",
            Condition::Parameters => "(b) parameters Θ^E ⊆ Θ^S",
            Condition::WellDefined => "E is defined on X × O × Θ",
            Condition::WitnessRange => "(b) witness η*(X × O × Θ) ⊆ H",
            Condition::Dynamics => "(b) dynamics P f^E = f^S(P x, F o, n_η*)",
        })
    }
}

/// A proof that a condition fails for *every* member of the ambiguity set at a point.
#[derive(Clone, Debug, PartialEq)]
pub struct Refutation {
    /// What was proved, in words.
    pub statement: String,
    /// Boxes the interval proof visited.
    pub boxes: usize,
}

/// Where and how a condition fails.
#[derive(Clone, Debug, PartialEq)]
pub struct Counterexample {
    /// The violated condition.
    pub condition: Condition,
    /// A state of E (`None` when the failure is about S's sets alone).
    pub state: Option<Vec<f64>>,
    /// An observation of E.
    pub observation: Option<Vec<f64>>,
    /// A parameter of E.
    pub theta: Option<Vec<f64>>,
    /// What fails there, in words.
    pub detail: String,
    /// A proof that no member of N works there, when one was found.
    pub refutation: Option<Refutation>,
}

/// Proof that `S(N) ⊒ E` holds; only [`check_inclusion`] creates one.
#[derive(Clone, Debug)]
pub struct InclusionCertificate {
    concrete: String,
    simulator: String,
    simulator_state_dim: usize,
    state_map: Projection,
    observation_map: Projection,
    hidden: AxisBox,
    family: String,
    params: Option<AxisBox>,
    witness: Vec<Expr>,
    witness_enclosure: Vec<Interval>,
    witness_boxes: usize,
    proved: Vec<String>,
}

impl InclusionCertificate {
    /// E's name.
    pub fn concrete(&self) -> &str {
        &self.concrete
    }
    /// S's name.
    pub fn simulator(&self) -> &str {
        &self.simulator
    }
    /// S's state dimension.
    pub fn simulator_state_dim(&self) -> usize {
        self.simulator_state_dim
    }
    /// P.
    pub fn state_map(&self) -> &Projection {
        &self.state_map
    }
    /// F.
    pub fn observation_map(&self) -> &Projection {
        &self.observation_map
    }
    /// H.
    pub fn hidden(&self) -> &AxisBox {
        &self.hidden
    }
    /// The adversary family (debug description).
    pub fn family(&self) -> &str {
        &self.family
    }
    /// Θ^E, over which the inclusion holds.
    pub fn params(&self) -> Option<&AxisBox> {
        self.params.as_ref()
    }
    /// The witness η*.
    pub fn witness(&self) -> &[Expr] {
        &self.witness
    }
    /// An enclosure of `η*(X × O × Θ)` (inside H).
    pub fn witness_enclosure(&self) -> &[Interval] {
        &self.witness_enclosure
    }
    /// Boxes the witness-range proof visited.
    pub fn witness_boxes(&self) -> usize {
        self.witness_boxes
    }
    /// The proved conditions, in words.
    pub fn proved(&self) -> &[String] {
        &self.proved
    }
}

/// The verdict of a behavioural-inclusion check.
#[derive(Clone, Debug)]
pub enum Inclusion {
    /// Every condition is proved.
    Holds(InclusionCertificate),
    /// A condition fails at a point.
    Fails {
        /// Where and how.
        counterexample: Counterexample,
        /// The conditions proved before the failing one.
        proved: Vec<String>,
    },
    /// Neither proved nor refuted within the effort limits.
    Unproved {
        /// The condition left open.
        condition: Condition,
        /// Why.
        reason: String,
        /// The most suspicious point found, if any.
        candidate: Option<Counterexample>,
        /// The conditions proved before it.
        proved: Vec<String>,
    },
}

impl Inclusion {
    /// Whether the inclusion is proved.
    pub fn holds(&self) -> bool {
        matches!(self, Inclusion::Holds(_))
    }

    /// The certificate, if proved.
    pub fn certificate(&self) -> Option<&InclusionCertificate> {
        match self {
            Inclusion::Holds(c) => Some(c),
            _ => None,
        }
    }

    /// Takes the certificate, if proved.
    pub fn into_certificate(self) -> Option<InclusionCertificate> {
        match self {
            Inclusion::Holds(c) => Some(c),
            _ => None,
        }
    }

    /// The counterexample, if the check failed.
    pub fn counterexample(&self) -> Option<&Counterexample> {
        match self {
            Inclusion::Fails { counterexample, .. } => Some(counterexample),
            _ => None,
        }
    }
}

/// Intervals for E's variables (sorted by variable).
#[derive(Clone, Debug)]
struct VarBox {
    vars: Vec<Var>,
    ivs: Vec<Interval>,
}

impl VarBox {
    fn get(&self, v: Var) -> Interval {
        match self.vars.binary_search(&v) {
            Ok(i) => self.ivs[i],
            Err(_) => Interval::entire(),
        }
    }

    fn centre(&self) -> Vec<f64> {
        self.ivs.iter().map(|i| i.mid()).collect()
    }

    fn split_widest(&self, among: &BTreeSet<Var>) -> Option<(VarBox, VarBox)> {
        let (k, _) = self
            .vars
            .iter()
            .enumerate()
            .filter(|(k, v)| among.contains(v) && self.ivs[*k].width() > 0.0)
            .max_by(|a, b| self.ivs[a.0].width().total_cmp(&self.ivs[b.0].width()))?;
        let (l, r) = self.ivs[k].bisect();
        let mut a = self.clone();
        let mut b = self.clone();
        a.ivs[k] = l;
        b.ivs[k] = r;
        Some((a, b))
    }
}

fn point_lookup<'a>(vars: &'a [Var], values: &'a [f64]) -> impl Fn(Var) -> f64 + 'a {
    move |v| match vars.binary_search(&v) {
        Ok(i) => values[i],
        Err(_) => f64::NAN,
    }
}

/// The structure of a centred noise law: covariance, support, Dirac axes.
#[derive(Debug, PartialEq)]
struct NoiseSignature {
    cov: DMatrix<f64>,
    support: Vec<(f64, f64)>,
    dirac: Vec<bool>,
}

fn signature(noise: &Noise) -> NoiseSignature {
    match noise {
        Noise::Zero(n) => NoiseSignature {
            cov: DMatrix::zeros(*n, *n),
            support: vec![(0.0, 0.0); *n],
            dirac: vec![true; *n],
        },
        Noise::Gaussian(c) => NoiseSignature {
            cov: c.matrix().clone(),
            support: vec![(f64::NEG_INFINITY, f64::INFINITY); c.dim()],
            dirac: vec![false; c.dim()],
        },
        Noise::Truncated(t) => NoiseSignature {
            cov: t.cov().matrix().clone(),
            support: (0..t.cov().dim()).map(|a| t.support().interval(a)).collect(),
            dirac: vec![false; t.cov().dim()],
        },
        Noise::Product(blocks) => {
            let parts: Vec<NoiseSignature> = blocks.iter().map(signature).collect();
            let n: usize = parts.iter().map(|p| p.dirac.len()).sum();
            let mut cov = DMatrix::zeros(n, n);
            let (mut support, mut dirac) = (Vec::new(), Vec::new());
            let mut o = 0;
            for p in parts {
                let k = p.dirac.len();
                cov.view_mut((o, o), (k, k)).copy_from(&p.cov);
                o += k;
                support.extend(p.support);
                dirac.extend(p.dirac);
            }
            NoiseSignature { cov, support, dirac }
        }
    }
}

/// A fingerprint of an adversary family: its debug description and, when it has them, its
/// expressions (used to check that two premises speak about the same family).
pub fn family_fingerprint(family: &dyn gmdp_core::AdversaryFamily) -> String {
    match family.exprs() {
        Some(e) => format!(
            "{family:?} [{}]",
            e.iter().map(|x| x.to_string()).collect::<Vec<_>>().join(", ")
        ),
        None => format!("{family:?}"),
    }
}

/// A short description of a noise law, e.g. `N(0, diag(0.2, 0.1)) truncated to [-1000, 1000] × [-1000, 1000]`.
pub fn describe_noise(noise: &Noise) -> String {
    let cov = |c: &gmdp_core::Covariance| {
        if c.is_diagonal() {
            let v: Vec<String> = c.variances().iter().map(|x| format!("{x}")).collect();
            format!("diag({})", v.join(", "))
        } else {
            format!("{:?}", c.matrix().as_slice())
        }
    };
    match noise {
        Noise::Zero(n) => format!("δ₀ (no noise, dimension {n})"),
        Noise::Gaussian(c) => format!("N(0, {})", cov(c)),
        Noise::Truncated(t) => format!("N(0, {}) truncated to {}", cov(t.cov()), t.support()),
        Noise::Product(blocks) => blocks.iter().map(describe_noise).collect::<Vec<_>>().join(" ⊗ "),
    }
}

/// First axis on which box `a` pokes out of box `b`: (axis, value outside).
fn first_excess(a: &AxisBox, b: &AxisBox) -> Option<(usize, f64)> {
    (0..a.dim()).find_map(|k| {
        let ((al, ah), (bl, bh)) = (a.interval(k), b.interval(k));
        if al < bl {
            Some((k, al))
        } else if ah > bh {
            Some((k, ah))
        } else {
            None
        }
    })
}

struct Prepared<'a> {
    problem: &'a InclusionProblem<'a>,
    config: &'a InclusionConfig,
    domain: VarBox,
    /// `P f^E`.
    projected: Vec<Expr>,
    /// The residual with the witness and θ^S = θ^E.
    residual_witness: Vec<Expr>,
    /// The residual with η ↦ Aux(0..h) and θ^S = θ^E.
    residual_free_eta: Vec<Expr>,
    /// The residual with η ↦ Aux(0..h) and θ^S ↦ Aux(h..h+p).
    residual_free_all: Vec<Expr>,
}

impl Prepared<'_> {
    fn split_point(
        &self,
        values: &[f64],
    ) -> (Option<Vec<f64>>, Option<Vec<f64>>, Option<Vec<f64>>) {
        let pick = |slot: Slot| -> Option<Vec<f64>> {
            let v: Vec<f64> = self
                .domain
                .vars
                .iter()
                .zip(values)
                .filter(|(var, _)| var.slot == slot)
                .map(|(_, x)| *x)
                .collect();
            (!v.is_empty()).then_some(v)
        };
        (pick(Slot::State), pick(Slot::Observation), pick(Slot::Param))
    }

    /// Interval refutation at a point over the free choices `choices` (Aux 0..k).
    fn refute(
        &self,
        residual: &[Expr],
        values: &[f64],
        choices: Vec<Interval>,
        what: &str,
    ) -> Option<Refutation> {
        let lookup = point_lookup(&self.domain.vars, values);
        let mut stack = vec![choices];
        let mut boxes = 0usize;
        while let Some(b) = stack.pop() {
            boxes += 1;
            if boxes > self.config.max_boxes {
                return None;
            }
            let env = |v: Var| match v.slot {
                Slot::Aux => b[v.idx()],
                _ => Interval::point(lookup(v)),
            };
            let excluded =
                residual.iter().any(|r| r.eval_interval(&env).is_ok_and(|iv| !iv.contains_zero()));
            if excluded {
                continue;
            }
            let (k, iv) =
                b.iter().enumerate().max_by(|x, y| x.1.width().total_cmp(&y.1.width()))?;
            if !(iv.width() > 0.0) {
                return None;
            }
            let (l, r) = iv.bisect();
            let mut lb = b.clone();
            let mut rb = b.clone();
            lb[k] = l;
            rb[k] = r;
            stack.push(lb);
            stack.push(rb);
        }
        Some(Refutation {
            statement: format!(
                "for every {what} (interval arithmetic on {boxes} boxes) some component of \
                 P f^E(x, o; θ) − f^S(P x, F o, n_η(P x, F o); θ^S) excludes 0; with equal noise \
                 laws the two kernels are translates by a non-zero vector, so no member of N \
                 satisfies Definition 3(b) at this point"
            ),
            boxes,
        })
    }

    fn hidden_choices(&self) -> Vec<Interval> {
        let h = self.problem.ambiguity.hidden();
        (0..h.dim()).map(|k| Interval::new(h.interval(k).0, h.interval(k).1)).collect()
    }

    /// Candidate points: interval-proof leaves, the domain's corners, a seeded sample.
    fn candidates(&self, extra: &[Vec<f64>]) -> Vec<Vec<f64>> {
        let mut pts: Vec<Vec<f64>> = extra.to_vec();
        pts.push(self.domain.centre());
        let n = self.domain.vars.len();
        if n <= 12 {
            let b = AxisBox::new(
                self.domain.ivs.iter().map(|i| i.lo()).collect(),
                self.domain.ivs.iter().map(|i| i.hi()).collect(),
            )
            .expect("ordered");
            pts.extend(b.corners());
        }
        let mut rng = ChaCha8Rng::seed_from_u64(self.config.seed);
        for _ in 0..self.config.search_samples {
            pts.push(
                self.domain
                    .ivs
                    .iter()
                    .map(|i| i.lo() + (i.hi() - i.lo()) * rng.random::<f64>())
                    .collect(),
            );
        }
        pts
    }

    /// How badly the witness fails at a point: (condition, score, detail).
    fn violation(&self, values: &[f64]) -> Option<(Condition, f64, String)> {
        let lookup = point_lookup(&self.domain.vars, values);
        let h = self.problem.ambiguity.hidden();
        let mut worst = (0.0f64, String::new());
        for (l, w) in self.problem.witness.iter().enumerate() {
            let eta = w.eval(&lookup);
            let (lo, hi) = h.interval(l);
            let excess =
                if eta.is_nan() { f64::INFINITY } else { (lo - eta).max(eta - hi).max(0.0) };
            if excess > worst.0 {
                worst = (excess, format!("η*_{l} = {eta} lies outside H_{l} = [{lo}, {hi}]"));
            }
        }
        if worst.0 > 0.0 {
            return Some((Condition::WitnessRange, 1.0 + worst.0, worst.1));
        }
        let scale = 1.0 + self.projected.iter().map(|e| e.eval(&lookup).abs()).fold(0.0, f64::max);
        let mut worst = (0.0f64, String::new());
        for (k, r) in self.residual_witness.iter().enumerate() {
            let v = r.eval(&lookup).abs();
            let v = if v.is_nan() { f64::INFINITY } else { v };
            if v > worst.0 {
                worst = (v, format!("component {k} of P f^E − f^S(·, n_η*) is {v:e}"));
            }
        }
        (worst.0 > 1e-9 * scale).then(|| (Condition::Dynamics, worst.0 / scale, worst.1))
    }
}

fn fails(counterexample: Counterexample, proved: Vec<String>) -> Result<Inclusion> {
    Ok(Inclusion::Fails { counterexample, proved })
}

fn exact_refutation(statement: impl Into<String>) -> Option<Refutation> {
    Some(Refutation { statement: statement.into(), boxes: 0 })
}

/// The symbolic maps of a well-formed problem (read off the models once).
struct Symbolic {
    /// `f^E`.
    fe: Vec<Expr>,
    /// `f^S`.
    fs: Vec<Expr>,
    /// The adversary family's disturbance `n_η`.
    family: Vec<Expr>,
}

/// Checks that the problem is well formed (autonomous models, matching dimensions, symbolic
/// maps, witness variables of E) and returns its symbolic maps.
fn well_formed(problem: &InclusionProblem<'_>) -> Result<Symbolic> {
    let e = problem.concrete;
    let s = problem.simulator;
    let (p, f) = (problem.state_map, problem.observation_map);
    let de = e.dynamics().dims();
    let ds = s.dynamics().dims();
    let family = problem.ambiguity.family();
    if de.input != 0 || de.disturbance != 0 {
        return Err(RelationError::Unsupported {
            model: e.name().to_string(),
            what: "inputs or disturbances of the environment",
            reason: "Definition 3 relates autonomous environments".into(),
        });
    }
    if ds.input != 0 {
        return Err(RelationError::Unsupported {
            model: s.name().to_string(),
            what: "inputs of the simulator",
            reason: "Definition 3 relates autonomous simulators".into(),
        });
    }
    check_dim("P source (environment state)", de.state, p.source_dim())?;
    check_dim("P image (simulator state)", ds.state, p.target_dim())?;
    let obs_dim = problem.observation_space.map_or(0, AxisBox::dim);
    check_dim("observation space", de.observation, obs_dim)?;
    check_dim("F source (environment observation)", de.observation, f.source_dim())?;
    check_dim("F image (simulator observation)", ds.observation, f.target_dim())?;
    check_dim("adversary state", ds.state, family.state_dim())?;
    check_dim("adversary observation", ds.observation, family.observation_dim())?;
    check_dim("adversary disturbance", ds.disturbance, family.disturbance_dim())?;
    check_dim("witness", family.hidden_dim(), problem.witness.len())?;
    check_dim("simulator parameters", de.param, ds.param)?;
    let not_symbolic = |model: &str, what: &'static str| RelationError::Unsupported {
        model: model.to_string(),
        what,
        reason: "the inclusion is proved on symbolic maps (ExprDynamics, LinearDynamics, \
                 ExprAdversaryFamily)"
            .into(),
    };
    let fe = e
        .dynamics()
        .exprs()
        .ok_or_else(|| not_symbolic(e.name(), "dynamics without expressions"))?;
    let fs = s
        .dynamics()
        .exprs()
        .ok_or_else(|| not_symbolic(s.name(), "dynamics without expressions"))?;
    let fam = family
        .exprs()
        .ok_or_else(|| not_symbolic("adversary family", "a family without expressions"))?;
    for w in problem.witness {
        for v in w.vars() {
            let ok = match v.slot {
                Slot::State => v.idx() < de.state,
                Slot::Observation => v.idx() < de.observation,
                Slot::Param => v.idx() < de.param,
                _ => false,
            };
            if !ok {
                return Err(RelationError::Unsupported {
                    model: e.name().to_string(),
                    what: "a witness variable",
                    reason: format!(
                        "{v} is not a state, observation or parameter of the environment"
                    ),
                });
            }
        }
    }
    Ok(Symbolic { fe, fs, family: fam })
}

/// Definition 3(a): `P(X₀^E) = X₀^S`, by exact box comparison.
fn initial_sets(
    problem: &InclusionProblem<'_>,
    proved: &mut Vec<String>,
) -> Option<Counterexample> {
    let (e, s, p) = (problem.concrete, problem.simulator, problem.state_map);
    let px0 = p.apply_box(e.initial_set());
    if let Some((k, value)) = first_excess(&px0, s.initial_set()) {
        let mut x0 = e.initial_set().centre();
        x0[p.axes()[k]] = value;
        return Some(Counterexample {
            condition: Condition::InitialSet,
            state: Some(x0),
            observation: None,
            theta: None,
            detail: format!("P(x₀) has component {k} = {value}, outside X̂₀ = {}", s.initial_set()),
            refutation: exact_refutation("exact box comparison: P(x₀) ∉ X̂₀"),
        });
    }
    if let Some((k, value)) = first_excess(s.initial_set(), &px0) {
        return Some(Counterexample {
            condition: Condition::InitialSet,
            state: None,
            observation: None,
            theta: None,
            detail: format!(
                "X̂₀ contains states with component {k} = {value}, which P(X₀) = {px0} does not"
            ),
            refutation: exact_refutation("exact box comparison: X̂₀ ⊄ P(X₀)"),
        });
    }
    proved.push(format!("(a) P(X₀^E) = X₀^S = {px0}"));
    None
}

/// The relation lies in `X̂ × X`: `P(X^E) ⊆ X^S`, by exact box comparison.
fn state_spaces(
    problem: &InclusionProblem<'_>,
    proved: &mut Vec<String>,
) -> Option<Counterexample> {
    let (e, s, p) = (problem.concrete, problem.simulator, problem.state_map);
    let px = p.apply_box(e.state_space());
    if let Some((k, value)) = first_excess(&px, s.state_space()) {
        let mut x = e.state_space().centre();
        x[p.axes()[k]] = value;
        return Some(Counterexample {
            condition: Condition::StateSpace,
            state: Some(x),
            observation: None,
            theta: None,
            detail: format!("P(x) has component {k} = {value}, outside X̂ = {}", s.state_space()),
            refutation: exact_refutation("exact box comparison: P(x) ∉ X̂"),
        });
    }
    proved.push(format!("P(X^E) = {px} ⊆ X^S"));
    None
}

/// Definition 3(c): `h^E = h^S ∘ P`, by exact matrix comparison.
fn outputs(problem: &InclusionProblem<'_>, proved: &mut Vec<String>) -> Option<Counterexample> {
    let (e, s, p) = (problem.concrete, problem.simulator, problem.state_map);
    let ce = e.output().matrix();
    let cs_p = s.output().matrix() * p.matrix();
    if ce.shape() != cs_p.shape() || ce != &cs_p {
        let corner = e.state_space().corners().into_iter().find(|x| {
            ce.nrows() != cs_p.nrows()
                || (0..ce.nrows()).any(|i| {
                    let a: f64 = (0..x.len()).map(|j| ce[(i, j)] * x[j]).sum();
                    let b: f64 = (0..x.len()).map(|j| cs_p[(i, j)] * x[j]).sum();
                    a != b
                })
        });
        return Some(Counterexample {
            condition: Condition::Output,
            state: corner.clone(),
            observation: None,
            theta: None,
            detail: "the output matrix of E differs from the simulator's composed with P".into(),
            refutation: corner.map(|_| Refutation {
                statement: "h^E(x) ≠ h^S(P x) at this state (exact matrix comparison)".into(),
                boxes: 0,
            }),
        });
    }
    proved.push("(c) h^E = h^S ∘ P (exact matrix identity)".into());
    None
}

/// Definition 3(b), noise part: `law(P w^E) = law(w^S)` (covariance and support compared
/// exactly). An error when the marginal law cannot be expressed.
fn noise_laws(
    problem: &InclusionProblem<'_>,
    proved: &mut Vec<String>,
) -> Result<Option<Counterexample>> {
    let (e, s, p) = (problem.concrete, problem.simulator, problem.state_map);
    let marginal = e.noise().marginal(p.axes()).ok_or_else(|| RelationError::Unsupported {
        model: e.name().to_string(),
        what: "this noise law's marginal",
        reason: "the law of P w^E must be expressible (Gaussian, product-truncated, blocks)".into(),
    })?;
    let (sig_e, sig_s) = (signature(&marginal), signature(s.noise()));
    if sig_e != sig_s {
        return Ok(Some(Counterexample {
            condition: Condition::NoiseLaw,
            state: None,
            observation: None,
            theta: None,
            detail: format!(
                "law(P w^E) = {} differs from law(w^S) = {}",
                describe_noise(&marginal),
                describe_noise(s.noise())
            ),
            refutation: exact_refutation(
                "both laws are centred Gaussians truncated to boxes, which are determined by \
                 covariance and support and are translates of one another only if equal: no \
                 mean (no adversary) makes the kernels agree",
            ),
        }));
    }
    proved.push(format!(
        "(b) law(P w^E) = law(w^S) = {} (covariance and support compared exactly)",
        describe_noise(&marginal)
    ));
    Ok(None)
}

/// The parameter boxes `(Θ^E, Θ^S)`: both or neither model must be uncertain.
fn parameter_boxes(problem: &InclusionProblem<'_>) -> Result<Option<(AxisBox, AxisBox)>> {
    match (problem.concrete.params(), problem.simulator.params()) {
        (None, None) => Ok(None),
        (Some(te), Some(ts)) => Ok(Some((te.clone(), ts.clone()))),
        _ => Err(RelationError::Mismatch {
            what: "the parameters of E and S",
            reason: "both or neither must be uncertain".into(),
        }),
    }
}

/// The domain `X × O × Θ^E` of the proof and the residuals of the mean part of (b).
fn prepare<'a>(
    problem: &'a InclusionProblem<'a>,
    config: &'a InclusionConfig,
    sym: &Symbolic,
    theta_box: Option<&(AxisBox, AxisBox)>,
) -> Prepared<'a> {
    let e = problem.concrete;
    let (p, f) = (problem.state_map, problem.observation_map);
    let de = e.dynamics().dims();
    let mut vars = Vec::new();
    let mut ivs = Vec::new();
    for k in 0..de.state {
        vars.push(Var::new(Slot::State, k));
        let (lo, hi) = e.state_space().interval(k);
        ivs.push(Interval::new(lo, hi));
    }
    if let Some(o) = problem.observation_space {
        for k in 0..o.dim() {
            vars.push(Var::new(Slot::Observation, k));
            let (lo, hi) = o.interval(k);
            ivs.push(Interval::new(lo, hi));
        }
    }
    if let Some((te, _)) = theta_box {
        for k in 0..te.dim() {
            vars.push(Var::new(Slot::Param, k));
            let (lo, hi) = te.interval(k);
            ivs.push(Interval::new(lo, hi));
        }
    }
    let domain = VarBox { vars, ivs };

    let projected: Vec<Expr> = p.axes().iter().map(|&a| sym.fe[a].clone()).collect();
    let h = problem.ambiguity.family().hidden_dim();
    let build = |eta: &dyn Fn(usize) -> Expr, theta_s: &dyn Fn(usize) -> Expr| -> Vec<Expr> {
        let to_env = |v: Var| match v.slot {
            Slot::State => Some(Expr::state(p.axes()[v.idx()])),
            Slot::Observation => Some(Expr::observation(f.axes()[v.idx()])),
            Slot::Hidden => Some(eta(v.idx())),
            _ => None,
        };
        let disturbance: Vec<Expr> = sym.family.iter().map(|d| d.substitute(&to_env)).collect();
        sym.fs
            .iter()
            .zip(&projected)
            .map(|(fsk, pe)| {
                let sim = fsk.substitute(&|v: Var| match v.slot {
                    Slot::State => Some(Expr::state(p.axes()[v.idx()])),
                    Slot::Observation => Some(Expr::observation(f.axes()[v.idx()])),
                    Slot::Disturbance => Some(disturbance[v.idx()].clone()),
                    Slot::Param => Some(theta_s(v.idx())),
                    _ => None,
                });
                pe - sim
            })
            .collect()
    };
    let residual_witness = build(&|l| problem.witness[l].clone(), &Expr::param);
    let residual_free_eta = build(&|l| Expr::var(Var::new(Slot::Aux, l)), &Expr::param);
    let residual_free_all =
        build(&|l| Expr::var(Var::new(Slot::Aux, l)), &|i| Expr::var(Var::new(Slot::Aux, h + i)));
    Prepared {
        problem,
        config,
        domain,
        projected,
        residual_witness,
        residual_free_eta,
        residual_free_all,
    }
}

/// Definition 3(b), parameters: `Θ^E ⊆ Θ^S` (the simulator `S(θ^E, N)` must be a member of
/// the simulator family); on failure a state where every member fails is sought.
fn parameters(
    prep: &Prepared<'_>,
    (te, ts): &(AxisBox, AxisBox),
    proved: &mut Vec<String>,
) -> Option<Counterexample> {
    let Some((k, value)) = first_excess(te, ts) else {
        proved.push(format!("(b) Θ^E = {te} ⊆ Θ^S = {ts}"));
        return None;
    };
    let mut theta = te.centre();
    theta[k] = value;
    let mut choices = prep.hidden_choices();
    choices.extend((0..ts.dim()).map(|i| Interval::new(ts.interval(i).0, ts.interval(i).1)));
    // Pin θ^E and look for a state where every simulator member fails.
    let n_theta = te.dim();
    let first_param = prep.domain.vars.len() - n_theta;
    let mut best: Option<(Vec<f64>, Option<Refutation>)> = None;
    for mut pt in prep.candidates(&[]).into_iter().take(64) {
        pt[first_param..].copy_from_slice(&theta);
        let r = prep.refute(&prep.residual_free_all, &pt, choices.clone(), "θ^S ∈ Θ^S and η ∈ H");
        let done = r.is_some();
        if best.is_none() || done {
            best = Some((pt, r));
        }
        if done {
            break;
        }
    }
    let (pt, refutation) = best.expect("at least one candidate");
    let (state, observation, _) = prep.split_point(&pt);
    Some(Counterexample {
        condition: Condition::Parameters,
        state,
        observation,
        theta: Some(theta),
        detail: format!(
            "θ^E_{k} = {value} lies outside the simulator's Θ^S = {ts}: S(θ^E, N) is not \
             a member of the simulator family"
        ),
        refutation,
    })
}

/// E and the residual with the witness are defined on the domain (e.g. no division by a
/// velocity that may vanish), by interval evaluation; the reason when not.
fn well_defined(prep: &Prepared<'_>, fe: &[Expr], proved: &mut Vec<String>) -> Option<String> {
    let env = |v: Var| prep.domain.get(v);
    for (k, c) in fe.iter().enumerate() {
        if let Err(err) = c.eval_interval(&env) {
            return Some(format!("component {k} of f^E: {err}"));
        }
    }
    for (k, r) in prep.residual_witness.iter().enumerate() {
        if let Err(err) = r.eval_interval(&env) {
            return Some(format!("component {k} of f^S(P x, F o, n_η*(P x, F o)): {err}"));
        }
    }
    proved
        .push("f^E and f^S(P x, F o, n_η*) are defined on X × O × Θ (interval evaluation)".into());
    None
}

/// The outcome of the witness-range proof.
struct WitnessRange {
    /// `η*(X × O × Θ) ⊆ H` was proved.
    ok: bool,
    /// Boxes visited.
    boxes: usize,
    /// Centres of boxes where the witness leaves (or may leave) `H`.
    outside_points: Vec<Vec<f64>>,
    /// The hull of the witness over the boxes proved inside, per hidden parameter.
    enclosure: Vec<Option<Interval>>,
}

/// Definition 3(b), witness: `η*(X × O × Θ) ⊆ H` by interval arithmetic with bisection.
fn witness_range(prep: &Prepared<'_>) -> WitnessRange {
    let (problem, config) = (prep.problem, prep.config);
    let hidden = problem.ambiguity.hidden();
    let witness_vars: BTreeSet<Var> = problem.witness.iter().flat_map(|w| w.vars()).collect();
    let mut stack = vec![prep.domain.clone()];
    let mut boxes = 0usize;
    let mut range_ok = true;
    let mut outside_points: Vec<Vec<f64>> = Vec::new();
    let mut enclosure: Vec<Option<Interval>> = vec![None; problem.ambiguity.family().hidden_dim()];
    while let Some(b) = stack.pop() {
        boxes += 1;
        if boxes > config.max_boxes {
            range_ok = false;
            break;
        }
        let env = |v: Var| b.get(v);
        let ivs: Vec<Option<Interval>> =
            problem.witness.iter().map(|w| w.eval_interval(&env).ok()).collect();
        let mut inside = true;
        let mut surely_outside = false;
        for (l, iv) in ivs.iter().enumerate() {
            let (lo, hi) = hidden.interval(l);
            match iv {
                Some(iv) if iv.is_subset_of(Interval::new(lo, hi)) => {}
                Some(iv) => {
                    inside = false;
                    surely_outside |= iv.hi() < lo || iv.lo() > hi;
                }
                None => inside = false,
            }
        }
        if inside {
            for (slot, iv) in enclosure.iter_mut().zip(&ivs) {
                let iv = iv.expect("inside");
                *slot = Some(slot.map_or(iv, |o| o.hull(iv)));
            }
            continue;
        }
        // The range is proved when every leaf of the bisection is inside H: a box that is
        // neither inside nor surely outside is split (its halves decide), and only a box
        // surely outside, or one that cannot be split further, fails the proof.
        if surely_outside {
            range_ok = false;
            outside_points.push(b.centre());
            continue;
        }
        match b.split_widest(&witness_vars) {
            Some((l, r)) if outside_points.len() < 8 => {
                stack.push(l);
                stack.push(r);
            }
            _ => {
                range_ok = false;
                outside_points.push(b.centre());
            }
        }
    }
    WitnessRange { ok: range_ok, boxes, outside_points, enclosure }
}

/// The certificate of a check whose every condition was proved.
fn certificate(
    problem: &InclusionProblem<'_>,
    range: WitnessRange,
    mut proved: Vec<String>,
) -> InclusionCertificate {
    let (e, s) = (problem.concrete, problem.simulator);
    let hidden = problem.ambiguity.hidden();
    proved.push(format!(
        "(b) η*(X × O × Θ) ⊆ H = {hidden} by interval arithmetic ({} boxes), enclosure {}",
        range.boxes,
        range
            .enclosure
            .iter()
            .map(|i| i.map_or("∅".into(), |i| i.to_string()))
            .collect::<Vec<_>>()
            .join(" × ")
    ));
    proved.push(
        "(b) P f^E(x, o; θ) − f^S(P x, F o, n_η*(P x, F o); θ) normalises to the zero polynomial \
         with exact coefficient arithmetic: an identity"
            .into(),
    );
    InclusionCertificate {
        concrete: e.name().to_string(),
        simulator: s.name().to_string(),
        simulator_state_dim: s.dynamics().dims().state,
        state_map: problem.state_map.clone(),
        observation_map: problem.observation_map.clone(),
        hidden: hidden.clone(),
        family: family_fingerprint(&**problem.ambiguity.family()),
        params: e.params().cloned(),
        witness: problem.witness.to_vec(),
        witness_enclosure: range
            .enclosure
            .into_iter()
            .map(|i| i.expect("non-empty domain"))
            .collect(),
        witness_boxes: range.boxes,
        proved,
    }
}

/// When the proof did not go through: a counterexample (refuted over `H` where possible), or
/// the verdict that the check could neither prove nor refute.
fn search_counterexample(
    prep: &Prepared<'_>,
    range: &WitnessRange,
    canonical: &[gmdp_core::expr::Canonical],
    proved: Vec<String>,
) -> Inclusion {
    let mut scored: Vec<(f64, Condition, String, Vec<f64>)> = prep
        .candidates(&range.outside_points)
        .into_iter()
        .filter_map(|pt| prep.violation(&pt).map(|(c, score, d)| (score, c, d, pt)))
        .collect();
    scored.sort_by(|a, b| b.0.total_cmp(&a.0));
    for (_, condition, detail, pt) in scored.iter().take(32) {
        if let Some(refutation) =
            prep.refute(&prep.residual_free_eta, pt, prep.hidden_choices(), "η ∈ H")
        {
            let (state, observation, theta) = prep.split_point(pt);
            return Inclusion::Fails {
                counterexample: Counterexample {
                    condition: *condition,
                    state,
                    observation,
                    theta,
                    detail: detail.clone(),
                    refutation: Some(refutation),
                },
                proved,
            };
        }
    }
    if let Some((_, condition, detail, pt)) = scored.first() {
        let (state, observation, theta) = prep.split_point(pt);
        return Inclusion::Fails {
            counterexample: Counterexample {
                condition: *condition,
                state,
                observation,
                theta,
                detail: format!(
                    "{detail} (the supplied witness fails here; no refutation over H was found)"
                ),
                refutation: None,
            },
            proved,
        };
    }
    let (condition, reason) = if !range.ok {
        (
            Condition::WitnessRange,
            format!("η*(X × O × Θ) ⊆ H was not proved within {} boxes", prep.config.max_boxes),
        )
    } else {
        let forms: Vec<String> = canonical.iter().map(|c| c.poly.to_string()).collect();
        (
            Condition::Dynamics,
            format!(
                "the residual does not normalise to zero ({}; exact arithmetic: {}) and no point with \
                 a non-zero residual was found",
                forms.join(", "),
                canonical.iter().all(|c| c.exact)
            ),
        )
    };
    Inclusion::Unproved { condition, reason, candidate: None, proved }
}

/// Checks `S(N) ⊒ E` (see the module docs). Errors mean the problem is malformed; a
/// relation that does not hold is a verdict.
///
/// The conditions are checked in order, each by its own function: (a) the initial sets, the
/// state spaces, (c) the outputs, (b) the noise laws, the parameters, the maps being
/// defined on the domain, the witness range and the residual identity; the first that fails
/// gives the verdict.
pub fn check_inclusion(
    problem: &InclusionProblem<'_>,
    config: &InclusionConfig,
) -> Result<Inclusion> {
    let sym = well_formed(problem)?;
    let mut proved: Vec<String> = Vec::new();
    let exact_checks: [fn(&InclusionProblem<'_>, &mut Vec<String>) -> Option<Counterexample>; 3] =
        [initial_sets, state_spaces, outputs];
    for check in exact_checks {
        if let Some(counterexample) = check(problem, &mut proved) {
            return fails(counterexample, proved);
        }
    }
    if let Some(counterexample) = noise_laws(problem, &mut proved)? {
        return fails(counterexample, proved);
    }
    let theta_box = parameter_boxes(problem)?;
    let prep = prepare(problem, config, &sym, theta_box.as_ref());
    if let Some(boxes) = &theta_box
        && let Some(counterexample) = parameters(&prep, boxes, &mut proved)
    {
        return fails(counterexample, proved);
    }
    if let Some(reason) = well_defined(&prep, &sym.fe, &mut proved) {
        return Ok(Inclusion::Unproved {
            condition: Condition::WellDefined,
            reason,
            candidate: None,
            proved,
        });
    }
    let range = witness_range(&prep);
    let canonical: Vec<_> = prep.residual_witness.iter().map(Expr::canonical).collect();
    let identity = canonical.iter().all(|c| c.is_proved_zero());
    if range.ok && identity {
        return Ok(Inclusion::Holds(certificate(problem, range, proved)));
    }
    Ok(search_counterexample(&prep, &range, &canonical, proved))
}

#[cfg(test)]
mod tests {
    use super::*;
    use gmdp_core::dynamics::Dims;
    use gmdp_core::{
        Covariance, ExprAdversaryFamily, ExprDynamics, LinearDynamics, TruncatedGaussian,
    };
    use std::sync::Arc;

    /// A toy: E = (angle a, speed v, position s) with s⁺ = s + v cos(a), S = (v, s) with
    /// s⁺ = s + d, adversary d = v cos(η).
    struct Toy {
        env: Gmdp,
        sim: Gmdp,
        set: AmbiguitySet,
        p: Projection,
        f: Projection,
    }

    fn toy(hidden: (f64, f64), env_noise_var: f64) -> Toy {
        let (a, v, s) = (Expr::state(0), Expr::state(1), Expr::state(2));
        let exprs = vec![0.5 * &a, Expr::param(0) * &v, &s + &v * a.cos()];
        let dims = Dims { state: 3, input: 0, observation: 0, disturbance: 0, param: 1 };
        let env_dyn = ExprDynamics::new("toy E", dims, exprs).unwrap();
        let cov = Covariance::from_variances(&[0.01, env_noise_var, 0.1]).unwrap();
        let support = AxisBox::new(vec![-0.1, -1e3, -1e3], vec![0.1, 1e3, 1e3]).unwrap();
        let env = Gmdp::builder(
            "E",
            Arc::new(env_dyn),
            Noise::Truncated(TruncatedGaussian::new(cov, support).unwrap()),
        )
        .state_space(AxisBox::new(vec![-0.2, 0.5, 0.0], vec![0.2, 2.0, 5.0]).unwrap())
        .params(AxisBox::new(vec![0.7], vec![0.9]).unwrap())
        .output(gmdp_core::OutputMap::select(3, &[1, 2]))
        .build()
        .unwrap();
        let mut theta = DMatrix::zeros(2, 2);
        theta[(0, 0)] = 1.0;
        let sim_dyn = LinearDynamics::new(DMatrix::from_row_slice(2, 2, &[0.0, 0.0, 0.0, 1.0]))
            .unwrap()
            .with_param_term(theta)
            .unwrap()
            .with_disturbance(DMatrix::from_row_slice(2, 1, &[0.0, 1.0]))
            .unwrap();
        let sim_cov = Covariance::from_variances(&[0.2, 0.1]).unwrap();
        let sim_support = AxisBox::new(vec![-1e3, -1e3], vec![1e3, 1e3]).unwrap();
        let sim = Gmdp::builder(
            "S",
            Arc::new(sim_dyn),
            Noise::Truncated(TruncatedGaussian::new(sim_cov, sim_support).unwrap()),
        )
        .state_space(AxisBox::new(vec![0.5, 0.0], vec![2.0, 5.0]).unwrap())
        .params(AxisBox::new(vec![0.7], vec![0.9]).unwrap())
        .build()
        .unwrap();
        let family = ExprAdversaryFamily::new(
            "v cos η",
            2,
            0,
            1,
            vec![Expr::state(0) * Expr::hidden(0).cos()],
        )
        .unwrap();
        let set = AmbiguitySet::new(
            Arc::new(family),
            AxisBox::new(vec![hidden.0], vec![hidden.1]).unwrap(),
        )
        .unwrap();
        Toy {
            env,
            sim,
            set,
            p: Projection::new("P", 3, vec![1, 2]).unwrap(),
            f: Projection::identity(0),
        }
    }

    fn run(t: &Toy, witness: &[Expr]) -> Inclusion {
        let problem = InclusionProblem {
            concrete: &t.env,
            observation_space: None,
            simulator: &t.sim,
            ambiguity: &t.set,
            state_map: &t.p,
            observation_map: &t.f,
            witness,
        };
        check_inclusion(&problem, &InclusionConfig { max_boxes: 4096, search_samples: 64, seed: 1 })
            .unwrap()
    }

    fn linear_model(name: &str, a: &[f64], n: usize, var: &[f64]) -> Gmdp {
        let dynamics = LinearDynamics::new(DMatrix::from_row_slice(n, n, a)).unwrap();
        Gmdp::builder(
            name,
            Arc::new(dynamics),
            Noise::Gaussian(Covariance::from_variances(var).unwrap()),
        )
        .state_space(AxisBox::new(vec![-1.0; n], vec![1.0; n]).unwrap())
        .build()
        .unwrap()
    }

    proptest::proptest! {
        #![proptest_config(proptest::test_runner::Config { cases: 32, ..Default::default() })]

        /// The identity map is a behavioural inclusion of any model in itself (with a
        /// trivial adversary), and a perturbed copy is refuted at a state where the means
        /// differ.
        #[test]
        fn identity_is_an_inclusion_and_perturbations_are_refuted(
            n in 1usize..=3,
            a in proptest::collection::vec(-1.0f64..1.0, 9),
            var in proptest::collection::vec(0.1f64..2.0, 3),
            bump in 0.05f64..0.5,
            k in 0usize..9,
        ) {
            let a = &a[..n * n];
            let m = linear_model("M", a, n, &var[..n]);
            let family = ExprAdversaryFamily::new("none", n, 0, 1, vec![]).unwrap();
            let set = AmbiguitySet::new(Arc::new(family), AxisBox::new(vec![0.0], vec![0.0]).unwrap()).unwrap();
            let (p, f) = (Projection::identity(n), Projection::identity(0));
            let witness = [Expr::constant(0.0)];
            let config = InclusionConfig { max_boxes: 256, search_samples: 32, seed: 7 };
            let problem = InclusionProblem {
                concrete: &m, observation_space: None, simulator: &m, ambiguity: &set,
                state_map: &p, observation_map: &f, witness: &witness,
            };
            proptest::prop_assert!(check_inclusion(&problem, &config).unwrap().holds());
            let mut b = a.to_vec();
            b[k % (n * n)] += bump;
            let perturbed = linear_model("M'", &b, n, &var[..n]);
            let problem = InclusionProblem { simulator: &perturbed, ..problem };
            let verdict = check_inclusion(&problem, &config).unwrap();
            let cx = verdict.counterexample().expect("a perturbed copy does not include M");
            proptest::prop_assert_eq!(cx.condition, Condition::Dynamics);
            proptest::prop_assert!(cx.refutation.is_some());
        }
    }

    /// A witness whose natural interval enclosure over the whole domain is wider than H
    /// (the dependency `x² − x²`) while its range is inside: the bisection proves it (a
    /// split box is decided by its halves).
    #[test]
    fn a_witness_range_that_needs_bisection_is_proved() {
        let t = toy((-0.25, 0.25), 0.2);
        let x = Expr::state(0);
        let w = &x + 3.0 * (&x * &x - &x * &x);
        let verdict = run(&t, std::slice::from_ref(&w));
        let cert = verdict.certificate().expect("the bisection proves the range");
        assert!(cert.witness_boxes() > 1, "{} boxes", cert.witness_boxes());
        assert!(cert.witness_enclosure()[0].is_subset_of(Interval::new(-0.25, 0.25)));
        // With H = [−0.19, 0.19] the range (±0.2) is not inside: no proof.
        let t = toy((-0.19, 0.19), 0.2);
        assert!(!run(&t, &[w]).holds());
    }

    #[test]
    fn toy_inclusion_holds_and_fails_with_proofs() {
        let t = toy((-0.2, 0.2), 0.2);
        let verdict = run(&t, &[Expr::state(0)]);
        let cert = verdict.certificate().expect("holds");
        assert!(cert.witness_enclosure()[0].is_subset_of(Interval::new(-0.2, 0.2)));
        // A smaller hidden box: refuted at an angle the adversary cannot produce.
        let t = toy((-0.1, 0.1), 0.2);
        let verdict = run(&t, &[Expr::state(0)]);
        let cx = verdict.counterexample().expect("fails");
        assert_eq!(cx.condition, Condition::WitnessRange);
        assert!(cx.refutation.is_some(), "{cx:?}");
        assert!(cx.state.as_ref().unwrap()[0].abs() > 0.1);
        // A wrong witness on the full box: the residual is non-zero, but other η exist, so
        // the failure has no refutation.
        let t = toy((-0.2, 0.2), 0.2);
        let verdict = run(&t, &[Expr::constant(0.0)]);
        let cx = verdict.counterexample().expect("fails");
        assert_eq!(cx.condition, Condition::Dynamics);
        assert!(cx.refutation.is_none());
        // A different noise law is refuted exactly.
        let t = toy((-0.2, 0.2), 0.3);
        let cx = run(&t, &[Expr::state(0)]).counterexample().cloned().expect("fails");
        assert_eq!(cx.condition, Condition::NoiseLaw);
        assert!(cx.refutation.is_some());
    }
}
