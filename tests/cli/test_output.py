"""What the CLI prints: long lists, tables through a pipe, completion, environment variables."""

from __future__ import annotations

import dataclasses
import subprocess
from pathlib import Path

import numpy as np
import pytest

import hierltl_cli.main as cli_main
import hierltl_cli.views as views
from hierlt.errors import SynthesisFailed
from hierltl_cli.options import parse_size

from clitools import MEMORY_CAP, failed, hierltl_cmd, invoke, ok

pytestmark = pytest.mark.timeout(120)


def test_a_long_list_of_cells_names_the_first_few_and_the_count() -> None:
    route = np.array([[i, 0] for i in range(300)])
    text = views.cells_text(route, range(298))
    assert text.startswith("[0, 0], [1, 0], [2, 0], [3, 0], [4, 0] and 293 more (298 in all")
    assert "[5, 0]" not in text and "empty_steps in synth.h5" in text
    assert views.cells_text(route, [7, 9]) == "[7, 0], [9, 0]"
    assert views.cells_text(route, []) == "none"


def test_failed_synthesis_message_is_short() -> None:
    @dataclasses.dataclass
    class Route:
        success: bool = False
        status: str = "max_iterations"
        message: str = "ran out of 1 iterations"
        route: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((300, 2), int))
        empty_steps: tuple[int, ...] = tuple(range(298))

    res = type("Res", (), {"routes": {"a->b": Route()}, "certificates": {}})()
    with pytest.raises(SynthesisFailed) as e:
        views.raise_if_failed(res)
    assert len(str(e.value)) < 400 and "298 in all" in str(e.value)  # not 298 cells


def _cap() -> None:
    import resource

    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_CAP, MEMORY_CAP))


def test_shell_completion() -> None:
    assert "--install-completion" in ok(invoke("--help")).stdout
    # run from bash, the shell it detects (under make, the parent shell is sh, which it lacks)
    res = subprocess.run(["bash", "-c", " ".join([*hierltl_cmd(), "--show-completion; exit $?"])],
                         capture_output=True, text=True,
                         timeout=60, env={"SHELL": "/bin/bash", "PATH": "/usr/bin:/bin"},
                         preexec_fn=_cap)
    assert res.returncode == 0, res.stderr
    assert "complete" in res.stdout and "_HIERLTL_COMPLETE" in res.stdout


def test_environment_variables(office_path: Path, tmp_path: Path) -> None:
    failed(invoke("synthesize", office_path, "--out", tmp_path, env={"HIERLTL_JOBS": "0"}), 2,
           "--jobs")
    failed(invoke("synthesize", office_path, "--out", tmp_path,
                  env={"HIERLTL_TIME_LIMIT": "nan"}), 2, "--time-limit")
    failed(invoke("check", office_path, env={"HIERLTL_MAX_MEMORY": "a lot"}), 2, "--max-memory")
    assert not tmp_path.joinpath("plan.h5").exists()
    help_text = ok(invoke("synthesize", "--help", env={"COLUMNS": "200"})).stdout
    for var in ("HIERLTL_JOBS", "HIERLTL_TIME_LIMIT", "HIERLTL_DEBUG", "HIERLTL_PROGRESS"):
        assert var in help_text, var


def test_max_memory_reaches_the_library(toy2d_path: Path, tmp_path: Path, monkeypatch) -> None:
    """--max-memory goes to the library's synthesis."""
    import hierlt.pipeline

    seen = {}
    real = hierlt.pipeline.Run.synthesize

    def synthesize(self, *, max_memory: int | None = None, **kw):
        seen["max_memory"] = max_memory
        return real(self, **kw)

    monkeypatch.setattr(hierlt.pipeline.Run, "synthesize", synthesize)
    res = ok(invoke("--max-memory", "1.5G", "synthesize", toy2d_path, "--out", tmp_path,
                    "--jobs", "1", "--quiet"))
    assert seen == {"max_memory": 3 * 2**29} and res.stderr == ""


@pytest.mark.parametrize(("text", "size"), [("8G", 8 * 2**30), ("512M", 512 * 2**20),
                                            ("1.5GiB", 3 * 2**29), ("2kb", 2048), ("1000", 1000),
                                            (" 1T ", 2**40), ("1e3", 1000)])
def test_parse_size(text: str, size: int) -> None:
    assert parse_size(text) == size


@pytest.mark.parametrize("text", ["", "G", "-1G", "nan", "inf", "1e999G", "0", "0.5", "8X", "8 G B"])
def test_parse_size_rejects(text: str) -> None:
    with pytest.raises(ValueError, match="expected a size"):
        parse_size(text)


def test_a_long_route_is_shown_by_its_ends_and_count():
    _route_text = views.route_text
    short = np.array([[0, i] for i in range(24)])
    assert _route_text(short).count("(") == 24
    long = np.array([[0, i] for i in range(303)])
    text = _route_text(long)
    assert text.startswith("(0,0) (0,1) (0,2) (0,3) ... 295 more ... (0,299)")
    assert text.endswith("(0,302)")


def test_brackets_in_help_texts_are_printed_not_read_as_markup() -> None:
    """Rich reads ``[dask]`` as a style tag and drops it, unless the help text escapes it."""
    import re

    import typer

    group = typer.main.get_command(cli_main.app)
    seen = 0
    for name, command in group.commands.items():
        shown = " ".join(ok(invoke(name, "--help", env={"COLUMNS": "400"})).stdout.split())
        for param in command.params:
            for tag in re.findall(r"\\?\[[^\]\s]*\]", getattr(param, "help", None) or ""):
                assert tag.lstrip("\\") in shown, (name, param.name, tag)
                seen += 1
    assert seen  # the test looks at something: --scheduler's 'hierltl[dask]'


def test_the_progress_bar_runs_no_thread_so_the_pool_can_fork(capsys) -> None:
    """rich's auto refresh is a thread: the bar is drawn by its updates instead, and the
    process stays single-threaded for the pool (hierlt.synth.start_method)."""
    import threading

    from hierlt.synth import Progress

    before = {t.ident for t in threading.enumerate()}
    bar, update = views.progress_display(quiet=False, force=True)
    assert bar is not None and update is not None
    with bar:
        update("p1->p2", Progress(3, 0, 5, 100, 25, 1000, 0.5))
        assert {t.ident for t in threading.enumerate()} == before
    assert "p1->p2" in capsys.readouterr().err
