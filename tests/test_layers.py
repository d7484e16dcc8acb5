"""learning/ is the bottom layer: none of its modules imports another package of ours."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

LEARNING = Path(__file__).resolve().parent.parent / "learning"
UPPER_PACKAGES = ("recorder", "services", "dashboards", "schemas", "bench")


def _imported_modules(tree: ast.AST) -> list[tuple[int, str]]:
    """(line, module) of every import statement, top level or inside functions."""
    out: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.extend((node.lineno, alias.name) for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.append((node.lineno, node.module))
        elif isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) \
                and node.func.attr == "import_module" and node.args \
                and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str):
            out.append((node.lineno, node.args[0].value))
    return out


MODULES = sorted(LEARNING.glob("*.py"))


def test_learning_has_modules_to_check() -> None:
    assert len(MODULES) > 10


@pytest.mark.parametrize("path", MODULES, ids=lambda p: p.name)
def test_learning_module_imports_no_upper_layer(path: Path) -> None:
    tree = ast.parse(path.read_text(), filename=str(path))
    bad = [f"{path.name}:{line}: {module}" for line, module in _imported_modules(tree)
           if module.split(".")[0] in UPPER_PACKAGES]
    assert not bad, "learning/ must import nothing of ours outside learning.: " + "; ".join(bad)


def test_the_check_catches_an_upper_import() -> None:
    tree = ast.parse("def f():\n    from services.app import boxes\nimport recorder.align\n")
    assert sorted(m for _, m in _imported_modules(tree)) == ["recorder.align", "services.app"]


REPO = LEARNING.parent
# (folder, packages of ours its modules must not import) — docs/architecture.md's table.
RULES = [
    ("schemas", ("learning", "recorder", "services", "dashboards", "bench")),
    ("recorder", ("services", "dashboards", "bench")),
    ("dashboards", ("services", "bench")),
    ("services/sim", ("services.app", "services.cli", "services.trainer",
                      "services.controller", "bench")),
    ("services/sensors", ("services.app", "services.cli", "bench")),
    ("services/trainer", ("services.app", "services.cli", "services.controller", "bench")),
    ("services/controller", ("services.app", "services.cli", "bench")),
    ("services/replay", ("services.app", "services.cli", "services.api", "services.trainer",
                         "services.controller", "bench")),
    ("services/app", ("services.cli", "services.api", "bench")),
    ("services/api", ("services.cli", "bench")),
]


def _breaks(module: str, forbidden: tuple[str, ...]) -> bool:
    return any(module == f or module.startswith(f + ".") for f in forbidden)


@pytest.mark.parametrize(("folder", "forbidden"), RULES, ids=[r[0] for r in RULES])
def test_each_layer_imports_only_what_the_architecture_allows(folder, forbidden) -> None:
    paths = [p for p in sorted((REPO / folder).rglob("*.py")) if not p.name.endswith("_pb2.py")]
    assert paths
    bad = [f"{p.relative_to(REPO)}:{line}: {module}" for p in paths
           for line, module in _imported_modules(ast.parse(p.read_text(), filename=str(p)))
           if _breaks(module, forbidden)]
    assert not bad, f"{folder}/ imports what docs/architecture.md rules out: " + "; ".join(bad)


def test_the_client_imports_nothing_of_the_server() -> None:
    """A robot-side program imports the client without FastAPI, uvicorn or the app."""
    path = REPO / "services" / "api" / "client.py"
    modules = [m for _, m in _imported_modules(ast.parse(path.read_text()))]
    allowed = ("learning", "services.controller", "httpx", "numpy")
    ours = [m for m in modules if m.split(".")[0] in ("services", "learning", "recorder",
                                                      "fastapi", "uvicorn", "starlette")]
    assert ours and all(any(m == a or m.startswith(a + ".") for a in allowed) for m in ours), ours
