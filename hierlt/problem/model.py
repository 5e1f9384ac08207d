"""The typed, frozen data model of a problem file (the one place defaults live).

Every option section is a frozen dataclass whose field defaults are the file's
defaults: the reader (:mod:`hierlt.problem.reader`) takes both the defaults and
the allowed keys from :func:`dataclasses.fields`, and a test checks the table
in ``docs/problem-format.md`` against them. A field whose file key differs from
its name says so in its ``metadata["key"]`` (a dotted path inside the section).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from ..errors import InputError

if TYPE_CHECKING:
    from ..dynamics import Dynamics

#: Largest ``synthesis.lookahead``: each step's reach boxes are tested against this
#: many valid sets at most.
MAX_LOOKAHEAD = 16

__all__ = [
    "Cell",
    "StateVar",
    "Workspace",
    "Spec",
    "RoutingConfig",
    "SynthesisConfig",
    "SimulationConfig",
    "Problem",
    "STAGE_SECTIONS",
    "OPTION_SECTIONS",
    "file_key",
    "file_keys",
    "build_dynamics",
]

Cell = tuple[int, ...]

#: Problem sections each stage depends on; their hashes decide staleness.
STAGE_SECTIONS: dict[str, tuple[str, ...]] = {
    "plan": ("workspace", "spec", "routing"),
    "route": ("workspace", "spec", "routing"),
    "synth": ("state", "input", "disturbance", "dynamics", "tau", "workspace", "synthesis"),
    "sim": ("state", "input", "disturbance", "dynamics", "tau", "workspace", "synthesis",
            "simulation", "spec"),
}


def file_key(f: dataclasses.Field) -> str:
    """The file key of a dataclass field: ``metadata["key"]`` or its name ("": not in the file)."""
    return f.metadata.get("key", f.name) or ""


def file_keys(cls: type) -> tuple[str, ...]:
    """The keys a section accepts, in field order: the first part of every field's file key."""
    keys: dict[str, None] = {}
    for f in dataclasses.fields(cls):
        key = file_key(f)
        if key:
            keys[key.split(".")[0]] = None
    return tuple(keys)


@dataclass(frozen=True)
class StateVar:
    """One state variable: its name, range, and whether it is periodic (an angle)."""

    name: str
    lo: float
    hi: float
    periodic: bool = False

    @property
    def period(self) -> float:
        """Length of the range, the period of a periodic variable."""
        return self.hi - self.lo


@dataclass(frozen=True)
class Workspace:
    """The uniform partition P of the workspace dimensions.

    Attributes
    ----------
    dims : tuple of str
        State variables the partition lives on.
    axes : tuple of int
        Their indices in the state vector.
    cells : tuple of int
        Number of cells per dimension.
    lower, upper : tuple of float
        Bounds of the workspace along ``dims``.
    obstacles : frozenset of Cell
        Obstacle cells (integer index tuples).
    regions : tuple of (str, Cell)
        Regions of interest in file order, each with its *anchor*: its cell, or
        for a region of several cells its smallest cell (lexicographic).
    areas : tuple of (str, frozenset of Cell)
        The cells of each region, in the order of ``regions`` (one cell, or a
        facet-connected set; regions do not share cells).
    """

    #: The file keys of the ``workspace`` section (its fields are derived from them).
    KEYS = ("dims", "cells", "map", "obstacles", "regions")

    dims: tuple[str, ...]
    axes: tuple[int, ...]
    cells: tuple[int, ...]
    lower: tuple[float, ...]
    upper: tuple[float, ...]
    obstacles: frozenset[Cell]
    regions: tuple[tuple[str, Cell], ...]
    areas: tuple[tuple[str, frozenset[Cell]], ...]

    @property
    def cell_size(self) -> np.ndarray:
        """Edge lengths of one cell, shape (len(dims),)."""
        return (np.array(self.upper) - np.array(self.lower)) / np.array(self.cells)

    @property
    def obstacle_count(self) -> int:
        """Number of obstacle cells."""
        return len(self.obstacles)

    @property
    def region_cells(self) -> dict[str, Cell]:
        """Region name -> its anchor cell (its only cell for a one-cell region)."""
        return dict(self.regions)

    @property
    def region_areas(self) -> dict[str, frozenset[Cell]]:
        """Region name -> its cells."""
        return dict(self.areas)

    def region_of(self, cell: Sequence[int]) -> str | None:
        """The name of the region whose cells hold ``cell``, or None."""
        c = tuple(int(i) for i in cell)
        return next((name for name, cells in self.areas if c in cells), None)

    @property
    def region_names(self) -> tuple[str, ...]:
        return tuple(name for name, _ in self.regions)

    def cell_box(self, cell: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
        """Bounds of one cell, two arrays of shape (len(dims),)."""
        lo = np.array(self.lower) + np.asarray(cell) * self.cell_size
        return lo, lo + self.cell_size

    def cell_of(self, points: np.ndarray) -> np.ndarray:
        """Cell indices of points, shape (N, len(dims)) -> (N, len(dims)) int.

        Points on a shared facet go to the upper cell; points outside the
        workspace get indices outside ``[0, cells)``.
        """
        idx = np.floor((np.asarray(points) - np.array(self.lower)) / self.cell_size)
        return idx.astype(np.int64)

    def free_mask(self) -> np.ndarray:
        """Boolean array of shape ``cells``, True on cells that are not obstacles."""
        mask = np.ones(self.cells, dtype=bool)
        for c in self.obstacles:
            mask[c] = False
        return mask


@dataclass(frozen=True)
class Spec:
    """The LTL specification and the RoI transition system S_Pi."""

    formula: str
    start: str
    transitions: Literal["all", "auto"] | tuple[tuple[str, str], ...] = "all"
    exclude: tuple[tuple[str, str], ...] = ()
    directed: bool = False
    beta: float = field(default=1.0, metadata={"maximum": 1e9})
    backend: Literal["auto", "spot", "builtin"] = "auto"


@dataclass(frozen=True)
class RoutingConfig:
    """Layer 2 options: ``obstacle_penalty`` is an extra cost for entering a cell
    that shares a facet with an obstacle (0 gives plain BFS)."""

    obstacle_penalty: float = 0.0


@dataclass(frozen=True)
class SynthesisConfig:
    """Layer 3 options (Algorithm 1). See ``docs/problem-format.md``.

    ``routes_per_pair`` counts every route tried for one pair of regions: the
    primary route and ``routes_per_pair - 1`` alternatives (plan revision).
    ``max_iterations`` is the refinement budget of a route; None (the default)
    scales it with the route: ``max_iterations_per_step`` times its steps.
    """

    initial_split: tuple[tuple[str, int], ...] = ()
    split: Literal["all", "longest"] = "all"
    valid_set: Literal["projection", "full"] = "projection"
    reorient_input: tuple[tuple[str, float], ...] = field(
        default=(), metadata={"key": "reorient.input"})
    reorient_disturbance: tuple[tuple[str, float], ...] = field(
        default=(), metadata={"key": "reorient.disturbance"})
    max_iterations: int | None = None
    max_iterations_per_step: int = 4
    control: Literal["first", "robust"] = "first"
    substeps: int | None = None
    global_bounds: bool = False
    validated: bool = False
    routes_per_pair: int = 3
    intersample: bool = False
    max_depth: int = 10
    max_symbols: int = 2_000_000
    #: Per workspace dimension: how far inside the valid places a reach box must lie.
    margin: tuple[tuple[str, float], ...] = ()
    #: Per state variable: bound of the error of the measured state.
    measurement_error: tuple[tuple[str, float], ...] = ()
    #: How many cells along the route one step may advance (1: the paper's next cell).
    lookahead: int = field(default=1, metadata={"maximum": MAX_LOOKAHEAD})


@dataclass(frozen=True)
class SimulationConfig:
    """Closed-loop simulation options."""

    seed: int = field(default=0, metadata={"minimum": 0})
    cycles: int = 2
    runs: int = 100
    #: Per state variable: the measured state is drawn uniformly within this of the true one.
    measurement_noise: tuple[tuple[str, float], ...] = ()
    #: Choose the measured state (within the noise) and a constant disturbance (a corner of
    #: D) against the controller at each sample, not at random (:mod:`hierlt.sim.sensor`).
    adversarial: bool = False


#: Option section name -> its dataclass (every field has a default).
OPTION_SECTIONS: dict[str, type] = {"spec": Spec, "routing": RoutingConfig,
                                    "synthesis": SynthesisConfig,
                                    "simulation": SimulationConfig}


@functools.lru_cache(maxsize=16)
def build_dynamics(states: tuple[str, ...], inputs: tuple[str, ...],
                   disturbances: tuple[str, ...],
                   dynamics: tuple[tuple[str, str], ...]) -> Dynamics:
    """Parse the dynamics once per process for each distinct dynamics section (cached)."""
    from ..dynamics import Dynamics

    return Dynamics.from_expressions(states, inputs, disturbances, dict(dynamics))


@dataclass(frozen=True)
class Problem:
    """A validated problem; every stage reads this one object.

    Attributes
    ----------
    name : str
        Used for the default output folder ``runs/<name>/``.
    path : str
        The file it was read from (``"<string>"`` for text).
    state : tuple of StateVar
        The state space Z, in state order.
    inputs : tuple of (str, tuple of float)
        The finite input set U_a is the product of these value lists.
    disturbance : tuple of (str, float, float)
        The disturbance box D.
    dynamics : tuple of (str, str)
        One expression per state variable, in state order.
    tau : float
        Sampling period.
    """

    name: str = field(metadata={"required": True})
    path: str = field(metadata={"key": ""})
    state: tuple[StateVar, ...] = field(metadata={"required": True})
    inputs: tuple[tuple[str, tuple[float, ...]], ...] = field(
        metadata={"required": True, "key": "input"})
    disturbance: tuple[tuple[str, float, float], ...] = field(metadata={"required": False})
    dynamics: tuple[tuple[str, str], ...] = field(metadata={"required": True})
    tau: float = field(metadata={"required": True})
    workspace: Workspace = field(metadata={"required": True})
    spec: Spec = field(metadata={"required": True})
    routing: RoutingConfig = RoutingConfig()
    synthesis: SynthesisConfig = SynthesisConfig()
    simulation: SimulationConfig = SimulationConfig()

    # -- derived arrays ---------------------------------------------------------
    @property
    def state_names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.state)

    @property
    def input_names(self) -> tuple[str, ...]:
        return tuple(name for name, _ in self.inputs)

    @property
    def disturbance_names(self) -> tuple[str, ...]:
        return tuple(name for name, _, _ in self.disturbance)

    @property
    def vector_field(self) -> Dynamics:
        """The parsed :class:`~hierlt.dynamics.Dynamics` of :attr:`dynamics`, built once per
        process (a module-level cache keyed by the section, so a Problem still pickles)."""
        return build_dynamics(self.state_names, self.input_names, self.disturbance_names,
                              self.dynamics)

    @property
    def state_lower(self) -> np.ndarray:
        """Lower bounds of Z, shape (n,)."""
        return np.array([s.lo for s in self.state])

    @property
    def state_upper(self) -> np.ndarray:
        """Upper bounds of Z, shape (n,)."""
        return np.array([s.hi for s in self.state])

    @property
    def periodic(self) -> np.ndarray:
        """Boolean mask of periodic state variables, shape (n,)."""
        return np.array([s.periodic for s in self.state])

    @property
    def input_values(self) -> np.ndarray:
        """U_a as an array of shape (M, p), in product order (last name fastest)."""
        values = [np.asarray(vals, dtype=float) for _, vals in self.inputs]
        grids = np.meshgrid(*values, indexing="ij")
        return np.stack(grids, axis=-1).reshape(-1, len(values))

    @property
    def d_lower(self) -> np.ndarray:
        """Lower corner of D, shape (q,)."""
        return np.array([lo for _, lo, _ in self.disturbance])

    @property
    def d_upper(self) -> np.ndarray:
        """Upper corner of D, shape (q,)."""
        return np.array([hi for _, _, hi in self.disturbance])

    def with_changes(self, section: str, **changes: Any) -> Problem:
        """A copy with some fields of one option section changed.

        Example: ``problem.with_changes("synthesis", intersample=True)``.
        """
        if section not in OPTION_SECTIONS:
            raise InputError(f"with_changes: no option section {section!r}")
        return dataclasses.replace(
            self, **{section: dataclasses.replace(getattr(self, section), **changes)})

    def section_hash(self, *names: str) -> str:
        """sha256 of the canonical JSON of the given sections, derived from the typed fields
        (so a copy made with :meth:`with_changes` or ``dataclasses.replace`` hashes right)."""
        payload = json.dumps({n: _canonical(getattr(self, _FIELDS[n])) for n in names},
                             sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(payload.encode()).hexdigest()

    def stage_hash(self, stage: str) -> str:
        """Hash of the sections ``stage`` depends on (see :data:`STAGE_SECTIONS`)."""
        return self.section_hash(*STAGE_SECTIONS[stage])


#: Problem section (file key) -> the Problem field that holds it.
_FIELDS = {file_key(f): f.name for f in dataclasses.fields(Problem) if file_key(f)}


def _canonical(obj: Any) -> Any:
    """A JSON-ready, order-independent form of a field: dataclasses by field, sets sorted."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: _canonical(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, frozenset | set):
        return sorted((_canonical(x) for x in obj), key=json.dumps)
    if isinstance(obj, tuple | list):
        return [_canonical(x) for x in obj]
    if isinstance(obj, Mapping):
        return {str(k): _canonical(v) for k, v in obj.items()}
    if isinstance(obj, np.generic):
        return obj.item()
    return obj
