//! Tests of the model-file loader: the shipped files load, bad inputs name file, line and field.

use super::*;

const CARPARK2D: &str = include_str!("../../../scenarios/data/carpark2d.toml");

#[test]
fn shipped_model_files_load() {
    for (name, text) in [
        ("carpark1d", include_str!("../../../scenarios/data/carpark1d.toml")),
        ("carpark2d", CARPARK2D),
        ("carpark2d-36", include_str!("../../../scenarios/data/carpark2d-36.toml")),
        ("package-delivery", include_str!("../../../scenarios/data/package-delivery.toml")),
    ] {
        let m = ModelFile::parse(text, name).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(m.name, name);
        assert!(!m.initial_states.is_empty());
    }
    let m = ModelFile::parse(CARPARK2D, "carpark2d").unwrap();
    assert_eq!(m.input_points().len(), 9);
    assert_eq!(m.input_points()[0], vec![-1.0, -1.0]);
    assert_eq!(m.input_points()[1], vec![-1.0, 0.0]);
    assert_eq!(m.proposition_names(), vec!["p1", "p2"]);
    assert_eq!(m.model.noise_cov.std_devs(), vec![1.0, 1.0]);
}

/// `(what, original text, replacement, expected field, expected words in the message)`.
fn bad(original: &str, replacement: &str) -> ModelFileError {
    assert!(CARPARK2D.contains(original), "test setup: '{original}' not in the file");
    let text = CARPARK2D.replacen(original, replacement, 1);
    match ModelFile::parse(&text, "bad.toml") {
        Ok(_) => panic!("'{replacement}' was accepted"),
        Err(e) => e,
    }
}

#[test]
fn bad_inputs_name_the_field_and_line() {
    let cases: &[(&str, &str, &str, &str)] = &[
        ("std_devs = [1.0, 1.0]", "std_devs = [1.0, -1.0]", "model.noise.std_devs", "> 0"),
        ("std_devs = [1.0, 1.0]", "std_devs = [1.0, nan]", "model.noise.std_devs[1]", "finite"),
        ("std_devs = [1.0, 1.0]", "std_devs = [1.0]", "model.noise.std_devs", "expected 2"),
        (
            "std_devs = [1.0, 1.0]",
            "cov = [[1.0, 2.0], [2.0, 1.0]]",
            "model.noise.cov",
            "positive definite",
        ),
        ("std_devs = [1.0, 1.0]", "cov = [[1.0, 0.5], [0.1, 1.0]]", "model.noise.cov", "symmetric"),
        (
            "std_devs = [1.0, 1.0]",
            "std_devs = [1.0, 1.0]\nvariances = [1.0, 1.0]",
            "model.noise",
            "exactly one",
        ),
        ("A = [[0.9, 0.0], [0.0, 0.9]]", "A = [[0.9, 0.0], [0.0, inf]]", "model.A[1][1]", "finite"),
        (
            "A = [[0.9, 0.0], [0.0, 0.9]]",
            "A = [[0.9, 0.0, 0.0], [0.0, 0.9, 0.0]]",
            "model.A",
            "square",
        ),
        ("B = [[0.7, 0.0], [0.0, 0.7]]", "B = [[0.7, 0.0]]", "model.B", "rows"),
        (
            "state_space = [[-10.0, 10.0], [-10.0, 10.0]]",
            "state_space = [[10.0, -10.0], [-10.0, 10.0]]",
            "model.state_space[0]",
            "inverted",
        ),
        (
            "state_space = [[-10.0, 10.0], [-10.0, 10.0]]",
            "state_space = [[1.0, 1.0], [-10.0, 10.0]]",
            "model.state_space[0]",
            "empty",
        ),
        (
            "state_space = [[-10.0, 10.0], [-10.0, 10.0]]",
            "state_space = [[-10.0, 10.0]]",
            "model.state_space",
            "expected 2",
        ),
        (
            "input_space = [[-1.0, 1.0], [-1.0, 1.0]]",
            "input_space = [[1.0, -1.0], [-1.0, 1.0]]",
            "model.input_space[0]",
            "inverted",
        ),
        ("p1 = [[4.0, 10.0], [-4.0, 0.0]]", "p1 = [[4.0, 10.0]]", "regions.p1", "expected 2"),
        (
            "p1 = [[4.0, 10.0], [-4.0, 0.0]]",
            "p1 = [[4.0, 10.0], [0.0, -4.0]]",
            "regions.p1[1]",
            "inverted",
        ),
        (
            "formula = \"!p2 U p1\"",
            "formula = \"!p2 U goal\"",
            "spec.formula",
            "unknown proposition 'goal'",
        ),
        ("formula = \"!p2 U p1\"", "formula = \"\"", "spec.formula", "empty"),
        (
            "inputs_per_axis = [3, 3]",
            "inputs_per_axis = [0, 3]",
            "abstraction.inputs_per_axis[0]",
            "empty",
        ),
        (
            "inputs_per_axis = [3, 3]",
            "inputs_per_axis = [3]",
            "abstraction.inputs_per_axis",
            "expected one per input axis",
        ),
        ("cells = [200, 200]", "cells = [200, 0]", "abstraction.cells[1]", "≥ 1"),
        ("cells = [200, 200]", "cells = [200]", "abstraction.cells", "one per state axis"),
        (
            "gridding = \"compatible\"",
            "gridding = \"magic\"",
            "abstraction.gridding",
            "unknown gridding",
        ),
        ("truncation = 1e-6", "truncation = 2.0", "abstraction.truncation", "(0, 1)"),
        ("epsilon = 1.005", "epsilon = -0.5", "relation.epsilon", "≥ 0"),
        ("delta = \"computed\"", "delta = 1.5", "relation.delta", "[0, 1]"),
        ("state = [-4.0, -5.0]", "state = [-40.0, -5.0]", "initial_states[0].state", "outside"),
        ("state = [-4.0, -5.0]", "state = [-4.0]", "initial_states[0].state", "expected 2"),
        ("threshold = 1e-6", "threshold = 0.0", "synthesis.threshold", "(0, 1)"),
        (
            "initial_cell = \"best-in-eps\"",
            "initial_cell = \"nearest\"",
            "synthesis.initial_cell",
            "unknown",
        ),
        ("kind = \"linear\"", "kind = \"quadratic\"", "model.kind", "unknown model kind"),
        ("format = 1", "format = 7", "format", "unsupported format"),
        ("runs = 1000", "runs = 0", "simulation.runs", "≥ 1"),
    ];
    for (original, replacement, field, words) in cases {
        let e = bad(original, replacement);
        assert_eq!(e.field, *field, "for '{replacement}': {e}");
        assert!(
            e.message.contains(words),
            "for '{replacement}': message '{}' lacks '{words}'",
            e.message
        );
        assert!(e.line.is_some(), "for '{replacement}': no line in {e}");
        assert!(e.to_string().starts_with("bad.toml:"), "{e}");
    }
}

#[test]
fn toml_errors_carry_a_line() {
    // A truncated file.
    let cut = &CARPARK2D[..CARPARK2D.find("[regions]").unwrap() + 4];
    let e = ModelFile::parse(cut, "cut.toml").unwrap_err();
    assert_eq!(e.field, "toml");
    assert!(e.line.is_some(), "{e}");
    // An unknown field.
    let e = ModelFile::parse(&CARPARK2D.replace("[model]\n", "[model]\ncolour = 3\n"), "x.toml")
        .unwrap_err();
    assert!(e.message.contains("colour"), "{e}");
    // A missing section.
    let e =
        ModelFile::parse(&CARPARK2D.replace("[relation]", "[relationship]"), "x.toml").unwrap_err();
    assert_eq!(e.field, "toml", "{e}");
}

#[test]
fn missing_file_is_reported() {
    let e = ModelFile::load(std::path::Path::new("/nonexistent/model.toml")).unwrap_err();
    assert_eq!(e.field, "file");
    assert!(e.to_string().contains("/nonexistent/model.toml"));
}

#[test]
fn hand_dfa_validates_states_and_guards() {
    let text = include_str!("../../../scenarios/data/package-delivery.toml");
    let m = ModelFile::parse(text, "pd").unwrap();
    match &m.spec {
        SpecSource::Dfa(d) => {
            assert_eq!(d.n_states, 3);
            assert_eq!(d.transitions.len(), 3);
        }
        other => panic!("{other:?}"),
    }
    let e = ModelFile::parse(&text.replace("to = 2, when = \"p3\"", "to = 5, when = \"p3\""), "pd")
        .unwrap_err();
    assert!(e.field.ends_with(".to") && e.message.contains("not in 0..3"), "{e}");
    let e = ModelFile::parse(&text.replace("when = \"p3\"", "when = \"p9\""), "pd").unwrap_err();
    assert!(e.message.contains("unknown proposition 'p9'"), "{e}");
}
