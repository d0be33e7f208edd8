//! The large runs of `cargo xtask bench`: one JSON object per run on stdout.
//!
//! ```text
//! bench_large roofline
//! bench_large backup --cells a,b,c,d --gridding exact|compatible [--reading variance|std-dev]
//!                    [--reps R] [--roofline] [--block-width B]
//! bench_large synth --cells a,b,c,d --gridding exact|compatible --reading variance|std-dev
//!                   [--precision f64|f32] [--sweeps N] [--upper-bound]
//! bench_large mc --controller DIR [--runs N] [--reading variance|std-dev]
//! ```
//!
//! `backup` times `R` in-place backups of the case study's operator (the path synthesis
//! takes) on a fixed W in [0, 1] with a constant δ, after one untimed warm-up, and reports
//! ns per cell, GFlop/s from the operator's own flop count, GB/s from a model of its
//! main-memory traffic, and with `--roofline` the machine's peak FMA throughput and STREAM
//! triad bandwidth measured in the same process just before. `synth` runs `surrogate synth`
//! (the full robust synthesis: grid, operator, labels, δ, value iteration) in this process
//! and adds its wall time and peak RSS. `mc` times the closed-loop Monte Carlo of the 9-D
//! system from both initial states with the refined controller of a saved synthesis.
//! Each run is its own process so that its peak RSS (`VmHWM`) is its own.

use std::path::PathBuf;
use std::time::Instant;

use abstraction::memory::MemoryLimit;
use abstraction::tensor::{CompatibleOperator, ExactOperator, OperatorConfig};
use anyhow::{Context, bail};
use gmdp_core::{BellmanOperator, ConstCellDelta, McConfig, Par, ParamChoice, run_monte_carlo};
use scenarios::intersection::gridding;
use scenarios::{DiscardRule, Intersection, NoiseReading};
use serde_json::{Value, json};

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let result = match args.first().map(String::as_str) {
        Some("roofline") => Ok(roofline()),
        Some("backup") => backup(&args[1..]),
        Some("synth") => synth(&args[1..]),
        Some("mc") => mc(&args[1..]),
        _ => Err(anyhow::anyhow!("usage: bench_large roofline|backup|synth|mc [options]")),
    };
    match result {
        Ok(v) => emit(&v),
        Err(e) => {
            #[allow(clippy::print_stderr)]
            {
                eprintln!("bench_large: {e:#}");
            }
            std::process::exit(2);
        }
    }
}

#[allow(clippy::print_stdout)]
fn emit(v: &Value) {
    println!("{v}");
}

/// `--name value` from the arguments.
fn opt<'a>(args: &'a [String], name: &str) -> Option<&'a str> {
    args.iter().position(|a| a == name).and_then(|i| args.get(i + 1)).map(String::as_str)
}

fn flag(args: &[String], name: &str) -> bool {
    args.iter().any(|a| a == name)
}

fn cells(args: &[String]) -> anyhow::Result<Vec<usize>> {
    let text = opt(args, "--cells").context("--cells a,b,c,d is required")?;
    text.split(',')
        .map(|t| t.trim().parse::<usize>().with_context(|| format!("--cells: '{t}'")))
        .collect()
}

fn reading(args: &[String]) -> anyhow::Result<NoiseReading> {
    match opt(args, "--reading").unwrap_or("variance") {
        "variance" => Ok(NoiseReading::Variance),
        "std-dev" => Ok(NoiseReading::StdDev),
        other => bail!("--reading: expected variance or std-dev, got '{other}'"),
    }
}

/// Peak resident set size of this process (`VmHWM`), in bytes.
fn peak_rss_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

/// CPU time (user + system) of this process so far, in seconds (clock ticks of 1/100 s).
fn cpu_seconds() -> f64 {
    let Ok(stat) = std::fs::read_to_string("/proc/self/stat") else {
        return f64::NAN;
    };
    let Some(end) = stat.rfind(')') else {
        return f64::NAN;
    };
    let fields: Vec<&str> = stat[end + 2..].split_whitespace().collect();
    let tick = |i: usize| fields.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(f64::NAN);
    (tick(11) + tick(12)) / 100.0
}

/// Resident set size of this process now (`VmRSS`), in bytes.
fn rss_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmRSS:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

fn threads() -> usize {
    rayon::current_num_threads()
}

fn roofline() -> Value {
    let t = threads();
    json!({
        "bench": "roofline",
        "threads": t,
        "peak_fma_gflops_1t": benches::roofline::peak_fma_gflops(1),
        "peak_fma_gflops": benches::roofline::peak_fma_gflops(t),
        "peak_fma_gflops_f32": benches::roofline::peak_fma_gflops_f32(t),
        "gemm_gflops": benches::roofline::gemm_gflops(t, 2048),
        "stream_triad_gbs": benches::roofline::stream_triad_gbs(t, 512),
        "copy_gbs_1t": benches::roofline::copy_gbs(512),
    })
}

/// Median, minimum and maximum.
fn stats(times: &mut [f64]) -> (f64, f64, f64) {
    times.sort_by(f64::total_cmp);
    let n = times.len();
    let med = if n % 2 == 1 { times[n / 2] } else { 0.5 * (times[n / 2 - 1] + times[n / 2]) };
    (med, times[0], times[n - 1])
}

/// The operator of a backup bench in its precision.
enum Op {
    F64(Box<dyn BellmanOperator<f64>>),
    F32(Box<dyn BellmanOperator<f32>>),
}

/// `reps` timed in-place backups after one warm-up (W reset before each): the wall times and
/// the CPU seconds of the timed ones.
fn time_backups<R: gmdp_core::Real>(op: &dyn BellmanOperator<R>, reps: usize) -> (Vec<f64>, f64) {
    let n = op.n_states();
    let w0: Vec<R> =
        (0..n).map(|i| R::from_f64_down(((i * 7919) % 1000) as f64 / 1000.0)).collect();
    let mut w = w0.clone();
    let mut argmax = vec![0u16; n];
    let delta = ConstCellDelta(0.01);
    let mut times = Vec::with_capacity(reps);
    let mut cpu = 0.0;
    for rep in 0..=reps {
        w.copy_from_slice(&w0);
        let c0 = cpu_seconds();
        let t = Instant::now();
        op.backup_in_place(&mut w, R::ZERO, &delta, Par::Rayon, Some(&mut argmax));
        let s = t.elapsed().as_secs_f64();
        if rep > 0 {
            times.push(s);
            cpu += cpu_seconds() - c0;
        }
    }
    std::hint::black_box(&w);
    (times, cpu)
}

/// Records the peak the fractions of a backup row are taken against.
fn obj_peak(v: &mut Value, peak: f64) {
    if let Some(obj) = v.as_object_mut() {
        obj.insert("fma_peak_reference_gflops".into(), json!(peak));
    }
}

fn backup(args: &[String]) -> anyhow::Result<Value> {
    let counts = cells(args)?;
    let mode = opt(args, "--gridding").unwrap_or("exact");
    let reps: usize = opt(args, "--reps").unwrap_or("3").parse().context("--reps")?;
    if reps == 0 {
        bail!("--reps must be at least 1");
    }
    let roof = flag(args, "--roofline").then(roofline);
    let case = Intersection::builtin(reading(args)?);
    let t_build = Instant::now();
    let grid = gridding::proxy_grid(&case, &counts)?;
    let model = gridding::factored_model(&case, grid)?;
    let mut config = OperatorConfig::with_limit(MemoryLimit::gib(16.0));
    if let Some(bw) = opt(args, "--block-width") {
        config.block_width = bw.parse().context("--block-width")?;
    }
    let d = counts.len() as f64;
    let f32_route = match opt(args, "--precision").unwrap_or("f64") {
        "f64" => false,
        "f32" => true,
        other => bail!("--precision: expected f64 or f32, got '{other}'"),
    };
    let (op, flops, estimate, g): (Op, f64, u64, usize) = match (mode, f32_route) {
        ("exact", false) => {
            let est = ExactOperator::memory_estimate(&model, &config)?.total();
            let op = ExactOperator::new(model, &config)?;
            let (f, g) = (op.flops_per_backup(), op.input_dependent_axes());
            (Op::F64(Box::new(op)), f, est, g)
        }
        ("exact", true) => {
            let est = ExactOperator::<f32>::memory_estimate_in(&model, &config)?.total();
            let op = ExactOperator::<f32>::new_in(model, &config)?;
            let (f, g) = (op.flops_per_backup(), op.input_dependent_axes());
            (Op::F32(Box::new(op)), f, est, g)
        }
        ("compatible", false) => {
            let est = CompatibleOperator::memory_estimate(&model).total();
            let op = CompatibleOperator::new(model, 1e-6, &config)?;
            let f = op.flops_per_backup();
            (Op::F64(Box::new(op)), f, est, 0)
        }
        ("compatible", true) => {
            let est = CompatibleOperator::<f32>::memory_estimate_in(&model).total();
            let op = CompatibleOperator::<f32>::new_in(model, 1e-6, &config)?;
            let f = op.flops_per_backup();
            (Op::F32(Box::new(op)), f, est, 0)
        }
        (other, _) => bail!("--gridding: expected exact or compatible, got '{other}'"),
    };
    let build_s = t_build.elapsed().as_secs_f64();
    let (n, n_inputs, in_place, scratch, held) = match &op {
        Op::F64(o) => {
            (o.n_states(), o.n_inputs(), o.in_place_is_free(), o.scratch_bytes(), o.held_bytes())
        }
        Op::F32(o) => {
            (o.n_states(), o.n_inputs(), o.in_place_is_free(), o.scratch_bytes(), o.held_bytes())
        }
    };
    let elem = if f32_route { 4.0 } else { 8.0 };
    // Modelled main-memory traffic per backup (bytes): every pass over the tensor reads and
    // writes one value per cell; the argmax writes 2 bytes.
    let passes = if mode == "exact" { (d - g as f64) + 1.0 } else { d + 2.0 };
    let bytes = n as f64 * (2.0 * elem * passes + 2.0);
    let (mut times, cpu) = match &op {
        Op::F64(o) => time_backups(o.as_ref(), reps),
        Op::F32(o) => time_backups(o.as_ref(), reps),
    };
    let (med, min, max) = stats(&mut times);
    let gflops = flops / med / 1e9;
    let gbs = bytes / med / 1e9;
    let mut v = json!({
        "bench": "backup",
        "gridding": mode,
        "cells": counts,
        "n_cells": n,
        "n_inputs": n_inputs,
        "precision": if f32_route { "f32" } else { "f64" },
        "threads": threads(),
        "reps": reps,
        "build_s": build_s,
        "median_s": med,
        "min_s": min,
        "max_s": max,
        "ns_per_cell": med * 1e9 / n as f64,
        "cpu_s_per_backup": cpu / reps as f64,
        "gflops_per_cpu_s": flops * reps as f64 / cpu / 1e9,
        "flops_per_backup": flops,
        "gflops": gflops,
        "modelled_bytes_per_backup": bytes,
        "gbs": gbs,
        "in_place": in_place,
        "operator_estimate_bytes": estimate,
        "synthesis_estimate_bytes": synth::memory_estimate_for(n, n_inputs, 1, false, in_place, if f32_route { gmdp_core::Precision::F32 } else { gmdp_core::Precision::F64 }, in_place && mode == "exact" && n_inputs <= 256) + scratch + held,
        // The high-water mark includes the roofline's STREAM arrays (3 × 512 MiB) when
        // `--roofline` is given; the resident set after the backups is the backup's own
        // (W, its refill copy, the argmax, the operator).
        "peak_rss_bytes": peak_rss_bytes(),
        "rss_after_bytes": rss_bytes(),
    });
    if let Some(mut r) = roof {
        // The FMA peak once more right after the backups (the resident-set figures above are
        // taken first): on a shared host the cores' throughput can change during a row, and
        // the larger of the two measurements is the reference.
        // The peak of the backup's own precision (f32: twice the lanes).
        let (key, after) = if f32_route {
            ("peak_fma_gflops_f32", benches::roofline::peak_fma_gflops_f32(threads()))
        } else {
            ("peak_fma_gflops", benches::roofline::peak_fma_gflops(threads()))
        };
        let before = r[key].as_f64().unwrap_or(f64::NAN);
        r["peak_fma_gflops_before"] = json!(before);
        r["peak_fma_gflops_after"] = json!(after);
        r[key] = json!(before.max(after));
        let peak = r[key].as_f64().unwrap_or(f64::NAN);
        obj_peak(&mut v, peak);
        let bw = r["stream_triad_gbs"].as_f64().unwrap_or(f64::NAN);
        // Attainable throughput at this arithmetic intensity (flops per modelled byte).
        let attainable = peak.min(flops / bytes * bw);
        let obj = v.as_object_mut().expect("object");
        obj.insert("fraction_of_fma_peak".into(), json!(gflops / peak));
        obj.insert("fraction_of_stream".into(), json!(gbs / bw));
        obj.insert("fraction_of_roofline".into(), json!(gflops / attainable));
        // The same against the large-GEMM rate (the issue's other peak reference).
        let gemm = r["gemm_gflops"].as_f64().unwrap_or(f64::NAN);
        obj.insert("fraction_of_gemm".into(), json!(gflops / gemm));
        obj.insert(
            "fraction_of_gemm_roofline".into(),
            json!(gflops / gemm.min(flops / bytes * bw)),
        );
        obj.insert("roofline".into(), r);
    }
    Ok(v)
}

fn synth(args: &[String]) -> anyhow::Result<Value> {
    let mut a = surrogate::synth::Args::for_source(Some("intersection"), None);
    let counts = cells(args)?;
    a.cells = Some(counts.clone());
    a.reading = Some(reading(args)?);
    a.gridding = Some(opt(args, "--gridding").unwrap_or("exact").to_string());
    a.memory_limit_gib = 16.0;
    a.save = opt(args, "--save").map(PathBuf::from);
    a.force = a.save.is_some();
    a.json = true;
    if let Some(p) = opt(args, "--precision") {
        a.precision = gmdp_core::Precision::parse(p)
            .with_context(|| format!("--precision: '{p}' is not f64 or f32"))?;
    }
    if let Some(n) = opt(args, "--sweeps") {
        a.sweeps = Some(n.parse().context("--sweeps")?);
    }
    a.upper_bound = args.iter().any(|x| x == "--upper-bound");
    let t = Instant::now();
    // Prints the synthesis' own JSON line first.
    surrogate::synth::run(a)?;
    Ok(json!({
        "bench": "synth",
        "cells": counts,
        "reading": opt(args, "--reading").unwrap_or("variance"),
        "gridding": opt(args, "--gridding").unwrap_or("exact"),
        "precision": opt(args, "--precision").unwrap_or("f64"),
        "threads": threads(),
        "wall_s": t.elapsed().as_secs_f64(),
        "peak_rss_bytes": peak_rss_bytes(),
    }))
}

fn mc(args: &[String]) -> anyhow::Result<Value> {
    let dir = PathBuf::from(opt(args, "--controller").context("--controller DIR is required")?);
    let runs: u64 = opt(args, "--runs").unwrap_or("1000").parse().context("--runs")?;
    let case = Intersection::builtin(reading(args)?);
    let t_load = Instant::now();
    let controller = scenarios::intersection::chain::refined_controller(&case, &dir, None)?;
    let load_s = t_load.elapsed().as_secs_f64();
    let system = case.closed_loop()?;
    let validity = case.validity_region(DiscardRule::AllExits);
    let monitor = case.monitor();
    let config = McConfig {
        runs,
        seed: 0,
        horizon: 200,
        par: Par::Rayon,
        params: ParamChoice::Fixed(case.theta_nominal()),
    };
    let mut per_x0 = Vec::new();
    let t = Instant::now();
    for s in &case.params().initial_states {
        let x0 = case.initial_state(s.proxy);
        let summary =
            run_monte_carlo(&system, &x0, &controller, &monitor, Some(&validity), &config)?;
        per_x0.push(json!({
            "x0": s.proxy,
            "runs": summary.runs,
            "success": summary.success,
            "p_empirical": summary.p_empirical,
        }));
    }
    let wall = t.elapsed().as_secs_f64();
    Ok(json!({
        "bench": "mc",
        "controller": dir.display().to_string(),
        "threads": threads(),
        "runs_per_x0": runs,
        "n_x0": per_x0.len(),
        "load_s": load_s,
        "wall_s": wall,
        "results": per_x0,
        "peak_rss_bytes": peak_rss_bytes(),
    }))
}
