//! Guards of hand-written DFA transitions: propositional formulas over the regions.
//!
//! A guard is an scLTL formula without temporal operators (`true`, `p`, `!p`, `&`, `|`,
//! parentheses), parsed by [`synth::Formula::parse`] and evaluated on one letter.

use gmdp_core::{DfaStateId, Letter};
use synth::{Dfa, Formula};

use super::HandDfa;

/// Parses a guard; the error says why it is not propositional.
pub fn parse_guard(text: &str) -> Result<Formula, String> {
    let formula = Formula::parse(text).map_err(|e| {
        format!(
            "'{}' is not a propositional guard: {} at column {}",
            super::schema::abbreviate(text),
            e.message(),
            e.column()
        )
    })?;
    if has_temporal(&formula) {
        return Err(format!(
            "'{}' is not a propositional guard: U, X and F have no meaning on one letter",
            super::schema::abbreviate(text)
        ));
    }
    Ok(formula)
}

fn has_temporal(f: &Formula) -> bool {
    match f {
        Formula::True | Formula::Prop(_) | Formula::NotProp(_) => false,
        Formula::Or(a, b) | Formula::And(a, b) => has_temporal(a) || has_temporal(b),
        Formula::Until(..) | Formula::Next(_) | Formula::Eventually(_) => true,
    }
}

/// Whether a propositional `guard` holds on `letter` (bit `i` = `propositions[i]` holds).
///
/// # Panics
/// If the guard is temporal or names an unknown proposition (validated by the loader).
pub fn holds(guard: &Formula, letter: Letter, propositions: &[String]) -> bool {
    let bit = |p: &str| {
        let i = propositions.iter().position(|q| q == p).expect("guard propositions validated");
        letter >> i & 1 == 1
    };
    match guard {
        Formula::True => true,
        Formula::Prop(p) => bit(p),
        Formula::NotProp(p) => !bit(p),
        Formula::Or(a, b) => holds(a, letter, propositions) || holds(b, letter, propositions),
        Formula::And(a, b) => holds(a, letter, propositions) && holds(b, letter, propositions),
        Formula::Until(..) | Formula::Next(_) | Formula::Eventually(_) => {
            panic!("temporal guard (validated by the loader)")
        }
    }
}

/// The automaton of a hand-written DFA over `propositions` (the regions, in bit order):
/// from each state the first transition in file order whose guard holds is taken, none
/// means stay; accepting states are absorbing.
///
/// # Errors
/// When a guard does not parse (the loader rejects that already) or the automaton is
/// malformed; the message says which.
pub fn hand_dfa(d: &HandDfa, propositions: &[String]) -> Result<Dfa, String> {
    let mut guards: Vec<Vec<(Formula, usize)>> = vec![Vec::new(); d.n_states];
    for (from, text, to) in &d.transitions {
        let g = parse_guard(text)?;
        guards[*from].push((g, *to));
    }
    let accepting: Vec<DfaStateId> = d.accepting.iter().map(|&q| DfaStateId::new(q)).collect();
    let dfa = Dfa::from_transitions(
        propositions.to_vec(),
        d.n_states,
        DfaStateId::new(d.initial),
        &accepting,
        |q, a| {
            guards[q.index()]
                .iter()
                .find(|(g, _)| holds(g, a, propositions))
                .map_or(q, |(_, to)| DfaStateId::new(*to))
        },
    )
    .map_err(|e| e.to_string())?;
    Ok(dfa)
}

#[cfg(test)]
mod tests {
    use super::*;
    use synth::StateKind;

    fn props() -> Vec<String> {
        vec!["p1".into(), "p2".into(), "p3".into()]
    }

    #[test]
    fn guards_evaluate_on_letters() {
        let p = props();
        let g = parse_guard("p1 & !p2").unwrap();
        assert!(holds(&g, 0b001, &p));
        assert!(!holds(&g, 0b011, &p));
        assert!(!holds(&g, 0b000, &p));
        let g = parse_guard("p2 | (p3 & true)").unwrap();
        assert!(holds(&g, 0b100, &p) && holds(&g, 0b010, &p) && !holds(&g, 0b001, &p));
        assert!(parse_guard("p1 U p2").unwrap_err().contains("propositional"));
        assert!(parse_guard("G p1").unwrap_err().contains("not a propositional guard"));
        assert!(parse_guard("p1 &").is_err());
    }

    #[test]
    fn package_delivery_automaton_by_hand() {
        let d = HandDfa {
            n_states: 3,
            initial: 0,
            accepting: vec![2],
            transitions: vec![(0, "p1".into(), 1), (1, "p2".into(), 0), (1, "p3".into(), 2)],
        };
        let dfa = hand_dfa(&d, &props()).unwrap();
        let q = DfaStateId::new;
        assert_eq!(dfa.next(q(0), 0b001), q(1));
        assert_eq!(dfa.next(q(0), 0b100), q(0));
        // Carrying: losing the package wins over delivering (first match).
        assert_eq!(dfa.next(q(1), 0b110), q(0));
        assert_eq!(dfa.next(q(1), 0b100), q(2));
        assert_eq!(dfa.next(q(1), 0b000), q(1));
        assert_eq!(dfa.kind(q(2)), StateKind::Accepting);
        assert_eq!(dfa.kind(q(0)), StateKind::Active);
        // States 0 and 1 form one cyclic SCC.
        let order = dfa.sweep_order();
        assert_eq!(order.len(), 1);
        assert!(order[0].cyclic && order[0].states.len() == 2);
    }
}
