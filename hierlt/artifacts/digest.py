"""The content hash of an artifact: one byte stream from a payload tree and from a file.

:func:`tree_hash` hashes the tree that :func:`hierlt.artifacts.store.write` is given;
:func:`group_hash` streams the same bytes from the file it wrote, dataset by dataset in
blocks, so that ``hierltl verify`` and the staleness checks never hold a whole file in
memory. Every leaf contributes its path, its dtype and shape (string arrays: their UTF-8
text, whatever their numpy dtype) and its values. Left out: the ``encoding-*``
attributes, the root attributes named in ``skip`` (the provenance) and every leaf named
in :data:`VOLATILE`.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterator, Mapping
from typing import Any

import h5py
import numpy as np

from . import codec

__all__ = ["ENCODING_KEYS", "VOLATILE", "group_hash", "is_str_array", "leaves", "tree_hash"]

#: Attribute names left out of the content hash, wherever they are. They measure how a
#: result was obtained, not the result: timings, and work counters that depend on caches
#: (a resumed synthesis recomputes fewer reach pairs than a clean run).
VOLATILE = frozenset({"seconds", "reach_pairs"})
#: The attributes of every group that name its encoding.
ENCODING_KEYS = ("encoding-type", "encoding-version")
_CHUNK_BYTES = 8 << 20


def is_str_array(value: np.ndarray) -> bool:
    """Whether an array holds text (a ``U`` dtype, or objects that are all ``str``): written
    as HDF5 strings, and hashed as UTF-8 whatever its numpy dtype."""
    return value.dtype.kind == "U" or (value.dtype.kind == "O" and all(
        isinstance(v, str) for v in value.flat))


def _canonical(value: Any) -> bytes:
    if isinstance(value, np.generic):
        value = value.item()
    return json.dumps(value, sort_keys=True, default=str).encode()


def _hash_strings(h: Any, values: Any) -> None:
    for v in values:
        b = v if isinstance(v, bytes) else str(v).encode()
        h.update(len(b).to_bytes(8, "little"))
        h.update(b)


def _hash_array(h: Any, value: np.ndarray) -> None:
    if is_str_array(value):
        h.update(f"str{value.shape}".encode())
        _hash_strings(h, value.flat)
    else:
        arr = np.ascontiguousarray(value)
        h.update(f"{arr.dtype.str}{arr.shape}".encode())
        h.update(arr.tobytes())


def leaves(tree: Mapping[str, Any], skip: frozenset[str], prefix: str = ""
           ) -> Iterator[tuple[str, Any]]:
    """The leaves of a payload tree, as (path, value) in the hash's order (sorted names),
    without the encoding attributes and the root attributes in ``skip``."""
    for key in sorted(tree):
        value = tree[key]
        if isinstance(value, Mapping):
            yield from leaves(value, skip, f"{prefix}{key}/")
        elif key not in ENCODING_KEYS and not (prefix == "" and key in skip):
            yield f"{prefix}{key}", value


def _digest(items: Iterator[tuple[str, Any]], value_bytes: Any) -> str:
    """The stream of both hashes: each leaf's path, then ``value_bytes(h, path, value)``;
    the :data:`VOLATILE` leaves left out."""
    h = hashlib.sha256()
    for name, value in items:
        if name.rsplit("/", 1)[-1] in VOLATILE:
            continue
        h.update(name.encode())
        value_bytes(h, name, value)
    return h.hexdigest()


def _tree_value(h: Any, name: str, value: Any) -> None:
    if isinstance(value, np.ndarray):
        _hash_array(h, value)
    else:
        h.update(_canonical(list(value) if isinstance(value, tuple) else value))


def tree_hash(tree: Mapping[str, Any], skip: frozenset[str]) -> str:
    """sha256 of a payload tree: names, dtypes, shapes and values of every leaf (see the
    module), as hex."""
    return _digest(leaves(tree, skip), _tree_value)


def _file_leaves(group: h5py.Group, skip: frozenset[str], prefix: str = ""
                 ) -> Iterator[tuple[str, Any]]:
    names: dict[str, Any] = {}
    attrs = dict(group.attrs.items())
    for key, value in attrs.items():
        if key.endswith(".json") or key in ENCODING_KEYS or (prefix == "" and key in skip):
            continue
        names[key] = json.loads(value) if attrs.get(f"{key}.json", False) else value
    for key in group:
        item = group.get(key)
        if not isinstance(item, h5py.Group | h5py.Dataset):
            raise KeyError(f"unreadable link {group.name.rstrip('/')}/{key}")
        names[key] = item
    for key in sorted(names):
        value = names[key]
        if isinstance(value, h5py.Group):
            yield from _file_leaves(value, skip, f"{prefix}{key}/")
        else:
            yield f"{prefix}{key}", value


def _blocks(ds: h5py.Dataset) -> Iterator[Any]:
    """A dataset's values in row blocks of about ``_CHUNK_BYTES`` (one read if small)."""
    shape = ds.shape
    nbytes = ds.size * ds.dtype.itemsize
    if not shape or nbytes <= _CHUNK_BYTES:
        yield ds[()]
        return
    step = max(1, _CHUNK_BYTES * shape[0] // nbytes)
    for start in range(0, shape[0], step):
        yield ds[start:start + step]


def _hash_dataset(h: Any, ds: h5py.Dataset) -> None:
    dt = ds.dtype
    info = h5py.check_string_dtype(dt)
    if (info is not None and info.length is None) or dt.kind == "O":
        h.update(f"str{ds.shape}".encode())
        for block in _blocks(ds):
            _hash_strings(h, np.ravel(block))
        return
    h.update(f"{dt.str}{ds.shape}".encode())
    for block in _blocks(ds):
        h.update(np.ascontiguousarray(block).reshape(-1).view(np.uint8))


def group_hash(root: h5py.Group, skip: frozenset[str], budget: codec.Budget) -> str:
    """:func:`tree_hash` of the tree a file holds under ``root``, streamed from the file;
    each dataset is charged to ``budget`` before it is read.

    Raises
    ------
    KeyError
        A link that does not resolve.
    ArtifactError
        From ``budget``: the datasets exceed it.
    """
    def file_value(h: Any, name: str, value: Any) -> None:
        if isinstance(value, h5py.Dataset):
            budget.charge(value, f"/{name}")
            _hash_dataset(h, value)
        else:
            h.update(_canonical(value))

    return _digest(_file_leaves(root, skip), file_value)
