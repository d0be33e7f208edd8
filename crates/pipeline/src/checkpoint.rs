//! Checkpoints of long value iterations (`surrogate synth --checkpoint DIR
//! [--checkpoint-every N] [--resume]`).
//!
//! Every `N` sweeps the complete iteration state ([`synth::SynthState`]: the value arrays of
//! all active DFA states, the packed policy, the SCC in progress and its sweep count, the
//! reports of finished SCCs, and during the upper-bound iteration the finished lower one) is
//! written to `DIR/state.bin`, atomically: into a temporary sibling, flushed and synced,
//! then renamed, so a kill at any moment leaves either the previous or the new checkpoint.
//! `--resume` reads it back and continues bit-identically ([`synth::synthesize_from`]).
//!
//! `state.bin` (little-endian): the magic `SURROGATE-CHECKPOINT-1\n`, the fingerprint of the
//! inputs (length-prefixed UTF-8: the model file, the settings, the δ), the state, and a
//! trailing FNV-1a checksum of everything before it. A checkpoint whose fingerprint differs
//! from the current run's is refused: resuming it would not continue the same iteration.
//!
//! Before a resume the decoded state is checked as well ([`validate`]): every value (of the
//! bound being iterated and of a finished lower one) is a number in [0, 1], every policy
//! entry an input index, every residual a number ≥ 0 (or ∞), and no sweep count exceeds the
//! run's sweep cap; a state that fails is refused with the file and the first offending
//! entry. `state.bin` must be a regular file.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use gmdp_core::DfaStateId;
use synth::{
    Bound, Checkpoint, Observer, PackedInputs, Policy, SccReport, StopReason, SweepEvent,
    SynthState,
};

use crate::error::{PipelineError, Result};

/// Returns a decoding or validation failure (a one-line message).
macro_rules! fail {
    ($($fmt:tt)+) => {
        return Err(format!($($fmt)+))
    };
}

/// What [`decode`] and [`validate`] return: the message says what is wrong with the file.
pub type CheckResult<T> = std::result::Result<T, String>;

const MAGIC: &[u8] = b"SURROGATE-CHECKPOINT-1\n";

/// The manifest of a distributed run's checkpoint folder (`crate::rank_checkpoint`; named
/// here so that a single-process `--resume` can say what the folder holds).
pub const RANK_MANIFEST: &str = "ranks.manifest";

/// The checkpoint file inside a checkpoint folder.
pub fn state_path(dir: &Path) -> PathBuf {
    dir.join("state.bin")
}

pub(crate) fn checksum(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in bytes {
        h ^= *b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

struct Enc(Vec<u8>);

impl Enc {
    fn u64(&mut self, v: u64) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn f64(&mut self, v: f64) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn u8(&mut self, v: u8) {
        self.0.push(v);
    }
    fn f64s(&mut self, v: &[f64]) {
        self.u64(v.len() as u64);
        self.0.reserve(v.len() * 8);
        for x in v {
            self.f64(*x);
        }
    }
    fn arrays(&mut self, arrays: &[Vec<f64>]) {
        self.u64(arrays.len() as u64);
        for a in arrays {
            self.f64s(a);
        }
    }
    fn reports(&mut self, reports: &[SccReport]) {
        self.u64(reports.len() as u64);
        for r in reports {
            self.u64(r.states.len() as u64);
            for q in &r.states {
                self.u64(q.index() as u64);
            }
            self.u8(u8::from(r.cyclic));
            self.u64(r.sweeps as u64);
            let (kind, residual) = match r.stop {
                StopReason::Converged { residual } => (0, residual),
                StopReason::IterationCap { residual } => (1, residual),
                StopReason::SweepCount { residual } => (2, residual),
            };
            self.u8(kind);
            self.f64(residual);
        }
    }
}

struct Dec<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl Dec<'_> {
    fn take(&mut self, n: usize) -> CheckResult<&[u8]> {
        if self.bytes.len() - self.at < n {
            fail!("truncated at byte {}", self.at);
        }
        let s = &self.bytes[self.at..self.at + n];
        self.at += n;
        Ok(s)
    }
    fn u64(&mut self) -> CheckResult<u64> {
        Ok(u64::from_le_bytes(self.take(8)?.try_into().expect("8 bytes")))
    }
    fn len(&mut self, max: usize) -> CheckResult<usize> {
        let v = self.u64()?;
        if v > max as u64 {
            fail!("length {v} at byte {} exceeds {max}", self.at - 8);
        }
        Ok(v as usize)
    }
    fn f64(&mut self) -> CheckResult<f64> {
        Ok(f64::from_le_bytes(self.take(8)?.try_into().expect("8 bytes")))
    }
    fn u8(&mut self) -> CheckResult<u8> {
        Ok(self.take(1)?[0])
    }
    fn f64s(&mut self) -> CheckResult<Vec<f64>> {
        let n = self.len((self.bytes.len() - self.at) / 8)?;
        (0..n).map(|_| self.f64()).collect()
    }
    fn arrays(&mut self) -> CheckResult<Vec<Vec<f64>>> {
        let n = self.len(1 << 20)?;
        (0..n).map(|_| self.f64s()).collect()
    }
    fn reports(&mut self) -> CheckResult<Vec<SccReport>> {
        let n = self.len(1 << 20)?;
        (0..n)
            .map(|_| {
                let k = self.len(1 << 20)?;
                let states = (0..k)
                    .map(|_| self.len(u32::MAX as usize).map(DfaStateId::new))
                    .collect::<CheckResult<Vec<_>>>()?;
                let cyclic = self.u8()? != 0;
                let sweeps = self.u64()? as usize;
                let kind = self.u8()?;
                let residual = self.f64()?;
                let stop = match kind {
                    0 => StopReason::Converged { residual },
                    1 => StopReason::IterationCap { residual },
                    2 => StopReason::SweepCount { residual },
                    other => fail!("unknown stop kind {other}"),
                };
                Ok(SccReport { states, cyclic, sweeps, stop })
            })
            .collect()
    }
}

/// Serialises a state with its fingerprint (see the module docs).
pub fn encode(state: &Checkpoint<'_>, fingerprint: &str) -> Vec<u8> {
    let mut e = Enc(Vec::new());
    e.0.extend_from_slice(MAGIC);
    e.u64(fingerprint.len() as u64);
    e.0.extend_from_slice(fingerprint.as_bytes());
    e.u8(match state.bound {
        Bound::Lower => 0,
        Bound::Upper => 1,
    });
    e.u64(state.slots.len() as u64);
    for q in state.slots {
        e.u64(q.index() as u64);
    }
    e.u64(state.scc as u64);
    e.u64(state.sweep as u64);
    e.arrays(state.values);
    e.reports(state.reports);
    let p = state.policy;
    e.u64(p.n_cells() as u64);
    e.u64(p.n_inputs() as u64);
    e.u64(p.n_dfa_states() as u64);
    for q in 0..p.n_dfa_states() {
        match p.table(DfaStateId::new(q)) {
            None => e.u8(0),
            Some(t) => {
                e.u8(1);
                e.u64(t.words().len() as u64);
                for w in t.words() {
                    e.u64(*w);
                }
            }
        }
    }
    match state.lower {
        None => e.u8(0),
        Some((arrays, reports)) => {
            e.u8(1);
            e.arrays(arrays);
            e.reports(reports);
        }
    }
    let sum = checksum(&e.0);
    e.u64(sum);
    e.0
}

/// Reads a state back; returns it with its fingerprint.
pub fn decode(bytes: &[u8]) -> CheckResult<(SynthState, String)> {
    if bytes.len() < MAGIC.len() + 16 || &bytes[..MAGIC.len()] != MAGIC {
        fail!("not a checkpoint file (bad magic)");
    }
    let (body, tail) = bytes.split_at(bytes.len() - 8);
    if checksum(body) != u64::from_le_bytes(tail.try_into().expect("8 bytes")) {
        fail!("checksum mismatch (damaged or truncated file)");
    }
    let mut d = Dec { bytes: body, at: MAGIC.len() };
    let flen = d.len(1 << 20)?;
    let fingerprint = String::from_utf8(d.take(flen)?.to_vec())
        .map_err(|_| "the fingerprint is not UTF-8 text".to_string())?;
    let bound = match d.u8()? {
        0 => Bound::Lower,
        1 => Bound::Upper,
        other => fail!("unknown bound {other}"),
    };
    let n_slots = d.len(1 << 20)?;
    let slots = (0..n_slots)
        .map(|_| d.len(u32::MAX as usize).map(DfaStateId::new))
        .collect::<CheckResult<Vec<_>>>()?;
    let scc = d.len(1 << 20)?;
    let sweep = d.u64()? as usize;
    let values = d.arrays()?;
    let reports = d.reports()?;
    let n_cells = d.len(u32::MAX as usize)?;
    let n_inputs = d.len(1 << 16)?;
    if n_inputs == 0 {
        fail!("a policy with no inputs");
    }
    let n_dfa = d.len(1 << 20)?;
    let bits = synth::bits_per_input(n_inputs) as u64;
    let expect_words = (n_cells as u64 * bits).div_ceil(64) as usize;
    let mut tables = Vec::with_capacity(n_dfa);
    for _ in 0..n_dfa {
        tables.push(match d.u8()? {
            0 => None,
            _ => {
                let n = d.len(expect_words)?;
                if n != expect_words {
                    fail!("a policy table has {n} words, expected {expect_words}");
                }
                let words = (0..n).map(|_| d.u64()).collect::<CheckResult<Vec<_>>>()?;
                Some(PackedInputs::from_words(n_cells, n_inputs, words))
            }
        });
    }
    let policy = Policy::from_tables(n_cells, n_inputs, tables);
    let lower = match d.u8()? {
        0 => None,
        _ => Some((d.arrays()?, d.reports()?)),
    };
    if d.at != body.len() {
        fail!("{} trailing bytes", body.len() - d.at);
    }
    Ok((SynthState { bound, slots, scc, sweep, values, reports, policy, lower }, fingerprint))
}

/// Checks the checkpoint folder before a run: without `--resume` it must not hold a
/// checkpoint unless `--force`; with `--resume` it must hold one. Returns the state to
/// resume from.
///
/// `sweep_cap` is the run's cap on the sweeps of one SCC (the fixed sweep count or the
/// maximum): a checkpoint that claims more is refused.
pub fn prepare(
    dir: &Path,
    resume: bool,
    force: bool,
    fingerprint: &str,
    sweep_cap: usize,
) -> Result<Option<SynthState>> {
    let path = state_path(dir);
    if resume {
        match std::fs::metadata(&path) {
            Ok(m) if !m.is_file() => {
                return Err(PipelineError::setting(
                    "--resume",
                    format!("{}: not a regular file", path.display()),
                ));
            }
            _ => {}
        }
        let bytes = std::fs::read(&path).map_err(|e| {
            let hint = if dir.join(RANK_MANIFEST).is_file() {
                " (the folder holds a distributed checkpoint: resume it with --distributed under mpirun)"
            } else {
                ""
            };
            PipelineError::setting(
                "--resume",
                format!("no checkpoint to resume in {} ({e}){hint}", dir.display()),
            )
        })?;
        let (state, found) = decode(&bytes)
            .map_err(|e| PipelineError::setting("--resume", format!("{}: {e}", path.display())))?;
        validate(&state, sweep_cap)
            .map_err(|e| PipelineError::setting("--resume", format!("{}: {e}", path.display())))?;
        if found != fingerprint {
            return Err(PipelineError::setting(
                "--resume",
                format!(
                    "the checkpoint in {} was written for other inputs (fingerprint {}, this run {}); \
                 resume with the same model and flags, or start over with --force",
                    dir.display(),
                    found,
                    fingerprint
                ),
            ));
        }
        return Ok(Some(state));
    }
    if !force {
        check_output_dir(dir, "--checkpoint")?;
    }
    Ok(None)
}

/// Checks a decoded state's content (module docs): values in [0, 1], policy entries below
/// the number of inputs, residuals not NaN and ≥ 0, sweep counts within `sweep_cap`.
pub fn validate(state: &SynthState, sweep_cap: usize) -> CheckResult<()> {
    let arrays = |what: &str, arrays: &[Vec<f64>]| -> CheckResult<()> {
        for (k, a) in arrays.iter().enumerate() {
            if let Some((cell, v)) = a.iter().enumerate().find(|(_, v)| !(0.0..=1.0).contains(*v)) {
                fail!("{what} array {k}, cell {cell}: {v} is not a probability in [0, 1]");
            }
        }
        Ok(())
    };
    let reports = |what: &str, reports: &[SccReport]| -> CheckResult<()> {
        for (k, r) in reports.iter().enumerate() {
            if r.sweeps > sweep_cap {
                fail!(
                    "{what} SCC report {k}: {} sweeps, more than the run's cap of {sweep_cap}",
                    r.sweeps
                );
            }
            let res = r.stop.residual();
            if !(res >= 0.0) {
                fail!("{what} SCC report {k}: residual {res} is not a number ≥ 0");
            }
        }
        Ok(())
    };
    arrays("value", &state.values)?;
    reports("finished", &state.reports)?;
    if state.sweep > sweep_cap {
        fail!("{} sweeps in the current SCC, more than the run's cap of {sweep_cap}", state.sweep);
    }
    if let Some((lower, lower_reports)) = &state.lower {
        arrays("lower-bound value", lower)?;
        reports("lower-bound", lower_reports)?;
    }
    let p = &state.policy;
    for q in 0..p.n_dfa_states() {
        if let Some(t) = p.table(DfaStateId::new(q)) {
            PackedInputs::try_from_words(p.n_cells(), p.n_inputs(), t.words().to_vec(), q)
                .map_err(|e| e.to_string())?;
        }
    }
    Ok(())
}

/// Refuses to write checkpoints into an existing, non-empty folder (the `--force` rule; the
/// caller checks `force`).
pub fn check_output_dir(dir: &Path, flag: &str) -> Result<()> {
    match std::fs::read_dir(dir) {
        Ok(mut entries) => {
            if entries.next().is_some() {
                return Err(PipelineError::setting(
                    format!("{flag} {}", dir.display()),
                    "the folder exists and is not empty; pass --force to overwrite it",
                ));
            }
            Ok(())
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::NotADirectory => Err(PipelineError::setting(
            format!("{flag} {}", dir.display()),
            "exists and is not a folder",
        )),
        Err(e) => Err(PipelineError::io(format!("{flag} {}", dir.display()), dir, e)),
    }
}

fn tmp_path(path: &Path) -> PathBuf {
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("file");
    path.with_file_name(format!(".{name}.tmp"))
}

/// Writes a file atomically: into a temporary sibling, flushed and synced, then renamed.
pub fn write_atomic(
    path: &Path,
    write: impl FnOnce(&mut BufWriter<File>) -> std::io::Result<()>,
) -> Result<()> {
    let tmp = tmp_path(path);
    let io = |what: &str, e| PipelineError::io(format!("{what} {}", tmp.display()), &tmp, e);
    let file = File::create(&tmp).map_err(|e| io("creating", e))?;
    let mut w = BufWriter::with_capacity(1 << 20, file);
    write(&mut w).map_err(|e| io("writing", e))?;
    let file = w.into_inner().map_err(|e| io("flushing", e.into_error()))?;
    file.sync_all().map_err(|e| io("syncing", e))?;
    std::fs::rename(&tmp, path).map_err(|e| {
        PipelineError::io(format!("renaming {} to {}", tmp.display(), path.display()), &tmp, e)
    })?;
    Ok(())
}

/// Checks that checkpoints can be written into `dir` (created when missing) before the run
/// starts: a probe file is written and removed.
pub fn probe_writable(dir: &Path) -> Result<()> {
    let fail = |e: std::io::Error| {
        PipelineError::setting(
            format!("--checkpoint {}", dir.display()),
            format!("not writable ({e})"),
        )
    };
    std::fs::create_dir_all(dir).map_err(fail)?;
    let probe = dir.join(format!(".probe-{}.tmp", std::process::id()));
    std::fs::write(&probe, b"probe").map_err(fail)?;
    let _ = std::fs::remove_file(&probe);
    Ok(())
}

/// An observer that writes a checkpoint every `every` sweeps (and forwards nothing else).
pub struct CheckpointWriter {
    dir: PathBuf,
    every: usize,
    fingerprint: String,
    /// Checkpoints written so far.
    pub written: usize,
}

impl CheckpointWriter {
    /// A writer into `dir` (created when missing).
    pub fn new(dir: &Path, every: usize, fingerprint: String) -> Result<Self> {
        std::fs::create_dir_all(dir)
            .map_err(|e| PipelineError::io(format!("creating {}", dir.display()), dir, e))?;
        Ok(Self { dir: dir.to_path_buf(), every, fingerprint, written: 0 })
    }
}

impl Observer for CheckpointWriter {
    fn on_sweep(&mut self, _event: &SweepEvent) {}

    fn checkpoint_every(&self) -> Option<usize> {
        Some(self.every)
    }

    fn on_checkpoint(&mut self, checkpoint: &Checkpoint<'_>) -> Result<(), String> {
        let bytes = encode(checkpoint, &self.fingerprint);
        write_atomic(&state_path(&self.dir), |w| w.write_all(&bytes)).map_err(|e| {
            use std::error::Error;
            match e.source() {
                Some(source) => format!("{e}: {source}"),
                None => e.to_string(),
            }
        })?;
        self.written += 1;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use gmdp_core::{ConstCellDelta, FiniteMdp, LabelTable, Par, StateId};
    use synth::{Dfa, NoObserver, Stopping, SynthConfig, synthesize, synthesize_from};

    struct Keep(Vec<Vec<u8>>);

    impl Observer for Keep {
        fn on_sweep(&mut self, _event: &SweepEvent) {}
        fn checkpoint_every(&self) -> Option<usize> {
            Some(2)
        }
        fn on_checkpoint(&mut self, c: &Checkpoint<'_>) -> Result<(), String> {
            let bytes = encode(c, "fp");
            // The encoding round-trips exactly.
            let (state, fp) = decode(&bytes).map_err(|e| e.to_string())?;
            assert_eq!(fp, "fp");
            assert_eq!(state, c.to_state());
            self.0.push(bytes);
            Ok(())
        }
    }

    #[test]
    fn encoded_checkpoints_resume_bit_identically_and_damage_is_detected() {
        let mdp = FiniteMdp::from_rows(4, 2, |s, u| {
            let i = s.index();
            vec![(StateId::new((i + 1 + u.index()) % 4), 0.6), (StateId::new(i), 0.3)]
        })
        .unwrap();
        let props = vec!["a".to_string(), "b".to_string()];
        let labels =
            LabelTable::from_cells(props.clone(), vec![vec![0], vec![1], vec![0], vec![2]]);
        let dfa = Dfa::from_formula_text("F (a & X F b)", &props).unwrap();
        let cfg = SynthConfig { stopping: Stopping::Sweeps(9), upper_bound: true, par: Par::Seq };
        let plain =
            synthesize(&mdp, &labels, &dfa, &ConstCellDelta(0.01), &cfg, &mut NoObserver).unwrap();
        let mut keep = Keep(Vec::new());
        synthesize(&mdp, &labels, &dfa, &ConstCellDelta(0.01), &cfg, &mut keep).unwrap();
        assert!(keep.0.len() >= 4, "{}", keep.0.len());
        for bytes in &keep.0 {
            let (state, _) = decode(bytes).unwrap();
            let resumed = synthesize_from(
                &mdp,
                &labels,
                &dfa,
                &ConstCellDelta(0.01),
                &cfg,
                &mut NoObserver,
                Some(state),
            )
            .unwrap();
            assert_eq!(resumed.lower, plain.lower);
            assert_eq!(resumed.upper, plain.upper);
            assert_eq!(resumed.policy, plain.policy);
            assert_eq!(resumed.lower_sccs, plain.lower_sccs);
        }
        let good = &keep.0[0];
        assert!(decode(&good[..good.len() - 3]).unwrap_err().to_string().contains("checksum"));
        let mut flipped = good.clone();
        flipped[40] ^= 1;
        assert!(decode(&flipped).is_err());
        assert!(decode(b"hello").unwrap_err().to_string().contains("magic"));
    }
}
