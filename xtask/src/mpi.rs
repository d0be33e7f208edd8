//! `cargo xtask mpi-check`: the distributed value iteration (`surrogate synth --distributed`,
//! feature `mpi`) against the single-process run, and the kill test; `cargo xtask bench
//! --mpi`: 2 ranks × 1 thread against 1 process × 2 threads.
//!
//! ```text
//! cargo xtask mpi-check [--cells a,b,c,d]
//! cargo xtask bench --mpi [--mpi-cells a,b,c,d] [--mpi-sweeps N]
//! ```
//!
//! `mpi-check` installs the Debian packages (OpenMPI and libclang for rsmpi's bindings) when
//! they are missing, builds `surrogate` in release with `--features mpi`, runs the
//! intersection on a small grid (with the upper bound and `--save`) in one process and under
//! `mpirun -np 2` and `-np 4` (oversubscribed, one thread per rank), and requires every file
//! of the saved folders and the JSON's bound fields to be byte-identical. Then it starts a
//! long 2-rank run, kills one rank with SIGKILL and requires every rank to stop within
//! [`KILL_LIMIT_S`] seconds with the one-line message of the surviving rank. Last the
//! per-rank checkpoints ([`checkpoint_test`]): a 2-rank run killed after its first
//! checkpoint and resumed must give the uninterrupted run's bytes, and a resume with 4 ranks
//! from it must be refused by every rank with exit code 2.

// xtask reports progress on stderr.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use crate::{Result, XtaskError, cargo, run_step, scenario_features, target_dir};

/// The Debian packages rsmpi builds against.
pub(crate) const MPI_PACKAGES: [&str; 3] = ["libopenmpi-dev", "openmpi-bin", "libclang-dev"];

/// The grid of the check: divisible by 4 along the split axes 0 and 2.
const CHECK_CELLS: &str = "8,12,8,12";

/// Seconds within which every rank must have stopped after one is killed.
const KILL_LIMIT_S: f64 = 10.0;

fn failed(msg: impl Into<String>) -> XtaskError {
    XtaskError::Failed(msg.into())
}

fn have_packages() -> bool {
    Command::new("dpkg")
        .arg("-s")
        .args(MPI_PACKAGES)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// Installs [`MPI_PACKAGES`] when missing (as root, with apt-get).
pub(crate) fn ensure_packages() -> Result {
    if have_packages() {
        return Ok(());
    }
    let is_root =
        Command::new("id").arg("-u").output().map(|o| o.stdout.starts_with(b"0")).unwrap_or(false);
    if !is_root || !Path::new("/usr/bin/apt-get").exists() {
        return Err(failed(format!(
            "the MPI packages are missing and cannot be installed here (not root or no apt-get): {}",
            MPI_PACKAGES.join(" ")
        )));
    }
    eprintln!("xtask: installing {}", MPI_PACKAGES.join(" "));
    let _ = Command::new("apt-get").args(["update", "-qq"]).status();
    run_step(
        "apt-get install the MPI packages",
        Command::new("apt-get")
            .env("DEBIAN_FRONTEND", "noninteractive")
            .args(["install", "-y", "-qq"])
            .args(MPI_PACKAGES),
    )
}

/// Builds the release binary with the feature `mpi`; returns its path.
pub(crate) fn build() -> Result<PathBuf> {
    ensure_packages()?;
    let mut features = scenario_features();
    features.extend(["-p".into(), "surrogate".into(), "--features".into(), "mpi".into()]);
    run_step(
        "cargo build --release -p surrogate --features mpi",
        cargo().args(["build", "--release"]).args(&features),
    )?;
    Ok(target_dir().join("release").join("surrogate"))
}

/// `mpirun` as root and oversubscribed (2 cores here), one thread per rank.
fn mpirun(ranks: usize) -> Command {
    let mut c = Command::new("mpirun");
    c.args(["--allow-run-as-root", "--oversubscribe", "-np", &ranks.to_string()]);
    // OpenMPI's shared-memory transport; no network interfaces needed.
    c.env("OMPI_MCA_btl", "self,vader");
    c
}

fn synth_args(cells: &str, extra: &[&str]) -> Vec<String> {
    let mut a: Vec<String> = [
        "synth",
        "--scenario",
        "intersection",
        "--cells",
        cells,
        "--delta",
        "const:0.001",
        "--upper-bound",
        "--json",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    a.extend(extra.iter().map(|s| s.to_string()));
    a
}

/// Runs a command and returns its stdout (the JSON line), failing on a non-zero exit.
fn run_json(what: &str, cmd: &mut Command) -> Result<serde_like::Json> {
    eprintln!("xtask: {what}");
    let out = cmd.output().map_err(|e| failed(format!("{what}: cannot start: {e}")))?;
    if !out.status.success() {
        return Err(failed(format!(
            "{what}: failed ({}): {}",
            out.status,
            String::from_utf8_lossy(&out.stderr).trim()
        )));
    }
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    let line = text.lines().rev().find(|l| l.starts_with('{')).unwrap_or("").to_string();
    if line.is_empty() {
        return Err(failed(format!("{what}: no JSON on stdout: {text}")));
    }
    Ok(serde_like::Json(line))
}

/// Minimal access to the JSON line: xtask links no JSON crate, and the fields compared are
/// the raw text of each top-level key's value.
mod serde_like {
    pub(crate) struct Json(pub(crate) String);

    impl Json {
        /// The raw text of the value of top-level `key` (balanced brackets, strings
        /// skipped), or `None`.
        pub(crate) fn raw(&self, key: &str) -> Option<&str> {
            let s = self.0.as_str();
            let b = s.as_bytes();
            let mut depth = 0i32;
            let mut i = 0;
            let mut in_str = false;
            while i < b.len() {
                let c = b[i];
                if in_str {
                    if c == b'\\' {
                        i += 2;
                        continue;
                    }
                    if c == b'"' {
                        in_str = false;
                    }
                    i += 1;
                    continue;
                }
                match c {
                    b'"' => {
                        let pat = format!("\"{key}\":");
                        if depth == 1 && s[i..].starts_with(&pat) {
                            let start = i + pat.len();
                            return Some(&s[start..value_end(b, start)]);
                        }
                        in_str = true;
                    }
                    b'{' | b'[' => depth += 1,
                    b'}' | b']' => depth -= 1,
                    _ => {}
                }
                i += 1;
            }
            None
        }
    }

    fn value_end(b: &[u8], start: usize) -> usize {
        let mut depth = 0i32;
        let mut in_str = false;
        let mut i = start;
        while i < b.len() {
            let c = b[i];
            if in_str {
                if c == b'\\' {
                    i += 2;
                    continue;
                }
                if c == b'"' {
                    in_str = false;
                }
            } else {
                match c {
                    b'"' => in_str = true,
                    b'{' | b'[' => depth += 1,
                    b'}' | b']' if depth == 0 => return i,
                    b'}' | b']' => depth -= 1,
                    b',' if depth == 0 => return i,
                    _ => {}
                }
            }
            i += 1;
        }
        b.len()
    }
}

/// The JSON fields that carry the bounds (everything but timings, paths and the
/// distributed run's own report).
const BOUND_FIELDS: [&str; 11] = [
    "p_robust",
    "p_upper",
    "first_input",
    "sweeps",
    "residual",
    "stop_reason",
    "p_robust_by_initial",
    "initial_states",
    "sccs",
    "delta_range",
    "n_cells",
];

/// Every file of `a` equals the file of the same name in `b`, byte for byte; returns the
/// number of files and bytes compared.
fn same_folders(a: &Path, b: &Path) -> Result<(usize, u64)> {
    let mut names: Vec<_> = std::fs::read_dir(a)
        .map_err(|e| failed(format!("{}: {e}", a.display())))?
        .filter_map(|e| e.ok().map(|e| e.file_name()))
        .collect();
    names.sort();
    let mut bytes = 0;
    for n in &names {
        let (x, y) = (std::fs::read(a.join(n)), std::fs::read(b.join(n)));
        match (x, y) {
            (Ok(x), Ok(y)) if x == y => bytes += x.len() as u64,
            (Ok(_), Ok(_)) => {
                return Err(failed(format!(
                    "{} and {} differ",
                    a.join(n).display(),
                    b.join(n).display()
                )));
            }
            (x, y) => {
                return Err(failed(format!(
                    "{}: {:?} / {:?}",
                    n.to_string_lossy(),
                    x.err(),
                    y.err()
                )));
            }
        }
    }
    let other = std::fs::read_dir(b).map_err(|e| failed(format!("{}: {e}", b.display())))?.count();
    if other != names.len() {
        return Err(failed(format!(
            "{} has {other} files, {} has {}",
            b.display(),
            a.display(),
            names.len()
        )));
    }
    Ok((names.len(), bytes))
}

/// `cargo xtask mpi-check`.
pub(crate) fn check(args: &[String]) -> Result {
    let mut cells = CHECK_CELLS.to_string();
    let mut it = args.iter();
    while let Some(a) = it.next() {
        match a.as_str() {
            "--cells" => {
                cells = it
                    .next()
                    .ok_or_else(|| XtaskError::Usage("--cells needs a,b,c,d".into()))?
                    .clone()
            }
            other => return Err(XtaskError::Usage(format!("mpi-check: unknown option '{other}'"))),
        }
    }
    let bin = build()?;
    let work = target_dir().join("mpi-check");
    let _ = std::fs::remove_dir_all(&work);
    std::fs::create_dir_all(&work).map_err(|e| failed(format!("{}: {e}", work.display())))?;
    let save = |name: &str| work.join(name).display().to_string();

    let single_dir = save("single");
    let single = run_json(
        "one process, 2 threads",
        Command::new(&bin)
            .args(["--threads", "2"])
            .args(synth_args(&cells, &["--save", &single_dir])),
    )?;
    for ranks in [2usize, 4] {
        let dir = save(&format!("ranks{ranks}"));
        let got = run_json(
            &format!("mpirun -np {ranks}, 1 thread per rank"),
            mpirun(ranks)
                .arg(&bin)
                .args(["--threads", "1"])
                .args(synth_args(&cells, &["--save", &dir, "--distributed"])),
        )?;
        for key in BOUND_FIELDS {
            let (a, b) = (single.raw(key), got.raw(key));
            if a.is_none() || a != b {
                return Err(failed(format!(
                    "{ranks} ranks: JSON field {key}: {b:?}, one process: {a:?}"
                )));
            }
        }
        let (files, bytes) = same_folders(Path::new(&single_dir), Path::new(&dir))?;
        let dist = got.raw("distributed").unwrap_or("null");
        eprintln!(
            "xtask: {ranks} ranks: the {} JSON bound fields and the {files} saved files ({bytes} bytes) are byte-identical to one process; {dist}",
            BOUND_FIELDS.len()
        );
    }
    kill_test(&bin, &cells)?;
    checkpoint_test(&bin, &cells, &work)
}

/// Sweeps of the checkpoint test's runs (per SCC and bound) and the sweeps between
/// checkpoints: long enough that the interrupted run is killed after its first checkpoint
/// and well before its end, short enough for CI.
const CKPT_SWEEPS: &str = "1500";
const CKPT_EVERY: &str = "100";

/// Checkpoint and resume over 2 ranks: an uninterrupted run with checkpoints; the same run
/// killed (SIGKILL of one rank) once its first manifest is written, then resumed; the JSON's
/// bound fields and every saved file byte-identical. Then a resume of that 2-rank
/// checkpoint with 4 ranks, refused by every rank with exit code 2.
fn checkpoint_test(bin: &Path, cells: &str, work: &Path) -> Result {
    let t0 = Instant::now();
    let d = |name: &str| work.join(name).display().to_string();
    let (ref_ckpt, ref_save, ckpt, save) =
        (d("ckpt-ref"), d("ckpt-ref-save"), d("ckpt"), d("ckpt-resumed-save"));
    let args = |ckpt: &str, save: &str, extra: &[&str]| {
        let mut a =
            vec!["--sweeps", CKPT_SWEEPS, "--checkpoint", ckpt, "--checkpoint-every", CKPT_EVERY];
        a.extend_from_slice(&["--save", save, "--distributed"]);
        a.extend_from_slice(extra);
        synth_args(cells, &a)
    };
    let reference = run_json(
        "checkpoint test: mpirun -np 2 with checkpoints, uninterrupted",
        mpirun(2).arg(bin).args(["--threads", "1"]).args(args(&ref_ckpt, &ref_save, &[])),
    )?;
    let t_ref = t0.elapsed().as_secs_f64();
    eprintln!("xtask: checkpoint test: mpirun -np 2 with checkpoints, killed after its first");
    let mut child = mpirun(2)
        .arg(bin)
        .args(["--threads", "1"])
        .args(args(&ckpt, &d("ckpt-killed-save"), &[]))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .map_err(|e| failed(format!("mpirun: {e}")))?;
    let manifest = Path::new(&ckpt).join("ranks.manifest");
    let start = Instant::now();
    while !manifest.exists() {
        if let Ok(Some(status)) = child.try_wait() {
            return Err(failed(format!(
                "checkpoint test: the run ended ({status}) before its first checkpoint"
            )));
        }
        if start.elapsed() > Duration::from_secs(120) {
            let _ = child.kill();
            return Err(failed("checkpoint test: no manifest within 120 s"));
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let ranks = surrogate_children(child.id());
    let Some(victim) = ranks.last() else {
        let _ = child.kill();
        return Err(failed("checkpoint test: the ranks are gone before the kill"));
    };
    let _ = Command::new("kill").args(["-9", &victim.to_string()]).status();
    let status = child.wait().map_err(|e| failed(format!("mpirun: {e}")))?;
    if status.success() {
        return Err(failed(
            "checkpoint test: the run finished before the kill (raise CKPT_SWEEPS)",
        ));
    }
    let manifest_text = std::fs::read_to_string(&manifest).unwrap_or_default();
    let manifest_line =
        |name: &str| manifest_text.lines().find_map(|l| l.strip_prefix(name).map(str::to_string));
    let generation = manifest_line("generation ").unwrap_or_default();
    // The sweeps the killed run's last manifest records ("sweep <bound> scc S sweep K done N").
    let done: Option<u64> =
        manifest_line("sweep ").and_then(|l| l.rsplit(' ').next().and_then(|n| n.parse().ok()));
    let t_kill = t0.elapsed().as_secs_f64() - t_ref;
    let resumed = run_json(
        "checkpoint test: mpirun -np 2 --resume",
        mpirun(2).arg(bin).args(["--threads", "1"]).args(args(&ckpt, &save, &["--resume"])),
    )?;
    let t_resume = t0.elapsed().as_secs_f64() - t_ref - t_kill;
    if resumed.raw("resumed") != Some("true") {
        return Err(failed(format!(
            "checkpoint test: the resumed run says resumed = {:?}",
            resumed.raw("resumed")
        )));
    }
    for key in BOUND_FIELDS {
        let (a, b) = (reference.raw(key), resumed.raw(key));
        if a.is_none() || a != b {
            return Err(failed(format!(
                "checkpoint test: JSON field {key}: resumed {b:?}, uninterrupted {a:?}"
            )));
        }
    }
    // A real resume: it starts at the manifest's sweep and runs only the rest (a run from
    // scratch would give the same bits, so the bytes alone cannot tell).
    let count = |j: &serde_like::Json, key: &str| j.raw(key).and_then(|v| v.parse::<u64>().ok());
    let (at, rest, all) = (
        count(&resumed, "resumed_at_sweep"),
        count(&resumed, "sweeps_this_run"),
        count(&reference, "sweeps_this_run"),
    );
    match (done, at, rest, all) {
        (Some(d), Some(a), Some(r), Some(t)) if d > 0 && a == d && a + r == t => {}
        _ => {
            return Err(failed(format!(
                "checkpoint test: the manifest records {done:?} sweeps done; the resumed run \
                 says it resumed at {at:?} and ran {rest:?} sweeps of the uninterrupted {all:?}"
            )));
        }
    }
    let (files, bytes) = same_folders(Path::new(&ref_save), Path::new(&save))?;
    eprintln!(
        "xtask: checkpoint test: killed after checkpoint generation {generation}, resumed at sweep {}: the {} JSON bound fields and the {files} saved files ({bytes} bytes) are byte-identical to the uninterrupted run (uninterrupted {t_ref:.1} s, killed run {t_kill:.1} s, resume {t_resume:.1} s)",
        resumed.raw("resumed_at_sweep").unwrap_or("?"),
        BOUND_FIELDS.len()
    );
    // Another P: refused by every rank.
    let t1 = Instant::now();
    let out = mpirun(4)
        .arg(bin)
        .args(["--threads", "1"])
        .args(args(&ckpt, &d("ckpt-refused-save"), &["--resume"]))
        .output()
        .map_err(|e| failed(format!("mpirun: {e}")))?;
    let stderr = String::from_utf8_lossy(&out.stderr);
    // The ranks' lines may interleave on the shared stderr: count the messages.
    let refusal = "rank 0: the checkpoint in";
    let want = "was written by 2 ranks, this run has 4";
    let count = stderr.matches(want).count();
    // Every rank has the refusal, but the launcher ends the job once the first rank exits 2:
    // a rank it stops before that rank has printed says so instead (its SIGTERM handler).
    let stopped = stderr.matches("stopped by the MPI launcher").count();
    let line = stderr.lines().find(|l| l.contains(refusal) && l.contains(want)).unwrap_or("");
    if out.status.code() != Some(2) || count == 0 || count + stopped < 4 {
        return Err(failed(format!(
            "checkpoint test: resume with 4 ranks from 2: mpirun {}, {count} refusal lines and {stopped} ranks stopped by the launcher (want exit 2, a refusal, and a line from each of the 4 ranks); stderr:\n{stderr}",
            out.status
        )));
    }
    eprintln!(
        "xtask: checkpoint test: resume of the 2-rank checkpoint with 4 ranks refused ({count} ranks printed the refusal, {stopped} were stopped by the launcher after the first exit 2), mpirun exit 2, {:.1} s: {}",
        t1.elapsed().as_secs_f64(),
        line.find("--resume:").map_or(line, |i| &line[i..]).trim()
    );
    Ok(())
}

/// The children of `pid` named `surrogate` (from /proc).
fn surrogate_children(pid: u32) -> Vec<u32> {
    let mut out = Vec::new();
    let Ok(entries) = std::fs::read_dir("/proc") else { return out };
    for e in entries.flatten() {
        let Some(child) = e.file_name().to_str().and_then(|s| s.parse::<u32>().ok()) else {
            continue;
        };
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{child}/stat")) else { continue };
        // pid (comm) state ppid …
        let Some(close) = stat.rfind(')') else { continue };
        let comm = &stat[stat.find('(').map_or(0, |i| i + 1)..close];
        let ppid = stat[close + 1..].split_whitespace().nth(1).and_then(|s| s.parse::<u32>().ok());
        if comm == "surrogate" && ppid == Some(pid) {
            out.push(child);
        }
    }
    out.sort_unstable();
    out
}

/// A long 2-rank run; one rank killed with SIGKILL once both are in the value iteration;
/// every rank must stop within [`KILL_LIMIT_S`].
fn kill_test(bin: &Path, cells: &str) -> Result {
    eprintln!("xtask: kill test: mpirun -np 2, one rank killed with SIGKILL");
    let mut child = mpirun(2)
        .arg(bin)
        .args(["--threads", "1"])
        .args(synth_args(cells, &["--sweeps", "1000000", "--distributed"]))
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| failed(format!("mpirun: {e}")))?;
    let start = Instant::now();
    let mut ranks = Vec::new();
    while ranks.len() < 2 && start.elapsed() < Duration::from_secs(60) {
        std::thread::sleep(Duration::from_millis(100));
        ranks = surrogate_children(child.id());
    }
    if ranks.len() < 2 {
        let _ = child.kill();
        return Err(failed("kill test: the two ranks did not start within 60 s"));
    }
    // Past the preparation (a second or so on this grid), inside the sweeps.
    std::thread::sleep(Duration::from_secs(4));
    if let Ok(Some(status)) = child.try_wait() {
        return Err(failed(format!("kill test: the run ended before the kill ({status})")));
    }
    let victim = ranks[1];
    let killed = Instant::now();
    run_step(&format!("kill -9 {victim}"), Command::new("kill").args(["-9", &victim.to_string()]))?;
    let status = loop {
        if let Some(s) = child.try_wait().map_err(|e| failed(format!("mpirun: {e}")))? {
            break s;
        }
        if killed.elapsed() > Duration::from_secs_f64(KILL_LIMIT_S) {
            let _ = child.kill();
            return Err(failed(format!(
                "kill test: mpirun still running {KILL_LIMIT_S} s after the kill (a hang)"
            )));
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let secs = killed.elapsed().as_secs_f64();
    let mut stderr = String::new();
    if let Some(mut e) = child.stderr.take() {
        use std::io::Read;
        let _ = e.read_to_string(&mut stderr);
    }
    // The ranks may still be exiting when mpirun returns: give them until the limit.
    let alive = || -> Vec<u32> {
        ranks.iter().copied().filter(|p| Path::new(&format!("/proc/{p}")).exists()).collect()
    };
    while !alive().is_empty() && killed.elapsed() < Duration::from_secs_f64(KILL_LIMIT_S) {
        std::thread::sleep(Duration::from_millis(50));
    }
    let secs_all = killed.elapsed().as_secs_f64();
    let survivors_alive = alive();
    if !survivors_alive.is_empty() {
        return Err(failed(format!("kill test: ranks {survivors_alive:?} still alive")));
    }
    let line = stderr.lines().find(|l| l.contains("stopped by the MPI launcher"));
    if status.success() || line.is_none() {
        return Err(failed(format!(
            "kill test: mpirun exited with {status} after {secs:.2} s without the survivor's message; stderr:\n{stderr}"
        )));
    }
    eprintln!(
        "xtask: kill test: mpirun ended {secs:.2} s and every rank {secs_all:.2} s after the kill; mpirun {status}; survivor: {}",
        line.unwrap_or("")
    );
    Ok(())
}

/// `cargo xtask bench --mpi`: seconds per sweep of 2 ranks × 1 thread against 1 process ×
/// 2 threads on the same grid, and the transposes' share (printed; returns the lines).
pub(crate) fn bench(cells: &str, sweeps: usize) -> Result<Vec<String>> {
    let bin = build()?;
    let sweeps_s = sweeps.to_string();
    let extra = ["--sweeps", sweeps_s.as_str(), "--delta", "const:0.001"];
    let args = |distributed: bool| {
        let mut a: Vec<String> =
            ["synth", "--scenario", "intersection", "--cells", cells, "--json"]
                .iter()
                .map(|s| s.to_string())
                .collect();
        a.extend(extra.iter().map(|s| s.to_string()));
        if distributed {
            a.push("--distributed".into());
        }
        a
    };
    let single = run_json(
        "bench: 1 process × 2 threads",
        Command::new(&bin).args(["--threads", "2"]).args(args(false)),
    )?;
    let dist = run_json(
        "bench: mpirun -np 2 × 1 thread",
        mpirun(2).arg(&bin).args(["--threads", "1"]).args(args(true)),
    )?;
    let num = |j: &serde_like::Json, k: &str| j.raw(k).and_then(|v| v.parse::<f64>().ok());
    let sweeps_done = num(&single, "sweeps_this_run").unwrap_or(f64::NAN);
    let (s1, s2) = (num(&single, "synth_s"), num(&dist, "synth_s"));
    let same =
        single.raw("p_robust") == dist.raw("p_robust") && single.raw("sccs") == dist.raw("sccs");
    let mut lines = vec![format!(
        "grid {cells}: {sweeps_done} sweeps; 1 process × 2 threads {:.3} s per sweep; 2 ranks × 1 thread {:.3} s per sweep; bounds identical: {same}",
        s1.unwrap_or(f64::NAN) / sweeps_done,
        s2.unwrap_or(f64::NAN) / sweeps_done
    )];
    lines.push(format!("distributed (rank 0): {}", dist.raw("distributed").unwrap_or("null")));
    for l in &lines {
        eprintln!("xtask: {l}");
    }
    Ok(lines)
}
