//! Uniform axis-aligned grids over state boxes, gridded inputs, and cell index ↔ centre maps.
//!
//! A grid over the box `[l₁, u₁] × … × [lₙ, uₙ]` with `nᵢ` cells per axis has widths
//! `hᵢ = (uᵢ − lᵢ)/nᵢ`, cell `k` of axis `i` is the half-open interval
//! `[lᵢ + k hᵢ, lᵢ + (k+1) hᵢ)` and its centre (representative) is `lᵢ + (k + ½) hᵢ`
//! (as in the reference toolbox; a point on the upper face of the box is outside).
//! Cells are numbered row-major, the last axis fastest:
//! `index = ((i₀ n₁ + i₁) n₂ + i₂) … + i_{n−1}`.
//!
//! Mass that leaves the grid is not renormalised: operators lose it, and a backup values it
//! at `w_outside` (0 for a lower bound, so it counts as failure).

use gmdp_core::{AxisBox, CellLocator, InputId, StateId};

use crate::error::{Result, invalid};

/// What a grid is made from: a box and per-axis cell counts (validated by [`GridSpec::check`]).
#[derive(Clone, Debug, PartialEq)]
pub struct GridSpec {
    /// The gridded box (every axis of positive width).
    pub domain: AxisBox,
    /// Cells per axis.
    pub counts: Vec<usize>,
}

impl GridSpec {
    /// The spec with cells no wider than `max_widths[i]` on axis `i` (`nᵢ = ⌈(uᵢ − lᵢ)/wᵢ⌉`).
    pub fn from_max_widths(domain: AxisBox, max_widths: &[f64]) -> Result<Self> {
        if max_widths.len() != domain.dim() {
            return Err(invalid(
                "cell widths",
                format!("{} widths for a {}-dimensional box", max_widths.len(), domain.dim()),
            ));
        }
        let mut counts = Vec::with_capacity(domain.dim());
        for (axis, &w) in max_widths.iter().enumerate() {
            if !(w > 0.0) || !w.is_finite() {
                return Err(invalid("cell widths", format!("axis {axis}: width {w} is not > 0")));
            }
            let n = (domain.width(axis) / w).ceil().max(1.0);
            if n > u32::MAX as f64 {
                return Err(invalid("cell widths", format!("axis {axis}: {n} cells")));
            }
            counts.push(n as usize);
        }
        Ok(Self { domain, counts })
    }

    /// Validates the spec: positive widths, counts ≥ 1, at most `u32::MAX` cells in total.
    pub fn check(&self) -> Result<Grid> {
        let d = self.domain.dim();
        if self.counts.len() != d {
            return Err(invalid(
                "cells",
                format!("{} per-axis counts for a {d}-dimensional state space", self.counts.len()),
            ));
        }
        self.domain.require_volume("grid domain")?;
        let mut total: u128 = 1;
        for (axis, &n) in self.counts.iter().enumerate() {
            if n == 0 {
                return Err(invalid("cells", format!("axis {axis} has 0 cells")));
            }
            total *= n as u128;
        }
        if total > u32::MAX as u128 {
            return Err(invalid(
                "cells",
                format!("{total} cells in total exceed the 2^32 − 1 addressable by StateId"),
            ));
        }
        let widths: Vec<f64> =
            (0..d).map(|a| self.domain.width(a) / self.counts[a] as f64).collect();
        let mut strides = vec![1usize; d];
        for a in (0..d.saturating_sub(1)).rev() {
            strides[a] = strides[a + 1] * self.counts[a + 1];
        }
        Ok(Grid {
            domain: self.domain.clone(),
            counts: self.counts.clone(),
            widths,
            strides,
            n_cells: total as usize,
        })
    }
}

/// A validated uniform grid (see the module docs for the numbering).
#[derive(Clone, Debug, PartialEq)]
pub struct Grid {
    domain: AxisBox,
    counts: Vec<usize>,
    widths: Vec<f64>,
    strides: Vec<usize>,
    n_cells: usize,
}

impl Grid {
    /// Shorthand for `GridSpec { domain, counts }.check()`.
    pub fn new(domain: AxisBox, counts: Vec<usize>) -> Result<Self> {
        GridSpec { domain, counts }.check()
    }

    /// Number of axes.
    pub fn dim(&self) -> usize {
        self.counts.len()
    }

    /// The gridded box.
    pub fn domain(&self) -> &AxisBox {
        &self.domain
    }

    /// Cells per axis.
    pub fn counts(&self) -> &[usize] {
        &self.counts
    }

    /// Cell widths `hᵢ`.
    pub fn widths(&self) -> &[f64] {
        &self.widths
    }

    /// Row-major strides (last axis 1).
    pub fn strides(&self) -> &[usize] {
        &self.strides
    }

    /// Total number of cells.
    pub fn n_cells(&self) -> usize {
        self.n_cells
    }

    /// Lower edge of cell `k` on `axis`, `lᵢ + k hᵢ` (k may lie outside `[0, nᵢ]`).
    #[inline]
    pub fn axis_edge(&self, axis: usize, k: i64) -> f64 {
        let (lo, hi) = self.domain.interval(axis);
        let n = self.counts[axis] as f64;
        // Interpolate between the faces so that edge nᵢ is exactly the upper face.
        lo + (hi - lo) * (k as f64 / n)
    }

    /// Centre of cell `k` on `axis`, `lᵢ + (k + ½) hᵢ`.
    #[inline]
    pub fn axis_centre(&self, axis: usize, k: usize) -> f64 {
        let (lo, hi) = self.domain.interval(axis);
        lo + (hi - lo) * ((k as f64 + 0.5) / self.counts[axis] as f64)
    }

    /// The lattice index `⌊(x − lᵢ)/hᵢ⌋` of `x` on `axis` (not clamped to the grid).
    #[inline]
    pub fn axis_lattice_index(&self, axis: usize, x: f64) -> i64 {
        let (lo, hi) = self.domain.interval(axis);
        let t = (x - lo) / (hi - lo) * self.counts[axis] as f64;
        if t.is_nan() {
            return i64::MIN;
        }
        t.floor().clamp(i64::MIN as f64 / 2.0, i64::MAX as f64 / 2.0) as i64
    }

    /// The cell index on `axis` containing `x`, if `x` lies in `[lᵢ, uᵢ)`.
    #[inline]
    pub fn axis_index_of(&self, axis: usize, x: f64) -> Option<usize> {
        let k = self.axis_lattice_index(axis, x);
        if k >= 0 && (k as usize) < self.counts[axis] { Some(k as usize) } else { None }
    }

    /// The flat id of a multi-index.
    ///
    /// # Panics
    /// If the multi-index has the wrong length or an entry out of range (caller bug).
    pub fn cell_id(&self, multi: &[usize]) -> StateId {
        assert_eq!(multi.len(), self.dim(), "multi-index dimension");
        let mut idx = 0usize;
        for (a, &k) in multi.iter().enumerate() {
            assert!(k < self.counts[a], "index {k} out of range on axis {a}");
            idx += k * self.strides[a];
        }
        StateId::new(idx)
    }

    /// Writes the multi-index of `cell` into `out`.
    pub fn multi_index(&self, cell: StateId, out: &mut [usize]) {
        assert_eq!(out.len(), self.dim(), "multi-index dimension");
        let mut rest = cell.index();
        assert!(rest < self.n_cells, "cell {rest} out of range");
        for a in 0..self.dim() {
            out[a] = rest / self.strides[a];
            rest %= self.strides[a];
        }
    }

    /// The box of `cell`.
    pub fn cell_box(&self, cell: StateId) -> AxisBox {
        let mut m = vec![0; self.dim()];
        self.multi_index(cell, &mut m);
        let lower: Vec<f64> = (0..self.dim()).map(|a| self.axis_edge(a, m[a] as i64)).collect();
        let upper: Vec<f64> = (0..self.dim()).map(|a| self.axis_edge(a, m[a] as i64 + 1)).collect();
        AxisBox::new(lower, upper).expect("cell boxes are valid")
    }

    /// The centres of all cells of one axis.
    pub fn axis_centres(&self, axis: usize) -> Vec<f64> {
        (0..self.counts[axis]).map(|k| self.axis_centre(axis, k)).collect()
    }
}

impl CellLocator for Grid {
    fn dim(&self) -> usize {
        self.counts.len()
    }

    fn n_cells(&self) -> usize {
        self.n_cells
    }

    fn containing_cell(&self, point: &[f64]) -> Option<StateId> {
        assert_eq!(point.len(), self.dim(), "point dimension");
        let mut idx = 0usize;
        for (a, &x) in point.iter().enumerate() {
            idx += self.axis_index_of(a, x)? * self.strides[a];
        }
        Some(StateId::new(idx))
    }

    fn cell_centre(&self, cell: StateId, out: &mut [f64]) {
        let mut m = vec![0; self.dim()];
        self.multi_index(cell, &mut m);
        for a in 0..self.dim() {
            out[a] = self.axis_centre(a, m[a]);
        }
    }

    fn cells_with_centre_in_box(&self, point: &[f64], half_widths: &[f64], out: &mut Vec<StateId>) {
        let d = self.dim();
        assert_eq!(point.len(), d, "point dimension");
        assert_eq!(half_widths.len(), d, "half-width dimension");
        // Per axis the index range whose centres lie within the half-width.
        let mut ranges = Vec::with_capacity(d);
        for a in 0..d {
            let (lo, hi) = (point[a] - half_widths[a], point[a] + half_widths[a]);
            let first = (0..self.counts[a]).find(|&k| self.axis_centre(a, k) >= lo);
            let last = (0..self.counts[a]).rev().find(|&k| self.axis_centre(a, k) <= hi);
            match (first, last) {
                (Some(f), Some(l)) if f <= l => ranges.push((f, l)),
                _ => return,
            }
        }
        let mut m: Vec<usize> = ranges.iter().map(|r| r.0).collect();
        loop {
            out.push(self.cell_id(&m));
            let mut a = d;
            loop {
                if a == 0 {
                    return;
                }
                a -= 1;
                if m[a] < ranges[a].1 {
                    m[a] += 1;
                    break;
                }
                m[a] = ranges[a].0;
            }
        }
    }
}

/// The finite input set: points of the input box, each axis gridded with endpoints included.
#[derive(Clone, Debug, PartialEq)]
pub struct InputGrid {
    dim: usize,
    points: Vec<Vec<f64>>,
}

impl InputGrid {
    /// `counts[i]` points per axis of `space`, endpoints included (`linspace`; a count of 1
    /// takes the midpoint); points in row-major order, the last axis fastest.
    pub fn linspace(space: &AxisBox, counts: &[usize]) -> Result<Self> {
        if counts.len() != space.dim() {
            return Err(invalid(
                "input counts",
                format!("{} counts for a {}-dimensional input space", counts.len(), space.dim()),
            ));
        }
        let axes: Vec<Vec<f64>> = counts
            .iter()
            .enumerate()
            .map(|(a, &n)| {
                let (lo, hi) = space.interval(a);
                match n {
                    0 => Vec::new(),
                    1 => vec![0.5 * (lo + hi)],
                    _ => (0..n).map(|k| lo + (hi - lo) * k as f64 / (n - 1) as f64).collect(),
                }
            })
            .collect();
        if axes.iter().any(|v| v.is_empty()) {
            return Err(invalid("input counts", "every input axis needs at least one point"));
        }
        let mut points = vec![Vec::new()];
        for axis in &axes {
            let mut next = Vec::with_capacity(points.len() * axis.len());
            for p in &points {
                for &v in axis {
                    let mut q = p.clone();
                    q.push(v);
                    next.push(q);
                }
            }
            points = next;
        }
        Self::from_points(space.dim(), points)
    }

    /// An explicit list of input points of dimension `dim` (0 for autonomous models: then give
    /// one empty point).
    pub fn from_points(dim: usize, points: Vec<Vec<f64>>) -> Result<Self> {
        if points.is_empty() {
            return Err(invalid("inputs", "at least one input point is needed"));
        }
        if points.len() > gmdp_core::ArgmaxIndex::MAX as usize + 1 {
            return Err(invalid("inputs", format!("{} points exceed 65536", points.len())));
        }
        for (k, p) in points.iter().enumerate() {
            if p.len() != dim {
                return Err(invalid(
                    "inputs",
                    format!("point {k} has dimension {}, expected {dim}", p.len()),
                ));
            }
            if p.iter().any(|v| !v.is_finite()) {
                return Err(invalid("inputs", format!("point {k} is not finite: {p:?}")));
            }
        }
        Ok(Self { dim, points })
    }

    /// Dimension of an input point.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Number of inputs.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// Whether there are no inputs (never true for a validated grid).
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// The point of `input`.
    pub fn point(&self, input: InputId) -> &[f64] {
        &self.points[input.index()]
    }

    /// All points.
    pub fn points(&self) -> &[Vec<f64>] {
        &self.points
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn grid() -> Grid {
        Grid::new(AxisBox::new(vec![0.0, -1.0, 2.0], vec![3.0, 1.0, 5.5]).unwrap(), vec![4, 3, 7])
            .unwrap()
    }

    #[test]
    fn numbering_round_trips_and_matches_row_major() {
        let g = grid();
        assert_eq!(g.n_cells(), 84);
        assert_eq!(g.strides(), &[21, 7, 1]);
        let mut m = [0; 3];
        for s in 0..g.n_cells() {
            g.multi_index(StateId::new(s), &mut m);
            assert_eq!(g.cell_id(&m).index(), s);
            assert_eq!(s, (m[0] * 3 + m[1]) * 7 + m[2]);
            let mut c = [0.0; 3];
            g.cell_centre(StateId::new(s), &mut c);
            assert_eq!(g.containing_cell(&c), Some(StateId::new(s)));
            assert!(g.cell_box(StateId::new(s)).contains(&c));
        }
        // The upper face is outside, the lower face inside.
        assert_eq!(g.containing_cell(&[3.0, 0.0, 3.0]), None);
        assert!(g.containing_cell(&[0.0, -1.0, 2.0]).is_some());
        assert_eq!(g.axis_lattice_index(0, -0.1), -1);
        assert_eq!(g.axis_lattice_index(0, 3.76), 5);
    }

    #[test]
    fn bad_specs_are_rejected_with_the_field() {
        let b = AxisBox::new(vec![0.0, 0.0], vec![1.0, 1.0]).unwrap();
        let e = Grid::new(b.clone(), vec![3]).unwrap_err().to_string();
        assert!(e.contains("cells") && e.contains("1 per-axis"), "{e}");
        let e = Grid::new(b.clone(), vec![3, 0]).unwrap_err().to_string();
        assert!(e.contains("axis 1 has 0 cells"), "{e}");
        let e = Grid::new(b.clone(), vec![70_000, 70_000]).unwrap_err().to_string();
        assert!(e.contains("4900000000"), "{e}");
        let flat = AxisBox::new(vec![0.0, 0.0], vec![1.0, 0.0]).unwrap();
        assert!(Grid::new(flat, vec![2, 2]).is_err());
        let spec = GridSpec::from_max_widths(b, &[0.3, 0.5]).unwrap();
        assert_eq!(spec.counts, vec![4, 2]);
    }

    #[test]
    fn inputs_include_endpoints() {
        let u = AxisBox::new(vec![-5.0], vec![5.0]).unwrap();
        let g = InputGrid::linspace(&u, &[5]).unwrap();
        assert_eq!(g.points(), &[vec![-5.0], vec![-2.5], vec![0.0], vec![2.5], vec![5.0]]);
        let u2 = AxisBox::new(vec![-1.0, 0.0], vec![1.0, 2.0]).unwrap();
        let g2 = InputGrid::linspace(&u2, &[3, 1]).unwrap();
        assert_eq!(g2.points(), &[vec![-1.0, 1.0], vec![0.0, 1.0], vec![1.0, 1.0]]);
        assert!(InputGrid::linspace(&u, &[0]).is_err());
    }

    #[test]
    fn centre_box_query() {
        let g = grid();
        let mut out = Vec::new();
        g.cells_with_centre_in_box(&[1.5, 0.0, 3.75], &[0.4, 0.01, 0.3], &mut out);
        // Axis 0 centres 0.375, 1.125, 1.875, 2.625 → 1.125 and 1.875; axis 1 centre 0; axis 2
        // centres 2.25 + 0.5 k → 3.75 only.
        assert_eq!(out.len(), 2);
        for s in &out {
            let mut c = [0.0; 3];
            g.cell_centre(*s, &mut c);
            assert!((c[0] - 1.5).abs() <= 0.4 && c[1].abs() <= 0.01 && (c[2] - 3.75).abs() <= 0.3);
        }
    }

    proptest! {
        /// Every point of the box lies in exactly the cell whose box contains it.
        #[test]
        fn containing_cell_contains(x in 0.0f64..3.0, y in -1.0f64..1.0, z in 2.0f64..5.5) {
            let g = grid();
            let s = g.containing_cell(&[x, y, z]).unwrap();
            prop_assert!(g.cell_box(s).contains(&[x, y, z]));
        }
    }
}
