//! Compiled expressions: dynamics and adversaries whose numerics are their symbolic form.
//!
//! A [`Program`] is the postfix form of an [`Expr`], evaluated on a small stack without
//! allocation. [`ExprDynamics`] (a [`Dynamics`]) and [`ExprAdversaryFamily`] (an
//! [`AdversaryFamily`]) keep their expressions next to the compiled programs, so a relation
//! check that reads the expressions (through [`Dynamics::exprs`] or
//! [`AdversaryFamily::exprs`]) reasons about exactly the maps that simulate.

use std::fmt;

use super::{Expr, ExprView, Fun, Fun2, Slot};
use crate::adversary::AdversaryFamily;
use crate::dynamics::{Dims, Dynamics, LinearDynamics};
use crate::error::{CoreError, Result};

#[derive(Clone, Copy, Debug)]
enum Op {
    Const(f64),
    Load(Slot, u32),
    Add,
    Mul,
    Div,
    Neg,
    Recip,
    Cos,
    Sin,
    Fun(Fun),
    Fun2(Fun2),
}

/// The compiled (postfix) form of an expression.
#[derive(Clone, Debug)]
pub struct Program {
    ops: Vec<Op>,
    max_depth: usize,
}

const STACK: usize = 32;

impl Program {
    /// Compiles `expr`.
    pub fn compile(expr: &Expr) -> Self {
        let mut ops = Vec::new();
        let mut depth = 0usize;
        let mut max_depth = 0usize;
        expr.visit_postfix(&mut |v| {
            let op = match v {
                ExprView::Const(c) => Op::Const(*c),
                ExprView::Var(var) => Op::Load(var.slot, var.index),
                ExprView::Add => Op::Add,
                ExprView::Mul => Op::Mul,
                ExprView::Div => Op::Div,
                ExprView::Neg => Op::Neg,
                ExprView::Recip => Op::Recip,
                ExprView::Cos => Op::Cos,
                ExprView::Sin => Op::Sin,
                ExprView::Fun(g) => Op::Fun(*g),
                ExprView::Fun2(g) => Op::Fun2(*g),
            };
            match op {
                Op::Const(_) | Op::Load(..) => depth += 1,
                Op::Add | Op::Mul | Op::Div | Op::Fun2(_) => depth -= 1,
                _ => {}
            }
            max_depth = max_depth.max(depth);
            ops.push(op);
        });
        Self { ops, max_depth }
    }

    /// Evaluates with variables read from the argument slices (`args[slot]`).
    ///
    /// # Panics
    /// If a variable lies outside its slice (caller bug; [`ExprDynamics::new`] rules it out).
    pub fn eval(&self, args: &SlotArgs<'_>) -> f64 {
        let mut fixed = [0.0f64; STACK];
        let mut heap;
        let stack: &mut [f64] = if self.max_depth <= STACK {
            &mut fixed
        } else {
            heap = vec![0.0; self.max_depth];
            &mut heap
        };
        let mut top = 0usize;
        for op in &self.ops {
            match *op {
                Op::Const(c) => {
                    stack[top] = c;
                    top += 1;
                }
                Op::Load(slot, i) => {
                    stack[top] = args.get(slot)[i as usize];
                    top += 1;
                }
                Op::Add => {
                    top -= 1;
                    stack[top - 1] += stack[top];
                }
                Op::Mul => {
                    top -= 1;
                    stack[top - 1] *= stack[top];
                }
                Op::Div => {
                    top -= 1;
                    stack[top - 1] /= stack[top];
                }
                Op::Neg => stack[top - 1] = -stack[top - 1],
                Op::Recip => stack[top - 1] = 1.0 / stack[top - 1],
                Op::Cos => stack[top - 1] = stack[top - 1].cos(),
                Op::Sin => stack[top - 1] = stack[top - 1].sin(),
                Op::Fun(g) => stack[top - 1] = g.eval(stack[top - 1]),
                Op::Fun2(g) => {
                    top -= 1;
                    stack[top - 1] = g.eval(stack[top - 1], stack[top]);
                }
            }
        }
        debug_assert_eq!(top, 1);
        stack[0]
    }
}

/// The argument slices of a compiled evaluation, one per [`Slot`].
#[derive(Clone, Copy, Debug, Default)]
pub struct SlotArgs<'a> {
    /// x.
    pub state: &'a [f64],
    /// u.
    pub input: &'a [f64],
    /// o.
    pub observation: &'a [f64],
    /// d.
    pub disturbance: &'a [f64],
    /// θ.
    pub param: &'a [f64],
    /// η.
    pub hidden: &'a [f64],
    /// Auxiliary variables.
    pub aux: &'a [f64],
}

impl<'a> SlotArgs<'a> {
    fn get(&self, slot: Slot) -> &'a [f64] {
        match slot {
            Slot::State => self.state,
            Slot::Input => self.input,
            Slot::Observation => self.observation,
            Slot::Disturbance => self.disturbance,
            Slot::Param => self.param,
            Slot::Hidden => self.hidden,
            Slot::Aux => self.aux,
        }
    }
}

fn check_vars(
    field: &'static str,
    exprs: &[Expr],
    allowed: &dyn Fn(Slot) -> Option<usize>,
) -> Result<()> {
    if let Some(e) = exprs.iter().find(|e| e.depth() > super::MAX_EXPR_DEPTH) {
        return Err(CoreError::OutOfRange {
            field: "expression depth",
            value: e.depth() as f64,
            range: "[1, 256] (MAX_EXPR_DEPTH)",
        });
    }
    for e in exprs {
        for v in e.vars() {
            match allowed(v.slot) {
                Some(n) if v.idx() < n => {}
                _ => {
                    return Err(CoreError::OutOfRange {
                        field,
                        value: v.index as f64,
                        range: "the variables of the map's declared argument sizes",
                    });
                }
            }
        }
    }
    Ok(())
}

/// Dynamics `x⁺ = f(x, u, o, d; θ) + w` given by one expression per state component over
/// the slots `State`, `Input`, `Observation`, `Disturbance` and `Param`.
#[derive(Clone)]
pub struct ExprDynamics {
    name: String,
    dims: Dims,
    exprs: Vec<Expr>,
    programs: Vec<Program>,
}

impl ExprDynamics {
    /// Dynamics with argument sizes `dims` and components `exprs` (one per state axis).
    ///
    /// Fails when the number of expressions differs from `dims.state`, an expression reads
    /// a variable outside the declared sizes (or a `Hidden`/`Aux` variable) or is deeper than
    /// [`super::MAX_EXPR_DEPTH`].
    pub fn new(name: impl Into<String>, dims: Dims, exprs: Vec<Expr>) -> Result<Self> {
        if exprs.len() != dims.state {
            return Err(CoreError::DimensionMismatch {
                field: "dynamics expressions",
                expected: dims.state,
                got: exprs.len(),
            });
        }
        check_vars("dynamics variable index", &exprs, &|slot| match slot {
            Slot::State => Some(dims.state),
            Slot::Input => Some(dims.input),
            Slot::Observation => Some(dims.observation),
            Slot::Disturbance => Some(dims.disturbance),
            Slot::Param => Some(dims.param),
            Slot::Hidden | Slot::Aux => None,
        })?;
        let programs = exprs.iter().map(Program::compile).collect();
        Ok(Self { name: name.into(), dims, exprs, programs })
    }

    /// The component expressions.
    pub fn expressions(&self) -> &[Expr] {
        &self.exprs
    }
}

impl fmt::Debug for ExprDynamics {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("ExprDynamics").field("name", &self.name).field("dims", &self.dims).finish()
    }
}

impl Dynamics for ExprDynamics {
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
        let args = SlotArgs {
            state: x,
            input: u,
            observation: o,
            disturbance: d,
            param: theta,
            ..SlotArgs::default()
        };
        for (o, p) in out.iter_mut().zip(&self.programs) {
            *o = p.eval(&args);
        }
    }

    fn exprs(&self) -> Option<Vec<Expr>> {
        Some(self.exprs.clone())
    }
}

/// An adversary family `n_η(x, o)` given by one expression per disturbance component over
/// the slots `State`, `Observation` and `Hidden`.
#[derive(Clone)]
pub struct ExprAdversaryFamily {
    name: String,
    state_dim: usize,
    observation_dim: usize,
    hidden_dim: usize,
    exprs: Vec<Expr>,
    programs: Vec<Program>,
}

impl ExprAdversaryFamily {
    /// The family with the given argument sizes and components.
    pub fn new(
        name: impl Into<String>,
        state_dim: usize,
        observation_dim: usize,
        hidden_dim: usize,
        exprs: Vec<Expr>,
    ) -> Result<Self> {
        check_vars("adversary variable index", &exprs, &|slot| match slot {
            Slot::State => Some(state_dim),
            Slot::Observation => Some(observation_dim),
            Slot::Hidden => Some(hidden_dim),
            _ => None,
        })?;
        let programs = exprs.iter().map(Program::compile).collect();
        Ok(Self { name: name.into(), state_dim, observation_dim, hidden_dim, exprs, programs })
    }

    /// The name.
    pub fn name(&self) -> &str {
        &self.name
    }
}

impl fmt::Debug for ExprAdversaryFamily {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("ExprAdversaryFamily")
            .field("name", &self.name)
            .field("disturbance_dim", &self.exprs.len())
            .field("hidden_dim", &self.hidden_dim)
            .finish()
    }
}

impl AdversaryFamily for ExprAdversaryFamily {
    fn state_dim(&self) -> usize {
        self.state_dim
    }
    fn observation_dim(&self) -> usize {
        self.observation_dim
    }
    fn disturbance_dim(&self) -> usize {
        self.exprs.len()
    }
    fn hidden_dim(&self) -> usize {
        self.hidden_dim
    }
    fn disturbance(&self, x: &[f64], o: &[f64], hidden: &[f64], out: &mut [f64]) {
        assert_eq!(x.len(), self.state_dim, "x dimension");
        assert_eq!(o.len(), self.observation_dim, "o dimension");
        assert_eq!(hidden.len(), self.hidden_dim, "η dimension");
        assert_eq!(out.len(), self.exprs.len(), "d dimension");
        let args = SlotArgs { state: x, observation: o, hidden, ..SlotArgs::default() };
        for (o, p) in out.iter_mut().zip(&self.programs) {
            *o = p.eval(&args);
        }
    }
    fn exprs(&self) -> Option<Vec<Expr>> {
        Some(self.exprs.clone())
    }
}

impl LinearDynamics {
    /// The components as expressions over `State`, `Input`, `Observation`, `Disturbance`
    /// and `Param`: `cᵢ + Σⱼ (A₀ᵢⱼ + Σₖ θₖ Aₖᵢⱼ) xⱼ + (B u)ᵢ + (E o)ᵢ + (G d)ᵢ`, zero
    /// coefficients omitted.
    pub fn exprs(&self) -> Vec<Expr> {
        let n = self.base_state_matrix().nrows();
        let a = self.base_state_matrix();
        let (b, e, g, c) = (
            self.input_matrix(),
            self.observation_matrix(),
            self.disturbance_matrix(),
            self.offset(),
        );
        (0..n)
            .map(|i| {
                let mut terms = Vec::new();
                if c[i] != 0.0 {
                    terms.push(Expr::constant(c[i]));
                }
                for j in 0..n {
                    if a[(i, j)] != 0.0 {
                        terms.push(a[(i, j)] * Expr::state(j));
                    }
                    for (k, ak) in self.param_terms().iter().enumerate() {
                        if ak[(i, j)] != 0.0 {
                            terms.push(ak[(i, j)] * Expr::param(k) * Expr::state(j));
                        }
                    }
                }
                let mut push = |m: &nalgebra::DMatrix<f64>, var: fn(usize) -> Expr| {
                    for j in 0..m.ncols() {
                        if m[(i, j)] != 0.0 {
                            terms.push(m[(i, j)] * var(j));
                        }
                    }
                };
                push(b, Expr::input);
                push(e, Expr::observation);
                push(g, Expr::disturbance);
                Expr::sum(terms)
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::DMatrix;

    #[test]
    fn expressions_deeper_than_the_limit_are_refused() {
        let mut e = Expr::state(0);
        for _ in 1..super::super::MAX_EXPR_DEPTH {
            e = e.cos();
        }
        assert_eq!(e.depth(), super::super::MAX_EXPR_DEPTH);
        let dims = Dims { state: 1, input: 0, observation: 0, disturbance: 0, param: 0 };
        assert!(ExprDynamics::new("ok", dims, vec![e.clone()]).is_ok());
        let deeper = e.sin() + 1.0;
        assert_eq!(deeper.depth(), super::super::MAX_EXPR_DEPTH + 2);
        let err = ExprDynamics::new("deep", dims, vec![deeper]).unwrap_err();
        assert!(err.to_string().contains("expression depth"), "{err}");
        assert!(
            Expr::try_constant(f64::INFINITY, "k_psi").unwrap_err().to_string().contains("k_psi")
        );
        assert_eq!(Expr::try_constant(2.0, "k").unwrap().as_const(), Some(2.0));
    }

    #[test]
    fn compiled_program_matches_tree_evaluation() {
        let x = Expr::state(0);
        let e = (&x * 3.0 + Expr::param(0)).cos() * (1.0 / (&x + 2.0)) - Expr::input(0).sin();
        let p = Program::compile(&e);
        let args = SlotArgs { state: &[0.3], input: &[1.2], param: &[0.7], ..SlotArgs::default() };
        let tree = e.eval(&|v| match v.slot {
            Slot::State => 0.3,
            Slot::Input => 1.2,
            _ => 0.7,
        });
        assert_eq!(p.eval(&args), tree);
    }

    #[test]
    fn linear_dynamics_exprs_match_eval() {
        let dynamics = LinearDynamics::new(DMatrix::from_row_slice(2, 2, &[0.0, 0.0, 0.5, 1.0]))
            .unwrap()
            .with_param_term(DMatrix::from_row_slice(2, 2, &[1.0, 0.0, 0.0, 0.0]))
            .unwrap()
            .with_input(DMatrix::from_row_slice(2, 1, &[0.5, 0.0]))
            .unwrap();
        let exprs = dynamics.exprs();
        let wrapped = ExprDynamics::new("lin", dynamics.dims(), exprs).unwrap();
        let (mut a, mut b) = ([0.0; 2], [0.0; 2]);
        dynamics.eval(&[2.0, 1.0], &[3.0], &[], &[], &[0.8], &mut a);
        wrapped.eval(&[2.0, 1.0], &[3.0], &[], &[], &[0.8], &mut b);
        assert_eq!(a, b);
        assert!(dynamics.exprs().len() == 2 && Dynamics::exprs(&dynamics).is_some());
        assert!(
            ExprDynamics::new("bad", dynamics.dims(), vec![Expr::state(5), Expr::state(0)])
                .is_err()
        );
    }
}
