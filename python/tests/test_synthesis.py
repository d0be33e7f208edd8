"""The package's numbers are the command line's, to the bit; arrays have the grid's shape."""

from __future__ import annotations

import math

import numpy as np
import pytest

import surrogate_synthesis as ss
from conftest import ROOT, cli_json

# Keys that measure the process, not results: times, and the resident set the memory check
# reads (the CLI's process and the interpreter's differ).
TIMES = {
    "wall_s",
    "build_s",
    "relation_s",
    "synth_s",
    "memory_resident_bytes",
    "memory_peak_estimate_bytes",
}

RAIL = """
format = 1
name = "rail"
[model]
kind = "linear"
A = [[0.9]]
B = [[0.5]]
state_space = [[-10.0, 10.0]]
input_space = [[-1.0, 1.0]]
[model.noise]
std_devs = [0.5]
[regions]
goal = [[4.0, 6.0]]
[spec]
formula = "F goal"
[abstraction]
cells = [200]
inputs_per_axis = [3]
[relation]
epsilon = 0.1
delta = "computed"
[[initial_states]]
name = "start"
state = [0.0]
"""


def same_bits(a, b, path="$"):
    """Exact equality of two JSON trees (floats by their bits, NaN equal to NaN)."""
    if isinstance(a, float) and isinstance(b, float):
        assert a == b or (math.isnan(a) and math.isnan(b)), f"{path}: {a!r} != {b!r}"
        assert math.copysign(1.0, a) == math.copysign(1.0, b), f"{path}: sign of zero"
    elif isinstance(a, dict) and isinstance(b, dict):
        assert set(a) == set(b), f"{path}: keys {sorted(set(a) ^ set(b))}"
        for k in a:
            if k not in TIMES:
                same_bits(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, list) and isinstance(b, list):
        assert len(a) == len(b), f"{path}: lengths {len(a)} != {len(b)}"
        for i, (x, y) in enumerate(zip(a, b)):
            same_bits(x, y, f"{path}[{i}]")
    else:
        assert type(a) is type(b) and a == b, f"{path}: {a!r} != {b!r}"


@pytest.fixture(scope="module")
def carpark1d():
    model = ss.load("carpark1d")
    return model, model.synthesize()


def test_carpark1d_defaults_match_the_cli_to_the_bit(carpark1d):
    _model, r = carpark1d
    cli = cli_json(["synth", "--scenario", "carpark1d"])
    same_bits(r.summary, cli)
    assert r.p_robust == cli["p_robust"]
    assert r.delta == cli["delta"] and r.sweeps == cli["sweeps"]
    assert r.stop_reason == cli["stop_reason"] and r.residual == cli["residual"]
    assert r.first_input == cli["first_input"]
    assert r.guarantee == cli["guarantee"]


def test_carpark2d_overrides_and_upper_bound_match_the_cli():
    model = ss.load("carpark2d")
    r = model.synthesize(cells=[40, 36], gridding="compatible", eps=1.5, threshold=1e-4,
                         upper_bound=True, initial="containing")
    cli = cli_json(["synth", "--scenario", "carpark2d", "--cells", "40,36", "--gridding",
                    "compatible", "--eps", "1.5", "--threshold", "0.0001", "--upper-bound",
                    "--initial", "containing"])
    same_bits(r.summary, cli)
    assert r.cells == [40, 36]
    assert r.upper is not None and r.upper.shape == r.lower.shape == (r.n_dfa_states, 40, 36)
    assert np.all(r.lower <= r.upper)
    assert r.summary["p_upper"] == cli["p_upper"]


def test_model_file_by_path_and_by_text_match_the_cli(tmp_path):
    path = tmp_path / "rail.toml"
    path.write_text(RAIL)
    by_path = ss.load(path=str(path)).synthesize(sweeps=40)
    by_text = ss.load(text=RAIL, origin=str(path)).synthesize(sweeps=40)
    cli = cli_json(["synth", "--model", str(path), "--sweeps", "40"])
    same_bits(by_path.summary, cli)
    same_bits(by_text.summary, cli)
    assert by_path.stop_reason == "sweep-count" and by_path.sweeps == 40


def test_arrays_have_the_grid_shape_and_dtype(carpark1d):
    _model, r = carpark1d
    n_q = r.n_dfa_states
    assert r.lower.shape == (n_q, 401) and r.lower.dtype == np.float64
    assert r.policy.shape == (n_q, 401) and r.policy.dtype == np.int64
    assert r.inputs.shape == (7, 1) and r.inputs.dtype == np.float64
    assert r.upper is None
    assert np.all((r.lower >= 0.0) & (r.lower <= 1.0))
    assert not r.lower.flags.writeable
    assert r.lower is r.lower  # built once, no copy per access
    # The initial DFA state has a table on every cell; entries index the inputs.
    q0 = r.dfa_initial
    table = r.policy[q0]
    assert np.all((table >= 0) & (table < len(r.inputs)))
    assert len(r.centres(0)) == 401


def test_policy_callable_agrees_with_the_policy_array(carpark1d):
    _model, r = carpark1d
    q0 = r.dfa_initial
    centres = r.centres(0)
    ctrl = r.controller()
    for i in (0, 57, 200, 333, 400):
        u = r.policy_at([centres[i]], q0)
        assert u == list(r.inputs[r.policy[q0, i]])
        assert ctrl.input([centres[i]], q0) == u
    assert r.policy_at([123.0], q0) is None  # outside the state space
    with pytest.raises(ValueError, match="q: DFA state 99 does not exist"):
        r.policy_at([0.0], 99)


def test_value_at_reproduces_the_initial_bounds(carpark1d):
    model, r = carpark1d
    cli = cli_json(["synth", "--scenario", "carpark1d"])
    for s, contain, best in zip(cli["initial_states"], cli["p_robust_by_initial"]["containing"],
                                cli["p_robust_by_initial"]["best-in-eps"]):
        assert r.value_at(s["x0"], "containing") == contain
        assert r.value_at(s["x0"], "best-in-eps") == best
        assert r.value_at(s["x0"]) == s["p_robust"]


def test_stateful_controller_starts_with_the_first_input(carpark1d):
    _model, r = carpark1d
    ctrl = r.controller()
    with pytest.raises(ValueError, match="reset"):
        ctrl.step([0.0])
    x0 = [-4.0]
    ctrl.reset(x0)
    assert ctrl.step(x0) == r.first_input[0]


def test_check_matches_the_cli():
    report = ss.load("carpark2d").check(cells=[50, 50])
    cli = cli_json(["check", "--scenario", "carpark2d", "--cells", "50,50"], allow_exit_2=True)
    same_bits(report, cli)
    assert "problems" in report


def test_simulate_matches_the_cli(carpark1d):
    model, r = carpark1d
    args = ["simulate", "--scenario", "carpark1d", "--runs", "300", "--seed", "7", "--x0", "2"]
    cli = cli_json(args)
    same_bits(model.simulate(runs=300, seed=7, x0="2"), cli)
    # The synthesis object's Monte Carlo is the same closed loop (same default synthesis).
    mc = r.simulate(runs=300, seed=7, x0="2", trajectories=4)
    trajs = mc.pop("trajectories")
    same_bits(mc, cli)
    assert len(trajs) == 4
    for t in trajs:
        assert t["states"].dtype == np.float64 and t["states"].ndim == 2
        assert t["states"].shape[1] == 1 and t["states"][0, 0] == 2.0
        assert t["outcome"] in {"satisfied", "violated", "discarded", "horizon-reached"}
    for key in ("p_empirical", "ci95", "p_bounded", "ci95_bounded"):
        assert key in mc
    lo, hi = mc["ci95_bounded"]
    assert lo <= mc["p_bounded"] <= hi
    assert mc["success"] + mc["failure"] + mc["discarded"] == mc["runs"] == 300


def test_simulate_all_initial_states():
    model = ss.load("carpark1d")
    cli = cli_json(["simulate", "--scenario", "carpark1d", "--runs", "50", "--x0", "all",
                    "--controller", "const:0.5"])
    same_bits(model.simulate(runs=50, x0="all", controller="const:0.5"), cli)


def test_carpark_example_runs():
    import runpy

    ns = runpy.run_path(str(ROOT / "python" / "examples" / "carpark.py"), run_name="example")
    cli = cli_json(["synth", "--scenario", "carpark1d", "--sweeps", "60"])
    assert ns["result"].p_robust == cli["p_robust"]


def test_contract_check_matches_the_cli():
    path = ROOT / "crates" / "scenarios" / "data" / "car-following.toml"
    model = ss.load(path=str(path))
    assert model.kind == "contract"
    report = model.check()
    cli = cli_json(["check", "--model", str(path)], allow_exit_2=True)
    same_bits(report, cli)
    # The relation checks of the contract: the behavioural inclusion, δ₁, δ₂ and δ₃.
    for key in ("bi_holds", "delta1_max", "delta2_max", "delta3"):
        assert key in report
