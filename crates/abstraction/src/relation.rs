//! The gridding relation `(ε, δ₃)` between a linear model and its grid abstraction.
//!
//! For `x⁺ = A x + B u + B_w w`, `w ~ N(0, I)` (so `B_w = Σ^{1/2}`), output `y = C x`, the
//! relation is `R = {(x̂, x) : ‖x − x̂‖_D ≤ ε}` with interface `u = û` (optionally
//! `u = û + K(x − x̂)`) and the shifted-noise coupling `ŵ = w + G (x − x̂)`. With `e = x − x̂`
//! and the gridding error `β` in the box `±h/2` (exact kernels) or `±h` (compatible kernels),
//! `e⁺ = (A + B K + B_w G) e − β`. The relation holds with
//!
//! - invariance: `‖(A + BK + B_w G) e − β‖_D ≤ ε` for all `‖e‖_D ≤ ε` and every vertex β
//!   (convexity in β makes the vertices enough);
//! - output: `D ⪰ CᵀC`, so `‖C e‖ ≤ ε` on the ellipsoid (Definition 5(c));
//! - `δ = 1 − 2Φ(−r/2)` with `r = max ‖G e‖` over the ellipsoid (the total-variation distance
//!   of `N(0, I)` and `N(G e, I)`, Definition 5(b)).
//!
//! Two routes find `(D, G, K)`:
//!
//! - **LMI** (feature `sdp`, clarabel with PSD cones): the reference toolbox's line search
//!   over λ ∈ (0, 1) of SDPs in `D⁻¹`, `L = G D⁻¹`, `Q = K D⁻¹`, `r²` (S-procedure for the
//!   invariance), minimising `r²`;
//! - **norm bound** (always available): `D = c I` with `c = λ_max(CᵀC)`, the invariance
//!   through `‖Ā‖₂ ε/√c + ‖β‖ ≤ ε/√c`, and `G` minimising `‖G‖₂` by projected subgradient
//!   steps. Sound, usually looser.
//!
//! Whatever the route, the returned `(D, G, K)` is **re-verified** ([`verify`]): the
//! invariance by an exact worst case (the dual bound of the trust-region problem
//! `max_{‖z‖≤1} ‖F z + g‖²`, valid for any multiplier and minimised by bisection), the output
//! bound by the smallest eigenvalue of `D − CᵀC`, and `r` recomputed as `ε ‖G L⁻ᵀ‖₂`
//! (`D = L Lᵀ`). δ is computed from the verified `r` and rounded up.

use gmdp_core::normal::{NORMAL_MASS_REL_ERR, tv_shifted_unit_gaussians};
use gmdp_core::{EpsBall, Gmdp, Noise};
use nalgebra::{DMatrix, DVector, SymmetricEigen};

use crate::error::{AbstractionError, Result, invalid};
use crate::grid::Grid;
use crate::kernel::GriddingMode;

/// An optional feedback term of the interface, `u = û + K (x − x̂)`.
#[derive(Clone, Debug, PartialEq)]
pub struct Feedback {
    /// The input matrix B (n × m).
    pub b: DMatrix<f64>,
    /// Bound on `‖K e‖₂` over the ellipsoid (how much input the feedback may use).
    pub bound: f64,
}

/// The data of a gridding relation problem.
#[derive(Clone, Debug, PartialEq)]
pub struct GriddingProblem {
    /// A (n × n).
    pub a: DMatrix<f64>,
    /// `B_w` (n × p): the noise enters as `B_w w`, `w ~ N(0, I)`; for diagonal noise
    /// `B_w = diag(std_devs)` (standard deviations, not variances).
    pub b_w: DMatrix<f64>,
    /// C (n_y × n).
    pub c: DMatrix<f64>,
    /// Half-widths of the gridding error box: `h/2` (exact) or `h` (compatible).
    pub error_half_widths: Vec<f64>,
    /// ε.
    pub epsilon: f64,
    /// Interface feedback, if any.
    pub feedback: Option<Feedback>,
}

/// Settings of the LMI line search.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LmiSettings {
    /// Number of equidistant λ in (0, 1) of the coarse search.
    pub lambda_grid: usize,
    /// Golden-section steps around the best coarse λ.
    pub refine_steps: usize,
    /// Relative tightening of β and of the output bound inside the SDP, so that the solver's
    /// tolerance cannot break the re-verification.
    pub tighten: f64,
}

impl LmiSettings {
    /// 40 coarse λ, 40 golden-section steps, tightening 1e-6.
    pub const DEFAULT: LmiSettings =
        LmiSettings { lambda_grid: 40, refine_steps: 40, tighten: 1e-6 };
}

/// Which route produced the relation.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Route {
    /// The LMI line search (clarabel SDPs).
    Lmi,
    /// `D = c I` and a norm bound on the invariance.
    NormBound,
}

impl Route {
    /// `lmi` or `norm-bound`.
    pub fn name(self) -> &'static str {
        match self {
            Route::Lmi => "lmi",
            Route::NormBound => "norm-bound",
        }
    }
}

/// The re-verification of a candidate `(D, G, K)`.
#[derive(Clone, Debug, PartialEq)]
pub struct Verification {
    /// All three checks passed.
    pub verified: bool,
    /// `max_β max_{‖e‖_D ≤ ε} ‖Ā e − β‖_D / ε`, an upper bound (must be ≤ 1).
    pub invariance_ratio: f64,
    /// The same maximum at attained points (a lower bound; the gap shows tightness).
    pub invariance_ratio_attained: f64,
    /// `λ_min(D − CᵀC)` (must be ≥ 0).
    pub output_margin: f64,
    /// `ε ‖G L⁻ᵀ‖₂`, rounded up.
    pub r: f64,
    /// How the checks were done.
    pub method: &'static str,
}

/// An established gridding relation.
#[derive(Clone, Debug, PartialEq)]
pub struct GriddingRelation {
    /// ε.
    pub epsilon: f64,
    /// δ₃ = 1 − 2Φ(−r/2) of the verified r, rounded up (1 when not verified).
    pub delta: f64,
    /// The verified r.
    pub r: f64,
    /// The r the solver reported (before verification).
    pub r_solver: f64,
    /// The S-procedure multiplier λ (LMI route).
    pub lambda: Option<f64>,
    /// D.
    pub d: DMatrix<f64>,
    /// G.
    pub g: DMatrix<f64>,
    /// K (with feedback).
    pub k: Option<DMatrix<f64>>,
    /// The route.
    pub route: Route,
    /// The re-verification.
    pub verification: Verification,
    /// Number of SDPs solved (LMI route).
    pub solves: usize,
}

impl GriddingRelation {
    /// The relation's ball `{z : zᵀ D z ≤ ε²}` around a concrete point: the cells it relates
    /// to the point (what the best-in-ε initial cell and the refined controller look at), with
    /// its bounding box `ε √((D⁻¹)_ii)` ([`relation_ball`]).
    pub fn ball(&self) -> EpsBall {
        relation_ball(self.d.nrows(), self.epsilon, Some(&self.d))
    }

    /// The reach of the relation's ellipsoid `‖x − x̂‖_D ≤ ε` along every state axis:
    /// `ε √((D⁻¹)_ii)`, the half-width of its projection (what the ε-labels shrink and grow
    /// regions by; [`crate::labels::LabelSpec::with_reach`]). Rounded up by one part in 10¹²
    /// against the rounding of the inverse. `None` when `D` is not positive definite.
    pub fn reach(&self) -> Option<Vec<f64>> {
        let d_inv = self.d.clone().try_inverse()?;
        (0..self.d.nrows())
            .map(|i| {
                let v = d_inv[(i, i)];
                (v > 0.0 && v.is_finite()).then(|| self.epsilon * v.sqrt() * (1.0 + 1e-12))
            })
            .collect()
    }
}

/// The ε-ball of a relation in `dim` state dimensions: the ellipsoid `zᵀ D z ≤ ε²` of a
/// computed relation's `D` ([`EpsBall::ellipsoid`]), or the Euclidean ball of radius ε when
/// there is no `D` (or it is not invertible).
pub fn relation_ball(dim: usize, epsilon: f64, d: Option<&DMatrix<f64>>) -> EpsBall {
    d.and_then(|d| EpsBall::ellipsoid(d, epsilon))
        .unwrap_or_else(|| EpsBall::euclidean(dim, epsilon))
}

/// δ of a shift bound r, rounded up: `min(1, (1 − 2Φ(−r/2)) (1 + 1e-12))`.
pub fn delta_of_r(r: f64) -> f64 {
    (tv_shifted_unit_gaussians(r.max(0.0)) * (1.0 + NORMAL_MASS_REL_ERR)).min(1.0)
}

/// The closed form for `A = a I`, `B_w = b I`, `C = D = I`:
/// `r = max(0, ‖β_vertex‖₂ − (1 − a) ε) / b` (valid while `‖β‖ ≤ ε`).
pub fn isotropic_closed_form_r(a: f64, b: f64, beta_vertex_norm: f64, epsilon: f64) -> f64 {
    (beta_vertex_norm - (1.0 - a) * epsilon).max(0.0) / b
}

impl GriddingProblem {
    /// The problem of `x⁺ = A x + B u + B_w w`, `w ~ N(0, I)`, `y = C x` on `grid`: the
    /// gridding error box of `mode` (`±h/2` exact, `±h` compatible), no feedback.
    pub fn new(
        a: DMatrix<f64>,
        b_w: DMatrix<f64>,
        c: DMatrix<f64>,
        grid: &Grid,
        mode: GriddingMode,
        epsilon: f64,
    ) -> Self {
        Self { a, b_w, c, error_half_widths: mode.error_half_widths(grid), epsilon, feedback: None }
    }

    /// The problem of a gMDP with linear dynamics, Gaussian noise and a linear output at the
    /// parameters `theta` (`A(θ)`; empty for a model without parameters) on `grid`:
    /// `B_w` is the Cholesky factor of the noise covariance, `C` the output matrix.
    ///
    /// # Errors
    /// When the dynamics are not linear, the noise is truncated, the grid's dimension differs
    /// from the state's, or `theta` has the wrong length.
    ///
    /// ```
    /// use std::sync::Arc;
    /// use abstraction::{GriddingMode, GriddingProblem, Grid, LmiSettings, gridding_relation};
    /// use gmdp_core::{AxisBox, Covariance, Gmdp, LinearDynamics, Noise};
    /// use nalgebra::DMatrix;
    ///
    /// let dynamics = LinearDynamics::new(DMatrix::from_element(1, 1, 0.9))?;
    /// let noise = Noise::Gaussian(Covariance::from_std_devs(&[0.5])?);
    /// let model = Gmdp::builder("m", Arc::new(dynamics), noise)
    ///     .state_space(AxisBox::new(vec![-1.0], vec![1.0])?)
    ///     .build()?;
    /// let grid = Grid::new(model.state_space().clone(), vec![100])?;
    /// let problem = GriddingProblem::for_model(&model, &[], &grid, GriddingMode::Exact, 0.05)?;
    /// let relation = gridding_relation(&problem, &LmiSettings::DEFAULT)?;
    /// assert!(relation.verification.verified && relation.delta < 0.05);
    /// # Ok::<(), Box<dyn std::error::Error>>(())
    /// ```
    pub fn for_model(
        model: &Gmdp,
        theta: &[f64],
        grid: &Grid,
        mode: GriddingMode,
        epsilon: f64,
    ) -> Result<Self> {
        let linear = model.dynamics().as_linear().ok_or_else(|| {
            invalid(
                "model",
                format!("{}: the gridding relation needs linear dynamics", model.name()),
            )
        })?;
        if theta.len() != linear.param_terms().len() {
            return Err(invalid(
                "theta",
                format!(
                    "{} values for {} parameter terms",
                    theta.len(),
                    linear.param_terms().len()
                ),
            ));
        }
        let b_w = match model.noise() {
            Noise::Gaussian(cov) => cov.cholesky_lower().clone(),
            _ => {
                return Err(invalid(
                    "model.noise",
                    format!(
                        "{}: the gridding relation needs untruncated Gaussian noise",
                        model.name()
                    ),
                ));
            }
        };
        if grid.dim() != model.state_dim() {
            return Err(invalid(
                "grid",
                format!("{} axes for a {}-dimensional state", grid.dim(), model.state_dim()),
            ));
        }
        Ok(Self::new(
            linear.state_matrix(theta),
            b_w,
            model.output().matrix().clone(),
            grid,
            mode,
            epsilon,
        ))
    }

    /// Checks sizes and values.
    pub fn check(&self) -> Result<()> {
        let n = self.a.nrows();
        let bad =
            |field: &'static str, reason: String| Err(AbstractionError::Invalid { field, reason });
        if self.a.ncols() != n || n == 0 {
            return bad("A", format!("{}×{} is not square", self.a.nrows(), self.a.ncols()));
        }
        if self.b_w.nrows() != n {
            return bad("B_w", format!("{} rows, expected {n}", self.b_w.nrows()));
        }
        if self.c.ncols() != n {
            return bad("C", format!("{} columns, expected {n}", self.c.ncols()));
        }
        if self.error_half_widths.len() != n || self.error_half_widths.iter().any(|h| !(*h >= 0.0))
        {
            return bad("error half-widths", format!("{:?} for n = {n}", self.error_half_widths));
        }
        if !(self.epsilon > 0.0) || !self.epsilon.is_finite() {
            return bad("epsilon", format!("{} is not > 0", self.epsilon));
        }
        for (field, m) in [("A", &self.a), ("B_w", &self.b_w), ("C", &self.c)] {
            if let Some(k) = m.iter().position(|x| !(x.abs() <= MAX_ENTRY_MAGNITUDE)) {
                let (i, j) = (k % m.nrows(), k / m.nrows());
                return bad(
                    field,
                    format!(
                        "entry ({i}, {j}) = {:e} is not finite or beyond ±{MAX_ENTRY_MAGNITUDE:e}",
                        m[(i, j)]
                    ),
                );
            }
        }
        if let Some(h) = self.error_half_widths.iter().find(|h| !(**h <= MAX_ENTRY_MAGNITUDE)) {
            return bad(
                "error half-widths",
                format!("{h} is not finite or beyond {MAX_ENTRY_MAGNITUDE:e}"),
            );
        }
        if self.epsilon > MAX_ENTRY_MAGNITUDE {
            return bad("epsilon", format!("{:e} is beyond {MAX_ENTRY_MAGNITUDE:e}", self.epsilon));
        }
        // Necessary for any relation: e = 0 must map into the ellipsoid, and ‖β‖_D ≥ ‖C β‖.
        let worst_output = self.vertices().iter().map(|b| (&self.c * b).norm()).fold(0.0, f64::max);
        if worst_output > self.epsilon {
            return Err(AbstractionError::Relation {
                reason: format!(
                    "the gridding error alone, ‖C β‖ = {worst_output:.4} at a vertex of the error box, exceeds ε = {}: refine the grid or raise ε",
                    self.epsilon
                ),
            });
        }
        if let Some(f) = &self.feedback
            && (f.b.nrows() != n || !(f.bound >= 0.0))
        {
            return bad(
                "feedback",
                format!("B is {}×{}, bound {}", f.b.nrows(), f.b.ncols(), f.bound),
            );
        }
        Ok(())
    }

    /// The vertices of the error box (all sign patterns of the half-widths).
    pub fn vertices(&self) -> Vec<DVector<f64>> {
        let n = self.error_half_widths.len();
        let mut out = Vec::with_capacity(1 << n);
        for mask in 0u64..(1u64 << n) {
            out.push(DVector::from_iterator(
                n,
                (0..n).map(|i| {
                    if mask >> i & 1 == 1 {
                        self.error_half_widths[i]
                    } else {
                        -self.error_half_widths[i]
                    }
                }),
            ));
        }
        out
    }

    /// `‖β_vertex‖₂`.
    pub fn vertex_norm(&self) -> f64 {
        self.error_half_widths.iter().map(|h| h * h).sum::<f64>().sqrt()
    }

    /// `Ā = A + B_w G + B K`.
    pub fn closed_loop(&self, g: &DMatrix<f64>, k: Option<&DMatrix<f64>>) -> DMatrix<f64> {
        let mut a = &self.a + &self.b_w * g;
        if let (Some(f), Some(k)) = (&self.feedback, k) {
            a += &f.b * k;
        }
        a
    }
}

/// The largest magnitude an entry of a gridding problem may have: products of a few such
/// entries (the SDP data, `FᵀF`, the whitened matrices) stay finite in f64.
pub const MAX_ENTRY_MAGNITUDE: f64 = 1e100;

/// Iteration cap of the eigen-decompositions and SVDs (they converge in a few dozen
/// sweeps on the small matrices here; the cap turns a stall into an error).
const MAX_NITER: usize = 10_000;

fn numeric(what: &'static str, reason: impl Into<String>) -> AbstractionError {
    AbstractionError::Numeric { what, reason: reason.into() }
}

fn require_finite(what: &'static str, m: &DMatrix<f64>) -> Result<()> {
    match m.iter().position(|x| !x.is_finite()) {
        None => Ok(()),
        Some(k) => {
            let (i, j) = (k % m.nrows().max(1), k / m.nrows().max(1));
            Err(numeric(what, format!("entry ({i}, {j}) is {:e} (overflow)", m[(i, j)])))
        }
    }
}

fn sym_eigen(what: &'static str, m: &DMatrix<f64>) -> Result<SymmetricEigen<f64, nalgebra::Dyn>> {
    require_finite(what, m)?;
    let s = (m + m.transpose()) * 0.5;
    let eig = SymmetricEigen::try_new(s, f64::EPSILON, MAX_NITER)
        .ok_or_else(|| numeric(what, "the symmetric eigen-decomposition did not converge"))?;
    if eig.eigenvalues.iter().chain(eig.eigenvectors.iter()).any(|x| !x.is_finite()) {
        return Err(numeric(what, "the eigen-decomposition produced a non-finite value"));
    }
    Ok(eig)
}

/// `(U, σ, Vᵀ)` of `m` (singular values in no particular order).
fn svd(
    what: &'static str,
    m: &DMatrix<f64>,
) -> Result<(DMatrix<f64>, nalgebra::DVector<f64>, DMatrix<f64>)> {
    require_finite(what, m)?;
    let svd = m
        .clone()
        .try_svd_unordered(true, true, f64::EPSILON, MAX_NITER)
        .ok_or_else(|| numeric(what, "the SVD did not converge"))?;
    let (Some(u), Some(vt)) = (svd.u, svd.v_t) else {
        return Err(numeric(what, "the SVD returned no singular vectors"));
    };
    let s = svd.singular_values;
    if s.iter().chain(u.iter()).chain(vt.iter()).any(|x| !x.is_finite()) {
        return Err(numeric(what, "the SVD produced a non-finite value"));
    }
    Ok((u, s, vt))
}

fn spectral_norm(what: &'static str, m: &DMatrix<f64>) -> Result<f64> {
    if m.nrows() == 0 || m.ncols() == 0 {
        return Ok(0.0);
    }
    require_finite(what, m)?;
    let svd = m
        .clone()
        .try_svd_unordered(false, false, f64::EPSILON, MAX_NITER)
        .ok_or_else(|| numeric(what, "the SVD did not converge"))?;
    let s = svd.singular_values.iter().copied().fold(0.0, f64::max);
    if !s.is_finite() || svd.singular_values.iter().any(|x| x.is_nan()) {
        return Err(numeric(what, format!("the spectral norm is {s}")));
    }
    Ok(s)
}

/// Upper bound and attained value of `max_{‖z‖ ≤ 1} ‖F z + g‖²`.
fn trust_region_max(f: &DMatrix<f64>, g: &DVector<f64>) -> Result<(f64, f64)> {
    let h = f.transpose() * f;
    let q = f.transpose() * g;
    let gg = g.dot(g);
    let eig = sym_eigen("FᵀF of the invariance check", &h)?;
    let lam = &eig.eigenvalues;
    let v = &eig.eigenvectors;
    let qt = v.transpose() * &q;
    let lmax = lam.max();
    let scale = lam.abs().max().max(gg).max(1e-300);
    let phi = |mu: f64| -> f64 {
        let mut s = mu + gg;
        for i in 0..lam.len() {
            s += qt[i] * qt[i] / (mu - lam[i]);
        }
        s
    };
    let dphi = |mu: f64| -> f64 {
        let mut s = 1.0;
        for i in 0..lam.len() {
            s -= qt[i] * qt[i] / ((mu - lam[i]) * (mu - lam[i]));
        }
        s
    };
    let mut lo = lmax + 1e-13 * scale;
    let mut hi = lmax + q.norm() + 1e-9 * scale + 1e-300;
    if dphi(lo) >= 0.0 {
        hi = lo;
    } else {
        for _ in 0..200 {
            let mid = 0.5 * (lo + hi);
            if dphi(mid) < 0.0 {
                lo = mid;
            } else {
                hi = mid;
            }
        }
    }
    let mu = hi.max(lmax + 1e-13 * scale);
    // Any μ > λ_max gives a valid bound; pad for the rounding of the eigen-decomposition.
    let upper = phi(mu) * (1.0 + 1e-10) + 1e-14 * scale;
    // Attained: the stationary point and the extreme eigenvectors.
    let mut attained: f64 = 0.0;
    let mut eval = |z: &DVector<f64>| {
        let n = z.norm();
        if n > 0.0 {
            let zz = z / n.max(1.0);
            attained = attained.max((f * &zz + g).norm_squared());
            attained = attained.max((f * (-&zz) + g).norm_squared());
        }
    };
    let mut zs = DVector::zeros(lam.len());
    for i in 0..lam.len() {
        let den = mu - lam[i];
        if den > 0.0 {
            zs[i] = -qt[i] / den;
        }
    }
    eval(&(v * &zs));
    for i in 0..lam.len() {
        eval(&v.column(i).into_owned());
    }
    if q.norm() > 0.0 {
        eval(&(&q / q.norm()));
    }
    if !upper.is_finite() {
        return Err(numeric("the invariance check", format!("the worst case is {upper}")));
    }
    Ok((upper, attained.min(upper)))
}

/// Re-verifies `(D, G, K)` for `problem` (see the module docs).
///
/// # Errors
/// [`AbstractionError::Numeric`] when a decomposition fails or overflows (a `D` that is not
/// positive definite is not an error: the verification fails).
pub fn verify(
    problem: &GriddingProblem,
    d: &DMatrix<f64>,
    g: &DMatrix<f64>,
    k: Option<&DMatrix<f64>>,
) -> Result<Verification> {
    let eps = problem.epsilon;
    let method =
        "exact worst case (trust-region dual bound) per vertex; λ_min(D − CᵀC); r = ε‖G L⁻ᵀ‖₂";
    let fail = |output_margin: f64| Verification {
        verified: false,
        invariance_ratio: f64::INFINITY,
        invariance_ratio_attained: f64::INFINITY,
        output_margin,
        r: f64::INFINITY,
        method,
    };
    let dsym = (d + d.transpose()) * 0.5;
    let ctc = problem.c.transpose() * &problem.c;
    let output_margin = sym_eigen("D − CᵀC", &(&dsym - &ctc))?.eigenvalues.min();
    require_finite("D", &dsym)?;
    let Some(chol) = dsym.clone().cholesky() else {
        return Ok(fail(output_margin));
    };
    let l = chol.l();
    let Some(l_inv) = l.clone().try_inverse() else {
        return Ok(fail(output_margin));
    };
    let l_inv_t = l_inv.transpose();
    let abar = problem.closed_loop(g, k);
    let f = (l.transpose() * &abar * &l_inv_t) * eps;
    let mut worst: f64 = 0.0;
    let mut worst_attained: f64 = 0.0;
    for beta in problem.vertices() {
        let gvec = l.transpose() * &beta;
        let (up, at) = trust_region_max(&f, &gvec)?;
        worst = worst.max(up);
        worst_attained = worst_attained.max(at);
    }
    let invariance_ratio = worst.sqrt() / eps;
    let invariance_ratio_attained = worst_attained.sqrt() / eps;
    let r = eps * spectral_norm("G L⁻ᵀ", &(g * &l_inv_t))? * (1.0 + 1e-12);
    Ok(Verification {
        verified: invariance_ratio <= 1.0 && output_margin >= 0.0 && r.is_finite(),
        invariance_ratio,
        invariance_ratio_attained,
        output_margin,
        r,
        method,
    })
}

/// Verifies a candidate and packages it (shared by the routes).
pub(crate) fn finish_pub(
    problem: &GriddingProblem,
    d: DMatrix<f64>,
    g: DMatrix<f64>,
    k: Option<DMatrix<f64>>,
    r_solver: f64,
    lambda: Option<f64>,
    route: Route,
    solves: usize,
) -> Result<GriddingRelation> {
    let verification = verify(problem, &d, &g, k.as_ref())?;
    let delta = if verification.verified { delta_of_r(verification.r) } else { 1.0 };
    Ok(GriddingRelation {
        epsilon: problem.epsilon,
        delta,
        r: verification.r,
        r_solver,
        lambda,
        d,
        g,
        k,
        route,
        verification,
        solves,
    })
}

/// The norm-bound route (no SDP solver needed); see the module docs.
pub fn norm_bound_relation(problem: &GriddingProblem) -> Result<GriddingRelation> {
    problem.check()?;
    let n = problem.a.nrows();
    if problem.b_w.ncols() != n {
        return Err(AbstractionError::Relation {
            reason: format!(
                "the norm-bound route needs a square B_w (got {}×{})",
                n,
                problem.b_w.ncols()
            ),
        });
    }
    let Some(w) = problem.b_w.clone().try_inverse() else {
        return Err(AbstractionError::Relation {
            reason: "the norm-bound route needs an invertible B_w".into(),
        });
    };
    let ctc = problem.c.transpose() * &problem.c;
    let c = sym_eigen("CᵀC", &ctc)?.eigenvalues.max().max(1e-300) * (1.0 + 1e-12);
    let rho = problem.epsilon / c.sqrt();
    // A margin of 1e-9 so that the padded re-verification passes.
    let kappa = 1.0 - problem.vertex_norm() / rho - 1e-9;
    if !(kappa > 0.0) {
        return Err(AbstractionError::Relation {
            reason: format!(
                "the gridding error ‖β‖ = {:.4} is not below ε/√c = {:.4}: refine the grid or raise ε",
                problem.vertex_norm(),
                rho
            ),
        });
    }
    let project = |m: &DMatrix<f64>| -> Result<DMatrix<f64>> {
        let (u, s, vt) = svd("Ā (projection onto ‖Ā‖₂ ≤ κ)", m)?;
        let s = s.map(|x| x.min(kappa * (1.0 - 1e-12)));
        Ok(u * DMatrix::from_diagonal(&s) * vt)
    };
    let objective =
        |abar: &DMatrix<f64>| spectral_norm("B_w⁻¹ (Ā − A)", &(&w * (abar - &problem.a)));
    let mut abar = project(&problem.a)?;
    let mut best = abar.clone();
    let mut best_val = objective(&abar)?;
    let w_norm = spectral_norm("B_w⁻¹", &w)?.max(1e-300);
    let step0 = 0.5 * (best_val.max(1e-12)) / (w_norm * w_norm);
    for t in 0..4000 {
        let x = &w * (&abar - &problem.a);
        let (u, s, vt) = svd("B_w⁻¹ (Ā − A)", &x)?;
        let imax = s.imax();
        let grad = w.transpose() * (u.column(imax) * vt.row(imax));
        abar = project(&(&abar - grad * (step0 / ((t + 1) as f64).sqrt())))?;
        let val = objective(&abar)?;
        if val < best_val {
            best_val = val;
            best = abar.clone();
        }
    }
    let g = &w * (&best - &problem.a);
    let d = DMatrix::identity(n, n) * c;
    finish_pub(problem, d, g, None, rho * best_val, None, Route::NormBound, 0)
}

/// The gridding relation by the best available route: the LMI line search when the `sdp`
/// feature is on and its solution verifies, else the norm-bound route. The returned
/// [`GriddingRelation::route`] says which.
pub fn gridding_relation(
    problem: &GriddingProblem,
    settings: &LmiSettings,
) -> Result<GriddingRelation> {
    problem.check()?;
    #[cfg(feature = "sdp")]
    {
        match crate::sdp::lmi_relation(problem, settings) {
            Ok(rel) if rel.verification.verified => return Ok(rel),
            Ok(_) | Err(_) => {}
        }
    }
    let _ = settings;
    norm_bound_relation(problem)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn iso(a: f64, b: f64, h: &[f64], eps: f64) -> GriddingProblem {
        let n = h.len();
        GriddingProblem {
            a: DMatrix::identity(n, n) * a,
            b_w: DMatrix::identity(n, n) * b,
            c: DMatrix::identity(n, n),
            error_half_widths: h.to_vec(),
            epsilon: eps,
            feedback: None,
        }
    }

    /// Entries so large that products overflow are errors naming the matrix, never panics
    /// (nalgebra's SVD panics on the NaN such products make; the checked routes do not run it).
    #[test]
    fn huge_entries_are_errors_not_panics() {
        let mut p = iso(0.5, 0.5, &[0.01, 0.01], 0.1);
        p.a = DMatrix::from_row_slice(2, 2, &[1e308, 0.0, 1.0, 1.0]);
        let e = gridding_relation(&p, &LmiSettings::DEFAULT).unwrap_err();
        assert!(e.to_string().contains("A: entry (0, 0) = 1e308"), "{e}");
        let e = norm_bound_relation(&p).unwrap_err();
        assert!(e.to_string().contains("A: entry"), "{e}");
        // Below the entry limit but overflowing in products: a numeric error.
        let m = DMatrix::from_row_slice(2, 2, &[f64::INFINITY, 0.0, 1.0, 1.0]);
        let e = spectral_norm("M", &m).unwrap_err();
        assert!(e.to_string().contains("numerical failure in M"), "{e}");
        let e = sym_eigen("M", &m).unwrap_err();
        assert!(matches!(e, AbstractionError::Numeric { what: "M", .. }), "{e}");
        let big = DMatrix::from_row_slice(2, 2, &[1e300, 1e300, 1e300, 1e300]);
        let e = verify(&p, &DMatrix::identity(2, 2), &big, None);
        assert!(e.is_err() || !e.unwrap().verified);
    }

    #[test]
    fn verification_rejects_a_bad_certificate() {
        let p = iso(0.95, 0.5, &[0.05, 0.05], 0.2);
        // G = 0 leaves Ā = 0.95 I: 0.95·0.2 + 0.0707 > 0.2, not invariant.
        let v = verify(&p, &DMatrix::identity(2, 2), &DMatrix::zeros(2, 2), None).unwrap();
        assert!(!v.verified && v.invariance_ratio > 1.0);
        assert!((v.invariance_ratio - (0.95 + 0.0707107 / 0.2)).abs() < 1e-6);
        // D below CᵀC fails the output check.
        let v =
            verify(&p, &(DMatrix::identity(2, 2) * 0.5), &(DMatrix::identity(2, 2) * -1.0), None)
                .unwrap();
        assert!(!v.verified && v.output_margin < 0.0);
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 12, .. ProptestConfig::default() })]

        /// The norm-bound route reproduces the isotropic closed form (it is optimal there).
        #[test]
        fn norm_bound_matches_isotropic_closed_form(a in 0.3f64..1.2, b in 0.2f64..2.0, h1 in 0.001f64..0.04, h2 in 0.001f64..0.04) {
            let p = iso(a, b, &[h1, h2], 0.2);
            let rel = norm_bound_relation(&p).unwrap();
            let want = isotropic_closed_form_r(a, b, p.vertex_norm(), 0.2);
            prop_assert!(rel.verification.verified);
            prop_assert!(rel.r >= want - 1e-9, "sound: never below the optimum");
            prop_assert!((rel.r - want).abs() <= 1e-4, "r {} vs closed form {}", rel.r, want);
            prop_assert!(rel.delta >= delta_of_r(want) - 1e-9);
        }
    }
}
