//! The exact operator distributed over ranks: the slab design of `docs/scaling.md`.
//!
//! A value array is viewed as the row-major `rows × columns` matrix of the backup (rows:
//! cells of the input-dependent axes `0..g`, columns: cells of the input-independent axes
//! `g..d`). With `P` ranks ([`SlabPlan`]) rank `r` owns
//!
//! - in the **row layout**, rows `R_r` (a slab along axis 0) with all of their columns: the
//!   input-independent stage ([`ExactOperator::fixed_stage`]) runs there;
//! - in the **column layout**, columns `C_r` (a slab along axis g) of all rows: the
//!   input-dependent stage ([`ExactOperator::dependent_stage`]), the maximum over inputs, δ,
//!   the argmax, and everything value iteration does per cell (W, clipping, the policy).
//!
//! Value arrays, W and the policy live in the column layout. One backup
//! ([`DistributedExact`]) moves W to the row layout (all-to-all), runs the
//! input-independent stage, moves it back (all-to-all) and runs the input-dependent stage.
//! Every sum stays on one rank and is the single-process sum, so the result is bitwise that
//! of [`ExactOperator`] on the whole array for any `P` and any thread count.
//!
//! The ranks talk through a [`Transport`]: MPI in the command line (feature `mpi` of the
//! `surrogate` crate), [`ThreadTransport`] (threads of one process) in tests.

use std::ops::Range;
use std::sync::{Arc, Barrier, Mutex};
use std::time::Instant;

use gmdp_core::{
    ArgmaxIndex, BellmanOperator, CellDelta, InputId, Labelling, Letter, LetterSetId, Par, StateId,
};

use super::exact::ExactOperator;

/// The collective operations the distributed operator needs. Every rank calls them in the
/// same order (they are collectives).
pub trait Transport: Sync {
    /// This rank (0-based).
    fn rank(&self) -> usize;
    /// Number of ranks.
    fn size(&self) -> usize;
    /// All-to-all with variable counts: `send` holds the block for rank 0, then for rank 1,
    /// …, `send_counts[q]` elements for rank `q`; `recv` receives rank 0's block for this
    /// rank, then rank 1's, …, `recv_counts[p]` elements from rank `p`.
    fn all_to_all(
        &self,
        send: &[f64],
        send_counts: &[usize],
        recv: &mut [f64],
        recv_counts: &[usize],
    );
    /// The maximum of `local` over all ranks, on every rank.
    fn max(&self, local: f64) -> f64;
    /// The `local` arrays of all ranks on rank 0 (in rank order); `None` on the others.
    fn gather(&self, local: &[u64]) -> Option<Vec<Vec<u64>>>;
    /// The `local` arrays of all ranks on every rank (in rank order): how the ranks agree on
    /// a decision (a checkpoint's status, a refusal) so that none waits for a rank that
    /// stopped.
    fn all_gather(&self, local: &[u64]) -> Vec<Vec<u64>>;
}

/// How the rows and the columns of the backup's matrix are split over the ranks: equal
/// slabs along axis 0 (rows) and along axis g, the first input-independent axis (columns).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SlabPlan {
    /// Rows of each rank in the row layout.
    pub rows: Vec<Range<usize>>,
    /// Columns of each rank in the column layout.
    pub cols: Vec<Range<usize>>,
    /// All rows (cells of the input-dependent axes).
    pub n_rows: usize,
    /// All columns (cells of the input-independent axes).
    pub n_cols: usize,
}

impl SlabPlan {
    /// Slabs of the exact operator's matrix over `ranks` ranks.
    ///
    /// # Errors
    /// A one-line reason when `ranks` is 0, the operator has no input-dependent or no
    /// input-independent axis, or `ranks` does not divide the cell counts of axis 0 and of
    /// axis g (the split axes).
    pub fn new(op: &ExactOperator, ranks: usize) -> Result<Self, String> {
        let counts = op.model().grid().counts();
        let g = op.input_dependent_axes();
        if ranks == 0 {
            return Err("0 ranks".into());
        }
        if g == 0 || g == counts.len() {
            return Err(format!(
                "the distributed backup needs input-dependent and input-independent axes; this model has {g} of {} input-dependent",
                counts.len()
            ));
        }
        for axis in [0, g] {
            if !counts[axis].is_multiple_of(ranks) {
                return Err(format!(
                    "{ranks} ranks do not divide the {} cells of axis {axis} (the split axes are 0 and {g}, with {} and {} cells)",
                    counts[axis], counts[0], counts[g]
                ));
            }
        }
        let n_rows: usize = counts[..g].iter().product();
        let n_cols: usize = counts[g..].iter().product();
        let split = |n: usize| -> Vec<Range<usize>> {
            (0..ranks).map(|r| r * n / ranks..(r + 1) * n / ranks).collect()
        };
        Ok(Self { rows: split(n_rows), cols: split(n_cols), n_rows, n_cols })
    }

    /// Number of ranks.
    pub fn ranks(&self) -> usize {
        self.rows.len()
    }

    /// Cells a rank holds (the same in both layouts).
    pub fn local_cells(&self, rank: usize) -> usize {
        self.n_rows * self.cols[rank].len()
    }

    /// The global cell of local cell `k` of `rank` in the column layout.
    #[inline]
    pub fn global_cell(&self, rank: usize, k: usize) -> usize {
        let c = &self.cols[rank];
        let w = c.len();
        (k / w) * self.n_cols + c.start + k % w
    }

    /// The whole array on rank 0 from every rank's column-layout share (bit patterns, rank
    /// order as [`Transport::gather`] returns them); `None` when a share has the wrong length.
    pub fn assemble<V: Copy + Default>(&self, shares: &[Vec<V>]) -> Option<Vec<V>> {
        if shares.len() != self.ranks() {
            return None;
        }
        let mut all = vec![V::default(); self.n_rows * self.n_cols];
        for (r, share) in shares.iter().enumerate() {
            let c = &self.cols[r];
            if share.len() != self.local_cells(r) {
                return None;
            }
            for (i, row) in share.chunks(c.len()).enumerate() {
                all[i * self.n_cols + c.start..i * self.n_cols + c.end].copy_from_slice(row);
            }
        }
        Some(all)
    }
}

/// Communication and time of the backups so far (per rank).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct DistStats {
    /// Backups done.
    pub backups: u64,
    /// Bytes this rank sent to other ranks in the transposes (its own block excluded).
    pub bytes_sent: u64,
    /// Seconds in the two transposes (packing and the all-to-all, waiting included).
    pub transpose_s: f64,
    /// Seconds in the two stages.
    pub stage_s: f64,
}

/// One rank's share of an [`ExactOperator`] (f64) distributed by a [`SlabPlan`]: a
/// [`BellmanOperator`] on the rank's cells in the column layout (local cell `k` is global
/// cell [`SlabPlan::global_cell`]), so that value iteration runs on it unchanged, each rank
/// on its own share, with the residual reduced over the ranks
/// ([`BellmanOperator::reduce_residual`]).
///
/// The δ given to a backup is indexed by **global** cells (give every rank the whole δ).
/// [`BellmanOperator::expectation`] is not available on a share (it panics).
pub struct DistributedExact<'a, C: Transport + ?Sized> {
    op: &'a ExactOperator,
    plan: SlabPlan,
    comm: &'a C,
    rank: usize,
    /// The one extra buffer of a rank's size (the other layout in flight).
    buffer: Mutex<Vec<f64>>,
    stats: Mutex<DistStats>,
}

impl<'a, C: Transport + ?Sized> DistributedExact<'a, C> {
    /// This rank's share (the plan must be made for `comm.size()` ranks).
    ///
    /// # Errors
    /// When the plan's rank count is not the transport's.
    pub fn new(op: &'a ExactOperator, plan: SlabPlan, comm: &'a C) -> Result<Self, String> {
        if plan.ranks() != comm.size() {
            return Err(format!(
                "a plan for {} ranks on a transport of {}",
                plan.ranks(),
                comm.size()
            ));
        }
        let rank = comm.rank();
        Ok(Self {
            op,
            plan,
            comm,
            rank,
            buffer: Mutex::new(Vec::new()),
            stats: Mutex::new(DistStats::default()),
        })
    }

    /// The plan.
    pub fn plan(&self) -> &SlabPlan {
        &self.plan
    }

    /// The transport.
    pub fn transport(&self) -> &C {
        self.comm
    }

    /// Communication and time so far.
    pub fn stats(&self) -> DistStats {
        *self.stats.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// The labelling `labels` (of the whole grid) seen on this rank's cells.
    pub fn local_labels<'l, L: Labelling + ?Sized>(&self, labels: &'l L) -> SlabLabelling<'l, L> {
        let c = &self.plan.cols[self.rank];
        SlabLabelling {
            inner: labels,
            n_rows: self.plan.n_rows,
            n_cols: self.plan.n_cols,
            col0: c.start,
            width: c.len(),
        }
    }

    /// Column layout (`w`) to row layout (`w` again), through `buf`.
    fn to_rows(&self, w: &mut [f64], buf: &mut [f64]) {
        let p = self.plan.ranks();
        let r = self.rank;
        let width = self.plan.cols[r].len();
        let send: Vec<usize> = (0..p).map(|q| self.plan.rows[q].len() * width).collect();
        let my_rows = self.plan.rows[r].len();
        let recv: Vec<usize> = (0..p).map(|q| my_rows * self.plan.cols[q].len()).collect();
        // The column layout is row-major, so rank q's rows are one contiguous run.
        self.comm.all_to_all(w, &send, buf, &recv);
        let m = self.plan.n_cols;
        let mut off = 0;
        for q in 0..p {
            let cq = &self.plan.cols[q];
            for i in 0..my_rows {
                w[i * m + cq.start..i * m + cq.end]
                    .copy_from_slice(&buf[off + i * cq.len()..off + (i + 1) * cq.len()]);
            }
            off += my_rows * cq.len();
        }
    }

    /// Row layout (`w`) to column layout (`w` again), through `buf`.
    fn to_cols(&self, w: &mut [f64], buf: &mut [f64]) {
        let p = self.plan.ranks();
        let r = self.rank;
        let m = self.plan.n_cols;
        let my_rows = self.plan.rows[r].len();
        let mut off = 0;
        for q in 0..p {
            let cq = &self.plan.cols[q];
            for i in 0..my_rows {
                buf[off + i * cq.len()..off + (i + 1) * cq.len()]
                    .copy_from_slice(&w[i * m + cq.start..i * m + cq.end]);
            }
            off += my_rows * cq.len();
        }
        let send: Vec<usize> = (0..p).map(|q| my_rows * self.plan.cols[q].len()).collect();
        let width = self.plan.cols[r].len();
        let recv: Vec<usize> = (0..p).map(|q| self.plan.rows[q].len() * width).collect();
        // Received in rank order, rank q's rows R_q × my columns: the column layout.
        self.comm.all_to_all(buf, &send, w, &recv);
    }
}

impl<C: Transport + ?Sized> BellmanOperator for DistributedExact<'_, C> {
    fn n_states(&self) -> usize {
        self.plan.local_cells(self.rank)
    }

    fn n_inputs(&self) -> usize {
        self.op.model().n_inputs()
    }

    fn backup(
        &self,
        w: &mut [f64],
        w_outside: f64,
        delta: &dyn CellDelta,
        par: Par,
        value: &mut [f64],
        argmax: Option<&mut [ArgmaxIndex]>,
    ) {
        self.backup_in_place(w, w_outside, delta, par, argmax);
        value.copy_from_slice(w);
    }

    fn backup_in_place(
        &self,
        w: &mut [f64],
        w_outside: f64,
        delta: &dyn CellDelta,
        par: Par,
        argmax: Option<&mut [ArgmaxIndex]>,
    ) {
        let n = self.n_states();
        assert_eq!(w.len(), n, "W length (this rank's cells)");
        let mut buf = self.buffer.lock().unwrap_or_else(|e| e.into_inner());
        buf.resize(n, 0.0);
        let t0 = Instant::now();
        self.to_rows(w, &mut buf);
        let t1 = Instant::now();
        self.op.fixed_stage(w, w_outside, par);
        let t2 = Instant::now();
        self.to_cols(w, &mut buf);
        let t3 = Instant::now();
        let c = &self.plan.cols[self.rank];
        self.op.dependent_stage(w, c.start, c.len(), w_outside, delta, par, argmax);
        let t4 = Instant::now();
        let mut s = self.stats.lock().unwrap_or_else(|e| e.into_inner());
        s.backups += 1;
        // Both transposes: everything but the block this rank keeps.
        let own = self.plan.rows[self.rank].len() * c.len();
        s.bytes_sent += 2 * 8 * (n - own) as u64;
        s.transpose_s += (t1 - t0).as_secs_f64() + (t3 - t2).as_secs_f64();
        s.stage_s += (t2 - t1).as_secs_f64() + (t4 - t3).as_secs_f64();
    }

    fn in_place_is_free(&self) -> bool {
        true
    }

    fn expectation(&self, _w: &[f64], _w_outside: f64, _state: StateId, _input: InputId) -> f64 {
        panic!("expectation is not available on one rank's share of a distributed operator")
    }

    fn scratch_bytes(&self) -> u64 {
        self.op.scratch_bytes() + 8 * self.n_states() as u64
    }

    fn held_bytes(&self) -> u64 {
        self.op.held_bytes()
    }

    fn reduce_residual(&self, local: f64) -> f64 {
        self.comm.max(local)
    }
}

/// A labelling of the whole grid seen on one rank's cells in the column layout
/// ([`DistributedExact::local_labels`]).
pub struct SlabLabelling<'l, L: ?Sized> {
    inner: &'l L,
    n_rows: usize,
    n_cols: usize,
    col0: usize,
    width: usize,
}

impl<L: ?Sized> SlabLabelling<'_, L> {
    #[inline]
    fn global(&self, k: usize) -> usize {
        (k / self.width) * self.n_cols + self.col0 + k % self.width
    }
}

impl<L: Labelling + ?Sized> Labelling for SlabLabelling<'_, L> {
    fn n_states(&self) -> usize {
        self.n_rows * self.width
    }

    fn propositions(&self) -> &[String] {
        self.inner.propositions()
    }

    fn letter_sets(&self) -> &[Vec<Letter>] {
        self.inner.letter_sets()
    }

    fn letter_set_of(&self, state: StateId) -> LetterSetId {
        self.inner.letter_set_of(StateId::new(self.global(state.index())))
    }

    fn fill_letter_sets(&self, first: StateId, out: &mut [LetterSetId]) {
        // Runs of consecutive global cells (within one row).
        let mut k = first.index();
        let mut done = 0;
        while done < out.len() {
            let in_row = self.width - k % self.width;
            let len = in_row.min(out.len() - done);
            self.inner.fill_letter_sets(StateId::new(self.global(k)), &mut out[done..done + len]);
            done += len;
            k += len;
        }
    }
}

/// Ranks as threads of one process (tests, and the same code path as MPI without it): make
/// the group with [`ThreadTransport::group`] and give each thread its member.
pub struct ThreadTransport {
    rank: usize,
    shared: Arc<ThreadShared>,
}

struct ThreadShared {
    size: usize,
    barrier: Barrier,
    /// `mail[from · size + to]`.
    mail: Mutex<Vec<Vec<f64>>>,
    values: Mutex<Vec<f64>>,
    shares: Mutex<Vec<Vec<u64>>>,
}

impl ThreadTransport {
    /// A group of `size` members (rank order).
    pub fn group(size: usize) -> Vec<ThreadTransport> {
        let shared = Arc::new(ThreadShared {
            size,
            barrier: Barrier::new(size),
            mail: Mutex::new(vec![Vec::new(); size * size]),
            values: Mutex::new(vec![0.0; size]),
            shares: Mutex::new(vec![Vec::new(); size]),
        });
        (0..size).map(|rank| ThreadTransport { rank, shared: Arc::clone(&shared) }).collect()
    }
}

impl Transport for ThreadTransport {
    fn rank(&self) -> usize {
        self.rank
    }

    fn size(&self) -> usize {
        self.shared.size
    }

    fn all_to_all(
        &self,
        send: &[f64],
        send_counts: &[usize],
        recv: &mut [f64],
        recv_counts: &[usize],
    ) {
        let p = self.shared.size;
        {
            let mut mail = self.shared.mail.lock().unwrap_or_else(|e| e.into_inner());
            let mut off = 0;
            for q in 0..p {
                mail[self.rank * p + q] = send[off..off + send_counts[q]].to_vec();
                off += send_counts[q];
            }
        }
        self.shared.barrier.wait();
        {
            let mail = self.shared.mail.lock().unwrap_or_else(|e| e.into_inner());
            let mut off = 0;
            for q in 0..p {
                let m = &mail[q * p + self.rank];
                assert_eq!(m.len(), recv_counts[q], "all-to-all counts");
                recv[off..off + m.len()].copy_from_slice(m);
                off += m.len();
            }
        }
        self.shared.barrier.wait();
    }

    fn max(&self, local: f64) -> f64 {
        self.shared.values.lock().unwrap_or_else(|e| e.into_inner())[self.rank] = local;
        self.shared.barrier.wait();
        let m = self
            .shared
            .values
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .iter()
            .fold(f64::NEG_INFINITY, |a, &b| a.max(b));
        self.shared.barrier.wait();
        m
    }

    fn gather(&self, local: &[u64]) -> Option<Vec<Vec<u64>>> {
        self.shared.shares.lock().unwrap_or_else(|e| e.into_inner())[self.rank] = local.to_vec();
        self.shared.barrier.wait();
        let out = (self.rank == 0)
            .then(|| self.shared.shares.lock().unwrap_or_else(|e| e.into_inner()).clone());
        self.shared.barrier.wait();
        out
    }

    fn all_gather(&self, local: &[u64]) -> Vec<Vec<u64>> {
        self.shared.shares.lock().unwrap_or_else(|e| e.into_inner())[self.rank] = local.to_vec();
        self.shared.barrier.wait();
        let out = self.shared.shares.lock().unwrap_or_else(|e| e.into_inner()).clone();
        self.shared.barrier.wait();
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::{Grid, InputGrid};
    use crate::memory::MemoryLimit;
    use crate::model::{AxisDynamics, FactoredModel};
    use crate::tensor::{OperatorConfig, tests::pseudo};
    use gmdp_core::{AxisBox, ConstCellDelta, TableCellDelta};

    /// Four axes as in the case study (axis 1 picked by axis 0, axis 3 by axis 2; axes 0, 1
    /// input-dependent), or three with one input-dependent axis.
    pub(crate) fn model(counts: &[usize]) -> FactoredModel {
        let d = counts.len();
        let g = if d == 4 { 2 } else { 1 };
        let grid = Grid::new(
            AxisBox::new(vec![-1.0; d], (0..d).map(|a| 1.0 + a as f64).collect()).unwrap(),
            counts.to_vec(),
        )
        .unwrap();
        let inputs =
            InputGrid::from_points(1, vec![vec![-0.6], vec![0.0], vec![0.4], vec![0.9]]).unwrap();
        let axes = (0..d)
            .map(|a| AxisDynamics {
                self_coeff: 0.8 + 0.05 * a as f64,
                parent: match (d, a) {
                    (4, 1) => Some((0, 0.3)),
                    (4, 3) => Some((2, -0.2)),
                    (3, 2) => Some((1, 0.25)),
                    _ => None,
                },
                input_coeffs: vec![if a < g { 0.5 - 0.2 * a as f64 } else { 0.0 }],
                offset: 0.05 * a as f64,
                std_dev: (0.15 + 0.04 * a as f64) * grid.domain().width(a),
            })
            .collect();
        FactoredModel::new(grid, inputs, axes).unwrap()
    }

    fn bits(x: &[f64]) -> Vec<u64> {
        x.iter().map(|v| v.to_bits()).collect()
    }

    /// One backup of every rank's share, assembled, is bitwise the whole operator's backup
    /// (values and argmax), for rank counts dividing the split axes, both parallel modes,
    /// constant and per-cell δ, both values of lost mass; block widths that do not divide a
    /// rank's columns included.
    #[test]
    fn shares_assemble_to_the_whole_backup() {
        for (counts, width) in [
            (vec![12usize, 6, 8, 10], 24usize),
            (vec![12, 6, 8, 10], 7),
            (vec![8, 20, 12], 24),
            (vec![24, 16, 12, 16], 24),
        ] {
            let config = OperatorConfig {
                block_width: width,
                ..OperatorConfig::with_limit(MemoryLimit::gib(4.0))
            };
            let op = ExactOperator::new(model(&counts), &config).unwrap();
            let n = op.model().grid().n_cells();
            let w: Vec<f64> = (0..n).map(|i| pseudo(i, 5)).collect();
            let table = TableCellDelta::new(
                (0..n).map(|i| 0.05 * pseudo(i, 9)).collect(),
                vec![0.0, 0.01, 0.02, 0.005],
            )
            .unwrap();
            let deltas: [&dyn CellDelta; 2] = [&ConstCellDelta(0.02), &table];
            for delta in deltas {
                for w_out in [0.0, 1.0] {
                    let mut whole = w.clone();
                    let mut arg = vec![0u16; n];
                    op.backup_in_place(&mut whole, w_out, delta, Par::Seq, Some(&mut arg));
                    for ranks in [1usize, 2, 3, 4] {
                        let Ok(plan) = SlabPlan::new(&op, ranks) else { continue };
                        for par in [Par::Seq, Par::Rayon] {
                            let group = ThreadTransport::group(ranks);
                            let shares: Vec<(Vec<f64>, Vec<u16>)> = std::thread::scope(|s| {
                                let handles: Vec<_> = group
                                    .iter()
                                    .map(|comm| {
                                        let (op, plan, w) = (&op, plan.clone(), &w);
                                        s.spawn(move || {
                                            let r = comm.rank();
                                            let share =
                                                DistributedExact::new(op, plan, comm).unwrap();
                                            let k = share.n_states();
                                            let mut local: Vec<f64> = (0..k)
                                                .map(|k| w[share.plan().global_cell(r, k)])
                                                .collect();
                                            let mut a = vec![0u16; k];
                                            share.backup_in_place(
                                                &mut local,
                                                w_out,
                                                delta,
                                                par,
                                                Some(&mut a),
                                            );
                                            let s = share.stats();
                                            let own = share.plan().rows[r].len()
                                                * share.plan().cols[r].len();
                                            assert_eq!(s.bytes_sent, 16 * (k - own) as u64);
                                            (local, a)
                                        })
                                    })
                                    .collect();
                                handles.into_iter().map(|h| h.join().unwrap()).collect()
                            });
                            let values: Vec<Vec<f64>> =
                                shares.iter().map(|s| s.0.clone()).collect();
                            let args: Vec<Vec<u16>> = shares.iter().map(|s| s.1.clone()).collect();
                            let got = plan.assemble(&values).unwrap();
                            let got_arg = plan.assemble(&args).unwrap();
                            assert_eq!(
                                bits(&got),
                                bits(&whole),
                                "{counts:?}/{width}, {ranks} ranks, {par:?}, w_out {w_out}"
                            );
                            assert_eq!(got_arg, arg, "argmax {counts:?}, {ranks} ranks");
                        }
                    }
                }
            }
        }
    }

    /// The plan refuses rank counts that do not divide the split axes, with the axes named.
    #[test]
    fn plans_need_divisible_split_axes() {
        let op = ExactOperator::new(
            model(&[12, 6, 8, 10]),
            &OperatorConfig::with_limit(MemoryLimit::gib(4.0)),
        )
        .unwrap();
        assert!(SlabPlan::new(&op, 4).is_ok());
        let e = SlabPlan::new(&op, 3).unwrap_err();
        assert!(e.contains("axis 2") && e.contains("8 cells"), "{e}");
        assert!(SlabPlan::new(&op, 0).is_err());
        let p = SlabPlan::new(&op, 2).unwrap();
        let cells: Vec<usize> = (0..2)
            .flat_map(|r| (0..p.local_cells(r)).map(move |k| (r, k)))
            .map(|(r, k)| p.global_cell(r, k))
            .collect();
        let mut sorted = cells.clone();
        sorted.sort_unstable();
        assert_eq!(
            sorted,
            (0..p.n_rows * p.n_cols).collect::<Vec<_>>(),
            "the shares partition the cells"
        );
    }
}
