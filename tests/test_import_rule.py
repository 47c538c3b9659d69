"""The layout's import direction (README, "Layout and the contracts between packages"):
sweeps/ and simulator/ import neither adapters nor cellctl; adapters/ imports of sweeps
only sweeps.schema; nobody below cellctl imports cellctl."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def imported_modules(path: Path) -> list[tuple[int, str]]:
    """(line, dotted module) of every import statement in a file, also the nested ones."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out += [(node.lineno, node.module)]
            out += [(node.lineno, f"{node.module}.{a.name}") for a in node.names]
    return out


def violations(package: str, allowed) -> list[str]:
    bad = []
    for path in sorted((ROOT / package).rglob("*.py")):
        for line, module in imported_modules(path):
            top = module.split(".")[0]
            if top in ("sweeps", "simulator", "adapters", "cellctl") and top != package and not allowed(module):
                bad.append(f"{path.relative_to(ROOT)}:{line}: {module}")
    return bad


def _adapters_may_import(module: str) -> bool:
    top = module.split(".")[0]
    if top == "simulator":
        return True
    if top == "sweeps":  # `from sweeps import schema` names sweeps and sweeps.schema
        return module in ("sweeps", "sweeps.schema") or module.startswith("sweeps.schema.")
    return False


@pytest.mark.parametrize("package, allowed", [
    ("sweeps", lambda m: False),
    ("simulator", lambda m: False),
    ("adapters", _adapters_may_import),
])
def test_package_imports_follow_the_layout(package, allowed):
    assert violations(package, allowed) == []


def test_the_rule_catches_a_forbidden_import(tmp_path):
    pkg = tmp_path / "adapters"
    pkg.mkdir()
    (pkg / "bad.py").write_text("def f():\n    from cellctl.daemon import Daemon\n    from sweeps import analysis\n")
    global ROOT
    old, ROOT = ROOT, tmp_path
    try:
        found = violations("adapters", _adapters_may_import)
    finally:
        ROOT = old
    assert found == ["adapters/bad.py:2: cellctl.daemon", "adapters/bad.py:2: cellctl.daemon.Daemon",
                     "adapters/bad.py:3: sweeps.analysis"]
