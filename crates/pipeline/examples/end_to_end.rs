//! End to end with the library crates, as a user from another project writes it: a 2-D
//! linear-Gaussian system, its grid, the gridding relation's (ε, δ), the ε-labels with the
//! relation's reach, the DFA of an scLTL formula, robust synthesis with δ, the lower bound at
//! a concrete x₀ (best cell in the relation's ball) and a Storm DRN export of the abstraction.
//!
//! `cargo run -p pipeline --example end_to_end` (run by `cargo xtask ci`).

#![allow(clippy::print_stdout)]

use abstraction::{
    EpsLabelling, ExactOperator, FactoredModel, Grid, GriddingMode, GriddingProblem, InputGrid,
    LabelFaces, LabelNorm, LabelSpec, LmiSettings, MemoryLimit, OperatorConfig, build_sparse,
    gridding_relation, relation_ball, write_drn,
};
use gmdp_core::{AxisBox, BellmanOperator, CellLocator, ConstCellDelta, Par, StateId};
use nalgebra::DMatrix;
use synth::{CellChoice, Dfa, NoObserver, Stopping, SynthConfig, initial_value, synthesize};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    // x⁺ = A x + B u + w: speed v⁺ = 0.5 v + u + w_v, position p⁺ = p + v + w_p.
    let a = DMatrix::from_row_slice(2, 2, &[0.5, 0.0, 1.0, 1.0]);
    let b = DMatrix::from_row_slice(2, 1, &[1.0, 0.0]);
    let std_devs = [0.3, 0.3];
    let grid = Grid::new(AxisBox::new(vec![-2.0, 0.0], vec![2.0, 10.0])?, vec![120, 300])?;
    let inputs = InputGrid::linspace(&AxisBox::new(vec![-1.0], vec![1.0])?, &[5])?;
    let model = FactoredModel::from_linear(grid.clone(), inputs, &a, &b, None, &std_devs)?;

    // The gridding relation R = {‖x − x̂‖_D ≤ ε} with its δ (Definition 5).
    let eps = 0.1;
    let b_w = DMatrix::from_diagonal(&nalgebra::DVector::from_row_slice(&std_devs));
    let c = DMatrix::identity(2, 2);
    let problem = GriddingProblem::new(a.clone(), b_w, c, &grid, GriddingMode::Exact, eps);
    let relation = gridding_relation(&problem, &LmiSettings::DEFAULT)?;
    assert!(relation.verification.verified, "the relation re-verifies");

    // ε-labels: every face shrunk by the relation's reach; "reach the dock, never hazard".
    let regions = vec![
        ("dock".to_string(), AxisBox::new(vec![-0.6, 7.0], vec![0.6, 9.0])?),
        ("hazard".to_string(), AxisBox::new(vec![1.2, 5.0], vec![2.0, 10.0])?),
    ];
    let mut spec =
        LabelSpec::new(vec![0, 1], regions.clone(), eps, LabelNorm::Euclidean, LabelFaces::All);
    spec.reach = relation.reach();
    let labels = EpsLabelling::from_spec(&grid, spec.clone())?;
    for note in labels.region_notes() {
        println!("note: {note}");
    }
    let props: Vec<String> = regions.iter().map(|(n, _)| n.clone()).collect();
    let dfa = Dfa::from_formula_text("!hazard U dock", &props)?;

    // Robust value iteration with δ on the matrix-free operator.
    let op = ExactOperator::new(model.clone(), &OperatorConfig::with_limit(MemoryLimit::gib(1.0)))?;
    let config = SynthConfig {
        stopping: Stopping::Converge { threshold: 1e-9, max_sweeps: 2000 },
        upper_bound: false,
        par: Par::Rayon,
    };
    let delta = ConstCellDelta(relation.delta);
    let result = synthesize(&op, &labels, &dfa, &delta, &config, &mut NoObserver)?;

    // The lower bound at x₀, the DFA reading x₀'s own letter, the best cell in the ball.
    let x0 = [0.0, 1.0];
    let letter: gmdp_core::Letter =
        regions.iter().enumerate().filter(|(_, (_, r))| r.contains(&x0)).map(|(i, _)| 1 << i).sum();
    let ball = relation_ball(grid.dim(), eps, Some(&relation.d));
    let v = initial_value(
        &dfa,
        &result.lower,
        &result.policy,
        &grid,
        &ball,
        CellChoice::BestInEps,
        &x0,
        letter,
    )
    .ok_or("no cell is related to x₀")?;
    assert!((0.0..=1.0).contains(&v.value));
    println!(
        "ε = {eps}, δ = {:.3e}, {} sweeps ({})",
        relation.delta,
        result.sweeps,
        result.stop.as_str()
    );
    println!("P(!hazard U dock) ≥ {:.4} from x₀ = {x0:?}", v.value);

    // The abstraction as an explicit MDP for Storm (DRN), on a 12 × 30 copy of the grid (the
    // DRN of the 36 000 cells above, with rows of ~10³ entries, would take gigabytes).
    let grid = Grid::new(grid.domain().clone(), vec![12, 30])?;
    let labels = EpsLabelling::from_spec(&grid, spec)?;
    let coarse =
        FactoredModel::from_linear(grid.clone(), model.inputs().clone(), &a, &b, None, &std_devs)?;
    let mdp = build_sparse(&coarse, GriddingMode::Exact, 1e-9, MemoryLimit::gib(1.0))?;
    // A cell is labelled with a proposition when every letter it may read holds it.
    let sure = |s: StateId| -> Vec<String> {
        let letters = labels.possible_letters(s);
        (0..props.len())
            .filter(|i| letters.iter().all(|l| l >> i & 1 == 1))
            .map(|i| props[i].clone())
            .collect()
    };
    let mut drn = Vec::new();
    let init = grid.containing_cell(&x0).ok_or("x₀ outside the grid")?;
    write_drn(&mut drn, &mdp, &sure, &[init], &[])?;
    println!("DRN: {} bytes, {} states", drn.len(), mdp.n_states());
    Ok(())
}
