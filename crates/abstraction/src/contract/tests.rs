//! Tests of the contractions and of every GEMM route against the definition.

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
                f64::gemm_faer(m, k, cols, op, b.as_ptr(), b_stride, faer_c.as_mut_ptr(), c_stride);
            }
            for i in 0..m {
                for c in 0..cols {
                    let want: f64 = (0..k).map(|p| at(i, p) * b[p * b_stride + c]).sum();
                    let g = got[i * c_stride + c];
                    assert!((g - want).abs() <= 1e-12, "{m}x{k}x{cols} ({i},{c}): {g} vs {want}");
                    assert!((faer_c[i * c_stride + c] - want).abs() <= 1e-12);
                }
                // Columns past `cols` are never written.
                assert!(got[i * c_stride + cols].is_nan());
            }
        }
    }
}

/// The routes of [`gemm`] this CPU runs (the portable twin [`gemm_reference`] always), and
/// the names of the ones it cannot run, printed by the route tests.
// The routes run and skipped are part of the report.
#[allow(clippy::print_stderr)]
fn gemm_routes() -> Vec<SimdLevel> {
    let (ran, skipped) = simd::route_report();
    eprintln!("gemm routes run: {ran:?}; skipped (CPU lacks them): {skipped:?}");
    simd::ALL_LEVELS.into_iter().filter(|&l| simd::cpu_supports(l)).collect()
}

/// `C` of `m × k · k × cols` on the route of `level` (both forms: direct panels allowed or
/// not, and with `A` packed beforehand or not), all four results checked equal bitwise;
/// `None` when the CPU cannot run `level`.
fn gemm_route<T: Elem>(
    level: SimdLevel,
    (m, k, cols): (usize, usize, usize),
    a: &[T],
    op_of: impl Fn(&[T]) -> Operand<T>,
    b: &[T],
    b_stride: usize,
) -> Option<Vec<u64>> {
    let c_stride = cols + 1;
    let mut outs = Vec::new();
    for (direct, prepacked) in [(true, false), (false, false), (true, true), (false, true)] {
        let op = op_of(a);
        let packed = prepacked.then(|| {
            let mut p = vec![T::ZERO; packed_lhs_len(m, k)];
            // SAFETY: `op` names the m × k elements of `a`.
            unsafe { pack_lhs(m, k, op, &mut p) };
            p
        });
        let mut c = vec![T::from_f64_down(f64::NAN); m * c_stride];
        // SAFETY: the buffers hold every element the shapes name; C is distinct.
        let ran = unsafe {
            gemm_on(
                level,
                direct,
                m,
                k,
                cols,
                op,
                packed.as_deref(),
                b.as_ptr(),
                b_stride,
                c.as_mut_ptr(),
                c_stride,
            )
        };
        if !ran {
            return None;
        }
        for i in 0..m {
            // Columns past `cols` are never written.
            assert!(c[i * c_stride + cols].is_nan(), "{level:?} wrote past the columns");
        }
        outs.push(c.iter().map(|x| x.to_f64().to_bits()).collect::<Vec<_>>());
    }
    for o in &outs[1..] {
        assert_eq!(o, &outs[0], "{level:?}: the forms of one route differ");
    }
    outs.pop()
}

/// Every register kernel the CPU runs (AVX2+FMA, AVX-512) gives the bits of the portable
/// sequential FMA chain on random operands, on every remainder of the tiles (8 × 24 panels,
/// 3 × 12 AVX2 register tiles), for strided left-hand sides in both orientations, with and
/// without a pre-packed A, and with B in one aligned 24-column panel (the direct read).
// The routes run and skipped are part of the report.
#[allow(clippy::print_stderr)]
#[test]
fn every_gemm_route_gives_the_fma_chain_bitwise_on_random_operands() {
    let routes = gemm_routes();
    let mut x = 0x9E37_79B9_7F4A_7C15u64;
    let mut next = move || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        // Doubles of full precision in [−1, 1), no subnormals.
        (x >> 11) as f64 / (1u64 << 52) as f64 - 1.0
    };
    let shapes = [
        (1, 1, 1),
        (3, 7, 5),
        (4, 12, 12),
        (5, 9, 13),
        (7, 5, 23),
        (8, 3, 24),
        (9, 17, 25),
        (12, 40, 36),
        (17, 33, 49),
        (30, 2, 71),
        (13, 9, 200),
        (3, 4, 193),
        (24, 24, 24),
    ];
    let mut compared = 0;
    for (m, k, cols) in shapes {
        for transposed in [false, true] {
            let a: Vec<f64> = (0..m * k).map(|_| next()).collect();
            // b_stride = 24 with cols = 24 lets the kernels read B's panel in place when it
            // is aligned (the Vec's alignment decides; both cases are correct).
            let b_stride = if cols == 24 { 24 } else { cols + 3 };
            let b: Vec<f64> = (0..k * b_stride).map(|_| next()).collect();
            let op_of = |a: &[f64]| {
                if transposed {
                    Operand { ptr: a.as_ptr(), row_stride: 1, col_stride: m }
                } else {
                    Operand { ptr: a.as_ptr(), row_stride: k, col_stride: 1 }
                }
            };
            let want = gemm_route(SimdLevel::Portable, (m, k, cols), &a, op_of, &b, b_stride)
                .expect("the portable route always runs");
            for &level in &routes[1..] {
                let got = gemm_route(level, (m, k, cols), &a, op_of, &b, b_stride)
                    .expect("a supported route runs");
                assert_eq!(got, want, "{level:?} {m}x{k}x{cols} transposed {transposed}");
                compared += 1;
            }
        }
    }
    eprintln!("gemm: {compared} route results compared bitwise with the portable FMA chain");
}

/// Banded operands (zero steps at both ends of A's row panels and of B's column tiles,
/// which the register kernels skip) give exactly the sequential fused multiply-add chain
/// over every step, bit for bit, on every route the CPU runs.
#[test]
fn banded_operands_give_the_full_fma_chain_bitwise() {
    let routes = gemm_routes();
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
        let op_of = |a: &[f64]| Operand { ptr: a.as_ptr(), row_stride: k, col_stride: 1 };
        // The chain written out here, independently of gemm_reference.
        let c_stride = cols + 1;
        let mut want = vec![f64::NAN.to_bits(); m * c_stride];
        for i in 0..m {
            for c in 0..cols {
                let mut acc = 0.0f64;
                for p in 0..k {
                    acc = a[i * k + p].mul_add(b[p * cols + c], acc);
                }
                want[i * c_stride + c] = acc.to_bits();
            }
        }
        for &level in &routes {
            let got = gemm_route(level, (m, k, cols), &a, op_of, &b, cols).expect("supported");
            for i in 0..m {
                for c in 0..cols {
                    let at = i * c_stride + c;
                    assert_eq!(got[at], want[at], "{level:?} {m}x{k}x{cols} ({i},{c})");
                }
            }
        }
        // And the production entry point takes one of them.
        let mut got = vec![f64::NAN; m * cols];
        // SAFETY: A is m × k, B k × cols, C m × cols, all distinct.
        unsafe { gemm(m, k, cols, op_of(&a), None, b.as_ptr(), cols, got.as_mut_ptr(), cols) };
        if f64::register_kernel().is_some() {
            for i in 0..m {
                for c in 0..cols {
                    assert_eq!(got[i * cols + c].to_bits(), want[i * c_stride + c]);
                }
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

/// The f32 register kernel (AVX2+FMA; there is no AVX-512 f32 kernel) gives the bits of the
/// portable sequential f32 FMA chain on the shapes of the f64 test (8 × 24 panels, 3 × 24
/// register tiles and their remainders, both orientations, pre-packed or not, the direct
/// read); the routes run and skipped are reported.
// The routes run and skipped are part of the report.
#[allow(clippy::print_stderr)]
#[test]
fn every_f32_gemm_route_gives_the_fma_chain_bitwise() {
    let mut x = 0x2545_F491_4F6C_DD1Du64;
    let mut next = move || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        // Non-negative f32 of full precision in [0, 1) (the operands of a lower bound), and
        // some exact zeros (skipped steps).
        if x.is_multiple_of(11) { 0.0f32 } else { (x >> 40) as f32 / (1u64 << 24) as f32 }
    };
    let shapes = [
        (1, 1, 1),
        (3, 7, 5),
        (4, 12, 12),
        (5, 9, 13),
        (7, 5, 23),
        (8, 3, 24),
        (9, 17, 25),
        (12, 40, 36),
        (17, 33, 49),
        (30, 2, 71),
        (13, 9, 200),
        (3, 4, 193),
        (24, 24, 24),
    ];
    let (mut ran, mut skipped) = (Vec::new(), Vec::new());
    let mut compared = 0;
    for (m, k, cols) in shapes {
        for transposed in [false, true] {
            let a: Vec<f32> = (0..m * k).map(|_| next()).collect();
            let b_stride = if cols == 24 { 24 } else { cols + 3 };
            let b: Vec<f32> = (0..k * b_stride).map(|_| next()).collect();
            let op_of = |a: &[f32]| {
                if transposed {
                    Operand { ptr: a.as_ptr(), row_stride: 1, col_stride: m }
                } else {
                    Operand { ptr: a.as_ptr(), row_stride: k, col_stride: 1 }
                }
            };
            let want = gemm_route(SimdLevel::Portable, (m, k, cols), &a, op_of, &b, b_stride)
                .expect("the portable route always runs");
            for level in [SimdLevel::Avx2Fma, SimdLevel::Avx512] {
                match gemm_route(level, (m, k, cols), &a, op_of, &b, b_stride) {
                    Some(got) => {
                        assert_eq!(
                            got, want,
                            "f32 {level:?} {m}x{k}x{cols} transposed {transposed}"
                        );
                        compared += 1;
                        if !ran.contains(&level) {
                            ran.push(level);
                        }
                    }
                    None if !skipped.contains(&level) => skipped.push(level),
                    None => {}
                }
            }
        }
    }
    eprintln!(
        "f32 gemm: {compared} route results compared bitwise with the portable FMA chain; ran {ran:?}, skipped (no f32 kernel or CPU lacks it) {skipped:?}"
    );
    if gmdp_core::simd::cpu_supports(SimdLevel::Avx2Fma) {
        assert!(ran.contains(&SimdLevel::Avx2Fma), "the AVX2 f32 kernel must run on this CPU");
    }
}
