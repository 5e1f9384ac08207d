"""The checks of the closed-loop simulation: workspace geometry and the word.

:class:`_Geometry` tests states against Z, obstacles (open boxes), cells and
regions (closed boxes); :func:`segment_hits_obstacle` tests a chord between
two dense points exactly (checks 1-3 of :mod:`hierlt.sim`).
:func:`word_violation` checks the observed word against the formula on its
lasso by direct LTL semantics (check 4), independently of the automaton.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import numpy as np

from ..errors import InputError
from ..problem import Problem

__all__ = ["segment_hits_obstacle", "word_violation"]

_TOL = 1e-9           # relative tolerance of the closed-box tests


class _Geometry:
    """Workspace tests: Z, obstacles (open boxes), cells and regions (closed)."""

    def __init__(self, problem: Problem) -> None:
        ws = problem.workspace
        self.axes = np.array(ws.axes, dtype=np.int64)
        self.lower = np.array(ws.lower, float)
        self.size = ws.cell_size
        self.cells = np.array(ws.cells, dtype=np.int64)
        self.blocked = ~ws.free_mask()
        self.ws_periodic = problem.periodic[self.axes]
        self.z_lo, self.z_hi = problem.state_lower, problem.state_upper
        self.bounded = ~problem.periodic
        self.z_tol = _TOL * (self.z_hi - self.z_lo)
        self.regions = [(name, self.region_mask(area)) for name, area in ws.areas]

    def in_z(self, z: np.ndarray) -> np.ndarray:
        """(..., n) -> (...,) True inside Z (closed, non-periodic dimensions)."""
        b = self.bounded
        return ((z[..., b] >= self.z_lo[b] - self.z_tol[b])
                & (z[..., b] <= self.z_hi[b] + self.z_tol[b])).all(axis=-1)

    def in_cell(self, z: np.ndarray, cell: Sequence[int]) -> np.ndarray:
        """(..., n) -> (...,) True inside the closed cell."""
        lo = self.lower + np.asarray(cell) * self.size
        w = z[..., self.axes]
        tol = _TOL * self.size
        return ((w >= lo - tol) & (w <= lo + self.size + tol)).all(axis=-1)

    def in_obstacle(self, z: np.ndarray) -> np.ndarray:
        """(..., n) -> (...,) True inside an obstacle's open box (shrunk by the tolerance)."""
        rel = (z[..., self.axes] - self.lower) / self.size
        idx = np.floor(rel).astype(np.int64)
        frac = rel - idx
        idx = self._wrap_idx(idx)
        inside = ((idx >= 0) & (idx < self.cells)).all(axis=-1)
        hit = np.zeros(inside.shape, dtype=bool)
        if inside.any() and self.blocked.any():
            sel = idx[inside]
            hit[inside] = self.blocked[tuple(sel.T)]
        return hit & ((frac > _TOL) & (frac < 1 - _TOL)).all(axis=-1)

    def _wrap_idx(self, idx: np.ndarray) -> np.ndarray:
        if self.ws_periodic.any():
            idx = np.where(self.ws_periodic, np.mod(idx, self.cells), idx)
        return idx

    def segments_hit(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """(S, n) segment ends -> (S,) True where the segment meets an obstacle's open box."""
        p, q = a[:, self.axes], b[:, self.axes]
        if self.ws_periodic.any():  # unwrap the far end on periodic workspace dims
            per = (self.cells * self.size)
            d = q - p
            q = np.where(self.ws_periodic, p + d - per * np.round(d / per), q)
        return segment_hits_obstacle(p, q, self.lower, self.size, self.blocked,
                                     periodic=self.ws_periodic)

    def region_mask(self, area: frozenset[tuple[int, ...]]) -> np.ndarray:
        """A mask of shape ``cells``, True on the cells of ``area``."""
        mask = np.zeros(tuple(self.cells), dtype=bool)
        mask[tuple(np.array(sorted(area), dtype=np.int64).reshape(len(area), -1).T)] = True
        return mask

    def in_area(self, z: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """(K, n) -> (K,) True where a closed cell marked in ``mask`` (shape ``cells``)
        contains the point: a point on a facet lies in the cells on both sides."""
        rel = (z[:, self.axes] - self.lower) / self.size
        ends = (np.floor(rel - _TOL).astype(np.int64), np.floor(rel + _TOL).astype(np.int64))
        out = np.zeros(len(z), dtype=bool)
        for pick in itertools.product((0, 1), repeat=len(self.axes)):
            idx = self._wrap_idx(np.stack([ends[s][:, i] for i, s in enumerate(pick)], axis=1))
            inside = ((idx >= 0) & (idx < self.cells)).all(axis=1)
            out[inside] |= mask[tuple(idx[inside].T)]
        return out

    def labels(self, z: np.ndarray) -> list[frozenset[str]]:
        """(K, n) -> one letter per point: the regions whose closed cells contain it (regions
        may overlap: a letter can name several)."""
        member = {name: self.in_area(z, mask) for name, mask in self.regions}
        return [frozenset(name for name in member if member[name][i]) for i in range(len(z))]


def segment_hits_obstacle(p: np.ndarray, q: np.ndarray, lower: np.ndarray, size: np.ndarray,
                          blocked: np.ndarray, *, periodic: np.ndarray | None = None,
                          tol: float = _TOL) -> np.ndarray:
    """Exact test: does the segment ``[p, q]`` meet the open box of a blocked cell?

    Parameters
    ----------
    p, q : ndarray, shape (S, w)
        Segment ends in workspace coordinates.
    lower, size : ndarray, shape (w,)
        Workspace lower corner and cell size.
    blocked : ndarray of bool, shape ``cells``
        True on obstacle cells.
    periodic : ndarray of bool, shape (w,), optional
        Periodic workspace dimensions (cell indices wrap).
    tol : float
        The open boxes are shrunk by ``tol`` cell sizes (touching is no contact).

    Returns
    -------
    ndarray of bool, shape (S,)
    """
    p, q = np.atleast_2d(np.asarray(p, float)), np.atleast_2d(np.asarray(q, float))
    S, w = p.shape
    hit = np.zeros(S, dtype=bool)
    if S == 0 or not blocked.any():
        return hit
    cells = np.array(blocked.shape, dtype=np.int64)
    periodic = np.zeros(w, dtype=bool) if periodic is None else np.asarray(periodic, bool)
    lo_i = np.floor((np.minimum(p, q) - lower) / size).astype(np.int64)
    hi_i = np.floor((np.maximum(p, q) - lower) / size).astype(np.int64)
    span = (hi_i - lo_i).max(axis=0)
    d = q - p
    for off in itertools.product(*[range(int(s) + 1) for s in span]):
        c = lo_i + np.array(off, dtype=np.int64)
        use = (c <= hi_i).all(axis=1)
        cw = np.where(periodic, np.mod(c, cells), c)
        use &= ((cw >= 0) & (cw < cells)).all(axis=1)
        if not use.any():
            continue
        rows = np.flatnonzero(use)
        rows = rows[blocked[tuple(cw[rows].T)]]
        if len(rows) == 0:
            continue
        blo = lower + (c[rows] + tol) * size
        bhi = lower + (c[rows] + 1 - tol) * size
        pr, dr = p[rows], d[rows]
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = (blo - pr) / dr
            t2 = (bhi - pr) / dr
        flat = dr == 0
        inside_flat = (pr > blo) & (pr < bhi)
        tmin = np.where(flat, np.where(inside_flat, -np.inf, np.inf), np.minimum(t1, t2))
        tmax = np.where(flat, np.where(inside_flat, np.inf, -np.inf), np.maximum(t1, t2))
        enter, leave = tmin.max(axis=1), tmax.min(axis=1)
        hit[rows] |= (enter < leave) & (leave > 0) & (enter < 1)
    return hit


def word_violation(formula: str, letters: Sequence[frozenset[str]], prefix_steps: int,
                   loop_steps: int, cycles: int) -> str | None:
    """Check an observed word against the formula on its lasso.

    Parameters
    ----------
    formula : str
    letters : sequence of frozenset of str
        One letter per sample ``0 .. K`` (``K = prefix_steps + cycles * loop_steps``).
    prefix_steps, loop_steps, cycles : int

    Returns
    -------
    str or None
        None if every cycle gives the same letters and the lasso
        ``prefix · cycle^ω`` satisfies the formula; otherwise ``"cycle: ..."``
        or ``"formula: ..."`` saying why.
    """
    from ..ltl import holds

    letters = list(letters)
    K = prefix_steps + cycles * loop_steps
    if len(letters) != K + 1:
        raise InputError(f"expected {K + 1} letters, got {len(letters)}")
    pre = letters[:prefix_steps]
    loop = letters[prefix_steps:prefix_steps + loop_steps]
    for c in range(1, cycles):
        other = letters[prefix_steps + c * loop_steps: prefix_steps + (c + 1) * loop_steps]
        if other != loop:
            i = next(i for i, (a, b) in enumerate(zip(loop, other)) if a != b)
            return (f"cycle: cycle {c + 1} differs from cycle 1 at letter {i} "
                    f"({_fmt_letter(other[i])} vs {_fmt_letter(loop[i])})")
    if loop and letters[K] != loop[0]:
        return (f"cycle: the last sample reads {_fmt_letter(letters[K])}, a cycle starts with "
                f"{_fmt_letter(loop[0])}")
    if not holds(formula, pre, loop):
        return (f"formula: the observed lasso {_fmt_word(pre)} ({_fmt_word(loop)})^w violates "
                f"{formula}")
    return None


def _fmt_letter(letter: frozenset[str]) -> str:
    return "{" + ",".join(sorted(letter)) + "}"


def _fmt_word(word: Sequence[frozenset[str]]) -> str:
    return " ".join(_fmt_letter(x) for x in word)


def _fmt_state(z: np.ndarray, names: Sequence[str]) -> str:
    return "(" + ", ".join(f"{n}={v:.6g}" for n, v in zip(names, z)) + ")"

