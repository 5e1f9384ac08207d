"""Versioned, self-describing HDF5 artifacts, written atomically.

Every stage saves one file (``plan.h5``, ``route.h5``, ``synth.h5``,
``sim.h5``). A payload is a tree of nested mappings whose leaves are numpy
arrays (datasets) or scalars and strings (attributes). Every group carries
``encoding-type`` and ``encoding-version`` attributes, as anndata does; the
root also records the package version, the schema version, the provenance
of :class:`Meta` and its own content hash. ``docs/artifacts.md`` documents
each file.

Writes go to a temporary file in the same folder, then :func:`os.replace`
moves it into place, so a crash never leaves a half-written file under the
real name. Reads check every group against its declared layout
(:mod:`hierlt.artifacts.codec`) before they read its data.

Example
-------
>>> import numpy as np, tempfile, os
>>> d = tempfile.mkdtemp()
>>> meta = Meta(kind="plan", inputs_sha256="0" * 64)
>>> p = write(os.path.join(d, "x.h5"), {"cost": 3.0, "prefix": np.array([b"p1"])}, meta)
>>> read(p, "plan", validate=False).payload["cost"]
3.0
>>> read_meta(p) == meta
True
"""

from __future__ import annotations

import contextlib
import dataclasses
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

from ..errors import ArtifactError
from . import codec, digest

__all__ = ["SCHEMA_VERSION", "ENCODING_VERSIONS", "VOLATILE", "MAX_READ_BYTES", "Meta", "Artifact",
           "write", "read", "read_head", "read_meta", "load", "decode", "is_newer", "summary",
           "content_hash", "file_content_hash", "verify_content"]

#: Version of the overall artifact schema (root attr ``schema-version``).
SCHEMA_VERSION = "1.0"
#: ``encoding-version`` written for each artifact kind; readers accept the same major.
ENCODING_VERSIONS = codec.ENCODING_VERSIONS
#: Default limit on the bytes a read may allocate for datasets (see :func:`read`).
MAX_READ_BYTES = codec.MAX_READ_BYTES
#: Attribute names left out of the content hash (:mod:`hierlt.artifacts.digest`).
VOLATILE = digest.VOLATILE
_TYPE_PREFIX = codec.TYPE_PREFIX
_ENCODING_KEYS = digest.ENCODING_KEYS


def _package_version() -> str:
    from .. import __version__

    return __version__


@dataclass(frozen=True)
class Meta:
    """Provenance of an artifact (the root attributes).

    Every field but ``kind`` is stored as the root attribute of the same name
    with ``-`` for ``_`` (``inputs_sha256`` -> ``inputs-sha256``), so a new
    string field with a default extends the format without other changes.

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
    route_sha256 : str
        Checkpoints only: hash of the route's cells ('' otherwise).
    """

    kind: str
    inputs_sha256: str
    upstream_sha256: str = ""
    problem: str = ""
    route_sha256: str = ""

    @staticmethod
    def attr_names() -> dict[str, str]:
        """Field name -> root attribute name, for every field but ``kind``."""
        return {f.name: f.name.replace("_", "-") for f in dataclasses.fields(Meta)
                if f.name != "kind"}


#: Root attributes that describe the file rather than its content.
PROVENANCE = frozenset({*_ENCODING_KEYS, "hierlt-version", "schema-version", "content-sha256",
                        "created", *Meta.attr_names().values()})


@dataclass(frozen=True)
class Artifact:
    """An artifact read back: its payload tree, its provenance and its root attrs."""

    payload: dict[str, Any]
    meta: Meta
    content_sha256: str
    attrs: dict[str, Any]


# ---------------------------------------------------------------------------
# Content hash (hierlt.artifacts.digest): the same byte stream from a payload tree
# and from a file
# ---------------------------------------------------------------------------

def content_hash(tree: Mapping[str, Any]) -> str:
    """sha256 of a payload tree: names, dtypes, shapes and values of every leaf.

    Left out: the ``encoding-*`` attributes, the root provenance, and every
    leaf named in :data:`VOLATILE`, so that rerunning or resuming a stage with
    the same result does not make its downstream stale. String arrays hash
    their UTF-8 text, whatever their numpy dtype. :func:`file_content_hash`
    computes the same value from a file.
    """
    return digest.tree_hash(tree, PROVENANCE)


def file_content_hash(path: str | Path) -> str:
    """:func:`content_hash` recomputed from a file, streaming its datasets in chunks.

    Raises
    ------
    ArtifactError
        The file cannot be read.
    """
    path = Path(path)
    with _open(path) as f:
        return digest.group_hash(f, PROVENANCE, codec.Budget(str(path), None))


def verify_content(path: str | Path, kind: str | None = None) -> str:
    """Check that a file's content matches its stored ``content-sha256``.

    Returns
    -------
    str
        The content hash.

    Raises
    ------
    ArtifactError
        The artifact cannot be read, or its datasets or attributes were changed
        after it was written (for example edited with h5py).
    """
    stored = read_head(path, kind).content_sha256
    actual = file_content_hash(path)
    if actual != stored:
        raise ArtifactError(_EDITED.format(path=path))
    return stored


# ---------------------------------------------------------------------------
# Writing
# ---------------------------------------------------------------------------

def _write_tree(group: h5py.Group, tree: Mapping[str, Any], kind: str,
                copies: Mapping[str, tuple[Path, str]], at: str = "") -> None:
    etype = str(tree.get("encoding-type", f"{_TYPE_PREFIX}{kind}"))
    registered = codec.lookup(etype)
    _attr(group, "encoding-type", etype)
    _attr(group, "encoding-version", str(tree.get("encoding-version", registered.version
                                                  if registered else "1.0")))
    for key, value in tree.items():
        if key in _ENCODING_KEYS:
            continue
        if isinstance(value, Mapping):
            if f"{at}{key}" in copies and _copied(group, key, value, *copies[f"{at}{key}"]):
                continue
            _write_tree(group.create_group(key, track_order=True), value, f"{kind}.{key}",
                        copies, f"{at}{key}/")
        elif isinstance(value, np.ndarray):
            if digest.is_str_array(value):
                # str arrays, including empty object arrays, which h5py cannot type by itself
                value = value.astype(h5py.string_dtype())
            # gzip level 1 after the byte shuffle: the office's synth.h5 in 0.39 s against
            # 0.52 s at h5py's level 4, and 2 % larger (4.8 MB)
            big = value.size > 4096
            if big or not _small_dataset(group, key, value):
                group.create_dataset(key, data=value, compression="gzip" if big else None,
                                     compression_opts=1 if big else None, shuffle=big)
        elif isinstance(value, list | tuple):
            _attr(group, key, json.dumps(value))
            _attr(group, f"{key}.json", True)
        else:
            _attr(group, key, value)


#: Bytes up to which a dataset is stored in its object header (HDF5's compact layout,
#: at most 64 KiB): no data block to allocate, and faster to write and read.
COMPACT_BYTES = 16384
_DCPL: dict[bool, Any] = {}


def _small_dataset(group: h5py.Group, key: str, value: np.ndarray) -> bool:
    """Write a small numeric or boolean array with h5py's low-level calls, with the types
    and properties of ``group.create_dataset`` (up to :data:`COMPACT_BYTES`, in the
    compact layout): the 0.2 m maze's route checkpoint, 2,136 such datasets, in 0.47 s
    against 0.61 s. False, and nothing written, for the other arrays (strings, objects,
    no values, a name that is not plain ASCII)."""
    if value.dtype.kind not in "biuf" or value.size == 0 or not value.shape \
            or "/" in key or not key.isascii():
        return False
    data = np.ascontiguousarray(value)
    compact = data.nbytes <= COMPACT_BYTES
    if compact not in _DCPL:
        dcpl = h5py.h5p.create(h5py.h5p.DATASET_CREATE)
        dcpl.set_obj_track_times(False)  # as h5py's default, track_times=False
        if compact:
            dcpl.set_layout(h5py.h5d.COMPACT)
        _DCPL[compact] = dcpl
    dset = h5py.h5d.create(group.id, key.encode(), h5py.h5t.py_create(data.dtype, logical=True),
                           h5py.h5s.create_simple(data.shape), dcpl=_DCPL[compact])
    dset.write(h5py.h5s.ALL, h5py.h5s.ALL, data)
    return True


#: The attribute values written with h5py's low-level calls (:func:`_attr`): their numpy
#: type, and as h5py makes them, the file type (the logical one) and the memory type (the
#: bit-for-bit one)
_ATTR_TYPES = {t: (d, h5py.h5t.py_create(d, logical=True), h5py.h5t.py_create(d))
               for t, d in ((str, h5py.string_dtype()), (bool, np.dtype(np.bool_)),
                            (np.bool_, np.dtype(np.bool_)), (int, np.dtype(np.int64)),
                            (np.int64, np.dtype(np.int64)), (float, np.dtype(np.float64)),
                            (np.float64, np.dtype(np.float64)))}
_SCALAR = h5py.h5s.create(h5py.h5s.SCALAR)


def _attr(obj: h5py.Group, key: str, value: Any) -> None:
    """``obj.attrs[key] = value``. A str, a bool, an int64 or a float64, on a name not yet
    set, goes through h5py's low-level calls with the types h5py gives it (33
    against 70 µs: the 0.2 m maze's route checkpoint has 1,553 attributes); the rest
    through h5py."""
    types, name = _ATTR_TYPES.get(type(value)), key.encode()
    if types is None or (types[0].kind == "i" and not -2**63 <= value < 2**63) \
            or h5py.h5a.exists(obj.id, name):
        obj.attrs[key] = value
        return
    dtype, file_type, memory_type = types
    h5py.h5a.create(obj.id, name, file_type, _SCALAR).write(np.array(value, dtype=dtype),
                                                            mtype=memory_type)


def _copied(group: h5py.Group, key: str, tree: Mapping[str, Any], source: Path, name: str
            ) -> bool:
    """Copy group ``name`` of the artifact ``source`` to ``group[key]`` if that artifact
    holds ``tree`` there (its content-sha256 is that of ``{name: tree}``;
    the hash leaves out the :data:`VOLATILE` leaves, which are set from ``tree``). False,
    and nothing copied, if it does not or cannot be read."""
    volatile = [(leaf, v) for leaf, v in digest.leaves(tree, PROVENANCE)
                if leaf.rpartition("/")[2] in VOLATILE]
    if any(isinstance(v, np.ndarray) for _, v in volatile):
        return False
    try:
        with h5py.File(source, "r") as src:
            if src.attrs.get("content-sha256") != content_hash({name: tree}):
                return False
            src.copy(src[name], group, name=key)
    except (OSError, KeyError):
        return False
    for leaf, value in volatile:
        where, _, attr = leaf.rpartition("/")
        group[f"{key}/{where}" if where else key].attrs[attr] = value
    return True


def write(path: str | Path, payload: Mapping[str, Any], meta: Meta, *,
          copies: Mapping[str, tuple[str | Path, str]] | None = None) -> Path:
    """Write an artifact atomically.

    Parameters
    ----------
    path : str or Path
        Final file name. Its folder is created if needed.
    payload : mapping
        Tree of mappings; leaves are arrays (datasets) or scalars/strings/lists (attrs).
    meta : Meta
        Provenance written to the root attributes.
    copies : mapping, optional
        Groups of ``payload`` that another artifact holds already, by key path (for
        example ``"routes/p1->p2"``), as ``(file, group name in it)``: each is copied
        from there when that file's content-sha256 shows that it holds that group,
        else written. HDF5 copies the stored chunks: the 0.2 m maze's synth.h5 takes
        0.16 s from its route's checkpoint, against 0.69 s to write it.

    Returns
    -------
    Path
        ``path``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    _remove_orphans(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}-{secrets.token_hex(4)}")
    sha = content_hash(payload)
    try:
        with h5py.File(tmp, "w", track_order=True) as f:
            _write_tree(f, payload, meta.kind,
                        {at: (Path(src), name) for at, (src, name) in (copies or {}).items()})
            f.attrs["encoding-type"] = f"{_TYPE_PREFIX}{meta.kind}"
            f.attrs["encoding-version"] = ENCODING_VERSIONS[meta.kind]
            f.attrs["hierlt-version"] = _package_version()
            f.attrs["schema-version"] = SCHEMA_VERSION
            for name, attr in Meta.attr_names().items():
                f.attrs[attr] = getattr(meta, name)
            f.attrs["content-sha256"] = sha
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


# ---------------------------------------------------------------------------
# Reading
# ---------------------------------------------------------------------------

def _root(path: Path, f: h5py.File, kind: str | None) -> tuple[str, dict[str, Any]]:
    """Check the root attributes; return the kind found and the attrs."""
    attrs = {k: (v.item() if isinstance(v, np.generic) else v) for k, v in f.attrs.items()}
    etype = str(attrs.get("encoding-type", ""))
    if not etype.startswith(_TYPE_PREFIX):
        raise ArtifactError(f"{path}: not a hierlt artifact (encoding-type {etype!r})")
    found = etype[len(_TYPE_PREFIX):]
    if kind is not None and found in ENCODING_VERSIONS and found != kind:
        raise ArtifactError(f"{path}: expected a {kind} artifact, found {found}")
    version = str(attrs.get("encoding-version", "?"))
    why = codec.unreadable(found, version, ENCODING_VERSIONS.get(found))
    if why is not None:
        raise ArtifactError(f"{path}: {why}")
    schema = str(attrs.get("schema-version", SCHEMA_VERSION))
    if codec.major(schema) > codec.major(SCHEMA_VERSION):
        raise ArtifactError(f"{path}: written by a newer hierlt (schema-version {schema}; this "
                            f"hierlt reads up to {SCHEMA_VERSION})")
    return found, attrs


_EDITED = ("{path}: its content does not match its content-sha256 (edited after it was "
           "written?); delete it or rerun with --force")
#: What h5py raises on a corrupt or truncated file.
_H5_ERRORS = (OSError, KeyError, ValueError, TypeError, RuntimeError)


@contextlib.contextmanager
def _open(path: Path) -> Iterator[h5py.File]:
    """Open an artifact; any h5py error inside the block becomes an ArtifactError."""
    if not path.exists():
        raise ArtifactError(f"{path}: no such artifact")
    try:
        with h5py.File(path, "r") as f:
            yield f
    except ArtifactError:
        raise
    except _H5_ERRORS as err:
        raise ArtifactError(f"{path}: unreadable HDF5 artifact ({err})") from err


def _artifact(found: str, attrs: dict[str, Any], payload: dict[str, Any]) -> Artifact:
    meta = Meta(kind=found, **{name: str(attrs.get(attr, "")) for name, attr in
                               Meta.attr_names().items()})
    return Artifact(payload=payload, meta=meta,
                    content_sha256=str(attrs.get("content-sha256", "")), attrs=attrs)


def read_head(path: str | Path, kind: str | None = None) -> Artifact:
    """Read the root attributes only (no dataset): for staleness checks.

    Returns
    -------
    Artifact
        With an empty ``payload``.

    Raises
    ------
    ArtifactError
        As :func:`read`, for what the root attributes show.
    """
    path = Path(path)
    with _open(path) as f:
        found, attrs = _root(path, f, kind)
    return _artifact(found, attrs, {})


def read_meta(path: str | Path, kind: str | None = None) -> Meta:
    """The :class:`Meta` of an artifact, from its root attributes only."""
    return read_head(path, kind).meta


def is_newer(path: str | Path) -> bool:
    """Whether ``path`` is a hierlt artifact written by a newer hierlt.

    A stage that finds such a file must refuse to overwrite it unless forced.
    False for a missing, unreadable or foreign file (those may be replaced).
    """
    try:
        read_head(path)
    except ArtifactError as err:
        return "written by a newer hierlt" in str(err)
    return False


def read(path: str | Path, kind: str | None = None, *, validate: bool = True,
         verify: bool = False, max_bytes: int = MAX_READ_BYTES) -> Artifact:
    """Read an artifact, checking its kind, version and layout.

    Parameters
    ----------
    path : str or Path
        The HDF5 file.
    kind : str, optional
        Expected kind; ``None`` accepts any hierlt artifact.
    validate : bool
        Check every group against the layout of its ``encoding-type``
        (:mod:`hierlt.artifacts.codec`): attributes, dataset dtypes, shapes
        and value ranges. ``False`` reads any tree of groups.
    verify : bool
        Also check the data read against the stored ``content-sha256`` (the
        cost of one hash, since the data is in memory; see :func:`verify_content`).
    max_bytes : int
        Refuse to read datasets that declare more bytes than this in all, or
        that declare far more than the file stores, before allocating them.

    Raises
    ------
    ArtifactError
        Missing or unreadable file, a file of another kind, one written by a
        newer hierlt (unknown major ``encoding-version``), or one whose
        layout is not the declared one (the message names the HDF5 key).
    """
    path = Path(path)
    with _open(path) as f:
        found, attrs = _root(path, f, kind)
        payload = codec.Reader(str(path), max_bytes=max_bytes, validate=validate).tree(f)
    for key in PROVENANCE:
        payload.pop(key, None)
    art = _artifact(found, attrs, payload)
    if verify and content_hash(payload) != art.content_sha256:
        raise ArtifactError(_EDITED.format(path=path))
    return art


def load(path: str | Path, kind: str) -> Any:
    """Read and validate an artifact, then decode it with the registered decoders.

    Every group is decoded by the ``decode`` registered for its
    ``encoding-type`` (:func:`hierlt.artifacts.codec.register`), from the
    leaves up; without one, a group stays a payload tree.
    """
    return decode(read(path, kind))


def decode(art: Artifact) -> Any:
    """The object an artifact read back holds: its payload decoded from the leaves up by the
    ``decode`` registered for each group's ``encoding-type``, the root by its kind's."""
    return codec.decode_tree(art.payload, f"{_TYPE_PREFIX}{art.meta.kind}")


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
