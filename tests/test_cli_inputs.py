"""Bad input on the command line is one error line and exit status 2, never a traceback (README,
Command-line conventions): ports out of range, a folder where a file is expected, times with 60
minutes or more."""

from __future__ import annotations

import argparse

import pytest

from simulator_client.cli.main import build_parser, main


def port_options() -> list[tuple[list[str], argparse.Action]]:
    """(command words, action) of every --port option of every `ridepool` command."""
    found = []

    def walk(words: list[str], parser: argparse.ArgumentParser) -> None:
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for name, child in dict(action.choices).items():
                    walk([*words, name], child)
            elif "--port" in action.option_strings:
                found.append((words, action))

    walk([], build_parser())
    return found


PORTS = port_options()


def test_every_port_option_is_found() -> None:
    commands = {" ".join(words) for words, _ in PORTS}
    assert {"dispatcher", "up", "down", "view"} <= commands


@pytest.mark.parametrize("bad", ["99999", "65536", "-1", "8o00"])
@pytest.mark.parametrize(("words", "action"), PORTS, ids=[" ".join(w) for w, _ in PORTS])
def test_a_port_out_of_range_is_one_error_line(
    words: list[str], action: argparse.Action, bad: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as stop:
        main([*words, "--port", bad])
    assert stop.value.code == 2
    err = capsys.readouterr().err
    errors = [line for line in err.splitlines() if "error:" in line]
    assert len(errors) == 1 and "--port" in errors[0] and repr(bad) in errors[0], err
    assert "Traceback" not in err


@pytest.mark.parametrize(("words", "action"), PORTS, ids=[" ".join(w) for w, _ in PORTS])
def test_a_port_in_range_is_taken(words: list[str], action: argparse.Action) -> None:
    assert callable(action.type)
    assert action.type("65535") == 65535 and action.type("1") == 1
    if words == ["view"]:  # the view may listen on any free port; the services are told theirs
        assert action.type("0") == 0
    else:
        with pytest.raises(argparse.ArgumentTypeError):
            action.type("0")
