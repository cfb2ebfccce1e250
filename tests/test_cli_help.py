"""Every option of every `ridepool` command says its default and its unit (docs: README,
Command line).

The rule, per option that takes a value (flags say what they switch, no more):
- its help is not empty;
- an optional one says "default" or "required"; when the parser has a default value, the help
  shows that value (so a changed default with a stale help fails), e.g. `(default 900 s)`;
- a number names its unit: a unit suffix in the option (`--horizon-s`, `--max-snap-m`,
  `--max-body-bytes`) or a unit word in the help (s, m, vehicles, processes, ...), or it is a
  plain ratio or count the help calls so (fraction, factor, seed, port, ...).
The dispatcher's options default to None (its settings come from the environment too): their
help must show the settings' own default (`DispatcherSettings`).
"""

from __future__ import annotations

import argparse
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from simulator_client.cli.main import build_parser

UNIT_SUFFIXES = ("-s", "-m", "-km", "-bytes", "-h")
UNIT_WORDS = re.compile(
    r"\b(s|seconds|m|km|h|bytes|MiB|vehicles|processes|simulations|runs|samples|requests|"
    r"fraction|factor|discount|seed|port|percent|id)\b"
)


def commands() -> Iterator[tuple[str, argparse.ArgumentParser]]:
    """(command words, parser) of `ridepool` and of every sub-command, depth first."""

    def walk(words: str, parser: argparse.ArgumentParser) -> Iterator[Any]:
        yield words, parser
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for name, child in action.choices.items():
                    yield from walk(f"{words} {name}", child)

    yield from walk("ridepool", build_parser())


def value_options() -> list[tuple[str, argparse.Action, str]]:
    """(command, action, expanded help) of every option that takes a value."""
    found = []
    for words, parser in commands():
        formatter = parser._get_formatter()
        for action in parser._actions:
            if action.nargs == 0 or isinstance(action, argparse._SubParsersAction):
                continue  # flags, --help, --version, the command list
            text = formatter._expand_help(action) if action.help else ""
            found.append((words, action, text))
    return found


def spellings(value: Any) -> set[str]:
    """How a help text may show a default value."""
    if isinstance(value, bool):
        return {str(value).lower()}
    if isinstance(value, float):
        return {f"{value:g}", f"{value:,.0f}" if value.is_integer() else f"{value:g}", str(value)}
    if isinstance(value, int):
        return {str(value), f"{value:,}"}
    if isinstance(value, Path):
        return {str(value)}
    return {str(value)}


def option_name(action: argparse.Action) -> str:
    return max(action.option_strings, key=len) if action.option_strings else action.dest


def problems_of(words: str, action: argparse.Action, text: str) -> list[str]:
    name = f"{words} {option_name(action)}"
    if not text.strip():
        return [f"{name}: no help"]
    found = []
    lower = text.lower()
    if action.option_strings and not action.required:
        if "default" not in lower:
            found.append(f"{name}: the help does not say its default: {text!r}")
        elif action.default is not None and action.default is not argparse.SUPPRESS:
            if not any(s in text for s in spellings(action.default)):
                found.append(f"{name}: the help does not show the default {action.default!r}")
    numeric = action.type in (int, float)
    if numeric and not option_name(action).endswith(UNIT_SUFFIXES) and not UNIT_WORDS.search(text):
        found.append(f"{name}: a number without a unit: {text!r}")
    return found


OPTIONS = value_options()


def test_every_command_is_walked() -> None:
    names = {words for words, _ in commands()}
    for expected in (
        "ridepool simulate",
        "ridepool dispatcher",
        "ridepool tokens create",
        "ridepool experiment paper",
        "ridepool report",
        "ridepool env",
    ):
        assert expected in names
    assert len(OPTIONS) > 100  # a walker that found nothing cannot pass


@pytest.mark.parametrize(
    ("words", "action", "text"), OPTIONS, ids=[f"{w} {option_name(a)}" for w, a, _ in OPTIONS]
)
def test_option_help_says_default_and_unit(words: str, action: argparse.Action, text: str) -> None:
    assert problems_of(words, action, text) == []


def test_dispatcher_help_shows_the_settings_defaults() -> None:
    from dispatcher.api.settings import DispatcherSettings

    fields = DispatcherSettings.model_fields
    dispatcher = dict(commands())["ridepool dispatcher"]
    checked = 0
    for action in dispatcher._actions:
        dest = {"start": "start_s"}.get(action.dest, action.dest)
        field = fields.get(dest)
        if field is None or field.default is None or not action.option_strings:
            continue
        if action.nargs == 0 or isinstance(field.default, bool):
            continue
        checked += 1
        default = field.default
        shown = spellings(default) | ({"0h"} if dest == "start_s" else set())
        assert any(s in (action.help or "") for s in shown), (action.dest, default, action.help)
    assert checked >= 8


def test_the_rule_catches_a_bare_help() -> None:
    """The checker itself, on options made to break each part of the rule."""
    p = argparse.ArgumentParser(prog="x")
    cases = {
        "--fleet": p.add_argument("--fleet", type=int, default=3, help="how many"),
        "--gamma": p.add_argument("--gamma", type=float, default=0.5, help="discount (default 1)"),
        "--mode": p.add_argument("--mode", default="a", help="which mode"),
        "--quiet": p.add_argument("--quiet", default=None, help=""),
        "--poll-s": p.add_argument("--poll-s", type=float, default=0.5, help="(default 0.5)"),
    }
    got = {k: problems_of("x", a, a.help or "") for k, a in cases.items()}
    assert any("does not say its default" in m for m in got["--fleet"])
    assert any("a number without a unit" in m for m in got["--fleet"])
    assert got["--gamma"] == ["x --gamma: the help does not show the default 0.5"]
    assert got["--mode"] == ["x --mode: the help does not say its default: 'which mode'"]
    assert got["--quiet"] == ["x --quiet: no help"]
    assert got["--poll-s"] == []


def test_view_help_says_its_scenario_and_seed_are_the_runs() -> None:
    view = dict(commands())["ridepool view"]
    helps = {a.dest: view._get_formatter()._expand_help(a) for a in view._actions if a.help}
    for dest in ("scenario", "seed"):
        assert "default: the run's, from its kpis.json" in helps[dest], helps[dest]
        assert view.get_default(dest) is None  # read from kpis.json in cmd_view
    simulate = dict(commands())["ridepool simulate"]
    assert simulate.get_default("scenario") == "chicago" and simulate.get_default("seed") == 0
