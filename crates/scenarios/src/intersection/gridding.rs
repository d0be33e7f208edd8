//! The case study's grid abstraction: the proxy grid over (v_A, s_A, v_S, s_S), its factored
//! model, ε-labels and the gridding relation (ε₃, δ₃).
//!
//! The nominal proxy `(A_r × S)(θ̂, n̂)` is `x⁺ = A x + B u + w` with
//! `A = [[θ̂, 0, 0, 0], [τ, 1, 0, 0], [0, 0, θ̂, 0], [0, 0, τ, 1]]`, `B = [τ, 0, 0, 0]ᵀ` and
//! diagonal noise: every axis depends on itself, at most one lower axis and the input, which
//! is the structure of [`abstraction::model::FactoredModel`].
//!
//! Default counts (docs/gridding.md explains the choice): [`PAPER_COUNTS`] has
//! 3.27·10⁸ cells like the paper; [`COARSE_COUNTS`] is for quick runs.

use abstraction::{
    EpsLabelling, FactoredModel, Grid, GriddingMode, GriddingProblem, GriddingRelation, InputGrid,
    LabelFaces, LabelNorm, LmiSettings,
};
use anyhow::Context;
use nalgebra::DMatrix;
use pipeline::chain::{self, LabelConfig, LinearSystem};
use pipeline::{InputError, PipelineError};

use super::Intersection;

/// The proposition names of the case study, in the labelling's bit order: `safe` (the proxy
/// domain, the output part of `P_S`), `collision` (`P_C`), `target` (`P_T`).
pub const PROPOSITIONS: [&str; 3] = ["safe", "collision", "target"];

/// The paper-size grid: 125 × 105 × 125 × 200 = 3.281·10⁸ cells (the paper: 327·10⁶, not
/// given per axis).
///
/// Chosen to make δ₃ small for this total: among the shapes with ≈3.27·10⁸ cells compared in
/// docs/gridding.md it has the smallest sum of δ₃ over the two noise readings and the two
/// gridding modes (cell widths 0.024, 0.033, 0.024, 0.0275 on v_A, s_A, v_S, s_S: the
/// position of the agent tolerates the coarsest cells, the simulator's position the finest).
pub const PAPER_COUNTS: [usize; 4] = [125, 105, 125, 200];

/// A coarse grid for quick runs: 40 × 34 × 40 × 64 = 3.5·10⁶ cells, the coarsest of that
/// shape on which the gridding relation at ε = 0.2 exists in both gridding modes
/// (‖±h‖ < ε for the compatible mode).
pub const COARSE_COUNTS: [usize; 4] = [40, 34, 40, 64];

/// Names of the proxy axes in grid order.
pub const AXIS_NAMES: [&str; 4] = ["v_A", "s_A", "v_S", "s_S"];

/// The noise standard deviations of the proxy axes under the case's reading.
pub fn proxy_std_devs(case: &Intersection) -> [f64; 4] {
    case.proxy_noise_c().map(|c| case.reading().std_dev(c))
}

/// The grid over the proxy state space with `counts` cells per axis.
pub fn proxy_grid(case: &Intersection, counts: &[usize]) -> anyhow::Result<Grid> {
    if counts.len() != 4 {
        return Err(PipelineError::setting(
            "--cells",
            format!(
                "the intersection proxy has 4 axes (v_A, s_A, v_S, s_S), got {} count(s)",
                counts.len()
            ),
        )
        .into());
    }
    Grid::new(case.proxy_state_space(), counts.to_vec())
        .map_err(|e| PipelineError::setting(format!("--cells {counts:?}"), e.to_string()).into())
}

/// The grid over the proxy state space with `counts` cells per axis, extended by `margin`
/// cells of the same width beyond every face: the states beyond `P_S` are then cells labelled
/// unsafe instead of lost mass (the same values, docs/soundness.md; kept to show it).
pub fn proxy_grid_with_margin(
    case: &Intersection,
    counts: &[usize],
    margin: usize,
) -> anyhow::Result<Grid> {
    let inner = proxy_grid(case, counts)?;
    if margin == 0 {
        return Ok(inner);
    }
    let d = inner.domain();
    let m = margin as f64;
    let lower: Vec<f64> = (0..4).map(|a| d.lower()[a] - m * inner.widths()[a]).collect();
    let upper: Vec<f64> = (0..4).map(|a| d.upper()[a] + m * inner.widths()[a]).collect();
    let counts: Vec<usize> = counts.iter().map(|c| c + 2 * margin).collect();
    Grid::new(gmdp_core::AxisBox::new(lower, upper)?, counts).map_err(|e| {
        PipelineError::setting(format!("--grid-margin {margin}"), e.to_string()).into()
    })
}

/// The inputs `{−5, −2.5, 0, 2.5, 5}` (endpoints included).
pub fn proxy_inputs(case: &Intersection) -> anyhow::Result<InputGrid> {
    let points: Vec<Vec<f64>> = case.input_points().into_iter().map(|u| vec![u]).collect();
    Ok(InputGrid::from_points(1, points)?)
}

/// The nominal proxy `(A_r × S)(θ̂, n̂)` as the chain's [`LinearSystem`]: `A`, `B` and the
/// offset of the proxy's linear dynamics, `B_w = diag(σ)` (standard deviations under the
/// reading), `C = I` (the output is the proxy state), the inputs, and the regions `safe`
/// (the proxy domain), `collision` (`P_C`) and `target` (`P_T`) over the output; no domain
/// proposition (`safe` is one of the regions and the formula says what it means).
pub fn system(case: &Intersection) -> anyhow::Result<LinearSystem> {
    let proxy = case.proxy_nominal()?;
    let linear = proxy.dynamics().as_linear().context("the nominal proxy is linear")?;
    let sd = proxy_std_devs(case);
    Ok(LinearSystem {
        name: "intersection proxy".into(),
        a: linear.base_state_matrix().clone(),
        b: linear.input_matrix().clone(),
        offset: linear.offset().clone(),
        noise_factor: DMatrix::from_diagonal(&nalgebra::DVector::from_row_slice(&sd)),
        grid_std_devs: sd.to_vec(),
        output: DMatrix::identity(4, 4),
        output_axes: vec![0, 1, 2, 3],
        inputs: proxy_inputs(case)?,
        regions: vec![
            (PROPOSITIONS[0].to_string(), case.proxy_state_space()),
            (PROPOSITIONS[1].to_string(), case.collision_region()),
            (PROPOSITIONS[2].to_string(), case.target_region()),
        ],
        domain: None,
    })
}

/// The factored model of the nominal proxy on `grid`.
pub fn factored_model(case: &Intersection, grid: Grid) -> anyhow::Result<FactoredModel> {
    let s = system(case)?;
    Ok(FactoredModel::from_linear(grid, s.inputs, &s.a, &s.b, Some(&s.offset), &s.grid_std_devs)?)
}

/// The ε-labels of `safe` (the domain, the output part of `P_S`), `collision` (P_C) and
/// `target` (P_T) on `grid`, grown and shrunk by `reach` per axis (the relation's
/// `ε √((D⁻¹)_ii)`; `None`: ε). With [`LabelFaces::All`] the faces of `safe` — the domain
/// boundary — shrink like any other: a cell within reach of it may hold a concrete state
/// outside the domain.
pub fn labelling(
    case: &Intersection,
    grid: &Grid,
    eps: f64,
    reach: Option<Vec<f64>>,
    norm: LabelNorm,
    faces: LabelFaces,
) -> anyhow::Result<EpsLabelling> {
    let config = LabelConfig { epsilon: eps, norm, faces, reach };
    Ok(chain::labelling(&system(case)?, grid, &config)?)
}

/// The gridding-relation problem of the proxy on `grid`: `B_w = diag(σ)` (standard deviations
/// under the reading), `C = I` (the output is the proxy state), error box `±h/2` (exact) or
/// `±h` (compatible).
pub fn gridding_problem(
    case: &Intersection,
    grid: &Grid,
    mode: GriddingMode,
    eps: f64,
) -> anyhow::Result<GriddingProblem> {
    Ok(chain::gridding_problem(&system(case)?, grid, mode, eps))
}

/// (ε₃, δ₃) of the proxy on a grid with `counts` cells per axis (default line search).
pub fn delta3(
    case: &Intersection,
    counts: &[usize],
    mode: GriddingMode,
    eps: f64,
) -> anyhow::Result<GriddingRelation> {
    delta3_with(case, counts, mode, eps, &LmiSettings::DEFAULT)
}

/// [`delta3`] with explicit line-search settings.
pub fn delta3_with(
    case: &Intersection,
    counts: &[usize],
    mode: GriddingMode,
    eps: f64,
    settings: &LmiSettings,
) -> anyhow::Result<GriddingRelation> {
    let grid = proxy_grid(case, counts)?;
    chain::gridding_relation(&system(case)?, &grid, mode, eps, settings)
        .map_err(|e| InputError::Invalid(e.to_string()).into())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::conventions::NoiseReading;
    use abstraction::relation::Route;

    #[test]
    fn paper_counts_have_the_paper_size() {
        let n: usize = PAPER_COUNTS.iter().product();
        assert!((n as f64 / 327e6 - 1.0).abs() < 0.005, "{n}");
        let c: usize = COARSE_COUNTS.iter().product();
        assert!(c < 4_000_000);
    }

    #[test]
    fn model_has_the_lower_triangular_structure() {
        let case = Intersection::builtin(NoiseReading::Variance);
        let grid = proxy_grid(&case, &[4, 5, 6, 7]).unwrap();
        let m = factored_model(&case, grid).unwrap();
        assert_eq!(m.axes()[1].parent.map(|p| p.0), Some(0));
        assert_eq!(m.axes()[3].parent.map(|p| p.0), Some(2));
        assert!(m.is_input_dependent(0) && !m.is_input_dependent(2));
        assert!((m.axes()[0].std_dev - 0.2f64.sqrt()).abs() < 1e-15);
        assert!(proxy_grid(&case, &[4, 5]).is_err());
    }

    /// The robust domain of the case study: with the relation's reach, `safe` may fail exactly
    /// at the cells whose centre lies within the reach of a domain face (the related concrete
    /// state may be outside the domain there); cells farther in are surely safe. Interior
    /// faces (the comparison convention) call every cell surely safe.
    #[test]
    fn safe_may_fail_exactly_within_the_reach_of_the_domain_boundary() {
        use gmdp_core::{CellLocator, StateId};
        let case = Intersection::builtin(NoiseReading::StdDev);
        let counts = [20, 17, 20, 32];
        let quick = LmiSettings { lambda_grid: 8, refine_steps: 8, tighten: 1e-6 };
        let rel = delta3_with(&case, &counts, GriddingMode::Exact, 0.2, &quick).unwrap();
        let reach = rel.reach().unwrap();
        assert!(reach.iter().all(|r| *r > 0.0 && *r <= 0.2), "{reach:?}");
        let grid = proxy_grid(&case, &counts).unwrap();
        let sound =
            labelling(&case, &grid, 0.2, Some(reach.clone()), LabelNorm::Inf, LabelFaces::All)
                .unwrap();
        let interior =
            labelling(&case, &grid, 0.2, Some(reach.clone()), LabelNorm::Inf, LabelFaces::Interior)
                .unwrap();
        let domain = case.proxy_state_space();
        let (mut near, mut far) = (0, 0);
        let mut multi = [0usize; 4];
        let mut c = [0.0; 4];
        for s in 0..grid.n_cells() {
            grid.multi_index(StateId::new(s), &mut multi);
            grid.cell_centre(StateId::new(s), &mut c);
            let within = (0..4).any(|a| {
                let (lo, hi) = domain.interval(a);
                c[a] - lo < reach[a] || hi - c[a] < reach[a]
            });
            let (_, may_fail) = sound.status(0, &multi);
            assert_eq!(may_fail, within, "cell {s} at {c:?}");
            assert!(!interior.status(0, &multi).1, "interior faces: cell {s} surely safe");
            if within { near += 1 } else { far += 1 }
        }
        assert!(near > 0 && far > 0, "{near} near, {far} far");
    }

    #[test]
    fn delta3_on_a_coarse_grid_verifies() {
        let case = Intersection::builtin(NoiseReading::StdDev);
        let quick = LmiSettings { lambda_grid: 8, refine_steps: 8, tighten: 1e-6 };
        let rel = delta3_with(&case, &[60, 70, 60, 110], GriddingMode::Exact, 0.2, &quick).unwrap();
        assert!(rel.verification.verified);
        assert!(rel.delta > 0.0 && rel.delta < 1.0);
        if rel.route == Route::Lmi {
            assert!(rel.lambda.is_some());
        }
    }
}
