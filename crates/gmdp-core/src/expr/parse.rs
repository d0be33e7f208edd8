//! The expression language of contract files: text to [`Expr`].
//!
//! ```text
//! expr    := sum
//! sum     := product (("+" | "-") product)*
//! product := unary (("*" | "/") unary)*
//! unary   := "-" unary | power
//! power   := atom ("^" unary)?                       (right-associative: a^b^c = a^(b^c))
//! atom    := number | name | name "(" expr ("," expr)* ")" | "(" expr ")"
//! number  := digits ["." digits] [("e" | "E") ["+" | "-"] digits]
//! name    := letter (letter | digit | "_")*          (ASCII; a letter or "_" first)
//! ```
//!
//! Functions: `sin cos tan exp log sqrt tanh abs` (one argument; `log` is the natural
//! logarithm) and `min max` (two). `-x^2` is `-(x^2)`. Names are resolved by the caller
//! (states, observations, parameters, hidden variables, constants); an unknown name, an
//! unknown function, a wrong number of arguments, a non-finite number, trailing text or a
//! nesting deeper than [`MAX_PARSE_DEPTH`] is an [`ExprParseError`] with the column.
//! Texts longer than [`MAX_EXPR_TEXT`] bytes are refused before parsing.

use std::fmt;

use super::{Expr, Fun, Fun2, MAX_EXPR_DEPTH};

/// The longest expression text accepted, in bytes.
pub const MAX_EXPR_TEXT: usize = 16 * 1024;

/// The deepest nesting of parentheses, unary minus, powers and function calls accepted
/// (the parser recurses once per level; the resulting tree must also stay within
/// [`MAX_EXPR_DEPTH`]).
pub const MAX_PARSE_DEPTH: usize = 128;

/// A parse error: 1-based column (in characters) and what is wrong.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ExprParseError {
    /// Column of the offending token (1-based, characters).
    pub column: usize,
    /// What is wrong.
    pub message: String,
}

impl fmt::Display for ExprParseError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "column {}: {}", self.column, self.message)
    }
}

impl std::error::Error for ExprParseError {}

/// What a name stands for, as the caller resolves it.
pub type Resolver<'a> = dyn Fn(&str) -> Result<Expr, String> + 'a;

#[derive(Clone, Debug, PartialEq)]
enum Tok {
    Num(f64),
    Name(String),
    Op(char),
    End,
}

struct Lexer {
    toks: Vec<(Tok, usize)>,
}

fn lex(text: &str) -> Result<Lexer, ExprParseError> {
    let chars: Vec<char> = text.chars().collect();
    let mut toks = Vec::new();
    let mut i = 0;
    while i < chars.len() {
        let c = chars[i];
        let col = i + 1;
        if c.is_whitespace() {
            i += 1;
        } else if c.is_ascii_digit()
            || (c == '.' && chars.get(i + 1).is_some_and(|d| d.is_ascii_digit()))
        {
            let start = i;
            while i < chars.len() && (chars[i].is_ascii_digit() || chars[i] == '.') {
                i += 1;
            }
            if i < chars.len() && (chars[i] == 'e' || chars[i] == 'E') {
                let mut j = i + 1;
                if j < chars.len() && (chars[j] == '+' || chars[j] == '-') {
                    j += 1;
                }
                if j < chars.len() && chars[j].is_ascii_digit() {
                    i = j;
                    while i < chars.len() && chars[i].is_ascii_digit() {
                        i += 1;
                    }
                }
            }
            let s: String = chars[start..i].iter().collect();
            let v: f64 = s.parse().map_err(|_| ExprParseError {
                column: col,
                message: format!("'{s}' is not a number"),
            })?;
            if !v.is_finite() {
                return Err(ExprParseError {
                    column: col,
                    message: format!("the number '{s}' is not finite"),
                });
            }
            toks.push((Tok::Num(v), col));
        } else if c.is_ascii_alphabetic() || c == '_' {
            let start = i;
            while i < chars.len() && (chars[i].is_ascii_alphanumeric() || chars[i] == '_') {
                i += 1;
            }
            toks.push((Tok::Name(chars[start..i].iter().collect()), col));
        } else if "+-*/^(),".contains(c) {
            toks.push((Tok::Op(c), col));
            i += 1;
        } else {
            return Err(ExprParseError {
                column: col,
                message: format!(
                    "unexpected character '{c}' (the language has numbers, names, + - * / ^, parentheses and function calls)"
                ),
            });
        }
    }
    toks.push((Tok::End, chars.len() + 1));
    Ok(Lexer { toks })
}

struct Parser<'r, 'a> {
    toks: Vec<(Tok, usize)>,
    pos: usize,
    resolve: &'r Resolver<'a>,
}

impl Parser<'_, '_> {
    fn peek(&self) -> &Tok {
        &self.toks[self.pos].0
    }

    fn col(&self) -> usize {
        self.toks[self.pos].1
    }

    fn err<T>(&self, message: impl Into<String>) -> Result<T, ExprParseError> {
        Err(ExprParseError { column: self.col(), message: message.into() })
    }

    fn bump(&mut self) -> Tok {
        let t = self.toks[self.pos].0.clone();
        if self.pos + 1 < self.toks.len() {
            self.pos += 1;
        }
        t
    }

    fn expect(&mut self, c: char) -> Result<(), ExprParseError> {
        if self.peek() == &Tok::Op(c) {
            self.bump();
            Ok(())
        } else {
            self.err(format!("expected '{c}', found {}", describe(self.peek())))
        }
    }

    fn checked(&self, e: Expr, col: usize) -> Result<Expr, ExprParseError> {
        if e.depth() > MAX_EXPR_DEPTH {
            return Err(ExprParseError {
                column: col,
                message: format!("the expression is nested deeper than {MAX_EXPR_DEPTH} levels"),
            });
        }
        Ok(e)
    }

    fn sum(&mut self, depth: usize) -> Result<Expr, ExprParseError> {
        let mut acc = self.product(depth)?;
        loop {
            let col = self.col();
            match self.peek() {
                Tok::Op('+') => {
                    self.bump();
                    let rhs = self.product(depth)?;
                    acc = self.checked(acc + rhs, col)?;
                }
                Tok::Op('-') => {
                    self.bump();
                    let rhs = self.product(depth)?;
                    acc = self.checked(acc - rhs, col)?;
                }
                _ => return Ok(acc),
            }
        }
    }

    fn product(&mut self, depth: usize) -> Result<Expr, ExprParseError> {
        let mut acc = self.unary(depth)?;
        loop {
            let col = self.col();
            match self.peek() {
                Tok::Op('*') => {
                    self.bump();
                    let rhs = self.unary(depth)?;
                    acc = self.checked(acc * rhs, col)?;
                }
                Tok::Op('/') => {
                    self.bump();
                    let rhs = self.unary(depth)?;
                    acc = self.checked(acc / rhs, col)?;
                }
                _ => return Ok(acc),
            }
        }
    }

    fn deeper(&self, depth: usize) -> Result<usize, ExprParseError> {
        if depth >= MAX_PARSE_DEPTH {
            return self.err(format!(
                "the expression is nested deeper than {MAX_PARSE_DEPTH} levels (parentheses, unary minus, powers, calls)"
            ));
        }
        Ok(depth + 1)
    }

    fn unary(&mut self, depth: usize) -> Result<Expr, ExprParseError> {
        if self.peek() == &Tok::Op('-') {
            let col = self.col();
            let d = self.deeper(depth)?;
            self.bump();
            let inner = self.unary(d)?;
            return self.checked(-inner, col);
        }
        self.power(depth)
    }

    fn power(&mut self, depth: usize) -> Result<Expr, ExprParseError> {
        let base = self.atom(depth)?;
        if self.peek() == &Tok::Op('^') {
            let col = self.col();
            let d = self.deeper(depth)?;
            self.bump();
            let exponent = self.unary(d)?;
            return self.checked(base.pow(&exponent), col);
        }
        Ok(base)
    }

    fn atom(&mut self, depth: usize) -> Result<Expr, ExprParseError> {
        let col = self.col();
        match self.bump() {
            Tok::Num(v) => Ok(Expr::constant(v)),
            Tok::Op('(') => {
                let d = self.deeper(depth)?;
                let e = self.sum(d)?;
                self.expect(')')?;
                Ok(e)
            }
            Tok::Name(name) => {
                if self.peek() == &Tok::Op('(') {
                    let d = self.deeper(depth)?;
                    self.bump();
                    let mut args = vec![self.sum(d)?];
                    while self.peek() == &Tok::Op(',') {
                        self.bump();
                        args.push(self.sum(d)?);
                    }
                    self.expect(')')?;
                    let e = call(&name, args)
                        .map_err(|m| ExprParseError { column: col, message: m })?;
                    return self.checked(e, col);
                }
                (self.resolve)(&name).map_err(|m| ExprParseError { column: col, message: m })
            }
            t => Err(ExprParseError {
                column: col,
                message: format!("expected a number, a name or '(', found {}", describe(&t)),
            }),
        }
    }
}

fn describe(t: &Tok) -> String {
    match t {
        Tok::Num(v) => format!("the number {v}"),
        Tok::Name(n) => format!("'{n}'"),
        Tok::Op(c) => format!("'{c}'"),
        Tok::End => "the end of the expression".to_string(),
    }
}

/// The names of the functions, with their number of arguments.
pub const FUNCTIONS: [(&str, usize); 10] = [
    ("sin", 1),
    ("cos", 1),
    ("tan", 1),
    ("exp", 1),
    ("log", 1),
    ("sqrt", 1),
    ("tanh", 1),
    ("abs", 1),
    ("min", 2),
    ("max", 2),
];

fn call(name: &str, args: Vec<Expr>) -> Result<Expr, String> {
    let Some(&(_, arity)) = FUNCTIONS.iter().find(|(n, _)| *n == name) else {
        return Err(format!(
            "unknown function '{name}' (known: {})",
            FUNCTIONS.iter().map(|(n, _)| *n).collect::<Vec<_>>().join(", ")
        ));
    };
    if args.len() != arity {
        return Err(format!(
            "{name} takes {arity} argument{}, got {}",
            if arity == 1 { "" } else { "s" },
            args.len()
        ));
    }
    let a = &args[0];
    Ok(match name {
        "sin" => a.sin(),
        "cos" => a.cos(),
        "tan" => a.apply(Fun::Tan),
        "exp" => a.apply(Fun::Exp),
        "log" => a.apply(Fun::Ln),
        "sqrt" => a.apply(Fun::Sqrt),
        "tanh" => a.apply(Fun::Tanh),
        "abs" => a.apply(Fun::Abs),
        "min" => a.apply2(Fun2::Min, &args[1]),
        "max" => a.apply2(Fun2::Max, &args[1]),
        _ => unreachable!("every listed function is handled"),
    })
}

impl Expr {
    /// Parses `text` in the expression language (module docs), resolving names with
    /// `resolve` (which returns the expression a name stands for, or why it is not allowed
    /// there, e.g. "an environment state in the simulator's adversary").
    pub fn parse(text: &str, resolve: &Resolver<'_>) -> Result<Expr, ExprParseError> {
        if text.len() > MAX_EXPR_TEXT {
            return Err(ExprParseError {
                column: 1,
                message: format!(
                    "the expression has {} bytes; at most {MAX_EXPR_TEXT}",
                    text.len()
                ),
            });
        }
        let lexer = lex(text)?;
        let mut p = Parser { toks: lexer.toks, pos: 0, resolve };
        if p.peek() == &Tok::End {
            return p.err("the expression is empty");
        }
        let e = p.sum(0)?;
        if p.peek() != &Tok::End {
            return p.err(format!("unexpected {} after the expression", describe(p.peek())));
        }
        Ok(e)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::expr::{Slot, Var};
    use crate::interval::Interval;
    use proptest::prelude::*;

    fn names(name: &str) -> Result<Expr, String> {
        match name {
            "x" => Ok(Expr::state(0)),
            "y" => Ok(Expr::state(1)),
            "theta" => Ok(Expr::param(0)),
            "g" => Ok(Expr::constant(9.81)),
            other => Err(format!("unknown variable '{other}'")),
        }
    }

    fn eval(text: &str, x: f64, y: f64) -> f64 {
        let e = Expr::parse(text, &names).unwrap();
        e.eval(&|v: Var| match (v.slot, v.idx()) {
            (Slot::State, 0) => x,
            (Slot::State, 1) => y,
            (Slot::Param, 0) => 0.5,
            _ => f64::NAN,
        })
    }

    #[test]
    fn precedence_associativity_and_functions() {
        assert_eq!(eval("1 + 2 * 3", 0.0, 0.0), 7.0);
        assert_eq!(eval("-x^2", 3.0, 0.0), -9.0);
        assert_eq!(eval("2^3^2", 0.0, 0.0), 512.0);
        assert_eq!(eval("(1 + 2) * 3", 0.0, 0.0), 9.0);
        assert_eq!(eval("x - y - 1", 5.0, 1.0), 3.0);
        assert_eq!(eval("x / y / 2", 8.0, 2.0), 2.0);
        assert!((eval("sin(x)^2 + cos(x)^2", 0.7, 0.0) - 1.0).abs() < 1e-15);
        assert_eq!(eval("max(x, y) - min(x, y) + abs(-2)", 1.0, 4.0), 5.0);
        assert!((eval("exp(log(x)) + sqrt(4) + tanh(0) + tan(0)", 2.5, 0.0) - 4.5).abs() < 1e-15);
        assert_eq!(eval("theta * g", 0.0, 0.0), 0.5 * 9.81);
        assert_eq!(eval("1.5e-3 * 2E2 + .5", 0.0, 0.0), 0.8);
    }

    #[test]
    fn errors_name_the_column_and_the_problem() {
        let e = |t: &str| Expr::parse(t, &names).unwrap_err();
        assert_eq!(e("x + z").column, 5);
        assert!(e("x + z").message.contains("unknown variable 'z'"));
        assert!(e("foo(x)").message.contains("unknown function 'foo'"));
        assert!(e("min(x)").message.contains("min takes 2 arguments, got 1"));
        assert!(e("x +").message.contains("end of the expression"));
        assert!(e("(x").message.contains("expected ')'"));
        assert!(e("x y").message.contains("unexpected 'y'"));
        assert!(e("x # 2").message.contains("unexpected character '#'"));
        assert!(e("1e999").message.contains("not finite"));
        assert!(e("").message.contains("empty"));
        let deep = format!("{}x{}", "(".repeat(300), ")".repeat(300));
        assert!(e(&deep).message.contains("nested deeper"));
        let minus = format!("{}x", "-".repeat(10_000));
        assert!(e(&minus).message.contains("nested deeper"));
        let long = "x+".repeat(9000) + "x";
        assert!(e(&long).message.contains("bytes"));
        // A long flat sum builds a deep tree: refused by the tree depth.
        let flat = "x+".repeat(400) + "x";
        assert!(e(&flat).message.contains("deeper than 256"));
    }

    #[test]
    fn a_division_that_can_reach_zero_is_found_by_interval_arithmetic() {
        let e = Expr::parse("1 / (x - 1)", &names).unwrap();
        let over = |lo: f64, hi: f64| move |_: Var| Interval::new(lo, hi);
        assert!(e.eval_interval(&over(0.0, 2.0)).is_err());
        assert!(e.eval_interval(&over(2.0, 3.0)).is_ok());
        let l = Expr::parse("log(x)", &names).unwrap();
        assert!(l.eval_interval(&over(-1.0, 1.0)).is_err());
    }

    proptest! {
        /// Rendering parses back to an expression with the same values.
        #[test]
        fn render_round_trips(a in -3.0f64..3.0, b in 0.1f64..3.0, pick in 0usize..6) {
            let texts = ["x * y + 2", "-(x - y) / 3", "sin(x) * cos(y)", "max(x, y)^2", "exp(-x^2) * tanh(y)", "abs(x) + sqrt(y)"];
            let e = Expr::parse(texts[pick], &names).unwrap();
            let rendered = e.render(&|v: Var| if v.idx() == 0 { "x".into() } else { "y".into() })
                .replace('·', "*").replace('−', "-");
            let back = Expr::parse(&rendered, &names).unwrap();
            let at = |v: Var| if v.idx() == 0 { a } else { b };
            let (p, q) = (e.eval(&at), back.eval(&at));
            prop_assert!((p - q).abs() <= 1e-12 * p.abs().max(1.0), "{} -> {rendered}: {p} vs {q}", texts[pick]);
        }

        /// Arbitrary text never panics.
        #[test]
        fn arbitrary_text_never_panics(text in "[-+*/^(),. 0-9a-z_#]{0,60}") {
            let _ = Expr::parse(&text, &names);
        }
    }
}
