//! What the subcommands on contract files (`kind = "contract"`, docs/model-files.md) share:
//! the inclusion's verdict in words and JSON, Theorem 1's composition, the choice of initial
//! states. `synth::contract`, `check::contract` and `simulate::contract` run the surrogate
//! chain of [`pipeline::surrogate`]; `aware` (Theorem 3) combines several situations.
//!
//! Every run first proves the behavioural inclusion `S(N) ⊒ E`: a refuted or unproved
//! inclusion is the user's input (exit 2) with one line naming the file, the condition, the
//! state of E (by name), the observation and θ where it fails, and what fails there.
//!
//! JSON keys of `synth` (public, besides those of the intersection's `synth`): `inclusion`
//! (`holds`, `witness`, `witness_enclosure`, `hidden`, `proved`), `contract` (`theorem1`,
//! `delta1_max`, `delta2_max`, `delta3`, `delta_max`, `epsilon`), `initial_states[].x0`
//! (the state of `A × E`) and `.proxy` (its proxy point).

use pipeline::contract::ContractFile;
use pipeline::surrogate::SurrogateCase;
use relations::{Counterexample, Inclusion};
use serde_json::{Value, json};

use crate::common::bad_input;

/// The one-line refusal of a failed inclusion: the file, the line of its `[adversary]`
/// table, and the counterexample.
pub fn inclusion_failure(file: &ContractFile, verdict: &Inclusion) -> Option<String> {
    let case = &file.case;
    let at = match file.text.lines().position(|l| l.trim_start().starts_with("[adversary]")) {
        Some(i) => format!("{}:{}", file.origin, i + 1),
        None => file.origin.clone(),
    };
    match verdict {
        Inclusion::Holds { .. } => None,
        Inclusion::Fails { counterexample, .. } => {
            Some(format!("{at}: adversary: {}", describe_counterexample(case, counterexample)))
        }
        Inclusion::Unproved { reason, .. } => Some(format!(
            "{at}: adversary: the behavioural inclusion S(N) ⊒ E is not proved: {reason}"
        )),
    }
}

fn named(names: &[String], v: &[f64]) -> String {
    v.iter()
        .enumerate()
        .map(|(i, x)| format!("{} = {x:.6}", names.get(i).map_or("?", String::as_str)))
        .collect::<Vec<_>>()
        .join(", ")
}

/// A counterexample in words, with E's state, the observation and θ by name.
pub fn describe_counterexample(case: &SurrogateCase, cx: &Counterexample) -> String {
    let mut where_ = Vec::new();
    if let Some(x) = &cx.state {
        where_.push(format!("x^E: {}", named(&case.names.environment, x)));
    }
    if let Some(o) = &cx.observation {
        where_.push(format!("o = x^A: {}", named(&case.names.agent, o)));
    }
    if let Some(t) = &cx.theta {
        let n_pa = case.agent.param_dim();
        where_.push(format!(
            "θ^E: {}",
            named(&case.names.params[n_pa.min(case.names.params.len())..], t)
        ));
    }
    if let (Some(x), Some(o)) = (&cx.state, &cx.observation) {
        let theta = cx.theta.clone().unwrap_or_default();
        let eta: Vec<f64> = case
            .witness
            .iter()
            .map(|w| {
                w.eval(&|v| match v.slot {
                    gmdp_core::expr::Slot::State => x.get(v.idx()).copied().unwrap_or(f64::NAN),
                    gmdp_core::expr::Slot::Observation => {
                        o.get(v.idx()).copied().unwrap_or(f64::NAN)
                    }
                    gmdp_core::expr::Slot::Param => theta.get(v.idx()).copied().unwrap_or(f64::NAN),
                    _ => f64::NAN,
                })
            })
            .collect();
        where_.push(format!("η* = ({})", named(&case.names.hidden, &eta)));
    }
    let refuted = match &cx.refutation {
        Some(r) => format!(" — refuted for every η ∈ H: {}", r.statement),
        None => " — the witness fails there (no member of N was shown to work either)".into(),
    };
    format!(
        "the behavioural inclusion S(N) ⊒ E fails: {} at {}: {}{refuted}",
        cx.condition,
        if where_.is_empty() { "the models' sets".to_string() } else { where_.join("; ") },
        cx.detail
    )
}

pub fn counterexample_json(case: &SurrogateCase, cx: &Counterexample) -> Value {
    json!({
        "condition": cx.condition.to_string(),
        "state": cx.state,
        "observation": cx.observation,
        "theta": cx.theta,
        "detail": cx.detail,
        "refuted": cx.refutation.is_some(),
        "refutation": cx.refutation.as_ref().map(|r| r.statement.clone()),
        "message": describe_counterexample(case, cx),
    })
}

/// The `inclusion` JSON of a proved inclusion.
pub fn inclusion_json(case: &SurrogateCase, verdict: &Inclusion) -> Value {
    match verdict.certificate() {
        Some(c) => json!({
            "holds": true,
            "witness": c.witness().iter().map(|w| w.render(&|v| case.env_var_name(v))).collect::<Vec<_>>(),
            "witness_enclosure": c.witness_enclosure().iter().map(|i| [i.lo(), i.hi()]).collect::<Vec<_>>(),
            "hidden": (0..c.hidden().dim()).map(|i| { let (a, b) = c.hidden().interval(i); [a, b] }).collect::<Vec<_>>(),
            "hidden_names": case.names.hidden,
            "proved": c.proved(),
        }),
        None => match verdict.counterexample() {
            Some(cx) => json!({ "holds": false, "counterexample": counterexample_json(case, cx) }),
            None => json!({ "holds": false }),
        },
    }
}

/// Proves `S(N) ⊒ E` or refuses the file (exit 2).
pub(crate) fn proved_inclusion(file: &ContractFile) -> anyhow::Result<Inclusion> {
    let verdict = file.case.check_inclusion()?;
    if let Some(line) = inclusion_failure(file, &verdict) {
        return Err(bad_input(line));
    }
    Ok(verdict)
}

/// Theorem 1 on the case: the certificate with Proposition 1's antecedent.
pub(crate) fn theorem1(
    case: &SurrogateCase,
    verdict: &Inclusion,
) -> Result<agc::ProxyContract, String> {
    let certificate = verdict.certificate().ok_or("the inclusion is not proved")?.clone();
    let mor = case.agent_reduction().map_err(|e| e.to_string())?;
    let antecedent =
        relations::UniformSsr::from_agent_reduction(&mor, &case.simulator, &case.ambiguity)
            .map_err(|e| e.to_string())?;
    agc::ProxyContract::new(certificate, antecedent).map_err(|e| e.to_string())
}

/// The initial states `--x0` selects: `all`, a 1-based index or a name.
pub fn select_x0(file: &ContractFile, text: Option<&str>) -> anyhow::Result<Vec<usize>> {
    let n = file.initial_states.len();
    match text {
        None | Some("all") => Ok((0..n).collect()),
        Some(t) => {
            if let Ok(k) = t.parse::<usize>() {
                return match k.checked_sub(1) {
                    Some(i) if i < n => Ok(vec![i]),
                    _ => Err(bad_input(format!(
                        "--x0: initial state {k} does not exist (the file has 1..={n})"
                    ))),
                };
            }
            file.initial_states.iter().position(|s| s.name == t).map(|i| vec![i]).ok_or_else(|| {
                let names: Vec<&str> =
                    file.initial_states.iter().map(|s| s.name.as_str()).collect();
                bad_input(format!(
                    "--x0: '{t}' is neither all, an index nor a name ({})",
                    names.join(", ")
                ))
            })
        }
    }
}

/// The reason a δ₂ norm voids the guarantee: it is not Theorem 2's bound for the proxy's
/// noise covariance `cov` (only the Mahalanobis norm is in general).
pub(crate) fn delta2_norm_void(
    norm: relations::DeltaNorm,
    cov: &gmdp_core::Covariance,
) -> Option<String> {
    (!norm.is_sound_for(cov)).then(|| {
        format!(
            "δ₂ with the {} norm is not Theorem 2's bound for this noise covariance (use --delta2-norm mahalanobis)",
            norm.as_str()
        )
    })
}
