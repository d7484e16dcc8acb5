"""ruff and mypy over the project, as CI runs them (STYLE.md: ruff and mypy in CI)."""

from __future__ import annotations

import subprocess
import sys

from tests.conftest import REPO


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", *args], cwd=REPO, capture_output=True,
                          text=True, timeout=600)


def test_ruff_finds_nothing():
    res = _run("ruff", "check", ".")
    assert res.returncode == 0, res.stdout + res.stderr


def test_mypy_finds_nothing():
    res = _run("mypy")
    assert res.returncode == 0, res.stdout + res.stderr
