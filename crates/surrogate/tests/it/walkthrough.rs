//! Issue 8: the README's "your own system" walk-through, step by step through the binary, on
//! the model file the README shows (`data/my-robot.toml`); and the tutorial scenarios'
//! public keys of issue 6.

use crate::support::{TempDir, json, run, s};

const README: &str = include_str!("../../../../README.md");
const MY_ROBOT: &str = include_str!("../../../scenarios/data/my-robot.toml");

#[test]
fn the_readme_model_file_is_the_shipped_one() {
    // The README shows the file verbatim between ```toml fences after the walk-through title.
    let section =
        README.split("## Your own system in five minutes").nth(1).expect("README section");
    let start = section.find("```toml\n").expect("a toml block") + "```toml\n".len();
    let block = &section[start..start + section[start..].find("```").unwrap()];
    assert_eq!(block.trim(), MY_ROBOT.trim(), "README and data/my-robot.toml differ");
}

#[test]
fn the_walk_through_gives_a_controller_and_a_report() {
    let dir = TempDir::new("walkthrough");
    let model = dir.join("my-robot.toml");
    std::fs::write(&model, MY_ROBOT).unwrap();
    let controller = dir.join("my-robot-controller");
    // 1. check
    let out = run(&["check", "--model", s(&model)]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("OK") && text.contains("gridding relation (exact"), "{text}");
    // 2. synth --save
    let v = json(&run(&["synth", "--model", s(&model), "--save", s(&controller), "--json"]));
    let p = v["p_robust"][0].as_f64().expect("a value at the initial state");
    assert!(p > 0.0 && p < 1.0, "{p}");
    assert_eq!(v["guarantee"], serde_json::json!(true));
    for f in
        ["header.json", "model.toml", "report.md", "p_initial.f64", "value_q0.f64", "policy_q0.u64"]
    {
        assert!(controller.join(f).exists(), "{f} missing");
    }
    let report = std::fs::read_to_string(controller.join("report.md")).unwrap();
    assert!(report.contains("my-robot") && report.contains("p (best cell within ε)"), "{report}");
    // 3. simulate with the saved controller (the folder holds its model file)
    let m = json(&run(&[
        "simulate",
        "--controller",
        &format!("policy:{}", s(&controller)),
        "--runs",
        "300",
        "--json",
    ]));
    assert_eq!(m["runs"], serde_json::json!(300));
    assert_eq!(m["p_robust"], v["p_robust"][0]);
    let (hi, pe) = (m["ci95"][1].as_f64().unwrap(), m["p_empirical"].as_f64().unwrap());
    assert!((0.0..=1.0).contains(&pe));
    // The guarantee, statistically: the empirical interval reaches the lower bound.
    assert!(hi >= p, "empirical {pe} (upper {hi}) below the bound {p}");
    // With the model file given, it must be the same file.
    let other = dir.join("other.toml");
    std::fs::write(&other, MY_ROBOT.replace("runs = 1000", "runs = 999")).unwrap();
    let out = run(&[
        "simulate",
        "--model",
        s(&other),
        "--controller",
        &format!("policy:{}", s(&controller)),
    ]);
    assert_eq!(out.status.code(), Some(2));
}

#[test]
fn tutorial_scenarios_print_the_public_keys() {
    for (name, cells) in [
        ("carpark1d", "401"),
        ("carpark2d", "40,40"),
        ("carpark2d-36", "200,200"),
        ("package-delivery", "240,240"),
    ] {
        for gridding in ["exact", "compatible"] {
            let v = json(&run(&[
                "synth",
                "--scenario",
                name,
                "--gridding",
                gridding,
                "--cells",
                cells,
                "--sweeps",
                "3",
                "--json",
            ]));
            for key in ["delta", "p_robust", "sweeps", "residual"] {
                assert!(!v[key].is_null(), "{name} {gridding}: {key}");
            }
            let d = v["delta"].as_f64().unwrap();
            assert!((0.0..1.0).contains(&d), "{name} {gridding}: δ {d}");
            assert_eq!(v["sweeps"], serde_json::json!(3));
        }
    }
    // carpark2d's tutorial sweep count.
    let v = json(&run(&[
        "synth",
        "--scenario",
        "carpark2d",
        "--cells",
        "40,40",
        "--sweeps",
        "60",
        "--json",
    ]));
    assert_eq!(v["sweeps"], serde_json::json!(60));
    assert_eq!(v["stop_reason"], serde_json::json!("sweep-count"));
}

#[test]
fn the_intersection_template_runs_the_case_study() {
    // The template file gives the same synthesis as the built-in parameters.
    let flags = [
        "--cells",
        "5,6,5,6",
        "--delta",
        "const:0.01",
        // A cell is related to x₀ only within ε (the containing one too): on this coarse grid
        // ε must reach the nearest centre (half a cell diagonal is 0.69).
        "--eps",
        "0.7",
        "--initial",
        "best-in-eps",
        "--json",
    ];
    let file = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/data/intersection-model.toml");
    let a = json(&run(&[&["synth", "--model", file][..], &flags].concat()));
    let b = json(&run(&[&["synth", "--scenario", "intersection"][..], &flags].concat()));
    for key in ["p_robust", "sweeps", "residual", "p_robust_by_initial", "delta_range"] {
        assert_eq!(a[key], b[key], "{key}");
    }
    assert!(a["p_robust"][0].as_f64().is_some());
    // check: the behavioural inclusion and δ₁, δ₂ from the file's model.
    let c = json(&run(&["check", "--model", file, "--cells", "40,34,40,64", "--json"]));
    assert_eq!(c["bi_holds"], serde_json::json!(true));
    assert!(c["delta2_max"].as_f64().unwrap() > 0.0);
    assert_eq!(c["delta3"]["exact"]["verified"], serde_json::json!(true));
}
