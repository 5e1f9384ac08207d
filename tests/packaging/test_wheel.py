"""The package as a user installs it: a non-editable wheel in a fresh venv, used from elsewhere.

The wheel is built from this tree without build isolation (the dev venv has
setuptools >= 77), and installed with ``--no-deps`` into a new venv that sees
the dev venv's dependencies through a ``.pth`` file, which keeps the test fast.
The venv also holds a decoy top-level ``cli`` package, as another distribution
could ship: ``hierltl`` must not import it.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
import tomllib
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.timeout(180)


def _run(cmd: list[str | Path], cwd: Path, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    res = subprocess.run([str(c) for c in cmd], cwd=cwd, capture_output=True, text=True,
                         timeout=timeout, env=env)
    assert res.returncode == 0, (cmd, res.stdout, res.stderr)
    return res


def _tree_packages() -> set[str]:
    """The packages of the source tree: every folder of hierlt/ with an __init__.py, and the CLI."""
    found = {".".join(p.parent.relative_to(ROOT).parts) for p in (ROOT / "hierlt").rglob("__init__.py")}
    return found | {"hierltl_cli"}


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    dist = tmp_path_factory.mktemp("dist")
    src = tmp_path_factory.mktemp("src") / "hierltl"      # a clean copy: no build/ left in the tree
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(
        ".venv", ".git", "runs", "build", "dist", "*.egg-info", "__pycache__", ".*_cache"))
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
          "-w", dist, src], cwd=dist)
    (path,) = dist.glob("hierltl-*.whl")
    return path


def test_wheel_contents(wheel: Path) -> None:
    names = zipfile.ZipFile(wheel).namelist()
    version = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    info = f"hierltl-{version}.dist-info"
    assert {n.split("/")[0] for n in names} == {"hierlt", "hierltl_cli", info}
    packages = {n.rsplit("/", 1)[0].replace("/", ".") for n in names if n.endswith("/__init__.py")}
    assert packages == _tree_packages(), "pyproject's [tool.setuptools] packages is out of date"
    assert "hierlt/py.typed" in names and "hierltl_cli/main.py" in names
    assert f"{info}/licenses/LICENSE" in names
    meta = zipfile.ZipFile(wheel).read(f"{info}/METADATA").decode()
    assert "License-Expression: MIT" in meta
    entry = zipfile.ZipFile(wheel).read(f"{info}/entry_points.txt").decode()
    assert "hierltl = hierltl_cli.main:main" in entry


def test_installed_wheel_runs_from_another_directory(wheel: Path, tmp_path: Path) -> None:
    venv = tmp_path / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", venv], cwd=tmp_path)
    py = venv / "bin" / "python"
    site = Path(_run([py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                     cwd=tmp_path).stdout.strip())
    (site / "dev-dependencies.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    decoy = site / "cli"                                  # another distribution's `cli`
    decoy.mkdir()
    (decoy / "__init__.py").write_text("")
    (decoy / "main.py").write_text("raise ImportError('the decoy cli package was imported')\n")
    _run([sys.executable, "-m", "pip", "--python", py, "install", "-q", "--no-deps",
          "--no-index", wheel], cwd=tmp_path)

    work = tmp_path / "elsewhere"                         # no hierlt/ or cli/ folder here
    work.mkdir()
    shutil.copy(ROOT / "problems" / "toy2d.yaml", work)
    hierltl = venv / "bin" / "hierltl"
    version = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    assert _run([hierltl, "--version"], cwd=work).stdout.startswith(f"hierltl {version} ")
    res = _run([hierltl, "synthesize", "toy2d.yaml", "--jobs", "1", "--quiet"], cwd=work)
    assert res.stdout == "" and (work / "runs" / "toy2d" / "synth.h5").is_file()
    where = _run([py, "-c", "import hierlt, hierltl_cli.main as m; print(hierlt.__file__); "
                  "print(m.__file__)"], cwd=work).stdout.split()
    assert all(Path(w).is_relative_to(site) for w in where), where   # the wheel, not the tree
