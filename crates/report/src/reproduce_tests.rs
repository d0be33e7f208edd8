//! The pipeline on a tiny grid: report and JSON agree, and the guarantee holds in simulation.

use pipeline::Gridding;
use scenarios::reproduce::Quiet;
use scenarios::reproduce::results::Results;

use crate::reproduce::{Options, run};
use crate::tables::table;

#[test]
fn tiny_pipeline_report_matches_json_and_bounds_hold() {
    let root = std::env::temp_dir().join(format!("surrogate-reproduce-{}", std::process::id()));
    let opts = Options {
        results_root: root.clone(),
        name: Some("tiny".into()),
        force: true,
        command: vec!["test".into()],
        computation: scenarios::reproduce::Options {
            cells: vec![20, 24, 20, 36],
            runs: 300,
            seed: 7,
            gridding: Gridding::Exact,
            memory_limit_gib: 2.0,
        },
    };
    let (dir, results) = run(&opts, &Quiet).unwrap();
    for f in ["report.md", "results.json", "manifest.json"] {
        assert!(dir.join(f).is_file(), "{f} missing");
    }
    for key in ["variance", "std_dev"] {
        for k in 1..=2 {
            for ext in ["png", "svg"] {
                assert!(dir.join(format!("fig5_{key}_x0_{k}.{ext}")).is_file());
            }
        }
        assert!(dir.join(format!("fig4_delta2_{key}.png")).is_file());
    }
    // The JSON on disk is the results, and the report prints the same numbers.
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("results.json")).unwrap()).unwrap();
    assert_eq!(json, serde_json::to_value(&results).unwrap());
    let report = std::fs::read_to_string(dir.join("report.md")).unwrap();
    for (key, r) in &results.readings {
        assert!(r.bi_holds, "{key}: inclusion not proved");
        for v in [r.delta1_max, r.delta2_max, r.delta3, r.delta_max] {
            assert!(
                report.contains(&format!("{:.2} %", 100.0 * v)),
                "{key}: {v} not in the report"
            );
        }
        assert!(r.sound.guarantee && r.sound.not_a_guarantee.is_empty(), "{key}: sound run");
        assert!(!r.paper_like.guarantee && r.paper_like.not_a_guarantee.len() == 2);
        for c in [&r.sound, &r.paper_like] {
            for k in 0..2 {
                if let Some(p) = c.p_robust[k] {
                    assert!((0.0..=1.0).contains(&p));
                    assert!(
                        report.contains(&format!("{:.2} %", 100.0 * p)),
                        "{key}: p {p} not in the report"
                    );
                }
                let m = &c.monte_carlo[k];
                assert!(report.contains(&format!("{:.2} %", 100.0 * m.p_bounded)), "{key}");
                assert_eq!(m.p_bounded, c.p_bounded[k]);
            }
        }
        for k in 0..2 {
            // The guarantee is a lower bound of the bounded statistic: it may not lie above
            // the statistic's Wilson interval.
            let m = &r.sound.monte_carlo[k];
            if let Some(p) = r.sound.p_robust[k] {
                assert!(m.ci95_bounded.1 >= p, "{key} x0_{}: bounded {m:?} < bound {p}", k + 1);
            }
            assert_eq!(r.sound.bound_check[k], r.sound.p_robust[k].map(|_| true));
            // The bounded statistic counts successes, undecided exits and exits at a satisfied
            // step over all runs.
            assert_eq!(
                (m.p_bounded * m.runs as f64).round() as u64,
                m.success + m.discarded_undecided + m.discarded_satisfied,
            );
            assert!(m.discarded_undecided + m.discarded_satisfied <= m.discarded);
        }
    }
    // A second run with the same name refuses without --force.
    let again = Options { force: false, ..opts };
    let err = run(&again, &Quiet).unwrap_err();
    assert!(format!("{err:#}").contains("--force"), "{err:#}");
    std::fs::remove_dir_all(&root).unwrap();
}

/// `docs/reproduction.md` quotes the committed runs in `docs/results/<run>/`: its tables must be
/// the tables those runs' `results.json` render to, and each run's own report must carry the
/// same table. A rerun that changes a number without updating the page fails here.
#[test]
fn docs_tables_match_committed_results() {
    let docs = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../docs");
    let page = std::fs::read_to_string(docs.join("reproduction.md")).unwrap();
    let mut checked = 0;
    for run in ["quick", "full"] {
        let dir = docs.join("results").join(run);
        let Ok(text) = std::fs::read_to_string(dir.join("results.json")) else {
            continue;
        };
        let results: Results = serde_json::from_str(&text).unwrap();
        let table = table(&results);
        assert!(page.contains(&table), "docs/reproduction.md lacks the table of {run}:\n{table}");
        let report = std::fs::read_to_string(dir.join("report.md")).unwrap();
        assert!(report.contains(&table), "docs/results/{run}/report.md lacks its table");
        checked += 1;
    }
    assert!(checked >= 1, "no committed run under docs/results/");
}
