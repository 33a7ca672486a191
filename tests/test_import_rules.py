"""The house rule of DESIGN.md: no room imports a room above it.

An AST walk over every module of the six rooms finds each absolute import (including imports inside
functions and ``importlib.import_module("...")`` / ``__import__("...")`` calls with a literal name)
and checks it against :data:`ALLOWED`. A second test runs the same checker over a small tree with a
deliberately wrong import and expects it to be reported, so the rule cannot pass vacuously.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
ROOMS = ("schemas", "pipeline", "collectors", "learners", "planners", "apps")
ALLOWED: dict[str, tuple[str, ...]] = {
    "schemas": (),
    "pipeline": ("schemas",),
    "collectors": ("schemas", "pipeline", "learners.ppo.policy"),  # the expert policy class only
    "learners": ("schemas", "pipeline"),
    "planners": ("schemas", "pipeline", "learners"),
    "apps": ("schemas", "pipeline", "collectors", "learners", "planners"),
}
"""Room -> what it may import besides itself (a dotted prefix allows that module and below)."""


def _imported_names(tree: ast.AST) -> list[tuple[int, str]]:
    out: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.append((node.lineno, node.module))
            out += [(node.lineno, f"{node.module}.{a.name}") for a in node.names]
        elif isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant):
            fn = node.func
            name = fn.attr if isinstance(fn, ast.Attribute) else fn.id if isinstance(fn, ast.Name) else ""
            if name in ("import_module", "__import__") and isinstance(node.args[0].value, str):
                out.append((node.lineno, node.args[0].value))
    return out


def _allowed(room: str, module: str) -> bool:
    if module.split(".")[0] == room:
        return True
    return any(module == p or module.startswith(p + ".") for p in ALLOWED[room])


def violations(root: Path) -> list[str]:
    """``path:line: room imports module`` for every import a room may not make."""
    bad: list[str] = []
    for room in ROOMS:
        for path in sorted((root / room).rglob("*.py")) if (root / room).is_dir() else []:
            tree = ast.parse(path.read_text(), filename=str(path))
            for line, module in _imported_names(tree):
                top = module.split(".")[0]
                if top not in ROOMS or top == room:
                    continue
                # `from learners.ppo import policy` names learners.ppo and learners.ppo.policy: one must pass
                if _allowed(room, module):
                    continue
                siblings = [m for ln, m in _imported_names(tree) if ln == line and m != module]
                if any(_allowed(room, m) and (m.startswith(module + ".")) for m in siblings):
                    continue
                bad.append(f"{path.relative_to(root)}:{line}: {room} imports {module}")
    return sorted(set(bad))


def test_no_room_imports_a_room_it_may_not() -> None:
    assert violations(REPO) == []


@pytest.mark.parametrize(
    ("room", "source", "culprit"),
    [
        ("pipeline", "from learners.store import load_checkpoint\n", "learners.store"),
        ("learners", "def f():\n    import planners.mppi\n", "planners.mppi"),
        ("collectors", "from learners.train import Trainer\n", "learners.train"),
        ("schemas", "import importlib\nimportlib.import_module('pipeline.bus')\n", "pipeline.bus"),
        ("planners", "from apps import demo\n", "apps"),
    ],
)
def test_the_checker_catches_a_wrong_import(tmp_path: Path, room: str, source: str, culprit: str) -> None:
    (tmp_path / room).mkdir()
    (tmp_path / room / "bad.py").write_text(source)
    found = violations(tmp_path)
    assert found and all(culprit in v for v in found), found


def test_the_checker_allows_what_design_allows(tmp_path: Path) -> None:
    (tmp_path / "collectors").mkdir()
    (tmp_path / "collectors" / "ok.py").write_text("from learners.ppo import policy\nfrom pipeline.bus import x\n")
    (tmp_path / "apps").mkdir()
    (tmp_path / "apps" / "ok.py").write_text("from planners.mppi import MPPI\nimport collectors.main\n")
    assert violations(tmp_path) == []
