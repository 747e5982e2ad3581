"""The README's commands as a user types them: every program and option it names exists, and the
blocks marked ``<!-- readme-test: run -->`` run as written (from the repository root)."""

from __future__ import annotations

import re
import shlex
import subprocess
import sys

import pytest
from helpers import EUROC_MH01, REPO

README = REPO / "README.md"
RUN_MARK = "<!-- readme-test: run -->"


def _blocks() -> list[tuple[bool, str]]:
    """(marked to run, text) of every fenced bash block."""
    text = README.read_text()
    out = []
    for m in re.finditer(r"(<!-- readme-test: run -->\n)?```bash\n(.*?)```", text, re.S):
        out.append((m.group(1) is not None, m.group(2)))
    return out


def _commands(block: str) -> list[str]:
    """The block's commands, continuation lines joined, comments dropped."""
    joined = block.replace("\\\n", " ")
    return [ln.split(" #")[0].strip() for ln in joined.splitlines()
            if ln.strip() and not ln.lstrip().startswith("#")]


def _program_calls() -> list[tuple[str, list[str]]]:
    """(script path, options) of every ``python scripts/X.py`` / ``examples/X.py`` the README
    names, in code blocks and in inline code."""
    text = README.read_text()
    calls = []
    for m in re.finditer(r"python ((?:scripts|examples)/\w+\.py)([^`\n|]*)", text):
        opts = re.findall(r"(?<![\w-])(--[a-z][a-z0-9-]*)", m.group(2))
        calls.append((m.group(1), opts))
    return calls


def test_readme_is_a_short_user_guide() -> None:
    lines = README.read_text().splitlines()
    assert len(lines) <= 300
    assert sum(1 for _ in _blocks() if _[0]) >= 1  # something is run by the test below
    for placeholder in ("RESULTS_TABLE", "ADAPTATION_PARAGRAPH", "TODO", "TBD"):
        assert placeholder not in README.read_text()


def test_every_program_and_option_in_the_readme_exists() -> None:
    helps: dict[str, str] = {}
    calls = _program_calls()
    assert len(calls) >= 5
    for script, opts in calls:
        path = REPO / script
        assert path.is_file(), script
        if script not in helps:
            res = subprocess.run([sys.executable, str(path), "--help"], cwd=REPO,
                                 capture_output=True, text=True, timeout=600)
            assert res.returncode == 0, (script, res.stderr[-1000:])
            helps[script] = res.stdout
        for opt in opts:
            assert opt in helps[script], f"{script} has no option {opt}"


@pytest.mark.slow
def test_readme_quick_commands_run_as_written() -> None:
    literal = REPO.parent / "shared" / "data" / "euroc" / EUROC_MH01.name  # as the README says
    if not literal.exists():
        pytest.skip(f"real data not available: {literal}")
    for marked, block in _blocks():
        if not marked:
            continue
        for cmd in _commands(block):
            argv = shlex.split(cmd)
            assert argv[0] == "python", cmd
            res = subprocess.run([sys.executable, *argv[1:]], cwd=REPO, capture_output=True,
                                 text=True, timeout=900)
            assert res.returncode == 0, (cmd, res.stderr[-2000:])
