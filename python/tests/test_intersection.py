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
    return ss.load("intersection").synthesize_intersection(cells=CELLS, eps=1.0)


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
        small.controller()
    with pytest.raises(ValueError, match=r"is a linear model; use synthesize\(\)"):
        ss.load("carpark1d").synthesize_intersection()


def test_intersection_bad_cells_has_the_cli_message():
    expected = cli_error(["synth", "--scenario", "intersection", "--cells", "5,6,5"])
    with pytest.raises(ValueError) as info:
        ss.load("intersection").synthesize_intersection(cells=[5, 6, 5])
    assert str(info.value) == expected
