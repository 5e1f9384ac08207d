"""Layer 1's data: the RoI transition system S_Pi, plans (lassos) over it, and
the word a plan makes the robot observe (paper, Section III-B(1)).

The product with the automaton and the search for the optimal lasso are in
:mod:`hierlt.planning`, which re-exports every name of this module.

Observed word
-------------
Moving along S_Pi edges ``pi_0 -> pi_1 -> ...``, where the route of ``pi_i ->
pi_{i+1}`` has ``r_i`` steps, the robot produces one letter per cell it
occupies::

    {pi_0} ∅^(r_0 - 1) {pi_1} ∅^(r_1 - 1) {pi_2} ...

A region cell reads ``frozenset({name})``; each intermediate cell of a route
reads ``frozenset()`` (routes avoid the other regions). A stay ``pi -> pi``
(route ``(sigma, sigma)``) has no intermediate cell: the region letter repeats.
The number of ∅ letters of an edge is its ``gap`` (``len(route) - 2``).

Terminal stays
--------------
With ``transitions: all`` or ``auto`` every region ``r`` that has a stay
route ``(r, r)`` gets a *terminal stay* (``RoiSystem.terminal``): a plan may
end with the suffix ``(r)``, the robot staying at ``r`` forever while the
automaton reads ``{r}^ω``, at the cost of that stay route (one step) per lap.
A terminal stay is not an S_Pi edge: no prefix and no loop of two or more
regions uses it, so it can only replace a round trip at the end of a plan.
So ``F target`` plans ``start (target)^ω``, and a formula that needs
infinitely many visits to two regions (the office) plans as before. With an
explicit list of transitions S_Pi has exactly the listed pairs, and
``[r, r]`` is a stay that any part of the plan may use.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from .errors import InputError, NoRoute
from .routing import Grid, Route, route_cost

__all__ = [
    "Letter",
    "EMPTY",
    "RoiEdge",
    "RoiSystem",
    "Plan",
    "build_roi_system",
    "observed_word",
    "observed_cells",
]

Letter = frozenset[str]
"""A letter of the observed word: the set of true atomic propositions."""
EMPTY: Letter = frozenset()
"""The letter of a cell that is not a region."""

Pair = tuple[str, str]

@dataclass(frozen=True)
class RoiEdge:
    """One transition of S_Pi.

    Attributes
    ----------
    src, dst : str
        Region names (equal for a stay).
    weight : float
        Cost of the route, >= 0.
    gap : int
        Number of intermediate cells of the route (∅ letters), ``len(route) - 2``.
    """

    src: str
    dst: str
    weight: float
    gap: int


@dataclass(frozen=True)
class RoiSystem:
    """The RoI transition system S_Pi = (Pi, delta_Pi) with route weights.

    Attributes
    ----------
    regions : tuple of str
        The states Pi, in region order.
    edges : tuple of RoiEdge
        delta_Pi, at most one edge per ordered pair.
    dropped : tuple of (str, str)
        Pairs the spec asked for (``transitions: all``, after ``exclude``)
        that have no route and were left out.
    unreachable : tuple of (str, str)
        All ordered pairs of distinct regions with no route avoiding the
        other regions (whatever the spec asked for).
    terminal : tuple of RoiEdge
        Terminal stays ``r -> r``: a plan may *end* in ``(r)^ω`` (stay at
        ``r`` forever) along one of them, but they are not S_Pi edges (no
        prefix and no longer loop uses them). See "Terminal stays" in the
        module docstring.
    """

    regions: tuple[str, ...]
    edges: tuple[RoiEdge, ...]
    dropped: tuple[Pair, ...] = ()
    unreachable: tuple[Pair, ...] = ()
    terminal: tuple[RoiEdge, ...] = ()
    _out: dict[str, tuple[RoiEdge, ...]] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        regions = tuple(self.regions)
        if len(set(regions)) != len(regions):
            raise InputError(f"duplicate region names in {regions}")
        out: dict[str, list[RoiEdge]] = {r: [] for r in regions}
        seen: set[Pair] = set()
        for e in self.edges:
            if e.src not in out or e.dst not in out:
                raise InputError(f"transition {e.src} -> {e.dst} names an unknown region")
            if (e.src, e.dst) in seen:
                raise InputError(f"transition {e.src} -> {e.dst} is given twice")
            if not (math.isfinite(e.weight) and e.weight >= 0) or int(e.gap) != e.gap or e.gap < 0:
                raise InputError(f"transition {e.src} -> {e.dst}: weight must be finite >= 0 "
                                 f"and gap an integer >= 0, got {e.weight}, {e.gap}")
            seen.add((e.src, e.dst))
            out[e.src].append(e)
        for e in self.terminal:
            if e.src != e.dst or e.src not in out or e.gap != 0 or (e.src, e.src) in seen:
                raise InputError(f"terminal stay {e.src} -> {e.dst} must be a stay at a region "
                                 f"without a stay edge, with gap 0")
            if not (math.isfinite(e.weight) and e.weight >= 0):
                raise InputError(f"terminal stay at {e.src}: weight must be finite >= 0")
            seen.add((e.src, e.src))
        object.__setattr__(self, "terminal", tuple(self.terminal))
        object.__setattr__(self, "regions", regions)
        object.__setattr__(self, "edges", tuple(self.edges))
        object.__setattr__(self, "_out", {r: tuple(es) for r, es in out.items()})

    def successors(self, region: str) -> tuple[RoiEdge, ...]:
        """The edges leaving ``region``."""
        return self._out[region]

    def edge(self, src: str, dst: str) -> RoiEdge | None:
        """The edge ``src -> dst``, or None."""
        return next((e for e in self._out.get(src, ()) if e.dst == dst), None)


@dataclass(frozen=True)
class Plan:
    """An optimal accepting lasso ``prefix · suffix^ω`` of S_Pi, in shortest form.

    Attributes
    ----------
    prefix : tuple of str
        Regions visited once, starting with the start region (non-empty).
    suffix : tuple of str
        The cycle repeated forever; ``prefix[-1] -> suffix[0]`` and
        ``suffix[-1] -> suffix[0]`` are S_Pi edges.
    cost : float
        ``prefix_cost + beta * suffix_cost``.
    prefix_cost : float
        Weight of ``prefix[0] -> ... -> prefix[-1] -> suffix[0]``.
    suffix_cost : float
        Weight of ``suffix[0] -> ... -> suffix[-1] -> suffix[0]``.
    pairs : tuple of (str, str)
        Distinct consecutive pairs along ``prefix + suffix + suffix[:1]``, in
        order of first appearance: the routes layers 2 and 3 must realize.
    product_states, product_edges : int
        Size of the reachable product S_Pi x A.
    """

    prefix: tuple[str, ...]
    suffix: tuple[str, ...]
    cost: float
    prefix_cost: float
    suffix_cost: float
    pairs: tuple[Pair, ...]
    product_states: int
    product_edges: int

    @property
    def path(self) -> tuple[str, ...]:
        """``prefix + suffix + suffix[:1]``: one lap of the lasso, closing the cycle."""
        return self.prefix + self.suffix + self.suffix[:1]

# --------------------------------------------------------------------------- S_Pi

def _pair_list(pairs: Iterable[Sequence[str]], names: tuple[str, ...], what: str) -> list[Pair]:
    out = []
    for p in pairs:
        if isinstance(p, str) or len(p) != 2:
            raise InputError(f"{what}: expected a pair [a, b], got {p!r}")
        a, b = str(p[0]), str(p[1])
        for r in (a, b):
            if r not in names:
                raise InputError(f"{what}: {r!r} is not a region ({', '.join(names)})")
        out.append((a, b))
    return out


def _wanted(names: tuple[str, ...], transitions: str | Iterable[Sequence[str]],
            exclude: Iterable[Sequence[str]], directed: bool) -> list[Pair]:
    """The pairs of S_Pi the spec asks for, after ``exclude``, in region order."""
    rank = {r: k for k, r in enumerate(names)}
    if isinstance(transitions, str):
        if transitions not in ("all", "auto"):
            raise InputError(f"transitions must be 'all', 'auto' or a list of pairs, "
                             f"got {transitions!r}")
        wanted = [(a, b) for a in names for b in names if a != b]
    else:
        wanted = _pair_list(transitions, names, "transitions")
        if not directed:
            wanted += [(b, a) for a, b in wanted]
    cut = set(_pair_list(exclude, names, "exclude"))
    if not directed:
        cut |= {(b, a) for a, b in cut}
    return sorted(set(wanted) - cut, key=lambda p: (rank[p[0]], rank[p[1]]))


def build_roi_system(
    regions: Mapping[str, Any] | Sequence[str],
    routes: Mapping[Pair, Route | None],
    transitions: str | Iterable[Sequence[str]] = "all",
    exclude: Iterable[Sequence[str]] = (),
    directed: bool = False,
    *,
    grid: Grid | None = None,
) -> RoiSystem:
    """Build S_Pi from a transitions spec and the routes between regions.

    Parameters
    ----------
    regions : mapping of str to Cell (or set of cells), or sequence of str
        Region names, in order (only the names are used).
    routes : mapping of (str, str) to Route or None
        As returned by :func:`hierlt.routing.all_region_routes`; a missing key
        counts as no route.
    transitions : "all", "auto" or iterable of [a, b]
        ``"all"``: every ordered pair of distinct regions; pairs without a
        route are dropped and listed in ``dropped``. ``"auto"``: the pairs
        that have a route (nothing is reported dropped). Both also give every
        region a *terminal stay* (``RoiSystem.terminal``): the plan may end
        by staying there. A list: exactly these pairs; ``[a, a]`` is a stay
        that any part of the plan may use. Unless ``directed``, a listed
        pair gives both directions.
    exclude : iterable of [a, b]
        Pairs removed (both directions unless ``directed``).
    directed : bool
        Read the pairs of ``transitions`` and ``exclude`` as one-way.
    grid : Grid, optional
        Weights are ``route_cost(grid, route)``; without it ``len(route) - 1``.

    Returns
    -------
    RoiSystem
        Edges in region order, with weight = route cost and gap = number of
        intermediate cells.

    Raises
    ------
    InputError
        Unknown region names or a malformed spec.
    NoRoute
        An explicitly listed pair has no route; the message names every such pair.
    """
    names = tuple(regions)
    unreachable = tuple((a, b) for a in names for b in names
                        if a != b and routes.get((a, b)) is None)
    pairs = _wanted(names, transitions, exclude, directed)
    missing = [p for p in pairs if routes.get(p) is None]
    if missing and not isinstance(transitions, str):
        raise NoRoute("no route for transition " + ", ".join(f"{a} -> {b}" for a, b in missing)
                      + " (obstacles or other regions block every path)")
    edges = []
    for a, b in pairs:
        r = routes.get((a, b))
        if r is None:
            continue
        if len(r) < 2:
            raise InputError(f"route {a} -> {b} has {len(r)} cell(s), expected at least 2")
        w = route_cost(grid, r) if grid is not None else float(len(r) - 1)
        edges.append(RoiEdge(a, b, w, len(r) - 2))
    dropped = tuple(missing) if transitions == "all" else ()
    terminal = []
    for a in names if isinstance(transitions, str) else ():
        r = routes.get((a, a))
        if r is not None:
            w = route_cost(grid, r) if grid is not None else float(len(r) - 1)
            terminal.append(RoiEdge(a, a, w, 0))
    return RoiSystem(names, tuple(edges), dropped, unreachable, tuple(terminal))

# --------------------------------------------------------------------------- words

def _laps(plan: Plan, routes: Mapping[Pair, Route | None]):
    def hop(a: str, b: str) -> Route:
        r = routes.get((a, b))
        if r is None or len(r) < 2:
            raise InputError(f"no route given for the plan's pair {a} -> {b}")
        return tuple(r)

    pre = plan.prefix + plan.suffix[:1]
    loop = plan.suffix + plan.suffix[:1]
    return ([hop(a, b) for a, b in zip(pre, pre[1:], strict=False)],
            [hop(a, b) for a, b in zip(loop, loop[1:], strict=False)])


def observed_cells(plan: Plan, routes: Mapping[Pair, Route | None]
                   ) -> tuple[tuple[Route, ...], tuple[Route, ...]]:
    """The cells occupied along the lasso: ``prefix_cells · loop_cells^ω``.

    Parameters
    ----------
    plan : Plan
    routes : mapping of (str, str) to Route
        At least the plan's ``pairs``.

    Returns
    -------
    prefix_cells, loop_cells : tuple of Cell
        One cell per time step; ``loop_cells`` starts at the cell of
        ``suffix[0]`` and stops just before returning to it.
    """
    pre, loop = _laps(plan, routes)
    pre_cells = (pre[0][0],) + tuple(c for r in pre for c in r[1:])
    loop_cells = tuple(c for r in loop for c in r[1:])
    return pre_cells[:-1], loop_cells[-1:] + loop_cells[:-1]


def observed_word(plan: Plan, routes: Mapping[Pair, Route | None]
                  ) -> tuple[tuple[Letter, ...], tuple[Letter, ...]]:
    """The observed word ``prefix_letters · loop_letters^ω`` of a plan.

    One letter per cell of :func:`observed_cells`: ``frozenset({name})`` on a
    region's cell (the ends of each route), ``frozenset()`` on intermediate
    cells. Check it with ``hierlt.ltl.holds(formula, prefix, loop)``.

    Returns
    -------
    prefix_letters, loop_letters : tuple of frozenset of str
        ``len`` equal to the prefix and loop cell counts; ``loop_letters[0]``
        is ``{suffix[0]}``.
    """
    pre, loop = _laps(plan, routes)

    def letters(hops: list[Route], names: tuple[str, ...]) -> list[Letter]:
        out: list[Letter] = []
        for r, b in zip(hops, names, strict=True):
            out += [EMPTY] * (len(r) - 2) + [frozenset({b})]
        return out

    pre_l = [frozenset({plan.prefix[0]})] + letters(pre, plan.prefix[1:] + plan.suffix[:1])
    loop_l = letters(loop, plan.suffix[1:] + plan.suffix[:1])
    return tuple(pre_l[:-1]), tuple(loop_l[-1:] + loop_l[:-1])

