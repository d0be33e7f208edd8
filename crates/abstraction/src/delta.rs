//! δ over the cells of a grid with the structure the pipeline needs, filled fast.
//!
//! `δ(x̂, û) = constant + per_input[û] + table[x̂ restricted to some axes]`, every sum rounded
//! up (the parts are summed once per input and rounded up by one ulp, the table entries are
//! stored raised by 2⁻⁵¹, which exceeds the two roundings of a sum ≤ 2), so the δ the backups
//! subtract is never below the exact sum of the parts. E.g.
//! δ₁(û) + δ₂(v_A, v_S) + δ₃ for the case study (δ₂ lifted to the cell by the caller, as a
//! supremum over the cell). [`CellDelta::fill`] walks a run of cells with an incremental
//! multi-index, so a backup pays one virtual call per run.

use gmdp_core::real::up_non_negative;
use gmdp_core::{CellDelta, InputId, StateId};

use crate::error::{Result, invalid};
use crate::grid::Grid;

/// `δ(s, u) = constant + per_input[u] + table[s|axes]` (see the module docs).
#[derive(Clone, Debug, PartialEq)]
pub struct GridCellDelta {
    counts: Vec<usize>,
    constant: f64,
    per_input: Vec<f64>,
    /// `constant + per_input[u]` rounded up (one entry when `per_input` is empty).
    base_up: Vec<f64>,
    /// The table with every non-zero entry raised by 2⁻⁵¹ (see the module docs).
    table_up: Vec<f64>,
    table_axes: Vec<usize>,
    /// Stride in the table of each grid axis (0 for axes not in the table).
    table_strides: Vec<usize>,
    table: Vec<f64>,
    max: f64,
    min: f64,
}

impl GridCellDelta {
    /// Builds the field. `per_input` is empty or has one entry per input; `table` is
    /// row-major over the counts of `table_axes` (in the given order; empty axes = no table).
    /// Every part must lie in `[0, 1]`.
    pub fn new(
        grid: &Grid,
        constant: f64,
        per_input: Vec<f64>,
        table_axes: Vec<usize>,
        table: Vec<f64>,
    ) -> Result<Self> {
        let check = |field: &'static str, v: f64| {
            if (0.0..=1.0).contains(&v) {
                Ok(())
            } else {
                Err(invalid(field, format!("{v} is outside [0, 1]")))
            }
        };
        check("delta constant", constant)?;
        for &v in &per_input {
            check("delta per input", v)?;
        }
        for &v in &table {
            check("delta table", v)?;
        }
        let mut table_strides = vec![0usize; grid.dim()];
        let mut stride = 1usize;
        for &a in table_axes.iter().rev() {
            if a >= grid.dim() || table_strides[a] != 0 {
                return Err(invalid(
                    "delta table axes",
                    format!("{table_axes:?} for a {}-D grid", grid.dim()),
                ));
            }
            table_strides[a] = stride;
            stride *= grid.counts()[a];
        }
        let expected = if table_axes.is_empty() { 0 } else { stride };
        if table.len() != expected {
            return Err(invalid(
                "delta table",
                format!("{} entries, expected {expected} for axes {table_axes:?}", table.len()),
            ));
        }
        let tmax = table.iter().copied().fold(0.0, f64::max);
        let tmin = if table.is_empty() {
            0.0
        } else {
            table.iter().copied().fold(f64::INFINITY, f64::min)
        };
        let umax = per_input.iter().copied().fold(0.0, f64::max);
        let umin = if per_input.is_empty() {
            0.0
        } else {
            per_input.iter().copied().fold(f64::INFINITY, f64::min)
        };
        let up = |v: f64| if v == 0.0 { 0.0 } else { v.next_up() };
        let base_up: Vec<f64> = if per_input.is_empty() {
            vec![constant]
        } else {
            per_input.iter().map(|&p| if constant == 0.0 { p } else { up(constant + p) }).collect()
        };
        let table_up: Vec<f64> =
            table.iter().map(|&t| if t == 0.0 { 0.0 } else { t + 2.0 * f64::EPSILON }).collect();
        let sum_up = |a: f64, b: f64| if a == 0.0 || b == 0.0 { a + b } else { up(a + b) };
        Ok(Self {
            counts: grid.counts().to_vec(),
            constant,
            per_input,
            base_up,
            table_up,
            table_axes,
            table_strides,
            table,
            max: sum_up(sum_up(constant, umax), tmax),
            min: sum_up(sum_up(constant, umin), tmin),
        })
    }

    /// A constant δ.
    pub fn constant(grid: &Grid, delta: f64) -> Result<Self> {
        Self::new(grid, delta, Vec::new(), Vec::new(), Vec::new())
    }

    /// `constant + per_input[input]`, rounded up.
    #[inline]
    fn input_part(&self, input: InputId) -> f64 {
        if self.per_input.is_empty() { self.base_up[0] } else { self.base_up[input.index()] }
    }

    /// `out[k] = conv(δ(first + k, input))`: the multi-index decoded once per run along the
    /// last axis, the run filled from the table (the one loop of `fill` and `fill_f32_up`).
    #[inline(always)]
    fn fill_as<T: Copy>(
        &self,
        input: InputId,
        first: StateId,
        out: &mut [T],
        conv: impl Fn(f64) -> T,
    ) {
        let base = self.input_part(input);
        if self.table.is_empty() {
            out.fill(conv(base));
            return;
        }
        let d = self.counts.len();
        let last = d - 1;
        let last_stride = self.table_strides[last];
        let mut k = 0;
        while k < out.len() {
            // Decode the multi-index of the next cell; then fill a run along the last axis.
            let mut rest = first.index() + k;
            let mut t = 0usize;
            let mut k_last = 0usize;
            for a in (0..d).rev() {
                let i = rest % self.counts[a];
                rest /= self.counts[a];
                t += i * self.table_strides[a];
                if a == last {
                    k_last = i;
                }
            }
            let run = (self.counts[last] - k_last).min(out.len() - k);
            let dst = &mut out[k..k + run];
            if last_stride == 0 {
                dst.fill(conv(base + self.table_up[t]));
            } else if last_stride == 1 {
                for (o, &v) in dst.iter_mut().zip(&self.table_up[t..t + run]) {
                    *o = conv(base + v);
                }
            } else {
                for (r, o) in dst.iter_mut().enumerate() {
                    *o = conv(base + self.table_up[t + r * last_stride]);
                }
            }
            k += run;
        }
    }

    /// The axes of the table.
    pub fn table_axes(&self) -> &[usize] {
        &self.table_axes
    }
}

impl CellDelta for GridCellDelta {
    fn delta(&self, state: StateId, input: InputId) -> f64 {
        let mut rest = state.index();
        let mut t = 0usize;
        for a in (0..self.counts.len()).rev() {
            let k = rest % self.counts[a];
            rest /= self.counts[a];
            t += k * self.table_strides[a];
        }
        self.input_part(input) + if self.table.is_empty() { 0.0 } else { self.table_up[t] }
    }

    fn fill(&self, input: InputId, first: StateId, out: &mut [f64]) {
        self.fill_as(input, first, out, |x| x);
    }

    /// The run of [`CellDelta::fill`] rounded up to f32 in the same pass: every value is
    /// `base + table_up[t]` with both parts in `[0, 1]` (checked in [`GridCellDelta::new`]),
    /// so [`up_non_negative`] is exactly [`gmdp_core::Real::from_f64_up`] on it.
    fn fill_f32_up(&self, input: InputId, first: StateId, out: &mut [f32]) -> bool {
        self.fill_as(input, first, out, up_non_negative);
        true
    }

    fn is_state_independent(&self) -> bool {
        self.table.is_empty()
    }

    /// The axis with this stride (the one of more than one cell, if several share it) is
    /// not one of the table's.
    fn independent_of_stride(&self, stride: usize) -> bool {
        if self.table.is_empty() {
            return true;
        }
        let mut s = 1usize;
        for a in (0..self.counts.len()).rev() {
            if s == stride && self.counts[a] > 1 {
                return self.table_strides[a] == 0;
            }
            s = s.saturating_mul(self.counts[a]);
        }
        false
    }

    fn max(&self) -> f64 {
        self.max
    }

    fn min(&self) -> f64 {
        self.min
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use gmdp_core::AxisBox;
    use proptest::prelude::*;

    proptest! {
        /// `fill` equals the pointwise δ on every run.
        #[test]
        fn fill_matches_pointwise(first in 0usize..120, len in 0usize..120, axes_pick in 0usize..5, u in 0usize..3) {
            let grid = Grid::new(AxisBox::new(vec![0.0; 3], vec![1.0; 3]).unwrap(), vec![4, 5, 6]).unwrap();
            let table_axes: Vec<usize> = match axes_pick { 0 => vec![], 1 => vec![0, 2], 2 => vec![2], 3 => vec![1, 0], _ => vec![0, 1, 2] };
            let size: usize = table_axes.iter().map(|&a| grid.counts()[a]).product::<usize>() * (!table_axes.is_empty()) as usize;
            let table: Vec<f64> = (0..size).map(|i| (i % 13) as f64 / 100.0).collect();
            let d = GridCellDelta::new(&grid, 0.01, vec![0.0, 0.1, 0.2], table_axes.clone(), table).unwrap();
            let len = len.min(120 - first);
            let mut out = vec![0.0; len];
            d.fill(InputId::new(u), StateId::new(first), &mut out);
            for (k, o) in out.iter().enumerate() {
                prop_assert_eq!(*o, d.delta(StateId::new(first + k), InputId::new(u)));
            }
            // A stride the field reports independent: every cell and its neighbour along
            // that axis have the same δ.
            let counts = grid.counts();
            for a in 0..3 {
                let stride: usize = counts[a + 1..].iter().product();
                if d.independent_of_stride(stride) {
                    prop_assert!(!table_axes.contains(&a));
                    for s in 0..120usize {
                        let i = (s / stride) % counts[a];
                        if i + 1 < counts[a] {
                            prop_assert_eq!(
                                d.delta(StateId::new(s), InputId::new(u)).to_bits(),
                                d.delta(StateId::new(s + stride), InputId::new(u)).to_bits()
                            );
                        }
                    }
                } else {
                    prop_assert!(table_axes.contains(&a));
                }
            }
            // The fused f32 route: bit for bit `from_f64_up` of the f64 run.
            let mut up = vec![f32::NAN; len];
            prop_assert!(d.fill_f32_up(InputId::new(u), StateId::new(first), &mut up));
            for (k, (o, u32v)) in out.iter().zip(&up).enumerate() {
                let want = <f32 as gmdp_core::Real>::from_f64_up(*o);
                prop_assert_eq!(u32v.to_bits(), want.to_bits(), "cell {}", first + k);
                prop_assert!(f64::from(*u32v) >= *o);
            }
        }
    }

    /// `(s, e)` with `s = fl(a + b)` and `a + b = s + e` exactly (Knuth's two-sum).
    fn two_sum(a: f64, b: f64) -> (f64, f64) {
        let s = a + b;
        let bb = s - a;
        (s, (a - (s - bb)) + (b - bb))
    }

    proptest! {
        /// The δ a backup subtracts is never below the exact sum of its parts.
        #[test]
        fn delta_is_never_below_the_exact_sum(c in 0.0f64..0.3, p in 0.0f64..0.3, t in 0.0f64..0.3) {
            let grid = Grid::new(AxisBox::new(vec![0.0; 2], vec![1.0; 2]).unwrap(), vec![2, 3]).unwrap();
            let d = GridCellDelta::new(&grid, c, vec![p, 0.0], vec![1], vec![t; 3]).unwrap();
            for u in 0..2 {
                let pu = if u == 0 { p } else { 0.0 };
                let (s1, e1) = two_sum(c, pu);
                let (s2, e2) = two_sum(s1, t);
                let got = d.delta(StateId::new(4), InputId::new(u));
                // got − s2 is exact (Sterbenz: the two are within a factor 2).
                prop_assert!(got - s2 >= e1 + e2, "{c} + {pu} + {t}: {got} < exact");
                let mut out = [0.0; 3];
                d.fill(InputId::new(u), StateId::new(3), &mut out);
                prop_assert!(out.iter().all(|&o| o - s2 >= e1 + e2));
            }
            prop_assert!(d.max() >= c + p + t && d.min() >= 0.0);
        }
    }

    #[test]
    fn rejects_out_of_range_parts() {
        let grid =
            Grid::new(AxisBox::new(vec![0.0; 2], vec![1.0; 2]).unwrap(), vec![2, 2]).unwrap();
        assert!(GridCellDelta::new(&grid, 1.5, vec![], vec![], vec![]).is_err());
        let e = GridCellDelta::new(&grid, 0.0, vec![], vec![1], vec![0.1]).unwrap_err().to_string();
        assert!(e.contains("expected 2"), "{e}");
        let c = GridCellDelta::constant(&grid, 0.15).unwrap();
        assert!(c.is_state_independent() && c.max() == 0.15);
    }
}
