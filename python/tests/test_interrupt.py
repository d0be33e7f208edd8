"""Ctrl-C stops a long synthesis within a second; progress callbacks; the GIL is released."""

from __future__ import annotations

import signal
import threading
import time

import pytest

import surrogate_synthesis as ss

# A synthesis that would take far longer than the test: a fixed, huge sweep count.
LONG = dict(cells=[60, 60], sweeps=10_000_000)


def test_sigint_interrupts_a_long_synthesis_within_a_second():
    model = ss.load("carpark2d")
    started = threading.Event()
    seen = []

    def progress(event):
        seen.append(event["sweeps_total"])
        started.set()

    main = threading.get_ident()
    sent = []

    def interrupter():
        assert started.wait(120), "the synthesis never started sweeping"
        time.sleep(0.3)
        sent.append(time.monotonic())
        signal.pthread_kill(main, signal.SIGINT)

    t = threading.Thread(target=interrupter, daemon=True)
    t.start()
    with pytest.raises(KeyboardInterrupt):
        model.synthesize(progress=progress, **LONG)
    stopped = time.monotonic()
    t.join(5)
    assert sent, "the signal was not sent"
    print(f"stopped {stopped - sent[0]:.4f} s after SIGINT, after {seen[-1]} sweeps")
    assert stopped - sent[0] < 1.0, f"stopped {stopped - sent[0]:.3f} s after SIGINT"
    assert 0 < seen[-1] < LONG["sweeps"]
    # The interpreter is usable afterwards and a new run works.
    r = model.synthesize(cells=[60, 60], sweeps=3)
    assert r.sweeps == 3


def test_an_exception_in_the_progress_callback_stops_the_run():
    model = ss.load("carpark2d")
    calls = []

    def progress(event):
        calls.append(event)
        if len(calls) == 5:
            raise RuntimeError("enough")

    with pytest.raises(RuntimeError, match="enough"):
        model.synthesize(progress=progress, **LONG)
    assert len(calls) == 5
    assert set(calls[0]) == {"bound", "scc", "n_sccs", "sweep", "residual", "sweeps_total"}
    assert [c["sweeps_total"] for c in calls] == [1, 2, 3, 4, 5]


def test_progress_sees_every_sweep():
    events = []
    r = ss.load("carpark1d").synthesize(sweeps=25, progress=events.append)
    assert len(events) == r.summary["sweeps_this_run"]
    assert r.sweeps == 25 and len(events) >= 25


def test_the_gil_is_released_during_the_work():
    model = ss.load("carpark2d")
    box = {}

    def work():
        t = time.monotonic()
        box["r"] = model.synthesize(cells=[60, 60], sweeps=2000, progress=False)
        box["s"] = time.monotonic() - t

    t = threading.Thread(target=work)
    ticks = 0
    t.start()
    while t.is_alive():
        ticks += 1
        time.sleep(0.001)
    t.join()
    assert box["r"].sweeps == 2000
    # With the GIL held for the whole run this loop would not run at all meanwhile.
    assert box["s"] > 0.2, f"the run took only {box['s']:.3f} s: make it longer"
    assert ticks > 0.2 * box["s"] / 0.001 * 0.1, (ticks, box["s"])


def test_tqdm_bar_by_default_when_installed(capfd):
    """Without a callback the run drives a tqdm bar (tqdm is installed in the test venv by
    `cargo xtask python-test`); `progress=False` turns it off."""
    pytest.importorskip("tqdm")
    capfd.readouterr()
    r = ss.load("carpark1d").synthesize(sweeps=7)
    err = capfd.readouterr().err
    assert "sweep" in err, err
    assert r.sweeps == 7
    ss.load("carpark1d").synthesize(sweeps=7, progress=False)
    assert "sweep" not in capfd.readouterr().err


def test_tqdm_progress_callback_counts_sweeps():
    pytest.importorskip("tqdm")
    import io

    out = io.StringIO()
    cb = ss.tqdm_progress(file=out)
    assert cb is not None
    r = ss.load("carpark1d").synthesize(sweeps=9, progress=cb)
    cb.close()
    # The bar counted every sweep of the run.
    assert cb.bar.n == r.summary["sweeps_this_run"] >= 9
    assert "sweep" in out.getvalue()
