//! The AVX-512 register kernel of [`super::gemm`] (f64): 8 × 24 tiles of fused multiply-adds
//! over packed panels, each output element one sequential FMA chain over the contracted
//! index, the same chain as the AVX2 route and the scalar reference.

use std::arch::x86_64::*;

use super::{MR, NR};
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
        let nonzero =
            |p: usize| _mm512_cmp_pd_mask::<_CMP_NEQ_UQ>(_mm512_loadu_pd(a.add(p * MR)), zero) != 0;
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
