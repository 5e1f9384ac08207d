"""Helpers of the CLI tests: run a command in-process or as a capped process, check the result.

Commands run in-process through typer's CliRunner (which keeps stdout and stderr
apart). :func:`run_capped` runs the real entry point in a subprocess under a
memory cap (``RLIMIT_AS``) and a timeout.
"""

from __future__ import annotations

import os
import resource
import subprocess
import sys
from pathlib import Path
from typing import Any

from typer.testing import CliRunner, Result

from hierltl_cli.main import app

__all__ = ["runner", "invoke", "ok", "failed", "hierltl_cmd", "run_capped", "MEMORY_CAP"]

runner = CliRunner()

#: Address-space cap of a capped subprocess (numpy, sympy and h5py need ~1 GB of it).
MEMORY_CAP = 3 * 2**30


def invoke(*args: Any, env: dict[str, str] | None = None, **kwargs: Any) -> Result:
    return runner.invoke(app, [str(a) for a in args], env=env, **kwargs)


def ok(result: Result) -> Result:
    assert result.exit_code == 0, (result.exit_code, result.stderr, result.exception)
    assert "Traceback" not in result.stderr
    return result


def failed(result: Result, code: int, *fragments: str, lines: int = 1) -> str:
    """Check a failed command: its exit code, one error line on stderr (plus ``lines - 1``
    continuation lines), no traceback, nothing on stdout. Returns the first line."""
    assert result.exit_code == code, (result.exit_code, result.stdout, result.stderr)
    assert isinstance(result.exception, SystemExit), result.exception   # no uncaught error
    assert "Traceback" not in result.stderr and "Traceback" not in result.stdout
    assert result.stdout == ""
    err = result.stderr.rstrip("\n").splitlines()
    notes = next((i for i, line in enumerate(err) if line.startswith("error: ")), 0)
    assert all(not n.startswith("error") for n in err[:notes])  # progress notes may come first
    err = err[notes:]
    assert len(err) == lines, result.stderr
    assert err[0].startswith("error: "), err[0]
    for fragment in fragments:
        assert fragment in result.stderr, f"{fragment!r} not in {result.stderr!r}"
    return err[0]


def hierltl_cmd() -> list[str]:
    """The installed ``hierltl`` script next to this Python, else ``python -m hierltl_cli.main``."""
    exe = Path(sys.executable).with_name("hierltl")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "hierltl_cli.main"]


def _cap() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_CAP, MEMORY_CAP))


def run_capped(args: list[str], *, timeout: float = 60, env: dict[str, str] | None = None,
               **kwargs: Any) -> subprocess.CompletedProcess[str]:
    """``hierltl ARGS`` in a subprocess under :data:`MEMORY_CAP` and ``timeout`` seconds."""
    return subprocess.run([*hierltl_cmd(), *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, preexec_fn=_cap, env={**os.environ, **(env or {})},
                          **kwargs)
