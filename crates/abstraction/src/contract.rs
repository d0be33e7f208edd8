//! Batched one-dimensional contractions of a row-major tensor along one axis.
//!
//! `T'[…, i, …] = Σ_j K_sel[i, j] T[…, j, …]` where the matrix `K_sel` is selected by the
//! index of an optional *parent* axis `p < axis` (already a source index when the parent was
//! contracted first). Lines are batched into GEMMs ([`gemm`], sequential inside a task):
//!
//! - when the axis has a long inner block (`inner ≥ MIN_INNER`), each outer slab is an
//!   `n × inner` matrix and `K · X` is taken per column chunk of fixed width;
//! - otherwise lines are rows of a strided matrix and `X · Kᵀ` is taken per fixed row chunk
//!   of lines that share the same parent index.
//!
//! [`gemm`] is a register-blocked AVX-512 kernel (8 × 24 tiles, both operands packed, the
//! kernels pre-packed when they are built) when the CPU has AVX-512F, and faer otherwise.
//! Every output element is one sequential sum over the contracted index in both routes.
//!
//! Tasks have fixed shapes that do not depend on the thread count, and every output element
//! is produced by exactly one task, so results are bitwise identical for any number of
//! threads. Memory: one scratch buffer of at most `max(n · COL_CHUNK, ROW_CHUNK · n)` f64 per
//! worker plus the packing buffers of [`gemm`]; the tensor is updated in place.

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef};

use gmdp_core::Par;
use rayon::prelude::*;

use crate::shared::SharedPtr;

/// Column chunk of the long-inner case.
pub(crate) const COL_CHUNK: usize = 512;
/// Row chunk of the short-inner case.
pub(crate) const ROW_CHUNK: usize = 256;
/// Inner block length from which the column form is used.
pub(crate) const MIN_INNER: usize = 16;

/// Square kernel matrices of one axis, `K[sel][i][j]` row-major (i = source, j = target).
///
/// After [`AxisKernel::finish`] it also holds the transposes `Kᵀ[sel]` (row-major), which the
/// short-inner (row) form of the contraction streams as its right-hand side.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct AxisKernel {
    pub(crate) n: usize,
    pub(crate) n_sel: usize,
    pub(crate) data: Vec<f64>,
    /// `Kᵀ[sel]` row-major (empty until [`AxisKernel::finish`]).
    pub(crate) data_t: Vec<f64>,
    /// `K[sel]` packed into the row panels of [`gemm`]'s register kernel (see [`pack_lhs`]).
    pub(crate) packed: Vec<f64>,
}

impl AxisKernel {
    pub(crate) fn zeros(n: usize, n_sel: usize) -> Self {
        Self { n, n_sel, data: vec![0.0; n * n * n_sel], data_t: Vec::new(), packed: Vec::new() }
    }

    /// Stores the transposes (call once all rows are written; the contraction needs them).
    pub(crate) fn finish(mut self) -> Self {
        let n = self.n;
        let mut t = vec![0.0; self.data.len()];
        for sel in 0..self.n_sel {
            let m = &self.data[sel * n * n..(sel + 1) * n * n];
            let tt = &mut t[sel * n * n..(sel + 1) * n * n];
            for i in 0..n {
                for j in 0..n {
                    tt[j * n + i] = m[i * n + j];
                }
            }
        }
        self.data_t = t;
        let per = packed_lhs_len(n, n);
        let mut packed = vec![0.0; per * self.n_sel];
        for sel in 0..self.n_sel {
            let op =
                Operand { ptr: self.data[sel * n * n..].as_ptr(), row_stride: n, col_stride: 1 };
            // SAFETY: the operand names the n × n matrix `sel`, inside `data`.
            unsafe { pack_lhs(n, n, op, &mut packed[sel * per..(sel + 1) * per]) };
        }
        self.packed = packed;
        self
    }

    /// The packed form of `K[sel]` (see [`pack_lhs`]).
    #[inline]
    pub(crate) fn packed(&self, sel: usize) -> &[f64] {
        let per = packed_lhs_len(self.n, self.n);
        &self.packed[sel * per..(sel + 1) * per]
    }

    #[inline]
    pub(crate) fn matrix(&self, sel: usize) -> &[f64] {
        &self.data[sel * self.n * self.n..(sel + 1) * self.n * self.n]
    }

    #[inline]
    pub(crate) fn matrix_t(&self, sel: usize) -> &[f64] {
        assert!(!self.data_t.is_empty(), "AxisKernel::finish was not called");
        &self.data_t[sel * self.n * self.n..(sel + 1) * self.n * self.n]
    }

    /// `dst = K[sel] · src` for row-major `n × cols` matrices `src` and `dst` (rows `cols`
    /// apart), through [`gemm`] with the packed kernel.
    ///
    /// # Panics
    /// If `src` or `dst` is shorter than `n · cols`.
    pub(crate) fn apply(&self, sel: usize, src: &[f64], dst: &mut [f64], cols: usize) {
        let n = self.n;
        assert!(src.len() >= n * cols && dst.len() >= n * cols, "kernel operand sizes");
        let a = Operand { ptr: self.matrix(sel).as_ptr(), row_stride: n, col_stride: 1 };
        // SAFETY: A is the n × n matrix K[sel]; src and dst hold n × cols elements and are
        // distinct (a shared and a mutable borrow).
        unsafe {
            gemm(n, n, cols, a, Some(self.packed(sel)), src.as_ptr(), cols, dst.as_mut_ptr(), cols)
        };
    }

    #[inline]
    pub(crate) fn row_mut(&mut self, sel: usize, i: usize) -> &mut [f64] {
        let n = self.n;
        &mut self.data[(sel * n + i) * n..(sel * n + i + 1) * n]
    }
}

/// Contracts `data` (shape `shape`, row-major) along `axis` with `kernel`, in place.
///
/// # Panics
/// On inconsistent sizes or a parent that is not a lower axis (caller bugs).
pub(crate) fn contract_axis(
    data: &mut [f64],
    shape: &[usize],
    axis: usize,
    kernel: &AxisKernel,
    parent: Option<usize>,
    par: Par,
) {
    let n = shape[axis];
    assert_eq!(kernel.n, n, "kernel size");
    let outer: usize = shape[..axis].iter().product();
    let inner: usize = shape[axis + 1..].iter().product();
    assert_eq!(data.len(), outer * n * inner, "tensor size");
    if let Some(p) = parent {
        assert!(p < axis, "parent axis must precede the contracted axis");
        assert_eq!(kernel.n_sel, shape[p], "one kernel matrix per parent index");
    } else {
        assert_eq!(kernel.n_sel, 1, "one kernel matrix without parent");
    }
    if data.is_empty() {
        return;
    }
    let ptr = SharedPtr::new(data);
    if inner >= MIN_INNER {
        let between: usize = parent.map_or(1, |p| shape[p + 1..axis].iter().product());
        let n_chunks = inner.div_ceil(COL_CHUNK);
        let task = move |scratch: &mut Vec<f64>, t: usize| {
            let o = t / n_chunks;
            let c0 = (t % n_chunks) * COL_CHUNK;
            let w = COL_CHUNK.min(inner - c0);
            let sel = parent.map_or(0, |p| (o / between) % shape[p]);
            let base = o * n * inner + c0;
            let a_op = Operand { ptr: kernel.matrix(sel).as_ptr(), row_stride: n, col_stride: 1 };
            // SAFETY: task t reads and writes exactly the elements base + i·inner + c for
            // i < n, c < w; distinct tasks have distinct (o, chunk) and hence disjoint sets.
            // C over B: the same n × w elements, same stride, m = k = n.
            let done = unsafe {
                let at = ptr.get().add(base);
                gemm_overwriting(n, n, w, a_op, Some(kernel.packed(sel)), at, inner, at, inner)
            };
            if done {
                return;
            }
            scratch.resize(n * w, 0.0);
            // SAFETY: as above.
            unsafe {
                gemm(
                    n,
                    n,
                    w,
                    Operand { ptr: kernel.matrix(sel).as_ptr(), row_stride: n, col_stride: 1 },
                    Some(kernel.packed(sel)),
                    ptr.get().add(base) as *const f64,
                    inner,
                    scratch.as_mut_ptr(),
                    w,
                )
            };
            for i in 0..n {
                // SAFETY: as above (this task's elements only).
                let dst =
                    unsafe { std::slice::from_raw_parts_mut(ptr.get().add(base + i * inner), w) };
                dst.copy_from_slice(&scratch[i * w..(i + 1) * w]);
            }
        };
        run_tasks(outer * n_chunks, par, task);
    } else {
        // Lines as rows: row r of group g starts at offset(g) + r · row_stride, stride `inner`.
        let (n_groups, rows, row_stride, between) = match parent {
            None => (1usize, outer, n * inner, 1usize),
            Some(p) => {
                let between: usize = shape[p + 1..axis].iter().product();
                let s_p = shape[p];
                (s_p * between, outer / (s_p * between), s_p * between * n * inner, between)
            }
        };
        let n_row_chunks = rows.div_ceil(ROW_CHUNK);
        let per_group = inner * n_row_chunks;
        let task = move |scratch: &mut Vec<f64>, t: usize| {
            let g = t / per_group;
            let rest = t % per_group;
            let c = rest / n_row_chunks;
            let r0 = (rest % n_row_chunks) * ROW_CHUNK;
            let q = ROW_CHUNK.min(rows - r0);
            // Group g = sel · between + t_between.
            let sel = if parent.is_some() { g / between } else { 0 };
            let base = g * n * inner + c + r0 * row_stride;
            let a_op = Operand {
                ptr: ptr.get().wrapping_add(base) as *const f64,
                row_stride,
                col_stride: inner,
            };
            if inner == 1 {
                // SAFETY: as below; C over A (the same q × n elements, lines contiguous).
                let done = unsafe {
                    gemm_overwriting(
                        q,
                        n,
                        n,
                        a_op,
                        None,
                        kernel.matrix_t(sel).as_ptr(),
                        n,
                        ptr.get().add(base),
                        row_stride,
                    )
                };
                if done {
                    return;
                }
            }
            scratch.resize(q * n, 0.0);
            // SAFETY: task t reads/writes base + r·row_stride + j·inner for r < q, j < n;
            // (group, column, row chunk) triples index disjoint line sets.
            unsafe {
                gemm(q, n, n, a_op, None, kernel.matrix_t(sel).as_ptr(), n, scratch.as_mut_ptr(), n)
            };
            for r in 0..q {
                for j in 0..n {
                    // SAFETY: as above.
                    unsafe {
                        *ptr.get().add(base + r * row_stride + j * inner) = scratch[r * n + j]
                    };
                }
            }
        };
        run_tasks(n_groups * per_group, par, task);
    }
}

/// A strided left-hand matrix `A[i][p] = *ptr.add(i·row_stride + p·col_stride)`.
#[derive(Clone, Copy)]
pub(crate) struct Operand {
    pub(crate) ptr: *const f64,
    pub(crate) row_stride: usize,
    pub(crate) col_stride: usize,
}

/// `C[i][c] = Σ_{p < k} A[i][p] · B[p][c]` for `i < m`, `c < cols`, with `B` and `C` row-major
/// with unit column stride (`B[p][c] = b[p·b_stride + c]`, `C[i][c] = c[i·c_stride + c]`).
///
/// Every element is one sequential sum over `p = 0, 1, …, k−1` (fused multiply-adds on the
/// AVX-512 path), so the result does not depend on how callers tile or parallelise. Uses an
/// AVX-512 register-blocked kernel (8 rows × 24 columns) when the CPU has it, faer otherwise.
///
/// `a_packed`, when given, is `A` already packed by [`pack_lhs`] (the kernels are packed
/// once when they are built).
///
/// # Safety
/// The pointers must be valid for every element named above, and `C` must not overlap `A`
/// or `B`.
#[inline]
pub(crate) unsafe fn gemm(
    m: usize,
    k: usize,
    cols: usize,
    a: Operand,
    a_packed: Option<&[f64]>,
    b: *const f64,
    b_stride: usize,
    c: *mut f64,
    c_stride: usize,
) {
    if m == 0 || cols == 0 {
        return;
    }
    let _flush = FlushSubnormals::new();
    #[cfg(target_arch = "x86_64")]
    if avx512::available() {
        // SAFETY: AVX-512F checked; pointer validity is the caller's.
        unsafe { gemm_avx512(m, k, cols, a, a_packed, b, b_stride, c, c_stride, true) };
        return;
    }
    // SAFETY: as documented for the caller.
    unsafe { gemm_faer(m, k, cols, a, b, b_stride, c, c_stride) }
}

/// [`gemm`] with `C` written over one of its operands, which saves the caller a scratch
/// matrix and the copy back. Allowed overlaps: `C` is exactly `A` (`A` is packed whole before
/// any element of `C` is written), or `C` is exactly `B` with `m = k` and the same stride
/// (`B`'s columns are packed chunk by chunk, all `k` rows, before that chunk of `C` is
/// written, and a chunk of `C` covers only the chunk's columns). The sums are those of
/// [`gemm`], bit for bit.
///
/// Returns `false`, touching nothing, when only the portable route is available (faer reads
/// its operands while it writes); the caller then takes the out-of-place route.
///
/// # Safety
/// As [`gemm`], with the overlaps above allowed and no other.
pub(crate) unsafe fn gemm_overwriting(
    m: usize,
    k: usize,
    cols: usize,
    a: Operand,
    a_packed: Option<&[f64]>,
    b: *const f64,
    b_stride: usize,
    c: *mut f64,
    c_stride: usize,
) -> bool {
    #[cfg(target_arch = "x86_64")]
    if avx512::available() {
        if m == 0 || cols == 0 {
            return true;
        }
        let _flush = FlushSubnormals::new();
        // SAFETY: AVX-512F checked; B is read through its packed chunks only (the
        // direct-panel shortcut is off), so the overlaps documented above are safe.
        unsafe { gemm_avx512(m, k, cols, a, a_packed, b, b_stride, c, c_stride, false) };
        return true;
    }
    let _ = (m, k, cols, a, a_packed, b, b_stride, c, c_stride);
    false
}

/// The AVX-512 route of [`gemm`] and [`gemm_overwriting`]: packs `A` unless given packed
/// (into this thread's buffer, before anything is written), then runs the register kernel;
/// `allow_direct` lets it read an aligned one-tile `B` in place.
///
/// # Safety
/// AVX-512F must be available; pointers as for the caller.
#[cfg(target_arch = "x86_64")]
#[allow(clippy::too_many_arguments)]
unsafe fn gemm_avx512(
    m: usize,
    k: usize,
    cols: usize,
    a: Operand,
    a_packed: Option<&[f64]>,
    b: *const f64,
    b_stride: usize,
    c: *mut f64,
    c_stride: usize,
    allow_direct: bool,
) {
    PACK_BUFFERS.with(|cell| {
        let mut bufs = cell.borrow_mut();
        let (pa, pb) = &mut *bufs;
        let packed: &[f64] = match a_packed {
            Some(p) => p,
            None => {
                pa.resize(packed_lhs_len(m, k), 0.0);
                // SAFETY: the caller guarantees A's elements are valid.
                unsafe { pack_lhs(m, k, a, pa) };
                pa
            }
        };
        assert_eq!(packed.len(), packed_lhs_len(m, k), "packed operand size");
        // SAFETY: the caller's guarantees (AVX-512F, pointers).
        unsafe { avx512::gemm(m, k, cols, packed, b, b_stride, c, c_stride, pb, allow_direct) };
    });
}

/// Flush-to-zero and denormals-are-zero on this thread while the guard lives (x86-64 MXCSR
/// bits 15 and 6; elsewhere a no-op); the previous state comes back on drop.
///
/// Why: far-off Gaussian cell integrals are tiny and value fields are close to 0 on most of
/// the grid, so the contractions produce subnormal products, and on x86 every subnormal
/// operand or result costs a microcode assist. Measured on the quick intersection grid
/// (62 × 52 × 62 × 100, exact, std-dev): 7.9 s of value iteration without, 4.2 s with.
///
/// Soundness: the operands of a backup are probabilities and `W − w_outside`, which is ≥ 0
/// for a lower bound (`w_outside = 0`) and ≤ 0 for an upper bound (`w_outside = 1`). Flushing
/// rounds a magnitude below 2.2·10⁻³⁰⁸ toward 0, so a lower bound can only fall and an upper
/// bound only rise — the safe direction for both. The effect per element is below
/// k · 2.2·10⁻³⁰⁸, far under the ordinary rounding of the sums.
pub(crate) struct FlushSubnormals {
    #[cfg(target_arch = "x86_64")]
    old: u32,
    /// MXCSR is per thread: the guard must be dropped on the thread that made it.
    _not_send: std::marker::PhantomData<*const ()>,
}

impl FlushSubnormals {
    #[cfg(target_arch = "x86_64")]
    const BITS: u32 = 0x8040;

    /// Sets FTZ and DAZ on the current thread.
    #[allow(deprecated)] // `_mm_getcsr`/`_mm_setcsr`: only the subnormal bits change.
    pub(crate) fn new() -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            use std::arch::x86_64::{_mm_getcsr, _mm_setcsr};
            // SAFETY: SSE is part of x86-64; the guard changes only subnormal handling on this
            // thread (rounding mode and exception masks are kept) and restores it on drop.
            let old = unsafe { _mm_getcsr() };
            if old & Self::BITS != Self::BITS {
                unsafe { _mm_setcsr(old | Self::BITS) };
            }
            Self { old, _not_send: std::marker::PhantomData }
        }
        #[cfg(not(target_arch = "x86_64"))]
        Self { _not_send: std::marker::PhantomData }
    }
}

impl Drop for FlushSubnormals {
    #[allow(deprecated)]
    fn drop(&mut self) {
        #[cfg(target_arch = "x86_64")]
        if self.old & Self::BITS != Self::BITS {
            // SAFETY: restores the state read in `new`, on the same thread (the guard is not
            // `Send`).
            unsafe { std::arch::x86_64::_mm_setcsr(self.old) };
        }
    }
}

/// Rows of the register kernel's tiles.
const MR: usize = 8;

thread_local! {
    /// Per-thread packing buffers of [`gemm`] (left operand, right-hand panels), reused so
    /// that a call allocates nothing once warm.
    static PACK_BUFFERS: std::cell::RefCell<(Vec<f64>, Vec<f64>)> =
        const { std::cell::RefCell::new((Vec::new(), Vec::new())) };
}

/// Length of `A` (m × k) packed by [`pack_lhs`].
pub(crate) fn packed_lhs_len(m: usize, k: usize) -> usize {
    m.div_ceil(MR) * k * MR
}

/// Packs `A` into row panels of 8, step-major: `out[(t·k + p)·8 + r] = A[8t + r][p]`, zero
/// for rows past `m`.
///
/// # Safety
/// `a` must be valid for its elements `i < m`, `p < k`.
pub(crate) unsafe fn pack_lhs(m: usize, k: usize, a: Operand, out: &mut [f64]) {
    assert_eq!(out.len(), packed_lhs_len(m, k), "packed operand size");
    for t in 0..m.div_ceil(MR) {
        let dst = &mut out[t * k * MR..(t + 1) * k * MR];
        #[cfg(target_arch = "x86_64")]
        if m - t * MR >= MR && a.col_stride == 1 && avx512::available() {
            // SAFETY: AVX-512F detected; rows 8t..8t+8 < m, columns < k (the caller's
            // guarantee); dst is k × 8.
            unsafe { avx512::pack_panel(k, a.ptr.add(t * MR * a.row_stride), a.row_stride, dst) };
            continue;
        }
        if m - t * MR < MR {
            dst.fill(0.0);
        }
        for r in 0..MR.min(m - t * MR) {
            // SAFETY: row 8t + r < m, columns p < k (the caller's guarantee).
            let row = unsafe { a.ptr.add((t * MR + r) * a.row_stride) };
            for p in 0..k {
                dst[p * MR + r] = unsafe { *row.add(p * a.col_stride) };
            }
        }
    }
}

/// The portable route of [`gemm`] (faer, sequential).
///
/// # Safety
/// As [`gemm`].
pub(crate) unsafe fn gemm_faer(
    m: usize,
    k: usize,
    cols: usize,
    a: Operand,
    b: *const f64,
    b_stride: usize,
    c: *mut f64,
    c_stride: usize,
) {
    if m == 0 || cols == 0 {
        return;
    }
    // SAFETY: the caller guarantees validity of every element of A, B and C.
    let (am, bm, cm) = unsafe {
        (
            MatRef::from_raw_parts(a.ptr, m, k, a.row_stride as isize, a.col_stride as isize),
            MatRef::from_raw_parts(b, k, cols, b_stride as isize, 1),
            MatMut::from_raw_parts_mut(c, m, cols, c_stride as isize, 1),
        )
    };
    matmul(cm, Accum::Replace, am, bm, 1.0, faer::Par::Seq);
}

/// Whether the AVX-512 F, BW and VL routes may run (as `avx512::available`, with BW and VL
/// detected too).
#[cfg(target_arch = "x86_64")]
pub(crate) fn avx512bw_available() -> bool {
    static AVAILABLE: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *AVAILABLE.get_or_init(|| {
        avx512::available()
            && std::arch::is_x86_feature_detected!("avx512bw")
            && std::arch::is_x86_feature_detected!("avx512vl")
    })
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use std::arch::x86_64::*;
    use std::sync::OnceLock;

    /// Whether the AVX-512 kernel may run (detected once; `SURROGATE_NO_AVX512` set in the
    /// environment forces the portable route, for comparisons).
    pub(super) fn available() -> bool {
        static AVAILABLE: OnceLock<bool> = OnceLock::new();
        *AVAILABLE.get_or_init(|| {
            std::arch::is_x86_feature_detected!("avx512f")
                && std::env::var_os("SURROGATE_NO_AVX512").is_none()
        })
    }

    use super::MR;
    const NR: usize = 24;
    /// Column tiles packed at once.
    const TILES_PER_CHUNK: usize = 8;

    #[inline]
    fn mask(width: usize, from: usize) -> __mmask8 {
        let lanes = width.saturating_sub(from).min(8);
        ((1u16 << lanes) - 1) as __mmask8
    }

    /// See [`super::gemm`].
    ///
    /// # Safety
    /// AVX-512F must be available; pointers as [`super::gemm`].
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn gemm(
        m: usize,
        k: usize,
        cols: usize,
        packed_a: &[f64],
        b: *const f64,
        b_stride: usize,
        c: *mut f64,
        c_stride: usize,
        packed_b: &mut Vec<f64>,
        allow_direct: bool,
    ) {
        // B is packed per chunk of up to 8 column tiles into contiguous k × 24 panels
        // (copied row segment by row segment, which the prefetchers follow; B's rows may be
        // far apart and alias in the caches); every row tile then reuses a panel from L1/L2.
        let row_tiles = m.div_ceil(MR);
        let chunk = NR * TILES_PER_CHUNK;
        // 64-byte aligned panels: no vector load splits a cache line.
        packed_b.resize(k * chunk + 8, 0.0);
        let off = packed_b.as_ptr().align_offset(64).min(8);
        let packed_b = &mut packed_b[off..off + k * chunk];
        let mut c0 = 0;
        while c0 < cols {
            let cw = (cols - c0).min(chunk);
            let tiles = cw.div_ceil(NR);
            // B already in the panel layout (one full tile of 24 columns, rows 24 apart, on a
            // cache-line boundary, as the exact operator's column blocks are): used in place.
            let direct = allow_direct
                && tiles == 1
                && cw == NR
                && b_stride == NR
                && (b as usize).is_multiple_of(64);
            // SAFETY (all accesses): B's rows p < k and columns < cols, C's rows < m and
            // masked columns < cols; the packed panels have the sizes allocated here.
            // Per tile, the rows of B that hold a nonzero (a banded kernel's panels have
            // zero rows at both ends; the register kernel skips them).
            let mut b_lo = [if direct { 0 } else { k }; TILES_PER_CHUNK];
            let mut b_hi = [if direct { k } else { 0 }; TILES_PER_CHUNK];
            unsafe {
                let zero = _mm512_setzero_pd();
                for p in 0..if direct { 0 } else { k } {
                    let src = b.add(p * b_stride + c0);
                    for t in 0..tiles {
                        let w = (cw - t * NR).min(NR);
                        let dst = packed_b.as_mut_ptr().add((t * k + p) * NR);
                        let s = src.add(t * NR);
                        let v0 = _mm512_maskz_loadu_pd(mask(w, 0), s);
                        let v1 = _mm512_maskz_loadu_pd(mask(w, 8), s.add(8));
                        let v2 = _mm512_maskz_loadu_pd(mask(w, 16), s.add(16));
                        _mm512_storeu_pd(dst, v0);
                        _mm512_storeu_pd(dst.add(8), v1);
                        _mm512_storeu_pd(dst.add(16), v2);
                        let nz = _mm512_cmp_pd_mask::<_CMP_NEQ_UQ>(v0, zero)
                            | _mm512_cmp_pd_mask::<_CMP_NEQ_UQ>(v1, zero)
                            | _mm512_cmp_pd_mask::<_CMP_NEQ_UQ>(v2, zero);
                        if nz != 0 {
                            b_lo[t] = b_lo[t].min(p);
                            b_hi[t] = p + 1;
                        }
                    }
                }
                for t in 0..tiles {
                    let w = (cw - t * NR).min(NR);
                    let masks = [mask(w, 0), mask(w, 8), mask(w, 16)];
                    let bt = if direct { b.add(c0) } else { packed_b.as_ptr().add(t * k * NR) };
                    let span = (b_lo[t], b_hi[t].max(b_lo[t]));
                    for rt in 0..row_tiles {
                        let at = packed_a.as_ptr().add(rt * k * MR);
                        let ct = c.add(rt * MR * c_stride + c0 + t * NR);
                        match (m - rt * MR).min(MR) {
                            8 => tile::<8>(span, at, bt, ct, c_stride, masks),
                            1 => tile::<1>(span, at, bt, ct, c_stride, masks),
                            2 => tile::<2>(span, at, bt, ct, c_stride, masks),
                            3 => tile::<3>(span, at, bt, ct, c_stride, masks),
                            4 => tile::<4>(span, at, bt, ct, c_stride, masks),
                            5 => tile::<5>(span, at, bt, ct, c_stride, masks),
                            6 => tile::<6>(span, at, bt, ct, c_stride, masks),
                            _ => tile::<7>(span, at, bt, ct, c_stride, masks),
                        }
                    }
                }
            }
            c0 += cw;
        }
    }

    /// One full panel of [`super::pack_lhs`]: `dst[p·8 + r] = a[r·row_stride + p]` for
    /// `r < 8`, `p < k`, eight columns at a time through an 8 × 8 register transpose (the
    /// same values as the scalar loop: only moves).
    ///
    /// # Safety
    /// AVX-512F must be available; `a` valid for rows `r < 8` and columns `p < k`.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn pack_panel(k: usize, a: *const f64, row_stride: usize, dst: &mut [f64]) {
        assert_eq!(dst.len(), k * MR, "panel size");
        let mut p0 = 0;
        // SAFETY (loop): loads of rows r < 8, columns p0..p0+8 ≤ k; stores inside dst.
        unsafe {
            let lo2 = _mm512_set_epi64(13, 12, 5, 4, 9, 8, 1, 0);
            let hi2 = _mm512_set_epi64(15, 14, 7, 6, 11, 10, 3, 2);
            let lo4 = _mm512_set_epi64(11, 10, 9, 8, 3, 2, 1, 0);
            let hi4 = _mm512_set_epi64(15, 14, 13, 12, 7, 6, 5, 4);
            while p0 + 8 <= k {
                let r: [__m512d; 8] =
                    std::array::from_fn(|i| _mm512_loadu_pd(a.add(i * row_stride + p0)));
                // Pairs of rows, element pairs: t[2j] = (r_2j[0], r_2j+1[0], r_2j[2], …).
                let t0 = _mm512_unpacklo_pd(r[0], r[1]);
                let t1 = _mm512_unpackhi_pd(r[0], r[1]);
                let t2 = _mm512_unpacklo_pd(r[2], r[3]);
                let t3 = _mm512_unpackhi_pd(r[2], r[3]);
                let t4 = _mm512_unpacklo_pd(r[4], r[5]);
                let t5 = _mm512_unpackhi_pd(r[4], r[5]);
                let t6 = _mm512_unpacklo_pd(r[6], r[7]);
                let t7 = _mm512_unpackhi_pd(r[6], r[7]);
                // Four rows: u0 = (r0..r3 at column 0 | at column 4), u1 columns 2 | 6, u2
                // columns 1 | 5, u3 columns 3 | 7; u4..u7 the same for rows 4..7.
                let u0 = _mm512_permutex2var_pd(t0, lo2, t2);
                let u1 = _mm512_permutex2var_pd(t0, hi2, t2);
                let u2 = _mm512_permutex2var_pd(t1, lo2, t3);
                let u3 = _mm512_permutex2var_pd(t1, hi2, t3);
                let u4 = _mm512_permutex2var_pd(t4, lo2, t6);
                let u5 = _mm512_permutex2var_pd(t4, hi2, t6);
                let u6 = _mm512_permutex2var_pd(t5, lo2, t7);
                let u7 = _mm512_permutex2var_pd(t5, hi2, t7);
                let d = dst.as_mut_ptr().add(p0 * MR);
                _mm512_storeu_pd(d, _mm512_permutex2var_pd(u0, lo4, u4));
                _mm512_storeu_pd(d.add(8), _mm512_permutex2var_pd(u2, lo4, u6));
                _mm512_storeu_pd(d.add(16), _mm512_permutex2var_pd(u1, lo4, u5));
                _mm512_storeu_pd(d.add(24), _mm512_permutex2var_pd(u3, lo4, u7));
                _mm512_storeu_pd(d.add(32), _mm512_permutex2var_pd(u0, hi4, u4));
                _mm512_storeu_pd(d.add(40), _mm512_permutex2var_pd(u2, hi4, u6));
                _mm512_storeu_pd(d.add(48), _mm512_permutex2var_pd(u1, hi4, u5));
                _mm512_storeu_pd(d.add(56), _mm512_permutex2var_pd(u3, hi4, u7));
                p0 += 8;
            }
            for p in p0..k {
                for r in 0..MR {
                    dst[p * MR + r] = *a.add(r * row_stride + p);
                }
            }
        }
    }

    /// One `R × 24` tile of C from a packed B panel (stores masked by `masks`), accumulated
    /// in registers over the steps `p` of `span` (B's panel is zero outside it), shrunk
    /// further to the steps where A's panel holds a nonzero. A skipped step adds `0 · b` or
    /// `a · 0`, which leaves a finite sum's bits unchanged (a sum that starts at +0 stays +0
    /// under `+0 + ±0`), so the result is that of the full loop; a dense panel costs two
    /// vector comparisons.
    #[target_feature(enable = "avx512f")]
    #[inline]
    unsafe fn tile<const R: usize>(
        span: (usize, usize),
        a: *const f64,
        b: *const f64,
        c: *mut f64,
        c_stride: usize,
        masks: [__mmask8; 3],
    ) {
        let mut acc = [[_mm512_setzero_pd(); 3]; R];
        let (mut lo, mut hi) = span;
        // SAFETY: every address is inside the packed panels (steps < k of 8 and 24, as
        // `span` ⊆ 0..k) and the masked columns of C's rows < R.
        unsafe {
            let zero = _mm512_setzero_pd();
            let nonzero = |p: usize| {
                _mm512_cmp_pd_mask::<_CMP_NEQ_UQ>(_mm512_loadu_pd(a.add(p * MR)), zero) != 0
            };
            while lo < hi && !nonzero(lo) {
                lo += 1;
            }
            while hi > lo && !nonzero(hi - 1) {
                hi -= 1;
            }
            for p in lo..hi {
                let bp = b.add(p * NR);
                let b0 = _mm512_loadu_pd(bp);
                let b1 = _mm512_loadu_pd(bp.add(8));
                let b2 = _mm512_loadu_pd(bp.add(16));
                let ap = a.add(p * MR);
                for r in 0..R {
                    let av = _mm512_set1_pd(*ap.add(r));
                    acc[r][0] = _mm512_fmadd_pd(av, b0, acc[r][0]);
                    acc[r][1] = _mm512_fmadd_pd(av, b1, acc[r][1]);
                    acc[r][2] = _mm512_fmadd_pd(av, b2, acc[r][2]);
                }
            }
            for r in 0..R {
                let cr = c.add(r * c_stride);
                _mm512_mask_storeu_pd(cr, masks[0], acc[r][0]);
                _mm512_mask_storeu_pd(cr.add(8), masks[1], acc[r][1]);
                _mm512_mask_storeu_pd(cr.add(16), masks[2], acc[r][2]);
            }
        }
    }
}

fn run_tasks(n_tasks: usize, par: Par, task: impl Fn(&mut Vec<f64>, usize) + Sync + Send) {
    match par {
        Par::Seq => {
            let mut scratch = Vec::new();
            for t in 0..n_tasks {
                task(&mut scratch, t);
            }
        }
        Par::Rayon => {
            (0..n_tasks).into_par_iter().for_each_init(Vec::new, |s, t| task(s, t));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Subnormal products flush toward 0 (a non-negative sum can only fall, and by less than
    /// k · 2.2·10⁻³⁰⁸), normal ones are untouched, and the thread's MXCSR is restored.
    #[test]
    fn gemm_flushes_subnormals_toward_zero_and_restores_the_thread_state() {
        #[cfg(target_arch = "x86_64")]
        #[allow(deprecated)]
        // SAFETY: reading MXCSR has no side effect.
        let before = unsafe { std::arch::x86_64::_mm_getcsr() };
        let (m, k, cols) = (9, 7, 30);
        // Products of 1e-160 and 1e-160 are 1e-320, subnormal; the last column is normal.
        let a: Vec<f64> = (0..m * k).map(|i| 1e-160 * (1.0 + (i % 5) as f64)).collect();
        let mut b: Vec<f64> = (0..k * cols).map(|i| 1e-160 * (1.0 + (i % 3) as f64)).collect();
        for p in 0..k {
            b[p * cols + cols - 1] = 0.5;
        }
        let mut c = vec![f64::NAN; m * cols];
        // SAFETY: A is m × k row-major, B k × cols, C m × cols, all distinct.
        unsafe {
            gemm(
                m,
                k,
                cols,
                Operand { ptr: a.as_ptr(), row_stride: k, col_stride: 1 },
                None,
                b.as_ptr(),
                cols,
                c.as_mut_ptr(),
                cols,
            )
        };
        for i in 0..m {
            for j in 0..cols {
                let exact: f64 = (0..k).map(|p| a[i * k + p] * b[p * cols + j]).sum();
                let got = c[i * cols + j];
                assert!(got >= 0.0 && got <= exact, "({i}, {j}): {got} vs {exact}");
                assert!(exact - got <= k as f64 * f64::MIN_POSITIVE, "({i}, {j})");
                if j == cols - 1 {
                    assert!((got - exact).abs() <= 1e-12 * exact, "normal column changed");
                } else {
                    #[cfg(target_arch = "x86_64")]
                    assert_eq!(got, 0.0, "({i}, {j}): subnormal sum {exact} not flushed");
                }
            }
        }
        #[cfg(target_arch = "x86_64")]
        #[allow(deprecated)]
        // SAFETY: as above.
        let after = unsafe { std::arch::x86_64::_mm_getcsr() };
        #[cfg(target_arch = "x86_64")]
        // Control bits (rounding, masks, FTZ, DAZ); the low six are sticky exception flags.
        assert_eq!(before & !0x3f, after & !0x3f, "MXCSR restored");
    }

    /// Reference: the definition, one line at a time.
    fn naive(
        data: &[f64],
        shape: &[usize],
        axis: usize,
        k: &AxisKernel,
        parent: Option<usize>,
    ) -> Vec<f64> {
        let total: usize = shape.iter().product();
        let mut strides = vec![1; shape.len()];
        for a in (0..shape.len() - 1).rev() {
            strides[a] = strides[a + 1] * shape[a + 1];
        }
        let mut out = vec![0.0; total];
        for idx in 0..total {
            let i = (idx / strides[axis]) % shape[axis];
            let sel = parent.map_or(0, |p| (idx / strides[p]) % shape[p]);
            let m = k.matrix(sel);
            let base = idx - i * strides[axis];
            let mut s = 0.0;
            for j in 0..shape[axis] {
                s += m[i * shape[axis] + j] * data[base + j * strides[axis]];
            }
            out[idx] = s;
        }
        out
    }

    fn kernel(n: usize, n_sel: usize, seed: u64) -> AxisKernel {
        let mut k = AxisKernel::zeros(n, n_sel);
        let mut x = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        for v in k.data.iter_mut() {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            *v = (x % 1000) as f64 / 1000.0;
        }
        k.finish()
    }

    /// The register-blocked kernel equals the definition (and faer) on every remainder of the
    /// 8 × 24 tiling, for strided left-hand sides in both orientations.
    #[test]
    fn gemm_matches_definition_on_all_remainders() {
        let mut x = 0x2545_F491_4F6C_DD1Du64;
        let mut next = move || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x % 2001) as f64 / 1000.0 - 1.0
        };
        for (m, k, cols) in [
            (1, 1, 1),
            (7, 5, 23),
            (8, 3, 24),
            (9, 17, 25),
            (17, 33, 49),
            (30, 2, 71),
            (13, 9, 200),
            (3, 4, 193),
        ] {
            for transposed in [false, true] {
                let a: Vec<f64> = (0..m * k).map(|_| next()).collect();
                let b_stride = cols + 3;
                let b: Vec<f64> = (0..k * b_stride).map(|_| next()).collect();
                let op = if transposed {
                    Operand { ptr: a.as_ptr(), row_stride: 1, col_stride: m }
                } else {
                    Operand { ptr: a.as_ptr(), row_stride: k, col_stride: 1 }
                };
                let at = |i: usize, p: usize| if transposed { a[p * m + i] } else { a[i * k + p] };
                let c_stride = cols + 1;
                let mut got = vec![f64::NAN; m * c_stride];
                let mut faer_c = vec![f64::NAN; m * c_stride];
                // SAFETY: the buffers hold every element the shapes name.
                unsafe {
                    gemm(m, k, cols, op, None, b.as_ptr(), b_stride, got.as_mut_ptr(), c_stride);
                    let mut packed = vec![0.0; packed_lhs_len(m, k)];
                    pack_lhs(m, k, op, &mut packed);
                    let mut again = vec![f64::NAN; m * c_stride];
                    gemm(
                        m,
                        k,
                        cols,
                        op,
                        Some(&packed),
                        b.as_ptr(),
                        b_stride,
                        again.as_mut_ptr(),
                        c_stride,
                    );
                    assert_eq!(
                        got.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
                        again.iter().map(|x| x.to_bits()).collect::<Vec<_>>()
                    );
                    gemm_faer(m, k, cols, op, b.as_ptr(), b_stride, faer_c.as_mut_ptr(), c_stride);
                }
                for i in 0..m {
                    for c in 0..cols {
                        let want: f64 = (0..k).map(|p| at(i, p) * b[p * b_stride + c]).sum();
                        let g = got[i * c_stride + c];
                        assert!(
                            (g - want).abs() <= 1e-12,
                            "{m}x{k}x{cols} ({i},{c}): {g} vs {want}"
                        );
                        assert!((faer_c[i * c_stride + c] - want).abs() <= 1e-12);
                    }
                    // Columns past `cols` are never written.
                    assert!(got[i * c_stride + cols].is_nan());
                }
            }
        }
    }

    /// Banded operands (zero steps at both ends of A's row panels and of B's column tiles,
    /// which the register kernel skips) give exactly the sequential fused multiply-add chain
    /// over every step, bit for bit, as dense ones do.
    #[test]
    fn banded_operands_give_the_full_fma_chain_bitwise() {
        #[cfg(target_arch = "x86_64")]
        if !avx512::available() {
            return;
        }
        #[cfg(not(target_arch = "x86_64"))]
        return;
        let cases: [(usize, usize, usize, usize); 4] =
            [(20, 20, 20, 2), (33, 41, 50, 5), (9, 60, 24, 0), (100, 100, 100, 24)];
        for (m, k, cols, band) in cases {
            let a: Vec<f64> = (0..m * k)
                .map(|x| {
                    let (i, p) = (x / k, x % k);
                    if i.abs_diff(p) <= band { 0.5 + ((x * 7) % 13) as f64 / 13.0 } else { 0.0 }
                })
                .collect();
            // B: zero rows before 3 and from k − 4 on, and a band for the columns.
            let b: Vec<f64> = (0..k * cols)
                .map(|x| {
                    let (p, c) = (x / cols, x % cols);
                    if p < 3 || p + 4 >= k || p.abs_diff(c) > band + 9 {
                        0.0
                    } else {
                        ((x * 11) % 17) as f64 / 17.0 - 0.25
                    }
                })
                .collect();
            let mut got = vec![f64::NAN; m * cols];
            let op = Operand { ptr: a.as_ptr(), row_stride: k, col_stride: 1 };
            // SAFETY: A is m × k, B k × cols, C m × cols, all distinct.
            unsafe { gemm(m, k, cols, op, None, b.as_ptr(), cols, got.as_mut_ptr(), cols) };
            for i in 0..m {
                for c in 0..cols {
                    let mut acc = 0.0f64;
                    for p in 0..k {
                        acc = a[i * k + p].mul_add(b[p * cols + c], acc);
                    }
                    assert_eq!(
                        got[i * cols + c].to_bits(),
                        acc.to_bits(),
                        "{m}x{k}x{cols} ({i},{c})"
                    );
                }
            }
        }
    }

    #[test]
    fn matches_naive_on_every_layout() {
        // [37, 41] and [5, 24, 24] reach the in-place routes with full 8-row panels (the
        // vector pack and its tails) and a B of exactly one 24-column tile (where the
        // direct-panel shortcut must stay off, since C overwrites B).
        let shapes: [&[usize]; 6] =
            [&[3, 5, 20], &[4, 3, 2, 7], &[2, 600], &[700, 3], &[37, 41], &[5, 24, 24]];
        for (si, shape) in shapes.iter().enumerate() {
            let total: usize = shape.iter().product();
            let data: Vec<f64> = (0..total).map(|i| ((i * 37) % 101) as f64 / 101.0).collect();
            for axis in 0..shape.len() {
                let mut parents = vec![None];
                parents.extend((0..axis).map(Some));
                for parent in parents {
                    let n_sel = parent.map_or(1, |p| shape[p]);
                    let k = kernel(shape[axis], n_sel, (si * 10 + axis) as u64);
                    let want = naive(&data, shape, axis, &k, parent);
                    for par in [Par::Seq, Par::Rayon] {
                        let mut got = data.clone();
                        contract_axis(&mut got, shape, axis, &k, parent, par);
                        for (g, w) in got.iter().zip(&want) {
                            assert!(
                                (g - w).abs() <= 1e-12 * (1.0 + w.abs()),
                                "{shape:?} axis {axis} parent {parent:?}"
                            );
                        }
                    }
                    let mut a = data.clone();
                    let mut b = data.clone();
                    contract_axis(&mut a, shape, axis, &k, parent, Par::Seq);
                    contract_axis(&mut b, shape, axis, &k, parent, Par::Rayon);
                    assert_eq!(a, b, "sequential equals parallel bitwise");
                }
            }
        }
    }
}
