"""Exit codes and error lines of the CLI (listed in the module docstring of :mod:`.main`).

Every error is one line on stderr: click's usage errors (exit 2), the library's
:class:`~hierlt.errors.HierltError` (its ``exit_code``), an ``OSError`` on a user's
path (exit 2), an unexpected exception (exit 3, a bug), and an interrupt (130).
"""

from __future__ import annotations

import atexit
import os
import signal
import sys
from collections.abc import Iterator, Sequence
from contextlib import contextmanager, suppress
from types import FrameType
from typing import Any, NoReturn

import typer
import typer.core

from hierlt.errors import HierltError

from .output import err, esc

try:                                        # typer >= 0.22 ships its own copy of click
    from typer._click.exceptions import ClickException
except ImportError:                         # pragma: no cover
    from click.exceptions import ClickException  # type: ignore[assignment]

__all__ = ["OneLineErrors", "guard", "interrupts", "quiet_unraisable", "exit_now", "exit_done"]


class OneLineErrors(typer.core.TyperGroup):
    """Usage errors (an unknown option, ``--jobs abc``) as one line on stderr, exit 2."""

    def main(self, args: Sequence[str] | None = None, prog_name: str | None = None,
             complete_var: str | None = None, standalone_mode: bool = True,
             windows_expand_args: bool = True, **extra: Any) -> Any:
        try:
            rv = super().main(args, prog_name, complete_var, False, windows_expand_args, **extra)
        except ClickException as e:
            if type(e).__name__ == "NoArgsIsHelpError":     # plain `hierltl`: the help
                e.show()
                sys.exit(0)
            ctx = getattr(e, "ctx", None)
            hint = f" (see '{ctx.command_path} --help')" if ctx is not None else ""
            err.print(f"error: {esc(e.format_message())}{esc(hint)}", markup=True)
            sys.exit(e.exit_code)
        except typer.Abort:                                 # end of input at a prompt
            err.print("interrupted")
            sys.exit(130)
        if standalone_mode:
            sys.exit(rv if isinstance(rv, int) else 0)
        return rv


@contextmanager
def guard(debug: bool) -> Iterator[None]:
    """Turn errors into one line on stderr and an exit code (see the module docstring)."""
    try:
        yield
    except HierltError as e:
        if debug:
            raise
        # The message is plain text: "[lo, hi]" or "[/x]" must not be read as markup.
        err.print(f"[bold red]error:[/] {esc(e)}", markup=True, highlight=False)
        raise typer.Exit(e.exit_code) from None
    except OSError as e:
        # e.g. an --out folder that is a file or not writable: bad input, not a crash.
        if debug:
            raise
        where = f"{e.filename}: " if e.filename else ""
        err.print(f"[bold red]error:[/] {esc(where + (e.strerror or str(e)))}", markup=True,
                  highlight=False)
        raise typer.Exit(2) from None
    except KeyboardInterrupt:
        err.print("interrupted")
        raise typer.Exit(130) from None
    except Exception as e:
        if debug:
            raise
        first = (str(e).strip().splitlines() or [""])[0]
        err.print(f"[bold red]error:[/] unexpected {esc(type(e).__name__)}: {esc(first)} "
                  f"(a bug in hierltl: rerun with --debug for the traceback)", markup=True,
                  highlight=False)
        raise typer.Exit(3) from None


def interrupts(signum: int, frame: FrameType | None) -> None:
    """The SIGINT and SIGTERM handler: stop like Ctrl-C (exit 130, "interrupted"), even if
    this first KeyboardInterrupt is swallowed inside a C extension (the library's loops
    re-raise it: :func:`hierlt.limits.request_interrupt`)."""
    from hierlt.limits import request_interrupt

    request_interrupt()
    raise KeyboardInterrupt


def quiet_unraisable(hook: Any) -> None:
    """``sys.unraisablehook`` that drops a KeyboardInterrupt raised where it cannot
    propagate (a signal landing in a C callback, such as numba's compiler cache): the
    interrupt is requested already (:func:`interrupts`), so the run still stops, without
    an "Exception ignored" traceback. Once an interrupt is requested, it also drops the
    errors of destructors that run while the run unwinds (an llvmlite object whose
    constructor the interrupt cut short: ``'PassBuilder' object has no attribute
    '_as_parameter_'``). Anything else goes to the default hook."""
    from hierlt.limits import interrupt_requested

    if hook.exc_type is not None and issubclass(hook.exc_type, KeyboardInterrupt):
        return
    if interrupt_requested():
        return
    sys.__unraisablehook__(hook)


def exit_now(code: int) -> NoReturn:
    """End the process with ``code`` at once, after flushing stdout and stderr.

    For an interrupt, once every ``finally`` of the run has finished (checkpoints
    written, workers killed): the interpreter's own exit (the process pool's threads,
    the numba and h5py teardown) can take seconds, and an interrupt must take
    effect within one.
    """
    for signum in (signal.SIGINT, signal.SIGTERM):    # a second Ctrl-C: no traceback
        signal.signal(signum, signal.SIG_IGN)
    util = sys.modules.get("multiprocessing.util")
    if util is not None:        # unlink the pool's semaphores, or the resource tracker warns
        with suppress(Exception):
            util._run_finalizers(0)   # those of priority >= 0: none of them joins
    _flushed_exit(code)


def exit_done(code: int | str | None) -> NoReturn:
    """End a finished command with ``code`` (that of its ``SystemExit``) without the
    interpreter's teardown.

    Every ``atexit`` function runs first, as at a normal exit: the pool's threads are
    joined, multiprocessing's finalizers run, h5py closes its files, temporary folders
    are removed. What is skipped is the teardown of the modules and the last garbage
    collection: 0.3 s after a command that loaded the kernels (numba's, LLVM's and
    sympy's objects), out of 1 to 8 s.
    """
    if isinstance(code, str):  # as Python does: the message on stderr, status 1
        with suppress(Exception):
            print(code, file=sys.stderr)
        code = 1
    atexit._run_exitfuncs()
    _flushed_exit(0 if code is None else code)


def _flushed_exit(code: int) -> NoReturn:
    """Flush stdout and stderr (a closed pipe is ignored), then end the process with
    ``code`` at once."""
    for stream in (sys.stdout, sys.stderr):
        with suppress(Exception):
            stream.flush()
    os._exit(code)
