//! The LMI route of the gridding relation (feature `sdp`): clarabel SDPs with PSD cones.
//!
//! For a fixed λ ∈ (0, 1) the SDP in `M = D⁻¹`, `L = G M`, `Q = K M` and `t = r²` is
//!
//! ```text
//! minimise t  subject to
//!   [[M, M Cᵀ], [C M, (1 − η) I]] ⪰ 0                         (D ⪰ CᵀC / (1 − η))
//!   [[M, ε Lᵀ], [ε L, t I]] ⪰ 0                               (t M ⪰ ε² LᵀL, i.e. ‖G e‖ ≤ r)
//!   [[λM, 0, (ĀM)ᵀ], [0, (1 − λ) ε², βᵀ], [ĀM, β, M]] ⪰ 0    for every vertex β (scaled by 1 + η)
//!   [[M, ε Qᵀ], [ε Q, k² I]] ⪰ 0                              (with feedback: ‖K e‖ ≤ k)
//! ```
//!
//! with `ĀM = A M + B_w L + B Q`; the last family is the S-procedure form of the invariance.
//! A coarse grid over λ followed by golden-section refinement picks the λ with the smallest
//! `t`. The result is re-verified by [`crate::relation::verify`].

use std::collections::BTreeMap;

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};
use nalgebra::DMatrix;

use crate::error::{AbstractionError, Result};
use crate::relation::{GriddingProblem, GriddingRelation, LmiSettings, Route};

/// An affine scalar `c + Σ coeff · x_var`.
#[derive(Clone, Debug, Default)]
struct Aff {
    c: f64,
    terms: Vec<(usize, f64)>,
}

impl Aff {
    fn constant(c: f64) -> Self {
        Aff { c, terms: Vec::new() }
    }
    fn var(v: usize, coeff: f64) -> Self {
        Aff { c: 0.0, terms: vec![(v, coeff)] }
    }
    fn add(&mut self, other: &Aff, scale: f64) {
        self.c += scale * other.c;
        self.terms.extend(other.terms.iter().map(|(v, k)| (*v, k * scale)));
    }
    fn scaled(&self, s: f64) -> Aff {
        let mut a = Aff::default();
        a.add(self, s);
        a
    }
}

/// Variable layout.
struct Vars {
    n: usize,
    p: usize,
    m: usize,
    l_off: usize,
    q_off: usize,
    t: usize,
    total: usize,
}

impl Vars {
    fn new(n: usize, p: usize, m: usize) -> Self {
        let n_m = n * (n + 1) / 2;
        let l_off = n_m;
        let q_off = l_off + p * n;
        let t = q_off + m * n;
        Vars { n, p, m, l_off, q_off, t, total: t + 1 }
    }
    fn m(&self, i: usize, j: usize) -> Aff {
        let (r, c) = if i <= j { (i, j) } else { (j, i) };
        Aff::var(c * (c + 1) / 2 + r, 1.0)
    }
    fn l(&self, i: usize, j: usize) -> Aff {
        Aff::var(self.l_off + i + j * self.p, 1.0)
    }
    fn q(&self, i: usize, j: usize) -> Aff {
        Aff::var(self.q_off + i + j * self.m, 1.0)
    }
}

/// Collects PSD constraints in clarabel's `s = b − A x ∈ K` form.
#[derive(Default)]
struct Problem {
    rows: usize,
    a: BTreeMap<(usize, usize), f64>,
    b: Vec<f64>,
    cones: Vec<SupportedConeT<f64>>,
}

impl Problem {
    /// Adds `F ⪰ 0` for the symmetric affine matrix given by its upper triangle.
    fn psd(&mut self, f: &[Vec<Aff>]) {
        let k = f.len();
        let sqrt2 = std::f64::consts::SQRT_2;
        for j in 0..k {
            for i in 0..=j {
                let scale = if i == j { 1.0 } else { sqrt2 };
                let e = &f[i][j];
                let row = self.rows;
                self.b.push(scale * e.c);
                for &(v, coeff) in &e.terms {
                    *self.a.entry((row, v)).or_insert(0.0) -= scale * coeff;
                }
                self.rows += 1;
            }
        }
        self.cones.push(SupportedConeT::PSDTriangleConeT(k));
    }
}

fn block(k: usize) -> Vec<Vec<Aff>> {
    vec![vec![Aff::default(); k]; k]
}

/// `(A M + B_w L + B Q)[i][j]`.
fn abar_m(problem: &GriddingProblem, vars: &Vars, i: usize, j: usize) -> Aff {
    let mut e = Aff::default();
    for k in 0..vars.n {
        if problem.a[(i, k)] != 0.0 {
            e.add(&vars.m(k, j), problem.a[(i, k)]);
        }
    }
    for k in 0..vars.p {
        if problem.b_w[(i, k)] != 0.0 {
            e.add(&vars.l(k, j), problem.b_w[(i, k)]);
        }
    }
    if let Some(f) = &problem.feedback {
        for k in 0..vars.m {
            if f.b[(i, k)] != 0.0 {
                e.add(&vars.q(k, j), f.b[(i, k)]);
            }
        }
    }
    e
}

struct Solution {
    t: f64,
    x: Vec<f64>,
}

fn solve_at(problem: &GriddingProblem, vars: &Vars, lambda: f64, tighten: f64) -> Option<Solution> {
    let n = vars.n;
    let ny = problem.c.nrows();
    let eps = problem.epsilon;
    let mut prob = Problem::default();
    // Output: [[M, M Cᵀ], [C M, (1 − η) I]].
    let mut f = block(n + ny);
    for i in 0..n {
        for j in i..n {
            f[i][j] = vars.m(i, j);
        }
        for r in 0..ny {
            let mut e = Aff::default();
            for k in 0..n {
                if problem.c[(r, k)] != 0.0 {
                    e.add(&vars.m(i, k), problem.c[(r, k)]);
                }
            }
            f[i][n + r] = e;
        }
    }
    for r in 0..ny {
        f[n + r][n + r] = Aff::constant(1.0 - tighten);
    }
    prob.psd(&f);
    // r bound: [[M, ε Lᵀ], [ε L, t I]].
    let p = vars.p;
    let mut f = block(n + p);
    for i in 0..n {
        for j in i..n {
            f[i][j] = vars.m(i, j);
        }
        for r in 0..p {
            f[i][n + r] = vars.l(r, i).scaled(eps);
        }
    }
    for r in 0..p {
        f[n + r][n + r] = Aff::var(vars.t, 1.0);
    }
    prob.psd(&f);
    // Feedback bound.
    if let Some(fb) = &problem.feedback {
        let m = vars.m;
        let mut f = block(n + m);
        for i in 0..n {
            for j in i..n {
                f[i][j] = vars.m(i, j);
            }
            for r in 0..m {
                f[i][n + r] = vars.q(r, i).scaled(eps);
            }
        }
        for r in 0..m {
            f[n + r][n + r] = Aff::constant(fb.bound * fb.bound);
        }
        prob.psd(&f);
    }
    // Invariance per vertex.
    let am: Vec<Vec<Aff>> =
        (0..n).map(|i| (0..n).map(|j| abar_m(problem, vars, i, j)).collect()).collect();
    for beta in problem.vertices() {
        let beta = beta * (1.0 + tighten);
        let k = 2 * n + 1;
        let mut f = block(k);
        for i in 0..n {
            for j in i..n {
                f[i][j] = vars.m(i, j).scaled(lambda);
            }
        }
        f[n][n] = Aff::constant((1.0 - lambda) * eps * eps);
        // Column block (ĀM)ᵀ at rows 0..n, columns n+1..2n+1: entry (i, n+1+r) = (ĀM)[r][i].
        for i in 0..n {
            for r in 0..n {
                f[i][n + 1 + r] = am[r][i].clone();
            }
        }
        for r in 0..n {
            f[n][n + 1 + r] = Aff::constant(beta[r]);
        }
        for i in 0..n {
            for j in i..n {
                f[n + 1 + i][n + 1 + j] = vars.m(i, j);
            }
        }
        prob.psd(&f);
    }
    let (mut ii, mut jj, mut vv) = (Vec::new(), Vec::new(), Vec::new());
    for (&(r, c), &v) in &prob.a {
        if v != 0.0 {
            ii.push(r);
            jj.push(c);
            vv.push(v);
        }
    }
    let a = CscMatrix::new_from_triplets(prob.rows, vars.total, ii, jj, vv);
    let pmat = CscMatrix::zeros((vars.total, vars.total));
    let mut q = vec![0.0; vars.total];
    q[vars.t] = 1.0;
    let settings = DefaultSettingsBuilder::default().verbose(false).max_iter(200).build().ok()?;
    let mut solver = DefaultSolver::new(&pmat, &q, &a, &prob.b, &prob.cones, settings).ok()?;
    solver.solve();
    match solver.solution.status {
        SolverStatus::Solved | SolverStatus::AlmostSolved => {
            let x = solver.solution.x.clone();
            let t = x[vars.t];
            if t.is_finite() { Some(Solution { t: t.max(0.0), x }) } else { None }
        }
        _ => None,
    }
}

fn extract(
    problem: &GriddingProblem,
    vars: &Vars,
    x: &[f64],
) -> Option<(DMatrix<f64>, DMatrix<f64>, Option<DMatrix<f64>>)> {
    let n = vars.n;
    let m = DMatrix::from_fn(n, n, |i, j| {
        let (r, c) = if i <= j { (i, j) } else { (j, i) };
        x[c * (c + 1) / 2 + r]
    });
    let m_inv = m.clone().try_inverse()?;
    let d = (&m_inv + m_inv.transpose()) * 0.5;
    let l = DMatrix::from_fn(vars.p, n, |i, j| x[vars.l_off + i + j * vars.p]);
    let g = &l * &m_inv;
    let k = problem.feedback.as_ref().map(|_| {
        let q = DMatrix::from_fn(vars.m, n, |i, j| x[vars.q_off + i + j * vars.m]);
        q * &m_inv
    });
    Some((d, g, k))
}

unsafe extern "C" {
    /// OpenBLAS' global thread count (the system library that `openblas-src` links).
    fn openblas_set_num_threads(num_threads: std::ffi::c_int);
}

/// Keeps OpenBLAS on one thread, process-wide, before this crate's first LAPACK call.
///
/// Determinism: OpenBLAS picks its thread count from the core count (or
/// `OPENBLAS_NUM_THREADS`), and its blocked factorisations round differently with it; δ₃ then
/// moved in the tenth digit between 1 and 2 BLAS threads (and p_robust with it). One thread
/// makes δ₃ the same on every machine. The SDPs have a few dozen rows, so nothing is lost.
fn single_threaded_blas() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    // SAFETY: a setter of an OpenBLAS global; any argument ≥ 1 is valid.
    ONCE.call_once(|| unsafe { openblas_set_num_threads(1) });
}

/// The LMI line search (see the module docs); the result is re-verified.
pub(crate) fn lmi_relation(
    problem: &GriddingProblem,
    settings: &LmiSettings,
) -> Result<GriddingRelation> {
    problem.check()?;
    single_threaded_blas();
    let n = problem.a.nrows();
    let m = problem.feedback.as_ref().map_or(0, |f| f.b.ncols());
    let vars = Vars::new(n, problem.b_w.ncols(), m);
    let mut tighten = settings.tighten;
    let mut last_err = String::new();
    for _attempt in 0..4 {
        let mut solves = 0usize;
        let mut eval = |lambda: f64| -> f64 {
            solves += 1;
            solve_at(problem, &vars, lambda, tighten).map_or(f64::INFINITY, |s| s.t)
        };
        let k = settings.lambda_grid.max(1);
        let lambdas: Vec<f64> = (1..=k).map(|i| i as f64 / (k + 1) as f64).collect();
        let values: Vec<f64> = lambdas.iter().map(|&l| eval(l)).collect();
        let (best_i, best_t) = values
            .iter()
            .enumerate()
            .fold((0, f64::INFINITY), |acc, (i, &v)| if v < acc.1 { (i, v) } else { acc });
        if !best_t.is_finite() {
            return Err(AbstractionError::Relation {
                reason: format!(
                    "the LMIs are infeasible for every λ (ε = {} against the gridding error ‖β‖ = {:.4}): refine the grid or raise ε",
                    problem.epsilon,
                    problem.vertex_norm()
                ),
            });
        }
        // Golden-section refinement on the bracket around the best coarse λ.
        let mut lo = if best_i == 0 { 1e-6 } else { lambdas[best_i - 1] };
        let mut hi = if best_i + 1 == k { 1.0 - 1e-6 } else { lambdas[best_i + 1] };
        let phi = 0.5 * (5f64.sqrt() - 1.0);
        let mut x1 = hi - phi * (hi - lo);
        let mut x2 = lo + phi * (hi - lo);
        let mut f1 = eval(x1);
        let mut f2 = eval(x2);
        let (mut best_l, mut best_v) = (lambdas[best_i], best_t);
        for _ in 0..settings.refine_steps {
            if f1 < f2 {
                hi = x2;
                x2 = x1;
                f2 = f1;
                x1 = hi - phi * (hi - lo);
                f1 = eval(x1);
            } else {
                lo = x1;
                x1 = x2;
                f1 = f2;
                x2 = lo + phi * (hi - lo);
                f2 = eval(x2);
            }
            for (x, f) in [(x1, f1), (x2, f2)] {
                if f < best_v {
                    best_v = f;
                    best_l = x;
                }
            }
        }
        let Some(sol) = solve_at(problem, &vars, best_l, tighten) else {
            last_err = format!("the SDP at λ = {best_l} failed on the final solve");
            tighten *= 10.0;
            continue;
        };
        solves += 1;
        let Some((d, g, kmat)) = extract(problem, &vars, &sol.x) else {
            last_err = "the SDP returned a singular D⁻¹".into();
            tighten *= 10.0;
            continue;
        };
        let rel = crate::relation::finish_pub(
            problem,
            d,
            g,
            kmat,
            sol.t.sqrt(),
            Some(best_l),
            Route::Lmi,
            solves,
        )?;
        if rel.verification.verified {
            return Ok(rel);
        }
        last_err = format!(
            "solution did not verify (invariance ratio {}, output margin {})",
            rel.verification.invariance_ratio, rel.verification.output_margin
        );
        tighten *= 10.0;
    }
    Err(AbstractionError::Relation { reason: format!("LMI route: {last_err}") })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::relation::{delta_of_r, isotropic_closed_form_r};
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

    proptest! {
        #![proptest_config(ProptestConfig { cases: 6, .. ProptestConfig::default() })]

        /// The LMI route reproduces the isotropic closed form to 1e-4 (a ≤ 1, where `D = I` is
        /// optimal; see `lmi_shrinks_the_ellipsoid_for_unstable_a` for a > 1).
        #[test]
        fn lmi_matches_isotropic_closed_form(a in 0.3f64..1.0, b in 0.2f64..2.0, h1 in 0.002f64..0.04, h2 in 0.002f64..0.04) {
            let p = iso(a, b, &[h1, h2], 0.2);
            let rel = lmi_relation(&p, &LmiSettings::DEFAULT).unwrap();
            let want = isotropic_closed_form_r(a, b, p.vertex_norm(), 0.2);
            prop_assert!(rel.verification.verified);
            prop_assert_eq!(rel.route, Route::Lmi);
            prop_assert!((rel.r - want).abs() <= 1e-4, "LMI r {} vs closed form {}", rel.r, want);
            prop_assert!(rel.delta >= delta_of_r(want) - 1e-6);
        }
    }

    /// For a > 1 the LMI may take D ≻ I (a smaller relation), which the D = I closed form
    /// cannot: the optimum over `D = d I` is `r = a ‖β‖ / b` (Ā → 0, ellipsoid → ‖β‖), below the
    /// closed form `(‖β‖ + (a − 1) ε) / b`.
    #[test]
    fn lmi_shrinks_the_ellipsoid_for_unstable_a() {
        let (a, b) = (1.0855, 0.2);
        let p = iso(a, b, &[0.002, 0.002], 0.2);
        let rel = lmi_relation(&p, &LmiSettings::DEFAULT).unwrap();
        let d_identity = isotropic_closed_form_r(a, b, p.vertex_norm(), 0.2);
        let shrunk = a * p.vertex_norm() / b;
        assert!(rel.verification.verified);
        assert!(rel.r < d_identity);
        assert!((rel.r - shrunk).abs() <= 1e-3 * shrunk + 1e-6, "r {} vs a‖β‖/b {}", rel.r, shrunk);
        assert!(rel.d[(0, 0)] > 10.0, "D grows: {}", rel.d);
    }

    /// A non-isotropic case: the LMI route is never worse than the norm-bound route.
    #[test]
    fn lmi_beats_norm_bound_on_a_coupled_system() {
        let p = GriddingProblem {
            a: DMatrix::from_row_slice(2, 2, &[0.8, 0.0, 0.5, 1.0]),
            b_w: DMatrix::from_diagonal(&nalgebra::DVector::from_vec(vec![0.45, 0.32])),
            c: DMatrix::identity(2, 2),
            error_half_widths: vec![0.0112, 0.013],
            epsilon: 0.2,
            feedback: None,
        };
        let lmi = lmi_relation(&p, &LmiSettings::DEFAULT).unwrap();
        let nb = crate::relation::norm_bound_relation(&p).unwrap();
        assert!(lmi.verification.verified && nb.verification.verified);
        assert!(lmi.r <= nb.r + 1e-6, "lmi {} norm-bound {}", lmi.r, nb.r);
        assert!(lmi.lambda.unwrap() > 0.0 && lmi.lambda.unwrap() < 1.0);
    }
}
