"""Type stubs of the native module (PyO3)."""

from typing import Any, Callable, Dict, List, Optional, Sequence, Union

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
        progress: Union[None, bool, Callable[[Dict[str, Any]], Any]] = None,
    ) -> Synthesis:
        """``surrogate synth`` on a linear model file or a contract file, with its
        overrides. ``progress`` is called after every sweep with ``{bound, scc, n_sccs,
        sweep, residual, sweeps_total}``; an exception it raises (or a signal such as
        Ctrl-C) stops the run at the next sweep and is re-raised. Without ``progress`` a
        tqdm bar shows the sweeps when tqdm is installed; ``progress=False`` shows nothing.
        The GIL is released during the work."""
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
        progress: Union[None, bool, Callable[[Dict[str, Any]], Any]] = None,
    ) -> Synthesis:
        """``surrogate synth --scenario intersection`` (or a file of its template): the
        summary, the arrays over (v_A, s_A, v_S, s_S), the refined controller of the 9-D
        closed loop (``controller()``) and its Monte Carlo (``simulate()``, the command
        line's ``simulate --controller policy:DIR`` on the folder ``--save`` writes)."""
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
        reading: Optional[str] = None,
        discard: Optional[str] = None,
    ) -> Dict[str, Any]:
        """``surrogate simulate --json``. A linear model file: ``controller`` ``synth``,
        ``const:u1,…`` or ``policy:DIR``; ``x0`` an index, a name, coordinates
        ``x1,x2,…`` or ``all``. A contract file: the object with ``initial_states`` (one
        entry per selected initial state, default all). The intersection: ``const:U`` (the
        default ``const:0``) or ``policy:DIR``, with ``reading`` and ``discard``."""
    def inclusion(
        self, *, hidden: Optional[Sequence[float]] = None, reading: Optional[str] = None
    ) -> Dict[str, Any]:
        """The behavioural inclusion ``S(N) ⊒ E`` (Definition 3): ``holds``, with
        ``witness``, ``witness_enclosure``, ``hidden`` and ``proved`` when it holds, else
        ``counterexample`` (condition, state, observation, θ, detail, ``refuted``). A
        contract file gives ``check --json``'s ``inclusion``; the intersection the ``bi_*``
        keys of ``surrogate deltas --json`` (``hidden``: ``[βlo, βhi, Ψlo, Ψhi]``)."""
    def delta1(self, *, reading: Optional[str] = None) -> List[Dict[str, Any]]:
        """δ₁ (Proposition 1) per gridded input: ``{u, delta1}`` (the intersection adds
        ``xi_mean``)."""
    def deltas(
        self,
        *,
        reading: Optional[str] = None,
        delta2_norm: Optional[str] = None,
        grid: Optional[int] = None,
        hidden: Optional[Sequence[float]] = None,
    ) -> Dict[str, Any]:
        """``surrogate deltas --json`` of the intersection (no CSV written)."""
    def delta2(
        self,
        states: npt.NDArray[np.float64],
        *,
        u: Optional[Sequence[float]] = None,
        delta2_norm: Optional[str] = None,
        hidden: Optional[Sequence[float]] = None,
        reading: Optional[str] = None,
    ) -> npt.NDArray[np.float64]:
        """Theorem 2's δ₂ at every proxy state of ``states`` (a float64 array of shape
        ``(..., n)``), under the input ``u`` (default 0): an array of shape ``(...)``.
        Non-finite values raise ``ValueError``; a norm that is not a bound for the noise
        covariance warns (``UserWarning``, NOT A GUARANTEE)."""
    def delta3(
        self,
        *,
        cells: Optional[Sequence[int]] = None,
        gridding: Optional[str] = None,
        eps: Optional[float] = None,
        route: Optional[str] = None,
        reading: Optional[str] = None,
    ) -> Dict[str, Any]:
        """The gridding relation's (ε, δ₃): ``surrogate delta3 --json`` of the
        intersection, or a contract file's relation on its grid (``delta3``, ``r``,
        ``lambda``, ``D``, ``G``, ``verified``, ``route``, …)."""

class Synthesis:
    """The outcome of a synthesis. ``value_at`` exists for linear model files only
    (``ValueError`` otherwise); ``policy_at``, ``controller`` and ``simulate`` for every
    kind."""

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
        """The refined controller of the run (of ``A × E`` for a contract file or the
        intersection)."""
    def simulate(
        self,
        *,
        x0: Optional[str] = None,
        runs: Optional[int] = None,
        seed: Optional[int] = None,
        horizon: Optional[int] = None,
        theta: str = "nominal",
        trajectories: int = 0,
        discard: Optional[str] = None,
    ) -> Dict[str, Any]:
        """The closed-loop Monte Carlo of this controller (``simulate --controller
        synth``; the intersection: ``simulate --controller policy:DIR`` on the saved
        run), with ``trajectories`` recorded episodes: dicts of ``states`` and
        ``outputs`` (arrays ``(steps + 1, dim)``) and ``outcome`` (a contract file: in
        each entry of ``initial_states``)."""

class Controller:
    """The refined controller."""

    @property
    def coupled(self) -> bool: ...
    def input(self, x: Sequence[float], q: int) -> Optional[List[float]]:
        """The policy's input at the cell containing ``x`` (a point of the grid: the proxy
        state for a contract file or the intersection) in DFA state ``q``."""
    def reset(self, x: Sequence[float], y: Optional[Sequence[float]] = None) -> None:
        """Starts an episode at ``x`` (the concrete state of ``A × E`` for a contract file
        or the intersection; ``y`` defaults to its output)."""
    def step(self, x: Sequence[float], y: Optional[Sequence[float]] = None) -> List[float]:
        """The input at ``x`` in the running episode (updates the memory)."""
