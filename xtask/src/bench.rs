//! `cargo xtask bench`: the criterion suites, the large runs and (optionally) Storm, into
//! `bench/results.json` and `bench/results.md`.
//!
//! ```text
//! cargo xtask bench [--vs-storm] [--full] [--no-criterion] [--storm-only] [--scaling-max N]
//!                   [--precision-only] [--out DIR]
//! ```
//!
//! - always (and alone with `--precision-only`): f32 against f64, each run in its own
//!   process: on the paper grid to convergence, alternated twice (seconds per sweep and their
//!   ratio, peak RSS and its ratio, the bounds at both x₀), the peak RSS against the estimate
//!   on [`MEMORY_SHAPES`], both bounds on [`PRECISION_GRID`] ([`PRECISION_SWEEPS`] sweeps),
//!   and one backup per route (both operators, f64 and f32) on [`ROUTE_GRID`] against the FMA
//!   peak of its precision measured in the same processes;
//! - always: the criterion suite of one backup (`cargo bench -p abstraction --bench backup`;
//!   medians and 95 % intervals from criterion's `estimates.json`), the machine roofline, the
//!   backup-scaling table (both operators, 10⁶ … 3.3·10⁸ cells with the paper grid's agent
//!   axes, each size in a fresh process with the roofline measured in that process just
//!   before: ns per cell, GFlop/s, GB/s, fractions of the peaks, peak RSS) and the 2 × 1000
//!   closed-loop Monte-Carlo runs of the 9-D system with a refined controller;
//! - `--full`: robust synthesis on the paper-size grid (125 × 105 × 125 × 200) for both noise
//!   readings and both gridding modes (wall time, sweeps, peak RSS of each run);
//! - `--vs-storm`: the exported 2-D and 4-D models of [`STORM_CASES`] through Storm (PyPI
//!   `stormpy`, the venv of `cargo xtask storm-check`): Storm's build and check times against
//!   our whole run and our solve, values compared on every cell;
//! - `--scaling-max N` stops the scaling table at N cells (quick runs), `--no-criterion`
//!   skips the criterion suite, `--storm-only` runs the roofline and the Storm comparison
//!   only (with `--full`, also the paper-size runs).
//!
//! Every record keeps the command that produced it; the machine (CPU model, cores, memory),
//! the commit and the load average before and after are written beside them.

// xtask reports progress on stderr.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use crate::{Result, XtaskError, cargo, root, run_step, scenario_features};

/// The backup-scaling series: the paper grid's agent axes (125 × 105, contracted per input)
/// and a growing simulator part, so that the flops per cell stay nearly constant.
const SCALING: &[[usize; 4]] = &[
    [125, 105, 8, 10],
    [125, 105, 25, 32],
    [125, 105, 50, 64],
    [125, 105, 100, 100],
    [125, 105, 125, 200],
];

/// The grid of `--mpi` (10⁸ cells, the issue's figure: 80 × 50 × 100 × 250, divisible by
/// 2 along the split axes 0 and 2).
const MPI_CELLS: &str = "80,50,100,250";

/// Sweeps of each run of `--mpi`.
const MPI_SWEEPS: usize = 3;

/// The paper-size grid.
const PAPER: &str = "125,105,125,200";

/// The grid of the f32-against-f64 comparison of both bounds (8.4·10⁶ cells: a few seconds
/// per run).
const PRECISION_GRID: &str = "50,42,50,80";

/// Sweeps of each run of the f32-against-f64 comparison.
const PRECISION_SWEEPS: &str = "20";

/// The grids on which the f32-against-f64 comparison checks the peak RSS against the
/// estimate (8.4·10⁶, 2·10⁷ and 8.6·10⁷ cells; the paper grid's runs add 3.3·10⁸).
const MEMORY_SHAPES: [&str; 3] = ["50,42,50,80", "62,52,62,100", "90,76,90,140"];

/// The grid of one backup per route against the FMA peak (4.2·10⁷ cells: the paper grid's
/// agent axes, two smaller environment axes).
const ROUTE_GRID: &str = "125,105,50,64";

/// A model exported for Storm.
struct StormCase {
    name: &'static str,
    scenario: &'static str,
    cells: &'static str,
    gridding: &'static str,
    /// `--memory-limit-gib` of our export (the explicit matrix Storm reads).
    export_limit_gib: u32,
}

/// The 2-D and 4-D models run with Storm, up to the largest that it finishes within 5 minutes
/// here (`bench/storm-search`): 110 × 110 (2.6·10⁸ transitions) took 238 s of build + check;
/// 120 × 120 would take about 340 s by the same growth. 11⁴ (1.1·10⁸) took 74 s; 12⁴ needs
/// 18 GiB for our explicit export by its (upper-bound) estimate, hence its higher limit.
/// 13⁴ (4.7·10⁸ transitions, run by hand: `bench/storm-search/intersection-4d-13.json`) took
/// 281 s and 20.4 GB in Storm, the largest 4-D size it finishes here; it is not in this list
/// because its export estimate (38.6 GiB) is above the machine's memory.
const STORM_CASES: &[StormCase] = &[
    StormCase {
        name: "carpark2d-100x100",
        scenario: "carpark2d",
        cells: "100,100",
        gridding: "compatible",
        export_limit_gib: 16,
    },
    StormCase {
        name: "carpark2d-110x110",
        scenario: "carpark2d",
        cells: "110,110",
        gridding: "compatible",
        export_limit_gib: 16,
    },
    StormCase {
        name: "intersection-4d-11",
        scenario: "intersection",
        cells: "11,11,11,11",
        gridding: "compatible",
        export_limit_gib: 16,
    },
    StormCase {
        name: "intersection-4d-12",
        scenario: "intersection",
        cells: "12,12,12,12",
        gridding: "compatible",
        export_limit_gib: 22,
    },
];

/// Runs of our solve per Storm case (the table shows the medians).
const OUR_RUNS: usize = 5;

/// One result: the command, its JSON output lines (each a JSON object) and the wall time.
struct Record {
    command: String,
    lines: Vec<String>,
}

fn capture(what: &str, cmd: &mut Command) -> Result<Record> {
    let command = describe(cmd);
    eprintln!("bench: {command}");
    let out = cmd.output().map_err(|e| XtaskError::Failed(format!("{what}: cannot start: {e}")))?;
    if !out.status.success() {
        return Err(XtaskError::Failed(format!(
            "{what} failed ({}):\n{}",
            out.status,
            String::from_utf8_lossy(&out.stderr)
        )));
    }
    let lines = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(str::trim)
        .filter(|l| l.starts_with('{'))
        .map(str::to_string)
        .collect();
    Ok(Record { command, lines })
}

fn describe(cmd: &Command) -> String {
    let root = root();
    let prog = cmd.get_program().to_string_lossy().into_owned();
    let prog = prog.strip_prefix(&format!("{}/", root.display())).unwrap_or(&prog).to_string();
    let mut s = prog;
    for a in cmd.get_args() {
        s.push(' ');
        s.push_str(&a.to_string_lossy());
    }
    s
}

/// The number after `"key":` (first occurrence) in a JSON text.
fn num(text: &str, key: &str) -> Option<f64> {
    let pat = format!("\"{key}\":");
    let at = text.find(&pat)? + pat.len();
    let rest = text[at..].trim_start();
    let end = rest.find([',', '}', ']']).unwrap_or(rest.len());
    rest[..end].trim().parse().ok()
}

/// The string after `"key":` in a JSON text.
fn string(text: &str, key: &str) -> Option<String> {
    let pat = format!("\"{key}\":\"");
    let at = text.find(&pat)? + pat.len();
    let end = text[at..].find('"')?;
    Some(text[at..at + end].to_string())
}

fn json_escape(s: &str) -> String {
    let mut o = String::with_capacity(s.len() + 2);
    o.push('"');
    for c in s.chars() {
        match c {
            '"' => o.push_str("\\\""),
            '\\' => o.push_str("\\\\"),
            '\n' => o.push_str("\\n"),
            c if (c as u32) < 0x20 => {
                let _ = write!(o, "\\u{:04x}", c as u32);
            }
            c => o.push(c),
        }
    }
    o.push('"');
    o
}

fn load_average() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "unknown".into())
}

fn machine() -> String {
    let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let model = cpuinfo
        .lines()
        .find(|l| l.starts_with("model name"))
        .and_then(|l| l.split(':').nth(1))
        .map(|s| s.trim().to_string())
        .unwrap_or_else(|| "unknown".into());
    // The family and model tell CPU generations apart that share a marketing name (an
    // "AMD EPYC" of family 23 is Zen 1 or 2, of family 25 Zen 3 or 4).
    let field = |name: &str| {
        cpuinfo
            .lines()
            .find(|l| l.split(':').next().is_some_and(|k| k.trim() == name))
            .and_then(|l| l.split(':').nth(1))
            .map(|s| s.trim().to_string())
            .unwrap_or_else(|| "?".into())
    };
    let (family, cpu_model) = (field("cpu family"), field("model"));
    let flags = cpuinfo.lines().find(|l| l.starts_with("flags")).unwrap_or("");
    let simd = if flags.contains(" avx512f") {
        "AVX-512"
    } else if flags.contains(" avx2") {
        "AVX2"
    } else {
        "no AVX2"
    };
    let cores = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    let mem_kb = std::fs::read_to_string("/proc/meminfo")
        .ok()
        .and_then(|m| {
            m.lines()
                .find(|l| l.starts_with("MemTotal"))
                .and_then(|l| l.split_whitespace().nth(1).and_then(|v| v.parse::<u64>().ok()))
        })
        .unwrap_or(0);
    format!(
        "{{\"cpu\":{},\"cpu_family\":{},\"cpu_model\":{},\"simd\":\"{simd}\",\"cores\":{cores},\"memory_gib\":{:.1}}}",
        json_escape(&model),
        json_escape(&family),
        json_escape(&cpu_model),
        mem_kb as f64 / 1024.0 / 1024.0
    )
}

fn commit() -> String {
    Command::new("git")
        .args(["rev-parse", "--short=12", "HEAD"])
        .current_dir(root())
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        .map(|c| {
            let dirty = Command::new("git")
                .args(["status", "--porcelain", "--untracked-files=no"])
                .current_dir(root())
                .output()
                .map(|o| !o.stdout.is_empty())
                .unwrap_or(false);
            if dirty { format!("{c}+dirty") } else { c }
        })
        .unwrap_or_else(|| "unknown".into())
}

/// Criterion's medians and 95 % intervals from `target/criterion/**/new/estimates.json`.
fn criterion_results(dir: &Path) -> Vec<String> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let Ok(entries) = std::fs::read_dir(&d) else { continue };
        let mut entries: Vec<PathBuf> = entries.filter_map(|e| e.ok().map(|e| e.path())).collect();
        entries.sort();
        for p in entries {
            if p.is_dir() {
                if p.file_name().is_some_and(|n| n == "new") {
                    let est = std::fs::read_to_string(p.join("estimates.json")).unwrap_or_default();
                    let bench =
                        std::fs::read_to_string(p.join("benchmark.json")).unwrap_or_default();
                    let Some(id) = string(&bench, "full_id") else { continue };
                    let Some(median_at) = est.find("\"median\":") else { continue };
                    let m = &est[median_at..];
                    let (Some(point), Some(lo), Some(hi)) =
                        (num(m, "point_estimate"), num(m, "lower_bound"), num(m, "upper_bound"))
                    else {
                        continue;
                    };
                    out.push(format!(
                        "{{\"bench\":\"criterion\",\"id\":{},\"median_s\":{},\"ci95_low_s\":{},\"ci95_high_s\":{}}}",
                        json_escape(&id),
                        point * 1e-9,
                        lo * 1e-9,
                        hi * 1e-9
                    ));
                } else {
                    stack.push(p);
                }
            }
        }
    }
    out.sort();
    out
}

fn gib(bytes: Option<f64>) -> String {
    bytes.map_or("–".into(), |b| format!("{:.2}", b / (1u64 << 30) as f64))
}

/// Runs the benchmarks; `args` are the arguments after `bench`.
pub(crate) fn run(args: &[String]) -> Result {
    let mut vs_storm = false;
    let mut full = false;
    let mut criterion = true;
    let mut storm_only = false;
    let mut precision_only = false;
    let mut scaling_max = u64::MAX;
    let mut out_dir = root().join("bench");
    let mut mpi = false;
    let mut mpi_cells = MPI_CELLS.to_string();
    let mut mpi_sweeps = MPI_SWEEPS;
    let mut it = args.iter();
    while let Some(a) = it.next() {
        match a.as_str() {
            "--mpi" => mpi = true,
            "--mpi-cells" => {
                mpi_cells = it
                    .next()
                    .ok_or_else(|| XtaskError::Usage("--mpi-cells needs a,b,c,d".into()))?
                    .clone();
            }
            "--mpi-sweeps" => {
                let v =
                    it.next().ok_or_else(|| XtaskError::Usage("--mpi-sweeps needs N".into()))?;
                mpi_sweeps = v.parse().map_err(|_| {
                    XtaskError::Usage(format!("--mpi-sweeps: '{v}' is not a count"))
                })?;
            }
            "--vs-storm" => vs_storm = true,
            "--full" => full = true,
            "--no-criterion" => criterion = false,
            "--precision-only" => precision_only = true,
            "--storm-only" => {
                storm_only = true;
                vs_storm = true;
                criterion = false;
            }
            "--scaling-max" => {
                let v =
                    it.next().ok_or_else(|| XtaskError::Usage("--scaling-max needs N".into()))?;
                scaling_max = v.parse::<f64>().map_err(|_| {
                    XtaskError::Usage(format!("--scaling-max: '{v}' is not a number"))
                })? as u64;
            }
            "--out" => {
                let v =
                    it.next().ok_or_else(|| XtaskError::Usage("--out needs a folder".into()))?;
                out_dir = PathBuf::from(v);
            }
            other => {
                return Err(XtaskError::Usage(format!(
                    "bench: unknown option '{other}' (expected --vs-storm, --full, --no-criterion, --storm-only, --scaling-max N, --precision-only, --out DIR)"
                )));
            }
        }
    }
    if mpi {
        // Only the distributed comparison (its own release build with the feature `mpi`).
        let lines = crate::mpi::bench(&mpi_cells, mpi_sweeps)?;
        let md = format!(
            "# `cargo xtask bench --mpi --mpi-cells {mpi_cells} --mpi-sweeps {mpi_sweeps}`\n\n{}\n",
            lines.iter().map(|l| format!("- {l}")).collect::<Vec<_>>().join("\n")
        );
        std::fs::create_dir_all(&out_dir)
            .and_then(|()| std::fs::write(out_dir.join("mpi.md"), md))
            .map_err(|e| XtaskError::Failed(format!("{}: {e}", out_dir.display())))?;
        return Ok(());
    }
    let start = Instant::now();
    let load_before = load_average();
    let root = root();
    let features = scenario_features();
    run_step(
        "build bench_large, roofline, surrogate (release)",
        cargo()
            .args(["build", "--release", "--locked", "-p", "benches", "-p", "surrogate"])
            .args(["--bin", "bench_large", "--bin", "roofline", "--bin", "surrogate"])
            .args(&features),
    )?;
    let large = crate::target_dir().join("release/bench_large");
    let surrogate = crate::target_dir().join("release/surrogate");
    let mut records: Vec<Record> = Vec::new();
    let mut md = String::new();

    // 0. f32 against f64 on the same grid.
    if !storm_only {
        precision_section(&large, &mut md, &mut records)?;
    }
    if precision_only {
        return finish_precision_only(&out_dir, &md, &records, start, &load_before);
    }

    // 1. Criterion.
    if criterion {
        run_step(
            "cargo bench -p abstraction --bench backup",
            cargo().args(["bench", "--locked", "-p", "abstraction", "--bench", "backup"]),
        )?;
        // The `route/` group again on each narrower SIMD route the CPU has (the routes are
        // chosen once per process, so one process per route; the widest ran above).
        let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
        let flags = cpuinfo.lines().find(|l| l.starts_with("flags")).unwrap_or("");
        let mut narrower: Vec<(&str, Vec<&str>)> = Vec::new();
        if flags.contains(" avx512f") {
            narrower.push(("AVX2+FMA", vec!["SURROGATE_NO_AVX512"]));
        }
        if flags.contains(" avx2") {
            narrower.push(("portable", vec!["SURROGATE_NO_AVX512", "SURROGATE_NO_AVX2"]));
        }
        for (route, switches) in narrower {
            let mut cmd = cargo();
            cmd.args(["bench", "--locked", "-p", "abstraction", "--bench", "backup", "--"]);
            cmd.arg("route/");
            for sw in switches {
                cmd.env(sw, "1");
            }
            run_step(
                &format!("cargo bench -p abstraction --bench backup -- route/ ({route})"),
                &mut cmd,
            )?;
        }
        let lines = criterion_results(&crate::target_dir().join("criterion/backup"));
        md.push_str("## Criterion: one backup (`cargo bench -p abstraction --bench backup`)\n\n");
        md.push_str("| benchmark | median s | 95 % interval s |\n|---|---|---|\n");
        for l in &lines {
            let _ = writeln!(
                md,
                "| {} | {:.4} | {:.4} – {:.4} |",
                string(l, "id").unwrap_or_default(),
                num(l, "median_s").unwrap_or(f64::NAN),
                num(l, "ci95_low_s").unwrap_or(f64::NAN),
                num(l, "ci95_high_s").unwrap_or(f64::NAN)
            );
        }
        md.push('\n');
        records.push(Record { command: "cargo bench -p abstraction --bench backup".into(), lines });
    }

    // 2. Roofline and the backup-scaling table.
    let roofline = capture("roofline", Command::new(&large).arg("roofline"))?;
    let roofline_line = roofline.lines.last().cloned().unwrap_or_default();
    records.push(roofline);
    if !storm_only {
        let mut rows: Vec<(&str, String, String)> = Vec::new();
        for mode in ["exact", "compatible"] {
            for c in SCALING {
                let n: u64 = c.iter().map(|&x| x as u64).product();
                if n > scaling_max {
                    continue;
                }
                let cells = c.map(|x| x.to_string()).join(",");
                let rec = capture(
                    "bench_large backup",
                    Command::new(&large).args([
                        "backup",
                        "--cells",
                        &cells,
                        "--gridding",
                        mode,
                        "--reps",
                        "3",
                        "--roofline",
                    ]),
                )?;
                if let Some(l) = rec.lines.last() {
                    rows.push((mode, cells, l.clone()));
                }
                records.push(rec);
            }
        }
        // The machine's peak and bandwidth: the best of every measurement of this run (the
        // standalone roofline and the one before each row). On a shared host a single
        // measurement can read low, which would flatter the fractions; the best one is the
        // conservative reference.
        let best = |key: &str| {
            rows.iter()
                .filter_map(|(_, _, l)| num(l, key))
                .chain(num(&roofline_line, key))
                .fold(f64::NAN, f64::max)
        };
        let (peak, triad, gemm) =
            (best("peak_fma_gflops"), best("stream_triad_gbs"), best("gemm_gflops"));
        let _ = write!(
            md,
            "## One backup, scaling in the number of cells (`bench_large backup … --roofline`)\n\n\
             Agent axes 125 × 105 (contracted per input), simulator axes growing; 5 inputs; \
             in-place backup as synthesis runs it; median of 3 after a warm-up. Each row's process \
             measures the peak FMA throughput just before and just after its backups (the \
             larger counts), the STREAM triad and a large GEMM just before: the `(row)` columns \
             are against those, as the row ran. On this shared host the cores' throughput \
             changes from minute to minute, so `(best)` is the stricter reading, against the \
             best peak FMA ({peak:.0} GFlop/s, 2 threads) and triad ({triad:.1} GB/s) measured \
             anywhere in this run. The roofline is min(peak, intensity × triad), with the \
             intensity from the modelled main-memory traffic; `of GEMM` is against the row's \
             large GEMM ({gemm:.0} GFlop/s at best in the run). The compatible operator's \
             GFlop/s is its dense flop count over the time: its banded Toeplitz kernels let the \
             GEMM skip all-zero steps, so it overstates the executed flops (the exact kernels \
             have no zero entries). The STREAM arrays (1.5 GiB) set the peak RSS of \
             the small runs; the RSS after the backups is the backup's own: W, its refill copy, \
             the argmax, the operator.\n\n\
             | operator | cells | n | median s | min–max s | ns/cell | GFlop/s | GB/s (model) | of FMA peak (row) | of roofline (row) | of FMA peak (best) | of roofline (best) | of GEMM (row) | peak FMA GFlop/s (row) | GEMM GFlop/s (row) | triad GB/s (row) | RSS after GiB | peak RSS GiB | synthesis estimate GiB |\n\
             |---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n"
        );
        for (mode, cells, l) in &rows {
            let f = |k: &str| num(l, k).unwrap_or(f64::NAN);
            let (gflops, gbs) = (f("gflops"), f("gbs"));
            // Flops per byte of modelled traffic: GFlop/s over GB/s of the same run.
            let attainable = peak.min(gflops / gbs * triad);
            let _ = writeln!(
                md,
                "| {mode} | {cells} | {:.3e} | {:.3} | {:.3}–{:.3} | {:.2} | {gflops:.1} | {gbs:.2} | {:.0} % | {:.0} % | {:.0} % | {:.0} % | {:.0} % | {:.0} | {:.0} | {:.1} | {} | {} | {} |",
                f("n_cells"),
                f("median_s"),
                f("min_s"),
                f("max_s"),
                f("ns_per_cell"),
                100.0 * f("fraction_of_fma_peak"),
                100.0 * f("fraction_of_roofline"),
                100.0 * gflops / peak,
                100.0 * gflops / attainable,
                100.0 * f("fraction_of_gemm"),
                f("peak_fma_gflops"),
                f("gemm_gflops"),
                f("stream_triad_gbs"),
                gib(num(l, "rss_after_bytes")),
                gib(num(l, "peak_rss_bytes")),
                gib(num(l, "synthesis_estimate_bytes")),
            );
        }
        md.push('\n');

        // 3. Monte Carlo with a refined controller (coarse-grid synthesis, saved).
        let controller = root.join("target/bench/controller");
        records.push(capture(
            "surrogate synth (controller for the Monte Carlo)",
            Command::new(&surrogate)
                .args(["synth", "--scenario", "intersection", "--json", "--force", "--save"])
                .arg(&controller),
        )?);
        let mc = capture(
            "bench_large mc",
            Command::new(&large).args(["mc", "--runs", "1000", "--controller"]).arg(&controller),
        )?;
        if let Some(l) = mc.lines.last() {
            let _ = writeln!(
                md,
                "## Closed-loop Monte Carlo of the 9-D system (`bench_large mc`)\n\n\
             {} initial states × {} runs with the refined controller of a coarse-grid synthesis: \
             **{:.3} s** wall ({} threads; loading the controller {:.3} s, not included).\n",
                num(l, "n_x0").unwrap_or(f64::NAN),
                num(l, "runs_per_x0").unwrap_or(f64::NAN),
                num(l, "wall_s").unwrap_or(f64::NAN),
                num(l, "threads").unwrap_or(f64::NAN),
                num(l, "load_s").unwrap_or(f64::NAN),
            );
        }
        records.push(mc);
    }

    // 4. Paper-size synthesis.
    if full {
        md.push_str(
            "## Robust synthesis on the paper-size grid 125 × 105 × 125 × 200 (`bench_large synth`)\n\n\
             The defaults of `surrogate synth --scenario intersection`: δ computed, value at the \
             best cell within ε, labels shrunk on all faces (`--labels all-faces`, which also \
             shrinks the safe set at the domain boundary and drives p to 0 on this grid), no \
             nominal fallback. The reproduction runs the same synthesis with `--labels interior` \
             (its p is in `docs/reproduction.md`); the timing of the two is alike.\n\n\
             | reading | gridding | wall s | synth s | sweeps | stop | p_robust | peak RSS GiB |\n|---|---|---|---|---|---|---|---|\n",
        );
        for reading in ["variance", "std-dev"] {
            for mode in ["exact", "compatible"] {
                let rec = capture(
                    "bench_large synth",
                    Command::new(&large).args([
                        "synth",
                        "--cells",
                        PAPER,
                        "--reading",
                        reading,
                        "--gridding",
                        mode,
                    ]),
                )?;
                let synth_line = rec.lines.first().cloned().unwrap_or_default();
                let bench_line = rec.lines.last().cloned().unwrap_or_default();
                let p = synth_line
                    .find("\"p_robust\":[")
                    .map(|at| {
                        let rest = &synth_line[at + 11..];
                        rest[..rest.find(']').map_or(0, |e| e + 1)].to_string()
                    })
                    .unwrap_or_default();
                let _ = writeln!(
                    md,
                    "| {reading} | {mode} | {:.1} | {:.1} | {} | {} | {p} | {} |",
                    num(&bench_line, "wall_s").unwrap_or(f64::NAN),
                    num(&synth_line, "synth_s").unwrap_or(f64::NAN),
                    num(&synth_line, "sweeps").unwrap_or(f64::NAN),
                    string(&synth_line, "stop_reason").unwrap_or_default(),
                    gib(num(&bench_line, "peak_rss_bytes")),
                );
                records.push(rec);
            }
        }
        md.push('\n');
    }

    // 5. Storm.
    if vs_storm {
        md.push_str(
            "## Against Storm (`stormpy`, sound value iteration at 1e-10; plain Pmax, δ = 0, ε = 0)\n\n\
             Storm runs once per model; our `surrogate synth` five times, the medians shown. \
             `our run` is the whole command (grid, operator, solve); `our solve` the value \
             iteration.\n\n\
             | model | cells | states | transitions | Storm build s | Storm check s | our run s | our solve s | check / solve | (build+check) / run | max abs diff |\n\
             |---|---|---|---|---|---|---|---|---|---|---|\n",
        );
        let py = root.join("target/storm-venv/bin/python");
        if !py.exists() {
            return Err(XtaskError::Failed(
                "no Storm venv: run `cargo xtask storm-check --quick` once first".into(),
            ));
        }
        let dir = root.join("target/bench/storm");
        std::fs::create_dir_all(&dir)
            .map_err(|e| XtaskError::Failed(format!("creating {}: {e}", dir.display())))?;
        for case in STORM_CASES {
            let drn = dir.join(format!("{}.drn", case.name));
            let ours = dir.join(format!("{}.synth", case.name));
            // A case that fails (memory limit, Storm error) is reported, not fatal.
            let attempt = || -> Result<(Record, Record, Record)> {
                let export = capture(
                    "surrogate export",
                    Command::new(&surrogate)
                        .args(["export", "--scenario", case.scenario, "--cells", case.cells])
                        .args(["--gridding", case.gridding, "--format", "drn", "--min-entry", "0"])
                        .args(["--memory-limit-gib", &case.export_limit_gib.to_string()])
                        .arg("--out")
                        .arg(&drn),
                )?;
                // Our run is short (0.1 s): five runs, the report takes the medians.
                let mut synth: Option<Record> = None;
                for _ in 0..OUR_RUNS {
                    let r = capture(
                        "surrogate synth",
                        Command::new(&surrogate)
                            .args(["synth", "--scenario", case.scenario, "--cells", case.cells])
                            .args(["--gridding", case.gridding, "--eps", "0", "--delta", "none"])
                            // The same stopping precision as Storm's (1e-10); the values are
                            // compared on every cell.
                            .args(["--initial", "containing", "--threshold", "1e-10"])
                            .args(["--max-sweeps", "100000", "--json", "--force", "--save"])
                            .arg(&ours),
                    )?;
                    synth = Some(match synth {
                        None => r,
                        Some(mut acc) => {
                            acc.lines.extend(r.lines);
                            acc
                        }
                    });
                }
                let synth = synth.expect("at least one run");
                let storm = capture(
                    "storm_check.py",
                    Command::new(&py)
                        .arg(root.join("xtask/storm_check.py"))
                        .arg("--drn")
                        .arg(&drn)
                        .arg("--ours")
                        .arg(&ours),
                )?;
                Ok((export, synth, storm))
            };
            let result = attempt();
            let _ = std::fs::remove_file(&drn);
            let (export, synth, storm) = match result {
                Ok(r) => r,
                Err(XtaskError::Failed(msg) | XtaskError::Usage(msg)) => {
                    let line = msg.lines().last().unwrap_or("").to_string();
                    eprintln!("bench: {} failed: {line}", case.name);
                    let _ = writeln!(
                        md,
                        "| {} | {} | failed: {} | | | | | | | | |",
                        case.name,
                        case.cells,
                        line.replace('|', "/")
                    );
                    records.push(Record {
                        command: format!("storm case {}", case.name),
                        lines: vec![format!(
                            "{{\"bench\":\"storm\",\"case\":{},\"error\":{}}}",
                            json_escape(case.name),
                            json_escape(&line)
                        )],
                    });
                    continue;
                }
            };
            records.push(export);
            let t = storm.lines.last().cloned().unwrap_or_default();
            let median_of = |key: &str| {
                let mut v: Vec<f64> = synth.lines.iter().filter_map(|l| num(l, key)).collect();
                v.sort_by(f64::total_cmp);
                if v.is_empty() { f64::NAN } else { v[v.len() / 2] }
            };
            let run_s = median_of("wall_s");
            let solve_s = median_of("synth_s");
            let build = num(&t, "storm_build_s").unwrap_or(f64::NAN);
            let check = num(&t, "storm_check_s").unwrap_or(f64::NAN);
            let _ = writeln!(
                md,
                "| {} | {} | {} | {} | {build:.1} | {check:.2} | {run_s:.3} | {solve_s:.4} | {:.0}× | {:.0}× | {:.1e} |",
                case.name,
                case.cells,
                num(&t, "states").unwrap_or(f64::NAN),
                num(&t, "transitions").unwrap_or(f64::NAN),
                check / solve_s,
                (build + check) / run_s,
                num(&t, "max_abs_diff").unwrap_or(f64::NAN),
            );
            records.push(synth);
            records.push(storm);
        }
        md.push('\n');
    }

    // Write the results.
    let load_after = load_average();
    let command = format!("cargo xtask bench {}", args.join(" ")).trim().to_string();
    let machine = machine();
    let commit = commit();
    let mut json = String::new();
    let _ = write!(
        json,
        "{{\n  \"command\": {},\n  \"commit\": {},\n  \"machine\": {machine},\n  \"load_average_before\": {},\n  \"load_average_after\": {},\n  \"wall_s\": {:.1},\n  \"records\": [\n",
        json_escape(&command),
        json_escape(&commit),
        json_escape(&load_before),
        json_escape(&load_after),
        start.elapsed().as_secs_f64()
    );
    let mut first = true;
    for r in &records {
        for l in &r.lines {
            if !first {
                json.push_str(",\n");
            }
            first = false;
            let _ =
                write!(json, "    {{\"command\": {}, \"result\": {l}}}", json_escape(&r.command));
        }
    }
    json.push_str("\n  ]\n}\n");
    let header = format!(
        "# Benchmarks\n\nCommand: `{command}` · commit `{commit}` · machine `{machine}` · load \
         average before {load_before}, after {load_after} · {:.0} s in all.\n\nEvery number below \
         is in `results.json` with the command that produced it. `OPENBLAS_NUM_THREADS={}` (xtask \
         sets 1 unless given: OpenBLAS serves only the tiny SDPs of δ₃, and its idle pool spins \
         on a core for the first ~0.1 s of every process).\n\n",
        start.elapsed().as_secs_f64(),
        std::env::var("OPENBLAS_NUM_THREADS").unwrap_or_default()
    );
    std::fs::create_dir_all(&out_dir)
        .map_err(|e| XtaskError::Failed(format!("creating {}: {e}", out_dir.display())))?;
    for (name, text) in [("results.json", json), ("results.md", header + &md)] {
        let p = out_dir.join(name);
        std::fs::write(&p, text)
            .map_err(|e| XtaskError::Failed(format!("writing {}: {e}", p.display())))?;
        eprintln!("bench: wrote {}", p.display());
    }
    Ok(())
}

/// One `bench_large synth` run of the precision comparison: what its two JSON lines say.
struct PrecisionRun {
    precision: &'static str,
    cells: &'static str,
    sweeps: f64,
    per_sweep: f64,
    peak: f64,
    estimate: f64,
    peak_estimate: f64,
    lower: Vec<f64>,
    upper: Vec<f64>,
}

/// Runs `bench_large synth` on `cells` in `precision` with `extra` arguments (its own
/// process, so the peak RSS is its own).
fn precision_run(
    large: &Path,
    cells: &'static str,
    precision: &'static str,
    extra: &[&str],
    records: &mut Vec<Record>,
) -> Result<PrecisionRun> {
    let mut args = vec!["synth", "--cells", cells, "--reading", "variance", "--gridding", "exact"];
    args.extend_from_slice(extra);
    args.extend_from_slice(&["--precision", precision]);
    let rec = capture("bench_large synth --precision", Command::new(large).args(&args))?;
    let synth_line = rec.lines.first().cloned().unwrap_or_default();
    let bench_line = rec.lines.last().cloned().unwrap_or_default();
    let list = |key: &str| -> Vec<f64> {
        let pat = format!("\"{key}\":[");
        synth_line
            .find(&pat)
            .map(|at| {
                let rest = &synth_line[at + pat.len()..];
                rest[..rest.find(']').unwrap_or(0)]
                    .split(',')
                    .map(|x| x.trim().parse().unwrap_or(f64::NAN))
                    .collect()
            })
            .unwrap_or_default()
    };
    // With the upper bound both bounds are iterated, the same sweep count each.
    let bounds = if extra.contains(&"--upper-bound") { 2.0 } else { 1.0 };
    let sweeps = num(&synth_line, "sweeps").unwrap_or(f64::NAN);
    let run = PrecisionRun {
        precision,
        cells,
        sweeps,
        per_sweep: num(&synth_line, "synth_s").unwrap_or(f64::NAN) / (sweeps * bounds),
        peak: num(&bench_line, "peak_rss_bytes").unwrap_or(f64::NAN),
        estimate: num(&synth_line, "memory_bytes").unwrap_or(f64::NAN),
        peak_estimate: num(&synth_line, "memory_peak_estimate_bytes").unwrap_or(f64::NAN),
        lower: list("p_robust"),
        upper: list("p_upper"),
    };
    records.push(rec);
    Ok(run)
}

/// f32 against f64, each run in its own `bench_large synth` process: on the paper grid to
/// convergence, f64 and f32 alternated twice (seconds per sweep, peak RSS, bounds); the peak
/// RSS against the estimate on [`MEMORY_SHAPES`] (two sweeps each); both bounds on
/// [`PRECISION_GRID`] ([`PRECISION_SWEEPS`] sweeps of each).
fn precision_section(large: &Path, md: &mut String, records: &mut Vec<Record>) -> Result {
    let mut paper = Vec::new();
    for _ in 0..2 {
        for precision in ["f64", "f32"] {
            paper.push(precision_run(large, PAPER, precision, &[], records)?);
        }
    }
    let _ = writeln!(
        md,
        "## f32 against f64 on the paper grid {PAPER} (`bench_large synth --precision`, lower bound to convergence, alternated twice)\n\n\
         | precision | sweeps | s per sweep | peak RSS GiB | peak estimate GiB | peak / estimate | p_robust (x₀¹, x₀²) |\n|---|---|---|---|---|---|---|"
    );
    for r in &paper {
        let _ = writeln!(
            md,
            "| {} | {} | {:.2} | {} | {} | {:.3} | {:?} |",
            r.precision,
            r.sweeps,
            r.per_sweep,
            gib(Some(r.peak)),
            gib(Some(r.peak_estimate)),
            r.peak / r.peak_estimate,
            r.lower
        );
    }
    let best = |p: &str, f: &dyn Fn(&PrecisionRun) -> f64| {
        paper.iter().filter(|r| r.precision == p).map(f).fold(f64::INFINITY, f64::min)
    };
    let (t64, t32) = (best("f64", &|r| r.per_sweep), best("f32", &|r| r.per_sweep));
    let (m64, m32) = (best("f64", &|r| r.peak), best("f32", &|r| r.peak));
    let gap = |i: usize| {
        let (a, b) = (&paper[0].lower, &paper[1].lower);
        a.get(i).zip(b.get(i)).map_or(f64::NAN, |(x, y)| x - y)
    };
    let _ = writeln!(
        md,
        "\nf64 / f32 time per sweep (best run of each): **{:.2}×**; peak RSS f32 / f64: **{:.3}**; lower bound f64 − f32 at x₀¹, x₀²: {:.2e}, {:.2e}.\n",
        t64 / t32,
        m32 / m64,
        gap(0),
        gap(1),
    );
    let _ = writeln!(
        md,
        "### Peak RSS against the estimate (`memory_peak_estimate_bytes`: the resident set when the synthesis is checked plus `memory_bytes`), two sweeps\n\n\
         | cells | precision | estimate beyond the labelling MiB | peak estimate MiB | peak RSS MiB | peak / estimate |\n|---|---|---|---|---|---|"
    );
    let mib = |b: f64| b / (1u64 << 20) as f64;
    for cells in MEMORY_SHAPES {
        for precision in ["f64", "f32"] {
            let r = precision_run(large, cells, precision, &["--sweeps", "2"], records)?;
            let _ = writeln!(
                md,
                "| {} | {} | {:.1} | {:.1} | {:.1} | {:.3} |",
                r.cells,
                r.precision,
                mib(r.estimate),
                mib(r.peak_estimate),
                mib(r.peak),
                r.peak / r.peak_estimate
            );
        }
    }
    for r in paper.iter().take(2) {
        let _ = writeln!(
            md,
            "| {} | {} | {:.1} | {:.1} | {:.1} | {:.3} |",
            r.cells,
            r.precision,
            mib(r.estimate),
            mib(r.peak_estimate),
            mib(r.peak),
            r.peak / r.peak_estimate
        );
    }
    let mut both = Vec::new();
    for precision in ["f64", "f32"] {
        both.push(precision_run(
            large,
            PRECISION_GRID,
            precision,
            &["--sweeps", PRECISION_SWEEPS, "--upper-bound"],
            records,
        )?);
    }
    let _ = writeln!(
        md,
        "\n### Both bounds on {PRECISION_GRID} ({PRECISION_SWEEPS} sweeps of each)\n\n\
         | precision | s per sweep | p_robust (x₀¹, x₀²) | p_upper (x₀¹, x₀²) |\n|---|---|---|---|"
    );
    for r in &both {
        let _ = writeln!(
            md,
            "| {} | {:.3} | {:?} | {:?} |",
            r.precision, r.per_sweep, r.lower, r.upper
        );
    }
    if let [a, b] = &both[..] {
        let diff = |x: &[f64], y: &[f64]| -> Vec<String> {
            x.iter().zip(y).map(|(u, v)| format!("{:.2e}", u - v)).collect()
        };
        let _ = writeln!(
            md,
            "\nLower bound f64 − f32 at x₀: {:?}; upper bound f32 − f64: {:?} (f32 stays on the safe side when both are ≥ 0).\n",
            diff(&a.lower, &b.lower),
            diff(&b.upper, &a.upper),
        );
    }
    route_section(large, md, records)
}

/// One backup per route (both operators, f64 and f32) on [`ROUTE_GRID`], each in its own
/// process with the FMA peak of both precisions measured in it (`--roofline`). The reference
/// peak of a precision is the best of every measurement of this section: on a shared host one
/// measurement can read low, which would flatter the fraction.
fn route_section(large: &Path, md: &mut String, records: &mut Vec<Record>) -> Result {
    let mut rows = Vec::new();
    for gridding in ["exact", "compatible"] {
        for precision in ["f64", "f32"] {
            let rec = capture(
                "bench_large backup --precision",
                Command::new(large).args([
                    "backup",
                    "--cells",
                    ROUTE_GRID,
                    "--gridding",
                    gridding,
                    "--reps",
                    "3",
                    "--roofline",
                    "--precision",
                    precision,
                ]),
            )?;
            let line = rec.lines.last().cloned().unwrap_or_default();
            records.push(rec);
            rows.push((gridding, precision, line));
        }
    }
    let best = |key: &str| rows.iter().filter_map(|(_, _, l)| num(l, key)).fold(f64::NAN, f64::max);
    let (peak64, peak32) = (best("peak_fma_gflops"), best("peak_fma_gflops_f32"));
    let _ = writeln!(
        md,
        "### One backup per route on {ROUTE_GRID} (`bench_large backup --roofline --precision`, median of 3)\n\n\
         FMA peak of this machine, best of the section's measurements: {peak64:.1} GFlop/s in f64, \
         {peak32:.1} in f32. GFlop/s count the dense contractions (2·n·Σ axis lengths per input), \
         as the scaling table does.\n\n\
         | operator | precision | ns per cell | GFlop/s | fraction of its precision's FMA peak |\n|---|---|---|---|---|"
    );
    for (gridding, precision, line) in &rows {
        let gflops = num(line, "gflops").unwrap_or(f64::NAN);
        let peak = if *precision == "f32" { peak32 } else { peak64 };
        let _ = writeln!(
            md,
            "| {gridding} | {precision} | {:.1} | {gflops:.1} | {:.1} % |",
            num(line, "ns_per_cell").unwrap_or(f64::NAN),
            100.0 * gflops / peak
        );
    }
    md.push('\n');
    Ok(())
}

/// `--precision-only`: the comparison alone, printed and written to `bench/precision.md`.
fn finish_precision_only(
    out_dir: &Path,
    md: &str,
    records: &[Record],
    start: Instant,
    load_before: &str,
) -> Result {
    let mut text = format!(
        "# f32 against f64\n\nMachine: {}; commit {}; load {} before, {} after; {:.0} s.\n\n{md}",
        machine(),
        commit(),
        load_before,
        load_average(),
        start.elapsed().as_secs_f64()
    );
    text.push_str("Commands:\n\n");
    for r in records {
        let _ = writeln!(text, "- `{}`", r.command);
    }
    std::fs::create_dir_all(out_dir)
        .map_err(|e| XtaskError::Failed(format!("{}: {e}", out_dir.display())))?;
    let path = out_dir.join("precision.md");
    std::fs::write(&path, &text)
        .map_err(|e| XtaskError::Failed(format!("{}: {e}", path.display())))?;
    eprintln!("{text}");
    Ok(())
}
