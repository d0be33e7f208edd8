//! The raw TOML schema of contract files and its validation (module docs of
//! [`super`]).

use std::collections::{BTreeMap, BTreeSet};
use std::ops::Range;
use std::sync::Arc;

use abstraction::InputGrid;
use gmdp_core::dynamics::Dims;
use gmdp_core::expr::{FUNCTIONS, Slot};
use gmdp_core::{
    AmbiguitySet, AxisBox, Covariance, Expr, ExprAdversaryFamily, ExprDynamics, Gmdp, Interval,
    LinearDynamics, Noise, OutputMap,
};
use nalgebra::{DMatrix, DVector};
use serde::Deserialize;
use toml::Spanned;

use super::{ContractFile, ContractInitial};
use crate::modelfile::schema::{
    Ctx, RawRelation, RawSimulation, RawSynthesis, gridding_word, label_faces_word, region_name,
    relation_section, simulation_section, synthesis_section,
};
use crate::modelfile::{ModelFileError, STD_DEV_RANGE, build_noise};
use crate::surrogate::{CaseNames, SurrogateCase};

/// The format version of contract files.
pub const FORMAT: i64 = 2;

/// The boxes one interval proof of the inclusion may visit unless `adversary.proof_boxes`
/// says otherwise.
pub const DEFAULT_PROOF_BOXES: usize = 4096;

/// The most boxes `adversary.proof_boxes` may ask for.
pub const MAX_PROOF_BOXES: usize = 1 << 20;

/// Whether a text is a contract file (top-level `kind = "contract"`).
pub fn is_contract(text: &str) -> bool {
    let Ok(v) = toml::from_str::<toml::Table>(text) else { return false };
    v.get("kind").and_then(|k| k.as_str()) == Some("contract")
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawContract {
    format: Spanned<i64>,
    kind: Spanned<String>,
    name: Spanned<String>,
    #[serde(default)]
    description: String,
    #[serde(default)]
    constants: BTreeMap<String, Spanned<toml::Value>>,
    agent: Spanned<RawAgent>,
    environment: Spanned<RawEnvironment>,
    simulator: Spanned<RawSimulator>,
    adversary: Spanned<RawAdversary>,
    regions: Spanned<Vec<Spanned<RawRegion>>>,
    spec: Spanned<RawSpec>,
    abstraction: Spanned<RawAbstraction>,
    relation: Spanned<RawRelation>,
    #[serde(default)]
    synthesis: RawSynthesis,
    initial_states: Spanned<Vec<Spanned<RawInitial>>>,
    #[serde(default)]
    simulation: RawSimulation,
}

type RawMatrix = Spanned<Vec<Vec<toml::Value>>>;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawAgent {
    states: Spanned<Vec<String>>,
    inputs: Spanned<Vec<String>>,
    #[serde(rename = "A")]
    a: RawMatrix,
    #[serde(rename = "B")]
    b: RawMatrix,
    state_space: Spanned<Vec<Vec<f64>>>,
    input_space: Spanned<Vec<Vec<f64>>>,
    inputs_per_axis: Spanned<Vec<i64>>,
    noise: Spanned<RawNoise>,
    reduced: Spanned<Vec<String>>,
    params: Option<Spanned<RawParams>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawParams {
    names: Spanned<Vec<String>>,
    #[serde(rename = "box")]
    range: Spanned<Vec<Vec<f64>>>,
    nominal: Spanned<Vec<f64>>,
    terms: Option<Spanned<Vec<Vec<Vec<toml::Value>>>>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawNoise {
    variances: Option<Spanned<Vec<f64>>>,
    std_devs: Option<Spanned<Vec<f64>>>,
    cov: Option<Spanned<Vec<Vec<f64>>>>,
    support: Option<Spanned<Vec<Vec<f64>>>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawEnvironment {
    states: Spanned<Vec<String>>,
    dynamics: Spanned<Vec<Spanned<String>>>,
    state_space: Spanned<Vec<Vec<f64>>>,
    noise: Spanned<RawNoise>,
    params: Option<Spanned<RawParams>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSimulator {
    states: Spanned<Vec<String>>,
    project: Spanned<Vec<String>>,
    #[serde(rename = "A")]
    a: RawMatrix,
    param_terms: Option<Spanned<Vec<Vec<Vec<toml::Value>>>>>,
    #[serde(rename = "E")]
    e: Option<RawMatrix>,
    #[serde(rename = "D")]
    d: Option<RawMatrix>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawAdversary {
    hidden: Spanned<Vec<String>>,
    #[serde(rename = "box")]
    range: Spanned<Vec<Vec<f64>>>,
    family: Spanned<Vec<Spanned<String>>>,
    witness: Spanned<Vec<Spanned<String>>>,
    nominal: Spanned<Vec<f64>>,
    proof_boxes: Option<Spanned<i64>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawRegion {
    name: Spanned<String>,
    #[serde(rename = "box")]
    range: Option<Spanned<Vec<Vec<f64>>>>,
    #[serde(default)]
    domain: bool,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSpec {
    formula: Spanned<String>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawAbstraction {
    cells: Spanned<Vec<i64>>,
    gridding: Option<Spanned<String>>,
    labels: Option<Spanned<String>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawInitial {
    name: String,
    agent: Spanned<Vec<f64>>,
    environment: Spanned<Vec<f64>>,
}

/// What a name stands for in a contract file.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Kind {
    Constant,
    AgentState,
    AgentInput,
    AgentParam,
    EnvState,
    EnvParam,
    SimState,
    Hidden,
}

impl Kind {
    fn describe(self) -> &'static str {
        match self {
            Kind::Constant => "a constant",
            Kind::AgentState => "a state of the agent",
            Kind::AgentInput => "an input of the agent",
            Kind::AgentParam => "a parameter of the agent",
            Kind::EnvState => "a state of the environment",
            Kind::EnvParam => "a parameter of the environment",
            Kind::SimState => "a state of the simulator",
            Kind::Hidden => "a hidden variable of the adversary",
        }
    }
}

/// Every name of the file with its kind and index.
struct Names {
    map: BTreeMap<String, (Kind, usize)>,
    constants: BTreeMap<String, f64>,
}

/// The expression contexts of the file.
#[derive(Clone, Copy)]
enum Where {
    /// Constants and matrix entries: constants only.
    Constant,
    /// E's dynamics and the witness: E's states, the agent's states, E's parameters.
    Environment,
    /// The adversary family: S's states, A_r's states, the hidden variables.
    Adversary,
}

struct Cx<'a> {
    base: Ctx<'a>,
}

impl<'a> Cx<'a> {
    fn err(
        &self,
        span: &Range<usize>,
        field: impl Into<String>,
        msg: impl Into<String>,
    ) -> ModelFileError {
        self.base.err(span, field, msg)
    }

    /// A number or a constant expression.
    fn number(
        &self,
        names: &Names,
        v: &toml::Value,
        span: &Range<usize>,
        field: &str,
    ) -> Result<f64, ModelFileError> {
        let x = match v {
            toml::Value::Float(x) => *x,
            toml::Value::Integer(i) => *i as f64,
            toml::Value::String(s) => {
                let e = self.expr(names, s, span, field, Where::Constant, &[])?;
                e.as_const().unwrap_or_else(|| e.eval(&|_| f64::NAN))
            }
            other => {
                return Err(self.err(
                    span,
                    field,
                    format!("expected a number or a constant expression, got {other}"),
                ));
            }
        };
        self.base.finite(span, field, &[x])?;
        Ok(x)
    }

    fn matrix(
        &self,
        names: &Names,
        m: &[Vec<toml::Value>],
        span: &Range<usize>,
        field: &str,
        rows: usize,
        cols: usize,
    ) -> Result<DMatrix<f64>, ModelFileError> {
        if m.len() != rows {
            return Err(self.err(span, field, format!("has {} rows, expected {rows}", m.len())));
        }
        let mut out = DMatrix::zeros(rows, cols);
        for (i, row) in m.iter().enumerate() {
            if row.len() != cols {
                return Err(self.err(
                    span,
                    format!("{field}[{i}]"),
                    format!("row has {} entries, expected {cols}", row.len()),
                ));
            }
            for (j, v) in row.iter().enumerate() {
                out[(i, j)] = self.number(names, v, span, &format!("{field}[{i}][{j}]"))?;
            }
        }
        Ok(out)
    }

    /// Parses an expression in context `at`; `observed` lists the agent states S observes
    /// (A_r's, for the adversary).
    fn expr(
        &self,
        names: &Names,
        text: &str,
        span: &Range<usize>,
        field: &str,
        at: Where,
        observed: &[usize],
    ) -> Result<Expr, ModelFileError> {
        let resolve = |name: &str| -> Result<Expr, String> {
            if let Some(c) = names.constants.get(name) {
                return Ok(Expr::constant(*c));
            }
            if let Some((Kind::Constant, _)) = names.map.get(name) {
                return Err(format!(
                    "constant '{name}' has no value yet: the constants refer to each other in a cycle"
                ));
            }
            let Some(&(kind, i)) = names.map.get(name) else {
                if FUNCTIONS.iter().any(|(f, _)| *f == name) {
                    return Err(format!("'{name}' is a function: call it as {name}(…)"));
                }
                return Err(format!("unknown variable '{name}'"));
            };
            let allowed = match (at, kind) {
                (Where::Environment, Kind::EnvState) => Some(Expr::state(i)),
                (Where::Environment, Kind::AgentState) => Some(Expr::observation(i)),
                (Where::Environment, Kind::EnvParam) => Some(Expr::param(i)),
                (Where::Adversary, Kind::SimState) => Some(Expr::state(i)),
                (Where::Adversary, Kind::Hidden) => Some(Expr::hidden(i)),
                (Where::Adversary, Kind::AgentState) => {
                    match observed.iter().position(|&a| a == i) {
                        Some(k) => Some(Expr::observation(k)),
                        None => {
                            return Err(format!(
                                "'{name}' is a state of the agent that A_r drops: S observes only A_r's states (agent.reduced)"
                            ));
                        }
                    }
                }
                _ => None,
            };
            allowed.ok_or_else(|| {
                let here = match at {
                    Where::Constant => "a constant expression (constants only)",
                    Where::Environment => {
                        "the environment (its states, the agent's states, its parameters, constants)"
                    }
                    Where::Adversary => {
                        "the simulator's adversary (S's states, A_r's states, hidden variables, constants)"
                    }
                };
                format!("'{name}' is {}, not allowed in {here}", kind.describe())
            })
        };
        Expr::parse(text, &resolve).map_err(|e| {
            self.err(
                span,
                field,
                format!("'{}': column {}: {}", abbreviate(text), e.column, e.message),
            )
        })
    }
}

fn abbreviate(text: &str) -> String {
    crate::modelfile::schema::abbreviate(text)
}

fn toml_error(text: &str, origin: &str, e: toml::de::Error) -> ModelFileError {
    let line = e
        .span()
        .map(|s| text[..s.start.min(text.len())].bytes().filter(|b| *b == b'\n').count() + 1);
    ModelFileError {
        file: origin.to_string(),
        line,
        field: "toml".into(),
        message: e.message().trim().to_string(),
    }
}

/// A noise law of dimension `dim` from `variances`, `std_devs` or `cov` (exactly one) and
/// an optional `support`.
fn noise_of(
    cx: &Cx<'_>,
    raw: &Spanned<RawNoise>,
    field: &str,
    dim: usize,
    allow_support: bool,
) -> Result<Noise, ModelFileError> {
    let span = raw.span();
    let n = raw.get_ref();
    let given = [n.variances.is_some(), n.std_devs.is_some(), n.cov.is_some()];
    if given.iter().filter(|g| **g).count() != 1 {
        return Err(cx.err(
            &span,
            field,
            "give exactly one of variances, std_devs or cov (the covariance convention is named, never guessed)",
        ));
    }
    let cov = if let Some(v) = &n.variances {
        check_len(cx, &v.span(), &format!("{field}.variances"), v.get_ref().len(), dim)?;
        cx.base.finite(&v.span(), &format!("{field}.variances"), v.get_ref())?;
        Covariance::from_variances(v.get_ref())
            .map_err(|e| cx.err(&v.span(), format!("{field}.variances"), e.to_string()))?
    } else if let Some(v) = &n.std_devs {
        check_len(cx, &v.span(), &format!("{field}.std_devs"), v.get_ref().len(), dim)?;
        cx.base.finite(&v.span(), &format!("{field}.std_devs"), v.get_ref())?;
        for (i, s) in v.get_ref().iter().enumerate() {
            if *s > 0.0 && !(STD_DEV_RANGE.0 <= *s && *s <= STD_DEV_RANGE.1) {
                return Err(cx.err(
                    &v.span(),
                    format!("{field}.std_devs[{i}]"),
                    format!("{s:e} is outside [{:e}, {:e}]", STD_DEV_RANGE.0, STD_DEV_RANGE.1),
                ));
            }
        }
        Covariance::from_std_devs(v.get_ref())
            .map_err(|e| cx.err(&v.span(), format!("{field}.std_devs"), e.to_string()))?
    } else {
        let m = n.cov.as_ref().expect("one of the three");
        let mat = cx.base.matrix(m, &format!("{field}.cov"), Some(dim), Some(dim))?;
        Covariance::from_matrix(mat)
            .map_err(|e| cx.err(&m.span(), format!("{field}.cov"), e.to_string()))?
    };
    let support = match &n.support {
        None => None,
        Some(s) if allow_support => {
            Some(cx.base.boxes(s, &format!("{field}.support"), dim, true)?)
        }
        Some(s) => {
            return Err(cx.err(
                &s.span(),
                format!("{field}.support"),
                "the agent's noise is Gaussian (its reduced form is gridded): no truncation",
            ));
        }
    };
    build_noise(cov, support).map_err(|e| cx.err(&span, field, e))
}

fn check_len(
    cx: &Cx<'_>,
    span: &Range<usize>,
    field: &str,
    got: usize,
    want: usize,
) -> Result<(), ModelFileError> {
    if got != want {
        return Err(cx.err(span, field, format!("has {got} entries, expected {want}")));
    }
    Ok(())
}

/// Declares `list` of `kind`: identifiers, unique across the file, not functions.
fn declare(
    cx: &Cx<'_>,
    names: &mut Names,
    list: &Spanned<Vec<String>>,
    field: &str,
    kind: Kind,
) -> Result<(), ModelFileError> {
    let span = list.span();
    if list.get_ref().is_empty() {
        return Err(cx.err(&span, field, "is empty"));
    }
    for (i, n) in list.get_ref().iter().enumerate() {
        declare_one(cx, names, n, &span, &format!("{field}[{i}]"), kind, i)?;
    }
    Ok(())
}

fn declare_one(
    cx: &Cx<'_>,
    names: &mut Names,
    n: &str,
    span: &Range<usize>,
    field: &str,
    kind: Kind,
    index: usize,
) -> Result<(), ModelFileError> {
    let ok = n.chars().next().is_some_and(|c| c.is_ascii_alphabetic() || c == '_')
        && n.chars().all(|c| c.is_ascii_alphanumeric() || c == '_');
    if !ok {
        return Err(cx.err(
            span,
            field,
            format!("'{n}': a name is ASCII letters, digits and _, starting with a letter or _"),
        ));
    }
    if FUNCTIONS.iter().any(|(f, _)| *f == n) {
        return Err(cx.err(span, field, format!("'{n}' is a function of the expression language")));
    }
    if let Some((k, _)) = names.map.get(n) {
        return Err(cx.err(span, field, format!("'{n}' is already {}", k.describe())));
    }
    names.map.insert(n.to_string(), (kind, index));
    Ok(())
}

/// The constants, resolved in dependency order (a cycle or an unknown name is an error).
fn constants(
    cx: &Cx<'_>,
    names: &mut Names,
    raw: &BTreeMap<String, Spanned<toml::Value>>,
) -> Result<(), ModelFileError> {
    for (name, v) in raw {
        declare_one(cx, names, name, &v.span(), &format!("constants.{name}"), Kind::Constant, 0)?;
    }
    let mut pending: Vec<&String> = raw.keys().collect();
    while !pending.is_empty() {
        let mut progress = false;
        let mut last_err = None;
        let mut still = Vec::new();
        for name in pending {
            let v = &raw[name];
            let field = format!("constants.{name}");
            match cx.number(names, v.get_ref(), &v.span(), &field) {
                Ok(x) => {
                    names.constants.insert(name.clone(), x);
                    progress = true;
                }
                Err(e) => {
                    last_err = Some(e);
                    still.push(name);
                }
            }
        }
        if !progress {
            return Err(last_err.expect("a pending constant failed"));
        }
        pending = still;
    }
    Ok(())
}

struct Params {
    names: Vec<String>,
    range: Option<AxisBox>,
    nominal: Vec<f64>,
    terms: Option<(Vec<Vec<Vec<toml::Value>>>, Range<usize>)>,
}

fn params_section(
    cx: &Cx<'_>,
    raw: Option<&Spanned<RawParams>>,
    field: &str,
) -> Result<Params, ModelFileError> {
    let Some(p) = raw else {
        return Ok(Params { names: vec![], range: None, nominal: vec![], terms: None });
    };
    let p = p.get_ref();
    let n = p.names.get_ref().len();
    let range = cx.base.boxes(&p.range, &format!("{field}.box"), n, false)?;
    check_len(cx, &p.nominal.span(), &format!("{field}.nominal"), p.nominal.get_ref().len(), n)?;
    cx.base.finite(&p.nominal.span(), &format!("{field}.nominal"), p.nominal.get_ref())?;
    for (i, v) in p.nominal.get_ref().iter().enumerate() {
        let (lo, hi) = range.interval(i);
        if !(lo <= *v && *v <= hi) {
            return Err(cx.err(
                &p.nominal.span(),
                format!("{field}.nominal[{i}]"),
                format!("θ̂ = {v} lies outside Θ = [{lo}, {hi}]"),
            ));
        }
    }
    Ok(Params {
        names: p.names.get_ref().clone(),
        range: Some(range),
        nominal: p.nominal.get_ref().clone(),
        terms: p.terms.as_ref().map(|t| (t.get_ref().clone(), t.span())),
    })
}

fn axis_of(
    cx: &Cx<'_>,
    list: &[String],
    name: &str,
    span: &Range<usize>,
    field: &str,
    what: &str,
) -> Result<usize, ModelFileError> {
    list.iter().position(|s| s == name).ok_or_else(|| {
        cx.err(span, field, format!("'{name}' is not {what} (known: {})", list.join(", ")))
    })
}

/// Interval enclosures of every variable of an expression context.
fn enclosure<'a>(
    boxes: &'a [(Slot, &'a AxisBox)],
) -> impl Fn(gmdp_core::expr::Var) -> Interval + 'a {
    move |v| {
        let b = boxes.iter().find(|(s, _)| *s == v.slot).map(|(_, b)| *b);
        match b {
            Some(b) if v.idx() < b.dim() => {
                let (lo, hi) = b.interval(v.idx());
                Interval::new(lo, hi)
            }
            _ => Interval::new(f64::NEG_INFINITY, f64::INFINITY),
        }
    }
}

/// The expression is defined (and finite-bounded) everywhere on the boxes.
fn defined_on(
    cx: &Cx<'_>,
    e: &Expr,
    span: &Range<usize>,
    field: &str,
    boxes: &[(Slot, &AxisBox)],
    over: &str,
) -> Result<(), ModelFileError> {
    match e.eval_interval(&enclosure(boxes)) {
        Ok(_) => Ok(()),
        Err(d) => Err(cx.err(span, field, format!("{d} over {over} (interval arithmetic)"))),
    }
}

/// Parses and validates a contract file.
pub(super) fn parse(text: &str, origin: &str) -> Result<ContractFile, ModelFileError> {
    let raw: RawContract = toml::from_str(text).map_err(|e| toml_error(text, origin, e))?;
    let cx = Cx { base: Ctx { text, origin } };
    if *raw.format.get_ref() != FORMAT {
        return Err(cx.err(
            &raw.format.span(),
            "format",
            format!(
                "unsupported format {} for a contract file (this build reads format {FORMAT})",
                raw.format.get_ref()
            ),
        ));
    }
    if raw.kind.get_ref() != "contract" {
        return Err(cx.err(
            &raw.kind.span(),
            "kind",
            format!(
                "'{}': a format-2 file is a contract file (kind = \"contract\")",
                raw.kind.get_ref()
            ),
        ));
    }
    let mut names = Names { map: BTreeMap::new(), constants: BTreeMap::new() };
    // Every name is declared before any expression is read, so that a name used in the
    // wrong place is named with its kind (not as unknown).
    for (list, field, kind) in [
        (&raw.agent.get_ref().states, "agent.states", Kind::AgentState),
        (&raw.agent.get_ref().inputs, "agent.inputs", Kind::AgentInput),
        (&raw.environment.get_ref().states, "environment.states", Kind::EnvState),
        (&raw.simulator.get_ref().states, "simulator.states", Kind::SimState),
        (&raw.adversary.get_ref().hidden, "adversary.hidden", Kind::Hidden),
    ] {
        declare(&cx, &mut names, list, field, kind)?;
    }
    for (p, field, kind) in [
        (raw.agent.get_ref().params.as_ref(), "agent.params.names", Kind::AgentParam),
        (raw.environment.get_ref().params.as_ref(), "environment.params.names", Kind::EnvParam),
    ] {
        if let Some(p) = p {
            declare(&cx, &mut names, &p.get_ref().names, field, kind)?;
        }
    }
    constants(&cx, &mut names, &raw.constants)?;

    // ---- the agent A and A_r
    let ag = raw.agent.get_ref();
    let n_a = ag.states.get_ref().len();
    let n_u = ag.inputs.get_ref().len();
    let a0 = cx.matrix(&names, ag.a.get_ref(), &ag.a.span(), "agent.A", n_a, n_a)?;
    let b = cx.matrix(&names, ag.b.get_ref(), &ag.b.span(), "agent.B", n_a, n_u)?;
    let xa = cx.base.boxes(&ag.state_space, "agent.state_space", n_a, true)?;
    let ua = cx.base.boxes(&ag.input_space, "agent.input_space", n_u, false)?;
    check_len(
        &cx,
        &ag.inputs_per_axis.span(),
        "agent.inputs_per_axis",
        ag.inputs_per_axis.get_ref().len(),
        n_u,
    )?;
    let mut per_axis = Vec::new();
    for (i, &k) in ag.inputs_per_axis.get_ref().iter().enumerate() {
        if !(1..=1000).contains(&k) {
            return Err(cx.err(
                &ag.inputs_per_axis.span(),
                format!("agent.inputs_per_axis[{i}]"),
                format!("must lie in 1..=1000, got {k}"),
            ));
        }
        per_axis.push(k as usize);
    }
    let agent_noise = noise_of(&cx, &ag.noise, "agent.noise", n_a, false)?;
    let pa = params_section(&cx, ag.params.as_ref(), "agent.params")?;
    let mut agent_terms = Vec::new();
    match (&pa.terms, pa.names.len()) {
        (None, 0) => {}
        (None, k) => {
            return Err(cx.err(
                &raw.agent.span(),
                "agent.params.terms",
                format!("{k} parameter(s) need {k} term matrices A_k (A(θ) = A + Σ θ_k A_k)"),
            ));
        }
        (Some((t, span)), k) => {
            if t.len() != k {
                return Err(cx.err(
                    span,
                    "agent.params.terms",
                    format!("has {} matrices, expected {k} (one per parameter)", t.len()),
                ));
            }
            for (i, m) in t.iter().enumerate() {
                agent_terms.push(cx.matrix(
                    &names,
                    m,
                    span,
                    &format!("agent.params.terms[{i}]"),
                    n_a,
                    n_a,
                )?);
            }
        }
    }
    let reduced_span = ag.reduced.span();
    let mut f_axes = Vec::new();
    for (i, n) in ag.reduced.get_ref().iter().enumerate() {
        let a = axis_of(
            &cx,
            ag.states.get_ref(),
            n,
            &reduced_span,
            &format!("agent.reduced[{i}]"),
            "a state of the agent",
        )?;
        if f_axes.contains(&a) {
            return Err(cx.err(
                &reduced_span,
                format!("agent.reduced[{i}]"),
                format!("'{n}' is listed twice"),
            ));
        }
        f_axes.push(a);
    }
    if f_axes.is_empty() {
        return Err(cx.err(&reduced_span, "agent.reduced", "A_r keeps no state"));
    }
    let core = |span: &Range<usize>, field: &str| {
        let field = field.to_string();
        let span = span.clone();
        let cx = &cx;
        move |e: gmdp_core::CoreError| cx.err(&span, field.clone(), e.to_string())
    };
    let mut dynamics = LinearDynamics::new(a0.clone()).map_err(core(&ag.a.span(), "agent.A"))?;
    for t in &agent_terms {
        dynamics = dynamics
            .with_param_term(t.clone())
            .map_err(core(&raw.agent.span(), "agent.params.terms"))?;
    }
    let dynamics = dynamics.with_input(b.clone()).map_err(core(&ag.b.span(), "agent.B"))?;
    let mut builder = Gmdp::builder("A", Arc::new(dynamics), agent_noise.clone())
        .state_space(xa.clone())
        .input_space(ua.clone())
        .output(OutputMap::select(n_a, &f_axes));
    if let Some(r) = &pa.range {
        builder = builder.params(r.clone());
    }
    let agent = builder.build().map_err(core(&raw.agent.span(), "agent"))?;
    let n_r = f_axes.len();
    let restrict = |m: &DMatrix<f64>| DMatrix::from_fn(n_r, n_r, |i, j| m[(f_axes[i], f_axes[j])]);
    let mut red = LinearDynamics::new(restrict(&a0)).map_err(core(&ag.a.span(), "agent.A"))?;
    for t in &agent_terms {
        red = red
            .with_param_term(restrict(t))
            .map_err(core(&raw.agent.span(), "agent.params.terms"))?;
    }
    let b_r = DMatrix::from_fn(n_r, n_u, |i, j| b[(f_axes[i], j)]);
    let red = red.with_input(b_r.clone()).map_err(core(&ag.b.span(), "agent.B"))?;
    let Noise::Gaussian(agent_cov) = &agent_noise else { unreachable!("no support allowed") };
    let red_cov = agent_cov.marginal(&f_axes);
    let xr_pairs: Vec<(f64, f64)> = f_axes.iter().map(|&a| xa.interval(a)).collect();
    let xr = AxisBox::from_intervals("reduced agent state space", &xr_pairs)
        .map_err(core(&ag.state_space.span(), "agent.state_space"))?;
    let mut builder = Gmdp::builder("A_r", Arc::new(red), Noise::Gaussian(red_cov.clone()))
        .state_space(xr.clone())
        .input_space(ua.clone());
    if let Some(r) = &pa.range {
        builder = builder.params(r.clone());
    }
    let reduced_agent = builder.build().map_err(core(&raw.agent.span(), "agent.reduced"))?;
    let agent_map = relations::Projection::new("agent.reduced", n_a, f_axes.clone())
        .map_err(|e| cx.err(&reduced_span, "agent.reduced", e.to_string()))?;

    // ---- the environment E
    let en = raw.environment.get_ref();
    let n_e = en.states.get_ref().len();
    let xe = cx.base.boxes(&en.state_space, "environment.state_space", n_e, true)?;
    let env_noise = noise_of(&cx, &en.noise, "environment.noise", n_e, true)?;
    let pe = params_section(&cx, en.params.as_ref(), "environment.params")?;
    if let Some((_, span)) = &pe.terms {
        return Err(cx.err(
            span,
            "environment.params.terms",
            "E's parameters enter through its expressions; terms are for linear models",
        ));
    }
    let n_pe = pe.names.len();
    check_len(&cx, &en.dynamics.span(), "environment.dynamics", en.dynamics.get_ref().len(), n_e)?;
    let theta_e =
        pe.range.clone().unwrap_or_else(|| AxisBox::new(vec![], vec![]).expect("empty box"));
    let env_boxes = [(Slot::State, &xe), (Slot::Observation, &xa), (Slot::Param, &theta_e)];
    let mut env_exprs = Vec::with_capacity(n_e);
    for (i, t) in en.dynamics.get_ref().iter().enumerate() {
        let field = format!("environment.dynamics[{i}]");
        let e = cx.expr(&names, t.get_ref(), &t.span(), &field, Where::Environment, &[])?;
        defined_on(&cx, &e, &t.span(), &field, &env_boxes, "X^E × X^A × Θ^E")?;
        env_exprs.push(e);
    }
    let dims = Dims { state: n_e, input: 0, observation: n_a, disturbance: 0, param: n_pe };
    let env_dyn = ExprDynamics::new("E", dims, env_exprs)
        .map_err(core(&en.dynamics.span(), "environment.dynamics"))?;

    // ---- the simulator S and P
    let si = raw.simulator.get_ref();
    let n_s = si.states.get_ref().len();
    check_len(&cx, &si.project.span(), "simulator.project", si.project.get_ref().len(), n_s)?;
    let mut p_axes = Vec::new();
    for (i, n) in si.project.get_ref().iter().enumerate() {
        let a = axis_of(
            &cx,
            en.states.get_ref(),
            n,
            &si.project.span(),
            &format!("simulator.project[{i}]"),
            "a state of the environment",
        )?;
        if p_axes.contains(&a) {
            return Err(cx.err(
                &si.project.span(),
                format!("simulator.project[{i}]"),
                format!("'{n}' is listed twice"),
            ));
        }
        p_axes.push(a);
    }
    let environment = {
        let mut b = Gmdp::builder("E", Arc::new(env_dyn), env_noise.clone())
            .state_space(xe.clone())
            .output(OutputMap::select(n_e, &p_axes));
        if let Some(r) = &pe.range {
            b = b.params(r.clone());
        }
        b.build().map_err(core(&raw.environment.span(), "environment"))?
    };
    let a_s = cx.matrix(&names, si.a.get_ref(), &si.a.span(), "simulator.A", n_s, n_s)?;
    let mut sim_terms = Vec::new();
    match &si.param_terms {
        Some(t) => {
            if t.get_ref().len() != n_pe {
                return Err(cx.err(
                    &t.span(),
                    "simulator.param_terms",
                    format!(
                        "has {} matrices, expected {n_pe} (one per parameter of E, which S shares)",
                        t.get_ref().len()
                    ),
                ));
            }
            for (i, m) in t.get_ref().iter().enumerate() {
                sim_terms.push(cx.matrix(
                    &names,
                    m,
                    &t.span(),
                    &format!("simulator.param_terms[{i}]"),
                    n_s,
                    n_s,
                )?);
            }
        }
        None => sim_terms.extend((0..n_pe).map(|_| DMatrix::zeros(n_s, n_s))),
    }
    let e_s = match &si.e {
        Some(m) => cx.matrix(&names, m.get_ref(), &m.span(), "simulator.E", n_s, n_r)?,
        None => DMatrix::zeros(n_s, n_r),
    };
    let d_s = match &si.d {
        Some(m) => cx.matrix(&names, m.get_ref(), &m.span(), "simulator.D", n_s, n_s)?,
        None => DMatrix::identity(n_s, n_s),
    };
    let mut sdyn = LinearDynamics::new(a_s.clone()).map_err(core(&si.a.span(), "simulator.A"))?;
    for t in &sim_terms {
        sdyn = sdyn
            .with_param_term(t.clone())
            .map_err(core(&raw.simulator.span(), "simulator.param_terms"))?;
    }
    let sdyn = sdyn
        .with_observation(e_s.clone())
        .map_err(core(&raw.simulator.span(), "simulator.E"))?
        .with_disturbance(d_s.clone())
        .map_err(core(&raw.simulator.span(), "simulator.D"))?;
    let sim_noise = env_noise.marginal(&p_axes).ok_or_else(|| {
        cx.err(
            &si.project.span(),
            "simulator.project",
            "the marginal of E's noise on P is not available",
        )
    })?;
    let xs_pairs: Vec<(f64, f64)> = p_axes.iter().map(|&a| xe.interval(a)).collect();
    let xs = AxisBox::from_intervals("simulator state space", &xs_pairs)
        .map_err(core(&si.project.span(), "simulator.project"))?;
    let simulator = {
        let mut b =
            Gmdp::builder("S", Arc::new(sdyn.clone()), sim_noise.clone()).state_space(xs.clone());
        if let Some(r) = &pe.range {
            b = b.params(r.clone());
        }
        b.build().map_err(core(&raw.simulator.span(), "simulator"))?
    };
    let state_map = relations::Projection::new("simulator.project", n_e, p_axes.clone())
        .map_err(|e| cx.err(&si.project.span(), "simulator.project", e.to_string()))?;

    // ---- the adversary
    let ad = raw.adversary.get_ref();
    let n_h = ad.hidden.get_ref().len();
    let h = cx.base.boxes(&ad.range, "adversary.box", n_h, false)?;
    check_len(&cx, &ad.family.span(), "adversary.family", ad.family.get_ref().len(), n_s)?;
    let adv_boxes = [(Slot::State, &xs), (Slot::Observation, &xr), (Slot::Hidden, &h)];
    let mut family_exprs = Vec::with_capacity(n_s);
    for (i, t) in ad.family.get_ref().iter().enumerate() {
        let field = format!("adversary.family[{i}]");
        let e = cx.expr(&names, t.get_ref(), &t.span(), &field, Where::Adversary, &f_axes)?;
        defined_on(&cx, &e, &t.span(), &field, &adv_boxes, "X^S × X^{A_r} × H")?;
        family_exprs.push(e);
    }
    check_len(&cx, &ad.witness.span(), "adversary.witness", ad.witness.get_ref().len(), n_h)?;
    let mut witness = Vec::with_capacity(n_h);
    for (i, t) in ad.witness.get_ref().iter().enumerate() {
        let field = format!("adversary.witness[{i}]");
        let e = cx.expr(&names, t.get_ref(), &t.span(), &field, Where::Environment, &[])?;
        defined_on(&cx, &e, &t.span(), &field, &env_boxes, "X^E × X^A × Θ^E")?;
        witness.push(e);
    }
    check_len(&cx, &ad.nominal.span(), "adversary.nominal", ad.nominal.get_ref().len(), n_h)?;
    cx.base.finite(&ad.nominal.span(), "adversary.nominal", ad.nominal.get_ref())?;
    for (i, v) in ad.nominal.get_ref().iter().enumerate() {
        let (lo, hi) = h.interval(i);
        if !(lo <= *v && *v <= hi) {
            return Err(cx.err(
                &ad.nominal.span(),
                format!("adversary.nominal[{i}]"),
                format!("η̂ = {v} lies outside H = [{lo}, {hi}]"),
            ));
        }
    }
    let eta_hat = ad.nominal.get_ref().clone();
    let proof_boxes = match &ad.proof_boxes {
        None => DEFAULT_PROOF_BOXES,
        Some(v) => {
            let n = *v.get_ref();
            if !(1..=MAX_PROOF_BOXES as i64).contains(&n) {
                return Err(cx.err(
                    &v.span(),
                    "adversary.proof_boxes",
                    format!("must lie in 1..={MAX_PROOF_BOXES}, got {n}"),
                ));
            }
            n as usize
        }
    };
    let family = Arc::new(
        ExprAdversaryFamily::new(
            format!("{} adversary", raw.name.get_ref()),
            n_s,
            n_r,
            n_h,
            family_exprs.clone(),
        )
        .map_err(core(&ad.family.span(), "adversary.family"))?,
    );
    let ambiguity = AmbiguitySet::new(family.clone(), h.clone())
        .map_err(core(&ad.range.span(), "adversary.box"))?;

    // ---- the nominal proxy (A_r × S)(θ̂, n̂): n̂ = n_η̂ must be affine in (x^S, o^S)
    let (j_x, j_o, c0) =
        affine_nominal(&cx, &family_exprs, &eta_hat, n_s, n_r, &ad.nominal.span())?;
    let n_p = n_r + n_s;
    let ar_hat = reduced_agent_matrix(&reduced_agent, &pa.nominal);
    let as_hat = sdyn.state_matrix(&pe.nominal);
    let dj_x = &d_s * &j_x;
    let dj_o = &d_s * &j_o;
    let dc = &d_s * &c0;
    let mut a_p = DMatrix::zeros(n_p, n_p);
    for i in 0..n_r {
        for j in 0..n_r {
            a_p[(i, j)] = ar_hat[(i, j)];
        }
    }
    for i in 0..n_s {
        for j in 0..n_r {
            a_p[(n_r + i, j)] = e_s[(i, j)] + dj_o[(i, j)];
        }
        for j in 0..n_s {
            a_p[(n_r + i, n_r + j)] = as_hat[(i, j)] + dj_x[(i, j)];
        }
    }
    let mut b_p = DMatrix::zeros(n_p, n_u);
    for i in 0..n_r {
        for j in 0..n_u {
            b_p[(i, j)] = b_r[(i, j)];
        }
    }
    let mut pdyn =
        LinearDynamics::new(a_p).map_err(core(&raw.simulator.span(), "the nominal proxy"))?;
    pdyn = pdyn.with_input(b_p).map_err(core(&raw.simulator.span(), "the nominal proxy"))?;
    if dc.iter().any(|v| *v != 0.0) {
        let mut off = DVector::zeros(n_p);
        for i in 0..n_s {
            off[n_r + i] = dc[i];
        }
        pdyn = pdyn.with_offset(off).map_err(core(&raw.simulator.span(), "the nominal proxy"))?;
    }
    let sim_cov = match &sim_noise {
        Noise::Gaussian(c) => c.clone(),
        Noise::Truncated(t) => t.cov().clone(),
        _ => {
            return Err(cx.err(
                &en.noise.span(),
                "environment.noise",
                "S's noise must be a (truncated) Gaussian",
            ));
        }
    };
    let mut pc = DMatrix::zeros(n_p, n_p);
    for i in 0..n_r {
        for j in 0..n_r {
            pc[(i, j)] = red_cov.matrix()[(i, j)];
        }
    }
    for i in 0..n_s {
        for j in 0..n_s {
            pc[(n_r + i, n_r + j)] = sim_cov.matrix()[(i, j)];
        }
    }
    let proxy_cov =
        Covariance::from_matrix(pc).map_err(core(&raw.agent.span(), "the proxy's noise"))?;
    let mut xp_pairs = xr_pairs.clone();
    xp_pairs.extend(xs_pairs.iter().copied());
    let xp = AxisBox::from_intervals("proxy state space", &xp_pairs)
        .map_err(core(&raw.simulator.span(), "the proxy's state space"))?;
    let proxy_nominal = Gmdp::builder("(A_r×S)(θ̂,n̂)", Arc::new(pdyn), Noise::Gaussian(proxy_cov))
        .state_space(xp.clone())
        .input_space(ua.clone())
        .build()
        .map_err(core(&raw.simulator.span(), "the nominal proxy"))?;
    let inputs = input_grid(&ua, &per_axis)
        .map_err(|e| cx.err(&ag.inputs_per_axis.span(), "agent.inputs_per_axis", e))?;

    // ---- regions, spec, settings, initial states
    let mut regions = Vec::new();
    let mut domain_regions = Vec::new();
    let mut seen = BTreeSet::new();
    for (i, r) in raw.regions.get_ref().iter().enumerate() {
        let span = r.span();
        let r = r.get_ref();
        let name = r.name.get_ref();
        let field = format!("regions[{i}]");
        region_name(name).map_err(|why| cx.err(&r.name.span(), format!("{field}.name"), why))?;
        if !seen.insert(name.clone()) {
            return Err(cx.err(
                &r.name.span(),
                format!("{field}.name"),
                format!("region '{name}' is defined twice"),
            ));
        }
        let b = match (&r.range, r.domain) {
            (Some(b), false) => cx.base.boxes(b, &format!("{field}.box"), n_p, false)?,
            (None, true) => xp.clone(),
            _ => {
                return Err(cx.err(
                    &span,
                    &field,
                    "give either box = [[lo, hi], …] over the proxy state or domain = true",
                ));
            }
        };
        if r.domain {
            domain_regions.push(regions.len());
        }
        regions.push((name.clone(), b));
    }
    if regions.is_empty() {
        return Err(cx.err(
            &raw.regions.span(),
            "regions",
            "no region: the formula needs propositions",
        ));
    }
    let formula = raw.spec.get_ref().formula.get_ref().clone();
    let props: Vec<String> = regions.iter().map(|(n, _)| n.clone()).collect();
    let dfa = synth::Dfa::from_formula_text(&formula, &props).map_err(|e| {
        cx.err(
            &raw.spec.get_ref().formula.span(),
            "spec.formula",
            format!("'{}': {e}", abbreviate(&formula)),
        )
    })?;
    // The relations are proved on X^A × X^E only (δ₁ over A's box, the witness range and E's
    // well-definedness for observations in X^A): an undecided run must not continue once the
    // proxy leaves its domain. The formula must therefore fail (or be already satisfied) on
    // every letter without the domain region, from every reachable undecided state.
    if domain_regions.is_empty() {
        return Err(cx.err(
            &raw.regions.span(),
            "regions",
            "no region with domain = true: the formula must fail when the proxy leaves its domain, where the relations are proved (add [[regions]] name = \"safe\" domain = true and keep it in the formula)",
        ));
    }
    if let Some(q) = leaves_domain_undecided(&dfa, &domain_regions) {
        return Err(cx.err(
            &raw.spec.get_ref().formula.span(),
            "spec.formula",
            format!(
                "'{}': from DFA state {q} a letter without '{}' leaves the specification undecided; the relations are proved on the proxy's domain only, so the formula must fail there (write it as ({} & …) U …)",
                abbreviate(&formula),
                regions[domain_regions[0]].0,
                regions[domain_regions[0]].0
            ),
        ));
    }
    let abs = raw.abstraction.get_ref();
    check_len(&cx, &abs.cells.span(), "abstraction.cells", abs.cells.get_ref().len(), n_p)?;
    let mut cells = Vec::new();
    for (i, c) in abs.cells.get_ref().iter().enumerate() {
        if *c < 1 {
            return Err(cx.err(
                &abs.cells.span(),
                format!("abstraction.cells[{i}]"),
                format!("must be ≥ 1, got {c}"),
            ));
        }
        cells.push(*c as usize);
    }
    let gridding = gridding_word(&cx.base, abs.gridding.as_ref())?;
    let labels = label_faces_word(&cx.base, abs.labels.as_ref())?;
    let relation = relation_section(&cx.base, raw.relation.get_ref())?;
    let synthesis = synthesis_section(&cx.base, &raw.synthesis)?;
    let simulation = simulation_section(&cx.base, &raw.simulation)?;
    let mut initial_states = Vec::new();
    for (i, s) in raw.initial_states.get_ref().iter().enumerate() {
        let s = s.get_ref();
        check_len(
            &cx,
            &s.agent.span(),
            &format!("initial_states[{i}].agent"),
            s.agent.get_ref().len(),
            n_a,
        )?;
        cx.base.finite(
            &s.agent.span(),
            &format!("initial_states[{i}].agent"),
            s.agent.get_ref(),
        )?;
        check_len(
            &cx,
            &s.environment.span(),
            &format!("initial_states[{i}].environment"),
            s.environment.get_ref().len(),
            n_e,
        )?;
        cx.base.finite(
            &s.environment.span(),
            &format!("initial_states[{i}].environment"),
            s.environment.get_ref(),
        )?;
        for (part, values, b) in
            [("agent", s.agent.get_ref(), &xa), ("environment", s.environment.get_ref(), &xe)]
        {
            for (k, v) in values.iter().enumerate() {
                let (lo, hi) = b.interval(k);
                if !(lo <= *v && *v <= hi) {
                    let span = if part == "agent" { s.agent.span() } else { s.environment.span() };
                    return Err(cx.err(
                        &span,
                        format!("initial_states[{i}].{part}[{k}]"),
                        format!(
                            "{v} lies outside the {part}'s state box [{lo}, {hi}]: the relations are proved on X^A × X^E only"
                        ),
                    ));
                }
            }
        }
        initial_states.push(ContractInitial {
            name: s.name.clone(),
            agent: s.agent.get_ref().clone(),
            environment: s.environment.get_ref().clone(),
        });
    }
    if initial_states.is_empty() {
        return Err(cx.err(&raw.initial_states.span(), "initial_states", "no initial state"));
    }
    let mut theta_nominal = pa.nominal.clone();
    theta_nominal.extend_from_slice(&pe.nominal);
    let mut param_names = pa.names.clone();
    param_names.extend(pe.names.iter().cloned());
    let case = SurrogateCase {
        name: raw.name.get_ref().clone(),
        agent,
        reduced_agent,
        agent_map,
        environment,
        simulator,
        state_map,
        family,
        ambiguity,
        witness,
        nominal_hidden: eta_hat,
        proof_boxes,
        theta_nominal,
        proxy_nominal,
        inputs,
        regions,
        formula,
        names: CaseNames {
            agent: ag.states.get_ref().clone(),
            inputs: ag.inputs.get_ref().clone(),
            environment: en.states.get_ref().clone(),
            simulator: si.states.get_ref().clone(),
            hidden: ad.hidden.get_ref().clone(),
            params: param_names,
        },
        fingerprint: crate::saved::fingerprint(text.as_bytes()),
    };
    Ok(ContractFile {
        origin: origin.to_string(),
        text: text.to_string(),
        name: raw.name.get_ref().clone(),
        description: raw.description.clone(),
        case,
        cells,
        gridding,
        labels,
        relation,
        synthesis,
        initial_states,
        simulation,
    })
}

/// `A_r(θ̂)` of the reduced agent.
fn reduced_agent_matrix(reduced: &Gmdp, theta: &[f64]) -> DMatrix<f64> {
    reduced.dynamics().as_linear().expect("A_r is linear").state_matrix(theta)
}

/// The affine form of `n̂ = n_η̂`: `n̂(x, o) = J_x x + J_o o + c`, after proving symbolically
/// that every component has degree ≤ 1 in the states and observations.
fn affine_nominal(
    cx: &Cx<'_>,
    family: &[Expr],
    eta_hat: &[f64],
    n_s: usize,
    n_r: usize,
    span: &Range<usize>,
) -> Result<(DMatrix<f64>, DMatrix<f64>, DVector<f64>), ModelFileError> {
    let mut j_x = DMatrix::zeros(n_s, n_s);
    let mut j_o = DMatrix::zeros(n_s, n_r);
    let mut c = DVector::zeros(n_s);
    for (i, e) in family.iter().enumerate() {
        let nominal = e.substitute(&|v| match v.slot {
            Slot::Hidden => Some(Expr::constant(eta_hat[v.idx()])),
            _ => None,
        });
        let canon = nominal.canonical();
        for (m, _) in canon.poly.terms() {
            let mut degree = 0;
            for (atom, exp) in m.factors() {
                match atom {
                    gmdp_core::expr::Atom::Var(_) => degree += exp,
                    other => {
                        let constant = match other {
                            gmdp_core::expr::Atom::Recip(p)
                            | gmdp_core::expr::Atom::Cos(p)
                            | gmdp_core::expr::Atom::Sin(p)
                            | gmdp_core::expr::Atom::Fun(_, p) => p.vars().is_empty(),
                            gmdp_core::expr::Atom::Fun2(_, p, q) => {
                                p.vars().is_empty() && q.vars().is_empty()
                            }
                            gmdp_core::expr::Atom::Var(_) => false,
                        };
                        if !constant {
                            degree += 2;
                        }
                    }
                }
            }
            if degree > 1 {
                return Err(cx.err(
                    span,
                    format!("adversary.nominal (family[{i}])"),
                    "the nominal adversary n̂ = n_η̂ is not affine in S's states and A_r's states: the nominal proxy must be linear to be gridded (choose η̂ so that the nonlinear part vanishes, or move it into η)",
                ));
            }
        }
        let at = |x: &[f64], o: &[f64]| {
            nominal.eval(&|v| match v.slot {
                Slot::State => x[v.idx()],
                Slot::Observation => o[v.idx()],
                _ => f64::NAN,
            })
        };
        let zx = vec![0.0; n_s];
        let zo = vec![0.0; n_r];
        let base = at(&zx, &zo);
        c[i] = base;
        for j in 0..n_s {
            let mut x = zx.clone();
            x[j] = 1.0;
            j_x[(i, j)] = at(&x, &zo) - base;
        }
        for j in 0..n_r {
            let mut o = zo.clone();
            o[j] = 1.0;
            j_o[(i, j)] = at(&zx, &o) - base;
        }
        if !(c[i].is_finite()
            && j_x.iter().all(|v| v.is_finite())
            && j_o.iter().all(|v| v.is_finite()))
        {
            return Err(cx.err(
                span,
                format!("adversary.nominal (family[{i}])"),
                "the nominal adversary is not finite at 0",
            ));
        }
    }
    Ok((j_x, j_o, c))
}

/// The gridded inputs: `per_axis[i]` points over each input interval, endpoints included
/// (one point: the midpoint), as a product grid (last axis fastest).
fn input_grid(u: &AxisBox, per_axis: &[usize]) -> Result<InputGrid, String> {
    let axes: Vec<Vec<f64>> = per_axis
        .iter()
        .enumerate()
        .map(|(i, &n)| {
            let (lo, hi) = u.interval(i);
            if n == 1 {
                vec![0.5 * (lo + hi)]
            } else {
                (0..n).map(|k| lo + (hi - lo) * k as f64 / (n - 1) as f64).collect()
            }
        })
        .collect();
    let total: usize = axes.iter().map(Vec::len).product();
    if total > 10_000 {
        return Err(format!("{total} gridded inputs; at most 10000"));
    }
    let mut points = Vec::with_capacity(total);
    let mut idx = vec![0usize; axes.len()];
    for _ in 0..total {
        points.push(idx.iter().enumerate().map(|(a, &k)| axes[a][k]).collect::<Vec<f64>>());
        for a in (0..axes.len()).rev() {
            idx[a] += 1;
            if idx[a] < axes[a].len() {
                break;
            }
            idx[a] = 0;
        }
    }
    InputGrid::from_points(u.dim(), points).map_err(|e| e.to_string())
}

/// The first reachable undecided DFA state from which a letter without every domain region
/// leads to a state that is neither a sink nor accepting (`None`: the formula fails, or is
/// already satisfied, whenever the proxy leaves its domain).
fn leaves_domain_undecided(dfa: &synth::Dfa, domain_bits: &[usize]) -> Option<usize> {
    use synth::StateKind;
    let mut seen = vec![false; dfa.n_states()];
    let mut stack = vec![dfa.initial()];
    seen[dfa.initial().index()] = true;
    while let Some(q) = stack.pop() {
        if dfa.kind(q) != StateKind::Active {
            continue;
        }
        for a in 0..dfa.n_letters() {
            let letter = a as gmdp_core::Letter;
            let next = dfa.next(q, letter);
            let in_domain = domain_bits.iter().all(|&b| letter & (1 << b) != 0);
            if !in_domain && dfa.kind(next) == StateKind::Active {
                return Some(q.index());
            }
            if !seen[next.index()] {
                seen[next.index()] = true;
                stack.push(next);
            }
        }
    }
    None
}
