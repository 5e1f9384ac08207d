"""Per-route checkpoints of layer 3: a finished route's result and certificate, or a
snapshot of a running route's refiner, each in its own HDF5 file, so that a crash or an
interrupt loses at most the work since the last snapshot (:func:`hierlt.synth.synthesize_routes`
with ``checkpoint_dir``). A checkpoint is used only for the problem (its synthesis inputs'
hash) and the route (its cells' sha256) it was written for."""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import numpy as np

from .. import artifacts
from ..errors import ArtifactError
from ..problem import Problem
from .certificate import Certificate
from .refine import RefinerState, RouteResult

__all__ = ["RouteCheckpoints", "checkpoint_file"]


def checkpoint_file(folder: Path, name: str, kind: str = "done") -> Path:
    """The checkpoint of route ``name`` in ``folder``: ``done`` (its result and certificate,
    in a group ``route``) or ``partial`` (a refiner state)."""
    return folder / f"{name.replace('->', '__to__')}.{kind}.h5"


class RouteCheckpoints:
    """Per-route checkpoint files in one folder: ``<route>.done.h5`` for a finished
    route, ``<route>.partial.h5`` for a snapshot of a running one."""

    def __init__(self, folder: Path, problem: Problem) -> None:
        self.folder = folder
        self.key = problem.stage_hash("synth")
        self.problem = problem.name
        self.n = len(problem.state_names)

    def _path(self, name: str, kind: str) -> Path:
        return checkpoint_file(self.folder, name, kind)

    def _meta(self, route: np.ndarray) -> artifacts.Meta:
        digest = hashlib.sha256(np.ascontiguousarray(route, dtype=np.int64).tobytes()).hexdigest()
        return artifacts.Meta("checkpoint", self.key, problem=self.problem, route_sha256=digest)

    def save_done(self, name: str, res: RouteResult, cert: Certificate | None) -> None:
        artifacts.write(self._path(name, "done"),
                        {"route": artifacts.encode("hierlt.synth.route", (res, cert, self.n))},
                        self._meta(res.route))
        self._path(name, "partial").unlink(missing_ok=True)

    def save_partial(self, name: str, state: RefinerState) -> None:
        artifacts.write(self._path(name, "partial"),
                        {"state": artifacts.encode("hierlt.checkpoint.state", state)},
                        self._meta(state.route))

    def _load(self, name: str, kind: str, route: np.ndarray) -> Any:
        """The decoded checkpoint (``{"route": (res, cert)}`` or ``{"state": state}``), if
        it is one of this problem and route."""
        path = self._path(name, kind)
        if not path.exists():
            return None
        try:
            art = artifacts.read(path, "checkpoint")
        except ArtifactError:
            return None
        want = self._meta(route)
        if (art.meta.inputs_sha256, art.meta.route_sha256) != (want.inputs_sha256,
                                                               want.route_sha256):
            return None
        return artifacts.decode(art)

    def load_done(self, name: str, route: np.ndarray
                  ) -> tuple[RouteResult, Certificate | None] | None:
        tree = self._load(name, "done", route)
        return tree.get("route") if tree else None

    def load_partial(self, name: str, route: np.ndarray) -> RefinerState | None:
        tree = self._load(name, "partial", np.asarray(route, dtype=np.int64))
        return tree.get("state") if tree else None
