//! The AVX-512 routes of the tensor operators' folds and gathers (f64): eight cells at a
//! time, the same expression and the same ordered comparison as the portable twins in
//! `kernels.rs`, so the same bits.

use std::arch::x86_64::*;

use gmdp_core::ArgmaxIndex;

use super::kernels::Delta;

/// See `kernels::fold_max`.
///
/// # Safety
/// AVX-512F, BW and VL must be available; `best`, `arg` and a per-cell δ at least as long as
/// `e`.
#[target_feature(enable = "avx512f,avx512bw,avx512vl")]
pub(super) unsafe fn fold_avx512(
    e: &[f64],
    w_outside: f64,
    delta: Delta<'_, f64>,
    u: ArgmaxIndex,
    best: &mut [f64],
    arg: &mut [ArgmaxIndex],
) {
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

/// See `kernels::gather`.
///
/// # Safety
/// AVX-512F must be available; `idx.len() == out.len()`, every index below `g.len()`.
#[target_feature(enable = "avx512f")]
pub(super) unsafe fn gather_avx512(g: &[f64], idx: &[u32], out: &mut [f64]) {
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

/// See `kernels::gather_fold_max_const`.
///
/// # Safety
/// AVX-512F, BW and VL must be available; lengths and indices as there.
#[target_feature(enable = "avx512f,avx512bw,avx512vl")]
pub(super) unsafe fn gather_fold_avx512(
    g: &[f64],
    idx: &[u32],
    w_outside: f64,
    delta: f64,
    u: ArgmaxIndex,
    best: &mut [f64],
    mut arg: Option<&mut [ArgmaxIndex]>,
) {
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
