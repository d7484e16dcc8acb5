"""pbdlab's pytest plugin: a golden-run regression check as a fixture.

Installed with pbdlab (the ``pytest11`` entry point ``pbdlab``), so a test of your own
recordings needs no import::

    def test_my_recordings(pbdlab_regress):
        pbdlab_regress("golden")                               # beside this test file
        pbdlab_regress("golden", models=["models/bottle-v2"])  # a new model, same golden

``pbdlab_regress(golden, *, models=(), params=None, junit=None, report=None)`` runs
:func:`services.app.regress.check_golden` (relative paths are taken from the test file's
folder; the re-recorded and aligned files go to the test's ``tmp_path``) and fails the test
with the failed metrics' lines and the first divergence; it returns the
:class:`~services.app.regress.CheckResult` when every metric passes. A golden folder comes
from ``pbdlab regress record GOLDEN_DIR --raw FILE… [--model M …]``.

pytest loads this module in every run, so it imports nothing of pbdlab until a test asks
for the fixture.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest

if TYPE_CHECKING:
    from services.app.regress import CheckResult

__all__ = ["pbdlab_regress", "regress_checker"]

PathLike = str | Path


def regress_checker(base: Path, work: Path | None = None) -> Callable[..., CheckResult]:
    """The function the fixture hands out: relative paths are taken from ``base``."""
    def at(p: PathLike) -> Path:
        p = Path(p)
        return p if p.is_absolute() else base / p

    def check(golden: PathLike, *, models: Sequence[PathLike] = (), params: Any = None,
              junit: PathLike | None = None, report: PathLike | None = None) -> CheckResult:
        from learning.errors import PbdlabError
        from services.app.regress import CheckRequest, check_golden

        try:
            res = check_golden(CheckRequest(at(golden), tuple(at(m) for m in models), params,
                                            work))
        except PbdlabError as exc:
            pytest.fail(f"pbdlab regress: bad input: {exc}", pytrace=False)
        if junit is not None:
            at(junit).write_bytes(res.junit_xml())
        if report is not None:
            at(report).write_text(json.dumps(res.to_json(), indent=2) + "\n")
        if not res.passed:
            lines = [line for line in res.lines() if not line.startswith(("PASS", "SKIP"))]
            pytest.fail("\n".join(lines), pytrace=False)
        return res

    return check


@pytest.fixture
def pbdlab_regress(request: pytest.FixtureRequest,
                   tmp_path: Path) -> Callable[..., CheckResult]:
    """Check a golden folder (see the module docstring); fails the test on a regression."""
    return regress_checker(Path(request.path).parent, tmp_path)
