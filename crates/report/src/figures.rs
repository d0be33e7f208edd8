//! The reproduction's figures (analogues of the paper's Fig. 4 and Fig. 5) and its report.

use std::fmt::Write as _;
use std::path::Path;

use plotters::style::{BLACK, RGBColor, WHITE};
use scenarios::NoiseReading;
use scenarios::intersection::{Intersection, deltas::Delta2Grid};
use scenarios::reproduce::figures::ValueSlice;
use scenarios::reproduce::results::Results;

use crate::plot::{Heatmap, Marker, Outline, Polyline};
use crate::tables::{gaps, table};

const MAGENTA: RGBColor = RGBColor(230, 0, 200);
const BLUE: RGBColor = RGBColor(40, 110, 255);

/// Writes `<stem>.png` and `<stem>.svg` of a value slice (the analogue of Fig. 5).
pub fn render_slice(
    slice: &ValueSlice,
    case: &Intersection,
    stem: &Path,
    reading: NoiseReading,
) -> anyhow::Result<()> {
    let c = case.collision_region();
    let t = case.target_region();
    let mut polylines: Vec<Polyline> = slice
        .trajectories
        .iter()
        .map(|(pts, ok)| Polyline {
            points: pts.clone(),
            colour: if *ok { BLACK } else { RGBColor(120, 120, 120) },
            label: Some(if *ok {
                "simulated run (satisfied)".into()
            } else {
                "simulated run (not satisfied)".into()
            }),
        })
        .collect();
    polylines.sort_by_key(|p| p.label.clone());
    Heatmap {
        title: format!(
            "Robust satisfaction probability, (v_A, v_E) = ({:.3}, {:.3}) m/s, {} reading",
            slice.x0[0],
            slice.x0[2],
            reading.as_str()
        ),
        x_label: "initial position of the agent s_A [m]".into(),
        y_label: "initial position of the environment s_E [m]".into(),
        x_range: slice.range_a,
        y_range: slice.range_e,
        nx: slice.s_a.len(),
        ny: slice.s_e.len(),
        values: slice.values.clone(),
        value_range: (0.0, 1.0),
        colorbar_label: "robust satisfaction probability p".into(),
        outlines: vec![
            Outline {
                x: c.interval(1),
                y: c.interval(3),
                colour: MAGENTA,
                label: "collision P_C".into(),
            },
            Outline {
                x: t.interval(1),
                y: t.interval(3),
                colour: BLUE,
                label: "target P_T".into(),
            },
        ],
        polylines,
        markers: vec![Marker {
            at: (slice.x0[1], slice.x0[3]),
            colour: WHITE,
            label: format!("x0 = ({:.3}, {:.3})", slice.x0[1], slice.x0[3]),
        }],
    }
    .render(stem)
}

/// δ₂ over (v̂_A, v̂_E) (Fig. 4 of the paper).
pub fn render_delta2(grid: &Delta2Grid, stem: &Path, reading: NoiseReading) -> anyhow::Result<()> {
    let (na, ns) = (grid.v_a.len(), grid.v_s.len());
    // Delta2Grid is row-major with v̂_A outer; the heat map wants y (v̂_E) outer.
    let mut values = vec![0.0; na * ns];
    for i in 0..na {
        for j in 0..ns {
            values[j * na + i] = grid.values[i * ns + j];
        }
    }
    let max = values.iter().copied().fold(0.0, f64::max);
    let (a0, a1) = (grid.v_a[0], grid.v_a[na - 1]);
    let (s0, s1) = (grid.v_s[0], grid.v_s[ns - 1]);
    let half_a = (a1 - a0) / (2.0 * (na - 1) as f64);
    let half_s = (s1 - s0) / (2.0 * (ns - 1) as f64);
    Heatmap {
        title: format!("δ₂ of Theorem 2 (Mahalanobis norm), {} reading", reading.as_str()),
        x_label: "nominal agent velocity v_A [m/s]".into(),
        y_label: "nominal environment velocity v_E [m/s]".into(),
        x_range: (a0 - half_a, a1 + half_a),
        y_range: (s0 - half_s, s1 + half_s),
        nx: na,
        ny: ns,
        values,
        value_range: (0.0, if max > 0.0 { max } else { 1.0 }),
        colorbar_label: "δ₂ (probability)".into(),
        outlines: vec![],
        polylines: vec![],
        markers: vec![],
    }
    .render(stem)
}

/// The Markdown report: the table, conventions, gap explanations and the figures.
pub fn report_markdown(results: &Results, figures: &[(NoiseReading, usize)]) -> String {
    let mut md = String::new();
    let _ = writeln!(md, "# Reproduction of the intersection case study\n");
    let _ = writeln!(
        md,
        "Schön, Haesaert, Soudjani, *Formal Control for Uncertain Systems via Contract-Based Probabilistic \
         Surrogates* (extended version), §6 and appendix C. Every number below was computed by this run \
         (see `results.json` and `manifest.json`); the paper's numbers are quoted for comparison only.\n"
    );
    let _ = writeln!(
        md,
        "Grid: {} cells ({:?} over v_A, s_A, v_S, s_S), {} inputs, {} gridding, labels with {} faces, \
         initial cell: {}.\n\n\
         The *sound* columns follow docs/soundness.md: every face of every region, the domain P_S \
         included, shrinks by the relation's reach; the DFA reads the initial state's own letter; the \
         controller follows the gridding relation's coupling. Their bound is a guarantee for the \
         event \"ψ holds, or the environment leaves its region of validity X^E before ψ is decided\", \
         whose Monte-Carlo estimate is p_bounded. The *paper-like* columns use the conventions of the \
         reference toolbox (interior faces, the ε box, the worst first letter, the best related cell \
         at every step): NOT A GUARANTEE.\n",
        results.grid.cells,
        results.grid.per_axis,
        results.grid.n_inputs,
        results.grid.gridding,
        results.grid.labels,
        results.grid.initial
    );
    let _ = writeln!(md, "## Paper versus ours\n");
    md.push_str(&table(results));
    let _ = writeln!(
        md,
        "\np_real cells give the empirical probability over non-discarded runs (the paper's statistic) with its \
         95 % Wilson interval; p_bounded cells the probability over all runs that ψ held or the run left X^E \
         while ψ was undecided, with its interval: the statistic the bound must not exceed.\n"
    );
    let _ = writeln!(md, "## Conventions\n");
    for (k, v) in &results.conventions {
        let _ = writeln!(md, "- **{k}**: {v}");
    }
    let _ = writeln!(md, "\n## The gaps, explained\n");
    md.push_str(&gaps(results));
    let _ = writeln!(md, "\n## The guarantee against the simulation\n");
    for (key, r) in &results.readings {
        for (name, c) in [("sound", &r.sound), ("paper-like", &r.paper_like)] {
            for k in 0..2 {
                let verdict = match (c.bound_check[k], c.guarantee) {
                    (Some(true), _) => "holds",
                    (Some(false), true) => "VIOLATED (a bug: please report it)",
                    (Some(false), false) => "violated (the convention is NOT a guarantee)",
                    (None, _) => "not checked (no bound)",
                };
                let _ = writeln!(
                    md,
                    "- {key}, {name}, x₀{}: p_robust {} ≤ p_bounded {} (95 % upper {:.4}): {verdict}.",
                    ["¹", "²"][k],
                    c.p_robust[k].map_or("—".into(), |p| format!("{p:.4}")),
                    format_args!("{:.4}", c.p_bounded[k]),
                    c.monte_carlo[k].ci95_bounded.1,
                );
            }
        }
        let _ = writeln!(
            md,
            "- {key}: value iteration (sound) {} after {} sweeps (residual {:.2e}); δ ∈ [{:.4}, {:.4}]; inclusion {} {}; δ₃ by {} ({}).",
            r.sound.stop_reason,
            r.sound.sweeps,
            r.sound.residual,
            r.delta_min,
            r.delta_max,
            if r.bi_holds { "proved" } else { "NOT proved" },
            r.bi_witness.clone().unwrap_or_default(),
            r.delta3_route,
            if r.delta3_verified { "re-verified" } else { "not verified" },
        );
    }
    let _ = writeln!(md, "\n## Figures\n");
    for (reading, n) in figures {
        for k in 0..*n {
            let _ = writeln!(
                md,
                "![robust satisfaction probability at x0_{} ({} reading)](fig5_{}_x0_{}.png)\n",
                k + 1,
                reading.as_str(),
                reading.json_key(),
                k + 1
            );
        }
        let _ = writeln!(
            md,
            "![δ₂ over the velocities ({} reading)](fig4_delta2_{}.png)\n",
            reading.as_str(),
            reading.json_key()
        );
    }
    md
}
