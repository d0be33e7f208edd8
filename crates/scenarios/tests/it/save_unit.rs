//! Issue 14: a saved controller is a unit. `kill -9` during `synth --save DIR --force` over an
//! older save leaves `DIR` with the old or the new controller, never a mix: after every kill
//! `simulate --controller policy:DIR` loads one of the two (the same `p_robust` as the
//! uninterrupted save of either) or refuses with one line and exit code 2.

use std::path::Path;
use std::process::Stdio;
use std::time::{Duration, Instant};

use crate::support::{TempDir, bin, json, run, s};

const MY_ROBOT: &str = include_str!("../../data/my-robot.toml");

/// The synthesis of a model file on the README's grid (36 000 cells), saved to `dir`.
fn synth_args<'a>(model: &'a str, dir: &'a str) -> Vec<&'a str> {
    vec!["synth", "--model", model, "--delta", "none", "--sweeps", "4", "--save", dir, "--force"]
}

/// `p_robust` of the controller in `dir` as `simulate` loads it, or `None` when it refuses
/// (exit code 2, one line); anything else fails the test.
fn loaded_p(dir: &Path) -> Option<f64> {
    let out =
        run(&["simulate", "--controller", &format!("policy:{}", s(dir)), "--runs", "3", "--json"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    match out.status.code() {
        Some(0) => Some(json(&out)["p_robust"].as_f64().expect("a p_robust")),
        Some(2) => {
            assert!(
                stderr.lines().count() == 1 && !stderr.contains("panicked"),
                "not a one-line refusal: {stderr}"
            );
            None
        }
        other => panic!("exit {other:?}: {stderr}"),
    }
}

#[test]
fn a_kill_during_save_leaves_the_old_or_the_new_controller() {
    let tmp = TempDir::new("save-unit");
    let (old_model, new_model) = (tmp.join("old.toml"), tmp.join("new.toml"));
    std::fs::write(&old_model, MY_ROBOT).unwrap();
    // Another dock: other values on the same grid.
    std::fs::write(&new_model, MY_ROBOT.replace("[7.0, 9.0]", "[6.0, 9.5]")).unwrap();
    let (dir, reference) = (tmp.join("controller"), tmp.join("reference"));
    json(&run(&[&synth_args(s(&new_model), s(&reference))[..], &["--json"]].concat()));
    json(&run(&[&synth_args(s(&old_model), s(&dir))[..], &["--json"]].concat()));
    let p_new = loaded_p(&reference).expect("the new controller loads");
    let p_old = loaded_p(&dir).expect("the old controller loads");
    assert_ne!(p_old, p_new, "the two controllers must be told apart");

    // Kill the new save at different moments: when its staging folder holds k files (k = 0
    // is during the synthesis, 1–6 while the arrays, the model, the header and the report
    // are written, 7 once the manifest is there, before the swap); k = 8 waits until the
    // folder's manifest has changed (right after the swap, while the old folder is removed).
    let mut seen = std::collections::BTreeSet::new();
    for k in 0..=8 {
        let manifest = std::fs::read(dir.join("manifest.json")).ok();
        let mut child = bin()
            .args(synth_args(s(&new_model), s(&dir)))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let staging = tmp.join(&format!(".controller.saving-{}", child.id()));
        let start = Instant::now();
        loop {
            let reached = if k < 8 {
                std::fs::read_dir(&staging).map(|d| d.count()).is_ok_and(|n| n >= k)
            } else {
                std::fs::read(dir.join("manifest.json")).ok() != manifest
            };
            if reached || child.try_wait().unwrap().is_some() {
                break;
            }
            assert!(start.elapsed() < Duration::from_secs(120), "the save never started");
            std::hint::spin_loop();
        }
        let _ = child.kill();
        let status = child.wait().unwrap();
        let p = loaded_p(&dir);
        assert!(
            p.is_none() || p == Some(p_old) || p == Some(p_new),
            "after a kill at {k} files ({status}): loaded p_robust {p:?}, neither the old {p_old} nor the new {p_new}"
        );
        seen.insert(format!("{p:?}"));
    }
    // An uninterrupted save cleans up what the kills left beside the folder.
    json(&run(&[&synth_args(s(&new_model), s(&dir))[..], &["--json"]].concat()));
    assert_eq!(loaded_p(&dir), Some(p_new));
    let beside: Vec<String> = std::fs::read_dir(tmp.join(""))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().to_string())
        .filter(|n| n.starts_with(".controller."))
        .collect();
    assert!(beside.is_empty(), "left beside the folder: {beside:?} (outcomes seen: {seen:?})");
}

/// `--save` into a place that cannot be written fails before the synthesis (it used to fail
/// with exit code 1 after it).
#[test]
fn an_unwritable_save_fails_before_the_synthesis() {
    let tmp = TempDir::new("save-unwritable");
    let file = tmp.join("a-file");
    std::fs::write(&file, b"not a folder").unwrap();
    let start = Instant::now();
    // The car park's own 200 × 200 grid with its computed δ: seconds of work if it started.
    let out = run(&["synth", "--scenario", "carpark2d", "--save", &format!("{}/ctl", s(&file))]);
    let took = start.elapsed();
    assert_eq!(out.status.code(), Some(2), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stderr).contains("not writable"));
    let full = Instant::now();
    let done = run(&["synth", "--scenario", "carpark2d", "--sweeps", "5"]);
    assert!(done.status.success());
    assert!(
        took * 4 < full.elapsed(),
        "refused after {took:?}, the run takes {:?}",
        full.elapsed()
    );
}

/// `simulate --cells a,b` takes a list like `synth` does (it panicked in clap's downcast).
#[test]
fn simulate_takes_a_cell_list() {
    let tmp = TempDir::new("simulate-cells");
    let model = tmp.join("my-robot.toml");
    std::fs::write(&model, MY_ROBOT).unwrap();
    let v = json(&run(&[
        "simulate",
        "--model",
        s(&model),
        "--cells",
        "120,300",
        "--sweeps",
        "3",
        "--runs",
        "20",
        "--json",
    ]));
    assert_eq!(v["runs"], serde_json::json!(20));
    assert!(v["p_robust"].is_number(), "{v}");
}

/// A saved intersection controller brings its noise reading: `simulate` without `--reading`
/// runs the concrete system under the reading the bound was computed for (it ran the
/// variance reading whatever the controller said), and `--reading` keeps overriding it.
#[test]
fn an_intersection_controller_simulates_under_its_own_reading() {
    let tmp = TempDir::new("simulate-reading");
    let dir = tmp.join("std-dev");
    let synth = run(&[
        "synth",
        "--scenario",
        "intersection",
        "--cells",
        "4,6,4,6",
        "--reading",
        "std-dev",
        "--delta",
        "none",
        "--sweeps",
        "2",
        "--save",
        s(&dir),
    ]);
    assert!(synth.status.success(), "{}", String::from_utf8_lossy(&synth.stderr));
    let controller = format!("policy:{}", s(&dir));
    let sim = |extra: &[&str]| {
        let mut args = vec!["simulate", "--scenario", "intersection", "--controller", &controller];
        args.extend_from_slice(&["--runs", "3", "--json"]);
        args.extend_from_slice(extra);
        run(&args)
    };
    let v = json(&sim(&[]));
    assert_eq!(v["reading"], serde_json::json!("std-dev"), "{v}");
    let v = json(&sim(&["--reading", "std-dev"]));
    assert_eq!(v["reading"], serde_json::json!("std-dev"), "{v}");
    let out = sim(&["--reading", "variance"]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("under the std-dev reading, not variance"), "{err}");
}
