//! The canonical polynomial form of an expression: a proof of identities by normalisation.
//!
//! An expression is normalised into a polynomial `Σ cₖ · Πⱼ aⱼ^{eₖⱼ}` whose *atoms* `aⱼ` are
//! variables or the functions `cos(p)`, `sin(p)`, `1/p` of canonical polynomials `p`.
//! Products are expanded, like monomials collected, zero coefficients dropped; atoms are
//! ordered structurally, so that `cos(β + Ψ)` built in the environment and `cos(η₀ + η₁)`
//! after substituting η ↦ (β, Ψ) become the same atom. Two normalisation rules act on
//! atoms: `cos(−p) = cos(p)` and `sin(−p) = −sin(p)` (the argument's leading coefficient is
//! made positive), and `cos(0) = 1`, `sin(0) = 0`.
//!
//! # Soundness
//! Every step is a real-number identity, and the atoms are treated as *independent
//! indeterminates*: if the canonical form of `e₁ − e₂` is the zero polynomial, then
//! `e₁ = e₂` for every value of the variables (wherever both are defined), whatever
//! relations hold between the atoms. The converse does not hold (`sin² + cos² − 1` does not
//! normalise to zero), so a non-zero form proves nothing by itself.
//!
//! Coefficients are `f64`. A coefficient sum or product is exact when an error-free
//! transformation says so; [`Canonical::exact`] records whether *every* coefficient operation
//! was exact. Only an exact zero form is a proof.

use std::cmp::Ordering;
use std::collections::{BTreeMap, BTreeSet};
use std::fmt;

use super::{DomainError, Expr, Fun, Fun2, NodeView, Var};
use crate::interval::{Interval, product_is_exact, sum_is_exact};

/// A coefficient with a total order (no NaN, no −0).
#[derive(Clone, Copy, Debug)]
struct Coeff(f64);

impl PartialEq for Coeff {
    fn eq(&self, other: &Self) -> bool {
        self.0.total_cmp(&other.0) == Ordering::Equal
    }
}
impl Eq for Coeff {}
impl PartialOrd for Coeff {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Coeff {
    fn cmp(&self, other: &Self) -> Ordering {
        self.0.total_cmp(&other.0)
    }
}

/// An atom of a monomial.
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Atom {
    /// A variable.
    Var(Var),
    /// `1/p`.
    Recip(Box<Poly>),
    /// `cos(p)`.
    Cos(Box<Poly>),
    /// `sin(p)`.
    Sin(Box<Poly>),
    /// `f(p)` for the other functions of one argument (an opaque indeterminate).
    Fun(Fun, Box<Poly>),
    /// `f(p, q)` (an opaque indeterminate; `p^n` for a constant integer `0 ≤ n ≤ 16` is
    /// expanded instead).
    Fun2(Fun2, Box<Poly>, Box<Poly>),
}

/// A product of atoms with positive exponents, sorted by atom.
#[derive(Clone, Debug, Default, PartialEq, Eq, PartialOrd, Ord)]
pub struct Monomial(Vec<(Atom, u32)>);

impl Monomial {
    /// The atoms and exponents.
    pub fn factors(&self) -> &[(Atom, u32)] {
        &self.0
    }

    fn times(&self, other: &Monomial) -> Monomial {
        let mut map: BTreeMap<Atom, u32> = BTreeMap::new();
        for (a, e) in self.0.iter().chain(other.0.iter()) {
            *map.entry(a.clone()).or_insert(0) += e;
        }
        Monomial(map.into_iter().collect())
    }

    fn exponent_of(&self, v: Var) -> u32 {
        self.0
            .iter()
            .find_map(|(a, e)| match a {
                Atom::Var(w) if *w == v => Some(*e),
                _ => None,
            })
            .unwrap_or(0)
    }

    fn without(&self, v: Var) -> Monomial {
        Monomial(self.0.iter().filter(|(a, _)| *a != Atom::Var(v)).cloned().collect())
    }
}

/// A canonical polynomial over atoms (see the module docs).
#[derive(Clone, Debug, Default, PartialEq, Eq, PartialOrd, Ord)]
pub struct Poly {
    terms: BTreeMap<Monomial, Coeff>,
}

/// The result of normalising an expression.
#[derive(Clone, Debug)]
pub struct Canonical {
    /// The canonical form.
    pub poly: Poly,
    /// Whether every coefficient operation was exact in `f64`; only then does a zero form
    /// prove an identity.
    pub exact: bool,
}

impl Canonical {
    /// Whether the expression is *proved* identically zero.
    pub fn is_proved_zero(&self) -> bool {
        self.exact && self.poly.is_zero()
    }
}

impl Poly {
    /// The zero polynomial.
    pub fn zero() -> Self {
        Self::default()
    }

    /// The constant `c`.
    pub fn constant(c: f64) -> Self {
        let mut p = Self::zero();
        if c != 0.0 {
            p.terms.insert(Monomial::default(), Coeff(c));
        }
        p
    }

    fn atom(a: Atom) -> Self {
        let mut p = Self::zero();
        p.terms.insert(Monomial(vec![(a, 1)]), Coeff(1.0));
        p
    }

    /// Normalises an expression.
    pub fn from_expr(e: &Expr) -> Canonical {
        let mut exact = true;
        let poly = Self::normalise(e, &mut exact);
        Canonical { poly, exact }
    }

    fn normalise(e: &Expr, exact: &mut bool) -> Poly {
        match e.view() {
            NodeView::Const(c) => Poly::constant(c),
            NodeView::Var(v) => Poly::atom(Atom::Var(v)),
            NodeView::Add(a, b) => {
                Self::normalise(a, exact).plus(&Self::normalise(b, exact), exact)
            }
            NodeView::Mul(a, b) => {
                Self::normalise(a, exact).times(&Self::normalise(b, exact), exact)
            }
            NodeView::Div(a, b) => {
                let num = Self::normalise(a, exact);
                let den = Self::normalise(b, exact);
                num.times(&Self::reciprocal(den), exact)
            }
            NodeView::Neg(a) => Self::normalise(a, exact).negated(),
            NodeView::Recip(a) => Self::reciprocal(Self::normalise(a, exact)),
            NodeView::Cos(a) => {
                let mut p = Self::normalise(a, exact);
                if p.is_zero() {
                    return Poly::constant(1.0);
                }
                if p.leading_negative() {
                    p = p.negated();
                }
                Poly::atom(Atom::Cos(Box::new(p)))
            }
            NodeView::Sin(a) => {
                let p = Self::normalise(a, exact);
                if p.is_zero() {
                    return Poly::zero();
                }
                if p.leading_negative() {
                    Poly::atom(Atom::Sin(Box::new(p.negated()))).negated()
                } else {
                    Poly::atom(Atom::Sin(Box::new(p)))
                }
            }
            NodeView::Fun(f, a) => Poly::atom(Atom::Fun(f, Box::new(Self::normalise(a, exact)))),
            NodeView::Fun2(f, a, b) => {
                let p = Self::normalise(a, exact);
                let q = Self::normalise(b, exact);
                if f == Fun2::Pow
                    && let Some(n) = q.as_constant()
                    && n.fract() == 0.0
                    && (0.0..=16.0).contains(&n)
                {
                    let mut out = Poly::constant(1.0);
                    for _ in 0..n as u32 {
                        out = out.times(&p, exact);
                    }
                    return out;
                }
                Poly::atom(Atom::Fun2(f, Box::new(p), Box::new(q)))
            }
        }
    }

    /// `1/p`: a constant when the reciprocal is exact, else the atom `1/p`.
    fn reciprocal(p: Poly) -> Poly {
        if let Some(c) = p.as_constant() {
            let r = 1.0 / c;
            if c != 0.0 && r.is_finite() && r.mul_add(c, -1.0) == 0.0 {
                return Poly::constant(r);
            }
        }
        Poly::atom(Atom::Recip(Box::new(p)))
    }

    fn leading_negative(&self) -> bool {
        self.terms.values().next_back().is_some_and(|c| c.0 < 0.0)
    }

    /// Whether this is the zero polynomial.
    pub fn is_zero(&self) -> bool {
        self.terms.is_empty()
    }

    /// The value if the polynomial is a constant.
    pub fn as_constant(&self) -> Option<f64> {
        match self.terms.len() {
            0 => Some(0.0),
            1 => {
                let (m, c) = self.terms.iter().next().expect("one term");
                m.0.is_empty().then_some(c.0)
            }
            _ => None,
        }
    }

    /// Number of terms.
    pub fn n_terms(&self) -> usize {
        self.terms.len()
    }

    /// The terms `(monomial, coefficient)` in canonical order.
    pub fn terms(&self) -> impl Iterator<Item = (&Monomial, f64)> {
        self.terms.iter().map(|(m, c)| (m, c.0))
    }

    fn insert_add(&mut self, m: Monomial, c: f64, exact: &mut bool) {
        if c == 0.0 {
            return;
        }
        match self.terms.get(&m) {
            None => {
                self.terms.insert(m, Coeff(c));
            }
            Some(old) => {
                let (s, ok) = sum_is_exact(old.0, c);
                *exact &= ok;
                if s == 0.0 {
                    self.terms.remove(&m);
                } else {
                    self.terms.insert(m, Coeff(s));
                }
            }
        }
    }

    /// `self + other`; `exact` is cleared if a coefficient sum rounds.
    pub fn plus(&self, other: &Poly, exact: &mut bool) -> Poly {
        let mut out = self.clone();
        for (m, c) in &other.terms {
            out.insert_add(m.clone(), c.0, exact);
        }
        out
    }

    /// `self · other` (expanded); `exact` is cleared if a coefficient operation rounds.
    pub fn times(&self, other: &Poly, exact: &mut bool) -> Poly {
        let mut out = Poly::zero();
        for (m1, c1) in &self.terms {
            for (m2, c2) in &other.terms {
                let (c, ok) = product_is_exact(c1.0, c2.0);
                *exact &= ok;
                out.insert_add(m1.times(m2), c, exact);
            }
        }
        out
    }

    /// `−self` (exact).
    pub fn negated(&self) -> Poly {
        Poly { terms: self.terms.iter().map(|(m, c)| (m.clone(), Coeff(-c.0))).collect() }
    }

    /// The variables the polynomial reads (inside atoms too).
    pub fn vars(&self) -> BTreeSet<Var> {
        let mut out = BTreeSet::new();
        for m in self.terms.keys() {
            for (a, _) in &m.0 {
                match a {
                    Atom::Var(v) => {
                        out.insert(*v);
                    }
                    Atom::Recip(p) | Atom::Cos(p) | Atom::Sin(p) | Atom::Fun(_, p) => {
                        out.extend(p.vars())
                    }
                    Atom::Fun2(_, p, q) => {
                        out.extend(p.vars());
                        out.extend(q.vars());
                    }
                }
            }
        }
        out
    }

    /// Numerical value (rounded to nearest).
    pub fn eval(&self, value: &dyn Fn(Var) -> f64) -> f64 {
        let mut s = 0.0;
        for (m, c) in &self.terms {
            let mut t = c.0;
            for (a, e) in &m.0 {
                let x = match a {
                    Atom::Var(v) => value(*v),
                    Atom::Recip(p) => 1.0 / p.eval(value),
                    Atom::Cos(p) => p.eval(value).cos(),
                    Atom::Sin(p) => p.eval(value).sin(),
                    Atom::Fun(f, p) => f.eval(p.eval(value)),
                    Atom::Fun2(f, p, q) => f.eval(p.eval(value), q.eval(value)),
                };
                t *= x.powi(*e as i32);
            }
            s += t;
        }
        s
    }

    /// A sound enclosure of the range, grouping terms by the variables of `order` first
    /// (`Σₖ vᵏ · pₖ` with the `pₖ` free of `v`, recursively), which removes the
    /// over-estimation of repeated occurrences such as `θ·v − 0.8·v = v·(θ − 0.8)`.
    pub fn eval_interval(
        &self,
        value: &dyn Fn(Var) -> Interval,
        order: &[Var],
    ) -> Result<Interval, DomainError> {
        let terms: Vec<(Monomial, f64)> =
            self.terms.iter().map(|(m, c)| (m.clone(), c.0)).collect();
        eval_grouped(&terms, value, order)
    }

    /// The polynomial as an expression (for rendering and re-use).
    pub fn to_expr(&self) -> Expr {
        let mut out = Expr::constant(0.0);
        for (m, c) in &self.terms {
            let mut t = Expr::constant(c.0);
            for (a, e) in &m.0 {
                let x = a.to_expr();
                for _ in 0..*e {
                    t = t * x.clone();
                }
            }
            out = out + t;
        }
        out
    }

    /// Renders with variable names from `names` (e.g. `0.5·x2·cos(η0 + η1) − 0.5·x2`).
    pub fn render(&self, names: &dyn Fn(Var) -> String) -> String {
        if self.terms.is_empty() {
            return "0".to_string();
        }
        let mut out = String::new();
        for (k, (m, c)) in self.terms.iter().enumerate() {
            let neg = c.0 < 0.0;
            let mag = c.0.abs();
            if k == 0 {
                if neg {
                    out.push('−');
                }
            } else {
                out.push_str(if neg { " − " } else { " + " });
            }
            let mut factors: Vec<String> = Vec::new();
            if mag != 1.0 || m.0.is_empty() {
                factors.push(format!("{mag}"));
            }
            for (a, e) in &m.0 {
                let s = a.render(names);
                factors.push(if *e == 1 { s } else { format!("{s}^{e}") });
            }
            out.push_str(&factors.join("·"));
        }
        out
    }
}

impl Atom {
    fn to_expr(&self) -> Expr {
        match self {
            Atom::Var(v) => Expr::var(*v),
            Atom::Recip(p) => p.to_expr().recip(),
            Atom::Cos(p) => p.to_expr().cos(),
            Atom::Sin(p) => p.to_expr().sin(),
            Atom::Fun(f, p) => p.to_expr().apply(*f),
            Atom::Fun2(f, p, q) => p.to_expr().apply2(*f, &q.to_expr()),
        }
    }

    fn render(&self, names: &dyn Fn(Var) -> String) -> String {
        match self {
            Atom::Var(v) => names(*v),
            Atom::Recip(p) => format!("1/({})", p.render(names)),
            Atom::Cos(p) => format!("cos({})", p.render(names)),
            Atom::Sin(p) => format!("sin({})", p.render(names)),
            Atom::Fun(f, p) => format!("{}({})", f.name(), p.render(names)),
            Atom::Fun2(f, p, q) => {
                format!("{}({}, {})", f.name(), p.render(names), q.render(names))
            }
        }
    }

    fn eval_interval(
        &self,
        value: &dyn Fn(Var) -> Interval,
        order: &[Var],
    ) -> Result<Interval, DomainError> {
        Ok(match self {
            Atom::Var(v) => value(*v),
            Atom::Recip(p) => {
                let arg = p.eval_interval(value, order)?;
                arg.recip()
                    .ok_or_else(|| DomainError { expression: format!("1/({p})"), argument: arg })?
            }
            Atom::Cos(p) => p.eval_interval(value, order)?.cos(),
            Atom::Sin(p) => p.eval_interval(value, order)?.sin(),
            Atom::Fun(f, p) => {
                let arg = p.eval_interval(value, order)?;
                f.eval_interval(arg).ok_or_else(|| DomainError {
                    expression: format!("{}({p})", f.name()),
                    argument: arg,
                })?
            }
            Atom::Fun2(f, p, q) => {
                let (x, y) = (p.eval_interval(value, order)?, q.eval_interval(value, order)?);
                f.eval_interval(x, y).ok_or_else(|| DomainError {
                    expression: format!("{}({p}, {q})", f.name()),
                    argument: x,
                })?
            }
        })
    }
}

fn eval_grouped(
    terms: &[(Monomial, f64)],
    value: &dyn Fn(Var) -> Interval,
    order: &[Var],
) -> Result<Interval, DomainError> {
    // The first variable of the order that occurs as a factor of some term.
    let split = order.iter().position(|v| terms.iter().any(|(m, _)| m.exponent_of(*v) > 0));
    let Some(pos) = split else {
        let mut s = Interval::point(0.0);
        for (m, c) in terms {
            let mut t = Interval::point(*c);
            for (a, e) in &m.0 {
                t = t * a.eval_interval(value, order)?.powi(*e);
            }
            s = s + t;
        }
        return Ok(s);
    };
    let v = order[pos];
    let rest = &order[pos + 1..];
    let mut by_power: BTreeMap<u32, Vec<(Monomial, f64)>> = BTreeMap::new();
    for (m, c) in terms {
        by_power.entry(m.exponent_of(v)).or_default().push((m.without(v), *c));
    }
    let x = value(v);
    let mut s = Interval::point(0.0);
    for (k, group) in by_power {
        let inner = eval_grouped(&group, value, rest)?;
        s = s + x.powi(k) * inner;
    }
    Ok(s)
}

impl fmt::Display for Poly {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.render(&|v| v.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::expr::Slot;
    use proptest::prelude::*;

    #[test]
    fn identities_normalise_to_zero() {
        let v = Expr::state(0);
        let s = Expr::state(1);
        let (b, p) = (Expr::state(2), Expr::state(3));
        let tau = 0.5;
        let env = &s + tau * &v * (&b + &p).cos();
        // The simulator side, built differently: d = τ·v·cos(η₀ + η₁) with η ↦ (β, Ψ).
        let d = (tau * &v) * (Expr::hidden(0) + Expr::hidden(1)).cos();
        let d = d.substitute(&|var| match var.slot {
            Slot::Hidden if var.index == 0 => Some(b.clone()),
            Slot::Hidden => Some(p.clone()),
            _ => None,
        });
        let sim = &s + d;
        assert!((&env - &sim).canonical().is_proved_zero());
        // cos(−x) = cos(x), sin(−x) = −sin(x).
        let x = Expr::state(4);
        assert!(((-&x).cos() - x.cos()).canonical().is_proved_zero());
        assert!(((-&x).sin() + x.sin()).canonical().is_proved_zero());
        // Distribution.
        let e = (&v + 1.0) * (&v - 1.0) - (&v * &v - 1.0);
        assert!(e.canonical().is_proved_zero());
        // A non-identity stays non-zero.
        assert!(!(&env - &s).canonical().poly.is_zero());
        // Inexact coefficient arithmetic is flagged.
        let e = (0.1 * &v) * 3.0 - 0.30000000000000004 * &v;
        assert!(!e.canonical().exact);
    }

    #[test]
    fn grouped_interval_removes_dependency() {
        let theta = Expr::param(0);
        let v = Expr::state(0);
        let e = &theta * &v - 0.8 * &v;
        let env = |var: Var| match var.slot {
            Slot::Param => Interval::new(0.79, 0.81),
            _ => Interval::new(3.0, 3.1),
        };
        let naive = e.eval_interval(&env).unwrap();
        let grouped = e.canonical().poly.eval_interval(&env, &[Var::new(Slot::State, 0)]).unwrap();
        assert!(naive.width() > 0.1);
        assert!(
            grouped.mag() <= 0.0310000001 && grouped.contains(-0.031) && grouped.contains(0.031)
        );
        assert_eq!(e.canonical().poly.render(&|v| v.to_string()), "−0.8·x0 + x0·θ0");
    }

    proptest! {
        /// The canonical form is the same function as the expression, and its grouped
        /// interval encloses point values.
        #[test]
        fn canonical_form_preserves_values(
            a in -3.0f64..3.0, b in -3.0f64..3.0, c in 0.5f64..3.0,
            x0 in -2.0f64..2.0, x1 in 0.5f64..2.0,
        ) {
            let x = Expr::state(0);
            let y = Expr::state(1);
            let e = (&x * a + b) * (&y + c).cos() - (&x / &y) * (&x - b) + (&x * &y).sin() * c;
            let p = e.canonical().poly;
            let val = |v: Var| if v.index == 0 { x0 } else { x1 };
            let direct = e.eval(&val);
            let via = p.eval(&val);
            prop_assert!((direct - via).abs() <= 1e-9 * (1.0 + direct.abs()));
            let env = |v: Var| if v.index == 0 { Interval::new(x0 - 0.1, x0 + 0.1) } else { Interval::new(x1, x1 + 0.2) };
            let enc = p.eval_interval(&env, &[Var::new(Slot::State, 0)]).unwrap();
            let tol = 1e-12 * (1.0 + via.abs());
            prop_assert!(enc.lo() - tol <= via && via <= enc.hi() + tol, "{} not in {}", via, enc);
            let enc2 = e.eval_interval(&env).unwrap();
            prop_assert!(enc2.contains(direct));
        }
    }
}
