//! `surrogate deltas`: the case study's behavioural inclusion, δ₁ and δ₂.
//!
//! ```text
//! surrogate deltas --scenario intersection --reading variance|std-dev
//!                  [--delta2-norm mahalanobis|euclidean|appendix] [--json]
//!                  [--csv PATH | --no-csv] [--grid N] [--hidden βlo,βhi,Ψlo,Ψhi]
//! ```
//!
//! Prints the verdict of `S(N) ⊒ E` (with the witness, or the counterexample), δ₁(u) per
//! gridded input and its maximum (Proposition 1), δ₂'s maximum over the proxy domain with
//! its argmax over (v̂_A, v̂_S) (Theorem 2), and the contract of Theorem 1 when the inclusion
//! holds. The δ₂ field over an `N × N` grid of (v̂_A, v̂_S) points (endpoints included,
//! default N = 61) is written as CSV (`v_A,v_S,delta2`) to `--csv PATH`, by default
//! `results/deltas/delta2-<reading>-<norm>.csv` under the working directory.
//!
//! JSON keys (public): `bi_holds, delta1_per_input, delta1_max, delta2_max, delta2_argmax,
//! paper_delta1, paper_delta2_max`; also `scenario, reading, delta2_norm, delta2_norm_sound,
//! delta2_grid_max, delta2_offset, delta2_truncation_slack, bi_witness, bi_witness_enclosure,
//! bi_hidden, bi_proved, bi_counterexample, bi_unproved, contract, csv, grid_points`.
//! `delta1_per_input` is a list of `{u, delta1, xi_mean}`; `delta2_argmax` is `[v_A, v_S]`.

use std::fs;
use std::io::BufWriter;
use std::path::PathBuf;

use anyhow::Context;
use gmdp_core::{AxisBox, DeltaField};
use relations::{Counterexample, DeltaNorm, Inclusion};
use serde_json::{Value, json};

use super::common::{self, bad_input, out};
use scenarios::conventions::NoiseReading;
use scenarios::intersection::Intersection;
use scenarios::intersection::deltas::{
    Delta2Grid, InclusionSetup, delta1_per_input, delta2_field, env_var_name, proxy_contract,
    proxy_var_name,
};
use scenarios::registry::ScenarioName;

/// Arguments of `surrogate deltas`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scenario name (intersection).
    #[arg(long)]
    pub scenario: String,
    /// How the paper's N(·|0, c) is read.
    #[arg(long, value_parser = common::parse_reading)]
    pub reading: NoiseReading,
    /// The norm of Theorem 2's offset: `mahalanobis` (Σ^{-1/2}-weighted, the valid bound),
    /// `euclidean` (unweighted, comparison only) or `appendix` (the appendix's scalar sum,
    /// comparison only).
    #[arg(long, default_value = "mahalanobis", value_parser = parse_norm)]
    pub delta2_norm: DeltaNorm,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
    /// Where to write the δ₂ field (default `results/deltas/delta2-<reading>-<norm>.csv`).
    #[arg(long)]
    pub csv: Option<PathBuf>,
    /// Do not write the δ₂ field.
    #[arg(long, conflicts_with = "csv")]
    pub no_csv: bool,
    /// Points per axis of the δ₂ grid over (v̂_A, v̂_S), endpoints included (≥ 2).
    #[arg(long, default_value = "61", value_parser = parse_grid, allow_hyphen_values = true)]
    pub grid: usize,
    /// The adversary's hidden box H as `βlo,βhi,Ψlo,Ψhi` (default X_β^E × X_Ψ^E); used by
    /// the inclusion check and by δ₂.
    #[arg(long, allow_hyphen_values = true)]
    pub hidden: Option<String>,
}

/// Parses `--grid` (points per axis of the δ₂ grid).
pub fn parse_grid(s: &str) -> Result<usize, String> {
    let n = common::parse_positive_usize(s)?;
    if n > common::MAX_DELTA2_GRID {
        return Err(format!(
            "{n} points per axis exceed the cap of {} ({} evaluations of δ₂)",
            common::MAX_DELTA2_GRID,
            n as u128 * n as u128
        ));
    }
    Ok(n)
}

/// Parses `--delta2-norm`.
pub fn parse_norm(s: &str) -> Result<DeltaNorm, String> {
    s.parse()
}

/// Parses `--hidden` (`βlo,βhi,Ψlo,Ψhi`).
pub fn parse_hidden(text: &str) -> anyhow::Result<AxisBox> {
    let v = common::parse_number_list(text).map_err(|e| bad_input(format!("--hidden: {e}")))?;
    if v.len() != 4 {
        return Err(bad_input(format!(
            "--hidden: expected four numbers βlo,βhi,Ψlo,Ψhi, got {} in '{text}'",
            v.len()
        )));
    }
    for (name, lo, hi) in [("β", v[0], v[1]), ("Ψ", v[2], v[3])] {
        if lo > hi {
            return Err(bad_input(format!("--hidden: the {name} range [{lo}, {hi}] is inverted")));
        }
    }
    AxisBox::new(vec![v[0], v[2]], vec![v[1], v[3]])
        .map_err(|e| bad_input(format!("--hidden: {e}")))
}

fn counterexample_json(cx: &Counterexample) -> Value {
    json!({
        "condition": cx.condition.to_string(),
        "state": cx.state,
        "observation": cx.observation,
        "theta": cx.theta,
        "detail": cx.detail,
        "refuted": cx.refutation.is_some(),
        "refutation": cx.refutation.as_ref().map(|r| r.statement.clone()),
    })
}

fn fmt_point(v: &Option<Vec<f64>>) -> String {
    v.as_ref().map_or("-".into(), |x| format!("{x:?}"))
}

/// Everything `surrogate deltas` reports.
pub struct Computed {
    verdict: Inclusion,
    setup: InclusionSetup,
    contract: Option<agc::ProxyContract>,
    delta1: Vec<scenarios::intersection::deltas::Delta1Row>,
    delta1_max: f64,
    delta2_max: f64,
    grid: Delta2Grid,
    grid_max: f64,
    argmax: [f64; 2],
    norm_sound: bool,
    offsets: Vec<String>,
    truncation_slack: f64,
    paper_delta1: f64,
    paper_delta2_max: f64,
}

/// Computes the report (no output, no file).
pub fn compute(args: &Args) -> anyhow::Result<Computed> {
    let scenario = ScenarioName::parse(&args.scenario)?;
    if scenario != ScenarioName::Intersection {
        return Err(scenario.intersection_only("the behavioural inclusion with δ₁ and δ₂").into());
    }
    compute_for(&Intersection::builtin(args.reading), args)
}

/// [`compute`] for a given case (e.g. from an intersection-template model file);
/// `args.scenario` and `args.reading` are not consulted.
pub fn compute_for(case: &Intersection, args: &Args) -> anyhow::Result<Computed> {
    if args.grid < 2 {
        return Err(bad_input(format!(
            "--grid: need at least 2 points per axis, got {}",
            args.grid
        )));
    }
    let hidden = args.hidden.as_deref().map(parse_hidden).transpose()?;
    let case = case.clone();
    let paper = case.params().paper.clone();
    let mut setup = InclusionSetup::new(&case)?;
    if let Some(h) = &hidden {
        setup = setup.with_hidden(h.clone())?;
    }
    let verdict = setup.check()?;
    let contract = if verdict.holds() { proxy_contract(&case, &setup)? } else { None };
    let delta1 = delta1_per_input(&case)?;
    let delta1_max = delta1.iter().map(|r| r.delta1).fold(0.0, f64::max);
    let field = delta2_field(&case, args.delta2_norm, Some(setup.ambiguity.hidden()))?;
    let grid = Delta2Grid::evaluate(&case, &field, args.grid);
    let (grid_max, argmax) = grid.argmax();
    Ok(Computed {
        contract,
        delta1,
        delta1_max,
        delta2_max: field.sup(),
        grid,
        grid_max,
        argmax,
        norm_sound: args.delta2_norm.is_sound_for(field.cov()),
        offsets: field.offsets().iter().map(|p| p.render(&proxy_var_name)).collect(),
        truncation_slack: field.truncation_slack(),
        paper_delta1: paper.delta1,
        paper_delta2_max: paper.delta2_max,
        verdict,
        setup,
    })
}

/// The JSON object of a report (public keys first).
pub fn report_json(args: &Args, c: &Computed, csv: Option<&PathBuf>) -> Value {
    let (witness, enclosure, proved, cx, unproved) = match &c.verdict {
        Inclusion::Holds(cert) => (
            json!(cert.witness().iter().map(|w| w.render(&env_var_name)).collect::<Vec<_>>()),
            json!(cert.witness_enclosure().iter().map(|i| [i.lo(), i.hi()]).collect::<Vec<_>>()),
            json!(cert.proved()),
            Value::Null,
            Value::Null,
        ),
        Inclusion::Fails { counterexample, proved } => (
            Value::Null,
            Value::Null,
            json!(proved),
            counterexample_json(counterexample),
            Value::Null,
        ),
        Inclusion::Unproved { condition, reason, proved, .. } => (
            Value::Null,
            Value::Null,
            json!(proved),
            Value::Null,
            json!({ "condition": condition.to_string(), "reason": reason }),
        ),
    };
    let h = c.setup.ambiguity.hidden();
    json!({
        "bi_holds": c.verdict.holds(),
        "delta1_per_input": c.delta1.iter().map(|r| json!({
            "u": r.u, "delta1": r.delta1, "xi_mean": [r.xi_mean.0, r.xi_mean.1],
        })).collect::<Vec<_>>(),
        "delta1_max": c.delta1_max,
        "delta2_max": c.delta2_max,
        "delta2_argmax": c.argmax,
        "paper_delta1": c.paper_delta1,
        "paper_delta2_max": c.paper_delta2_max,
        "scenario": args.scenario,
        "reading": args.reading.as_str(),
        "delta2_norm": args.delta2_norm.as_str(),
        "delta2_norm_sound": c.norm_sound,
        "delta2_grid_max": c.grid_max,
        "delta2_offset": c.offsets,
        "delta2_truncation_slack": c.truncation_slack,
        "bi_witness": witness,
        "bi_witness_enclosure": enclosure,
        "bi_hidden": [[h.interval(0).0, h.interval(0).1], [h.interval(1).0, h.interval(1).1]],
        "bi_proved": proved,
        "bi_counterexample": cx,
        "bi_unproved": unproved,
        "contract": c.contract.as_ref().map(|k| json!({
            "guarantee": k.consequent().to_string(),
            "epsilon": k.consequent().epsilon(),
            "delta_sup": k.consequent().delta().sup(),
        })),
        "csv": csv.map(|p| p.display().to_string()),
        "grid_points": args.grid,
    })
}

/// Runs `surrogate deltas`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let c = compute(&args)?;
    let csv = if args.no_csv {
        None
    } else {
        let path = args.csv.clone().unwrap_or_else(|| {
            PathBuf::from(format!(
                "results/deltas/delta2-{}-{}.csv",
                args.reading.as_str(),
                args.delta2_norm.as_str()
            ))
        });
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        let file =
            fs::File::create(&path).with_context(|| format!("writing {}", path.display()))?;
        let mut w = BufWriter::new(file);
        c.grid.write_csv(&mut w).with_context(|| format!("writing {}", path.display()))?;
        std::io::Write::flush(&mut w).with_context(|| format!("writing {}", path.display()))?;
        Some(path)
    };
    if args.json {
        out(serde_json::to_string(&report_json(&args, &c, csv.as_ref()))?);
        return Ok(());
    }
    let Computed {
        verdict,
        contract,
        delta1,
        delta1_max,
        delta2_max,
        argmax,
        norm_sound,
        offsets,
        ..
    } = &c;
    let (delta1_max, delta2_max, norm_sound) = (*delta1_max, *delta2_max, *norm_sound);
    let paper_delta1 = c.paper_delta1;
    let paper_delta2 = c.paper_delta2_max;

    out(format!(
        "scenario {} | reading {} | δ₂ norm {}",
        args.scenario,
        args.reading,
        args.delta2_norm.as_str()
    ));
    match verdict {
        Inclusion::Holds(c) => {
            let w: Vec<String> = c.witness().iter().map(|w| w.render(&env_var_name)).collect();
            let enc: Vec<String> = c.witness_enclosure().iter().map(|i| i.to_string()).collect();
            out(format!(
                "behavioural inclusion S(N) ⊒ E on X^E: HOLDS  witness η* = ({}) ∈ {} ⊆ H = {}",
                w.join(", "),
                enc.join(" × "),
                c.hidden()
            ));
            for p in c.proved() {
                out(format!("  proved: {p}"));
            }
        }
        Inclusion::Fails { counterexample: cx, .. } => {
            out(format!("behavioural inclusion S(N) ⊒ E on X^E: FAILS  {}", cx.condition));
            out(format!(
                "  at x^E = {}  o = {}  θ = {}: {}",
                fmt_point(&cx.state),
                fmt_point(&cx.observation),
                fmt_point(&cx.theta),
                cx.detail
            ));
            match &cx.refutation {
                Some(r) => out(format!("  refuted: {}", r.statement)),
                None => out("  not refuted: only the supplied witness is shown to fail"),
            }
        }
        Inclusion::Unproved { condition, reason, .. } => {
            out(format!("behavioural inclusion S(N) ⊒ E on X^E: UNPROVED  {condition}: {reason}"));
        }
    }
    out("δ₁(u), Proposition 1 (worst ξ ∈ X_ξ; a₂ = … = a₅ = 0, so only ξ⁺ leaving X_ξ is lost):");
    for r in delta1 {
        out(format!(
            "  u = {:>5}: δ₁ = {:.6} %   (ξ⁺ mean range [{:.4}, {:.4}])",
            r.u,
            100.0 * r.delta1,
            r.xi_mean.0,
            r.xi_mean.1
        ));
    }
    out(format!("  max δ₁ = {:.6} %   (paper: {:.2} %)", 100.0 * delta1_max, 100.0 * paper_delta1));
    out(format!(
        "δ₂, Theorem 2 ({}{}): max {:.4} % over the proxy domain, at (v̂_A, v̂_S) = ({}, {})   (paper: {:.2} %)",
        args.delta2_norm.as_str(),
        if norm_sound { "" } else { ", comparison only: not a valid bound for this Σ" },
        100.0 * delta2_max,
        argmax[0],
        argmax[1],
        100.0 * paper_delta2
    ));
    out(format!("  Δ = [{}]", offsets.join(", ")));
    match contract {
        Some(k) => out(format!("Theorem 1: {}", k.consequent())),
        None => out("Theorem 1: not available (the inclusion is not proved)"),
    }
    match &csv {
        Some(p) => out(format!(
            "δ₂ field ({} × {} points) written to {}",
            args.grid,
            args.grid,
            p.display()
        )),
        None => out("δ₂ field not written (--no-csv)"),
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(reading: NoiseReading) -> Args {
        Args {
            scenario: "intersection".into(),
            reading,
            delta2_norm: DeltaNorm::Mahalanobis,
            json: true,
            csv: None,
            no_csv: true,
            grid: 5,
            hidden: None,
        }
    }

    /// Exit code 2 (the CLI's own classification: `BadInput` or a library's input error).
    fn is_bad_input(e: &anyhow::Error) -> bool {
        common::is_input_error(e)
    }

    /// The public JSON keys of issue 3 are present with the documented shapes.
    #[test]
    fn json_report_has_the_public_keys() {
        let a = args(NoiseReading::Variance);
        let c = compute(&a).unwrap();
        let v = report_json(&a, &c, None);
        for key in [
            "bi_holds",
            "delta1_per_input",
            "delta1_max",
            "delta2_max",
            "delta2_argmax",
            "paper_delta1",
            "paper_delta2_max",
        ] {
            assert!(v.get(key).is_some(), "missing {key}");
        }
        assert_eq!(v["bi_holds"], json!(true));
        assert_eq!(v["delta1_per_input"].as_array().unwrap().len(), 5);
        assert_eq!(v["delta2_argmax"], json!([3.0, 3.75]));
        assert_eq!(v["paper_delta2_max"], json!(0.0364));
        // δ₂'s supremum over the domain equals the grid maximum at the corner.
        let (sup, grid) =
            (v["delta2_max"].as_f64().unwrap(), v["delta2_grid_max"].as_f64().unwrap());
        assert!(sup >= grid && sup - grid < 1e-12);
    }

    /// A smaller hidden box from the command line turns the verdict and drops the contract.
    #[test]
    fn hidden_box_override_reports_the_counterexample() {
        let mut a = args(NoiseReading::StdDev);
        a.hidden = Some("-0.04,0.04,-0.04,0.04".into());
        let c = compute(&a).unwrap();
        let v = report_json(&a, &c, None);
        assert_eq!(v["bi_holds"], json!(false));
        assert_eq!(v["bi_counterexample"]["refuted"], json!(true));
        assert!(v["contract"].is_null());
    }

    #[test]
    fn bad_input_is_reported_as_such() {
        let mut a = args(NoiseReading::Variance);
        a.grid = 1;
        assert!(is_bad_input(&compute(&a).err().unwrap()));
        let mut a = args(NoiseReading::Variance);
        a.scenario = "nowhere".into();
        assert!(is_bad_input(&compute(&a).err().unwrap()));
        for bad in ["1,2,3", "0.1,-0.1,0,0", "a,b,c,d"] {
            let mut a = args(NoiseReading::Variance);
            a.hidden = Some(bad.into());
            assert!(is_bad_input(&compute(&a).err().unwrap()), "{bad}");
        }
        assert!("l1".parse::<DeltaNorm>().is_err());
    }
}
