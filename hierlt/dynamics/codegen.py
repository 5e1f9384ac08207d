"""Compiled kernels generated from the symbolic model.

The sympy model stays the single source: each kernel is Python source text
generated from the expressions, written once to a cache folder under a name
keyed by the hash of that text (and of the numba version), and imported from
there. Because the file is stable, numba's ``cache=True`` reuses the machine
code across processes and runs; a changed model gives a new file.

The cache folder is ``$HIERLTL_CACHE_DIR``, else ``~/.cache/hierltl``; if it
cannot be written, a private temporary folder is used (compiled once per
process then).
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import sys
import tempfile
from pathlib import Path
from types import ModuleType

__all__ = ["cache_dir", "load_module"]

_LOADED: dict[str, ModuleType] = {}


def cache_dir() -> Path:
    """The folder that holds generated kernel sources (created on demand)."""
    base = os.environ.get("HIERLTL_CACHE_DIR")
    root = Path(base) if base else Path.home() / ".cache" / "hierltl"
    folder = root / "kernels"
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / f".probe-{os.getpid()}"
        probe.write_text("")
        probe.unlink()
    except OSError:
        folder = Path(tempfile.mkdtemp(prefix="hierltl-kernels-"))
    return folder


def _numba_version() -> str:
    try:
        import numba
    except ImportError:  # pragma: no cover - numba is a dependency
        return "none"
    return str(numba.__version__)


def load_module(source: str, tag: str) -> ModuleType:
    """Import generated ``source`` as a module, from a file keyed by its hash.

    Parameters
    ----------
    source : str
        Python source of the kernels (typically ``@numba.njit(cache=True)``
        functions).
    tag : str
        A short readable prefix of the file name (``"reach"``, ``"flow"``).

    Returns
    -------
    module
        The imported module; the same object for the same source within a
        process.
    """
    digest = hashlib.sha256(f"{_numba_version()}\n{source}".encode()).hexdigest()[:20]
    name = f"hierltl_kernel_{tag}_{digest}"
    if name in _LOADED:
        return _LOADED[name]
    path = cache_dir() / f"{name}.py"
    if not path.exists() or path.read_text() != source:
        tmp = path.with_name(f"{path.name}.tmp-{os.getpid()}")
        tmp.write_text(source)
        os.replace(tmp, path)  # atomic: concurrent writers write the same text
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    _LOADED[name] = module
    return module
