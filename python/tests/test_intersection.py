"""The intersection case study from Python: the CLI's numbers, the arrays' shape."""

from __future__ import annotations

import numpy as np
import pytest

import surrogate_synthesis as ss
from conftest import cli_error, cli_json
from test_synthesis import same_bits

CELLS = [5, 6, 5, 6]


@pytest.fixture(scope="module")
def small():
    return ss.load("intersection").synthesize_intersection(cells=CELLS, eps=1.0, progress=False)


def test_intersection_matches_the_cli_to_the_bit(small):
    cli = cli_json(["synth", "--scenario", "intersection", "--cells", "5,6,5,6", "--eps", "1"])
    same_bits(small.summary, cli)
    assert small.p_robust == cli["p_robust"]
    assert small.delta == "computed" and small.delta_parts == cli["delta_parts"]


def test_intersection_arrays_have_the_grid_shape(small):
    assert small.cells == CELLS
    assert small.lower.shape == (small.n_dfa_states, *CELLS)
    assert small.lower.dtype == np.float64 and small.policy.dtype == np.int64
    assert small.policy.shape == small.lower.shape
    assert small.inputs.ndim == 2 and small.inputs.shape[0] == small.summary["n_inputs"]
    assert np.all((small.lower >= 0.0) & (small.lower <= 1.0))
    assert [len(small.centres(a)) for a in range(4)] == CELLS


def test_intersection_only_what_the_package_has(small):
    with pytest.raises(ValueError, match="linear model files"):
        small.value_at([1.0, 2.0, 3.0, 4.0])
    with pytest.raises(ValueError, match=r"synthesize_intersection\(\)"):
        ss.load("intersection").synthesize()
    with pytest.raises(ValueError, match="need a contract file or the intersection"):
        ss.load("carpark1d").inclusion()
    with pytest.raises(ValueError, match=r"is a linear model; use synthesize\(\)"):
        ss.load("carpark1d").synthesize_intersection()


def test_intersection_bad_cells_has_the_cli_message():
    expected = cli_error(["synth", "--scenario", "intersection", "--cells", "5,6,5"])
    with pytest.raises(ValueError) as info:
        ss.load("intersection").synthesize_intersection(cells=[5, 6, 5])
    assert str(info.value) == expected


# ---------------------------------------------------------------------------------------
# The refined controller and its Monte Carlo: `simulate --controller policy:DIR` on the
# folder the same synthesis saves.


def test_intersection_controller_and_simulate_match_the_cli(small, tmp_path):
    folder = tmp_path / "ctrl"
    cli_json(["synth", "--scenario", "intersection", "--cells", "5,6,5,6", "--eps", "1",
              "--save", str(folder)])
    for x0, seed in (("1", 3), ("2", 11)):
        cli = cli_json(["simulate", "--scenario", "intersection", "--controller",
                        f"policy:{folder}", "--x0", x0, "--runs", "400", "--seed", str(seed)])
        mc = small.simulate(x0=x0, runs=400, seed=seed, trajectories=2)
        trajs = mc.pop("trajectories")
        assert mc.pop("controller") == "synth" and cli.pop("controller").startswith("policy:")
        same_bits(mc, cli)
        assert mc["success"] + mc["failure"] + mc["discarded"] == 400
        for key in ("p_empirical", "ci95", "p_bounded", "ci95_bounded"):
            assert key in mc
        assert len(trajs) == 2
        for t in trajs:
            assert t["states"].dtype == np.float64 and t["states"].shape[1] == 9
            assert t["outcome"] in {"satisfied", "violated", "discarded", "horizon-reached"}


def test_intersection_controller_object(small):
    ctrl = small.controller()
    q0 = small.dfa_initial
    centres = [small.centres(a) for a in range(4)]
    x = [centres[0][2], centres[1][3], centres[2][1], centres[3][4]]
    k = small.policy[q0, 2, 3, 1, 4]
    u = ctrl.input(x, q0)
    assert u == (list(small.inputs[k]) if k >= 0 else None)
    assert small.policy_at(x, q0) == u
    # reset/step on the concrete 9-D state of A × E (the lateral state at rest).
    model = ss.load("intersection")
    state = small.summary["initial_states"][0]
    mc = small.simulate(x0="1", runs=1, trajectories=1)
    x9 = list(mc["trajectories"][0]["states"][0])
    assert len(x9) == 9
    ctrl.reset(x9)
    first = ctrl.step(x9)
    assert len(first) == 1
    if state["first_input"] is not None:
        assert first == state["first_input"]
    assert model.kind == "intersection"


def test_intersection_model_simulate_matches_the_cli():
    args = ["simulate", "--scenario", "intersection", "--x0", "2", "--controller", "const:0.5",
            "--runs", "300", "--seed", "2", "--reading", "std-dev"]
    same_bits(ss.load("intersection").simulate(x0="2", controller="const:0.5", runs=300, seed=2,
                                               reading="std-dev"), cli_json(args))


# ---------------------------------------------------------------------------------------
# The relation checks: `surrogate deltas` and `surrogate delta3`.


def test_deltas_match_the_cli():
    model = ss.load("intersection")
    cli = cli_json(["deltas", "--scenario", "intersection", "--reading", "variance",
                    "--grid", "5", "--no-csv"])
    same_bits(model.deltas(reading="variance", grid=5), cli)
    assert model.delta1(reading="variance") == cli["delta1_per_input"]
    inc = model.inclusion(reading="variance")
    assert inc["holds"] is True and inc["witness"] == cli["bi_witness"]
    assert inc["counterexample"] is None


def test_inclusion_counterexample_with_a_small_hidden_box():
    model = ss.load("intersection")
    hidden = [-0.04, 0.04, -0.04, 0.04]
    cli = cli_json(["deltas", "--scenario", "intersection", "--reading", "std-dev",
                    "--hidden", "-0.04,0.04,-0.04,0.04", "--grid", "2", "--no-csv"])
    inc = model.inclusion(hidden=hidden, reading="std-dev")
    assert inc["holds"] is False and inc["witness"] is None
    same_bits(inc["counterexample"], cli["bi_counterexample"])
    assert inc["counterexample"]["refuted"] is True


def test_delta2_over_states_equals_the_cli_grid(tmp_path):
    csv = tmp_path / "d2.csv"
    cli_json(["deltas", "--scenario", "intersection", "--reading", "variance", "--grid", "7",
              "--csv", str(csv)])
    rows = [line.split(",") for line in csv.read_text().splitlines()[1:]]
    va = sorted({float(r[0]) for r in rows})
    vs = sorted({float(r[1]) for r in rows})
    expected = np.array([float(r[2]) for r in rows]).reshape(len(va), len(vs))
    # The CLI's grid lies at the lower position bounds of the proxy domain: s_A = s_S = 0
    # (data/intersection.toml).
    s_a_lo, s_s_lo = 0.0, 0.0
    grid = np.array([[[a, s_a_lo, s, s_s_lo] for s in vs] for a in va])  # (7, 7, 4)
    got = ss.load("intersection").delta2(grid, reading="variance")
    assert got.shape == (7, 7) and got.dtype == np.float64
    assert np.array_equal(got, expected)  # bit for bit (the CSV has shortest round-trip text)


def test_delta3_matches_the_cli():
    args = ["delta3", "--scenario", "intersection", "--cells", "20,16,20,30", "--eps", "0.5",
            "--route", "norm-bound"]
    cli = cli_json(args)
    same_bits(ss.load("intersection").delta3(cells=[20, 16, 20, 30], eps=0.5, route="norm-bound"),
              cli)


@pytest.mark.parametrize(
    "call, args",
    [
        (lambda m: m.deltas(grid=1),
         ["deltas", "--scenario", "intersection", "--reading", "variance", "--grid", "1",
          "--no-csv"]),
        (lambda m: m.inclusion(hidden=[1.0, 2.0, 3.0]),
         ["deltas", "--scenario", "intersection", "--reading", "variance", "--hidden", "1,2,3",
          "--no-csv"]),
        (lambda m: m.delta3(cells=[10, 10, 10]),
         ["delta3", "--scenario", "intersection", "--cells", "10,10,10"]),
        (lambda m: m.delta3(cells=[10, 10, 10, 10], gridding="tensor"),
         ["delta3", "--scenario", "intersection", "--cells", "10,10,10,10", "--gridding",
          "tensor"]),
        (lambda m: m.simulate(x0="7"),
         ["simulate", "--scenario", "intersection", "--x0", "7"]),
    ],
)
def test_relation_bad_input_has_the_cli_message(call, args):
    expected = cli_error(args)
    with pytest.raises(ValueError) as info:
        call(ss.load("intersection"))
    assert str(info.value) == expected
