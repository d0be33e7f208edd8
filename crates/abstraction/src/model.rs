//! Gridded models with per-axis structure: what the tensor-structured operators run on.
//!
//! The nominal successor of a cell centre `x̂` under input `û` is, per axis `i`,
//!
//! `mean_i(x̂, û) = a_ii x̂_i + a_ip x̂_p + b_i · û + c_i`
//!
//! with at most one *parent* axis `p < i`, and the noise is additive, Gaussian and diagonal
//! with standard deviation `σ_i` per axis. The kernel then factorises per axis:
//! `P(x̂' | x̂, û) = Πᵢ kᵢ(x̂'_i | mean_i(x̂, û))`. The case study's lower-triangular proxy
//! (`s⁺ = s + τ v`) has exactly this form.

use nalgebra::{DMatrix, DVector};

use crate::error::{AbstractionError, Result, invalid};
use crate::grid::{Grid, InputGrid};

/// The one-step mean and noise of one axis.
#[derive(Clone, Debug, PartialEq)]
pub struct AxisDynamics {
    /// `a_ii`.
    pub self_coeff: f64,
    /// `(p, a_ip)` with `p < i`, when the axis is driven by one other axis.
    pub parent: Option<(usize, f64)>,
    /// `b_i`, the row of the input matrix (length = input dimension).
    pub input_coeffs: Vec<f64>,
    /// `c_i`.
    pub offset: f64,
    /// σ_i, the noise standard deviation on this axis (not a variance).
    pub std_dev: f64,
}

/// A grid, a finite input set and per-axis dynamics (validated).
#[derive(Clone, Debug, PartialEq)]
pub struct FactoredModel {
    grid: Grid,
    inputs: InputGrid,
    axes: Vec<AxisDynamics>,
    /// `b_i · û` for every axis and input, `[axis][input]`.
    input_terms: Vec<Vec<f64>>,
}

impl FactoredModel {
    /// Validates the per-axis description against the grid and inputs.
    pub fn new(grid: Grid, inputs: InputGrid, axes: Vec<AxisDynamics>) -> Result<Self> {
        if axes.len() != grid.dim() {
            return Err(invalid(
                "axis dynamics",
                format!("{} axes for a {}-dimensional grid", axes.len(), grid.dim()),
            ));
        }
        for (i, ax) in axes.iter().enumerate() {
            if !(ax.std_dev > 0.0) || !ax.std_dev.is_finite() {
                return Err(invalid("std_dev", format!("axis {i}: σ = {} is not > 0", ax.std_dev)));
            }
            if !ax.self_coeff.is_finite() || !ax.offset.is_finite() {
                return Err(invalid("axis dynamics", format!("axis {i}: coefficients not finite")));
            }
            if ax.input_coeffs.len() != inputs.dim() {
                return Err(invalid(
                    "input_coeffs",
                    format!(
                        "axis {i}: {} input coefficients for {}-dimensional inputs",
                        ax.input_coeffs.len(),
                        inputs.dim()
                    ),
                ));
            }
            if let Some((p, a)) = ax.parent {
                if p >= i {
                    return Err(AbstractionError::Structure {
                        reason: format!(
                            "axis {i} depends on axis {p}: parents must have a lower index"
                        ),
                    });
                }
                if !a.is_finite() {
                    return Err(invalid(
                        "axis dynamics",
                        format!("axis {i}: parent coefficient {a}"),
                    ));
                }
            }
        }
        let input_terms = axes
            .iter()
            .map(|ax| {
                inputs
                    .points()
                    .iter()
                    .map(|u| ax.input_coeffs.iter().zip(u).map(|(b, v)| b * v).sum())
                    .collect()
            })
            .collect();
        Ok(Self { grid, inputs, axes, input_terms })
    }

    /// Extracts the per-axis structure from `x⁺ = A x + B u + c + w`, `w ~ N(0, diag(σ²))`.
    ///
    /// Row `i` of `A` may hold `a_ii` and at most one other non-zero entry `a_ip` with `p < i`;
    /// anything else is a [`AbstractionError::Structure`] error naming the row.
    pub fn from_linear(
        grid: Grid,
        inputs: InputGrid,
        a: &DMatrix<f64>,
        b: &DMatrix<f64>,
        offset: Option<&DVector<f64>>,
        std_devs: &[f64],
    ) -> Result<Self> {
        let n = grid.dim();
        if a.nrows() != n || a.ncols() != n {
            return Err(invalid(
                "A",
                format!("{}×{} for a {n}-dimensional grid", a.nrows(), a.ncols()),
            ));
        }
        if b.nrows() != n || b.ncols() != inputs.dim() {
            return Err(invalid(
                "B",
                format!("{}×{}, expected {n}×{}", b.nrows(), b.ncols(), inputs.dim()),
            ));
        }
        if std_devs.len() != n {
            return Err(invalid("std_devs", format!("{} entries, expected {n}", std_devs.len())));
        }
        let mut axes = Vec::with_capacity(n);
        for i in 0..n {
            let others: Vec<usize> = (0..n).filter(|&j| j != i && a[(i, j)] != 0.0).collect();
            let parent = match others.as_slice() {
                [] => None,
                [p] if *p < i => Some((*p, a[(i, *p)])),
                _ => {
                    return Err(AbstractionError::Structure {
                        reason: format!(
                            "row {i} of A couples axis {i} to axes {others:?}; the factored operators \
                             allow at most one coupling, to a lower-indexed axis (use the sparse operator)"
                        ),
                    });
                }
            };
            axes.push(AxisDynamics {
                self_coeff: a[(i, i)],
                parent,
                input_coeffs: (0..inputs.dim()).map(|k| b[(i, k)]).collect(),
                offset: offset.map_or(0.0, |c| c[i]),
                std_dev: std_devs[i],
            });
        }
        Self::new(grid, inputs, axes)
    }

    /// The grid.
    pub fn grid(&self) -> &Grid {
        &self.grid
    }

    /// The inputs.
    pub fn inputs(&self) -> &InputGrid {
        &self.inputs
    }

    /// The per-axis dynamics.
    pub fn axes(&self) -> &[AxisDynamics] {
        &self.axes
    }

    /// Number of inputs.
    pub fn n_inputs(&self) -> usize {
        self.inputs.len()
    }

    /// Whether the mean of `axis` depends on the input.
    pub fn is_input_dependent(&self, axis: usize) -> bool {
        let t = &self.input_terms[axis];
        t.iter().any(|v| *v != t[0])
    }

    /// `b_i · û` of `axis` at input index `input`.
    #[inline]
    pub fn input_term(&self, axis: usize, input: usize) -> f64 {
        self.input_terms[axis][input]
    }

    /// `mean_i` for the source cell index `k` on `axis`, parent cell index `kp` (ignored
    /// without parent) and input index `input`, evaluated at the cell centres.
    #[inline]
    pub fn axis_mean(&self, axis: usize, k: usize, kp: usize, input: usize) -> f64 {
        let ax = &self.axes[axis];
        let mut m = ax.self_coeff * self.grid.axis_centre(axis, k) + ax.offset;
        if let Some((p, a)) = ax.parent {
            m += a * self.grid.axis_centre(p, kp);
        }
        m + self.input_terms[axis][input]
    }

    /// The full mean `f(x̂, û)` at a cell centre (for checks and Monte Carlo).
    pub fn mean(&self, multi: &[usize], input: usize, out: &mut [f64]) {
        for i in 0..self.grid.dim() {
            let kp = self.axes[i].parent.map_or(0, |(p, _)| multi[p]);
            out[i] = self.axis_mean(i, multi[i], kp, input);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use gmdp_core::AxisBox;

    #[test]
    fn from_linear_reads_lower_triangular_structure() {
        let grid =
            Grid::new(AxisBox::new(vec![0.0; 2], vec![1.0; 2]).unwrap(), vec![4, 5]).unwrap();
        let inputs = InputGrid::from_points(1, vec![vec![-1.0], vec![1.0]]).unwrap();
        let a = DMatrix::from_row_slice(2, 2, &[0.8, 0.0, 0.5, 1.0]);
        let b = DMatrix::from_row_slice(2, 1, &[0.5, 0.0]);
        let m = FactoredModel::from_linear(grid.clone(), inputs.clone(), &a, &b, None, &[0.1, 0.2])
            .unwrap();
        assert_eq!(m.axes()[1].parent, Some((0, 0.5)));
        assert!(m.is_input_dependent(0) && !m.is_input_dependent(1));
        let mut out = [0.0; 2];
        m.mean(&[1, 2], 1, &mut out);
        assert!((out[0] - (0.8 * 0.375 + 0.5)).abs() < 1e-15);
        assert!((out[1] - (0.5 + 0.5 * 0.375)).abs() < 1e-15);
        let upper = DMatrix::from_row_slice(2, 2, &[0.8, 0.1, 0.0, 1.0]);
        let e =
            FactoredModel::from_linear(grid, inputs, &upper, &b, None, &[0.1, 0.2]).unwrap_err();
        assert!(e.to_string().contains("row 0"), "{e}");
    }
}
