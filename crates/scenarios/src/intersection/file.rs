//! The `kind = "intersection"` template of model files: the paper's case study (agent,
//! single-track environment, simulator, nominal proxy) with every number in the file.
//!
//! The template's `[model]` table holds the noise-reading convention and the tables of
//! `data/intersection.toml` (`tau`, `[model.agent]`, `[model.environment]`,
//! `[model.proxy]`, optionally `[model.paper]`); `[regions]` holds `collision` and `target`
//! over `(v_A, s_A, v_E, s_E)` (`safe` is the proxy domain, implicit); the formula is over
//! `safe`, `collision`, `target`; initial states are proxy points. `[abstraction]`,
//! `[relation]`, `[synthesis]` and `[simulation]` are those of linear files except that the
//! compatible kernels use the reference tolerance 1e-6 and δ is the case study's
//! `δ₁ + δ₂ + δ₃` when computed. `data/intersection-model.toml` is the case study in this
//! form.

use std::collections::BTreeMap;

use serde::Deserialize;
use toml::Spanned;

use abstraction::LabelFaces;
use pipeline::modelfile::ModelFileError;
use pipeline::modelfile::schema::{
    self, Ctx, RawInitial, RawRelation, RawSimulation, RawSynthesis, gridding_word,
    label_faces_word, relation_section, simulation_section, synthesis_section,
};
use pipeline::{DeltaSource, Gridding};
use synth::CellChoice;

use super::gridding::PROPOSITIONS;
use super::params::{
    AgentParams, EnvParams, InitialState, IntersectionParams, PaperNumbers, ProxyParams, Regions,
    SpecParams,
};
use crate::conventions::NoiseReading;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFile {
    format: Spanned<i64>,
    name: Spanned<String>,
    #[serde(default)]
    description: String,
    model: Spanned<RawModel>,
    regions: Spanned<Regions>,
    spec: RawSpec,
    abstraction: Spanned<RawAbstraction>,
    relation: Spanned<RawRelation>,
    #[serde(default)]
    synthesis: RawSynthesis,
    initial_states: Spanned<Vec<Spanned<RawInitial>>>,
    #[serde(default)]
    simulation: RawSimulation,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawModel {
    #[allow(dead_code)]
    kind: String,
    reading: Spanned<String>,
    tau: f64,
    agent: AgentParams,
    environment: EnvParams,
    proxy: ProxyParams,
    paper: Option<PaperNumbers>,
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

/// A validated intersection-template file.
#[derive(Clone, Debug)]
pub struct IntersectionFile {
    /// Where it came from.
    pub origin: String,
    /// Name.
    pub name: String,
    /// Description.
    pub description: String,
    /// The case study's parameters.
    pub params: IntersectionParams,
    /// The noise reading.
    pub reading: NoiseReading,
    /// Cells per proxy axis (v_A, s_A, v_S, s_S).
    pub cells: Vec<usize>,
    /// Gridding mode.
    pub gridding: Gridding,
    /// Label faces.
    pub labels: LabelFaces,
    /// ε.
    pub epsilon: f64,
    /// δ source (`computed`: δ₁ + δ₂ + δ₃ of the case study).
    pub delta: DeltaSource,
    /// Sweep cap.
    pub max_sweeps: usize,
    /// Threshold.
    pub threshold: f64,
    /// Fixed sweep count.
    pub fixed_sweeps: Option<usize>,
    /// Initial-cell rule.
    pub initial_cell: CellChoice,
    /// Monte-Carlo runs.
    pub runs: u64,
    /// Horizon.
    pub horizon: usize,
    /// Seed.
    pub seed: u64,
    /// Lines of the main fields.
    pub field_lines: BTreeMap<String, usize>,
}

fn line_of(text: &str, at: usize) -> usize {
    text[..at.min(text.len())].bytes().filter(|b| *b == b'\n').count() + 1
}

/// Parses and validates an intersection-template file.
pub fn parse(text: &str, origin: &str) -> Result<IntersectionFile, ModelFileError> {
    let raw: RawFile = toml::from_str(text).map_err(|e| {
        ModelFileError::new(
            origin,
            e.span().map(|s| line_of(text, s.start)),
            "toml",
            e.message().trim(),
        )
    })?;
    let err = |span: std::ops::Range<usize>, field: &str, message: String| {
        ModelFileError::new(origin, Some(line_of(text, span.start)), field, message)
    };
    if *raw.format.get_ref() != schema::FORMAT {
        return Err(err(
            raw.format.span(),
            "format",
            format!(
                "unsupported format {} (this build reads format {})",
                raw.format.get_ref(),
                schema::FORMAT
            ),
        ));
    }
    if raw.name.get_ref().trim().is_empty() {
        return Err(err(raw.name.span(), "name", "must not be empty".into()));
    }
    let model_span = raw.model.span();
    let m = raw.model.into_inner();
    let reading = m
        .reading
        .get_ref()
        .parse::<NoiseReading>()
        .map_err(|e| err(m.reading.span(), "model.reading", e))?;
    let spec = SpecParams { formula: raw.spec.formula.get_ref().clone() };
    let spec_span = raw.spec.formula.span();
    let known: Vec<String> = PROPOSITIONS.iter().map(|s| s.to_string()).collect();
    if let Some(bad) = schema::identifiers(&spec.formula).into_iter().find(|id| !known.contains(id))
    {
        return Err(err(
            spec_span.clone(),
            "spec.formula",
            format!(
                "unknown proposition '{bad}' (the intersection template knows {})",
                known.join(", ")
            ),
        ));
    }
    if let Err(e) = synth::Formula::parse(&spec.formula) {
        return Err(err(
            spec_span.clone(),
            "spec.formula",
            format!(
                "'{}' is not an scLTL formula: {} at column {}",
                schema::abbreviate(&spec.formula),
                e.message(),
                e.column()
            ),
        ));
    }
    // The automaton too (bounded: a formula whose automaton exceeds the caps is refused here,
    // not when a synthesis starts).
    if let Err(e) = synth::Dfa::from_formula_text(&spec.formula, &known) {
        let shown = schema::abbreviate(&spec.formula);
        return Err(err(spec_span.clone(), "spec.formula", format!("'{shown}': {e}")));
    }
    let mut initial_states = Vec::new();
    for (i, s) in raw.initial_states.get_ref().iter().enumerate() {
        let st = &s.get_ref().state;
        let v = st.get_ref();
        if v.len() != 4 {
            return Err(err(
                st.span(),
                &format!("initial_states[{i}].state"),
                format!("has {} entries, expected 4 (v_A, s_A, v_E, s_E)", v.len()),
            ));
        }
        initial_states
            .push(InitialState { name: s.get_ref().name.clone(), proxy: [v[0], v[1], v[2], v[3]] });
    }
    let params = IntersectionParams {
        name: raw.name.get_ref().clone(),
        tau: m.tau,
        agent: m.agent,
        environment: m.environment,
        proxy: m.proxy,
        regions: raw.regions.get_ref().clone(),
        spec,
        initial_states,
        paper: m.paper.unwrap_or_else(|| IntersectionParams::builtin().paper),
    };
    params.validate().map_err(|e| {
        // The field's own line: agent, environment, proxy and tau live under [model].
        let field = if e.field.starts_with("regions") || e.field.starts_with("initial_states") {
            e.field.clone()
        } else {
            format!("model.{}", e.field)
        };
        let path: Vec<&str> = field.split('.').map(|k| k.split('[').next().unwrap_or(k)).collect();
        let line =
            schema::line_of_path(text, &path).unwrap_or_else(|| line_of(text, model_span.start));
        ModelFileError::new(origin, Some(line), field, e.message)
    })?;
    for (i, s) in params.initial_states.iter().enumerate() {
        let domain = super::Intersection::new(params.clone(), reading).proxy_state_space();
        if let Some(axis) = domain.first_violation(&s.proxy) {
            return Err(err(
                raw.initial_states.get_ref()[i].get_ref().state.span(),
                &format!("initial_states[{i}].state"),
                format!("coordinate {axis} = {} lies outside the proxy domain", s.proxy[axis]),
            ));
        }
    }
    if params.initial_states.is_empty() {
        return Err(err(raw.initial_states.span(), "initial_states", "no initial state".into()));
    }

    let ab = raw.abstraction.get_ref();
    let cells_v = ab.cells.get_ref();
    if cells_v.len() != 4 {
        return Err(err(
            ab.cells.span(),
            "abstraction.cells",
            format!("has {} entries, expected 4 (v_A, s_A, v_S, s_S)", cells_v.len()),
        ));
    }
    let mut cells = Vec::new();
    for (i, c) in cells_v.iter().enumerate() {
        if *c < 1 || *c > u32::MAX as i64 {
            return Err(err(
                ab.cells.span(),
                &format!("abstraction.cells[{i}]"),
                format!("must be in 1..=4294967295, got {c}"),
            ));
        }
        cells.push(*c as usize);
    }
    let cx = Ctx { text, origin };
    let gridding = gridding_word(&cx, ab.gridding.as_ref())?;
    let labels = label_faces_word(&cx, ab.labels.as_ref())?;
    let rel = raw.relation.get_ref();
    let relation = relation_section(&cx, rel)?;
    let (epsilon, delta) = (relation.epsilon, relation.delta);
    let sy = synthesis_section(&cx, &raw.synthesis)?;
    let (max_sweeps, threshold, fixed_sweeps, initial_cell) =
        (sy.max_sweeps, sy.threshold, sy.fixed_sweeps, sy.initial_cell);
    let si = simulation_section(&cx, &raw.simulation)?;
    let (runs, horizon, seed) = (si.runs, si.horizon, si.seed);
    let mut field_lines = BTreeMap::new();
    field_lines.insert("model".to_string(), line_of(text, model_span.start));
    field_lines.insert("abstraction.cells".to_string(), line_of(text, ab.cells.span().start));
    field_lines.insert("relation.epsilon".to_string(), line_of(text, rel.epsilon.span().start));
    Ok(IntersectionFile {
        origin: origin.to_string(),
        name: raw.name.get_ref().clone(),
        description: raw.description,
        params,
        reading,
        cells,
        gridding,
        labels,
        epsilon,
        delta,
        max_sweeps,
        threshold,
        fixed_sweeps,
        initial_cell,
        runs,
        horizon,
        seed,
        field_lines,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const TEXT: &str = include_str!("../../data/intersection-model.toml");

    #[test]
    fn the_case_study_as_a_model_file_matches_the_parameter_file() {
        let f = parse(TEXT, "intersection-model.toml").unwrap();
        let builtin = IntersectionParams::builtin();
        // Every model number is the parameter file's.
        assert_eq!(format!("{:?}", f.params.agent), format!("{:?}", builtin.agent));
        assert_eq!(format!("{:?}", f.params.environment), format!("{:?}", builtin.environment));
        assert_eq!(format!("{:?}", f.params.regions), format!("{:?}", builtin.regions));
        assert_eq!(f.params.tau, builtin.tau);
        assert_eq!(f.params.spec.formula, builtin.spec.formula);
        assert_eq!(f.params.proxy.n_inputs, builtin.proxy.n_inputs);
        let x0: Vec<[f64; 4]> = f.params.initial_states.iter().map(|s| s.proxy).collect();
        let b0: Vec<[f64; 4]> = builtin.initial_states.iter().map(|s| s.proxy).collect();
        assert_eq!(x0, b0);
        assert_eq!(f.reading, NoiseReading::Variance);
    }

    #[test]
    fn bad_template_inputs_name_the_field() {
        let cases: &[(&str, &str, &str)] = &[
            ("reading = \"variance\"", "reading = \"sigma\"", "model.reading"),
            ("cells = [40, 34, 40, 64]", "cells = [40, 34]", "abstraction.cells"),
            ("formula = \"(safe & !collision) U target\"", "formula = \"G safe\"", "spec.formula"),
            ("formula = \"(safe & !collision) U target\"", "formula = \"goal\"", "spec.formula"),
            ("epsilon = 0.2", "epsilon = -1.0", "relation.epsilon"),
            (
                "state = [2.960, 1.387, 2.296, 0.014]",
                "state = [9.0, 1.387, 2.296, 0.014]",
                "initial_states[0].state",
            ),
            ("theta_nominal = 0.8", "theta_nominal = 0.9", "model.agent.theta_nominal"),
            ("wheelbase = 2.579", "wheelbase = 1e308", "model.environment.wheelbase"),
            ("mass = 1093.0", "mass = 1e-300", "model.environment.mass"),
        ];
        for (from, to, field) in cases {
            assert!(TEXT.contains(from), "test setup: {from}");
            let text = TEXT.replacen(from, to, 1);
            let e = parse(&text, "bad.toml").unwrap_err();
            assert_eq!(e.field, *field, "{to}: {e}");
            // The line is that of the edited field, not of its table.
            let want = text[..text.find(to).unwrap()].matches('\n').count() + 1;
            assert_eq!(e.line, Some(want), "{e}");
        }
    }
}
