//! Checkpoints of the distributed value iteration, one file per rank tied together by a
//! manifest (`surrogate synth --distributed --checkpoint DIR [--checkpoint-every N]
//! [--resume]`; docs/scaling.md, docs/synthesis.md).
//!
//! Every `N` sweeps each rank writes its share's state ([`synth::Checkpoint`] of its slab,
//! the single-process encoding of [`crate::checkpoint::encode`] with the run's fingerprint
//! and its checksum) into `DIR/rank<r>-of-<P>.<a|b>.bin`, atomically (temporary file, fsync,
//! rename), wrapped with the rank, `P`, the checkpoint's generation and the rank's slab
//! (rows, columns, its column range) and a second checksum. The ranks then agree (a
//! collective, [`agree`]) that every rank's file is written, and rank 0 writes
//! `DIR/ranks.manifest` last, atomically: `P`, the generation, the sweep (bound, SCC, sweep
//! in it, sweeps done), the fingerprint, and each rank file's name, size and checksum.
//!
//! Generations alternate between the slots `a` and `b`: a checkpoint is written into the
//! slot the current manifest does **not** name, so a kill at any moment (between ranks'
//! writes, before or during the manifest's rename) leaves a manifest that names only
//! complete rank files of one sweep, every rank's.
//!
//! `--resume` is collective as well: rank 0 reads the manifest and refuses another `P`, other
//! inputs (the fingerprint) or a damaged manifest; every rank then reads its own file and
//! refuses it when it is missing, not a regular file, of another size or checksum than the
//! manifest says (truncated, damaged, or of another sweep), of another rank, `P` or
//! generation, of other inputs, at another sweep than the manifest's, or when its content
//! fails [`crate::checkpoint::validate`]. The ranks exchange their verdicts ([`agree`]), so
//! every rank stops with the same one-line message naming the rank and the file, and none
//! waits for another. After the slab plan is made, [`check_slab`] refuses a file whose slab
//! is not the rank's.

use std::io::Write;
use std::path::{Path, PathBuf};

use abstraction::tensor::{SlabPlan, Transport};
use synth::{Bound, Checkpoint, Observer, SweepEvent, SynthState};

use crate::checkpoint::{self, CheckResult, checksum, write_atomic};
use crate::error::{PipelineError, Result};

pub use crate::distributed::agree;
use crate::distributed::{pack_status, unpack_message};

/// The manifest's file name inside the checkpoint folder.
pub const MANIFEST: &str = checkpoint::RANK_MANIFEST;

const RANK_MAGIC: &[u8] = b"SURROGATE-RANK-CHECKPOINT-1\n";
const MANIFEST_MAGIC: &str = "SURROGATE-RANK-MANIFEST-1";

/// The manifest of a checkpoint folder.
pub fn manifest_path(dir: &Path) -> PathBuf {
    dir.join(MANIFEST)
}

/// The file of `rank` of `ranks` for checkpoint generation `generation` (slot `a` for even
/// generations, `b` for odd ones).
pub fn rank_file_name(rank: usize, ranks: usize, generation: u64) -> String {
    let slot = if generation.is_multiple_of(2) { "a" } else { "b" };
    format!("rank{rank}-of-{ranks}.{slot}.bin")
}

/// A rank's slab in the column layout ([`SlabPlan`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Slab {
    /// Rows of the backup's matrix (all of them on every rank).
    pub n_rows: u64,
    /// Columns of the whole matrix.
    pub n_cols: u64,
    /// The rank's first column.
    pub col_start: u64,
    /// One past the rank's last column.
    pub col_end: u64,
}

impl Slab {
    /// The slab of `rank` in `plan`.
    pub fn of(plan: &SlabPlan, rank: usize) -> Self {
        let c = &plan.cols[rank];
        Slab {
            n_rows: plan.n_rows as u64,
            n_cols: plan.n_cols as u64,
            col_start: c.start as u64,
            col_end: c.end as u64,
        }
    }

    fn text(&self) -> String {
        format!(
            "columns {}..{} of {} × {} rows",
            self.col_start, self.col_end, self.n_cols, self.n_rows
        )
    }
}

/// Where in the iteration a checkpoint was taken; every rank's must be the same.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SweepKey {
    /// The bound being iterated.
    pub bound: Bound,
    /// The SCC in progress.
    pub scc: usize,
    /// Sweeps done in it.
    pub sweep: usize,
    /// Sweeps done in all (both bounds).
    pub done: usize,
}

impl SweepKey {
    fn of_checkpoint(c: &Checkpoint<'_>) -> Self {
        let own: usize = c.reports.iter().map(|r| r.sweeps).sum::<usize>() + c.sweep;
        let lower: usize = c.lower.map_or(0, |(_, r)| r.iter().map(|r| r.sweeps).sum());
        SweepKey { bound: c.bound, scc: c.scc, sweep: c.sweep, done: own + lower }
    }

    /// The key of a decoded state.
    pub fn of_state(s: &SynthState) -> Self {
        let own: usize = s.reports.iter().map(|r| r.sweeps).sum::<usize>() + s.sweep;
        let lower: usize = s.lower.as_ref().map_or(0, |(_, r)| r.iter().map(|r| r.sweeps).sum());
        SweepKey { bound: s.bound, scc: s.scc, sweep: s.sweep, done: own + lower }
    }

    fn words(&self) -> [u64; 4] {
        let b = match self.bound {
            Bound::Lower => 0,
            Bound::Upper => 1,
        };
        [b, self.scc as u64, self.sweep as u64, self.done as u64]
    }

    fn from_words(w: &[u64]) -> Option<Self> {
        let bound = match w.first()? {
            0 => Bound::Lower,
            1 => Bound::Upper,
            _ => return None,
        };
        Some(SweepKey {
            bound,
            scc: *w.get(1)? as usize,
            sweep: *w.get(2)? as usize,
            done: *w.get(3)? as usize,
        })
    }

    fn text(&self) -> String {
        let b = match self.bound {
            Bound::Lower => "lower",
            Bound::Upper => "upper",
        };
        format!("{b} scc {} sweep {} done {}", self.scc, self.sweep, self.done)
    }

    fn parse(text: &str) -> Option<Self> {
        let t: Vec<&str> = text.split(' ').collect();
        if t.len() != 7 || t[1] != "scc" || t[3] != "sweep" || t[5] != "done" {
            return None;
        }
        let bound = match t[0] {
            "lower" => Bound::Lower,
            "upper" => Bound::Upper,
            _ => return None,
        };
        Some(SweepKey {
            bound,
            scc: t[2].parse().ok()?,
            sweep: t[4].parse().ok()?,
            done: t[6].parse().ok()?,
        })
    }
}

/// One rank file as the manifest names it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ManifestEntry {
    /// File name inside the checkpoint folder.
    pub name: String,
    /// Size in bytes.
    pub bytes: u64,
    /// FNV-1a checksum of the whole file.
    pub checksum: u64,
}

/// The manifest: what ties the rank files of one checkpoint together.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Manifest {
    /// Number of ranks.
    pub ranks: usize,
    /// The checkpoint's generation (0, 1, …; its parity is the slot).
    pub generation: u64,
    /// The sweep every rank file is at.
    pub key: SweepKey,
    /// The fingerprint of the inputs.
    pub fingerprint: String,
    /// Rank 0's file, rank 1's, ….
    pub files: Vec<ManifestEntry>,
}

impl Manifest {
    /// The manifest's text: one field a line, the last line the checksum of the others.
    pub fn to_text(&self) -> String {
        let mut t = format!(
            "{MANIFEST_MAGIC}\nranks {}\ngeneration {}\nsweep {}\nfingerprint {}\n",
            self.ranks,
            self.generation,
            self.key.text(),
            self.fingerprint.replace('\n', " ")
        );
        for (r, f) in self.files.iter().enumerate() {
            t.push_str(&format!("rank {r} {} {} {:016x}\n", f.name, f.bytes, f.checksum));
        }
        let sum = checksum(t.as_bytes());
        t.push_str(&format!("checksum {sum:016x}\n"));
        t
    }

    /// Reads a manifest back (checksum first, then every line).
    pub fn parse(text: &str) -> CheckResult<Self> {
        let Some(body_end) = text.trim_end_matches('\n').rfind('\n').map(|i| i + 1) else {
            return Err("not a rank-checkpoint manifest (too short)".into());
        };
        let (body, last) = text.split_at(body_end);
        let sum = last
            .trim_end()
            .strip_prefix("checksum ")
            .and_then(|h| u64::from_str_radix(h, 16).ok())
            .ok_or("no checksum line (damaged or truncated manifest)")?;
        if checksum(body.as_bytes()) != sum {
            return Err("checksum mismatch (damaged or truncated manifest)".into());
        }
        let mut lines = body.lines();
        if lines.next() != Some(MANIFEST_MAGIC) {
            return Err("not a rank-checkpoint manifest (bad magic)".into());
        }
        let mut field = |name: &str| -> CheckResult<String> {
            lines
                .next()
                .and_then(|l| l.strip_prefix(name))
                .and_then(|l| l.strip_prefix(' '))
                .map(str::to_string)
                .ok_or_else(|| format!("no '{name}' line"))
        };
        let ranks: usize = field("ranks")?.parse().map_err(|_| "a bad rank count")?;
        let generation: u64 = field("generation")?.parse().map_err(|_| "a bad generation")?;
        // The next checkpoint is generation + 1: far below u64's end, on every rank alike.
        if generation > 1 << 62 {
            return Err("a bad generation".into());
        }
        let key = SweepKey::parse(&field("sweep")?).ok_or("a bad sweep line")?;
        let fingerprint = field("fingerprint")?;
        if ranks == 0 || ranks > 1 << 20 {
            return Err(format!("{ranks} ranks"));
        }
        let mut files = Vec::with_capacity(ranks);
        for r in 0..ranks {
            let l = field("rank")?;
            let t: Vec<&str> = l.split(' ').collect();
            let entry = (t.len() == 4 && t[0] == r.to_string())
                .then(|| {
                    Some(ManifestEntry {
                        name: t[1].to_string(),
                        bytes: t[2].parse().ok()?,
                        checksum: u64::from_str_radix(t[3], 16).ok()?,
                    })
                })
                .flatten()
                .ok_or_else(|| format!("a bad line for rank {r}"))?;
            if entry.name != rank_file_name(r, ranks, generation) {
                return Err(format!(
                    "rank {r}'s file is '{}', expected '{}'",
                    entry.name,
                    rank_file_name(r, ranks, generation)
                ));
            }
            files.push(entry);
        }
        if lines.next().is_some() {
            return Err("lines after the last rank's".into());
        }
        Ok(Manifest { ranks, generation, key, fingerprint, files })
    }
}

/// What a rank file says about itself.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RankHeader {
    /// The rank that wrote it.
    pub rank: usize,
    /// Number of ranks of that run.
    pub ranks: usize,
    /// The checkpoint's generation.
    pub generation: u64,
    /// The rank's slab.
    pub slab: Slab,
}

/// A rank file: the header, the single-process encoding of the share's state, a checksum.
pub fn encode_rank(c: &Checkpoint<'_>, fingerprint: &str, header: &RankHeader) -> Vec<u8> {
    let inner = checkpoint::encode(c, fingerprint);
    let mut b = Vec::with_capacity(inner.len() + 128);
    b.extend_from_slice(RANK_MAGIC);
    let s = header.slab;
    for v in [
        header.rank as u64,
        header.ranks as u64,
        header.generation,
        s.n_rows,
        s.n_cols,
        s.col_start,
        s.col_end,
        inner.len() as u64,
    ] {
        b.extend_from_slice(&v.to_le_bytes());
    }
    b.extend_from_slice(&inner);
    let sum = checksum(&b);
    b.extend_from_slice(&sum.to_le_bytes());
    b
}

/// Reads a rank file back: its header, the state and its fingerprint.
pub fn decode_rank(bytes: &[u8]) -> CheckResult<(RankHeader, SynthState, String)> {
    let head = RANK_MAGIC.len() + 8 * 8;
    if bytes.len() < head + 8 || &bytes[..RANK_MAGIC.len()] != RANK_MAGIC {
        return Err("not a rank checkpoint file (bad magic or too short)".into());
    }
    let (body, tail) = bytes.split_at(bytes.len() - 8);
    if checksum(body) != u64::from_le_bytes(tail.try_into().expect("8 bytes")) {
        return Err("checksum mismatch (damaged or truncated file)".into());
    }
    let word = |k: usize| {
        let at = RANK_MAGIC.len() + 8 * k;
        u64::from_le_bytes(body[at..at + 8].try_into().expect("8 bytes"))
    };
    let inner_len = word(7);
    if inner_len != (body.len() - head) as u64 {
        return Err(format!(
            "the state has {} bytes, the header says {inner_len}",
            body.len() - head
        ));
    }
    let header = RankHeader {
        rank: word(0) as usize,
        ranks: word(1) as usize,
        generation: word(2),
        slab: Slab { n_rows: word(3), n_cols: word(4), col_start: word(5), col_end: word(6) },
    };
    let (state, fingerprint) = checkpoint::decode(&body[head..])?;
    Ok((header, state, fingerprint))
}

/// A rank's state to resume from, checked against the manifest.
#[derive(Clone, Debug, PartialEq)]
pub struct RankResume {
    /// The share's state.
    pub state: SynthState,
    /// The slab the file was written for ([`check_slab`]).
    pub slab: Slab,
    /// The manifest's generation.
    pub generation: u64,
}

/// What [`prepare`] found.
#[derive(Debug)]
pub struct Prepared {
    /// The state of this rank's share (`--resume`).
    pub resume: Option<RankResume>,
    /// The generation of the next checkpoint: the slot the manifest does not name.
    pub next_generation: u64,
}

fn io_msg(path: &Path, e: &std::io::Error) -> String {
    format!("{}: {e}", path.display())
}

fn probe(dir: &Path, rank: usize) -> std::result::Result<(), String> {
    std::fs::create_dir_all(dir).map_err(|e| format!("not writable ({e})"))?;
    let probe = dir.join(format!(".probe-rank{rank}-{}.tmp", std::process::id()));
    std::fs::write(&probe, b"probe").map_err(|e| format!("not writable ({e})"))?;
    let _ = std::fs::remove_file(&probe);
    Ok(())
}

/// Rank 0's reading of the manifest on `--resume` (its text when it fits the run).
fn read_manifest(
    dir: &Path,
    ranks: usize,
    fingerprint: &str,
) -> std::result::Result<String, String> {
    let path = manifest_path(dir);
    match std::fs::metadata(&path) {
        Ok(m) if !m.is_file() => return Err(format!("{}: not a regular file", path.display())),
        Ok(_) => {}
        Err(e) => {
            let hint = if checkpoint::state_path(dir).is_file() {
                " (the folder holds a single-process checkpoint: resume it without --distributed)"
            } else {
                ""
            };
            return Err(format!(
                "no distributed checkpoint to resume in {} ({}){hint}",
                dir.display(),
                io_msg(&path, &e)
            ));
        }
    }
    let bytes = std::fs::read(&path).map_err(|e| io_msg(&path, &e))?;
    let text = String::from_utf8(bytes)
        .map_err(|_| format!("{}: not UTF-8 text (damaged manifest)", path.display()))?;
    let m = Manifest::parse(&text).map_err(|e| format!("{}: {e}", path.display()))?;
    if m.ranks != ranks {
        return Err(format!(
            "the checkpoint in {} was written by {} ranks, this run has {ranks}; resume with mpirun -np {}",
            dir.display(),
            m.ranks,
            m.ranks
        ));
    }
    if m.fingerprint != fingerprint {
        return Err(format!(
            "the checkpoint in {} was written for other inputs (fingerprint {}, this run {}); \
             resume with the same model and flags, or start over with --force",
            dir.display(),
            m.fingerprint,
            fingerprint
        ));
    }
    Ok(text)
}

/// One rank's reading of its own file against the manifest.
fn read_rank(
    dir: &Path,
    m: &Manifest,
    rank: usize,
    fingerprint: &str,
    sweep_cap: usize,
) -> std::result::Result<RankResume, String> {
    let entry = &m.files[rank];
    let path = dir.join(&entry.name);
    let p = path.display();
    match std::fs::metadata(&path) {
        Ok(md) if !md.is_file() => return Err(format!("{p}: not a regular file")),
        Ok(_) => {}
        Err(e) => return Err(format!("{p}: the rank's file is missing ({e})")),
    }
    let bytes = std::fs::read(&path).map_err(|e| io_msg(&path, &e))?;
    if bytes.len() as u64 != entry.bytes {
        return Err(format!(
            "{p}: {} bytes, the manifest says {} (truncated, or of another sweep)",
            bytes.len(),
            entry.bytes
        ));
    }
    let sum = checksum(&bytes);
    if sum != entry.checksum {
        return Err(format!(
            "{p}: checksum {sum:016x}, the manifest says {:016x} (damaged, or of another sweep)",
            entry.checksum
        ));
    }
    let (header, state, found) = decode_rank(&bytes).map_err(|e| format!("{p}: {e}"))?;
    if header.rank != rank || header.ranks != m.ranks || header.generation != m.generation {
        return Err(format!(
            "{p}: written by rank {} of {} (generation {}), expected rank {rank} of {} (generation {})",
            header.rank, header.ranks, header.generation, m.ranks, m.generation
        ));
    }
    if found != fingerprint {
        return Err(format!(
            "{p}: written for other inputs (fingerprint {found}, this run {fingerprint})"
        ));
    }
    checkpoint::validate(&state, sweep_cap).map_err(|e| format!("{p}: {e}"))?;
    let key = SweepKey::of_state(&state);
    if key != m.key {
        return Err(format!(
            "{p}: at {}, the manifest at {}: the ranks' checkpoints are of different sweeps",
            key.text(),
            m.key.text()
        ));
    }
    Ok(RankResume { state, slab: header.slab, generation: m.generation })
}

/// Checks the checkpoint folder before a distributed run, on every rank together (a
/// collective; module docs): without `resume` the folder must be empty unless `force`, and
/// writable by every rank; with `resume` the manifest and every rank's file must fit the run.
/// Every rank returns the same verdict.
///
/// `sweep_cap` is the run's cap on the sweeps of one SCC (as in [`checkpoint::prepare`]).
///
/// # Errors
/// An input error (`--resume` or `--checkpoint DIR`) with the first failing rank's message.
pub fn prepare<C: Transport + ?Sized>(
    comm: &C,
    dir: &Path,
    resume: bool,
    force: bool,
    fingerprint: &str,
    sweep_cap: usize,
) -> Result<Prepared> {
    let rank = comm.rank();
    let ranks = comm.size();
    let flag =
        if resume { "--resume".to_string() } else { format!("--checkpoint {}", dir.display()) };
    let refuse = |msg: String| PipelineError::setting(flag.clone(), msg);
    // Rank 0 first (nothing written yet): the manifest, or the --force rule.
    let first: std::result::Result<Vec<u64>, String> = if rank != 0 {
        Ok(Vec::new())
    } else if resume {
        read_manifest(dir, ranks, fingerprint).map(|t| pack_status(&Err(t)))
    } else if !force {
        match std::fs::read_dir(dir).map(|mut entries| entries.next().is_some()) {
            Ok(true) => {
                Err("the folder exists and is not empty; pass --force to overwrite it".into())
            }
            Ok(false) => Ok(vec![0]),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(vec![0]),
            Err(e) if e.kind() == std::io::ErrorKind::NotADirectory => {
                Err("exists and is not a folder".into())
            }
            Err(e) => Err(io_msg(dir, &e)),
        }
    } else {
        // --force over an old checkpoint: write into the slot its manifest does not name.
        let old =
            std::fs::read_to_string(manifest_path(dir)).ok().and_then(|t| Manifest::parse(&t).ok());
        Ok(vec![old.map_or(0, |m| m.generation + 1)])
    };
    let all = agree(comm, first).map_err(refuse)?;
    let from_root = &all[0];
    if !resume {
        let next_generation = from_root.first().copied().unwrap_or(0);
        agree(comm, probe(dir, rank).map(|()| Vec::new()))
            .map_err(|m| refuse(format!("{m} ({})", dir.display())))?;
        return Ok(Prepared { resume: None, next_generation });
    }
    // The manifest's text travels packed as a message (words: flag, length, bytes).
    let text = unpack_message(from_root);
    let mine = Manifest::parse(&text)
        .map_err(|e| format!("{}: {e}", manifest_path(dir).display()))
        .and_then(|m| {
            let r = read_rank(dir, &m, rank, fingerprint, sweep_cap)?;
            probe(dir, rank).map_err(|e| format!("{}: {e}", dir.display()))?;
            Ok(r)
        });
    let local = mine.as_ref().map(|_| Vec::new()).map_err(Clone::clone);
    agree(comm, local).map_err(refuse)?;
    let r = mine.expect("every rank agreed");
    let next_generation = r.generation + 1;
    Ok(Prepared { resume: Some(r), next_generation })
}

/// Refuses (on every rank: a collective) a resume state whose file was written for another
/// slab than this rank's in `plan`. Every rank calls it, resuming or not.
///
/// # Errors
/// An input error (`--resume`) with the first failing rank's message.
pub fn check_slab<C: Transport + ?Sized>(
    comm: &C,
    resume: Option<&RankResume>,
    plan: &SlabPlan,
) -> Result<()> {
    let rank = comm.rank();
    let want = Slab::of(plan, rank);
    let local = match resume {
        Some(r) if r.slab != want => Err(format!(
            "the checkpoint holds {}, this run's slab is {}",
            r.slab.text(),
            want.text()
        )),
        _ => Ok(Vec::new()),
    };
    agree(comm, local).map_err(|m| PipelineError::setting("--resume", m))?;
    Ok(())
}

/// An observer that writes this rank's checkpoint every `every` sweeps and, on rank 0, the
/// manifest once every rank's file is written (module docs). Every rank must use one (the
/// writes end with collectives).
pub struct RankCheckpointWriter<'c, C: Transport + ?Sized> {
    comm: &'c C,
    dir: PathBuf,
    every: usize,
    fingerprint: String,
    slab: Slab,
    generation: u64,
    /// Checkpoints written so far.
    pub written: usize,
}

impl<'c, C: Transport + ?Sized> RankCheckpointWriter<'c, C> {
    /// A writer into `dir` (created when missing) for this rank's slab of `plan`, starting
    /// at `generation` ([`Prepared::next_generation`]).
    pub fn new(
        comm: &'c C,
        dir: &Path,
        every: usize,
        fingerprint: String,
        plan: &SlabPlan,
        generation: u64,
    ) -> Result<Self> {
        std::fs::create_dir_all(dir)
            .map_err(|e| PipelineError::io(format!("creating {}", dir.display()), dir, e))?;
        let slab = Slab::of(plan, comm.rank());
        Ok(Self { comm, dir: dir.to_path_buf(), every, fingerprint, slab, generation, written: 0 })
    }

    fn write(&self, path: &Path, bytes: &[u8]) -> std::result::Result<(), String> {
        write_atomic(path, |w| w.write_all(bytes)).map_err(|e| {
            use std::error::Error;
            match e.source() {
                Some(source) => format!("{e}: {source}"),
                None => e.to_string(),
            }
        })
    }
}

impl<C: Transport + ?Sized> Observer for RankCheckpointWriter<'_, C> {
    fn on_sweep(&mut self, _event: &SweepEvent) {}

    fn checkpoint_every(&self) -> Option<usize> {
        Some(self.every)
    }

    fn on_checkpoint(&mut self, c: &Checkpoint<'_>) -> std::result::Result<(), String> {
        let (rank, ranks) = (self.comm.rank(), self.comm.size());
        let header = RankHeader { rank, ranks, generation: self.generation, slab: self.slab };
        let bytes = encode_rank(c, &self.fingerprint, &header);
        let name = rank_file_name(rank, ranks, self.generation);
        let key = SweepKey::of_checkpoint(c);
        let local = self.write(&self.dir.join(&name), &bytes).map(|()| {
            let mut v = vec![bytes.len() as u64, checksum(&bytes)];
            v.extend(key.words());
            v
        });
        // Every rank's file is complete (or every rank learns which one is not).
        let all = agree(self.comm, local)?;
        let committed = if rank == 0 {
            let mut files = Vec::with_capacity(ranks);
            let mut result = Ok(Vec::new());
            for (r, w) in all.iter().enumerate() {
                if SweepKey::from_words(&w[2..]) != Some(key) {
                    result = Err(format!(
                        "rank {r} took its checkpoint at another sweep than rank 0 ({})",
                        key.text()
                    ));
                    break;
                }
                files.push(ManifestEntry {
                    name: rank_file_name(r, ranks, self.generation),
                    bytes: w[0],
                    checksum: w[1],
                });
            }
            if result.is_ok() {
                let m = Manifest {
                    ranks,
                    generation: self.generation,
                    key,
                    fingerprint: self.fingerprint.clone(),
                    files,
                };
                result = self
                    .write(&manifest_path(&self.dir), m.to_text().as_bytes())
                    .map(|()| Vec::new());
            }
            result
        } else {
            Ok(Vec::new())
        };
        agree(self.comm, committed)?;
        self.generation += 1;
        self.written += 1;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use abstraction::grid::{Grid, InputGrid};
    use abstraction::model::{AxisDynamics, FactoredModel};
    use abstraction::tensor::ThreadTransport;
    use abstraction::{ExactOperator, MemoryLimit, OperatorConfig};
    use gmdp_core::{AxisBox, ConstCellDelta, DfaStateId, LabelTable, Par};
    use synth::{Dfa, NoObserver, Stopping, SynthConfig, Synthesis};

    const FP: &str = "test inputs";
    const CAP: usize = 9;

    /// Four axes, two input-dependent, 12 × 4 × 12 × 4 cells: divisible by 1, 2, 3 and 4
    /// along the split axes 0 and 2.
    fn setup() -> (ExactOperator, LabelTable, Dfa) {
        let counts = [12usize, 4, 12, 4];
        let grid = Grid::new(
            AxisBox::new(vec![-1.0; 4], vec![1.0, 2.0, 3.0, 4.0]).unwrap(),
            counts.to_vec(),
        )
        .unwrap();
        let inputs = InputGrid::from_points(1, vec![vec![-0.6], vec![0.0], vec![0.7]]).unwrap();
        let axes = (0..4)
            .map(|a| AxisDynamics {
                self_coeff: 0.8 + 0.05 * a as f64,
                parent: match a {
                    1 => Some((0, 0.3)),
                    3 => Some((2, -0.2)),
                    _ => None,
                },
                input_coeffs: vec![if a < 2 { 0.5 - 0.2 * a as f64 } else { 0.0 }],
                offset: 0.05 * a as f64,
                std_dev: (0.15 + 0.04 * a as f64) * grid.domain().width(a),
            })
            .collect();
        let model = FactoredModel::new(grid, inputs, axes).unwrap();
        let op =
            ExactOperator::new(model, &OperatorConfig::with_limit(MemoryLimit::gib(1.0))).unwrap();
        let n: usize = counts.iter().product();
        let props = vec!["a".to_string(), "b".to_string()];
        // Letters: 0 = {}, 1 = {a}, 2 = {b}; some cells ambiguous.
        let cells: Vec<Vec<gmdp_core::Letter>> = (0..n)
            .map(|i| match i % 11 {
                0 => vec![2],
                3 | 7 => vec![1],
                5 => vec![0, 1],
                _ => vec![0],
            })
            .collect();
        let labels = LabelTable::from_cells(props.clone(), cells);
        let dfa = Dfa::from_formula_text("F (a & X F b)", &props).unwrap();
        (op, labels, dfa)
    }

    fn config() -> SynthConfig {
        SynthConfig { stopping: Stopping::Sweeps(CAP), upper_bound: true, par: Par::Seq }
    }

    fn on_ranks<T: Send>(ranks: usize, f: impl Fn(&ThreadTransport) -> T + Sync) -> Vec<T> {
        let group = ThreadTransport::group(ranks);
        std::thread::scope(|s| {
            let hs: Vec<_> = group.iter().map(|c| s.spawn(|| f(c))).collect();
            hs.into_iter().map(|h| h.join().unwrap()).collect()
        })
    }

    fn tmp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("rank-ckpt-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    fn copy_dir(from: &Path, to: &Path) {
        let _ = std::fs::remove_dir_all(to);
        std::fs::create_dir_all(to).unwrap();
        for e in std::fs::read_dir(from).unwrap() {
            let e = e.unwrap();
            std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
        }
    }

    /// The writer, and on rank 0 a copy of the folder after every checkpoint (the other
    /// ranks wait in the next sweep's all-to-all meanwhile).
    struct Snap<'c> {
        writer: RankCheckpointWriter<'c, ThreadTransport>,
        rank0: Option<(PathBuf, String)>,
    }

    impl Observer for Snap<'_> {
        fn on_sweep(&mut self, _e: &SweepEvent) {}
        fn checkpoint_every(&self) -> Option<usize> {
            Some(2)
        }
        fn on_checkpoint(&mut self, c: &Checkpoint<'_>) -> std::result::Result<(), String> {
            self.writer.on_checkpoint(c)?;
            if let Some((dir, prefix)) = &self.rank0 {
                let to = PathBuf::from(format!("{prefix}{}", self.writer.written));
                copy_dir(dir, &to);
            }
            Ok(())
        }
    }

    fn bits(s: &Synthesis, dfa: &Dfa) -> Vec<Vec<u64>> {
        let mut out = Vec::new();
        for f in [Some(&s.lower), s.upper.as_ref()].into_iter().flatten() {
            for q in 0..dfa.n_states() {
                if let Some(a) = f.array(DfaStateId::new(q)) {
                    out.push(a.iter().map(|v| v.to_bits()).collect());
                }
            }
        }
        out
    }

    fn same(a: &Synthesis, b: &Synthesis, dfa: &Dfa) -> bool {
        bits(a, dfa) == bits(b, dfa)
            && a.policy == b.policy
            && a.lower_sccs == b.lower_sccs
            && a.upper_sccs == b.upper_sccs
            && a.sweeps == b.sweeps
    }

    /// A run with checkpoints into `dir` (snapshots `{prefix}{k}` after the k-th), resumed
    /// from `resume` when given; rank 0's synthesis.
    fn run(
        (op, labels, dfa): &(ExactOperator, LabelTable, Dfa),
        ranks: usize,
        dir: &Path,
        resume: bool,
        snap_prefix: Option<&str>,
    ) -> std::result::Result<Synthesis, String> {
        let out = on_ranks(ranks, |comm| -> std::result::Result<Option<Synthesis>, String> {
            let p = prepare(comm, dir, resume, false, FP, CAP).map_err(|e| e.to_string())?;
            let plan = crate::distributed::plan(op, ranks).unwrap();
            check_slab(comm, p.resume.as_ref(), &plan).map_err(|e| e.to_string())?;
            let writer =
                RankCheckpointWriter::new(comm, dir, 2, FP.into(), &plan, p.next_generation)
                    .unwrap();
            let rank0 = (comm.rank() == 0)
                .then(|| snap_prefix.map(|s| (dir.to_path_buf(), s.to_string())))
                .flatten();
            let mut obs = Snap { writer, rank0 };
            let r = crate::distributed::synthesize(
                op,
                labels,
                dfa,
                &ConstCellDelta(0.01),
                &config(),
                &mut obs,
                p.resume.map(|r| r.state),
                comm,
            )
            .map_err(|e| e.to_string())?;
            Ok(r.synthesis)
        });
        let msgs: Vec<String> = out.iter().filter_map(|r| r.as_ref().err().cloned()).collect();
        if !msgs.is_empty() {
            // A refusal is every rank's, with the same message.
            assert_eq!(msgs.len(), ranks, "{msgs:?}");
            assert!(msgs.iter().all(|m| m == &msgs[0]), "{msgs:?}");
            return Err(msgs[0].clone());
        }
        Ok(out.into_iter().next().unwrap().unwrap().unwrap())
    }

    fn reference(s: &(ExactOperator, LabelTable, Dfa), ranks: usize) -> Synthesis {
        let (op, labels, dfa) = s;
        on_ranks(ranks, |comm| {
            crate::distributed::synthesize(
                op,
                labels,
                dfa,
                &ConstCellDelta(0.01),
                &config(),
                &mut NoObserver,
                None,
                comm,
            )
            .unwrap()
            .synthesis
        })
        .into_iter()
        .next()
        .unwrap()
        .unwrap()
    }

    /// For 1–4 thread ranks: a run with checkpoints is the uninterrupted run, and a resume
    /// from every checkpoint (also with the next generation half written, as a kill between
    /// the ranks' writes leaves it) ends bit-identically to it.
    #[test]
    fn rank_checkpoints_resume_bit_identically() {
        let s = setup();
        for ranks in 1..=4 {
            let plain = reference(&s, ranks);
            let dir = tmp(&format!("eq{ranks}"));
            let prefix = format!("{}-snap", dir.display());
            let with = run(&s, ranks, &dir, false, Some(&prefix)).unwrap();
            assert!(same(&with, &plain, &s.2), "{ranks} ranks: checkpoints change the result");
            let snaps: Vec<PathBuf> = (1..)
                .map(|k| PathBuf::from(format!("{prefix}{k}")))
                .take_while(|p| p.exists())
                .collect();
            assert!(snaps.len() >= 6, "{} checkpoints", snaps.len());
            for (k, snap) in snaps.iter().enumerate() {
                let m = Manifest::parse(&std::fs::read_to_string(manifest_path(snap)).unwrap())
                    .unwrap();
                assert_eq!((m.ranks, m.generation), (ranks, k as u64));
                let again = tmp(&format!("eq{ranks}-again"));
                copy_dir(snap, &again);
                let resumed = run(&s, ranks, &again, true, None).unwrap();
                assert!(same(&resumed, &plain, &s.2), "{ranks} ranks, checkpoint {k}");
                // A kill while the next generation was being written: rank 0's next file
                // is there, the manifest is still this one.
                if let Some(next) = snaps.get(k + 1) {
                    copy_dir(snap, &again);
                    let name = rank_file_name(0, ranks, k as u64 + 1);
                    std::fs::copy(next.join(&name), again.join(&name)).unwrap();
                    let resumed = run(&s, ranks, &again, true, None).unwrap();
                    assert!(same(&resumed, &plain, &s.2), "{ranks} ranks, half of {}", k + 1);
                }
                let _ = std::fs::remove_dir_all(&again);
            }
            for d in snaps.iter().chain([&dir]) {
                let _ = std::fs::remove_dir_all(d);
            }
        }
    }

    fn rewrite_manifest(dir: &Path, f: impl FnOnce(&mut Manifest)) {
        let mut m = Manifest::parse(&std::fs::read_to_string(manifest_path(dir)).unwrap()).unwrap();
        f(&mut m);
        std::fs::write(manifest_path(dir), m.to_text()).unwrap();
    }

    /// Every refusal reaches every rank with the same one-line message: another P, a
    /// missing, truncated or damaged rank file, a damaged manifest, other inputs, a rank
    /// file of another generation, a manifest of another sweep, another slab, a non-empty
    /// folder without --force.
    #[test]
    fn rank_checkpoint_refusals_reach_every_rank() {
        let s = setup();
        let dir = tmp("refuse");
        let prefix = format!("{}-snap", dir.display());
        run(&s, 2, &dir, false, Some(&prefix)).unwrap();
        let snap = |k: usize| PathBuf::from(format!("{prefix}{k}"));
        let case = tmp("refuse-case");
        let fresh = |k: usize| {
            copy_dir(&snap(k), &case);
            case.clone()
        };
        let refused = |ranks: usize, d: &Path, want: &[&str]| {
            let e = run(&s, ranks, d, true, None).unwrap_err();
            assert!(!e.contains('\n'), "one line: {e}");
            for w in want {
                assert!(e.contains(w), "'{w}' not in: {e}");
            }
        };
        // Another P.
        refused(4, &fresh(2), &["--resume", "rank 0", "written by 2 ranks, this run has 4"]);
        refused(1, &fresh(2), &["written by 2 ranks, this run has 1"]);
        // A missing rank file.
        let d = fresh(2);
        std::fs::remove_file(d.join(rank_file_name(1, 2, 1))).unwrap();
        refused(2, &d, &["rank 1:", "rank1-of-2.b.bin", "missing"]);
        // Truncated.
        let d = fresh(2);
        let f = d.join(rank_file_name(1, 2, 1));
        let b = std::fs::read(&f).unwrap();
        std::fs::write(&f, &b[..b.len() - 100]).unwrap();
        refused(2, &d, &["rank 1:", "the manifest says", "truncated"]);
        // Damaged (same size).
        let d = fresh(2);
        let f = d.join(rank_file_name(0, 2, 1));
        let mut b = std::fs::read(&f).unwrap();
        b[200] ^= 4;
        std::fs::write(&f, &b).unwrap();
        refused(2, &d, &["rank 0:", "checksum", "damaged"]);
        // Damaged and the manifest made to match: the file's own checksum.
        rewrite_manifest(&d, |m| m.files[0].checksum = checksum(&b));
        refused(2, &d, &["rank 0:", "checksum mismatch"]);
        // A damaged manifest.
        let d = fresh(2);
        let t = std::fs::read_to_string(manifest_path(&d)).unwrap();
        std::fs::write(manifest_path(&d), t.replace("generation 1", "generation 3")).unwrap();
        refused(2, &d, &["ranks.manifest", "checksum mismatch"]);
        // No manifest.
        let d = fresh(2);
        std::fs::remove_file(manifest_path(&d)).unwrap();
        refused(2, &d, &["no distributed checkpoint to resume"]);
        // Other inputs.
        let d = fresh(2);
        rewrite_manifest(&d, |m| m.fingerprint = "other inputs".into());
        refused(2, &d, &["written for other inputs"]);
        // Rank 1's file of another generation (same slot), the manifest made to match it.
        let d = fresh(2);
        let name = rank_file_name(1, 2, 1);
        std::fs::copy(snap(4).join(&name), d.join(&name)).unwrap();
        let b = std::fs::read(d.join(&name)).unwrap();
        rewrite_manifest(&d, |m| {
            m.files[1].bytes = b.len() as u64;
            m.files[1].checksum = checksum(&b);
        });
        refused(2, &d, &["rank 1:", "generation 3", "expected rank 1 of 2 (generation 1)"]);
        // The manifest at another sweep than the files.
        let d = fresh(2);
        rewrite_manifest(&d, |m| m.key.done += 2);
        refused(2, &d, &["rank 0:", "different sweeps"]);
        // Another slab (a plan the file was not written for).
        let (op, ..) = &s;
        let plan = crate::distributed::plan(op, 2).unwrap();
        let d = fresh(2);
        let out = on_ranks(2, |comm| {
            let mut p = prepare(comm, &d, true, false, FP, CAP).unwrap();
            if comm.rank() == 1 {
                p.resume.as_mut().unwrap().slab.col_start += 1;
            }
            check_slab(comm, p.resume.as_ref(), &plan).unwrap_err().to_string()
        });
        assert_eq!(out[0], out[1]);
        assert!(out[0].contains("rank 1: the checkpoint holds columns"), "{}", out[0]);
        // A sweep cap below the checkpoint's sweeps (the content check).
        let d = fresh(2);
        let out =
            on_ranks(2, |comm| prepare(comm, &d, true, false, FP, 1).unwrap_err().to_string());
        assert_eq!(out[0], out[1]);
        assert!(out[0].contains("more than the run's cap"), "{}", out[0]);
        // A fresh run into a non-empty folder without --force, and with it.
        let d = fresh(2);
        let e = run(&s, 2, &d, false, None).unwrap_err();
        assert!(e.contains("not empty") && e.contains("--force"), "{e}");
        let gens =
            on_ranks(2, |comm| prepare(comm, &d, false, true, FP, CAP).unwrap().next_generation);
        assert_eq!(gens, vec![2, 2], "--force writes into the slot the manifest does not name");
        let _ = std::fs::remove_dir_all(&case);
        let _ = std::fs::remove_dir_all(&dir);
        for k in 1.. {
            if std::fs::remove_dir_all(snap(k)).is_err() {
                break;
            }
        }
    }

    #[test]
    fn manifests_round_trip_and_refuse_damage() {
        let m = Manifest {
            ranks: 2,
            generation: 5,
            key: SweepKey { bound: Bound::Upper, scc: 1, sweep: 3, done: 12 },
            fingerprint: "intersection | cells [8, 12, 8, 12]".into(),
            files: (0..2)
                .map(|r| ManifestEntry {
                    name: rank_file_name(r, 2, 5),
                    bytes: 100 + r as u64,
                    checksum: 7,
                })
                .collect(),
        };
        let t = m.to_text();
        assert_eq!(Manifest::parse(&t).unwrap(), m);
        assert!(t.contains("rank1-of-2.b.bin"));
        assert!(Manifest::parse(&t[..t.len() - 5]).is_err());
        assert!(Manifest::parse("").is_err());
        assert!(
            Manifest::parse(&t.replace("ranks 2", "ranks 3")).unwrap_err().contains("checksum")
        );
    }
}
