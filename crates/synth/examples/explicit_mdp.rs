//! From a formula and an explicit three-state model to a value and a policy.
//!
//! `cargo run -p synth --example explicit_mdp` (run by `cargo xtask ci`).

#![allow(clippy::print_stdout)]

use gmdp_core::{ConstCellDelta, FiniteMdp, LabelTable, Par, StateId};
use synth::{Dfa, NoObserver, Stopping, SynthConfig, synthesize};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    // Three cells on a line; input 0 waits, input 1 moves right w.p. 0.8 (0.2 is lost).
    let mdp = FiniteMdp::from_rows(3, 2, |s, u| match (s.index(), u.index()) {
        (2, _) => vec![(StateId::new(2), 1.0)],
        (i, 0) => vec![(StateId::new(i), 1.0)],
        (i, _) => vec![(StateId::new(i + 1), 0.8)],
    })?;
    let props = vec!["goal".to_string()];
    let labels = LabelTable::from_cells(props.clone(), vec![vec![0], vec![0], vec![1]]);
    let dfa = Dfa::from_formula_text("F goal", &props)?;
    let config = SynthConfig {
        stopping: Stopping::Converge { threshold: 1e-12, max_sweeps: 1000 },
        upper_bound: false,
        par: Par::Seq,
    };
    let result = synthesize(&mdp, &labels, &dfa, &ConstCellDelta(0.05), &config, &mut NoObserver)?;
    let q = dfa.initial();
    // V(1) = 0.8 − 0.05 = 0.75, V(0) = 0.8 · 0.75 − 0.05 = 0.55.
    assert!((result.lower.get(q, StateId::new(0)) - 0.55).abs() < 1e-12);
    assert_eq!(result.policy.input(q, StateId::new(0)).unwrap().index(), 1);
    assert_eq!(result.stop.as_str(), "converged");
    println!(
        "F goal: V(0) = {:.4} with input {}, stopped: {}",
        result.lower.get(q, StateId::new(0)),
        result.policy.input(q, StateId::new(0)).unwrap().index(),
        result.stop.as_str()
    );
    Ok(())
}
