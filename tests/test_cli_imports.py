"""`ridepool --help` and every `ridepool COMMAND --help` import none of the heavy libraries.

The command table is built for every command, so whatever a parser's module imports at its top
is paid by every run, `--help` included (docs/PERFORMANCE.md, "Start-up"). The solvers, the
compiled kernels, the table and geometry libraries are imported where they are used. Each case
runs in a fresh interpreter and reads `sys.modules` after the help was printed.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

import pytest

from simulator_client.cli.main import build_parser

HEAVY = (
    "pandas",
    "pyarrow",
    "numba",
    "llvmlite",
    "ortools",
    "scipy",
    "shapely",
    "networkx",
    "matplotlib",
    "fastapi",
    "distributed",
    "redis",
)
"""Top-level packages that no `--help` may import."""


def command_words() -> list[list[str]]:
    """[] (ridepool itself) and the words of every sub-command, depth first."""
    found: list[list[str]] = [[]]

    def walk(words: list[str], parser: argparse.ArgumentParser) -> None:
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for name, child in action.choices.items():
                    found.append([*words, name])
                    walk([*words, name], child)

    walk([], build_parser())
    return found


def heavy_imported(argv: list[str], *, prelude: str = "") -> list[str]:
    """The `HEAVY` packages in `sys.modules` after `ridepool ARGV` ran in a fresh interpreter
    (after `prelude`, a line of Python)."""
    code = (
        f"{prelude}\n"
        "import json, sys\n"
        "from simulator_client.cli.main import main\n"
        "try:\n"
        f"    main({argv!r})\n"
        "except SystemExit:\n"
        "    pass\n"
        f"print('HEAVY=' + json.dumps(sorted(m for m in {HEAVY!r} if m in sys.modules)))\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    line = [x for x in done.stdout.splitlines() if x.startswith("HEAVY=")][-1]
    return json.loads(line[len("HEAVY=") :])


@pytest.mark.parametrize("words", command_words(), ids=lambda w: " ".join(w) or "ridepool")
def test_help_imports_no_heavy_library(words: list[str]) -> None:
    assert heavy_imported([*words, "--help"]) == []


def test_version_imports_no_heavy_library() -> None:
    assert heavy_imported(["--version"]) == []


def test_the_check_sees_a_heavy_import() -> None:
    """The check itself: a package imported before the help is seen."""
    assert heavy_imported(["--help"], prelude="import shapely") == ["shapely"]
