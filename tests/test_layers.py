"""The package's import layering, checked over the AST (lazy and type-only imports included).

Layers, lowest first: ``errors``, ``jit``, ``draws``, ``registry``, ``schema``, ``params``;
``stl``; ``plan``; ``model``; ``barriers``; ``control``; ``sim``; then the top: ``scenario``,
``flight``, ``replanning``, ``report``, ``bench``, ``cli``. A module may import its own layer and
the ones below it.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

import payloadstl

SRC = Path(payloadstl.__file__).parent
BASE = {"errors", "registry", "schema", "params", "jit", "draws", "columns", "layout", "prebuilt", "__init__"}
TOP = {
    "scenario", "flight", "replanning", "campaign", "report", "bench", "sil", "cli", "examples", "__main__",
}  # fmt: skip
#: package -> the first-level names under payloadstl it may import (besides itself)
ALLOWED: dict[str, set[str]] = {
    "errors": set(),
    "columns": set(),
    "jit": set(),
    "prebuilt": set(),
    "draws": {"errors"},
    "registry": {"errors"},
    "schema": {"errors"},
    "params": {"errors", "schema"},
    "stl": {"errors"},
    "plan": BASE | {"stl"},
    "model": BASE,
    "barriers": BASE | {"stl", "plan", "model"},
    "control": BASE | {"stl", "plan", "model", "barriers"},
    "sim": BASE | {"stl", "plan", "model", "barriers", "control"},
}


def imports_of(path: Path) -> list[tuple[int, str]]:
    """(line, first-level payloadstl name) of every import in a module, relative ones resolved."""
    rel = path.relative_to(SRC)
    package = ["payloadstl", *rel.parts[:-1]]
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - (node.level - 1)]
                names = [".".join([*base, *([node.module] if node.module else [])])]
            else:
                names = [node.module or ""]
        for n in names:
            parts = n.split(".")
            if parts[0] == "payloadstl" and len(parts) > 1:
                out.append((node.lineno, parts[1]))
            elif n == "payloadstl" and isinstance(node, ast.ImportFrom):
                out.extend((node.lineno, a.name) for a in node.names)  # from payloadstl import x
    return out


def violations() -> list[str]:
    bad = []
    for path in sorted(SRC.rglob("*.py")):
        rel = path.relative_to(SRC)
        top = rel.parts[0].removesuffix(".py")
        for line, target in imports_of(path):
            if target == top or target == "__version__":
                continue
            if target == "cli" and top not in ("cli", "__main__"):
                bad.append(f"{rel}:{line} imports payloadstl.cli")
            if top in ALLOWED and target not in ALLOWED[top]:
                bad.append(f"{rel}:{line} ({top}) imports payloadstl.{target}")
            if top == "report" and target in ("cli", "bench"):
                bad.append(f"{rel}:{line} (report) imports payloadstl.{target}")
    return bad


def test_no_upward_imports():
    assert violations() == []


def test_every_package_has_a_layer():
    tops = {p.relative_to(SRC).parts[0].removesuffix(".py") for p in SRC.rglob("*.py")}
    unknown = tops - set(ALLOWED) - TOP - BASE
    assert not unknown, f"add {sorted(unknown)} to the layering"


@pytest.mark.parametrize(
    ("source", "expected"),
    [
        ("from payloadstl.sim.backend import BACKENDS\n", "sim"),
        ("import payloadstl.flight\n", "flight"),
        ("def f():\n    from payloadstl.cli import main\n", "cli"),  # lazy import
        ("import typing\nif typing.TYPE_CHECKING:\n    from payloadstl.report import x\n", "report"),
    ],
)
def test_the_checker_sees_every_kind_of_import(tmp_path, monkeypatch, source, expected):
    pkg = tmp_path / "payloadstl" / "model"
    pkg.mkdir(parents=True)
    (pkg / "bad.py").write_text(source)
    monkeypatch.setattr(sys.modules[__name__], "SRC", tmp_path / "payloadstl")
    targets = [t for _, t in imports_of(pkg / "bad.py")]
    assert expected in targets
    assert any("(model) imports" in v for v in violations())


def test_relative_imports_resolve(tmp_path, monkeypatch):
    pkg = tmp_path / "payloadstl" / "control"
    pkg.mkdir(parents=True)
    (pkg / "bad.py").write_text("from ..sim import backend\nfrom . import nominal\n")
    monkeypatch.setattr(sys.modules[__name__], "SRC", tmp_path / "payloadstl")
    assert [t for _, t in imports_of(pkg / "bad.py")] == ["sim", "control"]
