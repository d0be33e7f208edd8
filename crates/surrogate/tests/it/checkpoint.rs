//! Issue 8: a checkpointed run killed part-way resumes to bit-identical values and policy,
//! and no output folder is overwritten without `--force`.

use std::process::Stdio;
use std::time::{Duration, Instant};

use crate::support::{TempDir, bin, json, run, s};

/// A run long enough to be killed part-way (about two seconds in the dev profile) whose
/// values still change when it is killed: carpark2d on 100 × 100 cells, δ = 0, 1500 sweeps.
const RUN: &[&str] = &[
    "synth",
    "--scenario",
    "carpark2d",
    "--cells",
    "100,100",
    "--delta",
    "none",
    "--sweeps",
    "1500",
    "--json",
];

fn files(dir: &std::path::Path) -> Vec<(String, Vec<u8>)> {
    let mut v: Vec<(String, Vec<u8>)> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap())
        .filter(|e| {
            let n = e.file_name().to_string_lossy().to_string();
            n.starts_with("value_q") || n.starts_with("policy_q") || n == "p_initial.f64"
        })
        .map(|e| (e.file_name().to_string_lossy().to_string(), std::fs::read(e.path()).unwrap()))
        .collect();
    v.sort();
    v
}

#[test]
fn a_killed_run_resumes_bit_identically() {
    let dir = TempDir::new("kill-resume");
    let (ck, killed_save, resumed_save, plain_save) =
        (dir.join("ck"), dir.join("killed"), dir.join("resumed"), dir.join("plain"));
    // Start the run with checkpoints every 40 sweeps and kill it once one exists.
    let mut child = bin()
        .args(RUN)
        .args(["--checkpoint", s(&ck), "--checkpoint-every", "40", "--save", s(&killed_save)])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let state = ck.join("state.bin");
    let start = Instant::now();
    while !state.exists() {
        assert!(child.try_wait().unwrap().is_none(), "the run ended before its first checkpoint");
        assert!(start.elapsed() < Duration::from_secs(60), "no checkpoint after 60 s");
        std::thread::sleep(Duration::from_millis(2));
    }
    assert!(child.try_wait().unwrap().is_none(), "the run finished before it could be killed");
    child.kill().unwrap();
    child.wait().unwrap();
    assert!(!killed_save.exists(), "the killed run must not have reached --save");
    // No temporary file is visible as a checkpoint; the checkpoint reads back.
    assert!(state.exists());

    // Without --resume (or --force) the checkpoint folder is not reused.
    let out = run(&[RUN, &["--checkpoint", s(&ck)]].concat());
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--force"));

    // Resume, and run once without interruption.
    let resumed =
        json(&run(
            &[RUN, &["--checkpoint", s(&ck), "--resume", "--save", s(&resumed_save)]].concat()
        ));
    let plain = json(&run(&[RUN, &["--save", s(&plain_save)]].concat()));
    assert_eq!(resumed["resumed"], serde_json::json!(true));
    let at = resumed["resumed_at_sweep"].as_u64().unwrap();
    assert!((40..1500).contains(&at) && at.is_multiple_of(40), "resumed at sweep {at}");
    // The resumed process did only the remaining sweeps …
    assert_eq!(resumed["sweeps_this_run"].as_u64().unwrap() + at, 1500);
    assert_eq!(plain["sweeps_this_run"].as_u64().unwrap(), 1500);
    // … and its values and policy are bitwise those of the uninterrupted run.
    for key in
        ["p_robust", "sweeps", "residual", "stop_reason", "p_robust_by_initial", "first_input"]
    {
        assert_eq!(resumed[key], plain[key], "{key}");
    }
    let (a, b) = (files(&resumed_save), files(&plain_save));
    assert!(a.len() >= 3, "{a:?}");
    assert_eq!(
        a.iter().map(|f| &f.0).collect::<Vec<_>>(),
        b.iter().map(|f| &f.0).collect::<Vec<_>>()
    );
    for ((name, x), (_, y)) in a.iter().zip(&b) {
        assert!(x == y, "{name} differs");
    }

    // A resume with other settings is refused (the checkpoint's fingerprint differs).
    let other = [
        "synth",
        "--scenario",
        "carpark2d",
        "--cells",
        "100,100",
        "--delta",
        "none",
        "--sweeps",
        "1499",
    ];
    let out = run(&[&other[..], &["--checkpoint", s(&ck), "--resume"]].concat());
    assert_eq!(out.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("other inputs"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );

    // --save into an existing folder needs --force.
    let quick = ["synth", "--scenario", "carpark1d", "--sweeps", "3", "--json"];
    let out = run(&[&quick[..], &["--save", s(&plain_save)]].concat());
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--save") && err.contains("--force"), "{err}");
    json(&run(&[&quick[..], &["--save", s(&plain_save), "--force"]].concat()));
    // A damaged checkpoint is refused with the reason.
    let mut bytes = std::fs::read(&state).unwrap();
    let n = bytes.len();
    bytes.truncate(n - 10);
    std::fs::write(&state, bytes).unwrap();
    let out = run(&[RUN, &["--checkpoint", s(&ck), "--resume"]].concat());
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("checksum"));
}
