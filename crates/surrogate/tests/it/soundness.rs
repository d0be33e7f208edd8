//! The robust domain makes the bound a bound: a model where the old interior-face labels
//! report more than the continuous model's true probability, and the sound default does not.
//!
//! `x⁺ = 0.5 x + 1.2 + w`, `w ~ N(0, 0.05²)`, on `X = [0, 2]`; `F target` with
//! `target = [1.7, 2]` (its upper face is the domain's) and leaving `X` a failure. From
//! `x₀ = 1.5` the next mean is 1.95, one standard deviation below the face `x = 2`. The grid
//! has 100 cells (h = 0.02); the gridding relation at ε = 0.025 needs no noise shift
//! (`|0.5 e + β| ≤ 0.0225 ≤ ε`), so δ₃ ≈ 0 and nothing pays for the labels.
//!
//! The true probability is computed independently in closed form: the first step lands in
//! the target with `Φ(1) − Φ(−5)`, and below it with `Φ(−5)` (an upper bound on what later
//! steps can add). With interior faces the abstraction counts the cells next to `x = 2` as
//! surely inside the domain and the target, although the concrete state related to them may
//! lie beyond it: its bound exceeds the truth by about 0.02. With every face shrunk by the
//! relation's reach it stays below.

use crate::support::{TempDir, json, run, s};

const MODEL: &str = r#"format = 1
name = "boundary-overshoot"
description = "a contracting scalar system whose target touches the domain boundary"

[model]
kind = "linear"
A = [[0.5]]
B = [[0.0]]
offset = [1.2]
state_space = [[0.0, 2.0]]
input_space = [[-1.0, 1.0]]

[model.noise]
std_devs = [0.05]

[regions]
target = [[1.7, 2.0]]

[spec]
formula = "F target"

[abstraction]
cells = [100]
inputs_per_axis = [1]
gridding = "exact"
truncation = 1e-14
LABELS

[relation]
epsilon = 0.025
delta = "computed"

[synthesis]
threshold = 1e-10
initial_cell = "best-in-eps"

[[initial_states]]
name = "x0"
state = [1.5]

[simulation]
runs = 20000
horizon = 50
seed = 3
"#;

/// `[lower, upper]` of the true probability from `x₀ = 1.5` (see the module docs).
fn truth() -> (f64, f64) {
    let phi = gmdp_core::normal::std_normal_cdf;
    let first = phi(1.0) - phi(-5.0);
    (first, first + phi(-5.0))
}

fn synth(dir: &TempDir, labels: &str) -> serde_json::Value {
    let path = dir.join(&format!("model-{labels}.toml"));
    std::fs::write(&path, MODEL.replace("LABELS", &format!("labels = \"{labels}\""))).unwrap();
    json(&run(&["synth", "--model", s(&path), "--json"]))
}

#[test]
fn interior_labels_overstate_the_true_probability_and_the_default_does_not() {
    let dir = TempDir::new("soundness-boundary");
    let (lo, hi) = truth();
    let sound = synth(&dir, "all-faces");
    let interior = synth(&dir, "interior");
    // δ₃ is 0 by construction up to the solver (it finds r ≈ 4·10⁻⁶): far below the gap.
    assert!(sound["delta"].as_f64().unwrap() < 1e-5, "δ₃ ≈ 0 by construction: {sound}");
    let p_sound = sound["p_robust"][0].as_f64().unwrap();
    let p_interior = interior["p_robust"][0].as_f64().unwrap();
    assert_eq!(sound["guarantee"], true, "{sound}");
    assert_eq!(interior["guarantee"], false, "{interior}");
    assert!(
        interior["not_a_guarantee"]
            .as_array()
            .unwrap()
            .iter()
            .any(|r| r.as_str().unwrap().contains("interior faces")),
        "{interior}"
    );
    assert!(p_sound <= lo, "the sound bound {p_sound} exceeds the truth [{lo}, {hi}]");
    assert!(
        p_interior > hi + 0.01,
        "the interior bound {p_interior} does not exceed the truth [{lo}, {hi}]: the test lost its point"
    );
    // The domain's faces moved by the relation's reach (≤ ε).
    let reach = sound["label_reach"][0].as_f64().unwrap();
    assert!(reach > 0.0 && reach <= 0.025 * (1.0 + 1e-9), "{reach}");
}

#[test]
fn monte_carlo_of_the_refined_controller_agrees_with_the_truth() {
    let dir = TempDir::new("soundness-mc");
    let path = dir.join("model.toml");
    std::fs::write(&path, MODEL.replace("LABELS", "")).unwrap();
    let mc = json(&run(&["simulate", "--model", s(&path), "--json"]));
    let (lo, hi) = truth();
    let ci = &mc["ci95_bounded"];
    let (a, b) = (ci[0].as_f64().unwrap(), ci[1].as_f64().unwrap());
    assert!(a <= hi && lo <= b, "Monte Carlo [{a}, {b}] misses the truth [{lo}, {hi}]: {mc}");
    let p = mc["p_robust"].as_f64().unwrap();
    assert!(p <= b, "bound {p} above the Monte-Carlo interval [{a}, {b}]");
    assert_eq!(mc["guarantee"], true, "{mc}");
}

/// docs/soundness.md §8, "Single precision": `--precision f32` on a small intersection grid
/// reports bounds on the safe side of f64's (lower ≤, upper ≥, within 10⁻³), says so in the
/// JSON key `precision`, keeps the guarantee, estimates less memory, and its saved
/// controller loads and simulates.
#[test]
fn f32_intersection_is_below_f64() {
    let tmp = TempDir::new("f32-intersection");
    let dir = tmp.join("f32");
    let synth = |precision: &str, save: Option<&str>| {
        let mut args = vec![
            "synth",
            "--scenario",
            "intersection",
            "--cells",
            "20,17,20,32",
            "--sweeps",
            "8",
            "--upper-bound",
            "--precision",
            precision,
            "--json",
        ];
        if let Some(d) = save {
            args.extend_from_slice(&["--save", d]);
        }
        json(&run(&args))
    };
    let v64 = synth("f64", None);
    let v32 = synth("f32", Some(s(&dir)));
    assert_eq!(v64["precision"], serde_json::json!("f64"), "{v64}");
    assert_eq!(v32["precision"], serde_json::json!("f32"), "{v32}");
    assert_eq!(v32["guarantee"], v64["guarantee"], "{v32}");
    assert!(v32["memory_bytes"].as_u64() < v64["memory_bytes"].as_u64());
    for k in 0..2 {
        let (l64, l32) = (v64["p_robust"][k].as_f64(), v32["p_robust"][k].as_f64());
        let (u64_, u32_) = (v64["p_upper"][k].as_f64(), v32["p_upper"][k].as_f64());
        if let (Some(a), Some(b)) = (l64, l32) {
            assert!(b <= a + 1e-9 && a - b <= 1e-3, "x₀ #{k}: lower f32 {b} vs f64 {a}");
        }
        if let (Some(a), Some(b)) = (u64_, u32_) {
            assert!(b >= a - 1e-9 && b - a <= 1e-3, "x₀ #{k}: upper f32 {b} vs f64 {a}");
        }
    }
    let controller = format!("policy:{}", s(&dir));
    let sim = run(&[
        "simulate",
        "--scenario",
        "intersection",
        "--controller",
        &controller,
        "--runs",
        "3",
        "--json",
    ]);
    let v = json(&sim);
    assert!(v["p_bounded"].is_number() && v["runs"] == serde_json::json!(3), "{v}");
}
