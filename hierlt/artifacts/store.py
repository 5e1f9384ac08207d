"""Versioned, self-describing HDF5 artifacts, written atomically.

Every stage saves one file (``plan.h5``, ``route.h5``, ``synth.h5``,
``sim.h5``). A payload is a tree of nested mappings whose leaves are numpy
arrays (datasets) or scalars and strings (attributes). Every group carries
``encoding-type`` and ``encoding-version`` attributes, as anndata does; the
root also records the package version, the schema version, the hash of the
problem sections the stage depends on, the content hash of the upstream
artifact, and its own content hash. ``docs/artifacts.md`` documents each file.

Writes go to a temporary file in the same folder, then :func:`os.replace`
moves it into place, so a crash never leaves a half-written file under the
real name.

Example
-------
>>> import numpy as np, tempfile, os
>>> d = tempfile.mkdtemp()
>>> meta = Meta(kind="plan", inputs_sha256="0" * 64)
>>> p = write(os.path.join(d, "x.h5"), {"cost": 3.0, "prefix": np.array([b"p1"])}, meta)
>>> read(p, "plan").payload["cost"]
3.0
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import secrets
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from .errors import ArtifactError

__all__ = ["SCHEMA_VERSION", "ENCODING_VERSIONS", "VOLATILE", "Meta", "Artifact", "write", "read",
           "summary", "content_hash"]

#: Version of the overall artifact schema (root attr ``schema-version``).
SCHEMA_VERSION = "1.0"
#: ``encoding-version`` written for each artifact kind; readers accept the same major.
ENCODING_VERSIONS = {"plan": "1.0", "route": "1.0", "synth": "1.0", "sim": "1.0",
                     "checkpoint": "1.0"}
_TYPE_PREFIX = "hierlt."


def _package_version() -> str:
    from . import __version__

    return __version__


@dataclass(frozen=True)
class Meta:
    """Provenance of an artifact (the root attributes).

    Attributes
    ----------
    kind : str
        ``plan``, ``route``, ``synth``, ``sim`` or ``checkpoint``.
    inputs_sha256 : str
        Hash of the problem sections this stage depends on.
    upstream_sha256 : str
        ``content-sha256`` of the upstream artifact ('' for the first stage).
    problem : str
        Problem name, for humans.
    """

    kind: str
    inputs_sha256: str
    upstream_sha256: str = ""
    problem: str = ""


@dataclass(frozen=True)
class Artifact:
    """An artifact read back: its payload tree, its provenance and its root attrs."""

    payload: dict[str, Any]
    meta: Meta
    content_sha256: str
    attrs: dict[str, Any]


def _leaves(tree: Mapping[str, Any], prefix: str = "") -> Iterator[tuple[str, Any]]:
    for key in sorted(tree):
        value = tree[key]
        if isinstance(value, Mapping):
            yield from _leaves(value, f"{prefix}{key}/")
        else:
            yield f"{prefix}{key}", value


#: Leaf names left out of the content hash: timings differ between identical results.
VOLATILE = frozenset({"seconds"})


def content_hash(tree: Mapping[str, Any]) -> str:
    """sha256 of a payload tree: names, dtypes, shapes and bytes of every leaf.

    Leaves named in :data:`VOLATILE` (timings) are left out, so that rerunning
    a stage with the same result does not make its downstream stale.
    """
    h = hashlib.sha256()
    for name, value in _leaves(tree):
        if name.rsplit("/", 1)[-1] in VOLATILE:
            continue
        h.update(name.encode())
        if isinstance(value, np.ndarray):
            arr = np.ascontiguousarray(value)
            h.update(f"{arr.dtype.str}{arr.shape}".encode())
            h.update(arr.tobytes())
        else:
            h.update(json.dumps(value, sort_keys=True, default=str).encode())
    return h.hexdigest()


def _write_tree(group: h5py.Group, tree: Mapping[str, Any], kind: str) -> None:
    group.attrs["encoding-type"] = str(tree.get("encoding-type", f"{_TYPE_PREFIX}{kind}"))
    group.attrs["encoding-version"] = str(tree.get("encoding-version", "1.0"))
    for key, value in tree.items():
        if key in ("encoding-type", "encoding-version"):
            continue
        if isinstance(value, Mapping):
            _write_tree(group.create_group(key, track_order=True), value, f"{kind}.{key}")
        elif isinstance(value, np.ndarray):
            if value.dtype.kind == "U" or (value.dtype.kind == "O" and all(
                    isinstance(v, str) for v in value.flat)):
                # str arrays, including empty object arrays, which h5py cannot type by itself
                value = value.astype(h5py.string_dtype())
            group.create_dataset(key, data=value, compression="gzip" if value.size > 4096
                                 else None)
        elif isinstance(value, list | tuple):
            group.attrs[key] = json.dumps(value)
            group.attrs[f"{key}.json"] = True
        else:
            group.attrs[key] = value


def _read_tree(group: h5py.Group) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in group.attrs.items():
        if key.endswith(".json"):
            continue
        if group.attrs.get(f"{key}.json", False):
            out[key] = json.loads(value)
        elif isinstance(value, np.generic):
            out[key] = value.item()
        else:
            out[key] = value
    for key, item in group.items():
        if isinstance(item, h5py.Group):
            out[key] = _read_tree(item)
        else:
            data = item[()]
            if item.dtype.kind == "O":
                data = np.array([v.decode() if isinstance(v, bytes) else v for v in
                                 np.ravel(data)], dtype=object).reshape(item.shape)
            out[key] = data
    return out


def write(path: str | Path, payload: Mapping[str, Any], meta: Meta) -> Path:
    """Write an artifact atomically.

    Parameters
    ----------
    path : str or Path
        Final file name. Its folder is created if needed.
    payload : mapping
        Tree of mappings; leaves are arrays (datasets) or scalars/strings/lists (attrs).
    meta : Meta
        Provenance written to the root attributes.

    Returns
    -------
    Path
        ``path``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    _remove_orphans(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}-{secrets.token_hex(4)}")
    digest = content_hash(payload)
    try:
        with h5py.File(tmp, "w", track_order=True) as f:
            _write_tree(f, payload, meta.kind)
            f.attrs["encoding-type"] = f"{_TYPE_PREFIX}{meta.kind}"
            f.attrs["encoding-version"] = ENCODING_VERSIONS[meta.kind]
            f.attrs["hierlt-version"] = _package_version()
            f.attrs["schema-version"] = SCHEMA_VERSION
            f.attrs["problem"] = meta.problem
            f.attrs["inputs-sha256"] = meta.inputs_sha256
            f.attrs["upstream-sha256"] = meta.upstream_sha256
            f.attrs["content-sha256"] = digest
            f.attrs["created"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
            f.flush()
            os.fsync(f.id.get_vfd_handle())
        os.replace(tmp, path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
    return path


def _remove_orphans(path: Path) -> None:
    """Delete temporary files of ``path`` left by writers that died (kill -9)."""
    for tmp in path.parent.glob(f".{path.name}.tmp-*"):
        try:
            pid = int(tmp.name.rsplit(".tmp-", 1)[1].split("-")[0])
            os.kill(pid, 0)  # raises if no such process
        except ProcessLookupError:
            tmp.unlink(missing_ok=True)
        except (ValueError, PermissionError, OSError):
            continue


def _major(version: str) -> int:
    try:
        return int(str(version).split(".")[0])
    except ValueError:
        return 10**9


def read(path: str | Path, kind: str | None = None) -> Artifact:
    """Read an artifact, checking its kind and version.

    Parameters
    ----------
    path : str or Path
        The HDF5 file.
    kind : str, optional
        Expected kind; ``None`` accepts any hierlt artifact.

    Raises
    ------
    ArtifactError
        Missing or unreadable file, a file of another kind, or one written by a
        newer hierlt (unknown major ``encoding-version``).
    """
    path = Path(path)
    if not path.exists():
        raise ArtifactError(f"{path}: no such artifact")
    try:
        with h5py.File(path, "r") as f:
            attrs = {k: (v.item() if isinstance(v, np.generic) else v) for k, v in f.attrs.items()}
            etype = str(attrs.get("encoding-type", ""))
            if not etype.startswith(_TYPE_PREFIX):
                raise ArtifactError(f"{path}: not a hierlt artifact (encoding-type {etype!r})")
            found = etype[len(_TYPE_PREFIX):]
            if kind is not None and found != kind:
                raise ArtifactError(f"{path}: expected a {kind} artifact, found {found}")
            version = str(attrs.get("encoding-version", "?"))
            if found not in ENCODING_VERSIONS or _major(version) > _major(ENCODING_VERSIONS[found]):
                raise ArtifactError(f"{path}: written by a newer hierlt ({found} encoding-version "
                                    f"{version}; this hierlt reads up to "
                                    f"{ENCODING_VERSIONS.get(found, '?')})")
            payload = _read_tree(f)
    except ArtifactError:
        raise
    except (OSError, KeyError, ValueError) as err:
        raise ArtifactError(f"{path}: unreadable HDF5 artifact ({err})") from err
    for key in ("encoding-type", "encoding-version", "hierlt-version", "schema-version",
                "problem", "inputs-sha256", "upstream-sha256", "content-sha256", "created"):
        payload.pop(key, None)
    meta = Meta(kind=found, inputs_sha256=str(attrs.get("inputs-sha256", "")),
                upstream_sha256=str(attrs.get("upstream-sha256", "")),
                problem=str(attrs.get("problem", "")))
    return Artifact(payload=payload, meta=meta,
                    content_sha256=str(attrs.get("content-sha256", "")), attrs=attrs)


def summary(path: str | Path) -> dict[str, Any]:
    """A JSON-ready summary of any HDF5 file: root attrs and every group and dataset.

    Returns
    -------
    dict
        ``{"file", "attrs", "groups": {path: attrs}, "datasets": {path: {shape, dtype}}}``.
    """
    path = Path(path)
    if not path.exists():
        raise ArtifactError(f"{path}: no such file")

    def clean(v: Any) -> Any:
        if isinstance(v, np.generic):
            return v.item()
        if isinstance(v, bytes):
            return v.decode(errors="replace")
        if isinstance(v, np.ndarray):
            return v.tolist()
        return v

    out: dict[str, Any] = {"file": str(path), "attrs": {}, "groups": {}, "datasets": {}}
    try:
        with h5py.File(path, "r") as f:
            out["attrs"] = {k: clean(v) for k, v in f.attrs.items()}

            def visit(name: str, obj: Any) -> None:
                if isinstance(obj, h5py.Group):
                    out["groups"][name] = {k: clean(v) for k, v in obj.attrs.items()}
                else:
                    out["datasets"][name] = {"shape": list(obj.shape), "dtype": str(obj.dtype)}

            f.visititems(visit)
    except OSError as err:
        raise ArtifactError(f"{path}: not a readable HDF5 file ({err})") from err
    return out
