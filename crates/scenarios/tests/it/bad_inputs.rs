//! Issue 8: every invalid input gives a one-line message naming the file, the field (and the
//! line where the format has one) and what is wrong, with exit code 2 and no panic, through
//! the built binary.

use crate::support::{TempDir, run, s};

const CARPARK2D: &str = include_str!("../../data/carpark2d.toml");
const DELIVERY: &str = include_str!("../../data/package-delivery.toml");
const INTERSECTION: &str = include_str!("../../data/intersection-model.toml");

/// How a case builds its input.
enum Input {
    /// Command-line arguments only.
    Args(&'static [&'static str]),
    /// `base` with `from` replaced by `to`, written to `FILE`; `{FILE}` in the arguments is
    /// replaced by its path. The message must name `FILE:LINE:` where `LINE` is the line of
    /// the replacement (when `line` is set).
    Edit {
        base: &'static str,
        from: &'static str,
        to: &'static str,
        args: &'static [&'static str],
        line: bool,
    },
    /// A file with the given bytes.
    Bytes { bytes: &'static [u8], args: &'static [&'static str] },
}

struct Case {
    what: &'static str,
    input: Input,
    /// Words the message must contain (besides the file and line).
    expect: &'static [&'static str],
}

const SYNTH: &[&str] = &["synth", "--model", "{FILE}", "--cells", "20,20", "--sweeps", "2"];
const CHECK: &[&str] = &["check", "--model", "{FILE}"];

fn cases() -> Vec<Case> {
    use Input::*;
    let edit = |from, to, args, line| Edit { base: CARPARK2D, from, to, args, line };
    vec![
        Case {
            what: "non-positive-definite covariance",
            input: edit("std_devs = [1.0, 1.0]", "cov = [[1.0, 2.0], [2.0, 1.0]]", CHECK, true),
            expect: &["model.noise.cov", "positive definite"],
        },
        Case {
            what: "non-symmetric covariance",
            input: edit("std_devs = [1.0, 1.0]", "cov = [[1.0, 0.5], [0.1, 1.0]]", CHECK, true),
            expect: &["model.noise.cov", "symmetric"],
        },
        Case {
            what: "negative standard deviation",
            input: edit("std_devs = [1.0, 1.0]", "std_devs = [1.0, -1.0]", CHECK, true),
            expect: &["model.noise.std_devs", "> 0"],
        },
        Case {
            what: "NaN entry",
            input: edit("std_devs = [1.0, 1.0]", "std_devs = [1.0, nan]", CHECK, true),
            expect: &["model.noise.std_devs", "finite"],
        },
        Case {
            what: "infinite entry",
            input: edit(
                "A = [[0.9, 0.0], [0.0, 0.9]]",
                "A = [[0.9, 0.0], [0.0, inf]]",
                CHECK,
                true,
            ),
            expect: &["model.A[1][1]", "finite"],
        },
        Case {
            what: "unnamed noise convention (two given)",
            input: edit(
                "std_devs = [1.0, 1.0]",
                "std_devs = [1.0, 1.0]\nvariances = [1.0, 1.0]",
                CHECK,
                false,
            ),
            expect: &["model.noise", "exactly one"],
        },
        Case {
            what: "inverted box",
            input: edit(
                "state_space = [[-10.0, 10.0], [-10.0, 10.0]]",
                "state_space = [[10.0, -10.0], [-10.0, 10.0]]",
                CHECK,
                true,
            ),
            expect: &["model.state_space[0]", "inverted"],
        },
        Case {
            what: "empty box",
            input: edit(
                "state_space = [[-10.0, 10.0], [-10.0, 10.0]]",
                "state_space = [[1.0, 1.0], [-10.0, 10.0]]",
                CHECK,
                true,
            ),
            expect: &["model.state_space[0]", "empty"],
        },
        Case {
            what: "inverted region",
            input: edit(
                "p1 = [[4.0, 10.0], [-4.0, 0.0]]",
                "p1 = [[4.0, 10.0], [0.0, -4.0]]",
                CHECK,
                true,
            ),
            expect: &["regions.p1[1]", "inverted"],
        },
        Case {
            what: "B of the wrong height",
            input: edit("B = [[0.7, 0.0], [0.0, 0.7]]", "B = [[0.7, 0.0]]", CHECK, true),
            expect: &["model.B", "rows"],
        },
        Case {
            what: "non-square A",
            input: edit(
                "A = [[0.9, 0.0], [0.0, 0.9]]",
                "A = [[0.9, 0.0, 0.0], [0.0, 0.9, 0.0]]",
                CHECK,
                true,
            ),
            expect: &["model.A", "square"],
        },
        Case {
            what: "region of the wrong dimension",
            input: edit("p1 = [[4.0, 10.0], [-4.0, 0.0]]", "p1 = [[4.0, 10.0]]", CHECK, true),
            expect: &["regions.p1", "expected 2"],
        },
        Case {
            what: "initial state of the wrong dimension",
            input: edit("state = [-4.0, -5.0]", "state = [-4.0]", CHECK, true),
            expect: &["initial_states[0].state", "expected 2"],
        },
        Case {
            what: "initial state outside X",
            input: edit("state = [-4.0, -5.0]", "state = [-40.0, -5.0]", CHECK, true),
            expect: &["initial_states[0].state", "outside"],
        },
        Case {
            what: "unknown proposition",
            input: edit("formula = \"!p2 U p1\"", "formula = \"!p2 U goal\"", CHECK, true),
            expect: &["spec.formula", "unknown proposition 'goal'"],
        },
        Case {
            what: "spec outside scLTL (always)",
            input: edit("formula = \"!p2 U p1\"", "formula = \"G p1\"", CHECK, true),
            expect: &["spec.formula", "not an scLTL formula"],
        },
        Case {
            what: "spec outside scLTL (negated until)",
            input: edit("formula = \"!p2 U p1\"", "formula = \"!(p2 U p1)\"", CHECK, true),
            expect: &["spec.formula", "not an scLTL formula"],
        },
        Case {
            what: "empty formula",
            input: edit("formula = \"!p2 U p1\"", "formula = \"\"", CHECK, true),
            expect: &["spec.formula", "empty"],
        },
        Case {
            what: "empty input set (no points)",
            input: edit("inputs_per_axis = [3, 3]", "inputs_per_axis = [0, 3]", CHECK, true),
            expect: &["abstraction.inputs_per_axis[0]", "input set is empty"],
        },
        Case {
            what: "empty input set (no axis)",
            input: edit(
                "input_space = [[-1.0, 1.0], [-1.0, 1.0]]",
                "input_space = []",
                CHECK,
                true,
            ),
            expect: &["model.input_space", "empty"],
        },
        Case {
            what: "ε out of range",
            input: edit("epsilon = 1.005", "epsilon = -0.5", CHECK, true),
            expect: &["relation.epsilon", "≥ 0"],
        },
        Case {
            what: "δ out of range",
            input: edit("delta = \"computed\"", "delta = 1.5", CHECK, true),
            expect: &["relation.delta", "[0, 1]"],
        },
        Case {
            what: "δ source misspelt",
            input: edit("delta = \"computed\"", "delta = \"maybe\"", CHECK, true),
            expect: &["relation.delta", "computed"],
        },
        Case {
            what: "threshold out of range",
            input: edit("threshold = 1e-6", "threshold = 0.0", CHECK, true),
            expect: &["synthesis.threshold", "(0, 1)"],
        },
        Case {
            what: "truncation out of range",
            input: edit("truncation = 1e-6", "truncation = 2.0", CHECK, true),
            expect: &["abstraction.truncation", "(0, 1)"],
        },
        Case {
            what: "zero cells",
            input: edit("cells = [200, 200]", "cells = [200, 0]", CHECK, true),
            expect: &["abstraction.cells[1]", "≥ 1"],
        },
        Case {
            what: "more cells than a grid addresses",
            input: edit("cells = [200, 200]", "cells = [100000, 100000]", CHECK, true),
            expect: &["abstraction.cells", "4294967295"],
        },
        Case {
            what: "grid over the memory limit (file)",
            input: edit("cells = [200, 200]", "cells = [60000, 60000]", SYNTH_FILE_GRID, true),
            expect: &[
                "abstraction.cells",
                "estimated memory",
                "exceeds the limit",
                "refused before allocating",
            ],
        },
        Case {
            what: "unknown gridding word",
            input: edit("gridding = \"compatible\"", "gridding = \"magic\"", CHECK, true),
            expect: &["abstraction.gridding", "unknown gridding"],
        },
        Case {
            what: "unknown field",
            input: edit("[model]\n", "[model]\ncolour = 3\n", CHECK, true),
            expect: &["colour"],
        },
        Case {
            what: "unsupported format",
            input: edit("format = 1", "format = 7", CHECK, true),
            expect: &["format", "unsupported format 7"],
        },
        Case {
            what: "unknown model kind",
            input: edit("kind = \"linear\"", "kind = \"quadratic\"", CHECK, true),
            expect: &["model.kind", "unknown model kind"],
        },
        Case {
            what: "non-diagonal covariance for the grid",
            input: edit("std_devs = [1.0, 1.0]", "cov = [[1.0, 0.3], [0.3, 1.0]]", SYNTH, true),
            expect: &["model.noise.cov", "diagonal"],
        },
        Case {
            what: "truncated noise for the grid",
            input: edit(
                "std_devs = [1.0, 1.0]",
                "std_devs = [1.0, 1.0]\nsupport = [[-3.0, 3.0], [-3.0, 3.0]]",
                SYNTH,
                false,
            ),
            expect: &["model.noise.support", "untruncated"],
        },
        Case {
            what: "output map that is not a selection",
            input: edit(
                "B = [[0.7, 0.0], [0.0, 0.7]]",
                "B = [[0.7, 0.0], [0.0, 0.7]]\nC = [[1.0, 1.0], [0.0, 1.0]]",
                SYNTH,
                false,
            ),
            expect: &["model.C", "selection"],
        },
        Case {
            what: "no gridding relation at ε",
            input: edit("epsilon = 1.005", "epsilon = 0.1", SYNTH, false),
            expect: &["relation.epsilon", "no gridding relation at ε = 0.1"],
        },
        Case {
            what: "truncated file",
            input: Input::Edit {
                base: CARPARK2D,
                from: "[relation]",
                to: "[relation",
                args: CHECK,
                line: true,
            },
            expect: &["toml"],
        },
        Case {
            what: "binary file",
            input: Bytes { bytes: b"\xff\xfe\x00garbage", args: CHECK },
            expect: &["file", "not UTF-8"],
        },
        Case {
            what: "hand DFA state out of range",
            input: Edit {
                base: DELIVERY,
                from: "{ from = 1, to = 2, when = \"p3\" }",
                to: "{ from = 1, to = 5, when = \"p3\" }",
                args: CHECK,
                line: true,
            },
            expect: &["spec.dfa.transitions[2].to", "not in 0..3"],
        },
        Case {
            what: "hand DFA temporal guard",
            input: Edit {
                base: DELIVERY,
                from: "when = \"p3\"",
                to: "when = \"p1 U p3\"",
                args: CHECK,
                line: true,
            },
            expect: &["spec.dfa.transitions[2].when", "propositional"],
        },
        Case {
            what: "intersection template: unknown noise reading",
            input: Edit {
                base: INTERSECTION,
                from: "reading = \"variance\"",
                to: "reading = \"sigma\"",
                args: CHECK,
                line: true,
            },
            expect: &["model.reading"],
        },
        Case {
            what: "intersection template: unknown proposition",
            input: Edit {
                base: INTERSECTION,
                from: "formula = \"(safe & !collision) U target\"",
                to: "formula = \"safe U parking\"",
                args: CHECK,
                line: true,
            },
            expect: &["spec.formula", "unknown proposition 'parking'"],
        },
        Case {
            what: "missing file",
            input: Args(&["synth", "--model", "/nonexistent/model.toml"]),
            expect: &["/nonexistent/model.toml", "file", "cannot read"],
        },
        Case {
            what: "unknown scenario",
            input: Args(&["synth", "--scenario", "carpark3d"]),
            expect: &["--scenario", "unknown scenario 'carpark3d'", "carpark2d"],
        },
        Case {
            what: "neither scenario nor model",
            input: Args(&["synth"]),
            expect: &["--scenario NAME or --model FILE"],
        },
        Case {
            what: "both scenario and model",
            input: Args(&["check", "--scenario", "carpark2d", "--model", "x.toml"]),
            expect: &["not both"],
        },
        Case {
            what: "malformed cell list",
            input: Args(&["synth", "--scenario", "carpark2d", "--cells", "10,x"]),
            expect: &["--cells", "'x'"],
        },
        Case {
            what: "cell list of the wrong length",
            input: Args(&["synth", "--scenario", "carpark2d", "--cells", "10"]),
            expect: &["--cells", "2 state axes"],
        },
        Case {
            what: "negative ε flag",
            input: Args(&["synth", "--scenario", "carpark2d", "--eps", "-1"]),
            expect: &["--eps", "'-1'"],
        },
        Case {
            what: "zero sweeps",
            input: Args(&["synth", "--scenario", "carpark2d", "--sweeps", "0"]),
            expect: &["--sweeps", "at least 1"],
        },
        Case {
            what: "δ flag out of range",
            input: Args(&["synth", "--scenario", "carpark2d", "--delta", "const:2"]),
            expect: &["--delta", "[0, 1]"],
        },
        Case {
            what: "unknown gridding flag",
            input: Args(&["synth", "--scenario", "carpark2d", "--gridding", "magic"]),
            expect: &["--gridding", "unknown gridding 'magic'"],
        },
        Case {
            what: "grid over the memory limit (flag)",
            input: Args(&["synth", "--scenario", "carpark2d", "--memory-limit-gib", "0.0001"]),
            expect: &[
                "data/carpark2d.toml",
                "abstraction.cells",
                "estimated memory",
                "107374",
                "refused before allocating",
            ],
        },
        Case {
            what: "grid over the memory limit (cells flag)",
            input: Args(&["synth", "--scenario", "carpark2d", "--cells", "60000,60000"]),
            expect: &[
                "--cells 60000,60000",
                "estimated memory",
                "exceeds the limit of 8589934592 bytes",
            ],
        },
        Case {
            what: "relation infeasible on the tutorial's 1-D grid",
            input: Args(&["synth", "--scenario", "carpark1d", "--cells", "200"]),
            expect: &[
                "data/carpark1d.toml",
                "relation.epsilon",
                "no gridding relation at ε = 0.05",
            ],
        },
        Case {
            what: "reading flag on a model file",
            input: Args(&["synth", "--scenario", "carpark2d", "--reading", "std-dev"]),
            expect: &["--reading", "names its noise convention"],
        },
        Case {
            what: "resume without a checkpoint folder",
            input: Args(&["synth", "--scenario", "carpark2d", "--resume"]),
            expect: &["--checkpoint"],
        },
        Case {
            what: "unknown initial state",
            input: Args(&["simulate", "--scenario", "carpark2d", "--x0", "7"]),
            expect: &["--x0", "initial state 7 does not exist"],
        },
        Case {
            what: "constant input outside U",
            input: Args(&["simulate", "--scenario", "carpark2d", "--controller", "const:5,0"]),
            expect: &["--controller", "outside U"],
        },
        Case {
            what: "missing policy folder",
            input: Args(&[
                "simulate",
                "--scenario",
                "carpark2d",
                "--controller",
                "policy:/nonexistent/dir",
            ]),
            expect: &["policy:/nonexistent/dir"],
        },
        Case {
            what: "unknown subcommand",
            input: Args(&["synthesise"]),
            expect: &["unrecognized subcommand 'synthesise'"],
        },
        Case {
            what: "unknown flag",
            input: Args(&["synth", "--scenario", "carpark2d", "--colour", "red"]),
            expect: &["--colour"],
        },
    ]
}

const SYNTH_FILE_GRID: &[&str] = &["synth", "--model", "{FILE}"];

fn line_of(text: &str, needle: &str) -> usize {
    text[..text.find(needle).expect("needle in text")].matches('\n').count() + 1
}

#[test]
fn every_bad_input_is_a_one_line_error_with_exit_code_2() {
    let dir = TempDir::new("bad-inputs");
    let cases = cases();
    assert!(cases.len() >= 30, "{} cases", cases.len());
    let mut failures = Vec::new();
    for (k, case) in cases.iter().enumerate() {
        let path = dir.join(&format!("case{k}.toml"));
        let (args, file_line): (Vec<String>, Option<String>) = match &case.input {
            Input::Args(a) => (a.iter().map(|x| x.to_string()).collect(), None),
            Input::Edit { base, from, to, args, line } => {
                assert!(base.contains(from), "{}: test setup: '{from}' not in the file", case.what);
                let text = base.replacen(from, to, 1);
                std::fs::write(&path, &text).unwrap();
                // The line of the replacement's last line.
                let last = to.trim_end().lines().last().unwrap_or(to);
                let expected = line.then(|| format!("{}:{}:", s(&path), line_of(&text, last)));
                (
                    args.iter().map(|x| x.replace("{FILE}", s(&path))).collect(),
                    expected.or_else(|| Some(s(&path).to_string())),
                )
            }
            Input::Bytes { bytes, args } => {
                std::fs::write(&path, bytes).unwrap();
                (
                    args.iter().map(|x| x.replace("{FILE}", s(&path))).collect(),
                    Some(s(&path).to_string()),
                )
            }
        };
        let refs: Vec<&str> = args.iter().map(String::as_str).collect();
        let out = run(&refs);
        let stderr = String::from_utf8_lossy(&out.stderr).to_string();
        let mut problems = Vec::new();
        if out.status.code() != Some(2) {
            problems.push(format!("exit code {:?}", out.status.code()));
        }
        if stderr.contains("panicked") || stderr.contains("RUST_BACKTRACE") {
            problems.push("panicked".into());
        }
        if stderr.lines().count() != 1 || !stderr.starts_with("surrogate: ") {
            problems.push("not one line starting with 'surrogate: '".into());
        }
        if let Some(f) = &file_line
            && !stderr.contains(f.as_str())
        {
            problems.push(format!("does not name '{f}'"));
        }
        for w in case.expect {
            if !stderr.contains(w) {
                problems.push(format!("lacks '{w}'"));
            }
        }
        if !problems.is_empty() {
            failures.push(format!("{}: {} — stderr: {stderr}", case.what, problems.join(", ")));
        }
    }
    assert!(
        failures.is_empty(),
        "{} of {} cases failed:\n{}",
        failures.len(),
        cases.len(),
        failures.join("\n")
    );
}
