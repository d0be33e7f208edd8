//! Coordinate selections `x ↦ x[axes]`: the maps P, F and ×_a, ×_b of the paper.
//!
//! The case study's maps are all selections (`P = [0₂ₓ₃, I₂, 0₂ₓ₁]`, `F = [0₂ₓ₁, I₂]`), and
//! selections keep boxes boxes, so initial sets and state spaces compare exactly.

use gmdp_core::AxisBox;
use nalgebra::DMatrix;

use crate::error::{RelationError, Result};

/// The linear map `x ↦ (x[a₀], …, x[a_{k−1}])` from `ℝⁿ` to `ℝᵏ` (distinct axes).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Projection {
    source_dim: usize,
    axes: Vec<usize>,
}

impl Projection {
    /// The selection of `axes` (distinct, each `< source_dim`); `field` names it in errors.
    pub fn new(field: &'static str, source_dim: usize, axes: Vec<usize>) -> Result<Self> {
        for (k, &a) in axes.iter().enumerate() {
            if a >= source_dim {
                return Err(RelationError::NotASelection {
                    field,
                    reason: format!("axis {a} is out of range for dimension {source_dim}"),
                });
            }
            if axes[..k].contains(&a) {
                return Err(RelationError::NotASelection {
                    field,
                    reason: format!("axis {a} is selected twice"),
                });
            }
        }
        Ok(Self { source_dim, axes })
    }

    /// The identity on `ℝⁿ`.
    pub fn identity(n: usize) -> Self {
        Self { source_dim: n, axes: (0..n).collect() }
    }

    /// The selection a 0/1 matrix with one unit entry per row represents.
    pub fn from_matrix(field: &'static str, m: &DMatrix<f64>) -> Result<Self> {
        let mut axes = Vec::with_capacity(m.nrows());
        for r in 0..m.nrows() {
            let ones: Vec<usize> = (0..m.ncols()).filter(|&c| m[(r, c)] != 0.0).collect();
            if ones.len() != 1 || m[(r, ones[0])] != 1.0 {
                return Err(RelationError::NotASelection {
                    field,
                    reason: format!("row {r} is not a unit row vector"),
                });
            }
            axes.push(ones[0]);
        }
        Self::new(field, m.ncols(), axes)
    }

    /// The block-diagonal map `(x, y) ↦ (self(x), other(y))`.
    pub fn block_diag(&self, other: &Projection) -> Projection {
        let mut axes = self.axes.clone();
        axes.extend(other.axes.iter().map(|a| a + self.source_dim));
        Projection { source_dim: self.source_dim + other.source_dim, axes }
    }

    /// Dimension of the argument.
    pub fn source_dim(&self) -> usize {
        self.source_dim
    }

    /// Dimension of the image.
    pub fn target_dim(&self) -> usize {
        self.axes.len()
    }

    /// The selected axes, in order.
    pub fn axes(&self) -> &[usize] {
        &self.axes
    }

    /// The axes not selected, in increasing order.
    pub fn complement(&self) -> Vec<usize> {
        (0..self.source_dim).filter(|a| !self.axes.contains(a)).collect()
    }

    /// Whether this is the identity.
    pub fn is_identity(&self) -> bool {
        self.axes.len() == self.source_dim && self.axes.iter().enumerate().all(|(k, &a)| k == a)
    }

    /// `x[axes]`.
    ///
    /// # Panics
    /// If `x` has the wrong dimension.
    pub fn apply(&self, x: &[f64]) -> Vec<f64> {
        assert_eq!(x.len(), self.source_dim, "projection argument dimension");
        self.axes.iter().map(|&a| x[a]).collect()
    }

    /// The image of a box (again a box).
    pub fn apply_box(&self, b: &AxisBox) -> AxisBox {
        assert_eq!(b.dim(), self.source_dim, "projection argument dimension");
        b.project(&self.axes)
    }

    /// The matrix of the map.
    pub fn matrix(&self) -> DMatrix<f64> {
        let mut m = DMatrix::zeros(self.axes.len(), self.source_dim);
        for (r, &a) in self.axes.iter().enumerate() {
            m[(r, a)] = 1.0;
        }
        m
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn selections_round_trip_and_compose() {
        let p = Projection::new("P", 6, vec![3, 4]).unwrap();
        assert_eq!(Projection::from_matrix("P", &p.matrix()).unwrap(), p);
        assert_eq!(p.apply(&[0.0, 1.0, 2.0, 3.0, 4.0, 5.0]), vec![3.0, 4.0]);
        assert_eq!(p.complement(), vec![0, 1, 2, 5]);
        let f = Projection::new("F", 3, vec![1, 2]).unwrap();
        let fp = f.block_diag(&p);
        assert_eq!(fp.axes(), &[1, 2, 6, 7]);
        assert!(Projection::new("P", 2, vec![0, 0]).is_err());
        assert!(Projection::new("P", 2, vec![2]).is_err());
        assert!(Projection::from_matrix("M", &DMatrix::from_row_slice(1, 2, &[1.0, 1.0])).is_err());
        assert!(Projection::identity(3).is_identity() && !f.is_identity());
    }
}
