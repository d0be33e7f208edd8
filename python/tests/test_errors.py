"""Bad input raises ValueError with exactly the command line's one-line message."""

from __future__ import annotations

import pytest

import surrogate_synthesis as ss
from conftest import cli_error

BAD_FILE = """
format = 1
name = "bad"
[model]
kind = "linear"
A = [[0.9]]
B = [[0.5]]
state_space = [[10.0, -10.0]]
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


@pytest.mark.parametrize(
    "call, args",
    [
        (lambda: ss.load("nowhere"), ["synth", "--scenario", "nowhere"]),
        (lambda: ss.load("carpark1d").synthesize(threshold=1.5),
         ["synth", "--scenario", "carpark1d", "--threshold", "1.5"]),
        (lambda: ss.load("carpark1d").synthesize(delta="big"),
         ["synth", "--scenario", "carpark1d", "--delta", "big"]),
        (lambda: ss.load("carpark1d").synthesize(delta="const:1.5"),
         ["synth", "--scenario", "carpark1d", "--delta", "const:1.5"]),
        (lambda: ss.load("carpark1d").synthesize(initial="nearest"),
         ["synth", "--scenario", "carpark1d", "--initial", "nearest"]),
        (lambda: ss.load("carpark1d").synthesize(gridding="tensor"),
         ["synth", "--scenario", "carpark1d", "--gridding", "tensor"]),
        (lambda: ss.load("carpark1d").synthesize(cells=[10, 10]),
         ["synth", "--scenario", "carpark1d", "--cells", "10,10"]),
        (lambda: ss.load("carpark1d").synthesize(cells=[200]),
         ["synth", "--scenario", "carpark1d", "--cells", "200"]),
        (lambda: ss.load("carpark1d").synthesize(eps=-1.0),
         ["synth", "--scenario", "carpark1d", "--eps", "-1"]),
        (lambda: ss.load("carpark2d").synthesize(cells=[3000, 3000], memory_limit_gib=0.5),
         ["synth", "--scenario", "carpark2d", "--cells", "3000,3000", "--memory-limit-gib", "0.5"]),
        (lambda: ss.load("carpark1d").simulate(x0="7"),
         ["simulate", "--scenario", "carpark1d", "--x0", "7"]),
        (lambda: ss.load("carpark1d").simulate(controller="const:5"),
         ["simulate", "--scenario", "carpark1d", "--controller", "const:5"]),
        (lambda: ss.load("carpark1d").simulate(theta="uniform"),
         ["simulate", "--scenario", "carpark1d", "--theta", "uniform"]),
    ],
)
def test_value_error_has_the_cli_message(call, args):
    expected = cli_error(args)
    with pytest.raises(ValueError) as info:
        call()
    assert str(info.value) == expected


def test_bad_model_file_names_the_file_and_field(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text(BAD_FILE)
    expected = cli_error(["synth", "--model", str(path)])
    with pytest.raises(ValueError) as by_path:
        ss.load(path=str(path))
    assert str(by_path.value) == expected
    assert "state_space" in expected and str(path) in expected
    with pytest.raises(ValueError) as by_text:
        ss.load(text=BAD_FILE, origin=str(path))
    assert str(by_text.value) == expected


def test_missing_file_is_a_value_error(tmp_path):
    path = tmp_path / "absent.toml"
    expected = cli_error(["synth", "--model", str(path)])
    with pytest.raises(ValueError) as info:
        ss.load(path=str(path))
    assert str(info.value) == expected
