"""Formal controller synthesis through contract-based probabilistic surrogates, from Python.

The pipeline of the ``surrogate`` command line as a library: load a model (a linear model
file, the intersection case study or a contract file), check it, synthesise a controller,
run its refined controller and simulate the closed loop, and call the relation checks of a
surrogate (the behavioural inclusion with its witness or counterexample, δ₁, δ₂ over an
array of states, δ₃). Results are NumPy arrays shaped like the grid; dicts are the command
line's ``--json`` objects (the same floats to the bit).

Example::

    import surrogate_synthesis as ss
    model = ss.load("carpark1d")
    result = model.synthesize(sweeps=60)
    print(result.p_robust, result.lower.shape)        # bound per initial state, (n_q, 401)
    u = result.controller().input([0.5], result.dfa_initial)

Errors of the input raise ``ValueError`` with the command line's one-line message; Ctrl-C
stops a long synthesis at the next sweep with ``KeyboardInterrupt``.
"""

from __future__ import annotations

from typing import Any, Callable, Dict, Optional

from ._surrogate import Controller, Model, Synthesis, __version__, load

__all__ = ["Controller", "Model", "Synthesis", "__version__", "load", "tqdm_progress"]


def tqdm_progress(**tqdm_kwargs: Any) -> Optional[Callable[[Dict[str, Any]], None]]:
    """A progress callback for ``Model.synthesize`` that drives a tqdm bar, or ``None``
    when tqdm is not installed.

    The bar counts sweeps (of every SCC of the automaton and both bounds) and shows the
    residual of the last sweep; ``callback.bar`` is the bar. Close it with
    ``callback.close()`` when done. A synthesis given no ``progress`` uses such a bar by
    itself when tqdm is installed (and closes it); ``progress=False`` turns it off.
    """
    try:
        from tqdm.auto import tqdm
    except ImportError:
        return None
    bar = tqdm(unit="sweep", **tqdm_kwargs)

    def callback(event: Dict[str, Any]) -> None:
        bar.update(1)
        bar.set_postfix(residual=f"{event['residual']:.2e}", bound=event["bound"], refresh=False)

    callback.close = bar.close  # type: ignore[attr-defined]
    callback.bar = bar  # type: ignore[attr-defined]
    return callback
