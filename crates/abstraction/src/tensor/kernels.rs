//! The kernels the tensor operators share: the folds of an expectation into the maximum
//! over inputs, the gathers of the compatible operator, the out-of-place contraction of a
//! block, and the per-worker buffers of a block task.
//!
//! Every SIMD route does the same operations in the same order as its portable twin (an
//! ordered `>` for the maximum, so NaN never wins), so both give the same bits.

use gmdp_core::ArgmaxIndex;

use crate::contract::AxisKernel;

/// `best[r], arg[r] ← (e[r] + w_outside − δ[r], u)` where that is strictly larger (the first
/// maximiser wins ties; NaN never wins). Eight cells at a time on the AVX-512 route, written
/// without branches otherwise so that it vectorises; the same expression and the same
/// ordered comparison on both, so the same bits.
#[inline]
pub(super) fn fold_max(
    e: &[f64],
    w_outside: f64,
    delta: &[f64],
    u: ArgmaxIndex,
    best: &mut [f64],
    arg: &mut [ArgmaxIndex],
) {
    let n = e.len();
    let (delta, best, arg) = (&delta[..n], &mut best[..n], &mut arg[..n]);
    #[cfg(target_arch = "x86_64")]
    if crate::contract::avx512bw_available() {
        // SAFETY: AVX-512F/BW/VL detected; all four slices have length n.
        unsafe { fold_avx512(e, w_outside, Delta::PerCell(delta), u, best, arg) };
        return;
    }
    for r in 0..n {
        let v = e[r] + w_outside - delta[r];
        let better = v > best[r];
        best[r] = if better { v } else { best[r] };
        arg[r] = if better { u } else { arg[r] };
    }
}

/// [`fold_max`] with the same δ for every cell (the same expression, so the same bits).
#[inline]
pub(super) fn fold_max_const(
    e: &[f64],
    w_outside: f64,
    delta: f64,
    u: ArgmaxIndex,
    best: &mut [f64],
    arg: &mut [ArgmaxIndex],
) {
    let n = e.len();
    let (best, arg) = (&mut best[..n], &mut arg[..n]);
    #[cfg(target_arch = "x86_64")]
    if crate::contract::avx512bw_available() {
        // SAFETY: AVX-512F/BW/VL detected; all three slices have length n.
        unsafe { fold_avx512(e, w_outside, Delta::Const(delta), u, best, arg) };
        return;
    }
    for r in 0..n {
        let v = e[r] + w_outside - delta;
        let better = v > best[r];
        best[r] = if better { v } else { best[r] };
        arg[r] = if better { u } else { arg[r] };
    }
}

/// The δ of a fold: one per cell or one for all.
#[derive(Clone, Copy)]
enum Delta<'a> {
    PerCell(&'a [f64]),
    Const(f64),
}

/// See [`fold_max`].
///
/// # Safety
/// AVX-512F, BW and VL must be available; `best`, `arg` and a per-cell δ at least as long as
/// `e`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512vl")]
unsafe fn fold_avx512(
    e: &[f64],
    w_outside: f64,
    delta: Delta<'_>,
    u: ArgmaxIndex,
    best: &mut [f64],
    arg: &mut [ArgmaxIndex],
) {
    use std::arch::x86_64::*;
    let n = e.len();
    let vw = _mm512_set1_pd(w_outside);
    let vu = _mm_set1_epi16(u as i16);
    let d_at = |r: usize| match delta {
        Delta::PerCell(d) => d[r],
        Delta::Const(d) => d,
    };
    let mut r = 0;
    // SAFETY (loop): r + 8 ≤ n ≤ every slice's length.
    while r + 8 <= n {
        unsafe {
            let vd = match delta {
                Delta::PerCell(d) => _mm512_loadu_pd(d.as_ptr().add(r)),
                Delta::Const(d) => _mm512_set1_pd(d),
            };
            let v = _mm512_sub_pd(_mm512_add_pd(_mm512_loadu_pd(e.as_ptr().add(r)), vw), vd);
            let b = _mm512_loadu_pd(best.as_ptr().add(r));
            let m = _mm512_cmp_pd_mask::<_CMP_GT_OQ>(v, b);
            _mm512_storeu_pd(best.as_mut_ptr().add(r), _mm512_mask_mov_pd(b, m, v));
            let p = arg.as_mut_ptr().add(r) as *mut __m128i;
            _mm_storeu_si128(p, _mm_mask_mov_epi16(_mm_loadu_si128(p), m, vu));
        }
        r += 8;
    }
    for r in r..n {
        let v = e[r] + w_outside - d_at(r);
        if v > best[r] {
            best[r] = v;
            arg[r] = u;
        }
    }
}

/// `out[i] = g[idx[i]]`; eight at a time with a vector gather on the AVX-512 route.
///
/// Every index must be below `g.len()`: the portable route checks each one; the vector route
/// relies on the table invariant, asserted where [`GatherPlan::col_idx`] is built (indices
/// at most `M`, with `g` the row copy plus the appended zero, `M + 1` long).
///
/// # Panics
/// Unless `idx.len() == out.len()`.
#[inline]
pub(super) fn gather(g: &[f64], idx: &[u32], out: &mut [f64]) {
    assert_eq!(idx.len(), out.len(), "gather lengths");
    #[cfg(target_arch = "x86_64")]
    if crate::contract::avx512bw_available() {
        assert!(g.len() <= i32::MAX as usize, "gather source too long for 32-bit indices");
        // SAFETY: AVX-512F detected; lengths checked; every index < g.len() (the table
        // invariant, asserted where the table is built).
        unsafe { gather_avx512(g, idx, out) };
        return;
    }
    for (o, &i) in out.iter_mut().zip(idx) {
        *o = g[i as usize];
    }
}

/// See [`gather`].
///
/// # Safety
/// AVX-512F must be available; `idx.len() == out.len()`, every index below `g.len()`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn gather_avx512(g: &[f64], idx: &[u32], out: &mut [f64]) {
    use std::arch::x86_64::*;
    let n = idx.len();
    let mut i = 0;
    while i + 8 <= n {
        // SAFETY: i + 8 ≤ n for idx and out; the indices by the caller's contract.
        unsafe {
            let ix = _mm256_loadu_si256(idx.as_ptr().add(i) as *const __m256i);
            _mm512_storeu_pd(out.as_mut_ptr().add(i), _mm512_i32gather_pd::<8>(ix, g.as_ptr()));
        }
        i += 8;
    }
    for i in i..n {
        // SAFETY: as above.
        out[i] = unsafe { *g.get_unchecked(idx[i] as usize) };
    }
}

/// `best[i], arg[i] ← (g[idx[i]] + w_outside − δ, u)` where that is strictly larger: the
/// one-column gather of the compatible operator, input by input. The same expression and
/// rule as [`fold_max_const`] (an ordered `>`: NaN never wins), so the same bits on both
/// routes; the AVX-512 route gathers eight cells at a time and selects under a mask.
///
/// # Panics
/// Unless `g.len() > best.len() == idx.len()`; the indices must be at most `best.len()`
/// (the [`GatherPlan::by_input`] invariant, asserted where the table is built).
#[inline]
pub(super) fn gather_fold_max_const(
    g: &[f64],
    idx: &[u32],
    w_outside: f64,
    delta: f64,
    u: ArgmaxIndex,
    best: &mut [f64],
    arg: Option<&mut [ArgmaxIndex]>,
) {
    let n = idx.len();
    assert!(best.len() == n && g.len() > n, "gather lengths");
    if let Some(a) = &arg {
        assert_eq!(a.len(), n, "argmax length");
    }
    #[cfg(target_arch = "x86_64")]
    if crate::contract::avx512bw_available() {
        // SAFETY: AVX-512F/BW/VL detected; lengths checked above, indices by the invariant.
        unsafe { gather_fold_avx512(g, idx, w_outside, delta, u, best, arg) };
        return;
    }
    let at = |i: usize| {
        debug_assert!((idx[i] as usize) < g.len());
        // SAFETY: idx[i] ≤ n < g.len() (the table invariant).
        unsafe { *g.get_unchecked(idx[i] as usize) }
    };
    let mut arg = arg;
    for i in 0..n {
        let v = at(i) + w_outside - delta;
        if v > best[i] {
            best[i] = v;
            if let Some(a) = arg.as_deref_mut() {
                a[i] = u;
            }
        }
    }
}

/// See [`gather_fold_max_const`].
///
/// # Safety
/// AVX-512F, BW and VL must be available; lengths and indices as there.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512vl")]
unsafe fn gather_fold_avx512(
    g: &[f64],
    idx: &[u32],
    w_outside: f64,
    delta: f64,
    u: ArgmaxIndex,
    best: &mut [f64],
    mut arg: Option<&mut [ArgmaxIndex]>,
) {
    use std::arch::x86_64::*;
    let n = idx.len();
    let vw = _mm512_set1_pd(w_outside);
    let vd = _mm512_set1_pd(delta);
    let vu = _mm_set1_epi16(u as i16);
    let mut i = 0;
    // SAFETY (whole loop): i + 8 ≤ n = the length of idx, best and arg; every gathered
    // index is < g.len() (the caller's contract), and below 2³¹ (the table is u32 with
    // values ≤ n, n < 2³¹ where it is built).
    while i + 8 <= n {
        unsafe {
            let ix = _mm256_loadu_si256(idx.as_ptr().add(i) as *const __m256i);
            let e = _mm512_i32gather_pd::<8>(ix, g.as_ptr());
            let v = _mm512_sub_pd(_mm512_add_pd(e, vw), vd);
            let b = _mm512_loadu_pd(best.as_ptr().add(i));
            let m = _mm512_cmp_pd_mask::<_CMP_GT_OQ>(v, b);
            _mm512_storeu_pd(best.as_mut_ptr().add(i), _mm512_mask_mov_pd(b, m, v));
            if let Some(a) = arg.as_deref_mut() {
                let p = a.as_mut_ptr().add(i) as *mut __m128i;
                _mm_storeu_si128(p, _mm_mask_mov_epi16(_mm_loadu_si128(p), m, vu));
            }
        }
        i += 8;
    }
    for i in i..n {
        // SAFETY: as above.
        let v = unsafe { *g.get_unchecked(idx[i] as usize) } + w_outside - delta;
        if v > best[i] {
            best[i] = v;
            if let Some(a) = arg.as_deref_mut() {
                a[i] = u;
            }
        }
    }
}

/// Out-of-place contraction of a (small, per-task) row-major tensor along `axis`:
/// `dst[o, i, c] = Σ_j K_sel(o)[i, j] src[o, j, c]`, the matrix selected by the index of
/// `parent` in `o` (see [`contract_axis`]). Sequential; one GEMM per outer index.
pub(super) fn contract_block(
    src: &[f64],
    dst: &mut [f64],
    shape: &[usize],
    axis: usize,
    kernel: &AxisKernel,
    parent: Option<usize>,
) {
    let n = shape[axis];
    let outer: usize = shape[..axis].iter().product();
    let inner: usize = shape[axis + 1..].iter().product();
    assert_eq!(src.len(), outer * n * inner, "tensor size");
    assert_eq!(dst.len(), src.len(), "tensor size");
    let between: usize = parent.map_or(1, |p| shape[p + 1..axis].iter().product());
    for o in 0..outer {
        let sel = parent.map_or(0, |p| (o / between) % shape[p]);
        let slab = o * n * inner..(o + 1) * n * inner;
        kernel.apply(sel, &src[slab.clone()], &mut dst[slab], inner);
    }
}

/// The per-worker buffers of a block task (reused from block to block).
#[derive(Default)]
pub(super) struct BlockBuffers {
    pub(super) gathered: Vec<f64>,
    pub(super) work: Vec<f64>,
    pub(super) work2: Vec<f64>,
    pub(super) y: Vec<f64>,
    pub(super) slab: Vec<f64>,
    pub(super) best: Vec<f64>,
    pub(super) arg: Vec<ArgmaxIndex>,
    pub(super) delta: Vec<f64>,
}
