"""Imports point down the layers (docs/ARCHITECTURE.md, Packages).

Every module of the four packages is parsed (ast, not imported), every import in it (top level,
inside functions, under TYPE_CHECKING; relative ones resolved) is checked against the packages
and sub-packages it may depend on. A new sub-package of `simulator_client` must be declared in
`SIMULATOR_PARTS` (where it sits in the order) before its modules pass.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

PACKAGES: dict[str, frozenset[str]] = {
    "services": frozenset(),
    "dispatcher": frozenset({"services"}),
    "repositioner": frozenset({"services", "dispatcher"}),
    "simulator_client": frozenset({"services", "dispatcher", "repositioner"}),
}
"""Each top package and the project packages it may import from."""

REPOSITIONER_MAY_NOT = ("dispatcher.api", "dispatcher.service")
"""The repositioner may use the dispatcher's algorithms (its insertion heuristic), never its
web service."""

SIMULATOR_PARTS: dict[str, frozenset[str]] = {
    "world": frozenset(),
    "run": frozenset({"world"}),
    "up": frozenset(),
    "view": frozenset(),
    "replay": frozenset({"world", "run", "up"}),
    "experiments": frozenset({"world", "run"}),
    "report": frozenset({"experiments"}),
    "cli": frozenset({"world", "run", "up", "view", "replay", "experiments", "report"}),
}
"""Each sub-package of simulator_client and the sibling sub-packages it may import from."""


def module_name(path: Path, root: Path = ROOT) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imported_modules(path: Path, root: Path = ROOT) -> list[tuple[int, str]]:
    """(line, absolute module name) of every import statement in the file."""
    tree = ast.parse(path.read_text(), filename=str(path))
    name = module_name(path, root)
    package = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
    found: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.extend((node.lineno, alias.name) for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - (node.level - 1)]
                target = ".".join([*base, node.module] if node.module else base)
            else:
                target = node.module or ""
            found.append((node.lineno, target))
            if "." not in target:  # `from simulator_client import run`: the sub-package run
                found.extend((node.lineno, f"{target}.{a.name}") for a in node.names)
    return found


def violations(path: Path, root: Path = ROOT) -> list[str]:
    """Why each upward (or sideways, undeclared) import of the file is not allowed."""
    here = module_name(path, root).split(".")
    where = path.relative_to(root)
    top = here[0]
    problems: list[str] = []
    for line, target in imported_modules(path, root):
        parts = target.split(".")
        if parts[0] not in PACKAGES or parts[0] == top and top != "simulator_client":
            if top == "repositioner" and target.startswith(REPOSITIONER_MAY_NOT):
                problems.append(f"{where}:{line}: imports {target}")
            continue
        if parts[0] != top:
            if parts[0] not in PACKAGES[top]:
                problems.append(f"{where}:{line}: {top} imports {target}")
            elif top == "repositioner" and target.startswith(REPOSITIONER_MAY_NOT):
                problems.append(f"{where}:{line}: imports {target}")
            continue
        # within simulator_client: the sub-packages' order
        mine = here[1] if len(here) > 1 else None
        theirs = parts[1] if len(parts) > 1 else None
        if mine is None or theirs is None or theirs == mine:
            continue
        if mine not in SIMULATOR_PARTS:
            problems.append(f"{where}: sub-package {mine} not in SIMULATOR_PARTS")
        elif theirs not in SIMULATOR_PARTS[mine]:
            problems.append(f"{where}:{line}: simulator_client.{mine} imports {target}")
    return problems


def package_modules() -> list[Path]:
    return sorted(p for top in PACKAGES for p in (ROOT / top).rglob("*.py"))


def test_every_package_module_is_parsed() -> None:
    names = {module_name(p) for p in package_modules()}
    # a few modules of each layer, so a wrong root or glob cannot pass with nothing to check
    for expected in (
        "services.cli_options",
        "dispatcher.api.cli",
        "repositioner.worker_cli",
        "simulator_client.cli.main",
        "simulator_client.world.world",
    ):
        assert expected in names


def test_simulator_client_has_only_declared_sub_packages() -> None:
    root = ROOT / "simulator_client"
    loose = sorted(p.name for p in root.glob("*.py") if p.name != "__init__.py")
    assert loose == [], f"modules outside a sub-package: {loose}"
    parts = sorted(p.name for p in root.iterdir() if (p / "__init__.py").exists())
    assert parts == sorted(SIMULATOR_PARTS)


@pytest.mark.parametrize("path", package_modules(), ids=lambda p: module_name(p))
def test_imports_point_down(path: Path) -> None:
    assert violations(path) == []


def test_an_upward_import_is_found(tmp_path: Path) -> None:
    """The checker itself: an upward import inside a function, a sideways one between the
    dispatcher and the repositioner, a relative one within simulator_client, the repositioner
    reaching the web service, and a sub-package nobody declared are each found; a downward
    import is not."""
    cases = {
        "services/x.py": "def f():\n    from simulator_client.run import kpis\n",
        "dispatcher/y.py": "from repositioner.base import Forecast\n",
        "repositioner/w.py": "import dispatcher.api.app\n",
        "simulator_client/world/z.py": "from ..run import embedded\n",
        "simulator_client/extra/v.py": "from simulator_client.world import world\n",
        "simulator_client/run/ok.py": "from simulator_client.world.world import World\n"
        "from dispatcher.insertion import x\nimport numpy\n",
    }
    for rel, text in cases.items():
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text(text)
    found = {rel: violations(tmp_path / rel, tmp_path) for rel in cases}
    assert found["services/x.py"][0] == "services/x.py:2: services imports simulator_client.run"
    assert found["dispatcher/y.py"] == ["dispatcher/y.py:1: dispatcher imports repositioner.base"]
    assert found["repositioner/w.py"] == ["repositioner/w.py:1: imports dispatcher.api.app"]
    assert found["simulator_client/world/z.py"][0] == (
        "simulator_client/world/z.py:1: simulator_client.world imports simulator_client.run"
    )
    assert "sub-package extra not in SIMULATOR_PARTS" in found["simulator_client/extra/v.py"][0]
    assert found["simulator_client/run/ok.py"] == []
