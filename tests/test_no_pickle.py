"""No pickle where a file or a socket can reach: every ``np.load`` says
``allow_pickle=False``, and no module imports a pickling library or calls a loader that
unpickles. (The grasp world's worker pools pickle their tasks over the pipes to the
processes they spawn themselves, which nothing outside can reach.)"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("learning", "recorder", "schemas", "services", "dashboards", "bench")
PICKLERS = {"pickle", "cPickle", "dill", "cloudpickle", "joblib", "shelve", "marshal"}
UNPICKLING_CALLS = {"read_pickle", "load_pickle"}  # pandas and friends


def _modules() -> list[Path]:
    return sorted(p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")
                  if "_pb2" not in p.name)


def _dotted(node: ast.AST) -> str:
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        return f"{_dotted(node.value)}.{node.attr}"
    return ""


@pytest.mark.parametrize("path", _modules(), ids=lambda p: str(p.relative_to(ROOT)))
def test_nothing_unpickles(path: Path) -> None:
    tree = ast.parse(path.read_text(), str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = {a.name.split(".")[0] for a in node.names}
            assert not names & PICKLERS, f"{path}:{node.lineno} imports {names & PICKLERS}"
        elif isinstance(node, ast.ImportFrom):
            mod = (node.module or "").split(".")[0]
            assert mod not in PICKLERS, f"{path}:{node.lineno} imports from {mod}"
        elif isinstance(node, ast.Call):
            name = _dotted(node.func)
            if name.split(".")[-1] in UNPICKLING_CALLS:
                pytest.fail(f"{path}:{node.lineno} calls {name}")
            if name in {"np.load", "numpy.load"}:
                kw = {k.arg: k.value for k in node.keywords}
                flag = kw.get("allow_pickle")
                assert isinstance(flag, ast.Constant) and flag.value is False, \
                    f"{path}:{node.lineno}: {name} without allow_pickle=False"


def test_the_scan_sees_the_loaders() -> None:
    # the test above would pass vacuously if it read no file that loads arrays
    loads = [p for p in _modules() if "np.load(" in p.read_text()]
    assert {p.name for p in loads} >= {"artifact.py", "data.py"}
