"""Shared helpers: the release `surrogate` binary whose `--json` the package must match."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path
from typing import Any, List, Tuple

import pytest

ROOT = Path(__file__).resolve().parents[2]


def surrogate_bin() -> Path:
    """`SURROGATE_BIN` (set by `cargo xtask python-test`), else the workspace's release build."""
    given = os.environ.get("SURROGATE_BIN")
    path = Path(given) if given else ROOT / "target" / "release" / "surrogate"
    if not path.exists():
        raise RuntimeError(
            f"the surrogate binary {path} does not exist: run `cargo build --release -p surrogate` "
            "or set SURROGATE_BIN (cargo xtask python-test does both)"
        )
    return path


def run_cli(args: List[str]) -> Tuple[int, str, str]:
    """Runs the command line; returns (exit code, stdout, stderr)."""
    out = subprocess.run(
        [str(surrogate_bin()), *args],
        capture_output=True,
        text=True,
        env={**os.environ, "OPENBLAS_NUM_THREADS": "1"},
        check=False,
    )
    return out.returncode, out.stdout, out.stderr


def cli_json(args: List[str], allow_exit_2: bool = False) -> Any:
    """The command line's `--json` object, parsed with `json` (as the package parses its own)."""
    code, stdout, stderr = run_cli([*args, "--json"])
    assert code == 0 or (allow_exit_2 and code == 2), f"{args}: exit {code}: {stderr}"
    return json.loads(stdout)


def cli_error(args: List[str]) -> str:
    """The command line's one-line error for bad input (exit code 2), without the prefix."""
    code, _stdout, stderr = run_cli([*args, "--json"])
    assert code == 2, f"{args}: expected exit code 2, got {code}: {stderr}"
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    prefix = "surrogate: error: "
    assert lines[0].startswith(prefix), lines[0]
    return lines[0][len(prefix):]


@pytest.fixture(scope="session")
def cli():
    return cli_json
