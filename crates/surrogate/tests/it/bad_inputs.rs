//! Issues 8 and 14: every invalid input gives a one-line message naming the file, the field
//! (and the line where the format has one) and what is wrong, with exit code 2 and no panic,
//! through the built binary: model files, flags, saved controller folders (damaged, edited,
//! mixed or crafted with consistent checksums) and checkpoints.

use std::path::{Path, PathBuf};

use pipeline::checkpoint::{decode, encode, state_path};
use pipeline::folder::reseal;
use synth::{Checkpoint, SynthState};

use crate::support::{TempDir, run, s};

const CARPARK2D: &str = include_str!("../../../scenarios/data/carpark2d.toml");
const DELIVERY: &str = include_str!("../../../scenarios/data/package-delivery.toml");
const INTERSECTION: &str = include_str!("../../../scenarios/data/intersection-model.toml");
const MY_ROBOT: &str = include_str!("../../../scenarios/data/my-robot.toml");
const CONTRACT: &str = include_str!("../../../scenarios/data/intersection-contract.toml");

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
    /// A file of `len` spaces (over the size cap) at `{FILE}`.
    Large { len: usize, args: &'static [&'static str] },
    /// A FIFO at `{FILE}` (nothing ever writes to it: reading it would block forever).
    Fifo { args: &'static [&'static str] },
    /// A regular file at `{FILE}`, used where a folder's parent is expected.
    PlainFileParent { args: &'static [&'static str] },
    /// A folder at `{FILE}` (where a file is expected).
    Folder { args: &'static [&'static str] },
    /// A copy of a saved controller (`{DIR}`) changed by `tamper`; the message must name the
    /// folder.
    Saved { source: Fixture, tamper: fn(&Path), args: &'static [&'static str] },
    /// A copy of the fixture's checkpoint folder (`{DIR}`) whose state is changed by
    /// `tamper` and written back with a valid checksum; the message must name `state.bin`.
    Checkpoint { tamper: fn(&mut SynthState), args: &'static [&'static str] },
}

/// The saved controllers the folder cases start from.
#[derive(Clone, Copy)]
enum Fixture {
    /// `data/my-robot.toml` on 12 × 30 cells (`{MODEL}`).
    Robot,
    /// The intersection on 4 × 6 × 4 × 6 cells.
    Intersection,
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
    let mut cases = vec![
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
            what: "unknown precision",
            input: Args(&["synth", "--scenario", "intersection", "--precision", "f16"]),
            expect: &["--precision", "'f16'", "f64 or f32"],
        },
        Case {
            what: "f32 on a model file (no f32 route)",
            input: Args(&["synth", "--scenario", "carpark2d", "--precision", "f32"]),
            expect: &["--precision f32", "f64 only", "carpark2d.toml"],
        },
        Case {
            what: "f32 with checkpoints (checkpoints are f64)",
            input: Args(&[
                "synth",
                "--scenario",
                "intersection",
                "--precision",
                "f32",
                "--checkpoint",
                "/nonexistent-surrogate-dir/ck",
            ]),
            expect: &["--precision f32", "checkpoints are written in f64"],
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
    ];
    cases.extend(issue14_cases());
    cases
}

const SIM_DIR: &[&str] = &["simulate", "--controller", "policy:{DIR}", "--runs", "5"];
const SIM_INTERSECTION_DIR: &[&str] =
    &["simulate", "--scenario", "intersection", "--controller", "policy:{DIR}", "--runs", "2"];
const RESUME: &[&str] = &[
    "synth",
    "--model",
    "{MODEL}",
    "--cells",
    "12,30",
    "--delta",
    "none",
    "--sweeps",
    "6",
    "--checkpoint",
    "{DIR}",
    "--resume",
];

fn robot_edit(from: &'static str, to: &'static str, args: &'static [&'static str]) -> Input {
    Input::Edit { base: MY_ROBOT, from, to, args, line: true }
}

fn intersection_edit(from: &'static str, to: &'static str) -> Input {
    Input::Edit { base: INTERSECTION, from, to, args: CHECK, line: true }
}

fn words_of(path: &Path) -> Vec<u64> {
    std::fs::read(path)
        .unwrap()
        .chunks_exact(8)
        .map(|w| u64::from_le_bytes(w.try_into().unwrap()))
        .collect()
}

fn write_words(path: &Path, words: &[u64]) {
    std::fs::write(path, words.iter().flat_map(|w| w.to_le_bytes()).collect::<Vec<u8>>()).unwrap();
}

fn set_value(dir: &Path, cell: usize, v: f64) {
    let p = dir.join("value_q0.f64");
    let mut w = words_of(&p);
    w[cell] = v.to_bits();
    write_words(&p, &w);
}

fn edit_header(dir: &Path, from: &str, to: &str) {
    let p = dir.join("header.json");
    let text = std::fs::read_to_string(&p).unwrap();
    assert!(text.contains(from), "test setup: '{from}' not in the header");
    std::fs::write(&p, text.replacen(from, to, 1)).unwrap();
}

/// The cases of issue 14.
fn issue14_cases() -> Vec<Case> {
    use Input::*;
    let edit = |from, to, args, line| Edit { base: CARPARK2D, from, to, args, line };
    let robot_sim = &["simulate", "--model", "{FILE}", "--controller", "const:0"];
    vec![
        // 1. --cells of simulate is a list (it panicked in clap's downcast).
        Case {
            what: "simulate: malformed cell list",
            input: Args(&["simulate", "--scenario", "carpark2d", "--cells", "120,x"]),
            expect: &["--cells", "'x'"],
        },
        Case {
            what: "simulate: cell list of the wrong length",
            input: Args(&["simulate", "--scenario", "carpark2d", "--cells", "120"]),
            expect: &["--cells", "2 state axes"],
        },
        Case {
            what: "simulate: negative cell count",
            input: Args(&["simulate", "--scenario", "carpark2d", "--cells", "-3,4"]),
            expect: &["--cells", "'-3'"],
        },
        Case {
            what: "cell count beyond a grid's address space",
            input: Args(&["synth", "--scenario", "carpark2d", "--cells", "5000000000,2"]),
            expect: &["--cells", "exceeds 4294967295"],
        },
        // 4. numbers: magnitudes that make the model meaningless, refused with field and value.
        Case {
            what: "tiny standard deviation (σ² underflows)",
            input: edit("std_devs = [1.0, 1.0]", "std_devs = [1.0, 1e-300]", CHECK, true),
            expect: &["model.noise.std_devs[1]", "1e-300"],
        },
        Case {
            what: "huge standard deviation (σ² overflows)",
            input: edit("std_devs = [1.0, 1.0]", "std_devs = [1e200, 1.0]", CHECK, true),
            expect: &["model.noise.std_devs[0]", "1e200"],
        },
        Case {
            what: "tiny variance",
            input: edit("std_devs = [1.0, 1.0]", "variances = [1.0, 1e-300]", CHECK, true),
            expect: &["model.noise.variances[1]", "1e-300"],
        },
        Case {
            what: "huge covariance entry",
            input: edit("std_devs = [1.0, 1.0]", "cov = [[1e200, 0.0], [0.0, 1.0]]", CHECK, true),
            expect: &["model.noise.cov[0]", "1e200"],
        },
        Case {
            what: "huge A entry (nalgebra's SVD panicked in the relation)",
            input: robot_edit(
                "A = [[0.5, 0.0], [1.0, 1.0]]",
                "A = [[1e308, 0.0], [1.0, 1.0]]",
                CHECK,
            ),
            expect: &["model.A[0][0]", "1e308", "beyond"],
        },
        Case {
            what: "huge A entry (synth)",
            input: robot_edit(
                "A = [[0.5, 0.0], [1.0, 1.0]]",
                "A = [[1e308, 0.0], [1.0, 1.0]]",
                &["synth", "--model", "{FILE}", "--sweeps", "2"],
            ),
            expect: &["model.A[0][0]", "1e308"],
        },
        Case {
            what: "huge state-space bound",
            input: edit(
                "state_space = [[-10.0, 10.0], [-10.0, 10.0]]",
                "state_space = [[-1e300, 10.0], [-10.0, 10.0]]",
                CHECK,
                true,
            ),
            expect: &["model.state_space[0]", "1e300"],
        },
        Case {
            what: "huge region bound",
            input: edit(
                "p1 = [[4.0, 10.0], [-4.0, 0.0]]",
                "p1 = [[4.0, 1e30], [-4.0, 0.0]]",
                CHECK,
                true,
            ),
            expect: &["regions.p1[0]", "1e30"],
        },
        Case {
            what: "huge ε",
            input: edit("epsilon = 1.005", "epsilon = 1e300", CHECK, true),
            expect: &["relation.epsilon", "1e300"],
        },
        Case {
            what: "intersection template: wheelbase overflowing the environment's constants",
            input: intersection_edit("wheelbase = 2.579", "wheelbase = 1e308"),
            expect: &["model.environment.wheelbase", "1e308"],
        },
        Case {
            what: "intersection template: yaw inertia so small the constants overflow",
            input: intersection_edit("yaw_inertia = 1792.0", "yaw_inertia = 1e-300"),
            expect: &["model.environment.yaw_inertia", "1e-300"],
        },
        Case {
            what: "intersection template: tiny noise",
            input: intersection_edit("noise_c = [1e-3, 0.2, 0.1]", "noise_c = [1e-3, 1e-300, 0.1]"),
            expect: &["model.agent.noise_c[1]", "1e-300"],
        },
        Case {
            what: "intersection template: nominal θ outside Θ (the field's line, not [model]'s)",
            input: intersection_edit("theta_nominal = 0.8", "theta_nominal = 0.9"),
            expect: &["model.agent.theta_nominal", "outside"],
        },
        Case {
            what: "intersection template: inverted state-space interval",
            input: intersection_edit("input_space = [-5.0, 5.0]", "input_space = [5.0, -5.0]"),
            expect: &["model.agent.input_space", "inverted"],
        },
        // 9. messages.
        Case {
            what: "region named U",
            input: edit(
                "p1 = [[4.0, 10.0], [-4.0, 0.0]]",
                "U = [[4.0, 10.0], [-4.0, 0.0]]",
                CHECK,
                true,
            ),
            expect: &["regions.U", "keyword"],
        },
        Case {
            what: "region named true",
            input: edit(
                "p1 = [[4.0, 10.0], [-4.0, 0.0]]",
                "true = [[4.0, 10.0], [-4.0, 0.0]]",
                CHECK,
                true,
            ),
            expect: &["regions.true", "keyword"],
        },
        Case {
            what: "region named X",
            input: edit(
                "p1 = [[4.0, 10.0], [-4.0, 0.0]]",
                "X = [[4.0, 10.0], [-4.0, 0.0]]",
                CHECK,
                true,
            ),
            expect: &["regions.X", "keyword"],
        },
        Case {
            what: "region name starting with a digit",
            input: edit(
                "p1 = [[4.0, 10.0], [-4.0, 0.0]]",
                "1p = [[4.0, 10.0], [-4.0, 0.0]]",
                CHECK,
                true,
            ),
            expect: &["regions.1p", "digit"],
        },
        Case {
            what: "negative --min-entry (was 'unexpected argument')",
            input: Args(&[
                "export",
                "--scenario",
                "intersection",
                "--format",
                "drn",
                "--out",
                "/nonexistent/x.drn",
                "--min-entry",
                "-1",
            ]),
            expect: &["--min-entry", "'-1'", "[0, 1]"],
        },
        Case {
            what: "negative --memory-limit-gib",
            input: Args(&["check", "--scenario", "carpark2d", "--memory-limit-gib", "-2"]),
            expect: &["--memory-limit-gib", "'-2'"],
        },
        Case {
            what: "NaN --memory-limit-gib",
            input: Args(&["synth", "--scenario", "carpark2d", "--memory-limit-gib", "nan"]),
            expect: &["--memory-limit-gib", "'nan'"],
        },
        Case {
            what: "negative --seed",
            input: Args(&["simulate", "--scenario", "carpark2d", "--seed", "-1"]),
            expect: &["--seed", "'-1'"],
        },
        // 3. bounded parsing and automata.
        Case {
            what: "formula nesting beyond the depth limit",
            input: Edit {
                base: CARPARK2D,
                from: "formula = \"!p2 U p1\"",
                to: leak(format!("formula = \"{}p1{}\"", "(".repeat(600), ")".repeat(600))),
                args: CHECK,
                line: true,
            },
            expect: &["spec.formula", "at most 256"],
        },
        Case {
            what: "model file is /dev/null (a device)",
            input: Args(&["check", "--model", "/dev/null"]),
            expect: &["/dev/null", "not a regular file"],
        },
        Case {
            what: "formula automaton over the state cap (F (p1 & X^20 p2))",
            input: edit(
                "formula = \"!p2 U p1\"",
                "formula = \"F (p1 & X X X X X X X X X X X X X X X X X X X X p2)\"",
                CHECK,
                true,
            ),
            expect: &["spec.formula", "4096 states", "24 operators", "2 propositions"],
        },
        Case {
            what: "formula automaton over the state cap (synth refuses before building)",
            input: edit(
                "formula = \"!p2 U p1\"",
                "formula = \"F (p1 & X X X X X X X X X X X X X X X X X X X X p2)\"",
                SYNTH,
                false,
            ),
            expect: &["spec.formula", "4096 states"],
        },
        Case {
            what: "intersection template: formula automaton over the state cap",
            input: intersection_edit(
                "formula = \"(safe & !collision) U target\"",
                "formula = \"F (safe & X X X X X X X X X X X X X X X X X X X X target)\"",
            ),
            expect: &["spec.formula", "4096 states"],
        },
        Case {
            what: "a 1000-term U chain (beyond the depth limit)",
            input: Edit {
                base: CARPARK2D,
                from: "formula = \"!p2 U p1\"",
                to: u_chain(),
                args: CHECK,
                line: true,
            },
            expect: &["spec.formula", "at most 256"],
        },
        Case {
            what: "hand DFA guard beyond the depth limit",
            input: Edit {
                base: DELIVERY,
                from: "{ from = 1, to = 2, when = \"p3\" }",
                to: leak(format!("{{ from = 1, to = 2, when = \"{}p3\" }}", "X ".repeat(300))),
                args: CHECK,
                line: true,
            },
            expect: &["spec.dfa.transitions[2].when", "at most 256"],
        },
        Case {
            what: "hand DFA guard over the length cap",
            input: Edit {
                base: DELIVERY,
                from: "{ from = 1, to = 2, when = \"p3\" }",
                to: leak(format!("{{ from = 1, to = 2, when = \"{}p3\" }}", "p3 | ".repeat(1000))),
                args: CHECK,
                line: true,
            },
            expect: &["spec.dfa.transitions[2].when", "at most 4096"],
        },
        // 5. inputs: regular files under a size cap; counts against estimates.
        Case {
            what: "model file is /dev/zero",
            input: Args(&["check", "--model", "/dev/zero"]),
            expect: &["/dev/zero", "not a regular file"],
        },
        Case {
            what: "model file is a FIFO",
            input: Fifo { args: CHECK },
            expect: &["not a regular file"],
        },
        Case {
            what: "model file is a folder",
            input: Folder { args: SYNTH_FILE_GRID },
            expect: &["a folder", "not a regular file"],
        },
        Case {
            what: "model file over the size cap",
            input: Large { len: (16 << 20) + 1, args: CHECK },
            expect: &["16777217 bytes", "at most 16777216 bytes"],
        },
        Case {
            what: "--runs 10^12 (24 TB of outcomes)",
            input: Args(&["simulate", "--scenario", "carpark2d", "--runs", "1000000000000"]),
            expect: &["--runs 1000000000000", "bytes", "refused before allocating"],
        },
        Case {
            what: "runs × horizon over the step cap",
            input: Args(&[
                "simulate",
                "--scenario",
                "carpark2d",
                "--controller",
                "const:0,0",
                "--runs",
                "100000000",
                "--horizon",
                "1000",
            ]),
            expect: &["--horizon 1000", "simulated steps", "cap"],
        },
        Case {
            what: "simulation.runs of the file over the memory estimate",
            input: robot_edit("runs = 1000", "runs = 1000000000000", robot_sim),
            expect: &["simulation.runs", "refused before allocating"],
        },
        Case {
            what: "intersection --runs 10^12",
            input: Args(&["simulate", "--scenario", "intersection", "--runs", "1000000000000"]),
            expect: &["--runs 1000000000000", "refused before allocating"],
        },
        Case {
            what: "reproduce --runs 10^12",
            input: Args(&["reproduce", "--runs", "1000000000000", "--results", "/nonexistent"]),
            expect: &["--runs 1000000000000", "refused before allocating"],
        },
        Case {
            what: "--threads beyond the cap",
            input: Args(&["--threads", "100000", "check", "--scenario", "carpark2d"]),
            expect: &["--threads", "1024"],
        },
        Case {
            what: "--threads 0",
            input: Args(&["--threads", "0", "check", "--scenario", "carpark2d"]),
            expect: &["--threads", "at least 1"],
        },
        Case {
            what: "--sweeps beyond the cap",
            input: Args(&["synth", "--scenario", "carpark2d", "--sweeps", "1000000000000"]),
            expect: &["--sweeps", "cap of 100000000"],
        },
        Case {
            what: "--max-sweeps beyond the cap",
            input: Args(&["synth", "--scenario", "carpark2d", "--max-sweeps", "1000000000"]),
            expect: &["--max-sweeps", "cap"],
        },
        Case {
            what: "--checkpoint-every 0",
            input: Args(&[
                "synth",
                "--scenario",
                "carpark2d",
                "--checkpoint",
                "/nonexistent/ck",
                "--checkpoint-every",
                "0",
            ]),
            expect: &["--checkpoint-every", "at least 1"],
        },
        Case {
            what: "--horizon beyond the cap",
            input: Args(&["simulate", "--scenario", "carpark2d", "--horizon", "10000000000"]),
            expect: &["--horizon", "cap"],
        },
        Case {
            what: "deltas --grid beyond the cap",
            input: Args(&[
                "deltas",
                "--scenario",
                "intersection",
                "--reading",
                "variance",
                "--grid",
                "1000000",
            ]),
            expect: &["--grid", "cap of 4096"],
        },
        Case {
            what: "synthesis.fixed_sweeps beyond the cap",
            input: robot_edit(
                "threshold = 1e-6",
                "threshold = 1e-6\nfixed_sweeps = 1000000000",
                CHECK,
            ),
            expect: &["synthesis.fixed_sweeps", "cap"],
        },
        Case {
            what: "simulation.horizon beyond the cap",
            input: robot_edit("horizon = 100", "horizon = 10000000000", CHECK),
            expect: &["simulation.horizon", "cap"],
        },
        Case {
            what: "too many inputs",
            input: edit("inputs_per_axis = [3, 3]", "inputs_per_axis = [1000, 1000]", CHECK, true),
            expect: &["abstraction.inputs_per_axis", "65536"],
        },
        // 6. destinations checked writable before the synthesis.
        Case {
            what: "--save under a file (not writable), before the synthesis",
            input: PlainFileParent {
                args: &["synth", "--scenario", "carpark2d", "--save", "{FILE}/controller"],
            },
            expect: &["--save", "controller", "not writable"],
        },
        Case {
            what: "--checkpoint under a file (not writable), before the synthesis",
            input: PlainFileParent {
                args: &["synth", "--scenario", "carpark2d", "--checkpoint", "{FILE}/ck"],
            },
            expect: &["--checkpoint", "not writable"],
        },
        Case {
            what: "--save --force over a folder with other files",
            input: Saved {
                source: Fixture::Robot,
                tamper: |d| std::fs::write(d.join("notes.txt"), b"mine").unwrap(),
                args: &[
                    "synth", "--model", "{MODEL}", "--cells", "12,30", "--sweeps", "2", "--delta",
                    "none", "--save", "{DIR}", "--force",
                ],
            },
            expect: &["--save", "'notes.txt'", "not part of a saved controller"],
        },
        // 2. saved controllers: every file checked against the manifest, the content checked.
        Case {
            what: "saved folder: header.json missing",
            input: Saved {
                source: Fixture::Robot,
                tamper: |d| std::fs::remove_file(d.join("header.json")).unwrap(),
                args: SIM_DIR,
            },
            expect: &["header.json", "missing"],
        },
        Case {
            what: "saved folder: header.json truncated",
            input: Saved {
                source: Fixture::Robot,
                tamper: |d| {
                    let p = d.join("header.json");
                    let t = std::fs::read(&p).unwrap();
                    std::fs::write(&p, &t[..t.len() / 2]).unwrap();
                },
                args: SIM_DIR,
            },
            expect: &["header.json", "bytes, but manifest.json says"],
        },
        Case {
            what: "saved folder: header.json truncated, manifest resealed",
            input: Saved {
                source: Fixture::Robot,
                tamper: |d| {
                    let p = d.join("header.json");
                    let t = std::fs::read(&p).unwrap();
                    std::fs::write(&p, &t[..t.len() / 2]).unwrap();
                    reseal(d).unwrap();
                },
                args: SIM_DIR,
            },
            expect: &["header.json", "not valid JSON"],
        },
        Case {
            what: "saved folder: manifest missing (incomplete or old folder)",
            input: Saved {
                source: Fixture::Robot,
                tamper: |d| std::fs::remove_file(d.join("manifest.json")).unwrap(),
                args: SIM_DIR,
            },
            expect: &["manifest.json", "missing"],
        },
        Case {
            what: "saved folder: manifest edited",
            input: Saved {
                source: Fixture::Robot,
                tamper: |d| {
                    let p = d.join("manifest.json");
                    let t = std::fs::read_to_string(&p).unwrap();
                    std::fs::write(&p, t.replacen("\"n_cells\": 360", "\"n_cells\": 361", 1))
                        .unwrap();
                },
                args: SIM_DIR,
            },
            expect: &["manifest.json", "self_checksum"],
        },
        Case {
            what: "saved folder: manifest is not JSON",
            input: Saved {
                source: Fixture::Robot,
                tamper: |d| std::fs::write(d.join("manifest.json"), b"{\"format\": ").unwrap(),
                args: SIM_DIR,
            },
            expect: &["manifest.json", "not valid JSON"],
        },
        Case {
            what: "saved folder: header edited after saving",
            input: Saved {
                source: Fixture::Robot,
                tamper: |d| edit_header(d, "\"sweeps\": 3", "\"sweeps\": 4"),
                args: SIM_DIR,
            },
            expect: &["header.json", "checksum", "differs"],
        },
        Case {
            what: "saved folder: header edited and resealed (n_cells)",
            input: Saved {
                source: Fixture::Robot,
                tamper: |d| {
                    edit_header(d, "\"n_cells\": 360", "\"n_cells\": 361");
                    reseal(d).unwrap();
                },
                args: SIM_DIR,
            },
            expect: &["header.json", "n_cells = 361"],
        },
        Case {
            what: "saved folder: header's grid edited and resealed",
            input: Saved {
                source: Fixture::Robot,
                tamper: |d| {
                    edit_header(d, "\"counts\": [\n      12,", "\"counts\": [\n      13,");
                    edit_header(d, "\"n_cells\": 360", "\"n_cells\": 390");
                    reseal(d).unwrap();
                },
                args: SIM_DIR,
            },
            expect: &["manifest.json", "grid.counts"],
        },
        Case {
            what: "saved folder: model.toml edited",
            input: Saved {
                source: Fixture::Robot,
                tamper: |d| {
                    let p = d.join("model.toml");
                    let t = std::fs::read_to_string(&p).unwrap();
                    std::fs::write(&p, t.replace("runs = 1000", "runs = 1001")).unwrap();
                },
                args: SIM_DIR,
            },
            expect: &["model.toml", "checksum"],
        },
        Case {
            what: "saved folder: value array swapped from another model",
            input: Saved {
                source: Fixture::Robot,
                tamper: |d| {
                    let other = d.parent().unwrap().join("fixture-robot-other/value_q0.f64");
                    std::fs::copy(other, d.join("value_q0.f64")).unwrap();
                },
                args: SIM_DIR,
            },
            expect: &["value_q0.f64", "checksum", "another run"],
        },
        Case {
            what: "saved folder: every array and the manifest from another model",
            input: Saved {
                source: Fixture::Robot,
                tamper: |d| {
                    let other = d.parent().unwrap().join("fixture-robot-other");
                    for f in ["manifest.json", "header.json", "value_q0.f64", "policy_q0.u64"] {
                        std::fs::copy(other.join(f), d.join(f)).unwrap();
                    }
                },
                args: SIM_DIR,
            },
            expect: &["model.toml", "checksum"],
        },
        Case {
            what: "saved folder: value array truncated",
            input: Saved {
                source: Fixture::Robot,
                tamper: |d| {
                    let p = d.join("value_q0.f64");
                    let t = std::fs::read(&p).unwrap();
                    std::fs::write(&p, &t[..t.len() - 8]).unwrap();
                },
                args: SIM_DIR,
            },
            expect: &["value_q0.f64", "bytes, but manifest.json says"],
        },
        Case {
            what: "saved folder: crafted short value array (consistent manifest) exits 2",
            input: Saved {
                source: Fixture::Robot,
                tamper: |d| {
                    let p = d.join("value_q0.f64");
                    let t = std::fs::read(&p).unwrap();
                    std::fs::write(&p, &t[..t.len() - 8]).unwrap();
                    reseal(d).unwrap();
                },
                args: SIM_DIR,
            },
            expect: &["value_q0.f64", "expected 2880"],
        },
        Case {
            what: "saved folder: crafted short policy array (consistent manifest)",
            input: Saved {
                source: Fixture::Robot,
                tamper: |d| {
                    let p = d.join("policy_q0.u64");
                    let t = std::fs::read(&p).unwrap();
                    std::fs::write(&p, &t[..t.len() - 8]).unwrap();
                    reseal(d).unwrap();
                },
                args: SIM_DIR,
            },
            expect: &["policy_q0.u64", "expected"],
        },
        Case {
            what: "saved folder: header lists no arrays (a crafted grid backed by no file)",
            input: Saved {
                source: Fixture::Robot,
                tamper: |d| {
                    let p = d.join("header.json");
                    let mut h: serde_json::Value =
                        serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
                    h["files"]["values"] = serde_json::json!({});
                    h["files"]["policy"] = serde_json::json!({});
                    std::fs::write(&p, serde_json::to_string_pretty(&h).unwrap()).unwrap();
                    reseal(d).unwrap();
                },
                args: SIM_DIR,
            },
            expect: &["header.json", "DFA state 0 is active but has no value or policy file"],
        },
        Case {
            what: "saved folder: value 7.5 (consistent manifest)",
            input: Saved {
                source: Fixture::Robot,
                tamper: |d| {
                    set_value(d, 5, 7.5);
                    reseal(d).unwrap();
                },
                args: SIM_DIR,
            },
            expect: &["value_q0.f64", "cell 5 holds 7.5", "[0, 1]"],
        },
        Case {
            what: "saved folder: NaN value (consistent manifest)",
            input: Saved {
                source: Fixture::Robot,
                tamper: |d| {
                    set_value(d, 0, f64::NAN);
                    reseal(d).unwrap();
                },
                args: SIM_DIR,
            },
            expect: &["value_q0.f64", "cell 0 holds NaN"],
        },
        Case {
            what: "saved folder: negative value (consistent manifest)",
            input: Saved {
                source: Fixture::Robot,
                tamper: |d| {
                    set_value(d, 17, -0.25);
                    reseal(d).unwrap();
                },
                args: SIM_DIR,
            },
            expect: &["value_q0.f64", "cell 17 holds -0.25"],
        },
        Case {
            what: "saved folder: policy words 0xFF (panicked in refine.rs in every worker)",
            input: Saved {
                source: Fixture::Robot,
                tamper: |d| {
                    let p = d.join("policy_q0.u64");
                    let n = std::fs::read(&p).unwrap().len();
                    std::fs::write(&p, vec![0xFFu8; n]).unwrap();
                    reseal(d).unwrap();
                },
                args: SIM_DIR,
            },
            expect: &["policy_q0.u64", "holds input 7", "5 inputs"],
        },
        Case {
            what: "saved folder: a file replaced by a FIFO",
            input: Saved {
                source: Fixture::Robot,
                tamper: |d| {
                    let p = d.join("report.md");
                    std::fs::remove_file(&p).unwrap();
                    mkfifo(&p);
                },
                args: SIM_DIR,
            },
            expect: &["report.md", "not a regular file"],
        },
        Case {
            what: "saved folder: a listed file missing",
            input: Saved {
                source: Fixture::Robot,
                tamper: |d| std::fs::remove_file(d.join("p_initial.f64")).unwrap(),
                args: SIM_DIR,
            },
            expect: &["p_initial.f64", "missing"],
        },
        Case {
            what: "saved folder: a manifest entry with a path",
            input: Saved {
                source: Fixture::Robot,
                tamper: |d| {
                    // The file exists beside the folder, so the manifest can be resealed.
                    std::fs::copy(d.join("report.md"), d.parent().unwrap().join("report.md"))
                        .unwrap();
                    let p = d.join("manifest.json");
                    let t = std::fs::read_to_string(&p).unwrap();
                    std::fs::write(&p, t.replacen("\"report.md\"", "\"../report.md\"", 1)).unwrap();
                    reseal(d).unwrap();
                },
                args: SIM_DIR,
            },
            expect: &["manifest.json", "not a plain file name"],
        },
        Case {
            what: "saved folder: an intersection folder without --scenario",
            input: Saved { source: Fixture::Intersection, tamper: |_| {}, args: SIM_DIR },
            expect: &["intersection controller", "--scenario intersection"],
        },
        Case {
            what: "saved intersection folder: value 7.5 (consistent manifest)",
            input: Saved {
                source: Fixture::Intersection,
                tamper: |d| {
                    set_value(d, 3, 7.5);
                    reseal(d).unwrap();
                },
                args: SIM_INTERSECTION_DIR,
            },
            expect: &["value_q0.f64", "cell 3 holds 7.5"],
        },
        Case {
            what: "saved intersection folder: policy words 0xFF (consistent manifest)",
            input: Saved {
                source: Fixture::Intersection,
                tamper: |d| {
                    let p = d.join("policy_q0.u64");
                    let n = std::fs::read(&p).unwrap().len();
                    std::fs::write(&p, vec![0xFFu8; n]).unwrap();
                    reseal(d).unwrap();
                },
                args: SIM_INTERSECTION_DIR,
            },
            expect: &["policy_q0.u64", "holds input 7"],
        },
        Case {
            what: "saved intersection folder: header edited",
            input: Saved {
                source: Fixture::Intersection,
                tamper: |d| edit_header(d, "\"sweeps\": 2", "\"sweeps\": 3"),
                args: SIM_INTERSECTION_DIR,
            },
            expect: &["header.json", "checksum"],
        },
        Case {
            what: "saved intersection folder: used with other parameters",
            input: Saved {
                source: Fixture::Intersection,
                tamper: |_| {},
                args: &[
                    "simulate",
                    "--model",
                    "{MODEL_INTERSECTION_TAU}",
                    "--controller",
                    "policy:{DIR}",
                    "--runs",
                    "2",
                ],
            },
            expect: &["manifest.json", "other intersection parameters"],
        },
        Case {
            what: "saved intersection folder: simulated under another noise reading",
            input: Saved {
                source: Fixture::Intersection,
                tamper: |_| {},
                args: &[
                    "simulate",
                    "--scenario",
                    "intersection",
                    "--reading",
                    "std-dev",
                    "--controller",
                    "policy:{DIR}",
                    "--runs",
                    "2",
                ],
            },
            expect: &[
                "header.json",
                "under the variance reading, not std-dev",
                "--reading variance",
            ],
        },
        // Checkpoints: content checked before resuming (checksums recomputed).
        Case {
            what: "checkpoint: value 7.5",
            input: Checkpoint { tamper: |st| st.values[0][4] = 7.5, args: RESUME },
            expect: &["--resume", "state.bin", "cell 4: 7.5", "[0, 1]"],
        },
        Case {
            what: "checkpoint: NaN value",
            input: Checkpoint { tamper: |st| st.values[0][0] = f64::NAN, args: RESUME },
            expect: &["--resume", "state.bin", "NaN"],
        },
        Case {
            what: "checkpoint: implausible sweep count",
            input: Checkpoint { tamper: |st| st.sweep = 1_000_000_000, args: RESUME },
            expect: &["--resume", "state.bin", "1000000000 sweeps", "cap of 6"],
        },
        Case {
            what: "checkpoint: crafted short value array (was exit code 1)",
            input: Checkpoint { tamper: |st| st.values[0].truncate(10), args: RESUME },
            expect: &["--resume", "state.bin", "cannot resume", "10 cells"],
        },
        Case {
            what: "checkpoint: policy words 0xFF",
            input: Checkpoint {
                tamper: |st| {
                    let p = &st.policy;
                    let table = p.table(gmdp_core::DfaStateId::new(0)).unwrap();
                    let words = vec![u64::MAX; table.words().len()];
                    let t = synth::PackedInputs::from_words(p.n_cells(), p.n_inputs(), words);
                    st.policy = synth::Policy::from_tables(
                        p.n_cells(),
                        p.n_inputs(),
                        vec![Some(t), None, None],
                    );
                },
                args: RESUME,
            },
            expect: &["--resume", "state.bin", "holds input 7"],
        },
        Case {
            what: "checkpoint: state.bin is a FIFO",
            input: Checkpoint { tamper: |_| {}, args: RESUME },
            expect: &["--resume", "state.bin", "not a regular file"],
        },
    ]
}

const CHECK_C: &[&str] = &["check", "--model", "{FILE}", "--cells", "4,6,4,6"];
const SYNTH_C: &[&str] = &["synth", "--model", "{FILE}", "--cells", "4,6,4,6", "--sweeps", "2"];

/// Issue 16: contract files (expressions, kinds of variables, boxes, dimensions, the
/// inclusion) and situation files.
fn contract_cases() -> Vec<Case> {
    use Input::*;
    let edit = |from, to, args, line| Edit { base: CONTRACT, from, to, args, line };
    let deep = leak(format!("\"psi + tau*{}dpsi{}\",", "(".repeat(200), ")".repeat(200)));
    let fam = "\"tau*v_S*cos(eta_beta + eta_psi)\"";
    vec![
        Case {
            what: "contract: unknown variable in E's dynamics",
            input: edit("\"psi + tau*dpsi\",", "\"psi + tau*dpsii\",", CHECK_C, true),
            expect: &["environment.dynamics[2]", "unknown variable 'dpsii'", "column"],
        },
        Case {
            what: "contract: unknown function in the adversary",
            input: edit(fam, "\"tau*v_S*cosh(eta_beta + eta_psi)\"", CHECK_C, true),
            expect: &["adversary.family[1]", "unknown function 'cosh'"],
        },
        Case {
            what: "contract: an E state inside S's adversary",
            input: edit(fam, "\"tau*v_E*cos(eta_beta + eta_psi)\"", CHECK_C, true),
            expect: &["adversary.family[1]", "'v_E' is a state of the environment", "adversary"],
        },
        Case {
            what: "contract: a state A_r drops inside S's adversary",
            input: edit(fam, "\"tau*v_S*cos(eta_beta + eta_psi) + xi_A\"", CHECK_C, true),
            expect: &["adversary.family[1]", "'xi_A'", "A_r drops"],
        },
        Case {
            what: "contract: a hidden variable in E's dynamics",
            input: edit("\"psi + tau*dpsi\",", "\"psi + tau*eta_psi\",", CHECK_C, true),
            expect: &["environment.dynamics[2]", "'eta_psi' is a hidden variable"],
        },
        Case {
            what: "contract: non-finite constant",
            input: edit("b = 0.001", "b = inf", CHECK_C, true),
            expect: &["constants.b", "not a finite number"],
        },
        Case {
            what: "contract: constants in a cycle",
            input: edit("k_beta = \"C*g*mu\"\nk_psi = \"C*g*l*mu*m/I_z\"", "k_beta = \"2*k_psi\"\nk_psi = \"k_beta/2\"", CHECK_C, false),
            expect: &["constants.k_", "has no value yet", "cycle"],
        },
        Case {
            what: "contract: a division that can reach zero over X^E",
            input: edit("[0.75, 3.75], [0.0, 5.5], [-0.5, 0.5]]\nnoise", "[0.0, 3.75], [0.0, 5.5], [-0.5, 0.5]]\nnoise", CHECK_C, false),
            expect: &["environment.dynamics[0]", "undefined", "X^E × X^A × Θ^E"],
        },
        Case {
            what: "contract: agent B with a missing row",
            input: edit("B = [[\"b\"], [\"tau\"], [0]]", "B = [[\"b\"], [\"tau\"]]", CHECK_C, true),
            expect: &["agent.B", "has 2 rows, expected 3"],
        },
        Case {
            what: "contract: one dynamics expression too few",
            input: edit("  \"s_y + tau*v_E*sin(beta + psi)\",\n", "", CHECK_C, false),
            expect: &["environment.dynamics", "has 5 entries, expected 6"],
        },
        Case {
            what: "contract: θ̂ outside Θ",
            input: edit("nominal = [0.8]", "nominal = [0.9]", CHECK_C, true),
            expect: &["agent.params.nominal[0]", "outside Θ"],
        },
        Case {
            what: "contract: η̂ outside H",
            input: edit("nominal = [0.0, 0.0]", "nominal = [0.0, 0.5]", CHECK_C, true),
            expect: &["adversary.nominal[1]", "outside H"],
        },
        Case {
            what: "contract: a name used twice",
            input: edit("\"s_x\", \"s_y\"]", "\"s_x\", \"v_A\"]", CHECK_C, true),
            expect: &["environment.states[5]", "'v_A' is already a state of the agent"],
        },
        Case {
            what: "contract: a nominal adversary that is not affine",
            input: edit("family = [\"0\",", "family = [\"0.001*v_S*v_S\",", CHECK_C, false),
            expect: &["adversary.nominal", "not affine"],
        },
        Case {
            what: "contract: an expression nested too deep",
            input: edit("\"psi + tau*dpsi\",", deep, CHECK_C, true),
            expect: &["environment.dynamics[2]", "nested deeper than 128"],
        },
        Case {
            what: "contract: the witness leaves the hidden box",
            input: edit("box = [[-0.05, 0.05], [-0.05, 0.05]]", "box = [[-0.04, 0.04], [-0.05, 0.05]]", SYNTH_C, false),
            expect: &["adversary", "inclusion S(N) ⊒ E fails", "witness", "beta =", "η* = (eta_beta", ".toml:73: adversary"],
        },
        Case {
            what: "contract: an adversary that does not cover E",
            input: edit(fam, "\"tau*v_S*cos(eta_beta)\"", SYNTH_C, false),
            expect: &["adversary", "inclusion S(N) ⊒ E fails", "(b) dynamics", "x^E:", "component 1", ".toml:73: adversary"],
        },
        Case {
            what: "contract: unknown proposition in the formula",
            input: edit("(safe & !collision) U target", "(safe & !crash) U target", CHECK_C, true),
            expect: &["spec.formula", "crash"],
        },
        Case {
            what: "contract: a region with neither box nor domain",
            input: edit("name = \"safe\"\ndomain = true", "name = \"safe\"", CHECK_C, false),
            expect: &["regions[0]", "domain = true"],
        },
        Case {
            what: "contract: --cells with the wrong number of axes",
            input: edit("format = 2", "format = 2", &["synth", "--model", "{FILE}", "--cells", "4,6,4"], false),
            expect: &["--cells", "4 axes", "v_A, s_A, v_S, s_S"],
        },
        Case {
            what: "contract: --reading on a contract file",
            input: edit("format = 2", "format = 2", &["synth", "--model", "{FILE}", "--reading", "std-dev"], false),
            expect: &["--reading", "names its noise convention"],
        },
        Case {
            what: "contract: simulate with a constant input outside U",
            input: edit("format = 2", "format = 2", &["simulate", "--model", "{FILE}", "--controller", "const:9", "--runs", "3"], false),
            expect: &["--controller", "const:9"],
        },
        Case {
            what: "contract: format 3",
            input: edit("format = 2", "format = 3", CHECK_C, true),
            expect: &["format", "unsupported format 3"],
        },
        Case {
            what: "contract: an initial state outside X^A",
            input: edit("agent = [0.0, 2.960, 1.387]", "agent = [0.2, 2.960, 1.387]", CHECK_C, true),
            expect: &["initial_states[0].agent[0]", "outside the agent's state box"],
        },
        Case {
            what: "contract: an initial state outside X^E",
            input: edit("environment = [0.0, 0.0, 0.0, 2.296, 0.014, 0.0]", "environment = [0.0, 0.0, 0.0, 4.0, 0.014, 0.0]", CHECK_C, true),
            expect: &["initial_states[0].environment[3]", "outside the environment's state box"],
        },
        Case {
            what: "contract: a formula that goes on outside the domain",
            input: edit("(safe & !collision) U target", "!collision U target", CHECK_C, true),
            expect: &["spec.formula", "leaves the specification undecided", "(safe & …) U …"],
        },
        Case {
            what: "contract: no domain region",
            input: edit("name = \"safe\"\ndomain = true", "name = \"safe\"\nbox = [[0.0, 3.0], [0.0, 3.5], [0.75, 3.75], [0.0, 5.5]]", CHECK_C, false),
            expect: &["regions", "no region with domain = true"],
        },
        Case {
            what: "situations: probabilities above 1",
            input: Bytes {
                bytes: b"format = 2\nkind = \"situations\"\nname = \"x\"\n[[situations]]\nname = \"a\"\nmodel = \"a.toml\"\nprobability = 0.7\n[[situations]]\nname = \"b\"\nmodel = \"b.toml\"\nprobability = 0.6\n",
                args: &["aware", "--file", "{FILE}"],
            },
            expect: &["probabilities sum to", "above 1"],
        },
        Case {
            what: "situations: a probability outside [0, 1]",
            input: Bytes {
                bytes: b"format = 2\nkind = \"situations\"\nname = \"x\"\n[[situations]]\nname = \"a\"\nmodel = \"a.toml\"\nprobability = 1.5\n",
                args: &["aware", "--file", "{FILE}"],
            },
            expect: &["situations[0].probability", "1.5"],
        },
        Case {
            what: "situations: a model that does not exist",
            input: Bytes {
                bytes: b"format = 2\nkind = \"situations\"\nname = \"x\"\n[[situations]]\nname = \"a\"\nmodel = \"no-such-contract.toml\"\nprobability = 0.5\n",
                args: &["aware", "--file", "{FILE}"],
            },
            expect: &["no-such-contract.toml", "cannot read"],
        },
    ]
}

/// A `'static` text built at run time (the table holds `&'static str`).
fn leak(text: String) -> &'static str {
    Box::leak(text.into_boxed_str())
}

/// `formula = "p1 U p2 U …"` with 1000 terms.
fn u_chain() -> &'static str {
    let terms: Vec<&str> = (0..1000).map(|i| if i % 2 == 0 { "p1" } else { "p2" }).collect();
    leak(format!("formula = \"{}\"", terms.join(" U ")))
}

fn mkfifo(p: &Path) {
    let ok = std::process::Command::new("mkfifo").arg(p).status().unwrap().success();
    assert!(ok, "mkfifo {}", p.display());
}

/// Copies a folder (flat).
fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
    }
}

/// The saved controllers and the checkpoint the folder cases start from (made once).
struct Fixtures {
    robot_model: PathBuf,
    robot: PathBuf,
    intersection: PathBuf,
    intersection_tau: PathBuf,
    checkpoint: PathBuf,
}

fn ok(args: &[&str]) {
    let out = run(args);
    assert!(
        out.status.success(),
        "fixture {args:?}: exit {:?}: {}",
        out.status.code(),
        String::from_utf8_lossy(&out.stderr)
    );
}

fn fixtures(dir: &TempDir) -> Fixtures {
    let robot_model = dir.join("my-robot.toml");
    std::fs::write(&robot_model, MY_ROBOT).unwrap();
    let other_model = dir.join("my-robot-other.toml");
    std::fs::write(&other_model, MY_ROBOT.replace("[7.0, 9.0]", "[6.0, 9.5]")).unwrap();
    let robot = dir.join("fixture-robot");
    let other = dir.join("fixture-robot-other");
    let small = ["--cells", "12,30", "--delta", "none", "--sweeps", "3"];
    ok(&[&["synth", "--model", s(&robot_model), "--save", s(&robot)][..], &small[..]].concat());
    ok(&[&["synth", "--model", s(&other_model), "--save", s(&other)][..], &small[..]].concat());
    let intersection = dir.join("fixture-intersection");
    ok(&[
        "synth",
        "--scenario",
        "intersection",
        "--cells",
        "4,6,4,6",
        "--delta",
        "none",
        "--sweeps",
        "2",
        "--save",
        s(&intersection),
    ]);
    let intersection_tau = dir.join("intersection-tau.toml");
    std::fs::write(&intersection_tau, INTERSECTION.replacen("tau = 0.5", "tau = 0.25", 1)).unwrap();
    let checkpoint = dir.join("fixture-checkpoint");
    ok(&[
        "synth",
        "--model",
        s(&robot_model),
        "--cells",
        "12,30",
        "--delta",
        "none",
        "--sweeps",
        "6",
        "--checkpoint",
        s(&checkpoint),
        "--checkpoint-every",
        "2",
    ]);
    assert!(state_path(&checkpoint).is_file(), "the fixture run left no checkpoint");
    Fixtures { robot_model, robot, intersection, intersection_tau, checkpoint }
}

const SYNTH_FILE_GRID: &[&str] = &["synth", "--model", "{FILE}"];

fn line_of(text: &str, needle: &str) -> usize {
    text[..text.find(needle).expect("needle in text")].matches('\n').count() + 1
}

#[test]
fn every_bad_input_is_a_one_line_error_with_exit_code_2() {
    let dir = TempDir::new("bad-inputs");
    let fx = fixtures(&dir);
    let mut cases = cases();
    cases.extend(contract_cases());
    assert!(cases.len() >= 140, "{} cases", cases.len());
    let mut failures = Vec::new();
    for (k, case) in cases.iter().enumerate() {
        let path = dir.join(&format!("case{k}.toml"));
        let folder = dir.join(&format!("case{k}.d"));
        let fill = |args: &[&str], file: &Path| -> Vec<String> {
            args.iter()
                .map(|x| {
                    x.replace("{FILE}", s(file))
                        .replace("{DIR}", s(&folder))
                        .replace("{MODEL_INTERSECTION_TAU}", s(&fx.intersection_tau))
                        .replace("{MODEL}", s(&fx.robot_model))
                })
                .collect()
        };
        let (args, file_line): (Vec<String>, Option<String>) = match &case.input {
            Input::Args(a) => (a.iter().map(|x| x.to_string()).collect(), None),
            Input::Edit { base, from, to, args, line } => {
                assert!(base.contains(from), "{}: test setup: '{from}' not in the file", case.what);
                let text = base.replacen(from, to, 1);
                std::fs::write(&path, &text).unwrap();
                // The line of the replacement's last line.
                let last = to.trim_end().lines().last().unwrap_or(to);
                let expected = line.then(|| format!("{}:{}:", s(&path), line_of(&text, last)));
                (fill(args, &path), expected.or_else(|| Some(s(&path).to_string())))
            }
            Input::Bytes { bytes, args } => {
                std::fs::write(&path, bytes).unwrap();
                (fill(args, &path), Some(s(&path).to_string()))
            }
            Input::Large { len, args } => {
                std::fs::write(&path, vec![b' '; *len]).unwrap();
                (fill(args, &path), Some(s(&path).to_string()))
            }
            Input::Fifo { args } => {
                mkfifo(&path);
                (fill(args, &path), Some(s(&path).to_string()))
            }
            Input::Folder { args } => {
                std::fs::create_dir_all(&path).unwrap();
                (fill(args, &path), Some(s(&path).to_string()))
            }
            Input::PlainFileParent { args } => {
                std::fs::write(&path, b"a file, not a folder").unwrap();
                (fill(args, &path), Some(s(&path).to_string()))
            }
            Input::Saved { source, tamper, args } => {
                let from = match source {
                    Fixture::Robot => &fx.robot,
                    Fixture::Intersection => &fx.intersection,
                };
                copy_dir(from, &folder);
                tamper(&folder);
                (fill(args, &path), Some(s(&folder).to_string()))
            }
            Input::Checkpoint { tamper, args } => {
                copy_dir(&fx.checkpoint, &folder);
                let state = state_path(&folder);
                if case.what.contains("FIFO") {
                    std::fs::remove_file(&state).unwrap();
                    mkfifo(&state);
                } else {
                    let (mut st, fp) = decode(&std::fs::read(&state).unwrap()).unwrap();
                    tamper(&mut st);
                    std::fs::write(&state, encode(&borrow(&st), &fp)).unwrap();
                }
                (fill(args, &path), Some(s(&state).to_string()))
            }
        };
        let refs: Vec<&str> = args.iter().map(String::as_str).collect();
        let start = std::time::Instant::now();
        let out = run(&refs);
        let elapsed = start.elapsed();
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
        // Refusals come before the work: none of these may take long (the full car-park
        // synthesis behind the unwritable-destination cases takes far longer).
        if elapsed > std::time::Duration::from_secs(20) {
            problems.push(format!("took {elapsed:?}"));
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

/// A state as the borrowed checkpoint the encoder takes.
fn borrow(st: &SynthState) -> Checkpoint<'_> {
    Checkpoint {
        bound: st.bound,
        slots: &st.slots,
        scc: st.scc,
        sweep: st.sweep,
        values: &st.values,
        reports: &st.reports,
        policy: &st.policy,
        lower: st.lower.as_ref().map(|(v, r)| (v.as_slice(), r.as_slice())),
    }
}

/// A saved folder whose header carries a key this version does not know (a later version's
/// field, e.g. the refinement's relation matrices) still loads: the format is extensible.
#[test]
fn unknown_header_keys_do_not_break_loading() {
    let dir = TempDir::new("extensible");
    let fx = fixtures_robot_only(&dir);
    let p = fx.join("header.json");
    let mut header: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
    header["a_later_field"] = serde_json::json!({ "matrix": [[1.0, 0.0], [0.0, 1.0]] });
    std::fs::write(&p, serde_json::to_string_pretty(&header).unwrap()).unwrap();
    reseal(&fx).unwrap();
    let out = run(&["simulate", "--controller", &format!("policy:{}", s(&fx)), "--runs", "5"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
}

fn fixtures_robot_only(dir: &TempDir) -> PathBuf {
    let model = dir.join("my-robot.toml");
    std::fs::write(&model, MY_ROBOT).unwrap();
    let folder = dir.join("robot");
    ok(&[
        "synth",
        "--model",
        s(&model),
        "--cells",
        "12,30",
        "--delta",
        "none",
        "--sweeps",
        "3",
        "--save",
        s(&folder),
    ]);
    folder
}
