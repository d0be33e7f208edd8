//! Additive noise laws: covariances, Gaussian and truncated Gaussian noise.
//!
//! Conventions are named in every constructor: a [`Covariance`] is built from *variances*
//! (σ²), from *standard deviations* (σ) or from a full *matrix* Σ; positive definiteness is
//! checked once and the lower Cholesky factor `L` (Σ = L Lᵀ) is kept.
//!
//! The truncated law `N_W(dw | 0, Σ) = 1_W(w) N(dw | 0, Σ) / N(W | 0, Σ)` of the paper is
//! supported for diagonal Σ and a box W, where it is the product of per-axis truncated
//! normals; its marginal on a subset of axes is again such a product.

use nalgebra::{DMatrix, DVector};
use rand::Rng;

use crate::error::{CoreError, Result, check_dim, check_finite};
use crate::normal::{
    normal_interval, sample_std_normal, sample_truncated_std_normal, std_normal_interval,
    truncated_std_normal_moments,
};
use crate::region::AxisBox;

/// A symmetric positive-definite covariance matrix Σ with its Cholesky factor.
#[derive(Clone, Debug, PartialEq)]
pub struct Covariance {
    matrix: DMatrix<f64>,
    chol_lower: DMatrix<f64>,
    diagonal: bool,
}

impl Covariance {
    /// Σ = diag(variances). Every variance must be finite and > 0, and not subnormal (below
    /// `f64::MIN_POSITIVE` ≈ 2.2e-308, where it has lost its precision).
    pub fn from_variances(variances: &[f64]) -> Result<Self> {
        check_positive("variances", variances)?;
        for (index, &value) in variances.iter().enumerate() {
            if value < f64::MIN_POSITIVE {
                return Err(CoreError::Unrepresentable {
                    field: "variances",
                    index,
                    value,
                    reason: "subnormal in f64 (below 2.2e-308)",
                });
            }
        }
        let n = variances.len();
        let matrix = DMatrix::from_diagonal(&DVector::from_column_slice(variances));
        let chol_lower =
            DMatrix::from_diagonal(&DVector::from_iterator(n, variances.iter().map(|v| v.sqrt())));
        Ok(Self { matrix, chol_lower, diagonal: true })
    }

    /// Σ = diag(std_devs²). Every standard deviation must be finite and > 0, and its square
    /// (the variance) a finite, normal f64: σ between about 1.5e-154 and 1.3e154.
    pub fn from_std_devs(std_devs: &[f64]) -> Result<Self> {
        check_positive("std_devs", std_devs)?;
        for (index, &value) in std_devs.iter().enumerate() {
            let var = value * value;
            if var < f64::MIN_POSITIVE {
                return Err(CoreError::Unrepresentable {
                    field: "std_devs",
                    index,
                    value,
                    reason: "its square, the variance, underflows in f64 (σ must be ≥ 1.5e-154)",
                });
            }
            if !var.is_finite() {
                return Err(CoreError::Unrepresentable {
                    field: "std_devs",
                    index,
                    value,
                    reason: "its square, the variance, overflows in f64 (σ must be ≤ 1.3e154)",
                });
            }
        }
        let n = std_devs.len();
        let matrix =
            DMatrix::from_diagonal(&DVector::from_iterator(n, std_devs.iter().map(|s| s * s)));
        let chol_lower = DMatrix::from_diagonal(&DVector::from_column_slice(std_devs));
        Ok(Self { matrix, chol_lower, diagonal: true })
    }

    /// Σ given row by row. Checks: square, finite, symmetric (relative 1e-12), positive
    /// definite (Cholesky pivots > 0).
    pub fn from_rows(rows: &[Vec<f64>]) -> Result<Self> {
        let n = rows.len();
        if n == 0 {
            return Err(CoreError::DimensionMismatch { field: "covariance", expected: 1, got: 0 });
        }
        for row in rows {
            check_dim("covariance row", n, row.len())?;
            check_finite("covariance", row)?;
        }
        Self::from_matrix(DMatrix::from_fn(n, n, |i, j| rows[i][j]))
    }

    /// Σ as a matrix; see [`Covariance::from_rows`] for the checks.
    pub fn from_matrix(matrix: DMatrix<f64>) -> Result<Self> {
        let n = matrix.nrows();
        check_dim("covariance columns", n, matrix.ncols())?;
        if n == 0 {
            return Err(CoreError::DimensionMismatch { field: "covariance", expected: 1, got: 0 });
        }
        check_finite("covariance", matrix.as_slice())?;
        for i in 0..n {
            for j in (i + 1)..n {
                let (a, b) = (matrix[(i, j)], matrix[(j, i)]);
                if (a - b).abs() > 1e-12 * (a.abs().max(b.abs()).max(f64::MIN_POSITIVE)) {
                    return Err(CoreError::NotSymmetric { row: i, col: j, upper: a, lower: b });
                }
            }
        }
        // Cholesky by hand so that the failing pivot is reported.
        let mut l = DMatrix::<f64>::zeros(n, n);
        for j in 0..n {
            let mut d = matrix[(j, j)];
            for k in 0..j {
                d -= l[(j, k)] * l[(j, k)];
            }
            if !(d > 0.0) || !d.is_finite() {
                return Err(CoreError::NotPositiveDefinite { pivot: j, value: d });
            }
            let djj = d.sqrt();
            l[(j, j)] = djj;
            for i in (j + 1)..n {
                let mut s = matrix[(i, j)];
                for k in 0..j {
                    s -= l[(i, k)] * l[(j, k)];
                }
                l[(i, j)] = s / djj;
            }
        }
        let diagonal = (0..n).all(|i| (0..n).all(|j| i == j || matrix[(i, j)] == 0.0));
        Ok(Self { matrix, chol_lower: l, diagonal })
    }

    /// Dimension n.
    pub fn dim(&self) -> usize {
        self.matrix.nrows()
    }

    /// The matrix Σ.
    pub fn matrix(&self) -> &DMatrix<f64> {
        &self.matrix
    }

    /// The lower Cholesky factor L with Σ = L Lᵀ.
    pub fn cholesky_lower(&self) -> &DMatrix<f64> {
        &self.chol_lower
    }

    /// Whether Σ is diagonal.
    pub fn is_diagonal(&self) -> bool {
        self.diagonal
    }

    /// The variances `Σᵢᵢ`.
    pub fn variances(&self) -> Vec<f64> {
        (0..self.dim()).map(|i| self.matrix[(i, i)]).collect()
    }

    /// The marginal standard deviations `√Σᵢᵢ`.
    pub fn std_devs(&self) -> Vec<f64> {
        (0..self.dim()).map(|i| self.matrix[(i, i)].sqrt()).collect()
    }

    /// The Mahalanobis norm `‖Σ^{-1/2} v‖ = ‖L⁻¹ v‖`.
    pub fn mahalanobis_norm(&self, v: &[f64]) -> f64 {
        let y = self.whiten(v);
        y.iter().map(|a| a * a).sum::<f64>().sqrt()
    }

    /// `L⁻¹ v` (forward substitution).
    pub fn whiten(&self, v: &[f64]) -> Vec<f64> {
        let n = self.dim();
        assert_eq!(v.len(), n, "vector dimension");
        let mut y = vec![0.0; n];
        for i in 0..n {
            let mut s = v[i];
            for k in 0..i {
                s -= self.chol_lower[(i, k)] * y[k];
            }
            y[i] = s / self.chol_lower[(i, i)];
        }
        y
    }

    /// The sub-covariance on `axes` (the covariance of the marginal of a Gaussian).
    pub fn marginal(&self, axes: &[usize]) -> Covariance {
        let m = DMatrix::from_fn(axes.len(), axes.len(), |i, j| self.matrix[(axes[i], axes[j])]);
        Covariance::from_matrix(m).expect("a principal sub-matrix of an SPD matrix is SPD")
    }
}

fn check_positive(field: &'static str, values: &[f64]) -> Result<()> {
    if values.is_empty() {
        return Err(CoreError::DimensionMismatch { field, expected: 1, got: 0 });
    }
    check_finite(field, values)?;
    for (index, &value) in values.iter().enumerate() {
        if !(value > 0.0) {
            return Err(CoreError::NotPositive { field, index, value });
        }
    }
    Ok(())
}

/// The truncated law `N_W(· | 0, Σ)` for diagonal Σ and a box W (product of per-axis laws).
#[derive(Clone, Debug, PartialEq)]
pub struct TruncatedGaussian {
    cov: Covariance,
    support: AxisBox,
    axis_mass: Vec<f64>,
}

impl TruncatedGaussian {
    /// `N_W(· | 0, Σ)`; Σ must be diagonal, `support` must have positive width on every axis
    /// and positive Gaussian mass.
    pub fn new(cov: Covariance, support: AxisBox) -> Result<Self> {
        check_dim("noise support", cov.dim(), support.dim())?;
        if !cov.is_diagonal() {
            return Err(CoreError::OutOfRange {
                field: "truncated noise covariance",
                value: f64::NAN,
                range: "diagonal matrices (product truncation)",
            });
        }
        support.require_volume("noise support")?;
        let sd = cov.std_devs();
        let mut axis_mass = Vec::with_capacity(cov.dim());
        for (axis, s) in sd.iter().enumerate() {
            let (lo, hi) = support.interval(axis);
            let mass = normal_interval(0.0, *s, lo, hi);
            if !(mass > 1e-300) {
                return Err(CoreError::NoMassOnSupport { axis, mass });
            }
            axis_mass.push(mass);
        }
        Ok(Self { cov, support, axis_mass })
    }

    /// The untruncated covariance Σ.
    pub fn cov(&self) -> &Covariance {
        &self.cov
    }

    /// The support W.
    pub fn support(&self) -> &AxisBox {
        &self.support
    }

    /// Gaussian mass of the support on each axis, `N(Wᵢ | 0, Σᵢᵢ)`.
    pub fn axis_mass(&self) -> &[f64] {
        &self.axis_mass
    }

    /// The marginal on `axes`: again a product-truncated Gaussian.
    pub fn marginal(&self, axes: &[usize]) -> TruncatedGaussian {
        TruncatedGaussian::new(self.cov.marginal(axes), self.support.project(axes))
            .expect("marginal of a valid truncated Gaussian")
    }

    /// Mean and variance of each axis of the truncated law.
    pub fn axis_moments(&self) -> Vec<(f64, f64)> {
        self.cov
            .std_devs()
            .iter()
            .enumerate()
            .map(|(axis, s)| {
                let (lo, hi) = self.support.interval(axis);
                let (m, v) = truncated_std_normal_moments(lo / s, hi / s);
                (m * s, v * s * s)
            })
            .collect()
    }

    /// Probability that `mean + w` lies in `[lo, hi]` on `axis`.
    pub fn axis_interval_mass(&self, axis: usize, mean: f64, lo: f64, hi: f64) -> f64 {
        let s = self.cov.matrix()[(axis, axis)].sqrt();
        let (wl, wh) = self.support.interval(axis);
        let l = (lo - mean).max(wl);
        let h = (hi - mean).min(wh);
        if h <= l {
            return 0.0;
        }
        (std_normal_interval(l / s, h / s) / self.axis_mass[axis]).min(1.0)
    }
}

/// An additive noise law `w` of a gMDP.
#[derive(Clone, Debug, PartialEq)]
pub enum Noise {
    /// No noise (a deterministic system) of the given dimension.
    Zero(usize),
    /// `N(0, Σ)`.
    Gaussian(Covariance),
    /// `N_W(0, Σ)`, truncated to a box.
    Truncated(TruncatedGaussian),
    /// Independent blocks, in order (used by interconnections).
    Product(Vec<Noise>),
}

impl Noise {
    /// Dimension of `w`.
    pub fn dim(&self) -> usize {
        match self {
            Noise::Zero(n) => *n,
            Noise::Gaussian(c) => c.dim(),
            Noise::Truncated(t) => t.cov().dim(),
            Noise::Product(blocks) => blocks.iter().map(Noise::dim).sum(),
        }
    }

    /// Writes a draw of `w` into `out`.
    pub fn sample<R: Rng + ?Sized>(&self, rng: &mut R, out: &mut [f64]) {
        assert_eq!(out.len(), self.dim(), "noise dimension");
        match self {
            Noise::Zero(_) => out.fill(0.0),
            Noise::Gaussian(c) => {
                let n = c.dim();
                let mut z = [0.0f64; 16];
                let mut zv;
                let z: &mut [f64] = if n <= 16 {
                    &mut z[..n]
                } else {
                    zv = vec![0.0; n];
                    &mut zv
                };
                for zi in z.iter_mut() {
                    *zi = sample_std_normal(rng);
                }
                let l = c.cholesky_lower();
                for i in 0..n {
                    let mut s = 0.0;
                    for k in 0..=i {
                        s += l[(i, k)] * z[k];
                    }
                    out[i] = s;
                }
            }
            Noise::Truncated(t) => {
                let sd = t.cov().std_devs();
                for (axis, s) in sd.iter().enumerate() {
                    let (lo, hi) = t.support().interval(axis);
                    out[axis] = s * sample_truncated_std_normal(rng, lo / s, hi / s);
                }
            }
            Noise::Product(blocks) => {
                let mut offset = 0;
                for b in blocks {
                    let d = b.dim();
                    b.sample(rng, &mut out[offset..offset + d]);
                    offset += d;
                }
            }
        }
    }

    /// Per-axis standard deviations of the *untruncated* law, when the noise is
    /// independent per axis (diagonal); `None` otherwise.
    pub fn diagonal_std_devs(&self) -> Option<Vec<f64>> {
        match self {
            Noise::Zero(n) => Some(vec![0.0; *n]),
            Noise::Gaussian(c) if c.is_diagonal() => Some(c.std_devs()),
            Noise::Gaussian(_) => None,
            Noise::Truncated(t) => Some(t.cov().std_devs()),
            Noise::Product(blocks) => {
                let mut v = Vec::new();
                for b in blocks {
                    v.extend(b.diagonal_std_devs()?);
                }
                Some(v)
            }
        }
    }

    /// The law of the sub-vector `w[axes]`, when it is expressible (marginals of Gaussians and
    /// of product-truncated Gaussians; blocks of products). `None` when axes mix blocks in a
    /// way this type cannot represent.
    pub fn marginal(&self, axes: &[usize]) -> Option<Noise> {
        match self {
            Noise::Zero(_) => Some(Noise::Zero(axes.len())),
            Noise::Gaussian(c) => Some(Noise::Gaussian(c.marginal(axes))),
            Noise::Truncated(t) => Some(Noise::Truncated(t.marginal(axes))),
            Noise::Product(blocks) => {
                // Split the requested axes by block, keeping order.
                let mut offset = 0;
                let mut parts = Vec::new();
                let mut seen = 0;
                for b in blocks {
                    let d = b.dim();
                    let local: Vec<usize> = axes
                        .iter()
                        .filter(|&&a| a >= offset && a < offset + d)
                        .map(|a| a - offset)
                        .collect();
                    if !local.is_empty() {
                        parts.push(b.marginal(&local)?);
                        seen += local.len();
                    }
                    offset += d;
                }
                let sorted = axes.windows(2).all(|w| w[0] < w[1]);
                if seen != axes.len() || !sorted {
                    return None;
                }
                if parts.len() == 1 { parts.pop() } else { Some(Noise::Product(parts)) }
            }
        }
    }

    /// Probability that `mean + w` lies in the box `region`, for noise independent per axis;
    /// `None` for correlated Gaussian noise.
    pub fn box_mass(&self, mean: &[f64], region: &AxisBox) -> Option<f64> {
        assert_eq!(mean.len(), self.dim(), "mean dimension");
        assert_eq!(region.dim(), self.dim(), "region dimension");
        let mut p = 1.0;
        self.axis_masses(0, mean, region, &mut p)?;
        Some(p)
    }

    fn axis_masses(
        &self,
        offset: usize,
        mean: &[f64],
        region: &AxisBox,
        p: &mut f64,
    ) -> Option<()> {
        match self {
            Noise::Zero(n) => {
                for a in 0..*n {
                    let (lo, hi) = region.interval(offset + a);
                    let m = mean[offset + a];
                    if !(lo <= m && m <= hi) {
                        *p = 0.0;
                    }
                }
            }
            Noise::Gaussian(c) => {
                if !c.is_diagonal() {
                    return None;
                }
                for (a, s) in c.std_devs().iter().enumerate() {
                    let (lo, hi) = region.interval(offset + a);
                    *p *= normal_interval(mean[offset + a], *s, lo, hi);
                }
            }
            Noise::Truncated(t) => {
                for a in 0..t.cov().dim() {
                    let (lo, hi) = region.interval(offset + a);
                    *p *= t.axis_interval_mass(a, mean[offset + a], lo, hi);
                }
            }
            Noise::Product(blocks) => {
                let mut o = offset;
                for b in blocks {
                    b.axis_masses(o, mean, region, p)?;
                    o += b.dim();
                }
            }
        }
        Some(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn covariance_rejects_magnitudes_that_underflow_or_overflow() {
        let e = Covariance::from_std_devs(&[1.0, 1e-300]).unwrap_err();
        assert!(matches!(e, CoreError::Unrepresentable { field: "std_devs", index: 1, .. }), "{e}");
        assert!(
            e.to_string().contains("std_devs[1] = 1e-300") && e.to_string().contains("underflows")
        );
        let e = Covariance::from_std_devs(&[1e200]).unwrap_err();
        assert!(e.to_string().contains("1e200") && e.to_string().contains("overflows"), "{e}");
        assert!(Covariance::from_variances(&[1e-310]).is_err());
        assert!(Covariance::from_std_devs(&[1e-150, 1e150]).is_ok());
    }

    #[test]
    fn covariance_rejects_bad_input() {
        assert!(matches!(
            Covariance::from_variances(&[0.2, -0.1]),
            Err(CoreError::NotPositive { field: "variances", index: 1, .. })
        ));
        assert!(matches!(
            Covariance::from_std_devs(&[0.0]),
            Err(CoreError::NotPositive { field: "std_devs", index: 0, .. })
        ));
        assert!(matches!(
            Covariance::from_variances(&[f64::NAN]),
            Err(CoreError::NotFinite { field: "variances", .. })
        ));
        assert!(matches!(
            Covariance::from_variances(&[]),
            Err(CoreError::DimensionMismatch { .. })
        ));
        assert!(matches!(
            Covariance::from_rows(&[vec![1.0, 2.0], vec![2.0, 1.0]]),
            Err(CoreError::NotPositiveDefinite { pivot: 1, .. })
        ));
        assert!(matches!(
            Covariance::from_rows(&[vec![1.0, 0.5], vec![0.4, 1.0]]),
            Err(CoreError::NotSymmetric { row: 0, col: 1, .. })
        ));
        assert!(matches!(
            Covariance::from_rows(&[vec![1.0, 0.0], vec![0.0]]),
            Err(CoreError::DimensionMismatch { .. })
        ));
        assert!(matches!(
            Covariance::from_rows(&[vec![1.0, f64::INFINITY], vec![f64::INFINITY, 1.0]]),
            Err(CoreError::NotFinite { .. })
        ));
    }

    #[test]
    fn variance_and_std_dev_constructors_differ_by_square() {
        let a = Covariance::from_variances(&[0.04, 0.01]).unwrap();
        let b = Covariance::from_std_devs(&[0.2, 0.1]).unwrap();
        for (x, y) in a.matrix().iter().zip(b.matrix().iter()) {
            assert!((x - y).abs() < 1e-15);
        }
        let c = Covariance::from_rows(&[vec![4.0, 2.0], vec![2.0, 3.0]]).unwrap();
        let l = c.cholesky_lower();
        let back = l * l.transpose();
        assert!((back - c.matrix()).norm() < 1e-14);
        assert!(!c.is_diagonal());
        // Mahalanobis of v = L e1 is 1.
        let v = [l[(0, 0)], l[(1, 0)]];
        assert!((c.mahalanobis_norm(&v) - 1.0).abs() < 1e-14);
    }

    #[test]
    fn truncated_noise_samples_in_support_with_right_moments() {
        let cov = Covariance::from_variances(&[0.01, 0.2, 0.01]).unwrap();
        let support = AxisBox::new(vec![-0.05, -1e3, -0.5], vec![0.05, 1e3, 0.5]).unwrap();
        let t = TruncatedGaussian::new(cov, support.clone()).unwrap();
        let moments = t.axis_moments();
        let noise = Noise::Truncated(t);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let n = 50_000;
        let mut sum = [0.0; 3];
        let mut w = [0.0; 3];
        for _ in 0..n {
            noise.sample(&mut rng, &mut w);
            assert!(support.contains(&w));
            for a in 0..3 {
                sum[a] += w[a];
            }
        }
        for a in 0..3 {
            let mean = sum[a] / n as f64;
            let (m, v) = moments[a];
            assert!((mean - m).abs() <= 5.0 * (v / n as f64).sqrt(), "axis {a}: {mean} vs {m}");
        }
        // Axis 0: truncation at half a standard deviation: variance well below 0.01.
        assert!(moments[0].1 < 0.001 && moments[0].1 > 0.0007);
    }

    #[test]
    fn marginal_of_product_truncation() {
        let cov = Covariance::from_variances(&[0.01, 0.01, 0.01, 0.2, 0.1, 0.01]).unwrap();
        let support = AxisBox::new(
            vec![-0.05, -0.05, -0.05, -1e3, -1e3, -0.5],
            vec![0.05, 0.05, 0.05, 1e3, 1e3, 0.5],
        )
        .unwrap();
        let t = TruncatedGaussian::new(cov, support).unwrap();
        let m = t.marginal(&[3, 4]);
        assert_eq!(m.cov().variances(), vec![0.2, 0.1]);
        assert_eq!(m.support().interval(0), (-1e3, 1e3));
    }

    #[test]
    fn box_mass_of_gaussian() {
        let noise = Noise::Gaussian(Covariance::from_std_devs(&[1.0, 2.0]).unwrap());
        let region = AxisBox::new(vec![-1.0, -2.0], vec![1.0, 2.0]).unwrap();
        let p = noise.box_mass(&[0.0, 0.0], &region).unwrap();
        let one = std_normal_interval(-1.0, 1.0);
        assert!((p - one * one).abs() < 1e-15);
    }
}
