//! The ε-ball of a relation `{(x̂, z) : ‖z − x̂‖_D ≤ ε}` around a point: the set of abstract
//! cells related to a concrete point (its Euclidean form, or the ellipsoid of a weight `D`),
//! with the bounding box that cell lookups enumerate.
//!
//! It lives in the vocabulary crate so that the crate that computes a relation (`abstraction`:
//! `GriddingRelation::ball`) and the crate that uses it to choose cells (`synth`) share it.

use nalgebra::DMatrix;

/// The ε-ball of the relation in the abstract space: `{z : ‖z‖ ≤ ε}` for the Euclidean norm,
/// or `{z : zᵀ D z ≤ ε²}` for a weight matrix `D`.
#[derive(Clone, Debug, PartialEq)]
pub struct EpsBall {
    epsilon: f64,
    weight: Option<Vec<f64>>,
    half_widths: Vec<f64>,
}

impl EpsBall {
    /// The Euclidean ball of radius `epsilon` in `dim` dimensions.
    ///
    /// # Panics
    /// If `epsilon` is negative or not finite (caller bug: validated at the input).
    pub fn euclidean(dim: usize, epsilon: f64) -> Self {
        assert!(epsilon >= 0.0 && epsilon.is_finite(), "ε must be finite and ≥ 0");
        Self { epsilon, weight: None, half_widths: vec![epsilon; dim] }
    }

    /// The ellipsoid `zᵀ D z ≤ ε²` with `D` row-major `dim × dim` (positive definite) and the
    /// half widths of its bounding box, `ε √((D⁻¹)_ii)` (the caller computes them).
    ///
    /// # Panics
    /// If the sizes disagree or ε is negative.
    pub fn weighted(weight: Vec<f64>, half_widths: Vec<f64>, epsilon: f64) -> Self {
        let dim = half_widths.len();
        assert_eq!(weight.len(), dim * dim, "D must be dim × dim");
        assert!(epsilon >= 0.0 && epsilon.is_finite(), "ε must be finite and ≥ 0");
        Self { epsilon, weight: Some(weight), half_widths }
    }

    /// The ellipsoid `zᵀ D z ≤ ε²` of a positive definite `D` (`n × n`), with the half widths
    /// of its bounding box `ε √((D⁻¹)_ii)` computed here; `None` when `D` is not square or
    /// not invertible.
    ///
    /// # Panics
    /// If ε is negative or not finite.
    ///
    /// ```
    /// use gmdp_core::EpsBall;
    /// use nalgebra::DMatrix;
    /// let d = DMatrix::from_row_slice(2, 2, &[4.0, 0.0, 0.0, 1.0]);
    /// let ball = EpsBall::ellipsoid(&d, 0.5).unwrap();
    /// assert_eq!(ball.half_widths(), &[0.25, 0.5]);
    /// assert!(ball.contains(&[0.2, 0.0]) && !ball.contains(&[0.3, 0.0]));
    /// ```
    pub fn ellipsoid(d: &DMatrix<f64>, epsilon: f64) -> Option<Self> {
        if d.nrows() != d.ncols() {
            return None;
        }
        let d_inv = d.clone().try_inverse()?;
        let n = d.nrows();
        let half: Vec<f64> = (0..n).map(|i| epsilon * d_inv[(i, i)].max(0.0).sqrt()).collect();
        let weight: Vec<f64> = (0..n).flat_map(|i| (0..n).map(move |j| d[(i, j)])).collect();
        Some(Self::weighted(weight, half, epsilon))
    }

    /// ε.
    pub fn epsilon(&self) -> f64 {
        self.epsilon
    }

    /// Half widths of the bounding box.
    pub fn half_widths(&self) -> &[f64] {
        &self.half_widths
    }

    /// `D` row-major (`None` for the Euclidean ball).
    pub fn weight(&self) -> Option<&[f64]> {
        self.weight.as_deref()
    }

    /// Whether `z` (a difference of points) lies in the ball, with a relative slack of
    /// 10⁻⁹ on `ε²` (for checks of points that are related in exact arithmetic).
    pub fn contains_with_slack(&self, z: &[f64]) -> bool {
        self.quadratic(z) <= self.epsilon * self.epsilon * (1.0 + 1e-9)
    }

    fn quadratic(&self, z: &[f64]) -> f64 {
        match &self.weight {
            None => z.iter().map(|v| v * v).sum::<f64>(),
            Some(d) => {
                let n = z.len();
                let mut s = 0.0;
                for i in 0..n {
                    for j in 0..n {
                        s += z[i] * d[i * n + j] * z[j];
                    }
                }
                s
            }
        }
    }

    /// Whether `z` (a difference of points) lies in the ball (boundary included).
    pub fn contains(&self, z: &[f64]) -> bool {
        self.quadratic(z) <= self.epsilon * self.epsilon
    }
}
