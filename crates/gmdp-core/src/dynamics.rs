//! Additive-noise dynamics `x⁺ = f(x, u, o, d; θ) + w`.
//!
//! `f` is either linear in `(x, u, o, d)` with a state matrix affine in the parameters,
//! `A(θ) = A₀ + Σₖ θₖ Aₖ` ([`LinearDynamics`]), or an arbitrary Rust function
//! ([`FnDynamics`]). The noise `w` lives in [`crate::noise`].

use std::fmt;
use std::sync::Arc;

use nalgebra::{DMatrix, DVector};

use crate::error::{Result, check_dim, check_finite};

/// Sizes of the arguments of a dynamics map.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Dims {
    /// Dimension of x.
    pub state: usize,
    /// Dimension of u (0 for autonomous systems).
    pub input: usize,
    /// Dimension of the observation o (0 when nothing is observed).
    pub observation: usize,
    /// Dimension of the disturbance d (0 without adversary).
    pub disturbance: usize,
    /// Number of uncertain parameters θ.
    pub param: usize,
}

/// The deterministic part `f(x, u, o, d; θ)` of additive-noise dynamics.
pub trait Dynamics: Send + Sync + fmt::Debug {
    /// Argument sizes.
    fn dims(&self) -> Dims;

    /// Writes `f(x, u, o, d; θ)` into `out`.
    ///
    /// # Panics
    /// On argument sizes different from [`Dynamics::dims`] (caller bug).
    fn eval(&self, x: &[f64], u: &[f64], o: &[f64], d: &[f64], theta: &[f64], out: &mut [f64]);

    /// The linear structure, when there is one.
    fn as_linear(&self) -> Option<&LinearDynamics> {
        None
    }

    /// The components of `f` as symbolic expressions, when the map has them (linear maps
    /// and [`crate::expr::ExprDynamics`]); relation checks prove properties of these.
    fn exprs(&self) -> Option<Vec<crate::expr::Expr>> {
        self.as_linear().map(LinearDynamics::exprs)
    }
}

/// `f = A(θ) x + B u + E o + G d + c` with `A(θ) = A₀ + Σₖ θₖ Aₖ`.
#[derive(Clone, Debug, PartialEq)]
pub struct LinearDynamics {
    a: DMatrix<f64>,
    param_terms: Vec<DMatrix<f64>>,
    b: DMatrix<f64>,
    e: DMatrix<f64>,
    g: DMatrix<f64>,
    c: DVector<f64>,
}

impl LinearDynamics {
    /// `x⁺ = A x` (no input, observation, disturbance or parameter yet).
    pub fn new(a: DMatrix<f64>) -> Result<Self> {
        let n = a.nrows();
        check_dim("A columns", n, a.ncols())?;
        check_finite("A", a.as_slice())?;
        Ok(Self {
            a,
            param_terms: Vec::new(),
            b: DMatrix::zeros(n, 0),
            e: DMatrix::zeros(n, 0),
            g: DMatrix::zeros(n, 0),
            c: DVector::zeros(n),
        })
    }

    /// Adds the input matrix B (n × m).
    pub fn with_input(mut self, b: DMatrix<f64>) -> Result<Self> {
        check_dim("B rows", self.n(), b.nrows())?;
        check_finite("B", b.as_slice())?;
        self.b = b;
        Ok(self)
    }

    /// Adds the observation matrix E (n × p).
    pub fn with_observation(mut self, e: DMatrix<f64>) -> Result<Self> {
        check_dim("E rows", self.n(), e.nrows())?;
        check_finite("E", e.as_slice())?;
        self.e = e;
        Ok(self)
    }

    /// Adds the disturbance matrix G (n × q).
    pub fn with_disturbance(mut self, g: DMatrix<f64>) -> Result<Self> {
        check_dim("G rows", self.n(), g.nrows())?;
        check_finite("G", g.as_slice())?;
        self.g = g;
        Ok(self)
    }

    /// Adds a parameter θₖ whose coefficient in the state matrix is `a_k`.
    pub fn with_param_term(mut self, a_k: DMatrix<f64>) -> Result<Self> {
        check_dim("parameter term rows", self.n(), a_k.nrows())?;
        check_dim("parameter term columns", self.n(), a_k.ncols())?;
        check_finite("parameter term", a_k.as_slice())?;
        self.param_terms.push(a_k);
        Ok(self)
    }

    /// Adds a constant offset c.
    pub fn with_offset(mut self, c: DVector<f64>) -> Result<Self> {
        check_dim("offset", self.n(), c.len())?;
        check_finite("offset", c.as_slice())?;
        self.c = c;
        Ok(self)
    }

    fn n(&self) -> usize {
        self.a.nrows()
    }

    /// `A(θ) = A₀ + Σₖ θₖ Aₖ`.
    pub fn state_matrix(&self, theta: &[f64]) -> DMatrix<f64> {
        assert_eq!(theta.len(), self.param_terms.len(), "parameter dimension");
        let mut a = self.a.clone();
        for (t, ak) in theta.iter().zip(&self.param_terms) {
            a += ak * *t;
        }
        a
    }

    /// The constant part A₀.
    pub fn base_state_matrix(&self) -> &DMatrix<f64> {
        &self.a
    }

    /// The coefficients Aₖ.
    pub fn param_terms(&self) -> &[DMatrix<f64>] {
        &self.param_terms
    }

    /// B.
    pub fn input_matrix(&self) -> &DMatrix<f64> {
        &self.b
    }

    /// E.
    pub fn observation_matrix(&self) -> &DMatrix<f64> {
        &self.e
    }

    /// G.
    pub fn disturbance_matrix(&self) -> &DMatrix<f64> {
        &self.g
    }

    /// c.
    pub fn offset(&self) -> &DVector<f64> {
        &self.c
    }
}

impl Dynamics for LinearDynamics {
    fn dims(&self) -> Dims {
        Dims {
            state: self.n(),
            input: self.b.ncols(),
            observation: self.e.ncols(),
            disturbance: self.g.ncols(),
            param: self.param_terms.len(),
        }
    }

    fn eval(&self, x: &[f64], u: &[f64], o: &[f64], d: &[f64], theta: &[f64], out: &mut [f64]) {
        let dims = self.dims();
        assert_eq!(x.len(), dims.state, "x dimension");
        assert_eq!(u.len(), dims.input, "u dimension");
        assert_eq!(o.len(), dims.observation, "o dimension");
        assert_eq!(d.len(), dims.disturbance, "d dimension");
        assert_eq!(theta.len(), dims.param, "θ dimension");
        assert_eq!(out.len(), dims.state, "output dimension");
        let n = dims.state;
        for i in 0..n {
            let mut s = self.c[i];
            for j in 0..n {
                let mut aij = self.a[(i, j)];
                for (t, ak) in theta.iter().zip(&self.param_terms) {
                    aij += t * ak[(i, j)];
                }
                s += aij * x[j];
            }
            for j in 0..u.len() {
                s += self.b[(i, j)] * u[j];
            }
            for j in 0..o.len() {
                s += self.e[(i, j)] * o[j];
            }
            for j in 0..d.len() {
                s += self.g[(i, j)] * d[j];
            }
            out[i] = s;
        }
    }

    fn as_linear(&self) -> Option<&LinearDynamics> {
        Some(self)
    }
}

/// The signature of a dynamics function: `(x, u, o, d, θ, out)`.
pub type DynamicsFn = dyn Fn(&[f64], &[f64], &[f64], &[f64], &[f64], &mut [f64]) + Send + Sync;

/// Dynamics given by a Rust function.
#[derive(Clone)]
pub struct FnDynamics {
    name: String,
    dims: Dims,
    f: Arc<DynamicsFn>,
}

impl FnDynamics {
    /// Wraps `f`; `name` appears in debug output.
    pub fn new(name: impl Into<String>, dims: Dims, f: Arc<DynamicsFn>) -> Self {
        Self { name: name.into(), dims, f }
    }
}

impl fmt::Debug for FnDynamics {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("FnDynamics").field("name", &self.name).field("dims", &self.dims).finish()
    }
}

impl Dynamics for FnDynamics {
    fn dims(&self) -> Dims {
        self.dims
    }

    fn eval(&self, x: &[f64], u: &[f64], o: &[f64], d: &[f64], theta: &[f64], out: &mut [f64]) {
        assert_eq!(x.len(), self.dims.state, "x dimension");
        assert_eq!(u.len(), self.dims.input, "u dimension");
        assert_eq!(o.len(), self.dims.observation, "o dimension");
        assert_eq!(d.len(), self.dims.disturbance, "d dimension");
        assert_eq!(theta.len(), self.dims.param, "θ dimension");
        assert_eq!(out.len(), self.dims.state, "output dimension");
        (self.f)(x, u, o, d, theta, out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn linear_with_parameter() {
        // x⁺ = [[0, 0], [0, θ]] x + [1, 0]ᵀ u
        let dynamics = LinearDynamics::new(DMatrix::zeros(2, 2))
            .unwrap()
            .with_param_term(DMatrix::from_row_slice(2, 2, &[0.0, 0.0, 0.0, 1.0]))
            .unwrap()
            .with_input(DMatrix::from_row_slice(2, 1, &[1.0, 0.0]))
            .unwrap();
        let mut out = [0.0; 2];
        dynamics.eval(&[1.0, 2.0], &[3.0], &[], &[], &[0.5], &mut out);
        assert_eq!(out, [3.0, 1.0]);
        assert_eq!(dynamics.state_matrix(&[0.5])[(1, 1)], 0.5);
        assert!(LinearDynamics::new(DMatrix::zeros(2, 3)).is_err());
        assert!(
            LinearDynamics::new(DMatrix::zeros(2, 2))
                .unwrap()
                .with_input(DMatrix::zeros(3, 1))
                .is_err()
        );
    }
}
