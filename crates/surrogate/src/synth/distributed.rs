//! `surrogate synth --distributed`: the value iteration over MPI ranks (docs/scaling.md),
//! run as `mpirun -np P surrogate synth … --distributed`.
//!
//! Every rank prepares the abstraction, the labels and δ from the same inputs, holds its
//! slab of the value arrays, W and the policy ([`pipeline::distributed`]), and rank 0
//! gathers the result and writes the JSON, the text and `--save`; the other ranks print
//! nothing. Built without the feature `mpi`, `--distributed` is refused (exit 2).
//!
//! `--checkpoint DIR` (with `--checkpoint-every`, `--resume`, `--force`) writes one file per
//! rank and a manifest ([`pipeline::rank_checkpoint`]); the folder is checked, and on
//! `--resume` every rank's file read, by all ranks together before any work, so that a
//! refusal ends every rank with the same line and exit code 2.
//!
//! A rank that dies never leaves the others hanging: OpenMPI's launcher stops the other
//! ranks with SIGTERM, which every rank maps to one line on stderr and exit code 2; a
//! collective that waits longer than `SURROGATE_MPI_TIMEOUT_S` seconds (default 300) ends
//! the rank the same way (a launcher that does not stop the survivors).

use crate::bad_input;

/// The ranks' side of one distributed run: MPI initialised until this is dropped.
pub(crate) struct Session {
    #[cfg(feature = "mpi")]
    imp: imp::MpiTransport,
}

impl Session {
    /// Initialises MPI (once per process).
    ///
    /// # Errors
    /// A bad input (exit 2) when the binary was built without the feature `mpi`, or MPI
    /// cannot be initialised.
    pub(crate) fn start() -> anyhow::Result<Session> {
        #[cfg(feature = "mpi")]
        {
            Ok(Session { imp: imp::MpiTransport::start()? })
        }
        #[cfg(not(feature = "mpi"))]
        {
            Err(bad_input(
                "--distributed: this binary was built without the feature `mpi` (cargo build --release -p surrogate --features mpi; docs/scaling.md)",
            ))
        }
    }

    /// The transport of this run.
    #[cfg(feature = "mpi")]
    pub(crate) fn transport(&self) -> &imp::MpiTransport {
        &self.imp
    }

    /// This rank.
    pub(crate) fn rank(&self) -> usize {
        #[cfg(feature = "mpi")]
        {
            abstraction::tensor::Transport::rank(&self.imp)
        }
        #[cfg(not(feature = "mpi"))]
        {
            0
        }
    }

    /// Number of ranks.
    #[cfg_attr(not(feature = "mpi"), allow(dead_code))]
    pub(crate) fn size(&self) -> usize {
        #[cfg(feature = "mpi")]
        {
            abstraction::tensor::Transport::size(&self.imp)
        }
        #[cfg(not(feature = "mpi"))]
        {
            1
        }
    }
}

/// The value iteration on this rank's share, gathered on rank 0 (`Some` there, `None` on
/// the other ranks), and the JSON of the run's communication: ranks, cells per rank, bytes
/// sent per backup (measured and the model's `16 N (P − 1) / P²`), the transposes' share of
/// the backup time.
///
/// # Errors
/// A bad input when the ranks do not divide the split axes; the synthesis' errors.
#[allow(clippy::too_many_arguments)]
pub(crate) fn synthesize(
    session: &Session,
    op: &abstraction::ExactOperator,
    labels: &dyn gmdp_core::Labelling,
    dfa: &synth::Dfa,
    delta: &dyn gmdp_core::CellDelta,
    config: &synth::SynthConfig,
    observer: &mut dyn synth::Observer,
    args: &super::Args,
    fingerprint: &str,
    checkpoints: Option<pipeline::rank_checkpoint::Prepared>,
) -> anyhow::Result<(Option<synth::Synthesis>, serde_json::Value)> {
    #[cfg(feature = "mpi")]
    {
        use pipeline::rank_checkpoint::{self, RankCheckpointWriter};
        let comm = session.transport();
        let mut resume = None;
        let mut writer = None;
        if let (Some(dir), Some(prepared)) = (&args.checkpoint, checkpoints) {
            let plan = pipeline::distributed::plan(op, session.size())?;
            rank_checkpoint::check_slab(comm, prepared.resume.as_ref(), &plan)?;
            resume = prepared.resume.map(|r| r.state);
            writer = Some(RankCheckpointWriter::new(
                comm,
                dir,
                args.checkpoint_every,
                fingerprint.to_string(),
                &plan,
                prepared.next_generation,
            )?);
        }
        let mut obs = WithCheckpoints { progress: observer, writer };
        let r = pipeline::distributed::synthesize(
            op, labels, dfa, delta, config, &mut obs, resume, comm,
        )
        .map_err(|e| match (&e, &args.checkpoint) {
            (
                pipeline::PipelineError::Synth {
                    source: source @ synth::SynthError::BadResume { .. },
                    ..
                },
                Some(dir),
            ) => {
                bad_input(format!("--resume: rank {}: {}: {source}", session.rank(), dir.display()))
            }
            _ => e.into(),
        })?;
        let written = obs.writer.as_ref().map(|w| w.written);
        let p = session.size() as f64;
        let n = op.model().grid().n_cells() as f64;
        let s = r.stats;
        let per_backup = if s.backups == 0 { 0.0 } else { s.bytes_sent as f64 / s.backups as f64 };
        let json = serde_json::json!({
            "ranks": session.size(),
            "rank0_cells": r.local_cells,
            "backups": s.backups,
            "bytes_sent_per_backup_rank0": per_backup,
            "bytes_model_per_backup": 16.0 * n * (p - 1.0) / (p * p),
            "transpose_s_rank0": s.transpose_s,
            "stages_s_rank0": s.stage_s,
            "transpose_share_rank0": if s.transpose_s + s.stage_s > 0.0 { s.transpose_s / (s.transpose_s + s.stage_s) } else { 0.0 },
            "checkpoints_written": written,
        });
        Ok((r.synthesis, json))
    }
    #[cfg(not(feature = "mpi"))]
    {
        let _ = (session, op, labels, dfa, delta, config, observer, args, fingerprint, checkpoints);
        Err(bad_input("--distributed: this binary was built without the feature `mpi`"))
    }
}

/// Refuses what `--distributed` does not support yet, before any work.
pub(crate) fn check_args(args: &super::Args) -> anyhow::Result<()> {
    if args.precision != gmdp_core::Precision::F64 {
        return Err(bad_input("--distributed: runs in f64 only (drop --precision)"));
    }
    Ok(())
}

/// With `--checkpoint DIR`: the per-rank checkpoint folder checked by every rank together
/// ([`pipeline::rank_checkpoint::prepare`]; on `--resume` each rank's state read and
/// checked), before any work. `None` without `--checkpoint`.
///
/// # Errors
/// An input error (exit 2), the same on every rank.
pub(crate) fn prepare_checkpoints(
    session: &Session,
    args: &super::Args,
    fingerprint: &str,
    stopping: synth::Stopping,
) -> anyhow::Result<Option<pipeline::rank_checkpoint::Prepared>> {
    let Some(dir) = &args.checkpoint else { return Ok(None) };
    // Every rank sees the same arguments: a refusal here is every rank's.
    if args.save.as_deref() == Some(dir.as_path()) {
        return Err(bad_input("--save and --checkpoint must name different folders"));
    }
    let cap = match stopping {
        synth::Stopping::Sweeps(n) => n,
        synth::Stopping::Converge { max_sweeps, .. } => max_sweeps,
    };
    #[cfg(feature = "mpi")]
    {
        Ok(Some(pipeline::rank_checkpoint::prepare(
            session.transport(),
            dir,
            args.resume,
            args.force,
            fingerprint,
            cap,
        )?))
    }
    #[cfg(not(feature = "mpi"))]
    {
        let _ = (session, fingerprint, cap);
        Err(bad_input("--distributed: this binary was built without the feature `mpi`"))
    }
}

/// Rank 0's verdict on what it alone checks (`--save`) made every rank's: on a refusal rank 0
/// returns its own error and every other rank an input error (exit 2) with its message, so
/// that none waits in a collective for a rank that stopped.
///
/// # Errors
/// Rank 0's error, on every rank.
pub(crate) fn share_root_verdict<T>(
    session: &Session,
    verdict: anyhow::Result<T>,
) -> anyhow::Result<T> {
    #[cfg(feature = "mpi")]
    {
        let local = match &verdict {
            Ok(_) => Ok(Vec::new()),
            Err(e) => Err(format!("{e:#}").replace('\n', " ")),
        };
        match (pipeline::rank_checkpoint::agree(session.transport(), local), verdict) {
            (_, Err(e)) => Err(e),
            (Err(m), Ok(_)) => Err(bad_input(m)),
            (Ok(_), ok) => ok,
        }
    }
    #[cfg(not(feature = "mpi"))]
    {
        let _ = session;
        verdict
    }
}

/// The command line's observer and this rank's checkpoint writer.
#[cfg(feature = "mpi")]
struct WithCheckpoints<'a, W: synth::Observer> {
    progress: &'a mut dyn synth::Observer,
    writer: Option<W>,
}

#[cfg(feature = "mpi")]
impl<W: synth::Observer> synth::Observer for WithCheckpoints<'_, W> {
    fn on_sweep(&mut self, event: &synth::SweepEvent) {
        self.progress.on_sweep(event);
    }

    fn checkpoint_every(&self) -> Option<usize> {
        self.writer.as_ref().and_then(|w| w.checkpoint_every())
    }

    fn on_checkpoint(&mut self, checkpoint: &synth::Checkpoint<'_>) -> Result<(), String> {
        match &mut self.writer {
            Some(w) => w.on_checkpoint(checkpoint),
            None => Ok(()),
        }
    }
}

#[cfg(feature = "mpi")]
pub(crate) mod imp {
    use std::sync::atomic::{AtomicU64, Ordering};
    use std::time::{Duration, Instant};

    use abstraction::tensor::Transport;
    use mpi::Count;
    use mpi::collective::SystemOperation;
    use mpi::datatype::{Partition, PartitionMut};
    use mpi::environment::Universe;
    use mpi::topology::SimpleCommunicator;
    use mpi::traits::*;

    use crate::bad_input;

    /// Milliseconds since `EPOCH` at which the collective in progress started (0: none).
    static IN_COLLECTIVE: AtomicU64 = AtomicU64::new(0);
    static RANK: AtomicU64 = AtomicU64::new(u64::MAX);

    fn epoch() -> Instant {
        use std::sync::OnceLock;
        static EPOCH: OnceLock<Instant> = OnceLock::new();
        *EPOCH.get_or_init(Instant::now)
    }

    /// The MPI world (only the main thread calls MPI: `Threading::Funneled`).
    pub(crate) struct MpiTransport {
        world: SimpleCommunicator,
        rank: usize,
        size: usize,
        _universe: Universe,
    }

    // SAFETY: MPI is initialised with `Threading::Funneled` and only the thread that
    // initialised it makes MPI calls (the value iteration calls the transport from the
    // thread that runs it, never from pool workers); `Sync` is needed because the
    // operator that holds the transport is shared with the pool's tasks, which never touch it.
    unsafe impl Sync for MpiTransport {}

    extern "C" fn on_sigterm(_sig: libc::c_int) {
        let rank = RANK.load(Ordering::Relaxed);
        let mut line = *b"surrogate: rank ????: stopped by the MPI launcher (another rank failed or was killed)\n";
        if rank < 10_000 {
            let digits = [rank / 1000, rank / 100 % 10, rank / 10 % 10, rank % 10];
            for (k, d) in digits.iter().enumerate() {
                line[16 + k] = b'0' + *d as u8;
            }
        }
        // SAFETY: write(2) and _exit(2) are async-signal-safe.
        unsafe {
            libc::write(2, line.as_ptr().cast(), line.len());
            libc::_exit(2);
        }
    }

    fn timeout() -> Duration {
        let s = std::env::var("SURROGATE_MPI_TIMEOUT_S")
            .ok()
            .and_then(|v| v.parse::<f64>().ok())
            .filter(|s| *s > 0.0 && s.is_finite())
            .unwrap_or(300.0);
        Duration::from_secs_f64(s)
    }

    impl MpiTransport {
        pub(crate) fn start() -> anyhow::Result<Self> {
            let (universe, _level) = mpi::initialize_with_threading(mpi::Threading::Funneled)
                .ok_or_else(|| bad_input("--distributed: MPI was already initialised"))?;
            let world = universe.world();
            let rank = world.rank() as usize;
            let size = world.size() as usize;
            RANK.store(rank as u64, Ordering::Relaxed);
            // SAFETY: installs an async-signal-safe handler.
            unsafe {
                libc::signal(libc::SIGTERM, on_sigterm as *const () as libc::sighandler_t);
                libc::signal(libc::SIGINT, on_sigterm as *const () as libc::sighandler_t);
            }
            let limit = timeout();
            let _ = epoch();
            std::thread::Builder::new()
                .name("mpi-watchdog".into())
                .spawn(move || {
                    loop {
                        std::thread::sleep(Duration::from_millis(200));
                        let since = IN_COLLECTIVE.load(Ordering::Relaxed);
                        if since == 0 {
                            continue;
                        }
                        let now = epoch().elapsed().as_millis() as u64;
                        if now.saturating_sub(since) > limit.as_millis() as u64 {
                            let line = format!(
                                "surrogate: rank {rank}: an MPI collective waited more than {:.0} s (SURROGATE_MPI_TIMEOUT_S): another rank failed\n",
                                limit.as_secs_f64()
                            );
                            // SAFETY: write(2) of a live buffer, then _exit without unwinding
                            // (the main thread is blocked inside MPI).
                            unsafe {
                                libc::write(2, line.as_ptr().cast(), line.len());
                                libc::_exit(2);
                            }
                        }
                    }
                })
                .map_err(|e| anyhow::anyhow!("the MPI watchdog thread: {e}"))?;
            Ok(Self { world, rank, size, _universe: universe })
        }

        fn guarded<R>(&self, f: impl FnOnce() -> R) -> R {
            IN_COLLECTIVE.store(epoch().elapsed().as_millis() as u64 + 1, Ordering::Relaxed);
            let r = f();
            IN_COLLECTIVE.store(0, Ordering::Relaxed);
            r
        }
    }

    fn counts_displs(counts: &[usize]) -> (Vec<Count>, Vec<Count>) {
        let c: Vec<Count> = counts
            .iter()
            .map(|&n| Count::try_from(n).expect("an all-to-all block of at most 2³¹ − 1 elements"))
            .collect();
        let mut d = Vec::with_capacity(c.len());
        let mut at: Count = 0;
        for &n in &c {
            d.push(at);
            at = at.checked_add(n).expect("a rank's share of at most 2³¹ − 1 elements");
        }
        (c, d)
    }

    impl Transport for MpiTransport {
        fn rank(&self) -> usize {
            self.rank
        }

        fn size(&self) -> usize {
            self.size
        }

        fn all_to_all(
            &self,
            send: &[f64],
            send_counts: &[usize],
            recv: &mut [f64],
            recv_counts: &[usize],
        ) {
            let (sc, sd) = counts_displs(send_counts);
            let (rc, rd) = counts_displs(recv_counts);
            let n_send: usize = send_counts.iter().sum();
            let n_recv: usize = recv_counts.iter().sum();
            let s = Partition::new(&send[..n_send], sc, sd);
            let mut r = PartitionMut::new(&mut recv[..n_recv], rc, rd);
            self.guarded(|| self.world.all_to_all_varcount_into(&s, &mut r));
        }

        fn max(&self, local: f64) -> f64 {
            let mut out = 0.0f64;
            self.guarded(|| self.world.all_reduce_into(&local, &mut out, SystemOperation::max()));
            out
        }

        fn gather(&self, local: &[u64]) -> Option<Vec<Vec<u64>>> {
            let root = self.world.process_at_rank(0);
            let n = local.len() as u64;
            self.guarded(|| {
                if self.rank == 0 {
                    let mut lens = vec![0u64; self.size];
                    root.gather_into_root(&n, &mut lens[..]);
                    let lens: Vec<usize> = lens.iter().map(|&l| l as usize).collect();
                    let (c, d) = counts_displs(&lens);
                    let mut all = vec![0u64; lens.iter().sum()];
                    {
                        let mut part = PartitionMut::new(&mut all[..], c, d);
                        root.gather_varcount_into_root(local, &mut part);
                    }
                    let mut out = Vec::with_capacity(self.size);
                    let mut at = 0;
                    for l in lens {
                        out.push(all[at..at + l].to_vec());
                        at += l;
                    }
                    Some(out)
                } else {
                    root.gather_into(&n);
                    root.gather_varcount_into(local);
                    None
                }
            })
        }

        fn all_gather(&self, local: &[u64]) -> Vec<Vec<u64>> {
            let n = local.len() as u64;
            self.guarded(|| {
                let mut lens = vec![0u64; self.size];
                self.world.all_gather_into(&n, &mut lens[..]);
                let lens: Vec<usize> = lens.iter().map(|&l| l as usize).collect();
                let (c, d) = counts_displs(&lens);
                let mut all = vec![0u64; lens.iter().sum()];
                {
                    let mut part = PartitionMut::new(&mut all[..], c, d);
                    self.world.all_gather_varcount_into(local, &mut part);
                }
                let mut out = Vec::with_capacity(self.size);
                let mut at = 0;
                for l in lens {
                    out.push(all[at..at + l].to_vec());
                    at += l;
                }
                out
            })
        }
    }
}
