//! The AVX2+FMA register kernel of [`super::gemm`] (f64). It keeps the AVX-512 kernel's
//! layout (A in 8-row panels, B packed into 24-column panels, the same zero-step spans) and
//! splits each 8 × 24 tile into 3 × 12 register tiles (rows 0–2, 3–5 and 6–7; nine 4-lane
//! accumulators, three B vectors and one broadcast: thirteen of the sixteen ymm registers).
//! Four-row tiles (twelve accumulators) needed all sixteen, and LLVM then spilled one
//! accumulator to the stack on every step: a store-to-load forward inside the FMA chain that
//! halved the kernel's rate on Zen 3. Every output element is still one sequential fused
//! multiply-add chain over the contracted index, over the same steps as the AVX-512 kernel
//! skips, so the two kernels and the scalar chain [`super::gemm_reference`] give the same
//! bits.

use std::arch::x86_64::*;

use super::{MR, NR};
/// Column tiles packed at once.
const TILES_PER_CHUNK: usize = 8;
/// Rows and columns of a register tile.
const RR: usize = 3;
const RC: usize = 12;

/// The store masks of a 12-column register tile whose first `lanes` columns are real.
#[target_feature(enable = "avx2,fma")]
#[inline]
fn masks(lanes: usize) -> [__m256i; 3] {
    let on = |l: usize| if l < lanes { -1i64 } else { 0 };
    let m = |f: usize| _mm256_set_epi64x(on(f + 3), on(f + 2), on(f + 1), on(f));
    [m(0), m(4), m(8)]
}

/// See [`super::gemm`].
///
/// # Safety
/// AVX2 and FMA must be available; pointers as [`super::gemm`].
#[target_feature(enable = "avx2,fma")]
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
    let row_tiles = m.div_ceil(MR);
    let chunk = NR * TILES_PER_CHUNK;
    // 64-byte aligned panels, as on the AVX-512 route.
    packed_b.resize(k * chunk + 8, 0.0);
    let off = packed_b.as_ptr().align_offset(64).min(8);
    let packed_b = &mut packed_b[off..off + k * chunk];
    let mut c0 = 0;
    while c0 < cols {
        let cw = (cols - c0).min(chunk);
        let tiles = cw.div_ceil(NR);
        let direct = allow_direct
            && tiles == 1
            && cw == NR
            && b_stride == NR
            && (b as usize).is_multiple_of(64);
        // The rows of each tile that hold a nonzero (NaN counts as nonzero), as on the
        // AVX-512 route.
        let mut b_lo = [if direct { 0 } else { k }; TILES_PER_CHUNK];
        let mut b_hi = [if direct { k } else { 0 }; TILES_PER_CHUNK];
        // SAFETY (all accesses): B's rows p < k and columns < cols, C's rows < m and
        // masked columns < cols; the packed panels have the sizes allocated here.
        unsafe {
            let zero = _mm256_setzero_pd();
            for p in 0..if direct { 0 } else { k } {
                let src = b.add(p * b_stride + c0);
                for t in 0..tiles {
                    let w = (cw - t * NR).min(NR);
                    let dst = packed_b.as_mut_ptr().add((t * k + p) * NR);
                    let s = src.add(t * NR);
                    let nz = if w == NR {
                        let mut any = 0;
                        for q in 0..NR / 4 {
                            let v = _mm256_loadu_pd(s.add(4 * q));
                            _mm256_storeu_pd(dst.add(4 * q), v);
                            any |= _mm256_movemask_pd(_mm256_cmp_pd::<_CMP_NEQ_UQ>(v, zero));
                        }
                        any != 0
                    } else {
                        let mut any = false;
                        for q in 0..NR {
                            let v = if q < w { *s.add(q) } else { 0.0 };
                            *dst.add(q) = v;
                            any |= v != 0.0;
                        }
                        any
                    };
                    if nz {
                        b_lo[t] = b_lo[t].min(p);
                        b_hi[t] = p + 1;
                    }
                }
            }
            for t in 0..tiles {
                let w = (cw - t * NR).min(NR);
                let bt = if direct { b.add(c0) } else { packed_b.as_ptr().add(t * k * NR) };
                let (lo0, hi0) = (b_lo[t], b_hi[t].max(b_lo[t]));
                for rt in 0..row_tiles {
                    let at = packed_a.as_ptr().add(rt * k * MR);
                    // The AVX-512 kernel's shrink: steps where A's whole 8-row panel is zero.
                    let nonzero = |p: usize| {
                        let ap = at.add(p * MR);
                        let v = _mm256_or_si256(
                            _mm256_castpd_si256(_mm256_cmp_pd::<_CMP_NEQ_UQ>(
                                _mm256_loadu_pd(ap),
                                zero,
                            )),
                            _mm256_castpd_si256(_mm256_cmp_pd::<_CMP_NEQ_UQ>(
                                _mm256_loadu_pd(ap.add(4)),
                                zero,
                            )),
                        );
                        _mm256_movemask_pd(_mm256_castsi256_pd(v)) != 0
                    };
                    let (mut lo, mut hi) = (lo0, hi0);
                    while lo < hi && !nonzero(lo) {
                        lo += 1;
                    }
                    while hi > lo && !nonzero(hi - 1) {
                        hi -= 1;
                    }
                    let rows = (m - rt * MR).min(MR);
                    for h in 0..2 {
                        let lanes = w.saturating_sub(h * RC).min(RC);
                        if lanes == 0 {
                            continue;
                        }
                        let mk = masks(lanes);
                        let full = lanes == RC;
                        let bh = bt.add(h * RC);
                        for r0 in [0, RR, 2 * RR] {
                            if r0 >= rows {
                                break;
                            }
                            let ct = c.add((rt * MR + r0) * c_stride + c0 + t * NR + h * RC);
                            let ah = at.add(r0);
                            match (rows - r0).min(RR) {
                                3 => tile::<3>((lo, hi), ah, bh, ct, c_stride, mk, full),
                                2 => tile::<2>((lo, hi), ah, bh, ct, c_stride, mk, full),
                                _ => tile::<1>((lo, hi), ah, bh, ct, c_stride, mk, full),
                            }
                        }
                    }
                }
            }
        }
        c0 += cw;
    }
}

/// One `R × 12` register tile: rows `a[r]` (steps `MR` apart) of A's packed panel, the
/// 12 columns at `b` (steps `NR` apart) of B's packed panel, over the steps of `span`;
/// stores under `masks` unless `full`.
#[target_feature(enable = "avx2,fma")]
#[inline]
unsafe fn tile<const R: usize>(
    span: (usize, usize),
    a: *const f64,
    b: *const f64,
    c: *mut f64,
    c_stride: usize,
    masks: [__m256i; 3],
    full: bool,
) {
    let mut acc = [[_mm256_setzero_pd(); 3]; R];
    // SAFETY: every address is inside the packed panels (steps in `span` ⊆ 0..k, rows < R
    // of the panel's 8, columns < 12 of its 24) and the (masked) columns of C's rows < R.
    unsafe {
        for p in span.0..span.1 {
            let bp = b.add(p * NR);
            let b0 = _mm256_loadu_pd(bp);
            let b1 = _mm256_loadu_pd(bp.add(4));
            let b2 = _mm256_loadu_pd(bp.add(8));
            let ap = a.add(p * MR);
            for r in 0..R {
                let av = _mm256_broadcast_sd(&*ap.add(r));
                acc[r][0] = _mm256_fmadd_pd(av, b0, acc[r][0]);
                acc[r][1] = _mm256_fmadd_pd(av, b1, acc[r][1]);
                acc[r][2] = _mm256_fmadd_pd(av, b2, acc[r][2]);
            }
        }
        for r in 0..R {
            let cr = c.add(r * c_stride);
            if full {
                _mm256_storeu_pd(cr, acc[r][0]);
                _mm256_storeu_pd(cr.add(4), acc[r][1]);
                _mm256_storeu_pd(cr.add(8), acc[r][2]);
            } else {
                _mm256_maskstore_pd(cr, masks[0], acc[r][0]);
                _mm256_maskstore_pd(cr.add(4), masks[1], acc[r][1]);
                _mm256_maskstore_pd(cr.add(8), masks[2], acc[r][2]);
            }
        }
    }
}

/// The f32 twin of [`gemm`]: the same layout (A in 8-row panels, B packed into 24-column
/// panels, the same zero-step spans), each 8 × 24 tile split into 3 × 24 register tiles
/// (rows 0–2, 3–5, 6–7) of eight-lane f32 accumulators (nine, as in f64: four-row tiles
/// spilled an accumulator). Every output element is one
/// sequential fused multiply-add chain over the contracted index, so it equals
/// [`super::gemm_reference`] bit for bit.
///
/// # Safety
/// AVX2 and FMA must be available; pointers as [`super::gemm`].
#[target_feature(enable = "avx2,fma")]
pub(super) unsafe fn gemm_f32(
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
    let row_tiles = m.div_ceil(MR);
    let chunk = NR * TILES_PER_CHUNK;
    // 64-byte aligned panels.
    packed_b.resize(k * chunk + 16, 0.0);
    let off = packed_b.as_ptr().align_offset(64).min(16);
    let packed_b = &mut packed_b[off..off + k * chunk];
    let mut c0 = 0;
    while c0 < cols {
        let cw = (cols - c0).min(chunk);
        let tiles = cw.div_ceil(NR);
        let direct = allow_direct
            && tiles == 1
            && cw == NR
            && b_stride == NR
            && (b as usize).is_multiple_of(64);
        // The rows of each tile that hold a nonzero (NaN counts as nonzero).
        let mut b_lo = [if direct { 0 } else { k }; TILES_PER_CHUNK];
        let mut b_hi = [if direct { k } else { 0 }; TILES_PER_CHUNK];
        // SAFETY (all accesses): B's rows p < k and columns < cols, C's rows < m and
        // masked columns < cols; the packed panels have the sizes allocated here.
        unsafe {
            let zero = _mm256_setzero_ps();
            for p in 0..if direct { 0 } else { k } {
                let src = b.add(p * b_stride + c0);
                for t in 0..tiles {
                    let w = (cw - t * NR).min(NR);
                    let dst = packed_b.as_mut_ptr().add((t * k + p) * NR);
                    let s = src.add(t * NR);
                    let nz = if w == NR {
                        let mut any = 0;
                        for q in 0..NR / 8 {
                            let v = _mm256_loadu_ps(s.add(8 * q));
                            _mm256_storeu_ps(dst.add(8 * q), v);
                            any |= _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_NEQ_UQ>(v, zero));
                        }
                        any != 0
                    } else {
                        let mut any = false;
                        for q in 0..NR {
                            let v = if q < w { *s.add(q) } else { 0.0 };
                            *dst.add(q) = v;
                            any |= v != 0.0;
                        }
                        any
                    };
                    if nz {
                        b_lo[t] = b_lo[t].min(p);
                        b_hi[t] = p + 1;
                    }
                }
            }
            for t in 0..tiles {
                let w = (cw - t * NR).min(NR);
                let bt = if direct { b.add(c0) } else { packed_b.as_ptr().add(t * k * NR) };
                let (lo0, hi0) = (b_lo[t], b_hi[t].max(b_lo[t]));
                let mk = masks_f32(w);
                let full = w == NR;
                for rt in 0..row_tiles {
                    let at = packed_a.as_ptr().add(rt * k * MR);
                    // Steps where A's whole 8-row panel is zero are skipped.
                    let nonzero = |p: usize| {
                        let v = _mm256_cmp_ps::<_CMP_NEQ_UQ>(_mm256_loadu_ps(at.add(p * MR)), zero);
                        _mm256_movemask_ps(v) != 0
                    };
                    let (mut lo, mut hi) = (lo0, hi0);
                    while lo < hi && !nonzero(lo) {
                        lo += 1;
                    }
                    while hi > lo && !nonzero(hi - 1) {
                        hi -= 1;
                    }
                    let rows = (m - rt * MR).min(MR);
                    for r0 in [0, RR, 2 * RR] {
                        if r0 >= rows {
                            break;
                        }
                        let ct = c.add((rt * MR + r0) * c_stride + c0 + t * NR);
                        let ah = at.add(r0);
                        match (rows - r0).min(RR) {
                            3 => tile_f32::<3>((lo, hi), ah, bt, ct, c_stride, mk, full),
                            2 => tile_f32::<2>((lo, hi), ah, bt, ct, c_stride, mk, full),
                            _ => tile_f32::<1>((lo, hi), ah, bt, ct, c_stride, mk, full),
                        }
                    }
                }
            }
        }
        c0 += cw;
    }
}

/// The store masks of a 24-column f32 register tile whose first `lanes` columns are real.
#[target_feature(enable = "avx2,fma")]
#[inline]
fn masks_f32(lanes: usize) -> [__m256i; 3] {
    let on = |l: usize| if l < lanes { -1i32 } else { 0 };
    let m = |f: usize| {
        _mm256_set_epi32(
            on(f + 7),
            on(f + 6),
            on(f + 5),
            on(f + 4),
            on(f + 3),
            on(f + 2),
            on(f + 1),
            on(f),
        )
    };
    [m(0), m(8), m(16)]
}

/// One `R × 24` f32 register tile: rows `a[r]` (steps `MR` apart) of A's packed panel, the
/// 24 columns at `b` (steps `NR` apart) of B's packed panel, over the steps of `span`;
/// stores under `masks` unless `full`.
#[target_feature(enable = "avx2,fma")]
#[inline]
unsafe fn tile_f32<const R: usize>(
    span: (usize, usize),
    a: *const f32,
    b: *const f32,
    c: *mut f32,
    c_stride: usize,
    masks: [__m256i; 3],
    full: bool,
) {
    let mut acc = [[_mm256_setzero_ps(); 3]; R];
    // SAFETY: every address is inside the packed panels (steps in `span` ⊆ 0..k, rows < R
    // of the panel's 8, columns < 24) and the (masked) columns of C's rows < R.
    unsafe {
        for p in span.0..span.1 {
            let bp = b.add(p * NR);
            let b0 = _mm256_loadu_ps(bp);
            let b1 = _mm256_loadu_ps(bp.add(8));
            let b2 = _mm256_loadu_ps(bp.add(16));
            let ap = a.add(p * MR);
            for r in 0..R {
                let av = _mm256_broadcast_ss(&*ap.add(r));
                acc[r][0] = _mm256_fmadd_ps(av, b0, acc[r][0]);
                acc[r][1] = _mm256_fmadd_ps(av, b1, acc[r][1]);
                acc[r][2] = _mm256_fmadd_ps(av, b2, acc[r][2]);
            }
        }
        for r in 0..R {
            let cr = c.add(r * c_stride);
            if full {
                _mm256_storeu_ps(cr, acc[r][0]);
                _mm256_storeu_ps(cr.add(8), acc[r][1]);
                _mm256_storeu_ps(cr.add(16), acc[r][2]);
            } else {
                _mm256_maskstore_ps(cr, masks[0], acc[r][0]);
                _mm256_maskstore_ps(cr.add(8), masks[1], acc[r][1]);
                _mm256_maskstore_ps(cr.add(16), masks[2], acc[r][2]);
            }
        }
    }
}
