"""Contract files from Python: synthesis, controller, Monte Carlo and the relation checks,
the command line's numbers to the bit."""

from __future__ import annotations

import numpy as np
import pytest

import surrogate_synthesis as ss
from conftest import ROOT, cli_error, cli_json
from test_synthesis import same_bits

PATH = ROOT / "crates" / "scenarios" / "data" / "car-following.toml"
CELLS = [120, 320]
CELLS_ARG = ["--cells", "120,320"]


@pytest.fixture(scope="module")
def model():
    return ss.load(path=str(PATH))


@pytest.fixture(scope="module")
def result(model):
    return model.synthesize(cells=CELLS, progress=False)


def test_contract_synthesis_matches_the_cli_to_the_bit(result):
    cli = cli_json(["synth", "--model", str(PATH), *CELLS_ARG])
    same_bits(result.summary, cli)
    assert result.summary["kind"] == "contract"
    assert result.p_robust == cli["p_robust"]
    assert result.delta_parts == cli["delta_parts"]
    assert result.sweeps == cli["sweeps"] and result.stop_reason == cli["stop_reason"]


def test_contract_arrays_have_the_proxy_grid_shape(result):
    n_q = result.n_dfa_states
    assert result.cells == CELLS
    assert result.lower.shape == (n_q, *CELLS) and result.lower.dtype == np.float64
    assert result.policy.shape == (n_q, *CELLS) and result.policy.dtype == np.int64
    assert np.all((result.lower >= 0.0) & (result.lower <= 1.0))
    # The bound at the initial state is a value of the array near its proxy point.
    s = result.summary["initial_states"][0]
    assert s["p_robust"] is not None and 0.0 < s["p_robust"] <= 1.0
    assert result.lower[s["dfa_state"]].max() >= s["p_robust"]


def test_contract_controller(result):
    q0 = result.dfa_initial
    c0, c1 = result.centres(0), result.centres(1)
    ctrl = result.controller()
    for i, j in ((0, 0), (60, 160), (119, 319)):
        u = result.policy_at([c0[i], c1[j]], q0)
        k = result.policy[q0, i, j]
        assert u == (list(result.inputs[k]) if k >= 0 else None)
        assert ctrl.input([c0[i], c1[j]], q0) == u
    # The controller runs on the concrete state of A × E (agent, then environment).
    s = result.summary["initial_states"][0]
    x0 = s["x0"]
    assert len(x0) == 6
    ctrl.reset(x0)
    assert ctrl.step(x0) == s["first_input"]
    with pytest.raises(ValueError, match="x: expected 6 coordinates"):
        ctrl.reset([0.0, 1.0])
    with pytest.raises(ValueError, match="y: expected .* output coordinates, got 99"):
        ctrl.step(x0, y=[0.0] * 99)


def test_contract_simulate_matches_the_cli(model, result):
    args = ["simulate", "--model", str(PATH), *CELLS_ARG, "--runs", "300", "--seed", "5"]
    cli = cli_json(args)
    same_bits(model.simulate(cells=CELLS, runs=300, seed=5), cli)
    mc = result.simulate(runs=300, seed=5, trajectories=3)
    rows = mc["initial_states"]
    trajs = [r.pop("trajectories") for r in rows]
    same_bits(mc, cli)
    row = rows[0]
    assert row["success"] + row["failure"] + row["discarded"] == 300
    assert row["p_robust"] == result.p_robust[0]
    lo, hi = row["ci95_bounded"]
    assert 0.0 <= lo <= hi <= 1.0
    assert len(trajs[0]) == 3
    for t in trajs[0]:
        assert t["states"].dtype == np.float64 and t["states"].shape[1] == 6
        assert list(t["states"][0]) == row["x0"]
        assert t["outcome"] in {"satisfied", "violated", "discarded", "horizon-reached"}


def test_contract_relation_checks_match_check(model):
    cli = cli_json(["check", "--model", str(PATH)], allow_exit_2=True)
    inc = model.inclusion()
    same_bits(inc, cli["inclusion"])
    assert inc["holds"] is True and inc["witness"] == ["v_L"]
    d1 = model.delta1()
    assert [r["delta1"] for r in d1] == cli["delta1_per_input"]
    assert all(len(r["u"]) == 1 for r in d1)
    d3 = model.delta3()
    for key in ("delta3", "r", "route", "verified"):
        assert d3[key] == cli["delta3"][key], key
    assert d3["cells"] == cli["cells"]


def test_contract_delta2_over_a_grid_of_states(model):
    cli = cli_json(["check", "--model", str(PATH)], allow_exit_2=True)
    v = np.linspace(10.0, 16.0, 7)
    g = np.linspace(5.0, 45.0, 9)
    states = np.stack(np.meshgrid(v, g, indexing="ij"), axis=-1)  # (7, 9, 2)
    d2 = model.delta2(states)
    assert d2.shape == (7, 9) and d2.dtype == np.float64
    assert np.all(d2 >= 0.0) and d2.max() <= cli["delta2_max"]
    # One state at a time gives the same numbers (NumPy in, NumPy out, no reordering).
    assert model.delta2(states[3, 4]).shape == ()
    assert float(model.delta2(states[3, 4])) == d2[3, 4]
    with pytest.raises(ValueError, match=r"states: expected an array of shape \(\.\.\., 2\)"):
        model.delta2(np.zeros((3, 4)))
    # Non-finite states and inputs are refused (they used to panic across the FFI).
    bad = states[3, 4].copy()
    bad[1] = np.nan
    with pytest.raises(ValueError, match="states: NaN at flat index 1 is not a finite number"):
        model.delta2(bad)
    with pytest.raises(ValueError, match=r"u\[0\]: inf is not a finite number"):
        model.delta2(states[3, 4], u=[float("inf")])
    # A norm that is not a bound for this Σ still computes, with a warning.
    with pytest.warns(UserWarning, match="NOT A GUARANTEE"):
        model.delta2(states[3, 4], delta2_norm="appendix")


def test_failed_inclusion_returns_the_counterexample(tmp_path):
    text = PATH.read_text().replace("box = [[12.85, 13.15]]", "box = [[12.95, 13.05]]")
    path = tmp_path / "narrow.toml"
    path.write_text(text)
    model = ss.load(path=str(path))
    inc = model.inclusion()
    assert inc["holds"] is False
    cx = inc["counterexample"]
    assert cx["condition"] and cx["message"].startswith("the behavioural inclusion")
    cli = cli_json(["check", "--model", str(path)], allow_exit_2=True)
    same_bits(inc, cli["inclusion"])
    # Synthesis refuses the file with the command line's one-line message.
    expected = cli_error(["synth", "--model", str(path), *CELLS_ARG])
    with pytest.raises(ValueError) as info:
        model.synthesize(cells=CELLS, progress=False)
    assert str(info.value) == expected


@pytest.mark.parametrize(
    "call, args",
    [
        (lambda m: m.simulate(x0="9", runs=10),
         ["simulate", "--model", str(PATH), "--x0", "9", "--runs", "10"]),
        (lambda m: m.simulate(theta="sometimes", runs=10),
         ["simulate", "--model", str(PATH), "--theta", "sometimes", "--runs", "10"]),
        (lambda m: m.synthesize(cells=[60]),
         ["synth", "--model", str(PATH), "--cells", "60"]),
        (lambda m: m.synthesize(ignore_quirks=True),
         ["synth", "--model", str(PATH), "--ignore-quirks"]),
    ],
)
def test_contract_bad_input_has_the_cli_message(model, call, args):
    expected = cli_error(args)
    with pytest.raises(ValueError) as info:
        call(model)
    assert str(info.value) == expected
