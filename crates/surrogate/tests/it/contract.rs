//! Issue 16 through the binary: contract files (`synth`, `simulate`, a saved controller, the
//! public JSON keys) and situational awareness (`aware`, Theorem 3).

use crate::support::{TempDir, json, run, s};

const CAR: &str = include_str!("../../../scenarios/data/car-following.toml");
const SMALL: &str = "cells = [160, 320]";

/// The car-following file on a 160 × 320 grid (fast), written into `dir`.
fn small_car(dir: &TempDir, name: &str) -> std::path::PathBuf {
    let text = CAR.replacen("cells = [240, 640]", SMALL, 1);
    assert_ne!(text, CAR);
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

#[test]
fn a_contract_file_synthesises_saves_and_simulates_with_a_guarantee() {
    let dir = TempDir::new("contract");
    let f = small_car(&dir, "car.toml");
    let ctrl = dir.join("ctrl");
    let v = json(&run(&["synth", "--model", s(&f), "--save", s(&ctrl), "--json"]));
    assert_eq!(v["guarantee"], true, "{v}");
    assert_eq!(v["kind"], "contract");
    assert_eq!(v["inclusion"]["holds"], true);
    assert_eq!(v["inclusion"]["witness"][0], "v_L");
    for key in ["theorem1", "delta1_max", "delta2_max", "delta3", "delta_max", "epsilon"] {
        assert!(!v["contract"][key].is_null(), "contract.{key} missing in {v}");
    }
    let p = v["p_robust"][0].as_f64().unwrap();
    assert!(p > 0.1, "bound {p}");
    assert_eq!(v["initial_states"][0]["proxy"].as_array().unwrap().len(), 2);
    // The saved controller simulates the concrete A × E; p_bounded is at least the bound.
    let m = json(&run(&[
        "simulate",
        "--model",
        s(&f),
        "--controller",
        &format!("policy:{}", s(&ctrl)),
        "--runs",
        "300",
        "--json",
    ]));
    let row = &m["initial_states"][0];
    assert!(row["p_bounded"].as_f64().unwrap() >= p, "{row} below {p}");
    // `--controller synth` (the default) reports the bound beside the statistics.
    let m = json(&run(&["simulate", "--model", s(&f), "--runs", "300", "--json"]));
    let row = &m["initial_states"][0];
    assert_eq!(row["p_robust"].as_f64(), Some(p));
    assert_eq!(row["bound_holds"], true, "{row}");
    assert_eq!(m["guarantee"], true);
    // Without the folder's model: a contract controller needs its file.
    let out = run(&["simulate", "--controller", &format!("policy:{}", s(&ctrl)), "--runs", "3"]);
    assert_eq!(out.status.code(), Some(2));
    // A hand-set δ, or δ₂ in a norm that is not Theorem 2's for this covariance, is NOT A
    // GUARANTEE.
    let v = json(&run(&["synth", "--model", s(&f), "--delta", "const:0", "--json"]));
    assert_eq!(v["guarantee"], false);
    let v = json(&run(&["synth", "--model", s(&f), "--delta2-norm", "euclidean", "--json"]));
    assert_eq!(v["guarantee"], false, "{v}");
    assert!(v["not_a_guarantee"].to_string().contains("euclidean"), "{v}");
}

#[test]
fn aware_combines_the_situations_bounds() {
    let dir = TempDir::new("aware");
    small_car(&dir, "a.toml");
    let b = CAR.replacen("cells = [240, 640]", "cells = [120, 400]", 1);
    std::fs::write(dir.join("b.toml"), b).unwrap();
    let sa = dir.join("sa.toml");
    std::fs::write(
        &sa,
        "format = 2\nkind = \"situations\"\nname = \"t\"\n\
         [[situations]]\nname = \"fine\"\nmodel = \"a.toml\"\nprobability = 0.6\n\
         [[situations]]\nname = \"coarse\"\nmodel = \"b.toml\"\nprobability = 0.3\n",
    )
    .unwrap();
    let v = json(&run(&["aware", "--file", s(&sa), "--runs", "100", "--json"]));
    let rows = v["situations"].as_array().unwrap();
    assert_eq!(rows.len(), 2);
    let p: Vec<f64> = rows.iter().map(|r| r["p_robust"].as_f64().unwrap()).collect();
    let star = v["p_star"].as_f64().unwrap();
    let exact = 0.6 * p[0] + 0.3 * p[1];
    assert!(star <= exact && star >= exact - 1e-12, "p* {star} vs {exact}");
    assert!(p[0] > p[1], "the finer grid gives the larger bound: {p:?}");
    assert_eq!(v["guarantee"], true);
    for r in rows {
        assert!(r["monte_carlo"]["p_bounded"].as_f64().unwrap() >= r["p_robust"].as_f64().unwrap());
    }
}
