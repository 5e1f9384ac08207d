"""Hostile command lines: every one ends with one line on stderr and a documented exit code.

2 bad input (click's usage errors too), 3 an unexpected crash, 130 interrupted.
Each test runs under a timeout; the in-process ones under the ``memory_cap``
fixture, the subprocess ones with :func:`clitools.run_capped`.
"""

from __future__ import annotations

import ctypes
import json
import math
import os
import resource
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from hierlt.errors import BudgetExceeded, InputError

from clitools import MEMORY_CAP, failed, hierltl_cmd, invoke, ok, run_capped

pytestmark = [pytest.mark.timeout(120), pytest.mark.usefixtures("memory_cap")]

BOX = "x=5:6.65,y=3.3:5,theta=0:1.57"
INPUT = "v=0.5,omega=0.15"


# ---------------------------------------------------------------------------
# Usage errors: one line, exit 2, before any work
# ---------------------------------------------------------------------------

@pytest.mark.parametrize(("args", "says"), [
    (["synthesize", "{office}", "--jobs", "abc"], "Invalid value for '--jobs'"),
    (["synthesize", "{office}", "--jobs", "0"], "Invalid value for '--jobs'"),
    (["plan", "{office}", "--no-such-option"], "No such option: --no-such-option"),
    (["show"], "Missing argument"),
    (["nosuchcommand"], "No such command"),
    (["synthesize", "{office}", "--time-limit", "nan"], "must be a finite number > 0, got nan"),
    (["synthesize", "{office}", "--time-limit", "inf"], "must be a finite number > 0, got inf"),
    (["synthesize", "{office}", "--time-limit", "-5"], "must be a finite number > 0, got -5"),
    (["synthesize", "{office}", "--checkpoint-every", "nan"], "--checkpoint-every"),
    (["synthesize", "{office}", "--checkpoint-every", "0"], "finite number > 0, got 0"),
    (["synthesize", "{office}", "--checkpoint-every", "-inf"], "finite number > 0, got -inf"),
    (["--max-memory", "lots", "synthesize", "{office}"], "expected a size such as 8G"),
    (["--max-memory", "nan", "synthesize", "{office}"], "got 'nan'"),
    (["--max-memory", "-1G", "synthesize", "{office}"], "got '-1G'"),
    (["--max-memory", "0", "synthesize", "{office}"], "got '0'"),
])
def test_usage_errors_are_one_line(office_path: Path, tmp_path: Path, args: list[str],
                                   says: str) -> None:
    out = tmp_path / "out"
    cmd = [a.format(office=office_path) for a in args]
    res = invoke(*cmd, *(["--out", out] if "{office}" in args else []))
    line = failed(res, 2, says)
    assert "Usage:" not in res.stderr and "--help" in line
    assert not out.exists()                              # rejected before any work


def test_usage_error_of_the_real_process(office_path: Path) -> None:
    res = run_capped(["synthesize", office_path, "--jobs", "abc"], timeout=60)
    assert res.returncode == 2 and res.stdout == ""
    (line,) = res.stderr.splitlines()
    assert line.startswith("error: Invalid value for '--jobs' / '-j'"), line
    assert line.endswith(" (see 'hierltl synthesize --help')"), line


def test_no_arguments_shows_the_help() -> None:
    res = invoke()
    assert res.exit_code == 0 and "Usage:" in res.stdout and "synthesize" in res.stdout


# ---------------------------------------------------------------------------
# reach: non-finite inputs, NaN and inverted boxes
# ---------------------------------------------------------------------------

@pytest.mark.parametrize(("box", "inputs", "says"), [
    ("x=0:1,y=0:1,theta=0:1", "v=inf,omega=0", "--input: v: expected a finite number, got 'inf'"),
    ("x=0:1,y=0:1,theta=0:1", "v=0.5,omega=nan", "--input: omega: expected a finite number"),
    ("x=0:1,y=0:1,theta=0:1", "v=-1e999,omega=0", "--input: v: expected a finite number"),
    ("x=nan:1,y=0:1,theta=0:1", INPUT, "--box: x: expected finite bounds, got 'nan:1'"),
    ("x=0:nan,y=0:1,theta=0:1", INPUT, "--box: x: expected finite bounds"),
    ("x=0:1,y=-inf:inf,theta=0:1", INPUT, "--box: y: expected finite bounds"),
    ("x=0:1,y=0:1,theta=1:0", INPUT, "--box: theta: lo > hi"),
])
def test_reach_rejects_non_finite_values(office_path: Path, box: str, inputs: str,
                                         says: str) -> None:
    failed(invoke("reach", office_path, "--box", box, "--input", inputs), 2, says)


def test_initial_state_must_be_finite(toy2d_path: Path, tmp_path: Path) -> None:
    failed(invoke("simulate", toy2d_path, "--out", tmp_path, "--initial", "x=nan,y=1"), 2,
           "--initial: x: expected a finite number")
    assert not (tmp_path / "synth.h5").exists()


# ---------------------------------------------------------------------------
# Unreadable files
# ---------------------------------------------------------------------------

def test_unreadable_problem_file(tmp_path: Path, office_path: Path, monkeypatch) -> None:
    """A file that cannot be read (a permission error, a folder, bad bytes): one line, exit 2."""
    failed(invoke("check", tmp_path), 2, str(tmp_path))
    binary = tmp_path / "binary.yaml"
    binary.write_bytes(b"\xff\xfe\x00name: x\n")
    failed(invoke("check", binary), 2, str(binary))

    def denied(self, *args, **kwargs):
        raise PermissionError(13, "Permission denied", str(self))

    monkeypatch.setattr(Path, "read_text", denied)
    monkeypatch.setattr(Path, "read_bytes", denied)
    for cmd in ("check", "plan", "synthesize"):
        failed(invoke(cmd, office_path, *(["--out", tmp_path / "o"] if cmd != "check" else [])),
               2, str(office_path), "ermission denied")


def _unprivileged(how: str) -> Callable[[], None]:
    """A ``preexec_fn``: the memory cap, then drop the right to read any file: become
    ``nobody``, or (``capabilities``) stay root without the capabilities that bypass
    file permissions (CAP_DAC_OVERRIDE and CAP_DAC_READ_SEARCH, from the bounding set)."""
    def drop() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (MEMORY_CAP, MEMORY_CAP))
        if how == "nobody":
            os.setgroups([])
            os.setgid(65534)
            os.setuid(65534)
        elif how == "capabilities":
            libc = ctypes.CDLL(None, use_errno=True)
            for cap in (1, 2):                                  # PR_CAPBSET_DROP
                if libc.prctl(24, cap, 0, 0, 0) != 0:
                    raise OSError(ctypes.get_errno(), "prctl(PR_CAPBSET_DROP)")

    return drop


def test_a_file_without_read_permission(office_path: Path) -> None:
    """The real case (not a mock): ``chmod 000`` on the problem file, read by a process
    that is not allowed to bypass it (as root: ``nobody``, or, where nobody cannot run
    this Python, root without CAP_DAC_OVERRIDE): one line naming the file, exit 2."""
    folder = Path(tempfile.mkdtemp(prefix="hierltl-unreadable-"))
    try:
        folder.chmod(0o755)
        path = folder / "office.yaml"
        path.write_text(office_path.read_text())
        path.chmod(0)
        ways = ["nobody", "capabilities"] if os.geteuid() == 0 else ["as-is"]
        for how in ways:
            try:
                probe = subprocess.run([sys.executable, "-c", f"open({str(path)!r})"],
                                       capture_output=True, text=True, timeout=60,
                                       preexec_fn=_unprivileged(how))
            except (OSError, subprocess.SubprocessError):
                continue                        # e.g. nobody may not run this interpreter
            if probe.returncode != 0 and "PermissionError" in probe.stderr:
                break
        else:
            pytest.skip(f"no way to run this Python unable to read a mode-000 file ({ways})")
        for cmd in (["check"], ["plan", "--out", str(folder / "o")]):
            res = subprocess.run([sys.executable, "-m", "hierltl_cli.main", cmd[0], str(path),
                                  *cmd[1:]], capture_output=True, text=True, timeout=90,
                                 preexec_fn=_unprivileged(how), cwd=folder)
            assert res.returncode == 2, (how, res.returncode, res.stderr)
            lines = res.stderr.strip().splitlines()
            assert len(lines) == 1 and lines[0].startswith("error: "), (how, res.stderr)
            assert str(path) in lines[0], lines[0]
            assert "not readable" in lines[0] or "ermission denied" in lines[0], lines[0]
            assert not (folder / "o").exists()
    finally:
        shutil.rmtree(folder, ignore_errors=True)


# ---------------------------------------------------------------------------
# Crashes: exit 3; interrupts: exit 130
# ---------------------------------------------------------------------------

def _raise(exc: BaseException):
    def fail(*args, **kwargs):
        raise exc

    return fail


@pytest.mark.parametrize("cmd", ["check", "plan", "synthesize"])
def test_unexpected_crash_exits_3(office_path: Path, tmp_path: Path, monkeypatch,
                                  cmd: str) -> None:
    import hierlt.problem

    monkeypatch.setattr(hierlt.problem, "load_problem", _raise(RuntimeError("boom\nsecond line")))
    args = [cmd, office_path, *(["--out", tmp_path] if cmd != "check" else [])]
    line = failed(invoke(*args), 3, "--debug")
    assert line.startswith("error: unexpected RuntimeError: boom (a bug in hierltl"), line
    res = invoke(*args, "--debug")
    assert isinstance(res.exception, RuntimeError)       # --debug: the traceback
    res = invoke(*args, env={"HIERLTL_DEBUG": "1"})
    assert isinstance(res.exception, RuntimeError)


def test_library_errors_keep_their_exit_codes(office_path: Path, tmp_path: Path,
                                              monkeypatch) -> None:
    import hierlt.pipeline

    monkeypatch.setattr(hierlt.pipeline.Run, "plan",
                        _raise(BudgetExceeded("plan: over the 1 GiB memory budget", budget="max_memory")))
    failed(invoke("plan", office_path, "--out", tmp_path), 1, "memory budget")
    monkeypatch.setattr(hierlt.pipeline.Run, "plan", _raise(InputError("bad")))
    failed(invoke("plan", office_path, "--out", tmp_path), 2, "bad")


def test_keyboard_interrupt_exits_130(office_path: Path, tmp_path: Path, monkeypatch) -> None:
    import hierlt.pipeline

    monkeypatch.setattr(hierlt.pipeline.Run, "plan", _raise(KeyboardInterrupt()))
    res = invoke("plan", office_path, "--out", tmp_path)
    assert res.exit_code == 130 and res.stderr == "interrupted\n"


def test_sigterm_is_an_interrupt(office_path: Path, tmp_path: Path) -> None:
    """SIGTERM to the real process during synthesis: exit 130 within seconds, 'interrupted'."""
    proc = subprocess.Popen([*hierltl_cmd(), "synthesize", str(office_path), "--out",
                             str(tmp_path), "--jobs", "1"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: __import__("resource").setrlimit(
                                __import__("resource").RLIMIT_AS, (MEMORY_CAP, MEMORY_CAP)))
    try:
        assert proc.stderr is not None
        for line in proc.stderr:                             # the synthesis has begun
            if "route.h5" in line:
                break
        time.sleep(0.5)
        proc.send_signal(signal.SIGTERM)
        t0 = time.monotonic()
        _, rest = proc.communicate(timeout=60)
        waited = time.monotonic() - t0
    finally:
        proc.kill()
    assert proc.returncode == 130, rest
    assert rest.splitlines()[-1] == "interrupted"
    assert "Traceback" not in rest
    assert waited < 20, waited


_CALLBACK = """
import ctypes, sys
from hierltl_cli.exits import quiet_unraisable
if sys.argv[1] == "quiet":
    sys.unraisablehook = quiet_unraisable
def interrupted(): raise KeyboardInterrupt
def broken(): raise ValueError("boom")
ctypes.CFUNCTYPE(None)(interrupted)()
ctypes.CFUNCTYPE(None)(broken)()
class Half:          # llvmlite's PassBuilder after an interrupt cut its __init__ short
    def __del__(self): self._as_parameter_
if sys.argv[1] == "quiet":
    from hierlt.limits import request_interrupt
    request_interrupt()
Half()
"""


@pytest.mark.timeout(60)
def test_an_interrupt_inside_a_c_callback_prints_no_traceback() -> None:
    """A SIGTERM that lands in numba's compiler-cache callback (seen in make test): the
    CLI's hook drops the unraisable KeyboardInterrupt, and, once an interrupt is
    requested, the errors of destructors that unwinding runs (seen in make test with an
    empty kernel cache); it keeps every other error."""
    def stderr(mode: str) -> str:
        return subprocess.run([sys.executable, "-c", _CALLBACK, mode], capture_output=True,
                              text=True, timeout=50, check=True).stderr

    default = stderr("default")
    assert "KeyboardInterrupt" in default and "_as_parameter_" in default
    quiet = stderr("quiet")        # after an interrupt, a destructor's error is dropped too
    assert "KeyboardInterrupt" not in quiet and "_as_parameter_" not in quiet
    assert "ValueError: boom" in quiet
    installed = subprocess.run([sys.executable, "-c", (
        "import atexit, sys\nfrom hierltl_cli.main import main\nsys.argv = ['hierltl', '--help']\n"
        "atexit.register(lambda: print(sys.unraisablehook.__name__, file=sys.stderr))\n"
        "main()")], capture_output=True, text=True, timeout=50)
    assert installed.stderr.split() == ["quiet_unraisable"], installed.stderr


_EXIT = """
import atexit, sys
atexit.register(lambda: print("atexit ran"))  # to stdout, unflushed
class Late:
    def __del__(self):
        print("teardown ran", file=sys.stderr)
late = Late()  # a global of __main__: collected by the interpreter's teardown only
from hierltl_cli.main import main
sys.argv = ["hierltl", *sys.argv[1:]]
main()
"""


@pytest.mark.parametrize(("args", "code"), [
    (["plan", "{office}", "-o", "{tmp}", "--json"], 0),
    (["plan", "{tmp}/missing.yaml", "--json"], 2),
    (["plan", "--bogus"], 2),
])
def test_a_finished_command_runs_the_atexit_functions_but_not_the_teardown(
        office_path: Path, tmp_path: Path, args: list[str], code: int) -> None:
    """The teardown of the modules costs 0.3 s once the kernels are loaded: skipped, with
    the exit code, what is written to stdout, and every atexit function kept."""
    args = [a.format(office=office_path, tmp=tmp_path) for a in args]
    buffered = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}
    res = subprocess.run([sys.executable, "-c", _EXIT, *args], capture_output=True, text=True,
                         timeout=60, env=buffered, preexec_fn=lambda: resource.setrlimit(
                             resource.RLIMIT_AS, (MEMORY_CAP, MEMORY_CAP)))
    assert res.returncode == code, res.stderr
    assert res.stdout.endswith("atexit ran\n") and "teardown ran" not in res.stderr, res
    if code == 0:
        assert json.loads(res.stdout.removesuffix("atexit ran\n"))["prefix"]


def test_a_finished_command_with_a_message_exits_1_as_python_does() -> None:
    res = subprocess.run([sys.executable, "-c", "from hierltl_cli.exits import exit_done\n"
                          "exit_done('bad things')"], capture_output=True, text=True, timeout=30)
    assert (res.returncode, res.stderr) == (1, "bad things\n")


# ---------------------------------------------------------------------------
# JSON: strict, with non-finite numbers as strings
# ---------------------------------------------------------------------------

def test_json_encodes_non_finite_numbers() -> None:
    import numpy as np

    from hierltl_cli.output import plain_json

    data = {"a": -math.inf, "b": [math.inf, math.nan, 1.5], "c": np.array([-np.inf, 2.0]),
            "d": np.float64("nan"), "e": (np.int64(3), None, True, "x"), 4: Path("p")}
    assert plain_json(data) == {"a": "-inf", "b": ["inf", "nan", 1.5], "c": ["-inf", 2.0],
                                "d": "nan", "e": [3, None, True, "x"], "4": "p"}
    json.dumps(plain_json(data), allow_nan=False)


def test_json_output_of_a_command_is_strict(office_path: Path, tmp_path: Path,
                                            monkeypatch) -> None:
    """``plan --json`` with an infinite cost: ``"inf"``, never the non-JSON ``Infinity``."""
    import hierlt.pipeline

    real = hierlt.pipeline.Run.plan

    def infinite(self, **kw):
        res = real(self, **kw)
        object.__setattr__(res.plan, "cost", -math.inf)
        return res

    monkeypatch.setattr(hierlt.pipeline.Run, "plan", infinite)
    out = ok(invoke("plan", office_path, "--out", tmp_path, "--json"))
    assert "Infinity" not in out.stdout
    assert json.loads(out.stdout, parse_constant=pytest.fail)["cost"] == "-inf"


# ---------------------------------------------------------------------------
# ASCII terminals
# ---------------------------------------------------------------------------

def test_plan_on_an_ascii_stdout(toy2d_path: Path, tmp_path: Path) -> None:
    res = run_capped(["plan", toy2d_path, "--out", tmp_path], env={"PYTHONIOENCODING": "ascii"})
    assert res.returncode == 0, res.stderr
    assert ")^w   cost" in res.stdout and "beta*suffix" in res.stdout
    res = ok(invoke("plan", toy2d_path, "--out", tmp_path))
    assert ")^ω   cost" in res.stdout and "β·suffix" in res.stdout


def test_non_ascii_names_do_not_crash_an_ascii_stdout(tmp_path: Path, write_problem) -> None:
    path = write_problem(tmp_path, ("name: office", "name: bür"))
    res = run_capped(["check", path], env={"PYTHONIOENCODING": "ascii"})
    assert res.returncode == 0, res.stderr
    assert res.stdout.startswith("b?r: ")


@pytest.mark.parametrize("expr", ["sqrt(x) + u", "x**(1/3) + u", "1/(x - 2) + u", "log(x) + u"])
def test_check_names_where_f_is_unbounded_on_z(tmp_path: Path, expr: str) -> None:
    """f or its Jacobian unbounded on Z: `check` names the expression (exit 2), before any run."""
    path = tmp_path / "unbounded.yaml"
    path.write_text(f"""name: unbounded
state: {{x: {{range: [0, 4]}}}}
input: {{u: [0.5, 1.0]}}
disturbance: {{d: [-0.05, 0.05]}}
dynamics: {{x: "{expr} + d"}}
tau: 1
workspace: {{dims: [x], cells: [4], regions: {{a: [0], b: [3]}}}}
spec: {{formula: "F b", start: a}}
""")
    line = failed(invoke("check", path), 2)
    assert "unbounded" in line or "domain" in line, line
