"""HDF5 artifacts: self-describing, versioned, atomically written; stage staleness.

The atomicity tests kill a real writer process in the middle of a write
(SIGKILL) or interrupt it (SIGINT, as Ctrl-C does) and check that the real
file name holds either nothing or the previous complete artifact.
"""

from __future__ import annotations

import dataclasses
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

import hierlt
from hierlt import artifacts
from hierlt.artifacts import (
    ENCODING_VERSIONS,
    SCHEMA_VERSION,
    VOLATILE,
    Meta,
    codec,
    content_hash,
    file_content_hash,
    is_newer,
    read_head,
    read_meta,
    summary,
    verify_content,
    write,
)
from hierlt.artifacts import read as read_checked
from hierlt.errors import ArtifactError
from hierlt.pipeline import Run
from hierlt.problem import load_problem

SHA = "ab" * 32


def read(path, kind=None):
    """Read any payload tree (these tests write free-form trees, not the stage layouts)."""
    return read_checked(path, kind, validate=False)


def _payload() -> dict:
    return {
        "cost": 3.5,
        "count": 7,
        "ok": True,
        "name": "office",
        "pairs": [["p1", "p2"], ["p2", "p4"]],
        "tuple": (1, 2),
        "plan": {
            "encoding-type": "hierlt.plan.lasso",
            "encoding-version": "1.2",
            "prefix": np.array(["p1", "p2"], dtype=object),
            "unicode": np.array([["a", "bc"], ["d", "é"]]),
            "empty_names": np.array([], dtype=object),
            "weights": np.arange(6, dtype=float).reshape(2, 3),
            "big": np.arange(10_000, dtype=np.int64),
            "mask": np.array([True, False]),
            "nested": {"deeper": {"x": np.int8(3), "values": np.array([1, 2], dtype=np.int16)}},
        },
    }


@pytest.fixture()
def written(tmp_path: Path) -> tuple[Path, dict]:
    payload = _payload()
    path = write(tmp_path / "out" / "plan.h5", payload, Meta("plan", SHA, "cd" * 32, "office"))
    return path, payload


# ---------------------------------------------------------------------------
# Round trip and self-description
# ---------------------------------------------------------------------------

def test_round_trip(written) -> None:
    path, payload = written
    art = read(path, "plan")
    p = art.payload
    assert (p["cost"], p["count"], p["ok"], p["name"]) == (3.5, 7, True, "office")
    assert p["pairs"] == [["p1", "p2"], ["p2", "p4"]] and p["tuple"] == [1, 2]
    plan = p["plan"]
    assert plan["prefix"].tolist() == ["p1", "p2"]
    assert plan["unicode"].tolist() == [["a", "bc"], ["d", "é"]]
    assert plan["empty_names"].shape == (0,)
    np.testing.assert_array_equal(plan["weights"], payload["plan"]["weights"])
    np.testing.assert_array_equal(plan["big"], payload["plan"]["big"])
    assert plan["big"].dtype == np.int64 and plan["mask"].dtype == np.bool_
    assert plan["nested"]["deeper"]["x"] == 3
    assert plan["nested"]["deeper"]["values"].dtype == np.int16
    assert art.meta == Meta("plan", SHA, "cd" * 32, "office")
    assert art.content_sha256 == content_hash(payload)
    # root provenance is not part of the payload
    assert not {"hierlt-version", "content-sha256", "created"} & set(p)


def test_order_of_groups_is_kept(tmp_path: Path) -> None:
    """Groups read back in the order written (routes stay in the plan's pair order)."""
    names = ["p4->p3", "p1->p2", "p3->p2", "p2->p4"]
    tree = {"routes": {n: {"cells": np.zeros((2, 2), dtype=np.int64)} for n in names}}
    path = write(tmp_path / "route.h5", tree, Meta("route", SHA))
    assert list(read(path, "route").payload["routes"]) == ["encoding-type", "encoding-version",
                                                           *names]


def _route(seed: int, seconds: float) -> dict:
    """A payload group with datasets, nested groups, attributes and a volatile leaf."""
    rng = np.random.default_rng(seed)
    return {"encoding-type": "hierlt.test.route", "seconds": seconds, "iterations": seed,
            "steps": {str(k): {"lower": rng.random((50, 3)), "valid": rng.random(50) > 0.5}
                      for k in range(12)}}


def _routes_file(tmp_path: Path, copies: dict | None, routes: dict) -> Path:
    path = tmp_path / "synth.h5"
    path.unlink(missing_ok=True)
    return write(path, {"routes": routes, "n": 2}, Meta("route", SHA), copies=copies)


@pytest.mark.parametrize("tampered", [False, True])
def test_a_group_is_copied_from_the_artifact_that_holds_it(tmp_path: Path, tampered) -> None:
    """The source's content-sha256 decides: the copy is the source's stored group (a source
    edited behind its hash shows it), in its order (12 steps: "10" after "9"), with the
    payload's volatile leaves."""
    a = _route(1, seconds=9.0)
    src = write(tmp_path / "a.done.h5", {"route": a}, Meta("checkpoint", SHA))
    if tampered:
        with h5py.File(src, "r+") as f:
            f["route/steps/1/lower"][0, 0] = -1.0
    routes = {"a": {**a, "seconds": 2.5}, "b": _route(2, seconds=1.0)}
    path = _routes_file(tmp_path, {"routes/a": (src, "route")}, routes)
    want = content_hash({"routes": routes, "n": 2})
    assert (file_content_hash(path) != want) == tampered
    got = read(path, "route").payload["routes"]
    assert got["a"]["seconds"] == 2.5 and got["a"]["iterations"] == 1
    assert list(got["a"]["steps"]) == ["encoding-type", "encoding-version",
                                       *map(str, range(12))]


@pytest.mark.parametrize("source", ["other", "more", "missing", "garbage"])
def test_a_group_is_written_when_its_source_does_not_hold_it(tmp_path: Path, source) -> None:
    """Another route's checkpoint, one with more in it, none, or not HDF5: written anew."""
    src = tmp_path / "a.done.h5"
    a = _route(1, seconds=9.0)
    if source == "other":
        write(src, {"route": _route(3, seconds=9.0)}, Meta("checkpoint", SHA))
    elif source == "more":
        write(src, {"route": a, "extra": {"x": np.zeros(3)}}, Meta("checkpoint", SHA))
    elif source == "garbage":
        src.write_bytes(b"not hdf5")
    routes = {"a": a, "b": _route(2, seconds=1.0)}
    path = _routes_file(tmp_path, {"routes/a": (src, "route")}, routes)
    assert file_content_hash(path) == content_hash({"routes": routes, "n": 2})
    assert read(path, "route").payload["routes"]["a"]["seconds"] == 9.0


def test_root_attributes_describe_the_file(written) -> None:
    path, payload = written
    with h5py.File(path, "r") as f:
        a = dict(f.attrs)
    assert a["encoding-type"] == "hierlt.plan"
    assert a["encoding-version"] == ENCODING_VERSIONS["plan"]
    assert a["hierlt-version"] == hierlt.__version__
    assert a["schema-version"] == SCHEMA_VERSION
    assert a["inputs-sha256"] == SHA and a["upstream-sha256"] == "cd" * 32
    assert a["content-sha256"] == content_hash(payload)
    assert a["problem"] == "office"
    time.strptime(a["created"], "%Y-%m-%dT%H:%M:%S%z")


def test_every_group_has_an_encoding(written) -> None:
    path, _ = written
    groups: dict[str, dict] = {}

    def visit(name: str, obj) -> None:          # returning a value would stop the visit
        if isinstance(obj, h5py.Group):
            groups[name] = dict(obj.attrs)

    with h5py.File(path, "r") as f:
        f.visititems(visit)
    assert set(groups) == {"plan", "plan/nested", "plan/nested/deeper"}
    for name, attrs in groups.items():
        assert attrs["encoding-type"].startswith("hierlt."), name
        assert attrs["encoding-version"], name
    assert groups["plan"]["encoding-type"] == "hierlt.plan.lasso"     # given in the payload
    assert groups["plan"]["encoding-version"] == "1.2"
    assert groups["plan/nested/deeper"]["encoding-type"] == "hierlt.plan.plan.nested.deeper"


def test_large_datasets_are_compressed(written) -> None:
    path, _ = written
    with h5py.File(path, "r") as f:
        assert f["plan/big"].compression == "gzip"
        assert f["plan/weights"].compression is None


_SMALL = {"b": np.array([True, False, True]), "i1": np.arange(-3, 3, dtype=np.int8),
          "u2": np.arange(6, dtype=np.uint16).reshape(2, 3), "i8": np.arange(24).reshape(2, 3, 4),
          "f4": np.linspace(0, 1, 5, dtype=np.float32), "be": np.arange(3, dtype=">f8"),
          "f8": np.random.default_rng(1).random((7, 3)), "strided": np.arange(20.0)[::3],
          "wide": np.random.default_rng(2).random(4096),  # 32 KiB: contiguous, uncompressed
          "empty": np.zeros((0, 3)), "scalar": np.array(2.5), "c": np.array([1 + 2j]),
          "a/b": np.arange(3), "é": np.arange(2)}


def test_small_datasets_are_written_as_h5py_writes_them(tmp_path: Path) -> None:
    """The low-level path of small numeric arrays against h5py's create_dataset: the same
    HDF5 type, shape, values and properties, compact up to COMPACT_BYTES; arrays it
    does not take (complex, empty, 0-d, a path or a non-ASCII name) are h5py's."""
    from hierlt.artifacts import store

    with h5py.File(tmp_path / "a.h5", "w") as fa, h5py.File(tmp_path / "b.h5", "w") as fb:
        taken = {key: store._small_dataset(fa, key, v) for key, v in _SMALL.items()}
        for key, v in _SMALL.items():
            if not taken[key]:
                fa.create_dataset(key, data=v)
            fb.create_dataset(key, data=v)
        assert [k for k, t in taken.items() if not t] == ["empty", "scalar", "c", "a/b", "é"]
        for key, v in _SMALL.items():
            a, b = fa[key], fb[key]
            assert a.id.get_type().equal(b.id.get_type()) and a.dtype == b.dtype, key
            assert a.shape == b.shape == v.shape and a.compression is None, key
            np.testing.assert_array_equal(a[()], v)
            pa = a.id.get_create_plist()
            assert h5py.h5o.get_info(a.id).ctime == h5py.h5o.get_info(b.id).ctime == 0, key
            small = taken[key] and v.nbytes <= store.COMPACT_BYTES
            assert pa.get_layout() == (h5py.h5d.COMPACT if small else h5py.h5d.CONTIGUOUS), key
        assert h5py.check_enum_dtype(fa["b"].dtype) == h5py.check_enum_dtype(fb["b"].dtype)


_ATTRS = {"s": "route p1->p2", "u": "héllo ✓", "empty": "", "t": True, "f": False,
          "i": -7, "big": 2**62, "x": 0.1, "inf": float("inf"), "nf": np.float64(2.5),
          "ni": np.int64(-3), "nb": np.bool_(True), "n32": np.float32(1.5), "tuple": (1, 2),
          "é": 1.0}


def test_attributes_are_written_as_h5py_writes_them(tmp_path: Path) -> None:
    """The low-level path of scalar attributes against h5py's ``attrs[key] = value``: the
    same HDF5 type, shape and value; what it does not take (float32, a tuple, a non-ASCII
    name, an int beyond int64) and a name already set go through h5py."""
    from hierlt.artifacts import store

    with h5py.File(tmp_path / "a.h5", "w") as fa, h5py.File(tmp_path / "b.h5", "w") as fb:
        for key, v in _ATTRS.items():
            store._attr(fa, key, v)
            fb.attrs[key] = v
        store._attr(fa, "s", "again")  # replaced, as h5py replaces it
        fb.attrs["s"] = "again"
        for key in _ATTRS:
            a, b = fa.attrs.get_id(key), fb.attrs.get_id(key)
            assert a.get_type().equal(b.get_type()) and a.shape == b.shape, key
            assert type(fa.attrs[key]) is type(fb.attrs[key]), key
            np.testing.assert_array_equal(fa.attrs[key], fb.attrs[key])
        assert h5py.check_enum_dtype(fa.attrs.get_id("t").dtype) == \
            h5py.check_enum_dtype(fb.attrs.get_id("t").dtype)
        for key in ("s", "é"):  # the character set of the name
            assert h5py.h5a.get_info(fa.id, key.encode()).cset == \
                h5py.h5a.get_info(fb.id, key.encode()).cset, key
        rng = np.random.default_rng(4)  # strings of every length, ASCII and not
        words = ["".join(map(chr, rng.integers(32, 0x3000 if k % 2 else 127, k % 97)))
                 for k in range(300)]
        for k, word in enumerate(words):
            store._attr(fa, f"w{k}", word)
        assert [fa.attrs[f"w{k}"] for k in range(300)] == words
        for f in (fa, fb):  # h5py has no type for it: the same error
            with pytest.raises(TypeError, match="no native HDF5 equivalent"):
                store._attr(f, "huge", 2**70) if f is fa else f.attrs.__setitem__("huge", 2**70)


def test_content_hash() -> None:
    a = _payload()
    assert content_hash(a) == content_hash(_payload())
    assert content_hash(dict(reversed(list(a.items())))) == content_hash(a)   # key order
    b = _payload()
    b["plan"]["weights"] = b["plan"]["weights"].astype(np.float32)
    assert content_hash(b) != content_hash(a)                                # dtype
    c = _payload()
    c["plan"]["weights"] = c["plan"]["weights"].reshape(3, 2)
    assert content_hash(c) != content_hash(a)                                # shape
    d = _payload()
    d["cost"] = 3.25
    assert content_hash(d) != content_hash(a)                                # value
    e = _payload()
    e["plan"]["weight"] = e["plan"].pop("weights")
    assert content_hash(e) != content_hash(a)                                # name


def test_file_content_hash_equals_the_payload_hash(written) -> None:
    """The stored hash can be recomputed from the file alone: every leaf kind round-trips."""
    path, payload = written
    assert file_content_hash(path) == content_hash(payload) == read(path).content_sha256
    assert verify_content(path) == content_hash(payload)


def test_string_arrays_hash_their_text() -> None:
    """Object arrays hash their strings, not their pointers: the same in every process."""
    a = {"x": np.array(["p1", "p22"], dtype=object)}
    assert content_hash(a) == content_hash({"x": np.array(["p1", "p22"])})
    assert content_hash(a) != content_hash({"x": np.array(["p1", "p2"], dtype=object)})
    assert content_hash(a) != content_hash({"x": np.array(["p1p", "22"], dtype=object)})
    other = subprocess.run([sys.executable, "-c", "import numpy as np; from hierlt.artifacts "
                            "import content_hash; print(content_hash({'x': np.array(['p1', 'p22'], "
                            "dtype=object)}))"], capture_output=True, text=True, check=True)
    assert other.stdout.strip() == content_hash(a)


def test_volatile_leaves_are_not_hashed() -> None:
    assert {"seconds", "reach_pairs"} <= VOLATILE
    base = {"seconds": 1.0, "r": {"reach_pairs": 10, "iterations": 3, "seconds": 2.0}}
    same = {"seconds": 9.0, "r": {"reach_pairs": 99, "iterations": 3, "seconds": 0.5}}
    assert content_hash(base) == content_hash(same)
    assert content_hash(base) != content_hash({**base, "r": {**base["r"], "iterations": 4}})
    # nor the encoding attributes, which a file always has and a payload may not
    assert content_hash({"r": {"encoding-type": "hierlt.x", "a": 1}}) == content_hash({"r": {"a": 1}})


def test_edited_file_fails_verify_content(written) -> None:
    path, _ = written
    with h5py.File(path, "a") as f:
        f["plan/weights"][0, 0] = -1.0
    with pytest.raises(ArtifactError, match="does not match its content-sha256"):
        verify_content(path)


# ---------------------------------------------------------------------------
# Metadata-only reads
# ---------------------------------------------------------------------------

def test_read_meta_reads_no_dataset(written, monkeypatch) -> None:
    path, _ = written

    def no(*args, **kwargs):
        raise AssertionError("a dataset was read")

    monkeypatch.setattr(h5py.Dataset, "__getitem__", no)
    monkeypatch.setattr(codec.Reader, "tree", no)
    assert read_meta(path) == Meta("plan", SHA, "cd" * 32, "office")
    head = read_head(path, "plan")
    assert head.payload == {} and head.content_sha256 == content_hash(_payload())
    assert head.attrs["hierlt-version"] == hierlt.__version__
    with pytest.raises(ArtifactError, match="expected a route artifact"):
        read_meta(path, "route")


def test_meta_fields_map_to_root_attributes() -> None:
    """A new Meta field is one more root attribute, read back by read_meta."""
    assert Meta.attr_names() == {"inputs_sha256": "inputs-sha256",
                                 "upstream_sha256": "upstream-sha256", "problem": "problem",
                                 "route_sha256": "route-sha256"}


def test_is_newer(written, tmp_path: Path) -> None:
    path, _ = written
    assert not is_newer(path)
    _set_attr(path, "encoding-version", "2.0")
    assert is_newer(path)
    assert not is_newer(tmp_path / "none.h5")


# ---------------------------------------------------------------------------
# The codec registry
# ---------------------------------------------------------------------------

@pytest.fixture()
def registry(monkeypatch):
    """A scratch copy of the registry, restored after the test."""
    monkeypatch.setattr(codec, "_CODECS", {k: dataclasses.replace(c) for k, c in
                                           codec._CODECS.items()})
    return codec


def test_registered_codec_round_trip(registry, tmp_path: Path) -> None:
    """A registered encoder and decoder; the reader checks the declared layout first."""
    registry.define("hierlt.test.point", "1.0", codec.Layout(
        attrs={"name": codec.Attr("str")}, datasets={"xy": codec.Data("f", ("n",))}))
    registry.define("hierlt.plan", "1.0", codec.Layout(children="hierlt.test.*"))
    registry.lookup("hierlt.plan").decode = None       # a root of test groups, not a plan

    @registry.register("hierlt.test.point", "1.0")
    class Point:
        def __init__(self, name: str, xy: np.ndarray) -> None:
            self.name, self.xy = name, xy

        @staticmethod
        def encode(p: Point) -> dict:
            return {"name": p.name, "xy": p.xy}

        @staticmethod
        def decode(tree) -> Point:
            return Point(tree["name"], tree["xy"])

    tree = {"a": registry.encode("hierlt.test.point", Point("a", np.array([1.0, 2.0]))),
            "b": registry.encode("hierlt.test.point", Point("b", np.array([3.0, 4.0])))}
    assert tree["a"]["encoding-type"] == "hierlt.test.point"
    path = write(tmp_path / "plan.h5", tree, Meta("plan", SHA))
    loaded = artifacts.load(path, "plan")
    assert isinstance(loaded["a"], Point) and loaded["b"].xy.tolist() == [3.0, 4.0]
    with h5py.File(path, "a") as f:                    # the layout binds n across groups
        del f["b/xy"]
        f["b/xy"] = np.zeros(3)
    with pytest.raises(ArtifactError, match=r"plan.h5:/b/xy: shape \(3,\): axis 0 should be n = 2"):
        artifacts.load(path, "plan")


def test_reader_dispatches_on_the_type_not_the_path(registry, tmp_path: Path) -> None:
    registry.define("hierlt.test.one", "1.0", codec.Layout(attrs={"one": codec.Attr("int")}))
    registry.define("hierlt.test.two", "1.0", codec.Layout(attrs={"two": codec.Attr("int")}))
    registry.define("hierlt.plan", "1.0", codec.Layout(children="hierlt.test.*"))
    tree = {"x": {"encoding-type": "hierlt.test.two", "two": 2},
            "y": {"encoding-type": "hierlt.test.one", "one": 1}}
    path = write(tmp_path / "plan.h5", tree, Meta("plan", SHA))
    assert read_checked(path, "plan").payload["x"]["two"] == 2
    _set_attr_at(path, "x", "encoding-type", "hierlt.test.one")     # now x must have `one`
    with pytest.raises(ArtifactError, match="plan.h5:/x@one: missing attribute"):
        read_checked(path, "plan")
    _set_attr_at(path, "x", "encoding-type", "hierlt.test.three")
    with pytest.raises(ArtifactError, match="plan.h5:/x: unknown encoding-type 'hierlt.test.three'"):
        read_checked(path, "plan")


def test_define_refuses_two_versions(registry) -> None:
    registry.define("hierlt.test.v", "1.0")
    with pytest.raises(ValueError, match="registered with version 1.0"):
        registry.define("hierlt.test.v", "2.0")
    registry.define("hierlt.test.part.[0-9][0-9]", "1.0")   # a pattern of types
    assert registry.lookup("hierlt.test.part.42") is not None
    assert registry.lookup("hierlt.test.part.x") is None


def _set_attr_at(path: Path, key: str, name: str, value: str) -> None:
    with h5py.File(path, "a") as f:
        f[key].attrs[name] = value


# ---------------------------------------------------------------------------
# Reading: kinds, versions, broken files
# ---------------------------------------------------------------------------

def _set_attr(path: Path, key: str, value: str) -> None:
    with h5py.File(path, "a") as f:
        f.attrs[key] = value


@pytest.mark.parametrize("version", ["2.0", "10.1", "x"], ids=["major-2", "major-10", "garbage"])
def test_newer_major_version_is_refused(written, version: str) -> None:
    path, _ = written
    _set_attr(path, "encoding-version", version)
    with pytest.raises(ArtifactError, match="written by a newer hierlt") as info:
        read(path, "plan")
    assert version in str(info.value) and info.value.exit_code == 2


def test_newer_minor_version_is_read(written) -> None:
    path, _ = written
    _set_attr(path, "encoding-version", "1.9")
    assert read(path, "plan").payload["cost"] == 3.5


def test_unknown_kind_is_from_a_newer_hierlt(written) -> None:
    path, _ = written
    _set_attr(path, "encoding-type", "hierlt.hologram")
    with pytest.raises(ArtifactError, match="written by a newer hierlt"):
        read(path)


def test_wrong_kind(written) -> None:
    path, _ = written
    with pytest.raises(ArtifactError, match="expected a route artifact, found plan"):
        read(path, "route")
    assert read(path).meta.kind == "plan"          # kind=None accepts any hierlt artifact


def test_missing_artifact(tmp_path: Path) -> None:
    with pytest.raises(ArtifactError, match="no such artifact"):
        read(tmp_path / "plan.h5")


def test_foreign_hdf5_file(tmp_path: Path) -> None:
    path = tmp_path / "other.h5"
    with h5py.File(path, "w") as f:
        f["x"] = np.arange(3)
    with pytest.raises(ArtifactError, match="not a hierlt artifact"):
        read(path)
    s = summary(path)                              # summary takes any HDF5 file
    assert s["datasets"] == {"x": {"shape": [3], "dtype": "int64"}}


@pytest.mark.parametrize("content", [b"", b"not hdf5 at all\n" * 100], ids=["empty", "text"])
def test_not_an_hdf5_file(tmp_path: Path, content: bytes) -> None:
    path = tmp_path / "plan.h5"
    path.write_bytes(content)
    with pytest.raises(ArtifactError, match="unreadable HDF5 artifact"):
        read(path)
    with pytest.raises(ArtifactError, match="not a readable HDF5 file"):
        summary(path)


def test_truncated_file(written, tmp_path: Path) -> None:
    path, _ = written
    cut = tmp_path / "cut.h5"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(ArtifactError):
        read(cut)


def test_summary(written) -> None:
    path, _ = written
    s = summary(path)
    assert s["file"] == str(path)
    assert s["attrs"]["encoding-type"] == "hierlt.plan"
    assert s["attrs"]["content-sha256"] == read(path).content_sha256
    assert s["groups"]["plan"]["encoding-type"] == "hierlt.plan.lasso"
    assert s["datasets"]["plan/weights"] == {"shape": [2, 3], "dtype": "float64"}
    assert "plan/nested/deeper/values" in s["datasets"]
    with pytest.raises(ArtifactError, match="no such file"):
        summary(path.with_name("nope.h5"))


# ---------------------------------------------------------------------------
# Atomic writes
# ---------------------------------------------------------------------------

def _temp_files(folder: Path) -> list[Path]:
    return sorted(folder.glob(".*.tmp-*"))


def test_write_leaves_no_temporary_file(written) -> None:
    path, _ = written
    assert _temp_files(path.parent) == []
    assert sorted(p.name for p in path.parent.iterdir()) == ["plan.h5"]


def test_overwrite_replaces_the_file(written) -> None:
    path, _ = written
    write(path, {"cost": 1.0}, Meta("plan", SHA))
    assert read(path).payload == {"cost": 1.0}
    assert _temp_files(path.parent) == []


@pytest.mark.parametrize("error", [KeyboardInterrupt, RuntimeError], ids=["ctrl-c", "crash"])
def test_failed_write_keeps_the_previous_file(written, monkeypatch, error) -> None:
    path, _ = written
    before = read(path).content_sha256
    real = artifacts.store._write_tree

    def half(group, tree, kind, copies):
        real(group, {"first": np.zeros(10)}, kind, copies)
        group.file.flush()
        raise error("interrupted midway")

    monkeypatch.setattr(artifacts.store, "_write_tree", half)
    with pytest.raises(error):
        write(path, {"cost": 99.0}, Meta("plan", SHA))
    assert read(path).content_sha256 == before
    assert _temp_files(path.parent) == []


def test_failed_first_write_leaves_nothing(tmp_path: Path) -> None:
    with pytest.raises(TypeError):
        write(tmp_path / "plan.h5", {"bad": object()}, Meta("plan", SHA))
    assert list(tmp_path.iterdir()) == []


_WRITER = textwrap.dedent("""
    import sys
    import numpy as np
    from hierlt import artifacts

    path = sys.argv[1]
    rng = np.random.default_rng(1)
    # ~16 MB of incompressible data in 10 gzip datasets: the write takes about a second
    payload = {"version": 2, "data": {f"d{k:02d}": rng.random(200_000) for k in range(10)}}
    print(artifacts.content_hash(payload), flush=True)
    artifacts.write(path, payload, artifacts.Meta("plan", "2" * 64))
    print("done", flush=True)
""")


def _integrity(path: Path) -> str:
    """Read an artifact, check its data against its recorded content hash, return the hash."""
    art = read_checked(path, "plan", validate=False)
    tree = {"version": art.payload["version"],
            **({"data": {k: v for k, v in art.payload["data"].items()
                         if not k.startswith("encoding-")}} if "data" in art.payload else {})}
    assert content_hash(tree) == art.content_sha256, "data does not match its content hash"
    return art.content_sha256


@pytest.mark.parametrize(("sig", "previous"), [
    (signal.SIGKILL, True), (signal.SIGKILL, False), (signal.SIGINT, True),
], ids=["sigkill-over-previous", "sigkill-first-write", "sigint-over-previous"])
def test_killed_writer_never_leaves_a_partial_artifact(tmp_path: Path, sig, previous: bool) -> None:
    path = tmp_path / "plan.h5"
    old = write(path, {"version": 1}, Meta("plan", "1" * 64)) and _integrity(path) if previous else None
    child = subprocess.Popen([sys.executable, "-c", _WRITER, str(path)], stdout=subprocess.PIPE,
                             text=True, cwd=tmp_path)
    try:
        new = child.stdout.readline().strip()              # the payload is built
        assert len(new) == 64, new
        deadline = time.monotonic() + 30

        def written() -> bool:                                 # > 1 MB in the writer's temp file
            tmps = list(path.parent.glob(f".{path.name}.tmp-{child.pid}-*"))
            return bool(tmps) and tmps[0].exists() and tmps[0].stat().st_size > 1 << 20

        while not written():
            assert child.poll() is None, "the writer ended before it could be interrupted"
            assert time.monotonic() < deadline, "the writer never started writing"
            time.sleep(0.002)
        child.send_signal(sig)
        # Python may swallow a KeyboardInterrupt raised inside a weakref callback or __del__
        # ("Exception ignored in ..."); like a user pressing Ctrl-C again, repeat it, but
        # only after the previous one had time to be handled.
        while sig == signal.SIGINT and child.poll() is None and time.monotonic() < deadline:
            try:
                child.wait(timeout=0.5)
            except subprocess.TimeoutExpired:
                child.send_signal(sig)
        rest = child.communicate(timeout=30)[0]
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    finished = "done" in rest
    if sig == signal.SIGKILL:
        assert child.returncode == -signal.SIGKILL
        assert not finished, "the write completed before the kill; make the payload larger"
    if finished:                                            # the interrupt came too late
        assert _integrity(path) == new
    elif previous:
        assert _integrity(path) == old                      # the previous complete version
    else:
        assert not path.exists()                            # nothing under the real name
    left = _temp_files(tmp_path)
    if sig == signal.SIGKILL:
        assert [t.name.startswith(f".{path.name}.tmp-{child.pid}-") for t in left] == [True]
        write(path, {"version": 3}, Meta("plan", "3" * 64))  # the next writer removes the orphan
        assert _temp_files(tmp_path) == []
    else:
        assert left == []                                   # Ctrl-C cleans up after itself


# ---------------------------------------------------------------------------
# Staleness of stage artifacts (pipeline.Run over these files)
# ---------------------------------------------------------------------------

@pytest.fixture()
def office_run(tmp_path: Path, write_problem):
    """A Run of an editable office copy whose notifications are collected."""
    problem_file = write_problem(tmp_path)
    messages: list[str] = []

    def make(**fields) -> Run:
        if fields:
            write_problem(tmp_path, **fields)
        messages.clear()
        return Run(load_problem(problem_file), tmp_path / "out", notify=messages.append)

    return make, messages


def test_fresh_stale_and_force(office_run) -> None:
    make, messages = office_run
    run = make()
    assert run.status("plan") == "missing" and run.status("route") == "missing"
    run.route()                                            # needs plan.h5: runs it first, says so
    assert messages == ["plan.h5 is missing; running plan", f"wrote {run.path('plan')}",
                        f"wrote {run.path('route')}"]
    assert run.status("plan") == run.status("route") == "fresh"
    plan_attrs = read(run.path("plan")).attrs
    route_attrs = read(run.path("route")).attrs
    assert plan_attrs["inputs-sha256"] == run.problem.stage_hash("plan")
    assert read_checked(run.path("plan"), "plan").content_sha256 == plan_attrs["content-sha256"]
    assert plan_attrs["upstream-sha256"] == ""
    assert route_attrs["upstream-sha256"] == plan_attrs["content-sha256"]

    run = make()
    run.route()
    assert messages == [f"using {run.path('plan')}", f"using {run.path('route')}"]

    run = make(formula='"G F p2 & G F p3"')
    assert run.status("plan") == "stale: the problem sections it depends on changed"
    assert run.status("route").startswith("stale")
    res = run.route()
    assert messages[0] == "plan.h5 is stale: the problem sections it depends on changed; rerunning plan"
    assert any(m.startswith("route.h5 is stale") and m.endswith("rerunning route") for m in messages)
    assert run.status("route") == "fresh"
    assert {tuple(k.split("->")) for k in res.routes} == set(run.plan().plan.pairs)
    plan_attrs_after = read(run.path("plan")).attrs

    run = make()
    run.plan(force=True)
    assert messages == [f"wrote {run.path('plan')}"]
    # route.h5 is stale exactly when the rerun changed plan.h5's content hash (today it always
    # does: plan.h5 records its run time)
    changed = read(run.path("plan")).content_sha256 != plan_attrs_after["content-sha256"]
    assert run.status("route") == ("stale: upstream plan.h5 changed" if changed else "fresh")


def test_tau_does_not_make_the_plan_stale(office_run) -> None:
    make, _ = office_run
    make().route()
    run = make(tau="3")
    assert run.status("plan") == run.status("route") == "fresh"


def test_newer_plan_file_is_not_overwritten(office_run) -> None:
    """An out-dir whose plan.h5 has a newer major encoding-version: it cannot be read, and
    it is not overwritten either (exit 2) unless forced."""
    make, messages = office_run
    run = make()
    run.plan()
    _set_attr(run.path("plan"), "encoding-version", "2.0")
    run = make()
    assert run.status("plan").startswith("stale: ")
    assert "written by a newer hierlt" in run.status("plan")
    with pytest.raises(ArtifactError, match="refusing to overwrite it") as info:
        run.plan()
    assert info.value.exit_code == 2
    with pytest.raises(ArtifactError, match="written by a newer hierlt"):
        read(run.path("plan"))
    run.plan(force=True)
    assert read(run.path("plan")).attrs["encoding-version"] == ENCODING_VERSIONS["plan"]


def test_a_route_without_steps_packs_to_empty_arrays(tmp_path: Path) -> None:
    """A route that failed before it had a step: arrays of no row, with n columns (the
    file's state dimension), written and read back as no step."""
    from hierlt.artifacts.kinds import steps_from_tree, steps_tree

    tree = steps_tree([], n=3, w=2)
    assert tree["lower"].shape == (0, 3) and tree["valid"].shape == (0,)
    assert tree["start"].tolist() == [0] and tree["cell"].shape == (0, 2)
    assert steps_from_tree(tree) == []
    with pytest.raises(ValueError, match="workspace dimensions"):
        steps_tree([])
    import helpers

    from hierlt.problem import parse_problem
    from hierlt.synth import RouteResult
    from hierlt.synth.checkpoints import RouteCheckpoints

    line = parse_problem(helpers.line_text(), file="line.yaml")
    route = np.array([[0], [1], [2], [3]])
    store = RouteCheckpoints(tmp_path, line)
    store.save_done("a->b", RouteResult(route, [], False, "max_memory", "", 0, 0, 0.0), None)
    res, cert = store.load_done("a->b", route)
    assert res.steps == [] and res.status == "max_memory" and cert is None
