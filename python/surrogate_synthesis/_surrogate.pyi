"""Type stubs of the native module (PyO3)."""

from typing import Any, Callable, Dict, List, Optional, Sequence

import numpy as np
import numpy.typing as npt

__version__: str

def load(
    scenario: Optional[str] = None,
    *,
    path: Optional[str] = None,
    text: Optional[str] = None,
    origin: Optional[str] = None,
) -> Model:
    """Loads exactly one of a named scenario (``intersection``, ``carpark1d``,
    ``carpark2d``, ``carpark2d-36``, ``package-delivery``), a model or contract file
    (``path``) or the TOML text of one (``text``; ``origin`` names it in messages)."""

class Model:
    """A loaded model."""

    @property
    def kind(self) -> str:
        """``linear``, ``intersection`` or ``contract``."""
    @property
    def name(self) -> str: ...
    @property
    def origin(self) -> str: ...
    def check(
        self,
        *,
        cells: Optional[Sequence[int]] = None,
        gridding: Optional[str] = None,
        eps: Optional[float] = None,
        memory_limit_gib: float = 8.0,
    ) -> Dict[str, Any]:
        """``surrogate check --json``: grid, memory estimate, DFA, labels, relation and
        ``problems`` (non-empty where the command line exits with code 2)."""
    def synthesize(
        self,
        *,
        cells: Optional[Sequence[int]] = None,
        gridding: Optional[str] = None,
        eps: Optional[float] = None,
        delta: Optional[str] = None,
        initial: Optional[str] = None,
        refinement: Optional[str] = None,
        label_reach: Optional[str] = None,
        first_letter: Optional[str] = None,
        sweeps: Optional[int] = None,
        threshold: Optional[float] = None,
        max_sweeps: Optional[int] = None,
        upper_bound: bool = False,
        memory_limit_gib: float = 8.0,
        ignore_quirks: bool = False,
        progress: Optional[Callable[[Dict[str, Any]], Any]] = None,
    ) -> Synthesis:
        """``surrogate synth`` on a linear model file, with its overrides. ``progress`` is
        called after every sweep with ``{bound, scc, n_sccs, sweep, residual,
        sweeps_total}``; an exception it raises (or a signal such as Ctrl-C) stops the run
        at the next sweep and is re-raised. The GIL is released during the work."""
    def synthesize_intersection(
        self,
        *,
        cells: Optional[Sequence[int]] = None,
        gridding: Optional[str] = None,
        eps: Optional[float] = None,
        delta: Optional[str] = None,
        initial: Optional[str] = None,
        reading: Optional[str] = None,
        labels: Optional[str] = None,
        refinement: Optional[str] = None,
        label_reach: Optional[str] = None,
        first_letter: Optional[str] = None,
        sweeps: Optional[int] = None,
        threshold: Optional[float] = None,
        max_sweeps: Optional[int] = None,
        upper_bound: bool = False,
        memory_limit_gib: float = 8.0,
        progress: Optional[Callable[[Dict[str, Any]], Any]] = None,
    ) -> Synthesis:
        """``surrogate synth --scenario intersection`` (or a file of its template): the
        summary and the arrays over (v_A, s_A, v_S, s_S); no controller object (use the
        command line's ``--save`` and ``simulate --controller policy:DIR``)."""
    def simulate(
        self,
        *,
        x0: Optional[str] = None,
        controller: Optional[str] = None,
        runs: Optional[int] = None,
        seed: Optional[int] = None,
        theta: str = "nominal",
        horizon: Optional[int] = None,
        cells: Optional[Sequence[int]] = None,
        gridding: Optional[str] = None,
        sweeps: Optional[int] = None,
        memory_limit_gib: float = 8.0,
        refinement: Optional[str] = None,
    ) -> Dict[str, Any]:
        """``surrogate simulate --json`` on a linear model file (``controller``: ``synth``,
        ``const:u1,…`` or ``policy:DIR``; ``x0``: index, name, coordinates ``x1,x2,…`` or
        ``all``)."""

class Synthesis:
    """The outcome of a synthesis. ``policy_at``, ``value_at``, ``controller`` and
    ``simulate`` exist for linear model files (``ValueError`` for the intersection)."""

    @property
    def summary(self) -> Dict[str, Any]:
        """The command line's ``synth --json`` object."""
    @property
    def lower(self) -> npt.NDArray[np.float64]:
        """Lower bound per DFA state, shape ``(n_dfa_states, *cells)``, read-only."""
    @property
    def upper(self) -> Optional[npt.NDArray[np.float64]]:
        """Upper bound like ``lower`` (``upper_bound=True``), else ``None``."""
    @property
    def policy(self) -> npt.NDArray[np.int64]:
        """Index into ``inputs`` per DFA state and cell (-1: no table), read-only."""
    @property
    def inputs(self) -> npt.NDArray[np.float64]:
        """The gridded inputs, shape ``(n_inputs, input_dim)``."""
    @property
    def cells(self) -> List[int]: ...
    @property
    def n_dfa_states(self) -> int: ...
    @property
    def dfa_initial(self) -> int: ...
    @property
    def delta(self) -> Any:
        """The δ of every backup (model files, a float) or the δ choice (the intersection,
        ``computed``/``none``/``const:X``; its range is ``summary["delta_range"]``)."""
    @property
    def delta_parts(self) -> Optional[Dict[str, Any]]:
        """The gridding relation (model files) or δ₁, δ₂, δ₃ (the intersection)."""
    @property
    def sweeps(self) -> int: ...
    @property
    def stop_reason(self) -> str:
        """``converged``, ``iteration-cap`` or ``sweep-count``."""
    @property
    def residual(self) -> float: ...
    @property
    def guarantee(self) -> bool: ...
    @property
    def p_robust(self) -> List[Optional[float]]:
        """The bound at every initial state of the file (under the ``initial`` rule)."""
    @property
    def first_input(self) -> List[Optional[List[float]]]: ...
    def centres(self, axis: int) -> List[float]:
        """The cell centres of the grid on ``axis``."""
    def policy_at(self, x: Sequence[float], q: Optional[int] = None) -> Optional[List[float]]:
        """The policy as a function: the input at the cell containing ``x`` in DFA state
        ``q`` (default: the initial state)."""
    def value_at(self, x0: Sequence[float], rule: Optional[str] = None) -> Optional[float]:
        """The lower bound at a concrete state (``containing`` or ``best-in-eps``)."""
    def controller(self) -> Controller:
        """The refined controller of the run."""
    def simulate(
        self,
        *,
        x0: Optional[str] = None,
        runs: Optional[int] = None,
        seed: Optional[int] = None,
        horizon: Optional[int] = None,
        theta: str = "nominal",
        trajectories: int = 0,
    ) -> Dict[str, Any]:
        """The closed-loop Monte Carlo of this controller (``simulate --controller
        synth``), with ``trajectories`` recorded episodes: dicts of ``states`` and
        ``outputs`` (arrays ``(steps + 1, dim)``) and ``outcome``."""

class Controller:
    """The refined controller."""

    @property
    def coupled(self) -> bool: ...
    def input(self, x: Sequence[float], q: int) -> Optional[List[float]]:
        """The policy's input at the cell containing ``x`` in DFA state ``q``."""
    def reset(self, x: Sequence[float], y: Optional[Sequence[float]] = None) -> None:
        """Starts an episode at ``x``."""
    def step(self, x: Sequence[float], y: Optional[Sequence[float]] = None) -> List[float]:
        """The input at ``x`` in the running episode (updates the memory)."""
