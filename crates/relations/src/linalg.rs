//! Small sound numerical kernels shared by the compensators (internal).

use gmdp_core::{AxisBox, Interval, LinearDynamics};
use nalgebra::DMatrix;

/// The vertices of the product of boxes (degenerate axes contribute one value).
pub(crate) fn vertices(boxes: &[&AxisBox]) -> Vec<Vec<f64>> {
    let mut product: Option<AxisBox> = None;
    for b in boxes {
        product = Some(match product {
            None => (*b).clone(),
            Some(p) => p.product(b),
        });
    }
    match product {
        None => vec![vec![]],
        Some(p) => p.corners(),
    }
}

/// An upper bound of `‖L⁻¹ v‖₂` over every `v` in the interval vector (L lower triangular
/// with a positive diagonal), by interval forward substitution.
pub(crate) fn whitened_norm_upper(chol_lower: &DMatrix<f64>, v: &[Interval]) -> f64 {
    let n = v.len();
    assert_eq!(chol_lower.nrows(), n, "whitening dimension");
    let mut y: Vec<Interval> = Vec::with_capacity(n);
    for i in 0..n {
        let mut s = v[i];
        for k in 0..i {
            let l = chol_lower[(i, k)];
            if l != 0.0 {
                s = s - y[k] * l;
            }
        }
        let inv = Interval::point(chol_lower[(i, i)]).recip().expect("positive Cholesky pivot");
        y.push(s * inv);
    }
    norm_upper(&y)
}

/// An upper bound of `‖v‖₂` over the interval vector.
pub(crate) fn norm_upper(v: &[Interval]) -> f64 {
    let mut s = Interval::point(0.0);
    for x in v {
        s = s + x.sqr();
    }
    s.sqrt().expect("sum of squares ≥ 0").hi()
}

/// An upper bound of the spectral norm `‖M‖₂`: the largest singular value from a
/// backward-stable SVD, inflated by a relative 1e-10 (far above its rounding error for the
/// small matrices used here) and capped by the Frobenius norm, which is a sound bound (and
/// the answer when the SVD fails, e.g. on non-finite entries: never a panic).
pub(crate) fn spectral_norm_upper(m: &DMatrix<f64>) -> f64 {
    if m.is_empty() {
        return 0.0;
    }
    let entries: Vec<Interval> = m.iter().map(|x| Interval::point(*x)).collect();
    let frobenius = norm_upper(&entries);
    // An SVD that fails (does not converge, or meets values whose products overflow)
    // leaves the Frobenius norm, which is sound on its own (∞ for such entries).
    let sigma = m
        .clone()
        .try_svd_unordered(false, false, f64::EPSILON, 10_000)
        .map(|svd| svd.singular_values.iter().copied().fold(0.0, f64::max))
        .filter(|s| s.is_finite());
    match sigma {
        Some(sigma) => (sigma * (1.0 + 1e-10)).next_up().min(frobenius),
        None => frobenius,
    }
}

/// `A(θ)ᵢⱼ = A₀ᵢⱼ + Σₖ θₖ Aₖᵢⱼ` as an interval (θ a point).
pub(crate) fn state_entry(
    dynamics: &LinearDynamics,
    theta: &[f64],
    i: usize,
    j: usize,
) -> Interval {
    let mut a = Interval::point(dynamics.base_state_matrix()[(i, j)]);
    for (t, ak) in theta.iter().zip(dynamics.param_terms()) {
        let c = ak[(i, j)];
        if c != 0.0 {
            a = a + Interval::point(*t) * c;
        }
    }
    a
}

/// Row `i` of `A(θ) x + B u + c` as an interval (all arguments points).
pub(crate) fn mean_row(
    dynamics: &LinearDynamics,
    theta: &[f64],
    x: &[f64],
    u: &[f64],
    i: usize,
) -> Interval {
    let mut s = Interval::point(dynamics.offset()[i]);
    for (j, xj) in x.iter().enumerate() {
        let a = state_entry(dynamics, theta, i, j);
        if a != Interval::point(0.0) {
            s = s + a * *xj;
        }
    }
    let b = dynamics.input_matrix();
    for (j, uj) in u.iter().enumerate() {
        if b[(i, j)] != 0.0 {
            s = s + Interval::point(b[(i, j)]) * *uj;
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn norm_bounds_are_upper_bounds() {
        let l = DMatrix::from_row_slice(2, 2, &[2.0, 0.0, 1.0, 1.0]);
        let v = [Interval::point(2.0), Interval::point(2.0)];
        // L⁻¹ (2, 2) = (1, 1): norm √2.
        let n = whitened_norm_upper(&l, &v);
        assert!(n >= 2f64.sqrt() && n < 2f64.sqrt() + 1e-12);
        let m = DMatrix::from_row_slice(2, 2, &[0.6, 0.2, 0.0, 0.5]);
        let s = spectral_norm_upper(&m);
        let x = nalgebra::DVector::from_column_slice(&[0.9486832980505138, 0.31622776601683794]);
        assert!(s >= (&m * &x).norm());
        assert_eq!(vertices(&[&AxisBox::new(vec![0.0, 1.0], vec![1.0, 1.0]).unwrap()]).len(), 2);
    }
}
