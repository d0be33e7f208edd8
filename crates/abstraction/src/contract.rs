//! Batched one-dimensional contractions of a row-major tensor along one axis.
//!
//! `T'[…, i, …] = Σ_j K_sel[i, j] T[…, j, …]` where the matrix `K_sel` is selected by the
//! index of an optional *parent* axis `p < axis` (already a source index when the parent was
//! contracted first). Lines are batched into GEMMs (faer, sequential inside a task):
//!
//! - when the axis has a long inner block (`inner ≥ MIN_INNER`), each outer slab is an
//!   `n × inner` matrix and `K · X` is taken per column chunk of fixed width;
//! - otherwise lines are rows of a strided matrix and `X · Kᵀ` is taken per fixed row chunk
//!   of lines that share the same parent index.
//!
//! Tasks have fixed shapes that do not depend on the thread count, and every output element
//! is produced by exactly one task, so results are bitwise identical for any number of
//! threads. Memory: one scratch buffer of at most `max(n · COL_CHUNK, ROW_CHUNK · n)` f64 per
//! worker; the tensor is updated in place.

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef};
use gmdp_core::Par;
use rayon::prelude::*;

/// Column chunk of the long-inner case.
pub(crate) const COL_CHUNK: usize = 512;
/// Row chunk of the short-inner case.
pub(crate) const ROW_CHUNK: usize = 256;
/// Inner block length from which the column form is used.
pub(crate) const MIN_INNER: usize = 16;

/// Square kernel matrices of one axis, `K[sel][i][j]` row-major (i = source, j = target).
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct AxisKernel {
    pub(crate) n: usize,
    pub(crate) n_sel: usize,
    pub(crate) data: Vec<f64>,
}

impl AxisKernel {
    pub(crate) fn zeros(n: usize, n_sel: usize) -> Self {
        Self { n, n_sel, data: vec![0.0; n * n * n_sel] }
    }

    #[inline]
    pub(crate) fn matrix(&self, sel: usize) -> &[f64] {
        &self.data[sel * self.n * self.n..(sel + 1) * self.n * self.n]
    }

    #[inline]
    pub(crate) fn row_mut(&mut self, sel: usize, i: usize) -> &mut [f64] {
        let n = self.n;
        &mut self.data[(sel * n + i) * n..(sel * n + i + 1) * n]
    }
}

#[derive(Clone, Copy)]
struct SharedPtr(*mut f64);
// SAFETY: the pointer is only dereferenced inside tasks that touch pairwise disjoint sets of
// elements of one live, exclusively borrowed buffer (see `contract_axis`).
unsafe impl Send for SharedPtr {}
unsafe impl Sync for SharedPtr {}

impl SharedPtr {
    #[inline]
    fn get(self) -> *mut f64 {
        self.0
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
    let ptr = SharedPtr(data.as_mut_ptr());
    if inner >= MIN_INNER {
        let between: usize = parent.map_or(1, |p| shape[p + 1..axis].iter().product());
        let n_chunks = inner.div_ceil(COL_CHUNK);
        let task = move |scratch: &mut Vec<f64>, t: usize| {
            let o = t / n_chunks;
            let c0 = (t % n_chunks) * COL_CHUNK;
            let w = COL_CHUNK.min(inner - c0);
            let sel = parent.map_or(0, |p| (o / between) % shape[p]);
            let base = o * n * inner + c0;
            scratch.resize(n * w, 0.0);
            let k = MatRef::from_row_major_slice(kernel.matrix(sel), n, n);
            {
                // SAFETY: task t reads and writes exactly the elements base + i·inner + c for
                // i < n, c < w; distinct tasks have distinct (o, chunk) and hence disjoint sets.
                let x = unsafe {
                    MatRef::from_raw_parts(
                        ptr.get().add(base) as *const f64,
                        n,
                        w,
                        inner as isize,
                        1,
                    )
                };
                let y = MatMut::from_row_major_slice_mut(&mut scratch[..n * w], n, w);
                matmul(y, Accum::Replace, k, x, 1.0, faer::Par::Seq);
            }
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
            scratch.resize(q * n, 0.0);
            let k = MatRef::from_row_major_slice(kernel.matrix(sel), n, n);
            {
                // SAFETY: task t reads/writes base + r·row_stride + j·inner for r < q, j < n;
                // (group, column, row chunk) triples index disjoint line sets.
                let x = unsafe {
                    MatRef::from_raw_parts(
                        ptr.get().add(base) as *const f64,
                        q,
                        n,
                        row_stride as isize,
                        inner as isize,
                    )
                };
                let y = MatMut::from_row_major_slice_mut(&mut scratch[..q * n], q, n);
                matmul(y, Accum::Replace, x, k.transpose(), 1.0, faer::Par::Seq);
            }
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
        k
    }

    #[test]
    fn matches_naive_on_every_layout() {
        let shapes: [&[usize]; 4] = [&[3, 5, 20], &[4, 3, 2, 7], &[2, 600], &[700, 3]];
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
