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
//! The element type is f64 or f32 ([`Elem`]). [`gemm`] is a register-blocked kernel (8 × 24
//! tiles, both operands packed, the kernels pre-packed when they are built): AVX-512 for f64
//! when the CPU has it, AVX2+FMA otherwise (f64, and f32 on every AVX2 CPU), faer without
//! either. Every output
//! element is one sequential sum over the contracted index on every route.
//!
//! Tasks have fixed shapes that do not depend on the thread count, and every output element
//! is produced by exactly one task, so results are bitwise identical for any number of
//! threads. Memory: one scratch buffer of at most `max(n · COL_CHUNK, ROW_CHUNK · n)` f64 per
//! worker plus the packing buffers of [`gemm`]; the tensor is updated in place.

#[cfg(target_arch = "x86_64")]
mod avx2;
#[cfg(target_arch = "x86_64")]
mod avx512;
#[cfg(test)]
mod tests;

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef};

use gmdp_core::simd::{self, SimdLevel};
use gmdp_core::{Par, Real};
use rayon::prelude::*;

use crate::shared::SharedPtr;

/// Column chunk of the long-inner case.
pub(crate) const COL_CHUNK: usize = 512;
/// Row chunk of the short-inner case.
pub(crate) const ROW_CHUNK: usize = 256;
/// Inner block length from which the column form is used.
pub(crate) const MIN_INNER: usize = 16;

/// Rows of the register kernels' tiles (and of the packed left-hand panels).
const MR: usize = 8;
/// Columns of the register kernels' tiles (and of the packed right-hand panels).
const NR: usize = 24;

/// An element type of the contractions, f64 or f32, with its routes of [`gemm`] and
/// [`pack_lhs`]; implemented for f64 and f32 alone (crate-private, so the public operators'
/// precision parameter is sealed).
pub(crate) trait Elem: Real {
    /// Bytes of one element.
    const BYTES: u128;

    /// Runs `f` on this thread's packing buffers (left operand, right-hand panels), reused
    /// so that a call allocates nothing once warm.
    fn with_pack_buffers<R>(f: impl FnOnce(&mut Vec<Self>, &mut Vec<Self>) -> R) -> R;

    /// Whether `level` has a register kernel for this type and the CPU can run it.
    fn has_register_kernel(level: SimdLevel) -> bool;

    /// The register kernel in use for this type on this CPU (with the switches of
    /// [`gmdp_core::simd`]), `None` when [`gemm`] takes faer.
    fn register_kernel() -> Option<SimdLevel> {
        let level = simd::level();
        // AVX-512 CPUs have AVX2 and FMA: a type without an AVX-512 kernel takes AVX2's.
        [level, SimdLevel::Avx2Fma]
            .into_iter()
            .find(|&l| l <= level && Self::has_register_kernel(l))
    }

    /// One full panel of [`pack_lhs`] (8 rows, unit column stride) on a vector route;
    /// `false`, writing nothing, when there is none.
    ///
    /// # Safety
    /// `a` valid for rows `r < 8` (`row_stride` apart) and columns `p < k`; `dst` is `k · 8`.
    unsafe fn pack_panel(k: usize, a: *const Self, row_stride: usize, dst: &mut [Self]) -> bool;

    /// The register kernel of `level`: `C = A · B` with `A` packed by [`pack_lhs`];
    /// `allow_direct` lets it read an aligned one-tile `B` in place. Only when
    /// [`Elem::has_register_kernel`]`(level)`.
    ///
    /// # Safety
    /// As [`gemm`] (with the overlaps of [`gemm_overwriting`] when `allow_direct` is false).
    unsafe fn gemm_registers(
        level: SimdLevel,
        m: usize,
        k: usize,
        cols: usize,
        packed_a: &[Self],
        b: *const Self,
        b_stride: usize,
        c: *mut Self,
        c_stride: usize,
        packed_b: &mut Vec<Self>,
        allow_direct: bool,
    );

    /// A kernel of f64 entries (already rounded down for f64, [`crate::kernel`]) in this
    /// precision: itself for f64; for f32 every entry times
    /// [`crate::kernel::f32_round_down_factor`]`(n)`, rounded down.
    fn from_f64_kernel(k: AxisKernel<f64>) -> AxisKernel<Self>;

    /// The portable route (faer, sequential).
    ///
    /// # Safety
    /// As [`gemm`].
    unsafe fn gemm_faer(
        m: usize,
        k: usize,
        cols: usize,
        a: Operand<Self>,
        b: *const Self,
        b_stride: usize,
        c: *mut Self,
        c_stride: usize,
    );
}

thread_local! {
    static PACK_BUFFERS_F64: std::cell::RefCell<(Vec<f64>, Vec<f64>)> =
        const { std::cell::RefCell::new((Vec::new(), Vec::new())) };
    static PACK_BUFFERS_F32: std::cell::RefCell<(Vec<f32>, Vec<f32>)> =
        const { std::cell::RefCell::new((Vec::new(), Vec::new())) };
}

impl Elem for f64 {
    const BYTES: u128 = 8;

    fn with_pack_buffers<R>(f: impl FnOnce(&mut Vec<f64>, &mut Vec<f64>) -> R) -> R {
        PACK_BUFFERS_F64.with(|cell| {
            let mut bufs = cell.borrow_mut();
            let (pa, pb) = &mut *bufs;
            f(pa, pb)
        })
    }

    fn has_register_kernel(level: SimdLevel) -> bool {
        cfg!(target_arch = "x86_64") && level != SimdLevel::Portable && simd::cpu_supports(level)
    }

    fn from_f64_kernel(k: AxisKernel<f64>) -> AxisKernel<f64> {
        k
    }

    unsafe fn pack_panel(k: usize, a: *const f64, row_stride: usize, dst: &mut [f64]) -> bool {
        #[cfg(target_arch = "x86_64")]
        if simd::avx512() {
            // SAFETY: AVX-512 detected; the rest is the caller's.
            unsafe { avx512::pack_panel(k, a, row_stride, dst) };
            return true;
        }
        let _ = (k, a, row_stride, dst);
        false
    }

    unsafe fn gemm_registers(
        level: SimdLevel,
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
        assert!(Self::has_register_kernel(level), "gemm_registers without a register kernel");
        match level {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: AVX-512 detected (asserted above); the rest is the caller's.
            SimdLevel::Avx512 => unsafe {
                avx512::gemm(m, k, cols, packed_a, b, b_stride, c, c_stride, packed_b, allow_direct)
            },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: AVX2 and FMA detected (asserted above); the rest is the caller's.
            SimdLevel::Avx2Fma => unsafe {
                avx2::gemm(m, k, cols, packed_a, b, b_stride, c, c_stride, packed_b, allow_direct)
            },
            _ => {
                let _ = (m, k, cols, packed_a, b, b_stride, c, c_stride, packed_b, allow_direct);
                unreachable!("no register kernel for {level:?}")
            }
        }
    }

    unsafe fn gemm_faer(
        m: usize,
        k: usize,
        cols: usize,
        a: Operand<f64>,
        b: *const f64,
        b_stride: usize,
        c: *mut f64,
        c_stride: usize,
    ) {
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
}

impl Elem for f32 {
    const BYTES: u128 = 4;

    fn with_pack_buffers<R>(f: impl FnOnce(&mut Vec<f32>, &mut Vec<f32>) -> R) -> R {
        PACK_BUFFERS_F32.with(|cell| {
            let mut bufs = cell.borrow_mut();
            let (pa, pb) = &mut *bufs;
            f(pa, pb)
        })
    }

    fn has_register_kernel(level: SimdLevel) -> bool {
        // The AVX2+FMA kernel (also on AVX-512 CPUs: there is no AVX-512 f32 kernel).
        cfg!(target_arch = "x86_64") && level == SimdLevel::Avx2Fma && simd::cpu_supports(level)
    }

    fn from_f64_kernel(k: AxisKernel<f64>) -> AxisKernel<f32> {
        let factor = crate::kernel::f32_round_down_factor(k.n);
        k.to_precision(factor)
    }

    unsafe fn pack_panel(k: usize, a: *const f32, row_stride: usize, dst: &mut [f32]) -> bool {
        let _ = (k, a, row_stride, dst);
        false
    }

    unsafe fn gemm_registers(
        level: SimdLevel,
        m: usize,
        k: usize,
        cols: usize,
        packed_a: &[f32],
        b: *const f32,
        b_stride: usize,
        c: *mut f32,
        c_stride: usize,
        packed_b: &mut Vec<f32>,
        allow_direct: bool,
    ) {
        assert!(Self::has_register_kernel(level), "gemm_registers without a register kernel");
        match level {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: AVX2 and FMA detected (asserted above); the rest is the caller's.
            SimdLevel::Avx2Fma => unsafe {
                avx2::gemm_f32(
                    m,
                    k,
                    cols,
                    packed_a,
                    b,
                    b_stride,
                    c,
                    c_stride,
                    packed_b,
                    allow_direct,
                )
            },
            _ => {
                let _ = (m, k, cols, packed_a, b, b_stride, c, c_stride, packed_b, allow_direct);
                unreachable!("no f32 register kernel for {level:?}")
            }
        }
    }

    unsafe fn gemm_faer(
        m: usize,
        k: usize,
        cols: usize,
        a: Operand<f32>,
        b: *const f32,
        b_stride: usize,
        c: *mut f32,
        c_stride: usize,
    ) {
        // SAFETY: the caller guarantees validity of every element of A, B and C.
        let (am, bm, cm) = unsafe {
            (
                MatRef::from_raw_parts(a.ptr, m, k, a.row_stride as isize, a.col_stride as isize),
                MatRef::from_raw_parts(b, k, cols, b_stride as isize, 1),
                MatMut::from_raw_parts_mut(c, m, cols, c_stride as isize, 1),
            )
        };
        matmul(cm, Accum::Replace, am, bm, 1.0f32, faer::Par::Seq);
    }
}

/// Square kernel matrices of one axis, `K[sel][i][j]` row-major (i = source, j = target).
///
/// After [`AxisKernel::finish`] it also holds the transposes `Kᵀ[sel]` (row-major), which the
/// short-inner (row) form of the contraction streams as its right-hand side.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct AxisKernel<T = f64> {
    pub(crate) n: usize,
    pub(crate) n_sel: usize,
    pub(crate) data: Vec<T>,
    /// `Kᵀ[sel]` row-major (empty until [`AxisKernel::finish`]).
    pub(crate) data_t: Vec<T>,
    /// `K[sel]` packed into the row panels of [`gemm`]'s register kernel (see [`pack_lhs`]).
    pub(crate) packed: Vec<T>,
}

impl<T: Elem> AxisKernel<T> {
    pub(crate) fn zeros(n: usize, n_sel: usize) -> Self {
        Self {
            n,
            n_sel,
            data: vec![T::ZERO; n * n * n_sel],
            data_t: Vec::new(),
            packed: Vec::new(),
        }
    }

    /// Stores the transposes (call once all rows are written; the contraction needs them).
    pub(crate) fn finish(mut self) -> Self {
        let n = self.n;
        let mut t = vec![T::ZERO; self.data.len()];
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
        let mut packed = vec![T::ZERO; per * self.n_sel];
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
    pub(crate) fn packed(&self, sel: usize) -> &[T] {
        let per = packed_lhs_len(self.n, self.n);
        &self.packed[sel * per..(sel + 1) * per]
    }

    #[inline]
    pub(crate) fn matrix(&self, sel: usize) -> &[T] {
        &self.data[sel * self.n * self.n..(sel + 1) * self.n * self.n]
    }

    #[inline]
    pub(crate) fn matrix_t(&self, sel: usize) -> &[T] {
        assert!(!self.data_t.is_empty(), "AxisKernel::finish was not called");
        &self.data_t[sel * self.n * self.n..(sel + 1) * self.n * self.n]
    }

    /// `dst = K[sel] · src` for row-major `n × cols` matrices `src` and `dst` (rows `cols`
    /// apart), through [`gemm`] with the packed kernel.
    ///
    /// # Panics
    /// If `src` or `dst` is shorter than `n · cols`.
    pub(crate) fn apply(&self, sel: usize, src: &[T], dst: &mut [T], cols: usize) {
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
    pub(crate) fn row_mut(&mut self, sel: usize, i: usize) -> &mut [T] {
        let n = self.n;
        &mut self.data[(sel * n + i) * n..(sel * n + i + 1) * n]
    }
}

impl AxisKernel<f64> {
    /// The kernel in precision `T`: every entry times `factor`, rounded down (for f64 with
    /// `factor = 1`, the kernel itself).
    pub(crate) fn to_precision<T: Elem>(&self, factor: f64) -> AxisKernel<T> {
        let mut k = AxisKernel::<T>::zeros(self.n, self.n_sel);
        for (o, &x) in k.data.iter_mut().zip(&self.data) {
            *o = T::from_f64_down(if factor == 1.0 { x } else { x * factor });
        }
        k.finish()
    }
}

/// Contracts `data` (shape `shape`, row-major) along `axis` with `kernel`, in place.
///
/// # Panics
/// On inconsistent sizes or a parent that is not a lower axis (caller bugs).
pub(crate) fn contract_axis<T: Elem>(
    data: &mut [T],
    shape: &[usize],
    axis: usize,
    kernel: &AxisKernel<T>,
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
        let task = move |scratch: &mut Vec<T>, t: usize| {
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
            scratch.resize(n * w, T::ZERO);
            // SAFETY: as above.
            unsafe {
                gemm(
                    n,
                    n,
                    w,
                    Operand { ptr: kernel.matrix(sel).as_ptr(), row_stride: n, col_stride: 1 },
                    Some(kernel.packed(sel)),
                    ptr.get().add(base) as *const T,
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
        let task = move |scratch: &mut Vec<T>, t: usize| {
            let g = t / per_group;
            let rest = t % per_group;
            let c = rest / n_row_chunks;
            let r0 = (rest % n_row_chunks) * ROW_CHUNK;
            let q = ROW_CHUNK.min(rows - r0);
            // Group g = sel · between + t_between.
            let sel = if parent.is_some() { g / between } else { 0 };
            let base = g * n * inner + c + r0 * row_stride;
            let a_op = Operand {
                ptr: ptr.get().wrapping_add(base) as *const T,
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
            scratch.resize(q * n, T::ZERO);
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
pub(crate) struct Operand<T = f64> {
    pub(crate) ptr: *const T,
    pub(crate) row_stride: usize,
    pub(crate) col_stride: usize,
}

/// `C[i][c] = Σ_{p < k} A[i][p] · B[p][c]` for `i < m`, `c < cols`, with `B` and `C` row-major
/// with unit column stride (`B[p][c] = b[p·b_stride + c]`, `C[i][c] = c[i·c_stride + c]`).
///
/// Every element is one sequential sum over `p = 0, 1, …, k−1` (fused multiply-adds on the
/// register kernels), so the result does not depend on how callers tile or parallelise.
/// Uses the register kernel of [`Elem::gemm_registers`] when the CPU has one, faer otherwise.
///
/// `a_packed`, when given, is `A` already packed by [`pack_lhs`] (the kernels are packed
/// once when they are built).
///
/// # Safety
/// The pointers must be valid for every element named above, and `C` must not overlap `A`
/// or `B`.
#[inline]
pub(crate) unsafe fn gemm<T: Elem>(
    m: usize,
    k: usize,
    cols: usize,
    a: Operand<T>,
    a_packed: Option<&[T]>,
    b: *const T,
    b_stride: usize,
    c: *mut T,
    c_stride: usize,
) {
    if m == 0 || cols == 0 {
        return;
    }
    let _flush = FlushSubnormals::new();
    if let Some(level) = T::register_kernel() {
        // SAFETY: a register kernel runs on this CPU; pointer validity is the caller's.
        unsafe { gemm_packed(level, m, k, cols, a, a_packed, b, b_stride, c, c_stride, true) };
        return;
    }
    // SAFETY: as documented for the caller.
    unsafe { T::gemm_faer(m, k, cols, a, b, b_stride, c, c_stride) }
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
pub(crate) unsafe fn gemm_overwriting<T: Elem>(
    m: usize,
    k: usize,
    cols: usize,
    a: Operand<T>,
    a_packed: Option<&[T]>,
    b: *const T,
    b_stride: usize,
    c: *mut T,
    c_stride: usize,
) -> bool {
    let Some(level) = T::register_kernel() else { return false };
    if m == 0 || cols == 0 {
        return true;
    }
    let _flush = FlushSubnormals::new();
    // SAFETY: a register kernel runs; B is read through its packed chunks only (the
    // direct-panel shortcut is off), so the overlaps documented above are safe.
    unsafe { gemm_packed(level, m, k, cols, a, a_packed, b, b_stride, c, c_stride, false) };
    true
}

/// The portable twin of the register kernels: every element the sequential fused
/// multiply-add chain `acc ← A[i][p] · B[p][c] + acc` over `p = 0, 1, …, k−1` from `+0`,
/// the chain every register kernel computes (skipping a step whose product is an exact zero
/// of a finite sum leaves its bits alone). Not a production route: without FMA hardware
/// `mul_add` is a library call, and [`gemm`] takes faer (a different summation order)
/// instead (so it is compiled for the tests alone, which compare every register kernel the
/// CPU runs with it, bit for bit).
///
/// # Safety
/// As [`gemm`].
#[cfg(test)]
#[allow(clippy::too_many_arguments)]
pub(crate) unsafe fn gemm_reference<T: Elem>(
    m: usize,
    k: usize,
    cols: usize,
    a: Operand<T>,
    b: *const T,
    b_stride: usize,
    c: *mut T,
    c_stride: usize,
) {
    let _flush = FlushSubnormals::new();
    for i in 0..m {
        for col in 0..cols {
            let mut acc = T::ZERO;
            for p in 0..k {
                // SAFETY: the elements named by [`gemm`]'s contract.
                unsafe {
                    let av = *a.ptr.add(i * a.row_stride + p * a.col_stride);
                    acc = av.mul_add(*b.add(p * b_stride + col), acc);
                }
            }
            // SAFETY: as above.
            unsafe { *c.add(i * c_stride + col) = acc };
        }
    }
}

/// [`gemm`] on the route of `level` (`Portable`: [`gemm_reference`]), for the tests that
/// compare the routes; `allow_direct = false` is the [`gemm_overwriting`] form. Returns
/// `false`, touching nothing, when the CPU cannot run `level` or `T` has no kernel there.
///
/// # Safety
/// As [`gemm`].
#[cfg(test)]
#[allow(clippy::too_many_arguments)]
pub(crate) unsafe fn gemm_on<T: Elem>(
    level: SimdLevel,
    allow_direct: bool,
    m: usize,
    k: usize,
    cols: usize,
    a: Operand<T>,
    a_packed: Option<&[T]>,
    b: *const T,
    b_stride: usize,
    c: *mut T,
    c_stride: usize,
) -> bool {
    if level == SimdLevel::Portable {
        // SAFETY: the caller's.
        unsafe { gemm_reference(m, k, cols, a, b, b_stride, c, c_stride) };
        return true;
    }
    if !T::has_register_kernel(level) {
        return false;
    }
    if m == 0 || cols == 0 {
        return true;
    }
    let _flush = FlushSubnormals::new();
    // SAFETY: the kernel of `level` runs on this CPU; pointers are the caller's.
    unsafe { gemm_packed(level, m, k, cols, a, a_packed, b, b_stride, c, c_stride, allow_direct) };
    true
}

/// The register-kernel route of [`gemm`] and [`gemm_overwriting`]: packs `A` unless given
/// packed (into this thread's buffer, before anything is written), then runs the kernel;
/// `allow_direct` lets it read an aligned one-tile `B` in place.
///
/// # Safety
/// [`Elem::has_register_kernel`]`(level)` must hold; pointers as for the caller.
#[allow(clippy::too_many_arguments)]
unsafe fn gemm_packed<T: Elem>(
    level: SimdLevel,
    m: usize,
    k: usize,
    cols: usize,
    a: Operand<T>,
    a_packed: Option<&[T]>,
    b: *const T,
    b_stride: usize,
    c: *mut T,
    c_stride: usize,
    allow_direct: bool,
) {
    T::with_pack_buffers(|pa, pb| {
        let packed: &[T] = match a_packed {
            Some(p) => p,
            None => {
                pa.resize(packed_lhs_len(m, k), T::ZERO);
                // SAFETY: the caller guarantees A's elements are valid.
                unsafe { pack_lhs(m, k, a, pa) };
                pa
            }
        };
        assert_eq!(packed.len(), packed_lhs_len(m, k), "packed operand size");
        // SAFETY: the caller's guarantees (register kernel, pointers).
        unsafe {
            T::gemm_registers(level, m, k, cols, packed, b, b_stride, c, c_stride, pb, allow_direct)
        };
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

/// Length of `A` (m × k) packed by [`pack_lhs`].
pub(crate) fn packed_lhs_len(m: usize, k: usize) -> usize {
    m.div_ceil(MR) * k * MR
}

/// Packs `A` into row panels of 8, step-major: `out[(t·k + p)·8 + r] = A[8t + r][p]`, zero
/// for rows past `m`.
///
/// # Safety
/// `a` must be valid for its elements `i < m`, `p < k`.
pub(crate) unsafe fn pack_lhs<T: Elem>(m: usize, k: usize, a: Operand<T>, out: &mut [T]) {
    assert_eq!(out.len(), packed_lhs_len(m, k), "packed operand size");
    for t in 0..m.div_ceil(MR) {
        let dst = &mut out[t * k * MR..(t + 1) * k * MR];
        // SAFETY: rows 8t..8t+8 < m, columns < k (the caller's guarantee); dst is k × 8.
        if m - t * MR >= MR
            && a.col_stride == 1
            && unsafe { T::pack_panel(k, a.ptr.add(t * MR * a.row_stride), a.row_stride, dst) }
        {
            continue;
        }
        if m - t * MR < MR {
            dst.fill(T::ZERO);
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

fn run_tasks<T>(n_tasks: usize, par: Par, task: impl Fn(&mut Vec<T>, usize) + Sync + Send)
where
    T: Send,
{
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
