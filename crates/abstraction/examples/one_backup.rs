//! A grid, a factored linear model and one backup of the matrix-free exact operator
//! with a constant δ.
//!
//! `cargo run -p abstraction --example one_backup` (run by `cargo xtask ci`).

#![allow(clippy::print_stdout)]

use abstraction::grid::{Grid, InputGrid};
use abstraction::memory::MemoryLimit;
use abstraction::model::FactoredModel;
use abstraction::tensor::{ExactOperator, OperatorConfig};
use gmdp_core::{AxisBox, BellmanOperator, ConstCellDelta, Par};
use nalgebra::DMatrix;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    // v⁺ = 0.8 v + 0.5 u + w_v, s⁺ = s + 0.5 v + w_s on [0, 3] × [0, 3.5], 20 × 24 cells.
    let grid = Grid::new(AxisBox::new(vec![0.0, 0.0], vec![3.0, 3.5])?, vec![20, 24])?;
    let inputs = InputGrid::linspace(&AxisBox::new(vec![-5.0], vec![5.0])?, &[5])?;
    let a = DMatrix::from_row_slice(2, 2, &[0.8, 0.0, 0.5, 1.0]);
    let b = DMatrix::from_row_slice(2, 1, &[0.5, 0.0]);
    let model = FactoredModel::from_linear(grid, inputs, &a, &b, None, &[0.45, 0.32])?;
    let op = ExactOperator::new(model, &OperatorConfig::with_limit(MemoryLimit::gib(1.0)))?;

    // One backup of W = 1 on the upper half of s (a reach step), lower bound (w_outside = 0).
    let n = op.n_states();
    let mut w: Vec<f64> = (0..n).map(|s| if s % 24 >= 12 { 1.0 } else { 0.0 }).collect();
    let (mut value, mut policy) = (vec![0.0; n], vec![0u16; n]);
    op.backup(&mut w, 0.0, &ConstCellDelta(0.02), Par::Rayon, &mut value, Some(&mut policy));
    assert!(value.iter().all(|v| *v <= 1.0 - 0.02 + 1e-12));
    println!(
        "{} cells × {} inputs; max value after one backup {:.4}",
        n,
        op.n_inputs(),
        value.iter().copied().fold(0.0, f64::max)
    );
    Ok(())
}
