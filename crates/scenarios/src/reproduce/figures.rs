//! The data of the reproduction's figures (the analogue of the paper's Fig. 5; Fig. 4 is
//! [`crate::intersection::deltas::Delta2Grid`]); the `report` crate draws them.

use abstraction::Grid;
use gmdp_core::Trajectory;

use crate::intersection::Intersection;

/// The robust satisfaction probability over initial positions (s_A, s_E) at fixed velocities,
/// with simulated trajectories (Fig. 5 of the paper).
#[derive(Clone, Debug)]
pub struct ValueSlice {
    /// The initial state whose velocities are fixed (v_A, s_A, v_E, s_E).
    pub x0: [f64; 4],
    /// s_A pixel centres.
    pub s_a: Vec<f64>,
    /// s_E pixel centres.
    pub s_e: Vec<f64>,
    /// Values, row-major with s_E outer (`values[j * s_a.len() + i]`).
    pub values: Vec<f64>,
    /// Trajectories as (s_A, s_E) polylines, with whether they satisfied ψ.
    pub trajectories: Vec<(Vec<(f64, f64)>, bool)>,
    /// Domain of s_A.
    pub range_a: (f64, f64),
    /// Domain of s_E.
    pub range_e: (f64, f64),
}

impl ValueSlice {
    /// Evaluates `value` (the robust value at a proxy point) on at most `max_pixels` pixels per
    /// axis over the proxy domain's (s_A, s_E) at the velocities of `x0`.
    pub fn compute(
        case: &Intersection,
        grid: &Grid,
        value: &dyn Fn(&[f64; 4]) -> f64,
        x0: [f64; 4],
        trajectories: &[Trajectory],
        max_pixels: usize,
    ) -> Self {
        let d = case.proxy_state_space();
        let range_a = d.interval(1);
        let range_e = d.interval(3);
        let na = grid.counts()[1].min(max_pixels);
        let ne = grid.counts()[3].min(max_pixels);
        let centre =
            |(lo, hi): (f64, f64), n: usize, i: usize| lo + (hi - lo) * (i as f64 + 0.5) / n as f64;
        let s_a: Vec<f64> = (0..na).map(|i| centre(range_a, na, i)).collect();
        let s_e: Vec<f64> = (0..ne).map(|j| centre(range_e, ne, j)).collect();
        let mut values = Vec::with_capacity(na * ne);
        for &se in &s_e {
            for &sa in &s_a {
                values.push(value(&[x0[0], sa, x0[2], se]));
            }
        }
        let trajectories = trajectories
            .iter()
            .map(|t| {
                let pts = t.outputs.iter().map(|y| (y[1], y[3])).collect();
                (pts, matches!(t.outcome, gmdp_core::Outcome::Satisfied { .. }))
            })
            .collect();
        Self { x0, s_a, s_e, values, trajectories, range_a, range_e }
    }
}
