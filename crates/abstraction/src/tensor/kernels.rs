//! The kernels the tensor operators share: the folds of an expectation into the maximum
//! over inputs, the gathers of the compatible operator, the out-of-place contraction of a
//! block, and the per-worker buffers of a block task.
//!
//! Each fold and gather has a portable route here and vector routes (`avx512.rs` and
//! `avx2.rs`, f64; the folds and gathers also in f32 on AVX2, which AVX-512 CPUs take too)
//! picked per call by [`Lane`]; every vector route does the same
//! operations in the same order as its portable twin (an ordered `>` for the maximum, so
//! NaN never wins), so all give the same bits.

use gmdp_core::simd::{self, SimdLevel};
use gmdp_core::{ArgmaxIndex, Real};

use crate::contract::{AxisKernel, Elem};

/// The δ of a fold: one per cell or one for all.
#[derive(Clone, Copy)]
pub(crate) enum Delta<'a, T> {
    PerCell(&'a [T]),
    Const(T),
}

/// An element type of the operators with its vector routes of the folds and gathers.
/// Crate-private like [`Elem`], which seals the precisions of `ExactOperator<T>` and
/// `CompatibleOperator<T>` to f64 and f32.
///
/// Each method runs its portable twin's operations on the vector route of `level` and
/// returns `true`, or returns `false`, touching nothing, when `level` has no route for this
/// type or the CPU lacks it (so a test may ask for any level). The hot paths pass
/// [`gmdp_core::simd::level`].
pub(crate) trait Lane: Elem {
    /// [`fold_portable`] on the route of `level`. The slices have the length of `e`
    /// (checked by the caller).
    fn fold_on(
        level: SimdLevel,
        e: &[Self],
        w_outside: Self,
        delta: Delta<'_, Self>,
        u: ArgmaxIndex,
        best: &mut [Self],
        arg: &mut [ArgmaxIndex],
    ) -> bool;

    /// [`gather_portable`] on the route of `level`. `idx.len() == out.len()`, every index
    /// below `g.len() ≤ i32::MAX` (checked by the caller).
    fn gather_on(level: SimdLevel, g: &[Self], idx: &[u32], out: &mut [Self]) -> bool;

    /// [`gather_fold_portable`] on the route of `level`. Lengths and indices as
    /// [`gather_fold_max_const`] checks them.
    #[allow(clippy::too_many_arguments)]
    fn gather_fold_on(
        level: SimdLevel,
        g: &[Self],
        idx: &[u32],
        w_outside: Self,
        delta: Self,
        u: ArgmaxIndex,
        best: &mut [Self],
        arg: Option<&mut [ArgmaxIndex]>,
    ) -> bool;
}

impl Lane for f64 {
    #[inline]
    fn fold_on(
        level: SimdLevel,
        e: &[f64],
        w_outside: f64,
        delta: Delta<'_, f64>,
        u: ArgmaxIndex,
        best: &mut [f64],
        arg: &mut [ArgmaxIndex],
    ) -> bool {
        match level {
            #[cfg(target_arch = "x86_64")]
            SimdLevel::Avx512 if simd::cpu_has_avx512() => {
                // SAFETY: AVX-512F/BW/VL detected; the slices have the length of `e`.
                unsafe { super::avx512::fold_avx512(e, w_outside, delta, u, best, arg) };
                true
            }
            #[cfg(target_arch = "x86_64")]
            SimdLevel::Avx2Fma if simd::cpu_has_avx2_fma() => {
                // SAFETY: AVX2 and FMA detected; the slices have the length of `e`.
                unsafe { super::avx2::fold_avx2(e, w_outside, delta, u, best, arg) };
                true
            }
            _ => {
                let _ = (e, w_outside, delta, u, best, arg);
                false
            }
        }
    }

    #[inline]
    fn gather_on(level: SimdLevel, g: &[f64], idx: &[u32], out: &mut [f64]) -> bool {
        match level {
            #[cfg(target_arch = "x86_64")]
            SimdLevel::Avx512 if simd::cpu_has_avx512() => {
                // SAFETY: AVX-512F detected; lengths and indices by the caller's checks.
                unsafe { super::avx512::gather_avx512(g, idx, out) };
                true
            }
            #[cfg(target_arch = "x86_64")]
            SimdLevel::Avx2Fma if simd::cpu_has_avx2_fma() => {
                // SAFETY: AVX2 detected; lengths and indices by the caller's checks.
                unsafe { super::avx2::gather_avx2(g, idx, out) };
                true
            }
            _ => {
                let _ = (g, idx, out);
                false
            }
        }
    }

    #[inline]
    fn gather_fold_on(
        level: SimdLevel,
        g: &[f64],
        idx: &[u32],
        w_outside: f64,
        delta: f64,
        u: ArgmaxIndex,
        best: &mut [f64],
        arg: Option<&mut [ArgmaxIndex]>,
    ) -> bool {
        match level {
            #[cfg(target_arch = "x86_64")]
            SimdLevel::Avx512 if simd::cpu_has_avx512() => {
                // SAFETY: AVX-512F/BW/VL detected; lengths and indices by the caller's checks.
                unsafe {
                    super::avx512::gather_fold_avx512(g, idx, w_outside, delta, u, best, arg)
                };
                true
            }
            #[cfg(target_arch = "x86_64")]
            SimdLevel::Avx2Fma if simd::cpu_has_avx2_fma() => {
                // SAFETY: AVX2 detected; lengths and indices by the caller's checks.
                unsafe { super::avx2::gather_fold_avx2(g, idx, w_outside, delta, u, best, arg) };
                true
            }
            _ => {
                let _ = (g, idx, w_outside, delta, u, best, arg);
                false
            }
        }
    }
}

impl Lane for f32 {
    #[inline]
    fn fold_on(
        level: SimdLevel,
        e: &[f32],
        w_outside: f32,
        delta: Delta<'_, f32>,
        u: ArgmaxIndex,
        best: &mut [f32],
        arg: &mut [ArgmaxIndex],
    ) -> bool {
        match level {
            // One route for f32: AVX2 (AVX-512 CPUs have it too).
            #[cfg(target_arch = "x86_64")]
            SimdLevel::Avx2Fma | SimdLevel::Avx512 if simd::cpu_has_avx2_fma() => {
                // SAFETY: AVX2 and FMA detected; the slices have the length of `e`.
                unsafe { super::avx2::fold_avx2_f32(e, w_outside, delta, u, best, arg) };
                true
            }
            _ => {
                let _ = (e, w_outside, delta, u, best, arg);
                false
            }
        }
    }

    #[inline]
    fn gather_on(level: SimdLevel, g: &[f32], idx: &[u32], out: &mut [f32]) -> bool {
        match level {
            #[cfg(target_arch = "x86_64")]
            SimdLevel::Avx2Fma | SimdLevel::Avx512 if simd::cpu_has_avx2_fma() => {
                // SAFETY: AVX2 detected; lengths and indices by the caller's checks.
                unsafe { super::avx2::gather_avx2_f32(g, idx, out) };
                true
            }
            _ => {
                let _ = (g, idx, out);
                false
            }
        }
    }

    #[inline]
    fn gather_fold_on(
        level: SimdLevel,
        g: &[f32],
        idx: &[u32],
        w_outside: f32,
        delta: f32,
        u: ArgmaxIndex,
        best: &mut [f32],
        arg: Option<&mut [ArgmaxIndex]>,
    ) -> bool {
        match level {
            #[cfg(target_arch = "x86_64")]
            SimdLevel::Avx2Fma | SimdLevel::Avx512 if simd::cpu_has_avx2_fma() => {
                // SAFETY: AVX2 detected; lengths and indices by the caller's checks.
                unsafe {
                    super::avx2::gather_fold_avx2_f32(g, idx, w_outside, delta, u, best, arg)
                };
                true
            }
            _ => {
                let _ = (g, idx, w_outside, delta, u, best, arg);
                false
            }
        }
    }
}

/// `best[r], arg[r] ← (e[r] + w_outside − δ[r], u)` where that is strictly larger (the first
/// maximiser wins ties; NaN never wins), on the widest route in use.
#[inline]
pub(super) fn fold_max<T: Lane>(
    e: &[T],
    w_outside: T,
    delta: &[T],
    u: ArgmaxIndex,
    best: &mut [T],
    arg: &mut [ArgmaxIndex],
) {
    let n = e.len();
    let (delta, best, arg) = (&delta[..n], &mut best[..n], &mut arg[..n]);
    if !T::fold_on(simd::level(), e, w_outside, Delta::PerCell(delta), u, best, arg) {
        fold_portable(e, w_outside, Delta::PerCell(delta), u, best, arg);
    }
}

/// [`fold_max`] with the same δ for every cell (the same expression, so the same bits).
#[inline]
pub(super) fn fold_max_const<T: Lane>(
    e: &[T],
    w_outside: T,
    delta: T,
    u: ArgmaxIndex,
    best: &mut [T],
    arg: &mut [ArgmaxIndex],
) {
    let n = e.len();
    let (best, arg) = (&mut best[..n], &mut arg[..n]);
    if !T::fold_on(simd::level(), e, w_outside, Delta::Const(delta), u, best, arg) {
        fold_portable(e, w_outside, Delta::Const(delta), u, best, arg);
    }
}

/// The portable route of [`fold_max`] and [`fold_max_const`], written without branches so
/// that it vectorises.
///
/// # Panics
/// If `best`, `arg` or a per-cell δ is shorter than `e`.
#[inline]
pub(crate) fn fold_portable<T: Real>(
    e: &[T],
    w_outside: T,
    delta: Delta<'_, T>,
    u: ArgmaxIndex,
    best: &mut [T],
    arg: &mut [ArgmaxIndex],
) {
    let n = e.len();
    let (best, arg) = (&mut best[..n], &mut arg[..n]);
    match delta {
        Delta::PerCell(d) => {
            let d = &d[..n];
            for r in 0..n {
                let v = e[r] + w_outside - d[r];
                let better = v > best[r];
                best[r] = if better { v } else { best[r] };
                arg[r] = if better { u } else { arg[r] };
            }
        }
        Delta::Const(d) => {
            for r in 0..n {
                let v = e[r] + w_outside - d;
                let better = v > best[r];
                best[r] = if better { v } else { best[r] };
                arg[r] = if better { u } else { arg[r] };
            }
        }
    }
}

/// `out[i] = g[idx[i]]`, with a vector gather where one runs.
///
/// Every index must be below `g.len()`: the portable route checks each one; the vector
/// routes rely on the table invariant, asserted where `GatherPlan::col_idx` is built
/// (indices at most `M`, with `g` the row copy plus the appended zero, `M + 1` long).
///
/// # Panics
/// Unless `idx.len() == out.len()`.
#[inline]
pub(super) fn gather<T: Lane>(g: &[T], idx: &[u32], out: &mut [T]) {
    assert_eq!(idx.len(), out.len(), "gather lengths");
    assert!(g.len() <= i32::MAX as usize, "gather source too long for 32-bit indices");
    if !T::gather_on(simd::level(), g, idx, out) {
        gather_portable(g, idx, out);
    }
}

/// The portable route of [`gather`] (every index checked).
#[inline]
pub(crate) fn gather_portable<T: Copy>(g: &[T], idx: &[u32], out: &mut [T]) {
    for (o, &i) in out.iter_mut().zip(idx) {
        *o = g[i as usize];
    }
}

/// `best[i], arg[i] ← (g[idx[i]] + w_outside − δ, u)` where that is strictly larger: the
/// one-column gather of the compatible operator, input by input. The same expression and
/// rule as [`fold_max_const`] (an ordered `>`: NaN never wins), so the same bits on every
/// route; the vector routes gather a register of cells at a time and select under a mask.
///
/// # Panics
/// Unless `g.len() > best.len() == idx.len()`; the indices must be at most `best.len()`
/// (the `GatherPlan::by_input` invariant, asserted where the table is built).
#[inline]
pub(super) fn gather_fold_max_const<T: Lane>(
    g: &[T],
    idx: &[u32],
    w_outside: T,
    delta: T,
    u: ArgmaxIndex,
    best: &mut [T],
    arg: Option<&mut [ArgmaxIndex]>,
) {
    let n = idx.len();
    assert!(best.len() == n && g.len() > n, "gather lengths");
    assert!(g.len() <= i32::MAX as usize, "gather source too long for 32-bit indices");
    if let Some(a) = &arg {
        assert_eq!(a.len(), n, "argmax length");
    }
    let mut arg = arg;
    if !T::gather_fold_on(simd::level(), g, idx, w_outside, delta, u, best, arg.as_deref_mut()) {
        gather_fold_portable(g, idx, w_outside, delta, u, best, arg);
    }
}

/// The portable route of [`gather_fold_max_const`] (every index checked).
pub(crate) fn gather_fold_portable<T: Real>(
    g: &[T],
    idx: &[u32],
    w_outside: T,
    delta: T,
    u: ArgmaxIndex,
    best: &mut [T],
    mut arg: Option<&mut [ArgmaxIndex]>,
) {
    for i in 0..idx.len() {
        let v = g[idx[i] as usize] + w_outside - delta;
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
/// `parent` in `o` (see [`crate::contract::contract_axis`]). Sequential; one GEMM per outer
/// index.
pub(super) fn contract_block<T: Elem>(
    src: &[T],
    dst: &mut [T],
    shape: &[usize],
    axis: usize,
    kernel: &AxisKernel<T>,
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

/// The per-worker buffers of a block task (reused from block to block); `delta64` is the
/// f64 δ run an f32 backup converts from.
pub(super) struct BlockBuffers<T> {
    pub(super) gathered: Vec<T>,
    pub(super) work: Vec<T>,
    pub(super) work2: Vec<T>,
    pub(super) y: Vec<T>,
    pub(super) slab: Vec<T>,
    pub(super) best: Vec<T>,
    pub(super) arg: Vec<ArgmaxIndex>,
    pub(super) delta: Vec<T>,
    pub(super) delta64: Vec<f64>,
}

impl<T> Default for BlockBuffers<T> {
    fn default() -> Self {
        Self {
            gathered: Vec::new(),
            work: Vec::new(),
            work2: Vec::new(),
            y: Vec::new(),
            slab: Vec::new(),
            best: Vec::new(),
            arg: Vec::new(),
            delta: Vec::new(),
            delta64: Vec::new(),
        }
    }
}
