"""The codec layer: one registry of group encodings, and a reader that checks them.

Every group of an artifact has an ``encoding-type`` attribute (for example
``hierlt.synth.steps``) and an ``encoding-version``. The registry maps each
type to its declared :class:`Layout` (the attributes, datasets and child
groups it must have) and, optionally, an encoder and a decoder of a Python
object, in the manner of anndata's ``_io/specs/registry.py``::

    @register("hierlt.synth.steps", "2.0")
    class StepsCodec:
        @staticmethod
        def encode(steps) -> dict: ...      # the group as a payload tree
        @staticmethod
        def decode(tree) -> list[StepController]: ...

The :class:`Reader` dispatches on the ``encoding-type`` attribute of each
group, never on its path. It checks a group's attributes, and every dataset's
dtype, rank, shape and declared size before it reads any data, then value
ranges and relations. Shape symbols (``"N"``, ``"K+1"``) are bound by the
first dataset that uses them and must agree everywhere else: file-wide, or
per group for the symbols a layout lists in ``local``. An unknown type, a
newer or older major version, or a layout mismatch raises :class:`ArtifactError`
naming the file and the HDF5 key. The layouts themselves are in
:mod:`hierlt.artifacts.layouts`.
"""

from __future__ import annotations

import fnmatch
import json
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import h5py
import numpy as np

from ..errors import ArtifactError

__all__ = ["TYPE_PREFIX", "ENCODING_VERSIONS", "MAX_READ_BYTES", "Attr", "Data", "Layout",
           "Codec", "define", "register", "lookup", "encode", "decode_tree", "major", "unreadable",
           "Budget", "Reader"]

TYPE_PREFIX = "hierlt."
#: ``encoding-version`` written for each artifact kind; readers accept the same major.
#: synth and checkpoint 2.0: a route's steps are packed (``hierlt.synth.steps`` 2.0).
ENCODING_VERSIONS = {"plan": "1.0", "route": "1.0", "synth": "2.0", "sim": "1.0",
                     "checkpoint": "2.0"}
#: Default limit on the dataset bytes one read may allocate (all datasets together).
MAX_READ_BYTES = 4 << 30
#: gzip compresses at most about 1032:1, so a dataset declaring more than this ratio of
#: its stored bytes (plus some slack) was never written: it would read as fill values.
_MAX_RATIO = 1100
_SLACK = 1 << 20
#: Largest attribute (bytes) a reader accepts.
_MAX_ATTR_BYTES = 64 << 20
_SYMBOL = re.compile(r"^([A-Za-z_]\w*)([+-]\d+)?$")


#: The command that writes each kind of artifact.
_WRITER = {"plan": "plan", "route": "route", "synth": "synthesize", "sim": "simulate",
           "checkpoint": "synthesize"}


def unreadable(etype: str, version: str, reads: str | None) -> str | None:
    """Why a group or file of kind ``etype`` at ``version`` is not for a reader of version
    ``reads`` (None: a kind it does not know), or None when the majors agree."""
    if reads is None or major(version) > major(reads):
        return (f"written by a newer hierlt ({etype} encoding-version {version}; this hierlt "
                f"reads up to {reads or '?'})")
    if major(version) < major(reads):
        stage = f"`hierltl {_WRITER[etype]}`" if etype in _WRITER else "the stage that wrote it"
        return (f"written by an older hierlt ({etype} encoding-version {version}; this hierlt "
                f"reads {major(reads)}.x): rerun {stage}")
    return None


def major(version: object) -> int:
    """Major number of a version string; unparsable versions count as newer than any."""
    try:
        return int(str(version).split(".")[0])
    except ValueError:
        return 10**9


# ---------------------------------------------------------------------------
# Declared layouts
# ---------------------------------------------------------------------------

Bound = float | str | None


@dataclass(frozen=True)
class Attr:
    """An expected attribute.

    Attributes
    ----------
    type : {"str", "int", "float", "bool", "list"}
        ``list`` is a JSON list attribute (with its ``<name>.json`` flag).
    optional : bool
    choices : tuple
        Allowed values (empty: any).
    min : float, optional
        Smallest allowed value of a number.
    length : str, optional
        Shape symbol bound to the length of a list.
    """

    type: str
    optional: bool = False
    choices: tuple[Any, ...] = ()
    min: float | None = None
    length: str | None = None


@dataclass(frozen=True)
class Data:
    """An expected dataset.

    Attributes
    ----------
    dtype : {"f", "i", "b", "str"}
        Float, integer (signed or not), bool, or variable-length string.
    shape : tuple of int or str
        Each entry a size, a symbol (``"N"``), or a symbol with an offset (``"K+1"``).
    min, max : float or str, optional
        Inclusive bounds of the values; a str is a symbol expression
        (``"M-1"``), checked only once that symbol is bound.
    finite : bool
        Reject NaN and infinities.
    optional : bool
    """

    dtype: str
    shape: tuple[int | str, ...]
    min: Bound = None
    max: Bound = None
    finite: bool = False
    optional: bool = False


@dataclass(frozen=True)
class Layout:
    """What a group of one ``encoding-type`` holds.

    Attributes
    ----------
    attrs : mapping of str to Attr
    datasets : mapping of str to Data
    groups : mapping of str to str
        Named child groups and the ``encoding-type`` (an fnmatch pattern) each
        must have; read in this order, so that their symbols are bound first.
    optional_groups : frozenset of str
        Names in ``groups`` that may be absent.
    children : str, optional
        ``encoding-type`` pattern of every other child group (any name); None
        allows no other child group.
    local : tuple of str
        Shape symbols bound anew in each group of this type.
    most : mapping of str to int
        The largest size accepted for some of the ``local`` symbols, checked before
        any data is read: what a small, well-compressed file could otherwise make a
        decoder build one Python object for, row by row.
    checks : tuple of callable
        ``check(tree) -> message or None`` on the group's tree once read.
    """

    attrs: Mapping[str, Attr] = field(default_factory=dict)
    datasets: Mapping[str, Data] = field(default_factory=dict)
    groups: Mapping[str, str] = field(default_factory=dict)
    optional_groups: frozenset[str] = frozenset()
    children: str | None = None
    local: tuple[str, ...] = ()
    most: Mapping[str, int] = field(default_factory=dict)
    checks: tuple[Callable[[Mapping[str, Any]], str | None], ...] = ()


@dataclass
class Codec:
    """The registry entry of one ``encoding-type``.

    Attributes
    ----------
    encoding_type : str
        The type, or an fnmatch pattern of types.
    version : str
        The ``encoding-version`` written; a reader accepts any of the same major.
    layout : Layout or None
        None reads the group as a tree without checks.
    encode : callable, optional
        ``encode(value) -> payload tree`` of the group.
    decode : callable, optional
        ``decode(tree) -> value``; the tree's child groups are decoded already.
    """

    encoding_type: str
    version: str
    layout: Layout | None = None
    encode: Callable[[Any], dict[str, Any]] | None = None
    decode: Callable[[Mapping[str, Any]], Any] | None = None


_CODECS: dict[str, Codec] = {}


def define(encoding_type: str, version: str, layout: Layout | None = None) -> Codec:
    """Declare an ``encoding-type`` with its layout (idempotent for the same version)."""
    codec = _CODECS.get(encoding_type)
    if codec is None:
        codec = _CODECS[encoding_type] = Codec(encoding_type, version)
    elif codec.version != version:
        raise ValueError(f"{encoding_type} is registered with version {codec.version}, "
                         f"not {version}")
    if layout is not None:
        codec.layout = layout
    return codec


def register(encoding_type: str, version: str) -> Callable[[type], type]:
    """Class decorator: register its ``encode`` and ``decode`` for ``encoding_type``.

    Either may be missing. The layout declared by :func:`define` stays the
    one a reader checks before it calls ``decode``.
    """
    def decorate(cls: type) -> type:
        codec = define(encoding_type, version)
        codec.encode = getattr(cls, "encode", None)
        codec.decode = getattr(cls, "decode", None)
        return cls

    return decorate


def lookup(encoding_type: str) -> Codec | None:
    """The codec of a type: an exact entry, else the first pattern that matches."""
    if encoding_type in _CODECS:
        return _CODECS[encoding_type]
    for pattern, codec in _CODECS.items():
        if any(c in pattern for c in "*?[") and fnmatch.fnmatchcase(encoding_type, pattern):
            return codec
    return None


def encode(encoding_type: str, value: Any) -> dict[str, Any]:
    """The payload tree of ``value`` by the registered encoder, stamped with its type."""
    codec = lookup(encoding_type)
    if codec is None or codec.encode is None:
        raise KeyError(f"no encoder registered for {encoding_type}")
    tree = dict(codec.encode(value))
    tree["encoding-type"], tree["encoding-version"] = encoding_type, codec.version
    return tree


def decode_tree(tree: Mapping[str, Any], encoding_type: str | None = None) -> Any:
    """Decode a read payload tree from the leaves up with the registered decoders."""
    etype = str(tree.get("encoding-type", encoding_type or ""))
    out = {k: decode_tree(v) if isinstance(v, Mapping) else v for k, v in tree.items()}
    codec = lookup(etype)
    return codec.decode(out) if codec is not None and codec.decode is not None else out


# ---------------------------------------------------------------------------
# Reading
# ---------------------------------------------------------------------------

class Budget:
    """Declared sizes checked before any dataset is allocated.

    Parameters
    ----------
    path : str
        File name, for messages.
    max_bytes : int or None
        Total bytes all datasets may declare; None checks only that each
        dataset stores what it declares (see ``_MAX_RATIO``).
    """

    def __init__(self, path: str, max_bytes: int | None) -> None:
        self.path, self.max_bytes, self.used = path, max_bytes, 0

    def charge(self, ds: h5py.Dataset, key: str) -> None:
        declared = int(np.prod(ds.shape, dtype=object)) * ds.dtype.itemsize
        stored = ds.id.get_storage_size()
        if declared > _MAX_RATIO * stored + _SLACK:
            raise ArtifactError(f"{self.path}:{key}: declares {declared:,} bytes ({ds.shape} "
                                f"{ds.dtype}) but stores only {stored:,}; refusing to read it")
        self.used += declared
        if self.max_bytes is not None and self.used > self.max_bytes:
            raise ArtifactError(f"{self.path}:{key}: the datasets declare {self.used:,} bytes, "
                                f"over the read limit of {self.max_bytes:,}")


def _dtype_ok(kind: str, dt: np.dtype) -> bool:
    if kind == "str":
        info = h5py.check_string_dtype(dt)
        return info is not None and info.length is None
    return dt.kind in {"f": "f", "i": "iu", "b": "b"}[kind]


_DTYPE_NAMES = {"f": "float", "i": "integer", "b": "bool", "str": "string"}


def _attr_ok(spec: Attr, value: Any) -> bool:
    if spec.type == "list":
        return isinstance(value, list)
    if spec.type == "str":
        return isinstance(value, str)
    if spec.type == "bool":
        return isinstance(value, bool | np.bool_)
    if spec.type == "int":
        return isinstance(value, int | np.integer) and not isinstance(value, bool | np.bool_)
    return isinstance(value, float | int | np.floating | np.integer) and not isinstance(
        value, bool | np.bool_)


class Reader:
    """Reads groups into payload trees, dispatching on their ``encoding-type``.

    Parameters
    ----------
    path : str
        The file's name, for messages.
    max_bytes : int
        See :class:`Budget`.
    validate : bool
        Check every group against the layout of its type; ``False`` reads any
        tree (the size checks still hold).
    """

    def __init__(self, path: str, *, max_bytes: int = MAX_READ_BYTES,
                 validate: bool = True) -> None:
        self.path = path
        self.budget = Budget(path, max_bytes)
        self.validate = validate
        self.symbols: dict[str, int] = {}
        self.origin: dict[str, str] = {}     # symbol -> the key that bound it

    def fail(self, key: str, message: str) -> ArtifactError:
        return ArtifactError(f"{self.path}:{key}: {message}")

    # -- dispatch ----------------------------------------------------------
    def tree(self, group: h5py.Group) -> dict[str, Any]:
        """Read one group (and its children) into a payload tree."""
        if not self.validate:
            return self._generic(group)
        etype = str(group.attrs.get("encoding-type", ""))
        version = str(group.attrs.get("encoding-version", "?"))
        codec = lookup(etype)
        if codec is None:
            raise self.fail(group.name, f"unknown encoding-type {etype!r} (written by a newer "
                                        f"hierlt, or not a hierlt group)")
        why = unreadable(etype, version, codec.version)
        if why is not None:
            raise self.fail(group.name, why)
        if codec.layout is None:
            return self._generic(group)
        return self._group(group, codec.layout)

    # -- leaves ------------------------------------------------------------
    def _attrs(self, group: h5py.Group) -> dict[str, Any]:
        out: dict[str, Any] = {}
        attrs = {}
        for key in group.attrs:
            if group.attrs.get_id(key).get_storage_size() > _MAX_ATTR_BYTES:
                raise self.fail(f"{group.name}@{key}", "attribute larger than "
                                                      f"{_MAX_ATTR_BYTES:,} bytes")
            attrs[key] = group.attrs[key]
        for key, value in attrs.items():
            if key.endswith(".json"):
                continue
            if attrs.get(f"{key}.json", False):
                try:
                    out[key] = json.loads(value)
                except (TypeError, ValueError) as err:
                    raise self.fail(f"{group.name}@{key}", f"not JSON ({err})") from err
            elif isinstance(value, np.generic):
                out[key] = value.item()
            else:
                out[key] = value
        return out

    def _data(self, ds: h5py.Dataset) -> Any:
        self.budget.charge(ds, ds.name)
        data = ds[()]
        if ds.dtype.kind == "O":
            data = np.array([v.decode() if isinstance(v, bytes) else v for v in
                             np.ravel(data)], dtype=object).reshape(ds.shape)
        return data

    def _items(self, group: h5py.Group) -> list[tuple[str, h5py.Group | h5py.Dataset]]:
        """The members of a group; a link that resolves to nothing is an error."""
        out = []
        for name in group:
            item = group.get(name)
            if not isinstance(item, h5py.Group | h5py.Dataset):
                raise self.fail(f"{group.name.rstrip('/')}/{name}", "unreadable link")
            out.append((name, item))
        return out

    def _generic(self, group: h5py.Group) -> dict[str, Any]:
        out = self._attrs(group)
        for key, item in self._items(group):
            out[key] = self._generic(item) if isinstance(item, h5py.Group) else self._data(item)
        return out

    # -- checked groups ----------------------------------------------------
    def _size(self, dim: int | str, local: dict[str, int | None], key: str,
              actual: int | None) -> int | None:
        """The size a shape entry or bound stands for; binds it from ``actual`` if unbound.

        ``local`` holds the group's local symbols (None while unbound).
        """
        if isinstance(dim, int):
            return dim
        m = _SYMBOL.match(dim)
        if m is None:
            raise ValueError(f"bad shape symbol {dim!r}")
        name, offset = m[1], int(m[2] or 0)
        scope: dict[str, Any] = local if name in local else self.symbols
        if scope.get(name) is None:
            if actual is None or actual - offset < 0:
                return None
            scope[name] = actual - offset
            self.origin[name] = key
        return int(scope[name]) + offset

    def _from(self, dim: int | str) -> str:
        m = _SYMBOL.match(str(dim))
        origin = self.origin.get(m[1]) if m else None
        return f" (as at {origin})" if origin else ""

    def _check_data(self, ds: h5py.Dataset, spec: Data, local: dict[str, int | None],
                    most: Mapping[str, int]) -> Any:
        key = ds.name
        if not _dtype_ok(spec.dtype, ds.dtype):
            raise self.fail(key, f"expected a {_DTYPE_NAMES[spec.dtype]} dataset, found "
                                 f"dtype {ds.dtype}")
        if len(ds.shape) != len(spec.shape):
            raise self.fail(key, f"expected {len(spec.shape)} dimensions, found shape {ds.shape}")
        for axis, (dim, actual) in enumerate(zip(spec.shape, ds.shape, strict=True)):
            want = self._size(dim, local, key, actual)
            if want != actual:
                raise self.fail(key, f"shape {ds.shape}: axis {axis} should be {dim} = {want}"
                                     f"{self._from(dim)}")
        for name, limit in most.items():
            if (local.get(name) or 0) > limit:
                raise self.fail(key, f"{name} = {local[name]:,} is more than this hierlt reads "
                                     f"({limit:,})")
        data = self._data(ds)
        if spec.dtype in ("f", "i") and data.size:
            self._check_range(key, data, spec, local)
        return data

    def _check_range(self, key: str, data: np.ndarray, spec: Data, local: dict[str, int | None]
                     ) -> None:
        if spec.finite and not np.isfinite(data).all():
            raise self.fail(key, "holds NaN or infinite values")
        for bound, bad, word in ((spec.min, data.min(), "below"), (spec.max, data.max(), "above")):
            if bound is None:
                continue
            limit = bound if not isinstance(bound, str) else self._size(bound, local, key, None)
            if limit is not None and (bad < limit if word == "below" else bad > limit):
                raise self.fail(key, f"value {bad} {word} the allowed {bound} = {limit}")

    def _check_attrs(self, group: h5py.Group, out: Mapping[str, Any], layout: Layout,
                     local: dict[str, int | None]) -> None:
        for name, spec in layout.attrs.items():
            key = f"{group.name}@{name}"
            if name not in out:
                if spec.optional:
                    continue
                raise self.fail(key, "missing attribute")
            value = out[name]
            if not _attr_ok(spec, value):
                raise self.fail(key, f"expected a {spec.type}, found {value!r:.60}")
            if spec.choices and value not in spec.choices:
                raise self.fail(key, f"{value!r:.60} is not one of {', '.join(map(str, spec.choices))}")
            if spec.min is not None and not value >= spec.min:
                raise self.fail(key, f"{value} is below {spec.min}")
            if spec.length is not None:
                want = self._size(spec.length, local, key, len(value))
                if want != len(value):
                    raise self.fail(key, f"has {len(value)} entries, expected {spec.length} = "
                                         f"{want}{self._from(spec.length)}")

    def _group(self, group: h5py.Group, layout: Layout) -> dict[str, Any]:
        scope: dict[str, int | None] = dict.fromkeys(layout.local)
        out = self._attrs(group)
        self._check_attrs(group, out, layout, scope)
        members = dict(self._items(group))
        for name, spec in layout.datasets.items():
            item = members.get(name)
            if not isinstance(item, h5py.Dataset):
                if item is None and spec.optional:
                    continue
                raise self.fail(f"{group.name.rstrip('/')}/{name}", "missing dataset")
            out[name] = self._check_data(item, spec, scope, layout.most)
        for name, pattern in layout.groups.items():
            item = members.get(name)
            if not isinstance(item, h5py.Group):
                if item is None and name in layout.optional_groups:
                    continue
                raise self.fail(f"{group.name.rstrip('/')}/{name}", "missing group")
            out[name] = self._child(item, pattern)
        for name, item in members.items():
            if name in out:
                continue
            if isinstance(item, h5py.Dataset):
                out[name] = self._data(item)           # a field of a newer minor version
            elif layout.children is None:
                raise self.fail(item.name, "unexpected group")
            else:
                out[name] = self._child(item, layout.children)
        for check in layout.checks:
            message = check(out)
            if message:
                raise self.fail(group.name, message)
        return out

    def _child(self, group: h5py.Group, pattern: str) -> dict[str, Any]:
        etype = str(group.attrs.get("encoding-type", ""))
        if not fnmatch.fnmatchcase(etype, pattern) and lookup(etype) is not None:
            raise self.fail(group.name, f"expected a group of encoding-type {pattern}, "
                                        f"found {etype}")
        return self.tree(group)

