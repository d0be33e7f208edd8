//! Axis-aligned boxes: state, input, parameter and noise-support sets, and output regions.
//!
//! A box is the closed set `[l₁, u₁] × … × [lₙ, uₙ]` with `lᵢ ≤ uᵢ`. Regions of a
//! specification are grown and shrunk by ε per face (the ∞-norm ball, as the reference
//! toolbox does); faces lying on the boundary of a domain may be left alone, because nothing
//! exists beyond the domain to be confused with.

use crate::error::{CoreError, Result, check_dim, check_finite};

/// A closed axis-aligned box `[lower, upper]` in `ℝⁿ` (degenerate axes allowed).
#[derive(Clone, Debug, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct AxisBox {
    lower: Vec<f64>,
    upper: Vec<f64>,
}

/// Which faces of a box are moved by [`AxisBox::grow`] and [`AxisBox::shrink`].
#[derive(Clone, Copy, Debug)]
pub enum Faces<'a> {
    /// Every face moves by ε.
    All,
    /// Faces that lie on the boundary of this domain stay where they are; the others move.
    Interior(&'a AxisBox),
}

impl AxisBox {
    /// The box with the given bounds; `field` names it in errors.
    ///
    /// Rejects non-finite bounds, mismatched lengths, zero dimension and `lower > upper`.
    /// Zero-width axes are accepted (a known parameter is the interval `[θ, θ]`); use
    /// [`AxisBox::require_volume`] where positive width is needed.
    pub fn new_named(field: &'static str, lower: Vec<f64>, upper: Vec<f64>) -> Result<Self> {
        check_dim(field, lower.len(), upper.len())?;
        if lower.is_empty() {
            return Err(CoreError::DimensionMismatch { field, expected: 1, got: 0 });
        }
        check_finite(field, &lower)?;
        check_finite(field, &upper)?;
        for axis in 0..lower.len() {
            if lower[axis] > upper[axis] {
                return Err(CoreError::InvertedBox {
                    field,
                    axis,
                    lower: lower[axis],
                    upper: upper[axis],
                });
            }
        }
        Ok(Self { lower, upper })
    }

    /// [`AxisBox::new_named`] with the field name `"box"`.
    pub fn new(lower: Vec<f64>, upper: Vec<f64>) -> Result<Self> {
        Self::new_named("box", lower, upper)
    }

    /// The box from `(lower, upper)` pairs.
    pub fn from_intervals(field: &'static str, intervals: &[(f64, f64)]) -> Result<Self> {
        Self::new_named(
            field,
            intervals.iter().map(|p| p.0).collect(),
            intervals.iter().map(|p| p.1).collect(),
        )
    }

    /// The degenerate box `{point}`.
    pub fn point(point: &[f64]) -> Result<Self> {
        Self::new_named("point", point.to_vec(), point.to_vec())
    }

    /// Checks that every axis has positive width; `field` names the box in the error.
    pub fn require_volume(&self, field: &'static str) -> Result<()> {
        for axis in 0..self.dim() {
            if self.lower[axis] >= self.upper[axis] {
                return Err(CoreError::EmptyBox {
                    field,
                    axis,
                    lower: self.lower[axis],
                    upper: self.upper[axis],
                });
            }
        }
        Ok(())
    }

    /// Number of axes.
    #[inline]
    pub fn dim(&self) -> usize {
        self.lower.len()
    }

    /// Lower corner.
    #[inline]
    pub fn lower(&self) -> &[f64] {
        &self.lower
    }

    /// Upper corner.
    #[inline]
    pub fn upper(&self) -> &[f64] {
        &self.upper
    }

    /// `(lower, upper)` of one axis.
    #[inline]
    pub fn interval(&self, axis: usize) -> (f64, f64) {
        (self.lower[axis], self.upper[axis])
    }

    /// Width of one axis.
    #[inline]
    pub fn width(&self, axis: usize) -> f64 {
        self.upper[axis] - self.lower[axis]
    }

    /// The centre point.
    pub fn centre(&self) -> Vec<f64> {
        self.lower.iter().zip(&self.upper).map(|(l, u)| 0.5 * (l + u)).collect()
    }

    /// Lebesgue volume.
    pub fn volume(&self) -> f64 {
        (0..self.dim()).map(|a| self.width(a)).product()
    }

    /// Whether the closed box contains `x` (boundaries inclusive).
    ///
    /// # Panics
    /// If `x` has the wrong dimension.
    #[inline]
    pub fn contains(&self, x: &[f64]) -> bool {
        assert_eq!(x.len(), self.dim(), "point dimension");
        x.iter().zip(self.lower.iter().zip(&self.upper)).all(|(v, (l, u))| *l <= *v && *v <= *u)
    }

    /// The first axis on which `x` lies outside, if any.
    pub fn first_violation(&self, x: &[f64]) -> Option<usize> {
        assert_eq!(x.len(), self.dim(), "point dimension");
        (0..self.dim()).find(|&a| !(self.lower[a] <= x[a] && x[a] <= self.upper[a]))
    }

    /// Whether `self ⊆ other`.
    pub fn is_subset_of(&self, other: &AxisBox) -> bool {
        assert_eq!(self.dim(), other.dim(), "box dimension");
        (0..self.dim()).all(|a| other.lower[a] <= self.lower[a] && self.upper[a] <= other.upper[a])
    }

    /// The box grown by `eps[axis]` on each moving face (see [`Faces`]).
    ///
    /// # Panics
    /// If `eps` has the wrong length or a negative entry (caller bug).
    pub fn grow_per_axis(&self, eps: &[f64], faces: Faces<'_>) -> AxisBox {
        assert_eq!(eps.len(), self.dim(), "eps dimension");
        assert!(eps.iter().all(|e| *e >= 0.0), "grow by a negative amount");
        let (lower, upper) = self.moved(eps, faces, 1.0);
        AxisBox { lower, upper }
    }

    /// The box grown by `eps` on each moving face.
    pub fn grow(&self, eps: f64, faces: Faces<'_>) -> AxisBox {
        self.grow_per_axis(&vec![eps; self.dim()], faces)
    }

    /// The box shrunk by `eps[axis]` on each moving face; `None` when nothing is left.
    ///
    /// # Panics
    /// If `eps` has the wrong length or a negative entry (caller bug).
    pub fn shrink_per_axis(&self, eps: &[f64], faces: Faces<'_>) -> Option<AxisBox> {
        assert_eq!(eps.len(), self.dim(), "eps dimension");
        assert!(eps.iter().all(|e| *e >= 0.0), "shrink by a negative amount");
        let (lower, upper) = self.moved(eps, faces, -1.0);
        if lower.iter().zip(&upper).any(|(l, u)| l > u) {
            return None;
        }
        Some(AxisBox { lower, upper })
    }

    /// The box shrunk by `eps` on each moving face; `None` when nothing is left.
    pub fn shrink(&self, eps: f64, faces: Faces<'_>) -> Option<AxisBox> {
        self.shrink_per_axis(&vec![eps; self.dim()], faces)
    }

    fn moved(&self, eps: &[f64], faces: Faces<'_>, sign: f64) -> (Vec<f64>, Vec<f64>) {
        let mut lower = self.lower.clone();
        let mut upper = self.upper.clone();
        for a in 0..self.dim() {
            let (move_low, move_up) = match faces {
                Faces::All => (true, true),
                Faces::Interior(domain) => {
                    assert_eq!(domain.dim(), self.dim(), "domain dimension");
                    (self.lower[a] > domain.lower[a], self.upper[a] < domain.upper[a])
                }
            };
            if move_low {
                lower[a] -= sign * eps[a];
            }
            if move_up {
                upper[a] += sign * eps[a];
            }
        }
        (lower, upper)
    }

    /// `self ∩ other`, `None` when empty.
    pub fn intersection(&self, other: &AxisBox) -> Option<AxisBox> {
        assert_eq!(self.dim(), other.dim(), "box dimension");
        let lower: Vec<f64> = (0..self.dim()).map(|a| self.lower[a].max(other.lower[a])).collect();
        let upper: Vec<f64> = (0..self.dim()).map(|a| self.upper[a].min(other.upper[a])).collect();
        if lower.iter().zip(&upper).any(|(l, u)| l > u) {
            return None;
        }
        Some(AxisBox { lower, upper })
    }

    /// Whether `self` and `other` intersect (closed boxes: touching counts).
    pub fn intersects(&self, other: &AxisBox) -> bool {
        assert_eq!(self.dim(), other.dim(), "box dimension");
        (0..self.dim()).all(|a| self.lower[a] <= other.upper[a] && other.lower[a] <= self.upper[a])
    }

    /// The projection onto the listed axes, in that order.
    ///
    /// # Panics
    /// If an axis is out of range or `axes` is empty.
    pub fn project(&self, axes: &[usize]) -> AxisBox {
        assert!(!axes.is_empty(), "project onto no axes");
        AxisBox {
            lower: axes.iter().map(|&a| self.lower[a]).collect(),
            upper: axes.iter().map(|&a| self.upper[a]).collect(),
        }
    }

    /// The Cartesian product `self × other`.
    pub fn product(&self, other: &AxisBox) -> AxisBox {
        let mut lower = self.lower.clone();
        lower.extend_from_slice(&other.lower);
        let mut upper = self.upper.clone();
        upper.extend_from_slice(&other.upper);
        AxisBox { lower, upper }
    }

    /// The `2ⁿ` corners (fewer when axes are degenerate), in a fixed order.
    pub fn corners(&self) -> Vec<Vec<f64>> {
        let n = self.dim();
        let mut out = Vec::with_capacity(1 << n.min(20));
        for mask in 0u64..(1u64 << n) {
            let mut skip = false;
            let c: Vec<f64> = (0..n)
                .map(|a| {
                    let up = mask >> a & 1 == 1;
                    if up && self.lower[a] == self.upper[a] {
                        skip = true;
                    }
                    if up { self.upper[a] } else { self.lower[a] }
                })
                .collect();
            if !skip {
                out.push(c);
            }
        }
        out
    }

    /// Clamp `x` into the box.
    pub fn clamp(&self, x: &mut [f64]) {
        for a in 0..self.dim() {
            x[a] = x[a].clamp(self.lower[a], self.upper[a]);
        }
    }
}

impl std::fmt::Display for AxisBox {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        for a in 0..self.dim() {
            if a > 0 {
                write!(f, " × ")?;
            }
            write!(f, "[{}, {}]", self.lower[a], self.upper[a])?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn bx(l: &[f64], u: &[f64]) -> AxisBox {
        AxisBox::new(l.to_vec(), u.to_vec()).unwrap()
    }

    #[test]
    fn rejects_bad_boxes() {
        assert!(matches!(
            AxisBox::new(vec![1.0], vec![0.0]),
            Err(CoreError::InvertedBox { axis: 0, .. })
        ));
        assert!(matches!(
            AxisBox::new(vec![f64::NAN], vec![0.0]),
            Err(CoreError::NotFinite { .. })
        ));
        assert!(matches!(
            AxisBox::new(vec![0.0, 0.0], vec![1.0]),
            Err(CoreError::DimensionMismatch { .. })
        ));
        assert!(matches!(
            bx(&[0.0, 1.0], &[1.0, 1.0]).require_volume("X"),
            Err(CoreError::EmptyBox { axis: 1, .. })
        ));
    }

    #[test]
    fn grow_interior_leaves_domain_faces() {
        let domain = bx(&[0.0, 0.0], &[10.0, 10.0]);
        let region = bx(&[0.0, 2.0], &[3.0, 10.0]);
        let g = region.grow(0.5, Faces::Interior(&domain));
        assert_eq!(g, bx(&[0.0, 1.5], &[3.5, 10.0]));
        let s = region.shrink(0.5, Faces::Interior(&domain)).unwrap();
        assert_eq!(s, bx(&[0.0, 2.5], &[2.5, 10.0]));
        let all = region.grow(0.5, Faces::All);
        assert_eq!(all, bx(&[-0.5, 1.5], &[3.5, 10.5]));
        assert!(bx(&[0.0], &[1.0]).shrink(0.6, Faces::All).is_none());
    }

    #[test]
    fn intersection_projection_corners() {
        let a = bx(&[0.0, 0.0], &[2.0, 2.0]);
        let b = bx(&[1.0, -1.0], &[3.0, 1.0]);
        assert_eq!(a.intersection(&b), Some(bx(&[1.0, 0.0], &[2.0, 1.0])));
        assert!(a.intersection(&bx(&[5.0, 5.0], &[6.0, 6.0])).is_none());
        assert_eq!(a.project(&[1]), bx(&[0.0], &[2.0]));
        assert_eq!(a.corners().len(), 4);
        assert_eq!(bx(&[0.0, 1.0], &[1.0, 1.0]).corners().len(), 2);
        assert!(a.contains(&[2.0, 0.0]));
        assert!(!a.contains(&[2.0001, 0.0]));
        assert_eq!(a.first_violation(&[1.0, 3.0]), Some(1));
    }

    fn arb_box() -> impl Strategy<Value = AxisBox> {
        (1usize..5).prop_flat_map(|n| {
            (
                proptest::collection::vec(-100.0f64..100.0, n),
                proptest::collection::vec(0.0f64..50.0, n),
            )
                .prop_map(|(l, w)| {
                    let u = l.iter().zip(&w).map(|(a, b)| a + b).collect();
                    AxisBox::new(l, u).unwrap()
                })
        })
    }

    proptest! {
        /// Growing by ε then shrinking by ε gives the box back (up to rounding).
        #[test]
        fn grow_then_shrink_is_identity(b in arb_box(), eps in 0.0f64..10.0) {
            let back = b.grow(eps, Faces::All).shrink(eps, Faces::All).unwrap();
            for a in 0..b.dim() {
                let scale = 1.0 + b.lower()[a].abs().max(b.upper()[a].abs()) + eps;
                prop_assert!((back.lower()[a] - b.lower()[a]).abs() <= 4.0 * f64::EPSILON * scale);
                prop_assert!((back.upper()[a] - b.upper()[a]).abs() <= 4.0 * f64::EPSILON * scale);
            }
        }

        /// The same with domain faces left alone.
        #[test]
        fn grow_then_shrink_interior_is_identity(b in arb_box(), eps in 0.0f64..1.0) {
            let domain = b.grow(3.0, Faces::All);
            // A region touching the domain on its lower faces.
            let region = AxisBox::new(domain.lower().to_vec(), b.upper().to_vec()).unwrap();
            let back = region
                .grow(eps, Faces::Interior(&domain))
                .shrink(eps, Faces::Interior(&domain))
                .unwrap();
            for a in 0..b.dim() {
                prop_assert_eq!(back.lower()[a], region.lower()[a]);
                let scale = 1.0 + region.upper()[a].abs() + eps;
                prop_assert!((back.upper()[a] - region.upper()[a]).abs() <= 4.0 * f64::EPSILON * scale);
            }
        }

        /// A grown box contains the original; a shrunk one is contained in it.
        #[test]
        fn grow_contains_shrink_contained(b in arb_box(), eps in 0.0f64..10.0) {
            prop_assert!(b.is_subset_of(&b.grow(eps, Faces::All)));
            if let Some(s) = b.shrink(eps, Faces::All) {
                prop_assert!(s.is_subset_of(&b));
            }
        }
    }
}
