//! The general Markov decision process of Definition 1 for additive-noise dynamics.
//!
//! A gMDP is `(X, X₀, U, O, D, t, Y, h)`. Here the kernel is induced by
//! `x⁺ = f(x, u, o, d; θ) + w`:
//!
//! `t(dx⁺ | x, u, o, d; θ) = ∫_W δ_{f(x,u,o,d;θ) + w}(dx⁺) p_w(dw)`,
//!
//! with θ ranging over a parameter box Θ (the model is *uncertain*: a family of kernels).
//! The output map `h` is linear, `y = C x` (a selection of coordinates in the case study),
//! and `Y` carries the Euclidean metric.

use std::sync::Arc;

use nalgebra::DMatrix;
use rand::Rng;

use crate::dynamics::Dynamics;
use crate::error::{CoreError, Result, check_dim, check_finite};
use crate::noise::Noise;
use crate::region::AxisBox;

/// A linear output map `y = C x`.
#[derive(Clone, Debug, PartialEq)]
pub struct OutputMap {
    matrix: DMatrix<f64>,
}

impl OutputMap {
    /// `y = C x`.
    pub fn linear(matrix: DMatrix<f64>) -> Result<Self> {
        check_finite("output matrix", matrix.as_slice())?;
        Ok(Self { matrix })
    }

    /// `y = x[axes]` over a state of dimension `state_dim`.
    ///
    /// # Panics
    /// If an axis is out of range.
    pub fn select(state_dim: usize, axes: &[usize]) -> Self {
        let mut m = DMatrix::zeros(axes.len(), state_dim);
        for (row, &a) in axes.iter().enumerate() {
            assert!(a < state_dim, "output axis {a} out of range");
            m[(row, a)] = 1.0;
        }
        Self { matrix: m }
    }

    /// `y = x`.
    pub fn identity(state_dim: usize) -> Self {
        Self { matrix: DMatrix::identity(state_dim, state_dim) }
    }

    /// C.
    pub fn matrix(&self) -> &DMatrix<f64> {
        &self.matrix
    }

    /// Dimension of y.
    pub fn output_dim(&self) -> usize {
        self.matrix.nrows()
    }

    /// Dimension of x.
    pub fn state_dim(&self) -> usize {
        self.matrix.ncols()
    }

    /// Writes `C x` into `out`.
    pub fn apply(&self, x: &[f64], out: &mut [f64]) {
        assert_eq!(x.len(), self.state_dim(), "x dimension");
        assert_eq!(out.len(), self.output_dim(), "y dimension");
        for i in 0..self.output_dim() {
            out[i] = (0..x.len()).map(|j| self.matrix[(i, j)] * x[j]).sum();
        }
    }
}

/// A gMDP `(X, X₀, U, O, D, t, Y, h)` with additive noise and uncertain parameters θ ∈ Θ.
#[derive(Clone, Debug)]
pub struct Gmdp {
    name: String,
    state_space: AxisBox,
    initial_set: AxisBox,
    input_space: Option<AxisBox>,
    params: Option<AxisBox>,
    dynamics: Arc<dyn Dynamics>,
    noise: Noise,
    output: OutputMap,
}

/// Builder of a [`Gmdp`]; [`GmdpBuilder::build`] checks every size once.
#[derive(Debug)]
pub struct GmdpBuilder {
    name: String,
    dynamics: Arc<dyn Dynamics>,
    noise: Noise,
    state_space: Option<AxisBox>,
    initial_set: Option<AxisBox>,
    input_space: Option<AxisBox>,
    params: Option<AxisBox>,
    output: Option<OutputMap>,
}

impl GmdpBuilder {
    /// The state space X (required; must have positive volume).
    pub fn state_space(mut self, x: AxisBox) -> Self {
        self.state_space = Some(x);
        self
    }
    /// The initial set X₀ ⊆ X (default X).
    pub fn initial_set(mut self, x0: AxisBox) -> Self {
        self.initial_set = Some(x0);
        self
    }
    /// The input space U (required when the dynamics take inputs).
    pub fn input_space(mut self, u: AxisBox) -> Self {
        self.input_space = Some(u);
        self
    }
    /// The parameter box Θ (required when the dynamics take parameters).
    pub fn params(mut self, theta: AxisBox) -> Self {
        self.params = Some(theta);
        self
    }
    /// The output map h (default identity).
    pub fn output(mut self, h: OutputMap) -> Self {
        self.output = Some(h);
        self
    }

    /// Checks sizes and sets, and returns the gMDP.
    pub fn build(self) -> Result<Gmdp> {
        let dims = self.dynamics.dims();
        let state_space = self.state_space.ok_or(CoreError::DimensionMismatch {
            field: "state space",
            expected: dims.state,
            got: 0,
        })?;
        state_space.require_volume("state space")?;
        check_dim("state space", dims.state, state_space.dim())?;
        check_dim("noise", dims.state, self.noise.dim())?;
        let initial_set = self.initial_set.unwrap_or_else(|| state_space.clone());
        check_dim("initial set", dims.state, initial_set.dim())?;
        if !initial_set.is_subset_of(&state_space) {
            return Err(CoreError::OutOfRange {
                field: "initial set",
                value: f64::NAN,
                range: "subsets of the state space",
            });
        }
        match (&self.input_space, dims.input) {
            (None, 0) => {}
            (Some(u), m) => check_dim("input space", m, u.dim())?,
            (None, m) => {
                return Err(CoreError::DimensionMismatch {
                    field: "input space",
                    expected: m,
                    got: 0,
                });
            }
        }
        match (&self.params, dims.param) {
            (None, 0) => {}
            (Some(t), k) => check_dim("parameter box", k, t.dim())?,
            (None, k) => {
                return Err(CoreError::DimensionMismatch {
                    field: "parameter box",
                    expected: k,
                    got: 0,
                });
            }
        }
        let output = self.output.unwrap_or_else(|| OutputMap::identity(dims.state));
        check_dim("output map columns", dims.state, output.state_dim())?;
        Ok(Gmdp {
            name: self.name,
            state_space,
            initial_set,
            input_space: self.input_space,
            params: self.params,
            dynamics: self.dynamics,
            noise: self.noise,
            output,
        })
    }
}

impl Gmdp {
    /// Starts building a gMDP from its dynamics and noise.
    pub fn builder(
        name: impl Into<String>,
        dynamics: Arc<dyn Dynamics>,
        noise: Noise,
    ) -> GmdpBuilder {
        GmdpBuilder {
            name: name.into(),
            dynamics,
            noise,
            state_space: None,
            initial_set: None,
            input_space: None,
            params: None,
            output: None,
        }
    }

    /// Name (for messages and reports).
    pub fn name(&self) -> &str {
        &self.name
    }
    /// X.
    pub fn state_space(&self) -> &AxisBox {
        &self.state_space
    }
    /// X₀.
    pub fn initial_set(&self) -> &AxisBox {
        &self.initial_set
    }
    /// U, if the system has inputs.
    pub fn input_space(&self) -> Option<&AxisBox> {
        self.input_space.as_ref()
    }
    /// Θ, if the system has uncertain parameters.
    pub fn params(&self) -> Option<&AxisBox> {
        self.params.as_ref()
    }
    /// f.
    pub fn dynamics(&self) -> &Arc<dyn Dynamics> {
        &self.dynamics
    }
    /// The law of w.
    pub fn noise(&self) -> &Noise {
        &self.noise
    }
    /// h.
    pub fn output(&self) -> &OutputMap {
        &self.output
    }
    /// Dimension of x.
    pub fn state_dim(&self) -> usize {
        self.state_space.dim()
    }
    /// Dimension of u.
    pub fn input_dim(&self) -> usize {
        self.dynamics.dims().input
    }
    /// Dimension of o.
    pub fn observation_dim(&self) -> usize {
        self.dynamics.dims().observation
    }
    /// Dimension of d.
    pub fn disturbance_dim(&self) -> usize {
        self.dynamics.dims().disturbance
    }
    /// Number of uncertain parameters.
    pub fn param_dim(&self) -> usize {
        self.dynamics.dims().param
    }

    /// The nominal successor `f(x, u, o, d; θ)` (the mean when the noise is centred).
    pub fn mean(&self, x: &[f64], u: &[f64], o: &[f64], d: &[f64], theta: &[f64], out: &mut [f64]) {
        self.dynamics.eval(x, u, o, d, theta, out)
    }

    /// Draws `x⁺ ~ t(· | x, u, o, d; θ)` into `out`.
    pub fn sample_next<R: Rng + ?Sized>(
        &self,
        x: &[f64],
        u: &[f64],
        o: &[f64],
        d: &[f64],
        theta: &[f64],
        rng: &mut R,
        out: &mut [f64],
    ) {
        self.dynamics.eval(x, u, o, d, theta, out);
        let n = out.len();
        let mut w = [0.0f64; 32];
        let mut wv;
        let w: &mut [f64] = if n <= 32 {
            &mut w[..n]
        } else {
            wv = vec![0.0; n];
            &mut wv
        };
        self.noise.sample(rng, w);
        for i in 0..n {
            out[i] += w[i];
        }
    }

    /// `t(Q | x, u, o, d; θ)` for a box Q, when the noise is independent per axis.
    pub fn box_mass(
        &self,
        x: &[f64],
        u: &[f64],
        o: &[f64],
        d: &[f64],
        theta: &[f64],
        region: &AxisBox,
    ) -> Option<f64> {
        let mut mean = vec![0.0; self.state_dim()];
        self.dynamics.eval(x, u, o, d, theta, &mut mean);
        self.noise.box_mass(&mean, region)
    }

    /// `y = h(x)` into `out`.
    pub fn output_of(&self, x: &[f64], out: &mut [f64]) {
        self.output.apply(x, out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dynamics::LinearDynamics;
    use crate::noise::Covariance;

    fn one_d() -> GmdpBuilder {
        let dynamics = LinearDynamics::new(DMatrix::from_element(1, 1, 0.9))
            .unwrap()
            .with_input(DMatrix::from_element(1, 1, 0.5))
            .unwrap();
        Gmdp::builder(
            "carpark1d",
            Arc::new(dynamics),
            Noise::Gaussian(Covariance::from_variances(&[1.0]).unwrap()),
        )
    }

    #[test]
    fn build_checks_sizes() {
        let x = AxisBox::new(vec![-10.0], vec![10.0]).unwrap();
        let u = AxisBox::new(vec![-1.0], vec![1.0]).unwrap();
        assert!(one_d().state_space(x.clone()).input_space(u.clone()).build().is_ok());
        assert!(matches!(
            one_d().state_space(x.clone()).build(),
            Err(CoreError::DimensionMismatch { field: "input space", .. })
        ));
        assert!(matches!(
            one_d().input_space(u.clone()).build(),
            Err(CoreError::DimensionMismatch { field: "state space", .. })
        ));
        assert!(
            one_d()
                .state_space(x)
                .input_space(u)
                .initial_set(AxisBox::new(vec![-20.0], vec![0.0]).unwrap())
                .build()
                .is_err()
        );
    }

    #[test]
    fn box_mass_of_kernel() {
        let m = one_d()
            .state_space(AxisBox::new(vec![-10.0], vec![10.0]).unwrap())
            .input_space(AxisBox::new(vec![-1.0], vec![1.0]).unwrap())
            .build()
            .unwrap();
        let q = AxisBox::new(vec![0.0], vec![1e9]).unwrap();
        // mean 0.9·1 + 0.5·(−1.8) = 0, so the half line has mass ½.
        let p = m.box_mass(&[1.0], &[-1.8], &[], &[], &[], &q).unwrap();
        assert!((p - 0.5).abs() < 1e-15);
    }
}
