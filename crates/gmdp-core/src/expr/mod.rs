//! Symbolic expressions for dynamics and adversaries, so that relations can be *proved*.
//!
//! A behavioural inclusion (Definition 3) asks that the projected environment dynamics
//! `P f^E(x, o)` equal the simulator's `f^S(P x, F o, n_η(P x, F o))` for a hidden parameter
//! η chosen inside the adversary's box. Interval arithmetic can show that the chosen η lies
//! in the box, but it cannot show that two expressions are *identical*: the same expression
//! subtracted from itself evaluates to a non-zero interval. This module therefore keeps
//! dynamics as expression trees ([`Expr`]) over named variables ([`Var`]), with
//!
//! - numerical evaluation, compiled once into a stack program ([`ExprDynamics`],
//!   [`ExprAdversaryFamily`]), so that the code that simulates *is* the expression that is
//!   proved;
//! - sound interval evaluation ([`Expr::eval_interval`]);
//! - substitution of variables by expressions ([`Expr::substitute`]);
//! - a canonical polynomial form over atoms such as `cos(p)`, `sin(p)` and `1/p`
//!   ([`Poly`]), in which an identity normalises to the zero polynomial.
//!
//! Expressions are built with ordinary operators: `Expr::state(0) * Expr::param(0)`,
//! `(&beta + &psi).cos()`. Constants are `f64` values, and the mathematics of an expression
//! is the real-number function of those exact binary constants.

mod parse;
mod poly;
mod program;

pub use parse::{ExprParseError, FUNCTIONS, MAX_EXPR_TEXT, MAX_PARSE_DEPTH, Resolver};
pub use poly::{Atom, Canonical, Monomial, Poly};
pub use program::{ExprAdversaryFamily, ExprDynamics, Program, SlotArgs};

use std::collections::BTreeSet;
use std::fmt;
use std::ops::{Add, Div, Mul, Neg, Sub};
use std::sync::Arc;

use crate::interval::Interval;

/// Which argument of a map a variable refers to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Slot {
    /// The state x.
    State,
    /// The input u.
    Input,
    /// The observation o.
    Observation,
    /// The disturbance d.
    Disturbance,
    /// The uncertain parameter θ.
    Param,
    /// The hidden parameter η of an adversary family.
    Hidden,
    /// Auxiliary variables of an analysis (e.g. the free choices of a refutation).
    Aux,
}

impl Slot {
    fn prefix(self) -> &'static str {
        match self {
            Slot::State => "x",
            Slot::Input => "u",
            Slot::Observation => "o",
            Slot::Disturbance => "d",
            Slot::Param => "θ",
            Slot::Hidden => "η",
            Slot::Aux => "a",
        }
    }
}

/// A variable: component `index` of the argument `slot`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct Var {
    /// The argument.
    pub slot: Slot,
    /// The component.
    pub index: u32,
}

impl Var {
    /// Component `index` of `slot`.
    pub fn new(slot: Slot, index: usize) -> Self {
        Self { slot, index: u32::try_from(index).expect("variable index fits in u32") }
    }

    /// The component as a `usize`.
    pub fn idx(self) -> usize {
        self.index as usize
    }
}

impl fmt::Display for Var {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}{}", self.slot.prefix(), self.index)
    }
}

/// An expression was evaluated where it is undefined (e.g. `1/p` with `0 ∈ p`).
#[derive(Clone, Debug, PartialEq)]
pub struct DomainError {
    /// The sub-expression that is undefined, rendered.
    pub expression: String,
    /// The enclosure of its argument.
    pub argument: Interval,
}

impl fmt::Display for DomainError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} is undefined on the argument range {}", self.expression, self.argument)
    }
}

impl std::error::Error for DomainError {}

/// A function of one argument (besides `cos`, `sin` and `1/x`, which the normaliser knows).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Fun {
    /// `tan x`.
    Tan,
    /// `eˣ`.
    Exp,
    /// `ln x` (written `log` in the expression language).
    Ln,
    /// `√x`.
    Sqrt,
    /// `tanh x`.
    Tanh,
    /// `|x|`.
    Abs,
}

impl Fun {
    /// The name in the expression language.
    pub fn name(self) -> &'static str {
        match self {
            Fun::Tan => "tan",
            Fun::Exp => "exp",
            Fun::Ln => "log",
            Fun::Sqrt => "sqrt",
            Fun::Tanh => "tanh",
            Fun::Abs => "abs",
        }
    }

    /// The value at `x` (rounded to nearest).
    pub fn eval(self, x: f64) -> f64 {
        match self {
            Fun::Tan => x.tan(),
            Fun::Exp => x.exp(),
            Fun::Ln => x.ln(),
            Fun::Sqrt => x.sqrt(),
            Fun::Tanh => x.tanh(),
            Fun::Abs => x.abs(),
        }
    }

    /// A sound enclosure over `x`; `None` where the function is undefined on part of it.
    pub fn eval_interval(self, x: Interval) -> Option<Interval> {
        match self {
            Fun::Tan => x.tan(),
            Fun::Exp => Some(x.exp()),
            Fun::Ln => x.ln(),
            Fun::Sqrt => x.sqrt(),
            Fun::Tanh => Some(x.tanh()),
            Fun::Abs => Some(x.abs()),
        }
    }
}

/// A function of two arguments.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Fun2 {
    /// `min(x, y)`.
    Min,
    /// `max(x, y)`.
    Max,
    /// `xʸ` (written `x ^ y`).
    Pow,
}

impl Fun2 {
    /// The name in the expression language.
    pub fn name(self) -> &'static str {
        match self {
            Fun2::Min => "min",
            Fun2::Max => "max",
            Fun2::Pow => "pow",
        }
    }

    /// The value at `(x, y)` (rounded to nearest; `xʸ` with an integer `y` by `powi`).
    pub fn eval(self, x: f64, y: f64) -> f64 {
        match self {
            Fun2::Min => x.min(y),
            Fun2::Max => x.max(y),
            Fun2::Pow if y.fract() == 0.0 && y.abs() <= 64.0 => x.powi(y as i32),
            Fun2::Pow => x.powf(y),
        }
    }

    /// A sound enclosure over `(x, y)`; `None` where the function is undefined on part of it.
    pub fn eval_interval(self, x: Interval, y: Interval) -> Option<Interval> {
        match self {
            Fun2::Min => Some(x.min(y)),
            Fun2::Max => Some(x.max(y)),
            Fun2::Pow => x.pow(y),
        }
    }
}

#[derive(Debug)]
enum Node {
    Const(f64),
    Var(Var),
    Add(Expr, Expr),
    Mul(Expr, Expr),
    Div(Expr, Expr),
    Neg(Expr),
    Recip(Expr),
    Cos(Expr),
    Sin(Expr),
    Fun(Fun, Expr),
    Fun2(Fun2, Expr, Expr),
}

/// An expression tree (cheap to clone: nodes are shared), with its depth.
#[derive(Clone, Debug)]
pub struct Expr(Arc<Node>, u32);

/// The deepest expression that [`ExprDynamics::new`] and [`ExprAdversaryFamily::new`]
/// accept: evaluation, substitution, rendering and normalisation recurse over the tree, so
/// the depth bounds their stack (a constant or variable has depth 1).
pub const MAX_EXPR_DEPTH: usize = 256;

impl Expr {
    fn node(n: Node) -> Self {
        let child = |e: &Expr| e.1;
        let depth = match &n {
            Node::Const(_) | Node::Var(_) => 0,
            Node::Add(a, b) | Node::Mul(a, b) | Node::Div(a, b) | Node::Fun2(_, a, b) => {
                child(a).max(child(b))
            }
            Node::Neg(a) | Node::Recip(a) | Node::Cos(a) | Node::Sin(a) | Node::Fun(_, a) => {
                child(a)
            }
        };
        Expr(Arc::new(n), depth.saturating_add(1))
    }

    /// The depth of the tree (1 for a constant or a variable).
    pub fn depth(&self) -> usize {
        self.1 as usize
    }

    /// The constant `c`, or an error naming `field` when `c` is not finite (for constants
    /// computed from user data, e.g. a product of physical parameters that overflows).
    pub fn try_constant(c: f64, field: &'static str) -> crate::error::Result<Self> {
        if !c.is_finite() {
            return Err(crate::error::CoreError::NotFinite { field, index: 0, value: c });
        }
        Ok(Self::constant(c))
    }

    /// The constant `c`.
    ///
    /// # Panics
    /// If `c` is not finite (caller bug; [`Expr::try_constant`] reports it instead).
    pub fn constant(c: f64) -> Self {
        assert!(c.is_finite(), "expression constant must be finite, got {c}");
        // Normalise −0 to 0 so that structurally equal constants compare equal.
        Self::node(Node::Const(if c == 0.0 { 0.0 } else { c }))
    }

    /// The variable `v`.
    pub fn var(v: Var) -> Self {
        Self::node(Node::Var(v))
    }

    /// `x[i]`.
    pub fn state(i: usize) -> Self {
        Self::var(Var::new(Slot::State, i))
    }
    /// `u[i]`.
    pub fn input(i: usize) -> Self {
        Self::var(Var::new(Slot::Input, i))
    }
    /// `o[i]`.
    pub fn observation(i: usize) -> Self {
        Self::var(Var::new(Slot::Observation, i))
    }
    /// `d[i]`.
    pub fn disturbance(i: usize) -> Self {
        Self::var(Var::new(Slot::Disturbance, i))
    }
    /// `θ[i]`.
    pub fn param(i: usize) -> Self {
        Self::var(Var::new(Slot::Param, i))
    }
    /// `η[i]`.
    pub fn hidden(i: usize) -> Self {
        Self::var(Var::new(Slot::Hidden, i))
    }

    /// The value if this is a constant node.
    pub fn as_const(&self) -> Option<f64> {
        match &*self.0 {
            Node::Const(c) => Some(*c),
            _ => None,
        }
    }

    /// The variable if this is a variable node.
    pub fn as_var(&self) -> Option<Var> {
        match &*self.0 {
            Node::Var(v) => Some(*v),
            _ => None,
        }
    }

    /// `1 / self`.
    pub fn recip(&self) -> Expr {
        Self::node(Node::Recip(self.clone()))
    }

    /// `cos(self)`.
    pub fn cos(&self) -> Expr {
        Self::node(Node::Cos(self.clone()))
    }

    /// `sin(self)`.
    pub fn sin(&self) -> Expr {
        Self::node(Node::Sin(self.clone()))
    }

    /// `f(self)`.
    pub fn apply(&self, f: Fun) -> Expr {
        Self::node(Node::Fun(f, self.clone()))
    }

    /// `f(self, other)`.
    pub fn apply2(&self, f: Fun2, other: &Expr) -> Expr {
        Self::node(Node::Fun2(f, self.clone(), other.clone()))
    }

    /// `self ^ exponent`.
    pub fn pow(&self, exponent: &Expr) -> Expr {
        self.apply2(Fun2::Pow, exponent)
    }

    /// `Σ terms` (0 for none).
    pub fn sum(terms: impl IntoIterator<Item = Expr>) -> Expr {
        terms.into_iter().fold(Expr::constant(0.0), |acc, t| acc + t)
    }

    /// Numerical value, reading variables from `value` (rounded to nearest at every node).
    pub fn eval(&self, value: &dyn Fn(Var) -> f64) -> f64 {
        match &*self.0 {
            Node::Const(c) => *c,
            Node::Var(v) => value(*v),
            Node::Add(a, b) => a.eval(value) + b.eval(value),
            Node::Mul(a, b) => a.eval(value) * b.eval(value),
            Node::Div(a, b) => a.eval(value) / b.eval(value),
            Node::Neg(a) => -a.eval(value),
            Node::Recip(a) => 1.0 / a.eval(value),
            Node::Cos(a) => a.eval(value).cos(),
            Node::Sin(a) => a.eval(value).sin(),
            Node::Fun(f, a) => f.eval(a.eval(value)),
            Node::Fun2(f, a, b) => f.eval(a.eval(value), b.eval(value)),
        }
    }

    /// A sound enclosure of the expression's range when every variable `v` ranges over
    /// `value(v)`; an error names a sub-expression that is undefined on the ranges.
    pub fn eval_interval(&self, value: &dyn Fn(Var) -> Interval) -> Result<Interval, DomainError> {
        Ok(match &*self.0 {
            Node::Const(c) => Interval::point(*c),
            Node::Var(v) => value(*v),
            Node::Add(a, b) => a.eval_interval(value)? + b.eval_interval(value)?,
            Node::Mul(a, b) => {
                if Arc::ptr_eq(&a.0, &b.0) {
                    a.eval_interval(value)?.sqr()
                } else {
                    a.eval_interval(value)? * b.eval_interval(value)?
                }
            }
            Node::Div(a, b) => {
                let den = b.eval_interval(value)?;
                let inv = den
                    .recip()
                    .ok_or_else(|| DomainError { expression: self.to_string(), argument: den })?;
                a.eval_interval(value)? * inv
            }
            Node::Neg(a) => -a.eval_interval(value)?,
            Node::Recip(a) => {
                let arg = a.eval_interval(value)?;
                arg.recip()
                    .ok_or_else(|| DomainError { expression: self.to_string(), argument: arg })?
            }
            Node::Cos(a) => a.eval_interval(value)?.cos(),
            Node::Sin(a) => a.eval_interval(value)?.sin(),
            Node::Fun(f, a) => {
                let arg = a.eval_interval(value)?;
                f.eval_interval(arg)
                    .ok_or_else(|| DomainError { expression: self.to_string(), argument: arg })?
            }
            Node::Fun2(f, a, b) => {
                let (x, y) = (a.eval_interval(value)?, b.eval_interval(value)?);
                f.eval_interval(x, y)
                    .ok_or_else(|| DomainError { expression: self.to_string(), argument: x })?
            }
        })
    }

    /// The expression with every variable `v` for which `map(v)` is `Some(e)` replaced by `e`.
    pub fn substitute(&self, map: &dyn Fn(Var) -> Option<Expr>) -> Expr {
        match &*self.0 {
            Node::Const(_) => self.clone(),
            Node::Var(v) => map(*v).unwrap_or_else(|| self.clone()),
            Node::Add(a, b) => a.substitute(map) + b.substitute(map),
            Node::Mul(a, b) => a.substitute(map) * b.substitute(map),
            Node::Div(a, b) => a.substitute(map) / b.substitute(map),
            Node::Neg(a) => -a.substitute(map),
            Node::Recip(a) => a.substitute(map).recip(),
            Node::Cos(a) => a.substitute(map).cos(),
            Node::Sin(a) => a.substitute(map).sin(),
            Node::Fun(f, a) => a.substitute(map).apply(*f),
            Node::Fun2(f, a, b) => a.substitute(map).apply2(*f, &b.substitute(map)),
        }
    }

    /// The variables the expression reads.
    pub fn vars(&self) -> BTreeSet<Var> {
        let mut out = BTreeSet::new();
        self.collect_vars(&mut out);
        out
    }

    fn collect_vars(&self, out: &mut BTreeSet<Var>) {
        match &*self.0 {
            Node::Const(_) => {}
            Node::Var(v) => {
                out.insert(*v);
            }
            Node::Add(a, b) | Node::Mul(a, b) | Node::Div(a, b) | Node::Fun2(_, a, b) => {
                a.collect_vars(out);
                b.collect_vars(out);
            }
            Node::Neg(a) | Node::Recip(a) | Node::Cos(a) | Node::Sin(a) | Node::Fun(_, a) => {
                a.collect_vars(out)
            }
        }
    }

    /// The canonical polynomial form (see [`Poly`]).
    pub fn canonical(&self) -> Canonical {
        Poly::from_expr(self)
    }

    /// Renders the expression with variable names from `names`.
    pub fn render(&self, names: &dyn Fn(Var) -> String) -> String {
        let mut s = String::new();
        self.render_into(names, &mut s, 0);
        s
    }

    // Precedence: 0 sum, 1 product, 2 unary/atom.
    fn render_into(&self, names: &dyn Fn(Var) -> String, out: &mut String, parent: u8) {
        match &*self.0 {
            Node::Const(c) => {
                if *c < 0.0 && parent > 0 {
                    out.push_str(&format!("({c})"));
                } else {
                    out.push_str(&format!("{c}"));
                }
            }
            Node::Var(v) => out.push_str(&names(*v)),
            Node::Add(a, b) => {
                if parent > 0 {
                    out.push('(');
                }
                a.render_into(names, out, 0);
                if let Node::Neg(inner) = &*b.0 {
                    out.push_str(" − ");
                    inner.render_into(names, out, 1);
                } else {
                    out.push_str(" + ");
                    b.render_into(names, out, 0);
                }
                if parent > 0 {
                    out.push(')');
                }
            }
            Node::Mul(a, b) => {
                if parent > 1 {
                    out.push('(');
                }
                a.render_into(names, out, 1);
                out.push('·');
                b.render_into(names, out, 1);
                if parent > 1 {
                    out.push(')');
                }
            }
            Node::Div(a, b) => {
                if parent > 1 {
                    out.push('(');
                }
                a.render_into(names, out, 1);
                out.push('/');
                b.render_into(names, out, 2);
                if parent > 1 {
                    out.push(')');
                }
            }
            Node::Neg(a) => {
                out.push('−');
                a.render_into(names, out, 2);
            }
            Node::Recip(a) => {
                out.push_str("1/");
                a.render_into(names, out, 2);
            }
            Node::Cos(a) => {
                out.push_str("cos(");
                a.render_into(names, out, 0);
                out.push(')');
            }
            Node::Sin(a) => {
                out.push_str("sin(");
                a.render_into(names, out, 0);
                out.push(')');
            }
            Node::Fun(f, a) => {
                out.push_str(f.name());
                out.push('(');
                a.render_into(names, out, 0);
                out.push(')');
            }
            Node::Fun2(Fun2::Pow, a, b) => {
                if parent > 1 {
                    out.push('(');
                }
                a.render_into(names, out, 2);
                out.push('^');
                b.render_into(names, out, 2);
                if parent > 1 {
                    out.push(')');
                }
            }
            Node::Fun2(f, a, b) => {
                out.push_str(f.name());
                out.push('(');
                a.render_into(names, out, 0);
                out.push_str(", ");
                b.render_into(names, out, 0);
                out.push(')');
            }
        }
    }

    pub(crate) fn visit_postfix(&self, f: &mut dyn FnMut(&ExprView)) {
        match &*self.0 {
            Node::Const(c) => f(&ExprView::Const(*c)),
            Node::Var(v) => f(&ExprView::Var(*v)),
            Node::Add(a, b) => {
                a.visit_postfix(f);
                b.visit_postfix(f);
                f(&ExprView::Add);
            }
            Node::Mul(a, b) => {
                a.visit_postfix(f);
                b.visit_postfix(f);
                f(&ExprView::Mul);
            }
            Node::Div(a, b) => {
                a.visit_postfix(f);
                b.visit_postfix(f);
                f(&ExprView::Div);
            }
            Node::Neg(a) => {
                a.visit_postfix(f);
                f(&ExprView::Neg);
            }
            Node::Recip(a) => {
                a.visit_postfix(f);
                f(&ExprView::Recip);
            }
            Node::Cos(a) => {
                a.visit_postfix(f);
                f(&ExprView::Cos);
            }
            Node::Sin(a) => {
                a.visit_postfix(f);
                f(&ExprView::Sin);
            }
            Node::Fun(g, a) => {
                a.visit_postfix(f);
                f(&ExprView::Fun(*g));
            }
            Node::Fun2(g, a, b) => {
                a.visit_postfix(f);
                b.visit_postfix(f);
                f(&ExprView::Fun2(*g));
            }
        }
    }

    pub(crate) fn view(&self) -> NodeView<'_> {
        match &*self.0 {
            Node::Const(c) => NodeView::Const(*c),
            Node::Var(v) => NodeView::Var(*v),
            Node::Add(a, b) => NodeView::Add(a, b),
            Node::Mul(a, b) => NodeView::Mul(a, b),
            Node::Div(a, b) => NodeView::Div(a, b),
            Node::Neg(a) => NodeView::Neg(a),
            Node::Recip(a) => NodeView::Recip(a),
            Node::Cos(a) => NodeView::Cos(a),
            Node::Sin(a) => NodeView::Sin(a),
            Node::Fun(f, a) => NodeView::Fun(*f, a),
            Node::Fun2(f, a, b) => NodeView::Fun2(*f, a, b),
        }
    }
}

/// One postfix instruction (for the compiler).
pub(crate) enum ExprView {
    Const(f64),
    Var(Var),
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

/// A node with borrowed children (for the normaliser).
pub(crate) enum NodeView<'a> {
    Const(f64),
    Var(Var),
    Add(&'a Expr, &'a Expr),
    Mul(&'a Expr, &'a Expr),
    Div(&'a Expr, &'a Expr),
    Neg(&'a Expr),
    Recip(&'a Expr),
    Cos(&'a Expr),
    Sin(&'a Expr),
    Fun(Fun, &'a Expr),
    Fun2(Fun2, &'a Expr, &'a Expr),
}

impl fmt::Display for Expr {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.render(&|v| v.to_string()))
    }
}

impl From<f64> for Expr {
    fn from(c: f64) -> Self {
        Expr::constant(c)
    }
}

impl Add for Expr {
    type Output = Expr;
    fn add(self, rhs: Expr) -> Expr {
        // Trivial simplifications keep generated expressions readable; they are identities.
        if self.as_const() == Some(0.0) {
            return rhs;
        }
        if rhs.as_const() == Some(0.0) {
            return self;
        }
        Expr::node(Node::Add(self, rhs))
    }
}

impl Mul for Expr {
    type Output = Expr;
    fn mul(self, rhs: Expr) -> Expr {
        if self.as_const() == Some(1.0) {
            return rhs;
        }
        if rhs.as_const() == Some(1.0) {
            return self;
        }
        Expr::node(Node::Mul(self, rhs))
    }
}

impl Neg for Expr {
    type Output = Expr;
    fn neg(self) -> Expr {
        if let Some(c) = self.as_const() {
            return Expr::constant(-c);
        }
        Expr::node(Node::Neg(self))
    }
}

impl Sub for Expr {
    type Output = Expr;
    fn sub(self, rhs: Expr) -> Expr {
        if rhs.as_const() == Some(0.0) {
            return self;
        }
        Expr::node(Node::Add(self, -rhs))
    }
}

impl Div for Expr {
    type Output = Expr;
    fn div(self, rhs: Expr) -> Expr {
        if rhs.as_const() == Some(1.0) {
            return self;
        }
        Expr::node(Node::Div(self, rhs))
    }
}

macro_rules! ref_and_scalar_ops {
    ($($tr:ident $m:ident),*) => {$(
        impl $tr<&Expr> for &Expr {
            type Output = Expr;
            fn $m(self, rhs: &Expr) -> Expr { self.clone().$m(rhs.clone()) }
        }
        impl $tr<Expr> for &Expr {
            type Output = Expr;
            fn $m(self, rhs: Expr) -> Expr { self.clone().$m(rhs) }
        }
        impl $tr<&Expr> for Expr {
            type Output = Expr;
            fn $m(self, rhs: &Expr) -> Expr { self.$m(rhs.clone()) }
        }
        impl $tr<f64> for Expr {
            type Output = Expr;
            fn $m(self, rhs: f64) -> Expr { self.$m(Expr::constant(rhs)) }
        }
        impl $tr<f64> for &Expr {
            type Output = Expr;
            fn $m(self, rhs: f64) -> Expr { self.clone().$m(Expr::constant(rhs)) }
        }
        impl $tr<Expr> for f64 {
            type Output = Expr;
            fn $m(self, rhs: Expr) -> Expr { Expr::constant(self).$m(rhs) }
        }
        impl $tr<&Expr> for f64 {
            type Output = Expr;
            fn $m(self, rhs: &Expr) -> Expr { Expr::constant(self).$m(rhs.clone()) }
        }
    )*};
}

ref_and_scalar_ops!(Add add, Sub sub, Mul mul, Div div);

impl Neg for &Expr {
    type Output = Expr;
    fn neg(self) -> Expr {
        -self.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn evaluation_substitution_and_rendering() {
        let v = Expr::state(0);
        let beta = Expr::hidden(0);
        let e = 0.5 * &v * (&beta + Expr::hidden(1)).cos() + Expr::state(1);
        let val = e.eval(&|var| match (var.slot, var.index) {
            (Slot::State, 0) => 2.0,
            (Slot::State, 1) => 1.0,
            (Slot::Hidden, 0) => 0.1,
            (Slot::Hidden, 1) => -0.1,
            _ => unreachable!(),
        });
        assert_eq!(val, 2.0);
        assert_eq!(e.to_string(), "0.5·x0·cos(η0 + η1) + x1");
        let s = e.substitute(&|var| (var.slot == Slot::Hidden).then(|| Expr::constant(0.0)));
        assert_eq!(s.eval(&|_| 3.0), 0.5 * 3.0 * 1.0 + 3.0);
        assert_eq!(e.vars().len(), 4);
        assert_eq!((&v / Expr::state(1)).to_string(), "x0/x1");
        let r = (1.0 / &v).eval_interval(&|_| Interval::new(-1.0, 1.0));
        assert!(r.is_err());
        let r = (1.0 / &v).eval_interval(&|_| Interval::new(0.75, 3.75)).unwrap();
        assert!(r.contains(1.0 / 0.75) && r.contains(1.0 / 3.75) && r.hi() < 1.334);
    }
}
