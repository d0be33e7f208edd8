//! The AVX2 routes of the tensor operators' folds and gathers (f64 four cells at a time, f32
//! eight):
//! the same expression (`(e + w_outside) − δ`, no fused operation) and the same ordered
//! comparison as the portable twins in `kernels.rs`, so the same bits. The argmax entries
//! (u16) of the four cells are updated as one 64-bit word under a lane mask.

use std::arch::x86_64::*;

use gmdp_core::ArgmaxIndex;

use super::kernels::Delta;

/// The 16-bit lanes of a 64-bit word selected by a 4-bit `movemask`.
const LANE16: [u64; 16] = {
    let mut t = [0u64; 16];
    let mut m = 0;
    while m < 16 {
        let mut l = 0;
        while l < 4 {
            if m & (1 << l) != 0 {
                t[m] |= 0xffff << (16 * l);
            }
            l += 1;
        }
        m += 1;
    }
    t
};

/// `arg[0..4] ← u` in the lanes of `bits` (a `movemask` of four comparisons).
///
/// # Safety
/// `arg` valid for four u16.
#[inline(always)]
unsafe fn select_args(arg: *mut ArgmaxIndex, bits: i32, u: ArgmaxIndex) {
    if bits != 0 {
        let lanes = LANE16[bits as usize & 15];
        let uu = u64::from(u) * 0x0001_0001_0001_0001;
        let p = arg as *mut u64;
        // SAFETY: four u16 = eight bytes at `arg` (the caller's contract); unaligned access.
        unsafe { p.write_unaligned((p.read_unaligned() & !lanes) | (uu & lanes)) };
    }
}

/// See `kernels::fold_max`.
///
/// # Safety
/// AVX2 and FMA must be available; `best`, `arg` and a per-cell δ at least as long as `e`.
#[target_feature(enable = "avx2,fma")]
pub(super) unsafe fn fold_avx2(
    e: &[f64],
    w_outside: f64,
    delta: Delta<'_, f64>,
    u: ArgmaxIndex,
    best: &mut [f64],
    arg: &mut [ArgmaxIndex],
) {
    let n = e.len();
    assert!(best.len() >= n && arg.len() >= n, "fold lengths");
    if let Delta::PerCell(d) = delta {
        assert!(d.len() >= n, "fold lengths");
    }
    let vw = _mm256_set1_pd(w_outside);
    let d_at = |r: usize| match delta {
        Delta::PerCell(d) => d[r],
        Delta::Const(d) => d,
    };
    let mut r = 0;
    // SAFETY (loop): r + 4 ≤ n ≤ every slice's length.
    while r + 4 <= n {
        unsafe {
            let vd = match delta {
                Delta::PerCell(d) => _mm256_loadu_pd(d.as_ptr().add(r)),
                Delta::Const(d) => _mm256_set1_pd(d),
            };
            let v = _mm256_sub_pd(_mm256_add_pd(_mm256_loadu_pd(e.as_ptr().add(r)), vw), vd);
            let b = _mm256_loadu_pd(best.as_ptr().add(r));
            let m = _mm256_cmp_pd::<_CMP_GT_OQ>(v, b);
            _mm256_storeu_pd(best.as_mut_ptr().add(r), _mm256_blendv_pd(b, v, m));
            select_args(arg.as_mut_ptr().add(r), _mm256_movemask_pd(m), u);
        }
        r += 4;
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
/// AVX2 must be available; `idx.len() == out.len()`, every index below
/// `g.len() ≤ i32::MAX`.
#[target_feature(enable = "avx2,fma")]
pub(super) unsafe fn gather_avx2(g: &[f64], idx: &[u32], out: &mut [f64]) {
    let n = idx.len();
    assert_eq!(out.len(), n, "gather lengths");
    let mut i = 0;
    while i + 4 <= n {
        // SAFETY: i + 4 ≤ n for idx and out; the indices by the caller's contract (below
        // g.len() ≤ i32::MAX, so non-negative as i32).
        unsafe {
            let ix = _mm_loadu_si128(idx.as_ptr().add(i) as *const __m128i);
            _mm256_storeu_pd(out.as_mut_ptr().add(i), _mm256_i32gather_pd::<8>(g.as_ptr(), ix));
        }
        i += 4;
    }
    for i in i..n {
        // SAFETY: as above.
        out[i] = unsafe { *g.get_unchecked(idx[i] as usize) };
    }
}

/// See `kernels::gather_fold_max_const`.
///
/// # Safety
/// AVX2 and FMA must be available; lengths and indices as there.
#[target_feature(enable = "avx2,fma")]
pub(super) unsafe fn gather_fold_avx2(
    g: &[f64],
    idx: &[u32],
    w_outside: f64,
    delta: f64,
    u: ArgmaxIndex,
    best: &mut [f64],
    mut arg: Option<&mut [ArgmaxIndex]>,
) {
    let n = idx.len();
    assert_eq!(best.len(), n, "gather lengths");
    if let Some(a) = &arg {
        assert_eq!(a.len(), n, "argmax length");
    }
    let vw = _mm256_set1_pd(w_outside);
    let vd = _mm256_set1_pd(delta);
    let mut i = 0;
    // SAFETY (whole loop): i + 4 ≤ n = the length of idx, best and arg; every gathered
    // index is < g.len() ≤ i32::MAX (the caller's contract).
    while i + 4 <= n {
        unsafe {
            let ix = _mm_loadu_si128(idx.as_ptr().add(i) as *const __m128i);
            let e = _mm256_i32gather_pd::<8>(g.as_ptr(), ix);
            let v = _mm256_sub_pd(_mm256_add_pd(e, vw), vd);
            let b = _mm256_loadu_pd(best.as_ptr().add(i));
            let m = _mm256_cmp_pd::<_CMP_GT_OQ>(v, b);
            _mm256_storeu_pd(best.as_mut_ptr().add(i), _mm256_blendv_pd(b, v, m));
            if let Some(a) = arg.as_deref_mut() {
                select_args(a.as_mut_ptr().add(i), _mm256_movemask_pd(m), u);
            }
        }
        i += 4;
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

/// The f32 twin of [`fold_avx2`]: eight cells at a time, the same expression
/// (`(e + w_outside) − δ`, no fused operation) and ordered comparison as
/// `kernels::fold_portable`, so the same bits; the argmax of each half updated as one word.
///
/// # Safety
/// AVX2 and FMA must be available; `best`, `arg` and a per-cell δ at least as long as `e`.
#[target_feature(enable = "avx2,fma")]
pub(super) unsafe fn fold_avx2_f32(
    e: &[f32],
    w_outside: f32,
    delta: Delta<'_, f32>,
    u: ArgmaxIndex,
    best: &mut [f32],
    arg: &mut [ArgmaxIndex],
) {
    let n = e.len();
    assert!(best.len() >= n && arg.len() >= n, "fold lengths");
    if let Delta::PerCell(d) = delta {
        assert!(d.len() >= n, "fold lengths");
    }
    let vw = _mm256_set1_ps(w_outside);
    let d_at = |r: usize| match delta {
        Delta::PerCell(d) => d[r],
        Delta::Const(d) => d,
    };
    let mut r = 0;
    // SAFETY (loop): r + 8 ≤ n ≤ every slice's length.
    while r + 8 <= n {
        unsafe {
            let vd = match delta {
                Delta::PerCell(d) => _mm256_loadu_ps(d.as_ptr().add(r)),
                Delta::Const(d) => _mm256_set1_ps(d),
            };
            let v = _mm256_sub_ps(_mm256_add_ps(_mm256_loadu_ps(e.as_ptr().add(r)), vw), vd);
            let b = _mm256_loadu_ps(best.as_ptr().add(r));
            let m = _mm256_cmp_ps::<_CMP_GT_OQ>(v, b);
            _mm256_storeu_ps(best.as_mut_ptr().add(r), _mm256_blendv_ps(b, v, m));
            let bits = _mm256_movemask_ps(m);
            select_args(arg.as_mut_ptr().add(r), bits & 15, u);
            select_args(arg.as_mut_ptr().add(r + 4), bits >> 4, u);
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

/// The f32 twin of [`gather_avx2`]: eight cells at a time.
///
/// # Safety
/// AVX2 must be available; `idx.len() == out.len()`, every index below
/// `g.len() ≤ i32::MAX`.
#[target_feature(enable = "avx2,fma")]
pub(super) unsafe fn gather_avx2_f32(g: &[f32], idx: &[u32], out: &mut [f32]) {
    let n = idx.len();
    assert_eq!(out.len(), n, "gather lengths");
    let mut i = 0;
    while i + 8 <= n {
        // SAFETY: i + 8 ≤ n for idx and out; the indices by the caller's contract (below
        // g.len() ≤ i32::MAX, so non-negative as i32).
        unsafe {
            let ix = _mm256_loadu_si256(idx.as_ptr().add(i) as *const __m256i);
            _mm256_storeu_ps(out.as_mut_ptr().add(i), _mm256_i32gather_ps::<4>(g.as_ptr(), ix));
        }
        i += 8;
    }
    for i in i..n {
        // SAFETY: as above.
        out[i] = unsafe { *g.get_unchecked(idx[i] as usize) };
    }
}

/// The f32 twin of [`gather_fold_avx2`]: eight cells at a time, the same expression and
/// ordered comparison as `kernels::gather_fold_portable`, so the same bits.
///
/// # Safety
/// AVX2 and FMA must be available; lengths and indices as `kernels::gather_fold_max_const`
/// checks them.
#[target_feature(enable = "avx2,fma")]
pub(super) unsafe fn gather_fold_avx2_f32(
    g: &[f32],
    idx: &[u32],
    w_outside: f32,
    delta: f32,
    u: ArgmaxIndex,
    best: &mut [f32],
    mut arg: Option<&mut [ArgmaxIndex]>,
) {
    let n = idx.len();
    assert_eq!(best.len(), n, "gather lengths");
    if let Some(a) = &arg {
        assert_eq!(a.len(), n, "argmax length");
    }
    let vw = _mm256_set1_ps(w_outside);
    let vd = _mm256_set1_ps(delta);
    let mut i = 0;
    // SAFETY (whole loop): i + 8 ≤ n = the length of idx, best and arg; every gathered
    // index is < g.len() ≤ i32::MAX (the caller's contract).
    while i + 8 <= n {
        unsafe {
            let ix = _mm256_loadu_si256(idx.as_ptr().add(i) as *const __m256i);
            let e = _mm256_i32gather_ps::<4>(g.as_ptr(), ix);
            let v = _mm256_sub_ps(_mm256_add_ps(e, vw), vd);
            let b = _mm256_loadu_ps(best.as_ptr().add(i));
            let m = _mm256_cmp_ps::<_CMP_GT_OQ>(v, b);
            _mm256_storeu_ps(best.as_mut_ptr().add(i), _mm256_blendv_ps(b, v, m));
            if let Some(a) = arg.as_deref_mut() {
                let bits = _mm256_movemask_ps(m);
                select_args(a.as_mut_ptr().add(i), bits & 15, u);
                select_args(a.as_mut_ptr().add(i + 4), bits >> 4, u);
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
