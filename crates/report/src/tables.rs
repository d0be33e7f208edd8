//! The Markdown tables of a reproduction: every number the paper states beside ours, and
//! the explanation of each gap, derived from the computed numbers.

use std::fmt::Write as _;

use scenarios::reproduce::results::{ConventionRun, McRecord, ReadingResults, Results};

fn pct(v: f64) -> String {
    format!("{:.2} %", 100.0 * v)
}

fn opt_pct(v: Option<f64>) -> String {
    v.map(pct).unwrap_or_else(|| "—".into())
}

/// Whether two probabilities agree to within half a percentage point.
fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 0.005
}

/// The readings in report order.
fn pair(results: &Results) -> (&ReadingResults, &ReadingResults) {
    (&results.readings["variance"], &results.readings["std_dev"])
}

/// The Markdown table of every number the paper states: the paper, then per reading the
/// sound conventions (a guarantee) and the paper-like ones (NOT a guarantee).
pub fn table(results: &Results) -> String {
    let (v, s) = pair(results);
    let p = &results.paper;
    let mut t = String::new();
    t.push_str("| quantity | paper | variance, sound | variance, paper-like | std-dev, sound | std-dev, paper-like |\n");
    t.push_str("| --- | --- | --- | --- | --- | --- |\n");
    let mut row = |name: &str, paper: String, cells: [String; 4]| {
        let _ = writeln!(
            t,
            "| {name} | {paper} | {} | {} | {} | {} |",
            cells[0], cells[1], cells[2], cells[3]
        );
    };
    let both = |a: String, b: String| [a.clone(), a, b.clone(), b];
    let grid = format!("{:.3e} ({:?})", results.grid.cells as f64, results.grid.per_axis);
    row("grid cells", format!("{:.3e}", p.grid_cells), both(grid.clone(), grid));
    let n = results.grid.n_inputs.to_string();
    row("inputs", p.n_inputs.to_string(), both(n.clone(), n));
    row("δ₁ (max over inputs)", pct(p.delta1_max), both(pct(v.delta1_max), pct(s.delta1_max)));
    row("δ₂ max", pct(p.delta2_max), both(pct(v.delta2_max), pct(s.delta2_max)));
    row(
        "δ₂ max lifted to cells",
        "—".into(),
        both(pct(v.delta2_max_lifted), pct(s.delta2_max_lifted)),
    );
    row("ε (= ε₃)", format!("{}", p.eps), both(format!("{}", v.eps), format!("{}", s.eps)));
    row("δ₃", pct(p.delta3), both(pct(v.delta3), pct(s.delta3)));
    row("δ max", pct(p.delta_max), both(pct(v.delta_max), pct(s.delta_max)));
    let reach = |r: &ConventionRun| {
        r.label_reach.iter().map(|x| format!("{x:.3}")).collect::<Vec<_>>().join(", ")
    };
    row(
        "label reach (v_A, s_A, v_S, s_S)",
        "—".into(),
        [reach(&v.sound), reach(&v.paper_like), reach(&s.sound), reach(&s.paper_like)],
    );
    let cells = |f: &dyn Fn(&ConventionRun) -> String| {
        [f(&v.sound), f(&v.paper_like), f(&s.sound), f(&s.paper_like)]
    };
    for k in 0..2 {
        let x = ["¹", "²"][k];
        row(&format!("p at x₀{x}"), pct(p.p_robust[k]), cells(&|r| opt_pct(r.p_robust[k])));
    }
    for k in 0..2 {
        let x = ["¹", "²"][k];
        row(
            &format!("p_real at x₀{x} (non-discarded runs)"),
            pct(p.p_empirical[k]),
            cells(&|r| mc_cell(&r.monte_carlo[k])),
        );
    }
    for k in 0..2 {
        let x = ["¹", "²"][k];
        row(
            &format!("p_bounded at x₀{x} (all runs)"),
            "—".into(),
            cells(&|r| bounded_cell(&r.monte_carlo[k])),
        );
    }
    row(
        "guarantee",
        "claimed".into(),
        cells(&|r| if r.guarantee { "yes".into() } else { "NOT A GUARANTEE".into() }),
    );
    t
}

/// Explanations of each gap, derived from the computed numbers.
pub fn gaps(results: &Results) -> String {
    let (v, s) = pair(results);
    let (vs, ss) = (&v.sound, &s.sound);
    let p = &results.paper;
    let mut out = String::new();
    let mut say = |line: String| {
        let _ = writeln!(out, "- {line}");
    };
    let fits = |name: &str, paper: f64, a: f64, b: f64| -> String {
        match (close(paper, a), close(paper, b)) {
            (true, true) => format!("{name}: both readings give the paper's value."),
            (true, false) => format!(
                "{name}: the variance reading gives the paper's value; the std-dev reading does not."
            ),
            (false, true) => format!(
                "{name}: the std-dev reading gives the paper's value; the variance reading does not."
            ),
            (false, false) => format!("{name}: neither reading gives the paper's value."),
        }
    };
    say(format!(
        "{} δ₁ = 1 − inf over ξ ∈ X_ξ of the Gaussian mass of X_ξ around a₁ξ + b·u (appendix C.3): \
             with σ_ξ² = 10⁻³ read as a variance (σ_ξ ≈ 0.032) ξ leaves [−0.05, 0.05] with {} per step; \
             read as a standard deviation (σ_ξ = 10⁻³) with {}.",
        fits("δ₁", p.delta1_max, v.delta1_max, s.delta1_max),
        pct(v.delta1_max),
        pct(s.delta1_max)
    ));
    let norm_fit = |r: &ReadingResults| -> String {
        let hits: Vec<String> = r
            .delta2_max_by_norm
            .iter()
            .filter(|(_, d)| close(p.delta2_max, **d))
            .map(|(n, d)| format!("{n} ({})", pct(*d)))
            .collect();
        if hits.is_empty() {
            format!(
                "no norm convention reproduces it ({})",
                r.delta2_max_by_norm
                    .iter()
                    .map(|(n, d)| format!("{n} {}", pct(*d)))
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        } else {
            format!("it is reproduced by {}", hits.join(", "))
        }
    };
    say(format!(
        "{} Ours uses the {} norm of the offset vector Δ of Theorem 2 (weighting by Σ^(-1/2) is the valid \
             total-variation bound for non-unit noise). Against the paper's {}: variance reading — {}; std-dev reading — {}.",
        fits("δ₂ max", p.delta2_max, v.delta2_max, s.delta2_max),
        v.delta2_norm,
        pct(p.delta2_max),
        norm_fit(v),
        norm_fit(s)
    ));
    say(format!(
        "{} δ₃ depends on the grid (the paper does not give its per-axis counts) and on the gridding \
             error box (exact ±h/2 here: `{}`).",
        fits("δ₃", p.delta3, v.delta3, s.delta3),
        results.grid.gridding
    ));
    say(format!(
        "δ max is δ₁ + max δ₂ (lifted) + δ₃ through the contract of Theorem 1 and transitivity: {} (variance), {} (std-dev) against the paper's {}.",
        pct(v.delta_max),
        pct(s.delta_max),
        pct(p.delta_max)
    ));
    for k in 0..2 {
        let name = format!("x₀{}", ["¹", "²"][k]);
        say(format!(
            "p at {name}: paper {}, ours {} (variance) and {} (std-dev) under the sound conventions, \
                 {} and {} under the paper-like ones, at the {} cell (containing cell, sound: {} and {}). \
                 Differences follow from the δ's above, the grid, the initial-cell convention and the \
                 robust domain: with all faces shrunk a cell within the relation's reach of the domain \
                 boundary may hold a concrete state outside P_S.",
            pct(p.p_robust[k]),
            opt_pct(vs.p_robust[k]),
            opt_pct(ss.p_robust[k]),
            opt_pct(v.paper_like.p_robust[k]),
            opt_pct(s.paper_like.p_robust[k]),
            results.grid.initial,
            opt_pct(vs.p_robust_containing[k]),
            opt_pct(ss.p_robust_containing[k]),
        ));
    }
    for (reading, r) in [("variance", v), ("std-dev", s)] {
        for k in 0..2 {
            if r.sound.p_robust[k].is_some_and(|p| p > 0.0) {
                continue;
            }
            say(format!(
                "Why the sound bound at x₀{} is 0 ({reading} reading): the same labels with δ = 0 give {} \
                     (the nominal synthesis, no guarantee), so the labels alone leave room; the δ subtracted \
                     in every step lies in [{}, {}] (δ₁ up to {}, δ₂ lifted up to {}, δ₃ = {}), and the \
                     manoeuvre from x₀{} takes several steps before E leaves the domain (s_E ≤ 5.5, robustly \
                     5.5 − {:.3}) or slows below v_E = 0.75 (robustly 0.75 + {:.3}), each step paying δ: \
                     no positive lower bound survives. The paper-like conventions give {} (NOT a guarantee); \
                     docs/reproduction.md lists the sound remedies (a finer grid, a smaller ε).",
                ["¹", "²"][k],
                opt_pct(r.sound.p_nominal[k]),
                pct(r.delta_min),
                pct(r.delta_max),
                pct(r.delta1_max),
                pct(r.delta2_max_lifted),
                pct(r.delta3),
                ["¹", "²"][k],
                r.sound.label_reach.get(3).copied().unwrap_or(f64::NAN),
                r.sound.label_reach.get(2).copied().unwrap_or(f64::NAN),
                opt_pct(r.paper_like.p_robust[k]),
            ));
        }
    }
    for k in 0..2 {
        let name = format!("x₀{}", ["¹", "²"][k]);
        let (mv, ms) = (&vs.monte_carlo[k], &ss.monte_carlo[k]);
        say(format!(
            "p_real at {name}: paper {}, ours {} and {} over the non-discarded runs (sound controller); {} and {} of {} runs were \
                 discarded because the environment left its region of validity (lateral {} / {}, longitudinal {} / {}). \
                 The paper does not report its discards. The theorems bound the probability that ψ holds or the \
                 environment leaves X^E before ψ is decided: p_bounded {} and {} over all runs.",
            pct(p.p_empirical[k]),
            opt_pct(mv.p_empirical),
            opt_pct(ms.p_empirical),
            mv.discarded,
            ms.discarded,
            mv.runs,
            mv.discarded_lateral,
            ms.discarded_lateral,
            mv.discarded_longitudinal,
            ms.discarded_longitudinal,
            pct(mv.p_bounded),
            pct(ms.p_bounded),
        ));
    }
    out
}

fn bounded_cell(m: &McRecord) -> String {
    format!(
        "{} [{:.1}, {:.1}] ({} undecided exits)",
        pct(m.p_bounded),
        100.0 * m.ci95_bounded.0,
        100.0 * m.ci95_bounded.1,
        m.discarded_undecided
    )
}

fn mc_cell(m: &McRecord) -> String {
    match (m.p_empirical, m.ci95) {
        (Some(p), Some((lo, hi))) => format!(
            "{} [{:.1}, {:.1}] ({} of {} discarded)",
            pct(p),
            100.0 * lo,
            100.0 * hi,
            m.discarded,
            m.runs
        ),
        _ => format!("— (all {} discarded)", m.runs),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use scenarios::intersection::params::PaperNumbers;
    use scenarios::reproduce::results::GridInfo;

    fn mc(p: f64) -> McRecord {
        McRecord {
            runs: 1000,
            success: (p * 900.0) as u64,
            failure: 900 - (p * 900.0) as u64,
            discarded: 100,
            discarded_lateral: 70,
            discarded_longitudinal: 30,
            p_empirical: Some(p),
            ci95: Some((p - 0.03, p + 0.03)),
            discarded_undecided: 80,
            discarded_satisfied: 0,
            p_bounded: p * 0.9 + 0.08,
            ci95_bounded: (p * 0.9 + 0.05, p * 0.9 + 0.11),
            margin: Some(0.03),
        }
    }

    fn conv_run(guarantee: bool) -> ConventionRun {
        ConventionRun {
            conventions: serde_json::json!({}),
            guarantee,
            not_a_guarantee: vec![],
            label_reach: vec![0.1, 0.2, 0.1, 0.2],
            p_robust: [Some(0.5), Some(0.1)],
            p_robust_containing: [Some(0.4), Some(0.05)],
            p_robust_best_in_eps: [Some(0.5), Some(0.1)],
            p_nominal: [Some(0.9), Some(0.4)],
            first_input: [Some(-2.5), Some(2.5)],
            p_empirical: [Some(0.7), Some(0.4)],
            p_bounded: [0.71, 0.44],
            discarded: [100, 100],
            monte_carlo: [mc(0.7), mc(0.4)],
            sweeps: 7,
            residual: 0.0,
            stop_reason: "converged".into(),
            bound_check: [Some(true), Some(true)],
        }
    }

    fn reading(d1: f64) -> ReadingResults {
        ReadingResults {
            bi_holds: true,
            bi_witness: Some("(β, Ψ)".into()),
            delta1_max: d1,
            delta1_per_input: vec![d1; 5],
            delta2_max: 0.05,
            delta2_argmax: [3.0, 3.75],
            delta2_max_lifted: 0.06,
            delta2_norm: "mahalanobis".into(),
            delta2_max_by_norm: [
                ("appendix".to_string(), 0.0307),
                ("mahalanobis".to_string(), 0.05),
            ]
            .into_iter()
            .collect(),
            eps: 0.2,
            delta3: 0.15,
            delta3_route: "lmi".into(),
            delta3_verified: true,
            delta_max: d1 + 0.21,
            delta_min: 0.15,
            sound: conv_run(true),
            paper_like: conv_run(false),
        }
    }

    #[test]
    fn table_and_gaps_mention_every_quantity() {
        let paper = PaperNumbers {
            grid_cells: 327e6,
            n_inputs: 5,
            delta1: 0.0,
            delta2_max: 0.0364,
            eps3: 0.2,
            delta3: 0.1496,
            delta_max: 0.186,
            p_robust: [0.58, 0.19],
            p_real: [0.67, 0.41],
        };
        let results = Results {
            grid: GridInfo {
                cells: 100,
                per_axis: vec![1, 2, 5, 10],
                n_inputs: 5,
                gridding: "exact".into(),
                labels: "interior".into(),
                initial: "best-in-eps".into(),
            },
            paper: (&paper).into(),
            readings: [
                ("variance".to_string(), reading(0.154)),
                ("std_dev".to_string(), reading(0.0)),
            ]
            .into_iter()
            .collect(),
            conventions: Default::default(),
        };
        let t = table(&results);
        for q in [
            "grid cells",
            "δ₁",
            "δ₂ max",
            "ε",
            "δ₃",
            "δ max",
            "p at x₀¹",
            "p at x₀²",
            "p_real at x₀¹",
            "p_real at x₀²",
            "p_bounded at x₀¹",
            "NOT A GUARANTEE",
        ] {
            assert!(t.contains(q), "{q} missing from\n{t}");
        }
        let g = gaps(&results);
        assert!(g.contains("the std-dev reading gives the paper's value"), "{g}");
        let json = serde_json::to_value(&results).unwrap();
        for key in [
            "delta1_max",
            "delta2_max",
            "eps",
            "delta3",
            "delta_max",
            "p_robust",
            "first_input",
            "p_empirical",
            "discarded",
            "p_bounded",
            "guarantee",
            "paper_like",
        ] {
            assert!(json["readings"]["variance"].get(key).is_some(), "{key}");
            assert!(json["readings"]["std_dev"].get(key).is_some(), "{key}");
        }
        assert_eq!(json["grid"]["cells"], 100);
    }
}
