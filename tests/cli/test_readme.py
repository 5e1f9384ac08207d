"""The README's library example, run as a script (as a user would copy it)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from clitools import MEMORY_CAP

ROOT = Path(__file__).resolve().parents[2]


def readme_example() -> str:
    """The first ``python`` code block of README.md's "The library" section."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    section = text[text.index("## The library"):]
    match = re.search(r"```python\n(.*?)```", section, re.DOTALL)
    assert match, "no python example in README.md's library section"
    return match.group(1)


@pytest.mark.timeout(240)
def test_readme_library_example_runs_as_a_script(tmp_path: Path, toy2d_path: Path) -> None:
    """On toy2d (3 routes, so synthesize starts its spawn pool) from another folder."""
    code = readme_example()
    assert '"problems/office.yaml"' in code
    script = tmp_path / "example.py"
    problem = tmp_path / "toy2d.yaml"                         # two short runs are enough here
    problem.write_text(toy2d_path.read_text().replace("cycles: 2, runs: 20", "cycles: 1, runs: 2"))
    assert problem.read_text() != toy2d_path.read_text()
    script.write_text(code.replace('"problems/office.yaml"', repr(str(problem))))

    def cap() -> None:
        import resource

        resource.setrlimit(resource.RLIMIT_AS, (2 * MEMORY_CAP, 2 * MEMORY_CAP))

    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    res = subprocess.run([sys.executable, str(script)], cwd=tmp_path, capture_output=True,
                         text=True, timeout=200, preexec_fn=cap, env=env)
    assert res.returncode == 0, res.stderr[-3000:]
    assert res.stdout.split()[-2:] == ["True", "True"], res.stdout
