//! Syntactically co-safe LTL (scLTL, §2.2 of the paper): formulas, a parser, and a direct
//! evaluator of good prefixes.
//!
//! Grammar (the paper's, with `F` as sugar and parentheses):
//!
//! `ψ ::= true | p | ¬p | ψ ∨ ψ | ψ ∧ ψ | ψ U ψ | X ψ | F ψ | ( ψ )`, with `F ψ = true U ψ`.
//!
//! Accepted spellings: `true` (`⊤`), `!` / `¬` / `~`, `|` / `||` / `∨`, `&` / `&&` / `∧`, `U`,
//! `X` (`○`, `◯`), `F` (`◇`). Precedence from loosest to tightest: `|`, `&`, `U` (right
//! associative), then the prefix operators `!`, `X`, `F`. The single capitals `U X F G R W M`
//! are operators and cannot name propositions. Propositions are identifiers
//! `[A-Za-z_][A-Za-z0-9_.]*`.
//!
//! Formulas are bounded: a formula's tree nests at most [`MAX_DEPTH`] levels (operators
//! inside operators), its text nests parentheses and prefix operators at most
//! `2 × MAX_DEPTH` deep, and it has at most [`MAX_LENGTH`] bytes; deeper or longer texts are
//! refused with the limit named, before anything recursive runs on them (the parser, the
//! automaton construction and the evaluator all recurse over the tree).
//!
//! Formulas outside scLTL are rejected with a message that points at the offending token:
//! a negation of anything but an atomic proposition, `G`/`□` (always), `R`, `W`, `M`,
//! implication and equivalence, and `false`.
//!
//! The finite-trace semantics ([`Formula::is_good_prefix`]) is the informative-prefix
//! semantics of Kupferman and Vardi: a finite word `w = a₀…a_{n−1}` is a good prefix when the
//! formula holds at position 0 reading positions `≥ n` as unknown (literals there are
//! false, `true` stays true). Every infinite word that satisfies an scLTL formula has such a
//! prefix (structural induction), so the automaton of these prefixes accepts exactly the
//! formula's infinite-word language.

use std::collections::BTreeSet;
use std::fmt;

use gmdp_core::Letter;

/// An scLTL formula (positive normal form: negation only on propositions).
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Formula {
    /// `true`.
    True,
    /// An atomic proposition `p`.
    Prop(String),
    /// A negated atomic proposition `¬p`.
    NotProp(String),
    /// `ψ₁ ∨ ψ₂`.
    Or(Box<Formula>, Box<Formula>),
    /// `ψ₁ ∧ ψ₂`.
    And(Box<Formula>, Box<Formula>),
    /// `ψ₁ U ψ₂`.
    Until(Box<Formula>, Box<Formula>),
    /// `X ψ`.
    Next(Box<Formula>),
    /// `F ψ`, sugar for `true U ψ`.
    Eventually(Box<Formula>),
}

/// The deepest nesting a formula may have: a proposition has depth 1, every operator and
/// every pair of parentheses around a formula adds one.
pub const MAX_DEPTH: usize = 256;

/// The longest formula text, in bytes.
pub const MAX_LENGTH: usize = 64 * 1024;

impl Formula {
    /// Parses a formula (see the module docs for the grammar and the limits).
    pub fn parse(text: &str) -> Result<Formula, ParseError> {
        if text.len() > MAX_LENGTH {
            return Err(ParseError::new(
                text,
                MAX_LENGTH,
                format!("the formula has {} bytes; at most {MAX_LENGTH}", text.len()),
            ));
        }
        Parser::new(text)?.parse_all()
    }

    /// The nesting depth of the tree (a proposition has depth 1), computed without
    /// recursion so that it is safe on any tree.
    pub fn depth(&self) -> usize {
        let mut max = 0;
        let mut stack = vec![(self, 1usize)];
        while let Some((f, d)) = stack.pop() {
            max = max.max(d);
            match f {
                Formula::True | Formula::Prop(_) | Formula::NotProp(_) => {}
                Formula::Or(a, b) | Formula::And(a, b) | Formula::Until(a, b) => {
                    stack.push((a, d + 1));
                    stack.push((b, d + 1));
                }
                Formula::Next(a) | Formula::Eventually(a) => stack.push((a, d + 1)),
            }
        }
        max
    }

    /// The number of nodes of the tree (operators and atoms), computed without recursion.
    pub fn size(&self) -> usize {
        let mut n = 0;
        let mut stack = vec![self];
        while let Some(f) = stack.pop() {
            n += 1;
            match f {
                Formula::True | Formula::Prop(_) | Formula::NotProp(_) => {}
                Formula::Or(a, b) | Formula::And(a, b) | Formula::Until(a, b) => {
                    stack.push(a);
                    stack.push(b);
                }
                Formula::Next(a) | Formula::Eventually(a) => stack.push(a),
            }
        }
        n
    }

    /// The atomic propositions the formula names, sorted and without duplicates.
    pub fn propositions(&self) -> Vec<String> {
        let mut set = BTreeSet::new();
        self.collect_props(&mut set);
        set.into_iter().collect()
    }

    fn collect_props(&self, set: &mut BTreeSet<String>) {
        match self {
            Formula::True => {}
            Formula::Prop(p) | Formula::NotProp(p) => {
                set.insert(p.clone());
            }
            Formula::Or(a, b) | Formula::And(a, b) | Formula::Until(a, b) => {
                a.collect_props(set);
                b.collect_props(set);
            }
            Formula::Next(a) | Formula::Eventually(a) => a.collect_props(set),
        }
    }

    /// Whether the finite word is a good (informative) prefix: every infinite continuation
    /// satisfies the formula, as witnessed by the word alone (module docs).
    ///
    /// `propositions` gives the bit of each proposition in the letters (bit `k` =
    /// `propositions[k]`); a proposition the list does not name is false everywhere.
    ///
    /// This evaluator works directly on the formula (dynamic programming over positions,
    /// right to left), independently of the automaton construction; the tests compare the two.
    pub fn is_good_prefix(&self, word: &[Letter], propositions: &[String]) -> bool {
        self.sat(word, propositions)[0]
    }

    /// `sat[i]` for positions `i = 0..=n` (position `n` stands for every unknown position).
    fn sat(&self, word: &[Letter], props: &[String]) -> Vec<bool> {
        let n = word.len();
        match self {
            Formula::True => vec![true; n + 1],
            Formula::Prop(p) | Formula::NotProp(p) => {
                let bit = props.iter().position(|q| q == p);
                let positive = matches!(self, Formula::Prop(_));
                let mut out: Vec<bool> = word
                    .iter()
                    .map(|&a| {
                        let holds = bit.is_some_and(|b| a & (1 << b) != 0);
                        holds == positive
                    })
                    .collect();
                out.push(false);
                out
            }
            Formula::Or(a, b) => {
                let (x, y) = (a.sat(word, props), b.sat(word, props));
                x.iter().zip(&y).map(|(p, q)| *p || *q).collect()
            }
            Formula::And(a, b) => {
                let (x, y) = (a.sat(word, props), b.sat(word, props));
                x.iter().zip(&y).map(|(p, q)| *p && *q).collect()
            }
            Formula::Next(a) => {
                let x = a.sat(word, props);
                (0..=n).map(|i| x[(i + 1).min(n)]).collect()
            }
            Formula::Until(a, b) => Self::until(&a.sat(word, props), &b.sat(word, props)),
            Formula::Eventually(b) => Self::until(&vec![true; n + 1], &b.sat(word, props)),
        }
    }

    fn until(x: &[bool], y: &[bool]) -> Vec<bool> {
        let n = x.len() - 1;
        let mut out = vec![false; n + 1];
        // At the unknown position the least fixpoint of s = y ∨ (x ∧ s) is y.
        out[n] = y[n];
        for i in (0..n).rev() {
            out[i] = y[i] || (x[i] && out[i + 1]);
        }
        out
    }
}

impl fmt::Display for Formula {
    /// Fully parenthesised ASCII form, which [`Formula::parse`] reads back to the same tree.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Formula::True => f.write_str("true"),
            Formula::Prop(p) => f.write_str(p),
            Formula::NotProp(p) => write!(f, "!{p}"),
            Formula::Or(a, b) => write!(f, "({a} | {b})"),
            Formula::And(a, b) => write!(f, "({a} & {b})"),
            Formula::Until(a, b) => write!(f, "({a} U {b})"),
            Formula::Next(a) => write!(f, "X {a}"),
            Formula::Eventually(a) => write!(f, "F {a}"),
        }
    }
}

/// A formula that did not parse, with the position of the problem.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ParseError {
    formula: String,
    byte: usize,
    column: usize,
    message: String,
}

impl ParseError {
    fn new(formula: &str, byte: usize, message: impl Into<String>) -> Self {
        let column = formula[..byte.min(formula.len())].chars().count() + 1;
        Self { formula: formula.to_string(), byte, column, message: message.into() }
    }

    /// What is wrong (one line, without the position).
    pub fn message(&self) -> &str {
        &self.message
    }

    /// Byte offset of the problem in the formula text.
    pub fn byte(&self) -> usize {
        self.byte
    }

    /// 1-based character column of the problem.
    pub fn column(&self) -> usize {
        self.column
    }

    /// The formula text.
    pub fn formula(&self) -> &str {
        &self.formula
    }

    /// Two lines: the formula, and a caret under the offending character.
    pub fn caret(&self) -> String {
        format!("{}\n{}^", self.formula, " ".repeat(self.column - 1))
    }
}

impl fmt::Display for ParseError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "scLTL: {} at column {} (byte {})\n  {}\n  {}^",
            self.message,
            self.column,
            self.byte,
            self.formula,
            " ".repeat(self.column - 1)
        )
    }
}

impl std::error::Error for ParseError {}

#[derive(Clone, Debug, PartialEq)]
enum Tok {
    LParen,
    RParen,
    Not,
    Or,
    And,
    Until,
    Next,
    Eventually,
    True,
    Ident(String),
    End,
}

impl Tok {
    fn describe(&self) -> String {
        match self {
            Tok::LParen => "'('".into(),
            Tok::RParen => "')'".into(),
            Tok::Not => "negation".into(),
            Tok::Or => "'|'".into(),
            Tok::And => "'&'".into(),
            Tok::Until => "'U'".into(),
            Tok::Next => "'X'".into(),
            Tok::Eventually => "'F'".into(),
            Tok::True => "'true'".into(),
            Tok::Ident(s) => format!("proposition '{s}'"),
            Tok::End => "the end of the formula".into(),
        }
    }
}

struct Parser<'a> {
    text: &'a str,
    toks: Vec<(Tok, usize)>,
    pos: usize,
    /// Nesting of the recursive calls in progress (parentheses and prefix operators).
    nesting: usize,
}

/// A parsed sub-formula with its depth.
type Parsed = (Formula, usize);

impl<'a> Parser<'a> {
    fn new(text: &'a str) -> Result<Self, ParseError> {
        let toks = lex(text)?;
        Ok(Self { text, toks, pos: 0, nesting: 0 })
    }

    fn peek(&self) -> &Tok {
        &self.toks[self.pos].0
    }

    fn at(&self) -> usize {
        self.toks[self.pos].1
    }

    fn bump(&mut self) -> (Tok, usize) {
        let t = self.toks[self.pos].clone();
        if self.pos + 1 < self.toks.len() {
            self.pos += 1;
        }
        t
    }

    fn err(&self, byte: usize, message: impl Into<String>) -> ParseError {
        ParseError::new(self.text, byte, message)
    }

    fn too_deep(&self, byte: usize) -> ParseError {
        self.err(
            byte,
            format!("the formula nests more than {MAX_DEPTH} levels deep (at most {MAX_DEPTH})"),
        )
    }

    /// A node of depth `depth` ending at `byte`, refused when deeper than the limit.
    fn node(&self, f: Formula, depth: usize, byte: usize) -> Result<Parsed, ParseError> {
        if depth > MAX_DEPTH {
            return Err(self.too_deep(byte));
        }
        Ok((f, depth))
    }

    /// Enters a recursive call. The parser's own stack is bounded too: by twice the depth
    /// limit, since the fully parenthesised form of a tree of depth `d` (its `Display`)
    /// nests parentheses and right-hand sides of `U` up to `2d` deep.
    fn enter(&mut self, byte: usize) -> Result<(), ParseError> {
        self.nesting += 1;
        if self.nesting > 2 * MAX_DEPTH {
            return Err(self.too_deep(byte));
        }
        Ok(())
    }

    fn parse_all(mut self) -> Result<Formula, ParseError> {
        if *self.peek() == Tok::End {
            return Err(self.err(0, "empty formula"));
        }
        let (f, _) = self.parse_or()?;
        match self.peek() {
            Tok::End => Ok(f),
            Tok::RParen => Err(self.err(self.at(), "unmatched ')'")),
            t => Err(self.err(
                self.at(),
                format!("expected an operator or the end of the formula, found {}", t.describe()),
            )),
        }
    }

    fn parse_or(&mut self) -> Result<Parsed, ParseError> {
        let (mut lhs, mut depth) = self.parse_and()?;
        while *self.peek() == Tok::Or {
            let at = self.at();
            self.bump();
            let (rhs, d) = self.parse_and()?;
            (lhs, depth) =
                self.node(Formula::Or(Box::new(lhs), Box::new(rhs)), depth.max(d) + 1, at)?;
        }
        Ok((lhs, depth))
    }

    fn parse_and(&mut self) -> Result<Parsed, ParseError> {
        let (mut lhs, mut depth) = self.parse_until()?;
        while *self.peek() == Tok::And {
            let at = self.at();
            self.bump();
            let (rhs, d) = self.parse_until()?;
            (lhs, depth) =
                self.node(Formula::And(Box::new(lhs), Box::new(rhs)), depth.max(d) + 1, at)?;
        }
        Ok((lhs, depth))
    }

    fn parse_until(&mut self) -> Result<Parsed, ParseError> {
        let (lhs, depth) = self.parse_unary()?;
        if *self.peek() == Tok::Until {
            let at = self.at();
            self.bump();
            self.enter(at)?;
            let (rhs, d) = self.parse_until()?;
            self.nesting -= 1;
            return self.node(Formula::Until(Box::new(lhs), Box::new(rhs)), depth.max(d) + 1, at);
        }
        Ok((lhs, depth))
    }

    fn parse_unary(&mut self) -> Result<Parsed, ParseError> {
        let at = self.at();
        match self.peek().clone() {
            Tok::Not => {
                self.bump();
                self.enter(at)?;
                let (operand, _) = self.parse_unary()?;
                self.nesting -= 1;
                match operand {
                    Formula::Prop(p) => Ok((Formula::NotProp(p), 1)),
                    other => Err(self.err(
                        at,
                        format!(
                            "negation applies only to an atomic proposition in scLTL, not to '{other}'"
                        ),
                    )),
                }
            }
            Tok::Next | Tok::Eventually => {
                let next = *self.peek() == Tok::Next;
                self.bump();
                self.enter(at)?;
                let (operand, d) = self.parse_unary()?;
                self.nesting -= 1;
                let f = if next {
                    Formula::Next(Box::new(operand))
                } else {
                    Formula::Eventually(Box::new(operand))
                };
                self.node(f, d + 1, at)
            }
            Tok::True => {
                self.bump();
                Ok((Formula::True, 1))
            }
            Tok::Ident(name) => {
                self.bump();
                Ok((Formula::Prop(name), 1))
            }
            Tok::LParen => {
                self.bump();
                if *self.peek() == Tok::RParen {
                    return Err(self.err(self.at(), "empty parentheses"));
                }
                self.enter(at)?;
                let inner = self.parse_or()?;
                self.nesting -= 1;
                if *self.peek() != Tok::RParen {
                    return Err(self.err(
                        self.at(),
                        format!(
                            "expected ')' to close the '(' at column {}, found {}",
                            col(self.text, at),
                            self.peek().describe()
                        ),
                    ));
                }
                self.bump();
                Ok(inner)
            }
            t => Err(self.err(at, format!("expected a formula, found {}", t.describe()))),
        }
    }
}

fn col(text: &str, byte: usize) -> usize {
    text[..byte].chars().count() + 1
}

fn lex(text: &str) -> Result<Vec<(Tok, usize)>, ParseError> {
    let mut toks = Vec::new();
    let mut chars = text.char_indices().peekable();
    while let Some(&(i, c)) = chars.peek() {
        if c.is_whitespace() {
            chars.next();
            continue;
        }
        let tok = match c {
            '(' => Some(Tok::LParen),
            ')' => Some(Tok::RParen),
            '!' | '¬' | '~' => Some(Tok::Not),
            '∨' => Some(Tok::Or),
            '∧' => Some(Tok::And),
            '⊤' => Some(Tok::True),
            '○' | '◯' => Some(Tok::Next),
            '◇' => Some(Tok::Eventually),
            _ => None,
        };
        if let Some(t) = tok {
            chars.next();
            toks.push((t, i));
            continue;
        }
        match c {
            '|' | '&' => {
                chars.next();
                if chars.peek().is_some_and(|&(_, d)| d == c) {
                    chars.next();
                }
                toks.push((if c == '|' { Tok::Or } else { Tok::And }, i));
            }
            '□' => {
                return Err(ParseError::new(
                    text,
                    i,
                    "'□' (always) is not co-safe: scLTL has no G",
                ));
            }
            '→' | '↔' | '⇒' | '⇔' => {
                return Err(ParseError::new(
                    text,
                    i,
                    "implication and equivalence are outside scLTL's grammar (write !p | ψ for an atomic p)",
                ));
            }
            '-' | '=' | '<' => {
                return Err(ParseError::new(
                    text,
                    i,
                    "implication and equivalence are outside scLTL's grammar (write !p | ψ for an atomic p)",
                ));
            }
            c if c.is_ascii_alphabetic() || c == '_' => {
                let mut end = i;
                while let Some(&(j, d)) = chars.peek() {
                    if d.is_ascii_alphanumeric() || d == '_' || d == '.' {
                        end = j + d.len_utf8();
                        chars.next();
                    } else {
                        break;
                    }
                }
                let word = &text[i..end];
                let t = match word {
                    "true" => Tok::True,
                    "U" => Tok::Until,
                    "X" => Tok::Next,
                    "F" => Tok::Eventually,
                    "G" => {
                        return Err(ParseError::new(
                            text,
                            i,
                            "'G' (always) is not co-safe: scLTL has no G (a bounded domain is a proposition, e.g. 'safe U target')",
                        ));
                    }
                    "R" | "W" | "M" => {
                        return Err(ParseError::new(
                            text,
                            i,
                            format!(
                                "'{word}' (release/weak until) is not part of scLTL's grammar (true, p, !p, |, &, U, X, F)"
                            ),
                        ));
                    }
                    "false" => {
                        return Err(ParseError::new(
                            text,
                            i,
                            "'false' is not part of scLTL's grammar (true, p, !p, |, &, U, X, F)",
                        ));
                    }
                    _ => Tok::Ident(word.to_string()),
                };
                toks.push((t, i));
            }
            other => {
                return Err(ParseError::new(text, i, format!("unexpected character '{other}'")));
            }
        }
    }
    toks.push((Tok::End, text.len()));
    Ok(toks)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use proptest::prelude::*;

    fn p(s: &str) -> Formula {
        Formula::Prop(s.into())
    }
    fn bx(f: Formula) -> Box<Formula> {
        Box::new(f)
    }

    #[test]
    fn precedence_and_spellings() {
        let f = Formula::parse("a | b & c U d").unwrap();
        assert_eq!(
            f,
            Formula::Or(
                bx(p("a")),
                bx(Formula::And(bx(p("b")), bx(Formula::Until(bx(p("c")), bx(p("d"))))))
            )
        );
        // U is right associative.
        assert_eq!(
            Formula::parse("a U b U c").unwrap(),
            Formula::Until(bx(p("a")), bx(Formula::Until(bx(p("b")), bx(p("c")))))
        );
        // Unicode and doubled ASCII spellings give the same trees.
        assert_eq!(
            Formula::parse("(safe ∧ ¬collision) U target").unwrap(),
            Formula::parse("(safe && !collision) U target").unwrap()
        );
        assert_eq!(Formula::parse("◇ a ∨ ○ b").unwrap(), Formula::parse("F a || X b").unwrap());
        assert_eq!(Formula::parse("⊤ U a").unwrap(), Formula::parse("true U a").unwrap());
        assert_eq!(Formula::parse("!(a)").unwrap(), Formula::NotProp("a".into()));
        assert_eq!(
            Formula::parse("X F !a").unwrap(),
            Formula::Next(bx(Formula::Eventually(bx(Formula::NotProp("a".into())))))
        );
        assert_eq!(Formula::parse("p_1.x").unwrap(), p("p_1.x"));
        assert_eq!(
            Formula::parse("(safe & !collision) U target").unwrap().propositions(),
            vec!["collision".to_string(), "safe".into(), "target".into()]
        );
    }

    fn check_err(text: &str, column: usize, fragment: &str) {
        let err = Formula::parse(text).unwrap_err();
        assert_eq!(err.column(), column, "{text}: {err}");
        assert!(err.message().contains(fragment), "{text}: {}", err.message());
        let caret = err.caret();
        let last = caret.lines().last().unwrap();
        assert_eq!(last.chars().count(), column, "{caret}");
        assert!(format!("{err}").contains('^'));
    }

    #[test]
    fn parse_errors_point_at_the_problem() {
        check_err("", 1, "empty formula");
        check_err("a &", 4, "expected a formula");
        check_err("(a | b", 7, "expected ')'");
        check_err("a | b)", 6, "unmatched ')'");
        check_err("a b", 3, "expected an operator");
        check_err("G a", 1, "not co-safe");
        check_err("a U □ b", 5, "not co-safe");
        check_err("!(a & b)", 1, "negation applies only");
        check_err("a & !!b", 5, "negation applies only");
        check_err("!true", 1, "negation applies only");
        check_err("a -> b", 3, "implication");
        check_err("a → b", 3, "implication");
        check_err("a R b", 3, "release");
        check_err("a | false", 5, "'false'");
        check_err("a # b", 3, "unexpected character '#'");
        check_err("()", 2, "empty parentheses");
        // Columns count characters, bytes count bytes.
        let err = Formula::parse("¬a ∧ #").unwrap_err();
        assert_eq!((err.column(), err.byte()), (6, 8));
    }

    #[test]
    fn good_prefix_semantics_by_hand() {
        let props: Vec<String> = vec!["a".into(), "b".into()];
        let a = 0b01;
        let b = 0b10;
        let f = Formula::parse("!b U a").unwrap();
        assert!(f.is_good_prefix(&[0, 0, a], &props));
        assert!(!f.is_good_prefix(&[0, b, a], &props));
        assert!(!f.is_good_prefix(&[0, 0], &props));
        assert!(f.is_good_prefix(&[a | b], &props));
        let g = Formula::parse("X X a").unwrap();
        assert!(!g.is_good_prefix(&[a, a], &props));
        assert!(g.is_good_prefix(&[0, 0, a], &props));
        assert!(Formula::True.is_good_prefix(&[], &props));
        assert!(!Formula::parse("a").unwrap().is_good_prefix(&[], &props));
        // A proposition missing from the list is false everywhere.
        assert!(Formula::parse("!zz").unwrap().is_good_prefix(&[a], &props));
    }

    #[test]
    fn nesting_beyond_the_limits_is_refused_without_recursing_into_it() {
        // Tree depth: 256 is allowed, 257 is not (prefix operators and binary chains alike).
        let ok = format!("{}a", "X ".repeat(MAX_DEPTH - 1));
        assert_eq!(Formula::parse(&ok).unwrap().depth(), MAX_DEPTH);
        for text in [
            format!("{}a", "X ".repeat(MAX_DEPTH)),
            format!("{}a", "F ".repeat(10_000)),
            vec!["a"; MAX_DEPTH + 1].join(" | "),
            vec!["a"; MAX_DEPTH + 1].join(" & "),
            vec!["a"; MAX_DEPTH + 1].join(" U "),
            format!("{}a{}", "(".repeat(10_000), ")".repeat(10_000)),
            format!("{}a", "!".repeat(10_000)),
        ] {
            let err = Formula::parse(&text).unwrap_err();
            assert!(err.message().contains("at most 256"), "{}", err.message());
        }
        // Long texts are refused by length.
        let long = vec!["a"; 40_000].join("|");
        assert!(Formula::parse(&long).unwrap_err().message().contains("at most 65536"));
        // The fully parenthesised form of a formula at the depth limit parses back.
        let chain = vec!["a"; MAX_DEPTH].join(" U ");
        let f = Formula::parse(&chain).unwrap();
        assert_eq!(f.depth(), MAX_DEPTH);
        assert_eq!(Formula::parse(&f.to_string()).unwrap(), f);
        assert_eq!(f.size(), 2 * MAX_DEPTH - 1);
    }

    /// Random scLTL formulas over `a, b, c` (also used by the DFA tests).
    pub(crate) fn arb_formula() -> impl Strategy<Value = Formula> {
        let leaf = prop_oneof![
            Just(Formula::True),
            prop::sample::select(vec!["a", "b", "c"]).prop_map(|s| Formula::Prop(s.into())),
            prop::sample::select(vec!["a", "b", "c"]).prop_map(|s| Formula::NotProp(s.into())),
        ];
        leaf.prop_recursive(3, 12, 2, |inner| {
            prop_oneof![
                (inner.clone(), inner.clone()).prop_map(|(x, y)| Formula::Or(bx(x), bx(y))),
                (inner.clone(), inner.clone()).prop_map(|(x, y)| Formula::And(bx(x), bx(y))),
                (inner.clone(), inner.clone()).prop_map(|(x, y)| Formula::Until(bx(x), bx(y))),
                inner.clone().prop_map(|x| Formula::Next(bx(x))),
                inner.prop_map(|x| Formula::Eventually(bx(x))),
            ]
        })
    }

    proptest! {
        #[test]
        fn display_parses_back_to_the_same_formula(f in arb_formula()) {
            prop_assert_eq!(Formula::parse(&f.to_string()).unwrap(), f);
        }
    }
}
