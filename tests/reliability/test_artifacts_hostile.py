"""Hostile artifacts: every malformed file fails with ArtifactError naming the file and key.

Real artifacts of problems/toy2d.yaml are made once per module; each test
copies one, breaks it with h5py, and reads it under a timeout and a memory
cap, so that a regression fails the test rather than the machine. The files
are generated here, never checked in.
"""

from __future__ import annotations

import resource
import shutil
import subprocess
import sys
import textwrap
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import h5py
import numpy as np
import pytest

from hierlt import artifacts
from hierlt.artifacts import is_newer, read, read_meta, verify_content
from hierlt.errors import ArtifactError
from hierlt.pipeline import Run
from hierlt.problem import load_problem

pytestmark = pytest.mark.timeout(60)

ROUTE = "p1->p2"
STEP = f"routes/{ROUTE}/steps"     # the packed steps of the route
_CAP = 768 << 20          # bytes of address space a hostile read may add to the process


@pytest.fixture(scope="module")
def made(toy2d_made: Path) -> Path:
    """An output folder with plan.h5, route.h5, synth.h5 and sim.h5 of the toy problem."""
    return toy2d_made


@pytest.fixture()
def copy(made: Path, tmp_path: Path) -> Callable[[str], Path]:
    def take(name: str) -> Path:
        return Path(shutil.copy(made / name, tmp_path / name))

    return take


def _vm_size() -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmSize:"):
            return int(line.split()[1]) * 1024
    raise AssertionError("no VmSize")


@pytest.fixture()
def capped() -> Iterator[None]:
    """Limit this process's address space to its current size plus _CAP, then restore."""
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    resource.setrlimit(resource.RLIMIT_AS, (_vm_size() + _CAP, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))


def _edit(path: Path, change: Callable[[h5py.File], None]) -> Path:
    with h5py.File(path, "a") as f:
        change(f)
    return path


def _replace(f: h5py.File, key: str, data: np.ndarray) -> None:
    del f[key]
    f[key] = data


def _fails(path: Path, kind: str, *says: str) -> str:
    with pytest.raises(ArtifactError) as info:
        read(path, kind)
    message = str(info.value)
    assert message.startswith(f"{path}:"), message
    for s in says:
        assert s in message, message
    assert info.value.exit_code == 2
    return message


# ---------------------------------------------------------------------------
# The intact files read and verify
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["plan.h5", "route.h5", "synth.h5", "sim.h5"])
def test_intact_files_pass(made: Path, name: str) -> None:
    kind = name.removesuffix(".h5")
    art = read(made / name, kind, verify=True)
    assert verify_content(made / name, kind) == art.content_sha256
    assert read_meta(made / name) == art.meta
    assert not is_newer(made / name)


# ---------------------------------------------------------------------------
# Layout: missing keys, wrong dtypes and shapes, out-of-range values
# ---------------------------------------------------------------------------

def _del(key: str) -> Callable[[h5py.File], None]:
    return lambda f: f.__delitem__(key)


def _set(key: str, data: Callable[[np.ndarray], np.ndarray]) -> Callable[[h5py.File], None]:
    return lambda f: _replace(f, key, data(f[key][()]))


def _attr(key: str, name: str, value: object) -> Callable[[h5py.File], None]:
    return lambda f: f[key].attrs.__setitem__(name, value)


def _int(a: np.ndarray, value: int, at: int = 0) -> np.ndarray:
    a = a.copy()
    a[at] = value
    return a


def _first_steps(count: int) -> Callable[[h5py.File], None]:
    """Keep the first ``count`` steps of the route (and their symbols only)."""
    def change(f: h5py.File) -> None:
        g = f[STEP]
        start = g["start"][()]
        rows = int(start[count])
        for key in list(g):
            data = g[key][()]
            _replace(f, f"{STEP}/{key}", data[:count + 1] if key == "start" else
                     data[:count] if key in ("cell", "margin") else data[:rows])

    return change


SYNTH_CASES = {
    "steps-group-deleted": (_del(f"routes/{ROUTE}/steps"), f"/routes/{ROUTE}/steps", "missing group"),
    "route-missing-steps": (_first_steps(1), f"/routes/{ROUTE}", "1 steps for a route of"),
    "inputs-deleted": (_del("inputs"), "/inputs", "missing group"),
    "dataset-deleted": (_del(f"{STEP}/control"), f"/{STEP}/control", "missing dataset"),
    "control-float": (_set(f"{STEP}/control", lambda a: a.astype(float)), f"/{STEP}/control",
                      "expected a integer dataset"),
    "control-too-long": (_set(f"{STEP}/control", lambda a: np.append(a, 0)), f"/{STEP}/control",
                         "axis 0 should be N"),
    "lower-wrong-n": (_set(f"{STEP}/lower", lambda a: np.hstack([a, a[:, :1]])), f"/{STEP}/lower",
                      "axis 1 should be n"),
    "lower-flat": (_set(f"{STEP}/lower", np.ravel), f"/{STEP}/lower", "expected 2 dimensions"),
    "control-9999": (_set(f"{STEP}/control", lambda a: _int(a, 9999)), f"/{STEP}/control",
                     "above the allowed M-1"),
    "control-minus-5": (_set(f"{STEP}/control", lambda a: _int(a, -5)), f"/{STEP}/control",
                        "below the allowed -1"),
    "valid-without-control": (_set(f"{STEP}/control", lambda a: np.full_like(a, -1)), f"/{STEP}",
                              "has no control"),
    "level-negative": (_set(f"{STEP}/level", lambda a: -a - 1), f"/{STEP}/level", "below"),
    "lower-nan": (_set(f"{STEP}/lower", lambda a: a * np.nan), f"/{STEP}/lower", "NaN"),
    "lower-above-upper": (_set(f"{STEP}/lower", lambda a: a + 100), f"/{STEP}", "lower > upper"),
    "values-wrong-p": (_set("inputs/values", lambda a: a[:, :1]), "/inputs/values",
                       "axis 1 should be p"),
    "attr-missing": (lambda f: f[f"routes/{ROUTE}"].attrs.__delitem__("success"),
                     f"/routes/{ROUTE}@success", "missing attribute"),
    "attr-wrong-type": (_attr(f"routes/{ROUTE}", "success", "yes"), f"/routes/{ROUTE}@success",
                        "expected a bool"),
    "attr-bad-choice": (_attr("config", "valid_set", "some"), "/config@valid_set", "not one of"),
    "attr-bad-json": (_attr("inputs", "names", "[not json"), "/inputs@names", "not JSON"),
    "names-too-short": (_attr("state", "names", '["x"]'), "/state/lower",
                        "should be n = 1 (as at /state@names)"),
    "cell-wrong-w": (_set(f"{STEP}/cell", lambda a: np.hstack([a, a[:, :1]])), f"/{STEP}/cell",
                     "axis 1 should be w = 2"),
    "cell-negative": (_set(f"{STEP}/cell", lambda a: -a - 1), f"/{STEP}/cell", "below"),
    "margin-too-short": (_set(f"{STEP}/margin", lambda a: a[:-1]), f"/{STEP}/margin",
                         "axis 0 should be S"),
    "start-too-short": (_set(f"{STEP}/start", lambda a: a[:-1]), f"/{STEP}/start",
                        "axis 0 should be S+1"),
    "start-not-from-0": (_set(f"{STEP}/start", lambda a: a + 1), f"/{STEP}", "not from 0 to N"),
    "start-past-N": (_set(f"{STEP}/start", lambda a: _int(a, a[-1] + 1, -1)), f"/{STEP}",
                     "not from 0 to N"),
    "start-decreasing": (_set(f"{STEP}/start", lambda a: _int(a, a[2] + 1, 1)), f"/{STEP}",
                         "start decreases after step 1"),
    "lower-above-upper-late": (_set(f"{STEP}/lower", lambda a: _int(a, 100.0, -1)), f"/{STEP}",
                               "(step "),
    "unknown-type": (_attr(f"routes/{ROUTE}", "encoding-type", "hierlt.synth.hologram"),
                     f"/routes/{ROUTE}", "unknown encoding-type"),
    "misplaced-type": (_attr(f"routes/{ROUTE}", "encoding-type", "hierlt.synth.steps"),
                       f"/routes/{ROUTE}", "expected a group of encoding-type"),
    "newer-group": (_attr(STEP, "encoding-version", "3.0"), f"/{STEP}", "written by a newer hierlt"),
    "older-group": (_attr(STEP, "encoding-version", "1.0"), f"/{STEP}",
                    "written by an older hierlt (hierlt.synth.steps encoding-version 1.0; this "
                    "hierlt reads 2.x): rerun the stage that wrote it"),
    "stray-group": (lambda f: f.create_group("routes/x/y"), "/routes/x", "unknown encoding-type"),
}


@pytest.mark.parametrize("case", list(SYNTH_CASES), ids=list(SYNTH_CASES))
def test_broken_synth(copy, capped, case: str) -> None:
    change, key, says = SYNTH_CASES[case]
    path = _edit(copy("synth.h5"), change)
    message = _fails(path, "synth", says)
    assert f"{path}:{key}:" in message, message


def test_a_million_steps_in_a_small_file_are_refused(copy, capped) -> None:
    """Compressed zeros let a small file declare more steps than the decoder should make
    objects for: refused by the count before any data is read."""
    from hierlt.artifacts.layouts import MAX_STEPS

    def change(f: h5py.File) -> None:
        del f[f"{STEP}/cell"]
        f.create_dataset(f"{STEP}/cell", data=np.zeros((MAX_STEPS + 1, 2), dtype=np.int64),
                         compression="gzip", shuffle=True)

    path = _edit(copy("synth.h5"), change)
    assert path.stat().st_size < 5 << 20
    t0 = time.perf_counter()
    _fails(path, "synth", f"/{STEP}/cell", "S = 1,000,001 is more than this hierlt reads")
    assert time.perf_counter() - t0 < 5


def test_verify_stops_on_a_broken_synth(made: Path, copy, capped, toy2d_path: Path) -> None:
    """`Run.verify` reads through the checked reader: ArtifactError, not KeyError."""
    path = _edit(copy("synth.h5"), _del(f"routes/{ROUTE}/steps"))
    run = Run(load_problem(toy2d_path), path.parent)
    with pytest.raises(ArtifactError, match="missing group"):
        run.verify()


OTHER_CASES = {
    "route-negative-cell": ("route.h5", _set(f"routes/{ROUTE}/cells", lambda a: -a),
                            f"/routes/{ROUTE}/cells", "below"),
    "route-cells-3d": ("route.h5", _set(f"routes/{ROUTE}/cells", lambda a: a[:, :1]),
                       f"/routes/{ROUTE}/cells", "axis 1 should be w"),
    "plan-pairs-shape": ("plan.h5", _set("plan/pairs", np.ravel), "/plan/pairs",
                         "expected 2 dimensions"),
    "plan-automaton-deleted": ("plan.h5", _del("automaton"), "/automaton", "missing group"),
    "sim-controls-out-of-range": ("sim.h5", _set("runs/0000/controls", lambda a: _int(a, -7)),
                                  "/runs/0000/controls", "below"),
    "sim-samples-short": ("sim.h5", _set("runs/0000/samples", lambda a: a[:-1]),
                          "/runs/0000/samples", "axis 0 should be K+1"),
    "sim-counts-missing": ("sim.h5", lambda f: f["counts"].attrs.__delitem__("runs_ok"),
                           "/counts@runs_ok", "missing attribute"),
    "sim-mission-mismatch": ("sim.h5", _set("mission/leg_steps", lambda a: a + 1), "/mission",
                             "samples for"),
}


@pytest.mark.parametrize("case", list(OTHER_CASES), ids=list(OTHER_CASES))
def test_broken_other_artifacts(copy, capped, case: str) -> None:
    name, change, key, says = OTHER_CASES[case]
    path = _edit(copy(name), change)
    message = _fails(path, name.removesuffix(".h5"), says)
    assert f"{path}:{key}:" in message, message


# ---------------------------------------------------------------------------
# Corrupt and truncated bytes
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("cut", [0.1, 0.5, 0.9])
def test_truncated(copy, capped, cut: float) -> None:
    path = copy("synth.h5")
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * cut)])
    with pytest.raises(ArtifactError):
        read(path, "synth")
    with pytest.raises(ArtifactError):
        verify_content(path, "synth")


def test_corrupt_bytes_are_caught(copy, capped) -> None:
    """Random bytes overwritten in the file: an error or a content mismatch, never a crash."""
    rng = np.random.default_rng(0)
    path = copy("synth.h5")
    good = path.read_bytes()
    caught = 0
    for _ in range(8):
        data = bytearray(good)
        at = int(rng.integers(len(data) // 4, len(data) - 64))
        data[at:at + 64] = rng.integers(0, 256, 64, dtype=np.uint8).tobytes()
        path.write_bytes(bytes(data))
        try:
            read(path, "synth")
            verify_content(path, "synth")
        except ArtifactError:
            caught += 1
    assert caught >= 1      # the rest hit unused space (free space, padding)


# ---------------------------------------------------------------------------
# Huge declared sizes: refused before allocating
# ---------------------------------------------------------------------------

_HUGE = textwrap.dedent("""
    import resource, sys, time
    resource.setrlimit(resource.RLIMIT_AS, (int(sys.argv[2]), int(sys.argv[2])))
    from hierlt import artifacts
    from hierlt.errors import ArtifactError
    t0 = time.perf_counter()
    for check in (lambda p: artifacts.read(p, "synth"), artifacts.verify_content):
        try:
            check(sys.argv[1])
        except ArtifactError as err:
            print("ArtifactError", err)
        else:
            print("read it")
    print("seconds", time.perf_counter() - t0)
""")


@pytest.mark.parametrize("where", ["inputs/values", f"{STEP}/extra"], ids=["declared", "stray"])
def test_huge_declared_dataset_fails_fast(copy, where: str) -> None:
    """A small synth.h5 declaring an unwritten 16 GB dataset: refused without allocating,
    in a subprocess capped at 1.5 GB of address space."""
    path = copy("synth.h5")

    def huge(f: h5py.File) -> None:
        p = f["inputs/values"].shape[1]
        if where in f:
            del f[where]
        f.create_dataset(where, shape=(2**31 // p, p), dtype="f8")     # 16 GB, never written

    _edit(path, huge)
    assert path.stat().st_size < 1 << 20
    out = subprocess.run([sys.executable, "-c", _HUGE, str(path), str(1536 << 20)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert [line.split()[0] for line in lines[:2]] == ["ArtifactError"] * 2, out.stdout
    assert f"{path}:/{where}: declares 17,179,869,184 bytes" in lines[0]
    assert float(lines[2].split()[1]) < 5


def test_read_limit(made: Path) -> None:
    with pytest.raises(ArtifactError, match="over the read limit of 1,000"):
        read(made / "synth.h5", "synth", max_bytes=1000)


# ---------------------------------------------------------------------------
# Edited content: the content hash catches it
# ---------------------------------------------------------------------------

EDITS = {
    "inputs-negated": _set("inputs/values", lambda a: -a),
    "tau-changed": _attr("config", "tau", 0.5),
    "hole-in-step": _set(f"{STEP}/valid", lambda a: ~a),
    "route-deleted": _del(f"routes/{ROUTE}"),
    "status-text": _attr(f"routes/{ROUTE}", "message", "edited"),
    "attr-added": _attr("config", "note", "hello"),
}


@pytest.mark.parametrize("case", list(EDITS), ids=list(EDITS))
def test_edited_content_is_detected(copy, capped, case: str) -> None:
    path = _edit(copy("synth.h5"), EDITS[case])
    with pytest.raises(ArtifactError, match="does not match its content-sha256"):
        verify_content(path, "synth")
    with pytest.raises(ArtifactError, match="does not match its content-sha256"):
        read(path, "synth", verify=True)


def test_volatile_attributes_are_not_content(copy) -> None:
    """Timings and reach-pair counters may differ (a resumed run): the content is the same."""
    path = copy("synth.h5")
    before = verify_content(path, "synth")
    _edit(path, lambda f: [f[f"routes/{ROUTE}"].attrs.__setitem__("reach_pairs", 1),
                           f[f"routes/{ROUTE}"].attrs.__setitem__("seconds", 99.0),
                           f.attrs.__setitem__("seconds", 1.0)])
    assert verify_content(path, "synth") == before
    assert artifacts.file_content_hash(path) == before


# ---------------------------------------------------------------------------
# Files written by a newer hierlt
# ---------------------------------------------------------------------------

@pytest.mark.parametrize(("attr", "value"), [("encoding-version", "3.0"),
                                             ("schema-version", "3.1"),
                                             ("encoding-type", "hierlt.hologram")])
def test_newer_file_is_refused(copy, attr: str, value: str) -> None:
    path = _edit(copy("synth.h5"), lambda f: f.attrs.__setitem__(attr, value))
    assert is_newer(path)
    for check in (lambda: read(path, "synth"), lambda: read_meta(path),
                  lambda: verify_content(path)):
        with pytest.raises(ArtifactError, match="written by a newer hierlt") as info:
            check()
        assert info.value.exit_code == 2


def test_older_file_is_stale_and_rewritten(copy, toy2d_path: Path) -> None:
    """A synth.h5 of the unpacked 1.0 layout: unreadable with a clear message, not newer,
    so a run sees it stale and synthesizes again over it."""
    path = _edit(copy("synth.h5"), lambda f: f.attrs.__setitem__("encoding-version", "1.0"))
    for check in (lambda: read(path, "synth"), lambda: read_meta(path)):
        with pytest.raises(ArtifactError, match="written by an older hierlt .synth "
                                                "encoding-version 1.0; this hierlt reads 2.x.: "
                                                "rerun `hierltl synthesize`"):
            check()
    assert not is_newer(path)
    run = Run(load_problem(toy2d_path), path.parent)
    assert run.status("synth").startswith("stale: ") and "older hierlt" in run.status("synth")


def test_is_newer_is_false_for_others(made: Path, tmp_path: Path) -> None:
    assert not is_newer(tmp_path / "missing.h5")
    (tmp_path / "text.h5").write_text("not hdf5")
    assert not is_newer(tmp_path / "text.h5")
    assert not is_newer(made / "synth.h5")


def test_an_attribute_over_64_mib_is_refused(copy, capped) -> None:
    """An attribute of 64 MiB + 8 bytes (dense attribute storage) is refused by its stored
    size, before it is read."""
    path = copy("synth.h5")
    with h5py.File(path, "a", libver="latest") as f:
        f[f"routes/{ROUTE}"].attrs["junk"] = np.zeros((64 << 20) // 8 + 1)
    assert path.stat().st_size > 64 << 20
    message = _fails(path, "synth", "attribute larger than 67,108,864 bytes")
    assert f"{path}:/routes/{ROUTE}@junk:" in message, message
