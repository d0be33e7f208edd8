//! Buffers shared between parallel tasks that touch disjoint elements.
//!
//! [`SharedPtr`] is the one raw pointer that crosses task boundaries (the contractions of
//! [`crate::contract`] use it directly, each task naming its own elements); [`ColumnBlocks`]
//! is the safe form the operators' backups use: a row-major `rows × cols` tensor cut into
//! column blocks, each handed to exactly one task as a [`ColumnBlock`] that can read its own
//! cells of the source and write its own cells of the destination and of the argmax.

use std::marker::PhantomData;

use gmdp_core::{ArgmaxIndex, NarrowArgmax, Par};
use rayon::prelude::*;

/// A raw pointer into a buffer that parallel tasks share, each touching a set of elements
/// disjoint from every other task's (the user documents which at each dereference).
pub(crate) struct SharedPtr<T>(*mut T);

impl<T> SharedPtr<T> {
    /// The pointer to the first element of `data`.
    #[inline]
    pub(crate) fn new(data: &mut [T]) -> Self {
        Self(data.as_mut_ptr())
    }

    /// The raw pointer.
    #[inline]
    pub(crate) fn get(self) -> *mut T {
        self.0
    }
}

impl<T> Clone for SharedPtr<T> {
    fn clone(&self) -> Self {
        *self
    }
}
impl<T> Copy for SharedPtr<T> {}
// SAFETY: only dereferenced by tasks that touch pairwise disjoint elements of one live,
// exclusively borrowed buffer (documented at each use).
unsafe impl<T: Send> Send for SharedPtr<T> {}
unsafe impl<T: Send> Sync for SharedPtr<T> {}

/// Where a backup's argmax goes: one input index per cell, in 16 bits or in one byte (at
/// most 256 inputs; the value is the same, narrowed).
pub(crate) enum ArgOut<'a> {
    Wide(&'a mut [ArgmaxIndex]),
    Narrow(&'a mut [NarrowArgmax]),
}

/// The argmax destination of a [`ColumnBlocks`].
#[derive(Clone, Copy)]
enum ArgPtr {
    Wide(SharedPtr<ArgmaxIndex>),
    Narrow(SharedPtr<NarrowArgmax>),
}

/// Rows ahead that [`ColumnBlock::read`] prefetches (the rows are `cols` elements apart,
/// too far for the hardware prefetchers).
const PREFETCH_AHEAD: usize = 16;

/// A row-major `rows × cols` source tensor (and a destination of the same shape, the source
/// itself for an in-place backup, plus an optional argmax array) cut into column blocks
/// `[b·width, min((b + 1)·width, cols))`, which [`ColumnBlocks::for_each`] hands to one
/// task each.
///
/// Safe: the blocks partition the columns, a [`ColumnBlock`] is only made by `for_each`,
/// once per block, and it touches the cells of its own columns only, so tasks never touch
/// each other's cells; within a task, reads and writes are ordered by the borrow checker.
pub(crate) struct ColumnBlocks<'a, T> {
    src: SharedPtr<T>,
    dst: SharedPtr<T>,
    argmax: Option<ArgPtr>,
    rows: usize,
    cols: usize,
    width: usize,
    _borrow: PhantomData<&'a mut [T]>,
}

impl<'a, T: Copy + Send + Sync> ColumnBlocks<'a, T> {
    /// Blocks of `width` columns over `src` (`rows × cols`), written into `dst` (or into
    /// `src` itself when `None`) and `argmax`.
    ///
    /// # Panics
    /// If a buffer is not `rows · cols` long or `width` is 0.
    pub(crate) fn new(
        src: &'a mut [T],
        dst: Option<&'a mut [T]>,
        argmax: Option<ArgOut<'a>>,
        rows: usize,
        cols: usize,
        width: usize,
    ) -> Self {
        let n = rows * cols;
        assert_eq!(src.len(), n, "W length");
        assert!(width > 0, "block width");
        let src_ptr = SharedPtr::new(src);
        let dst = match dst {
            Some(d) => {
                assert_eq!(d.len(), n, "value length");
                SharedPtr::new(d)
            }
            None => src_ptr,
        };
        let argmax = argmax.map(|a| match a {
            ArgOut::Wide(a) => {
                assert_eq!(a.len(), n, "argmax length");
                ArgPtr::Wide(SharedPtr::new(a))
            }
            ArgOut::Narrow(a) => {
                assert_eq!(a.len(), n, "argmax length");
                ArgPtr::Narrow(SharedPtr::new(a))
            }
        });
        Self { src: src_ptr, dst, argmax, rows, cols, width, _borrow: PhantomData }
    }

    /// Number of blocks.
    pub(crate) fn n_blocks(&self) -> usize {
        self.cols.div_ceil(self.width)
    }

    /// Runs `task` once for every block, in order (`Par::Seq`) or on the pool, with a
    /// per-worker state made by `B::default()`.
    pub(crate) fn for_each<B: Default + Send>(
        &self,
        par: Par,
        task: impl Fn(&mut B, &mut ColumnBlock<'_, T>) + Sync + Send,
    ) {
        let run = |state: &mut B, b: usize| {
            let r0 = b * self.width;
            let mut block = ColumnBlock {
                blocks: self,
                r0,
                wb: self.width.min(self.cols - r0),
                whole: self.n_blocks() == 1,
            };
            task(state, &mut block);
        };
        match par {
            Par::Seq => {
                let mut state = B::default();
                for b in 0..self.n_blocks() {
                    run(&mut state, b);
                }
            }
            Par::Rayon => {
                (0..self.n_blocks()).into_par_iter().for_each_init(B::default, |s, b| run(s, b));
            }
        }
    }
}

/// One column block of a [`ColumnBlocks`]: columns `first()..first() + width()` of every
/// row, owned by the task that holds it.
pub(crate) struct ColumnBlock<'b, T> {
    blocks: &'b ColumnBlocks<'b, T>,
    r0: usize,
    wb: usize,
    whole: bool,
}

impl<T: Copy> ColumnBlock<'_, T> {
    /// The first column of the block.
    #[inline]
    pub(crate) fn first(&self) -> usize {
        self.r0
    }

    /// The number of columns of the block.
    #[inline]
    pub(crate) fn width(&self) -> usize {
        self.wb
    }

    /// Copies the block of the source into `out` (resized to `rows × width`, row by row),
    /// prefetching the rows ahead.
    pub(crate) fn read(&self, out: &mut Vec<T>)
    where
        T: Default,
    {
        let (rows, cols, wb, r0) = (self.blocks.rows, self.blocks.cols, self.wb, self.r0);
        out.resize(rows * wb, T::default());
        for ia in 0..rows {
            // SAFETY: the cells ia·cols + r0 + r, r < wb, belong to this block, which only
            // this task holds (see `ColumnBlocks`); they are inside the source.
            let src = unsafe {
                std::slice::from_raw_parts(
                    self.blocks.src.get().add(ia * cols + r0) as *const T,
                    wb,
                )
            };
            out[ia * wb..(ia + 1) * wb].copy_from_slice(src);
            prefetch(self.blocks.src, (ia + PREFETCH_AHEAD) * cols + r0, wb, rows * cols);
        }
    }

    /// Writes `values` as row `row` of the block in the destination, and `args` in the
    /// argmax array when there is one.
    ///
    /// # Panics
    /// If `row ≥ rows` or a slice is not `width()` long.
    pub(crate) fn write_row(&mut self, row: usize, values: &[T], args: &[ArgmaxIndex]) {
        assert!(row < self.blocks.rows, "row");
        assert!(values.len() == self.wb && args.len() == self.wb, "block row length");
        let first = row * self.blocks.cols + self.r0;
        // SAFETY: this block's cells only (see `read`); `&mut self` orders it after every
        // read of this task.
        unsafe {
            std::slice::from_raw_parts_mut(self.blocks.dst.get().add(first), self.wb)
                .copy_from_slice(values);
            match self.blocks.argmax {
                Some(ArgPtr::Wide(ap)) => {
                    std::slice::from_raw_parts_mut(ap.get().add(first), self.wb)
                        .copy_from_slice(args);
                }
                Some(ArgPtr::Narrow(ap)) => {
                    // The indices are below 256 (the caller's contract for a byte argmax).
                    let dst = std::slice::from_raw_parts_mut(ap.get().add(first), self.wb);
                    for (d, &a) in dst.iter_mut().zip(args) {
                        *d = a as NarrowArgmax;
                    }
                }
                None => {}
            }
        }
    }

    /// The whole destination and argmax, when this block is the only one (it then owns
    /// every cell).
    pub(crate) fn whole(&mut self) -> Option<(&mut [T], Option<&mut [ArgmaxIndex]>)> {
        // A byte argmax has no whole-tensor route (the callers fall back to row blocks).
        if !self.whole || matches!(self.blocks.argmax, Some(ArgPtr::Narrow(_))) {
            return None;
        }
        let n = self.blocks.rows * self.blocks.cols;
        // SAFETY: the only block owns every cell; the slices borrow `self` mutably, so this
        // task makes no other access while they live.
        unsafe {
            Some((
                std::slice::from_raw_parts_mut(self.blocks.dst.get(), n),
                match self.blocks.argmax {
                    Some(ArgPtr::Wide(ap)) => Some(std::slice::from_raw_parts_mut(ap.get(), n)),
                    _ => None,
                },
            ))
        }
    }
}

/// Hints the cache lines of `data[first .. first + len]` (clipped to `n`) into the caches.
#[inline]
fn prefetch<T>(data: SharedPtr<T>, first: usize, len: usize, n: usize) {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
        let end = (first + len).min(n);
        let step = (64 / std::mem::size_of::<T>().max(1)).max(1);
        let mut i = first;
        while i < end {
            // SAFETY: a prefetch never faults and the address is inside the buffer.
            unsafe { _mm_prefetch::<_MM_HINT_T0>(data.get().add(i) as *const i8) };
            i += step;
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = (data, first, len, n);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every cell is read by the block that owns it and written once, in both modes.
    #[test]
    fn blocks_partition_the_columns() {
        for (rows, cols, width) in [(3, 10, 4), (1, 1, 1), (5, 7, 7), (2, 9, 1), (4, 6, 24)] {
            for par in [Par::Seq, Par::Rayon] {
                let mut w: Vec<f64> = (0..rows * cols).map(|i| i as f64).collect();
                let mut arg = vec![0u16; rows * cols];
                let blocks = ColumnBlocks::new(
                    &mut w,
                    None,
                    Some(ArgOut::Wide(&mut arg)),
                    rows,
                    cols,
                    width,
                );
                blocks.for_each(par, |buf: &mut Vec<f64>, block| {
                    block.read(buf);
                    for r in 0..rows {
                        let row: Vec<f64> = buf[r * block.width()..(r + 1) * block.width()]
                            .iter()
                            .map(|x| -x)
                            .collect();
                        let a = vec![block.first() as u16; block.width()];
                        block.write_row(r, &row, &a);
                    }
                });
                for i in 0..rows * cols {
                    assert_eq!(w[i], -(i as f64), "{rows}×{cols}/{width} cell {i}");
                    assert_eq!(arg[i] as usize, (i % cols) / width * width);
                }
            }
        }
    }
}
