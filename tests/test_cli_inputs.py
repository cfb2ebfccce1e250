"""Bad input on the command line is one error line and exit status 2, never a traceback (README,
Command-line conventions): ports out of range, a folder where a file is expected, times with 60
minutes or more, a missing file."""

from __future__ import annotations

import argparse
import socket
from pathlib import Path

import pytest
import redis

from services.timefmt import parse_time_s
from simulator_client.cli.main import build_parser, main, path_error_line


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


# -- a folder where a file is expected ---------------------------------------------------------

SIM = ["simulate", "--scenario", "fleetpy-example", "--fleet", "2", "--end", "10m"]
FOLDER_AS_FILE = [
    (["scenario", "show"], "--trips"),
    (["scenario", "show"], "--graphml"),
    ([*SIM, "--repositioning", "qt", "--forecast", "historical"], "--history-trips"),
    (SIM, "--initial-positions"),
    (["dispatcher"], "--trips"),
    (["repositioner"], "--history-trips"),
]


@pytest.mark.parametrize("kind", ["a folder", "missing"])
@pytest.mark.parametrize(("words", "option"), FOLDER_AS_FILE)
def test_a_folder_or_a_missing_file_is_one_error_line_before_any_work(
    words: list[str],
    option: str,
    kind: str,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    path = tmp_path / "a-folder"
    if kind == "a folder":
        path.mkdir()
    out = tmp_path / "run"
    argv = [*words, option, str(path)]
    if words[0] == "simulate":
        argv += ["--out", str(out)]
    with pytest.raises(SystemExit) as stop:
        main(argv)
    assert stop.value.code == 2
    err = capsys.readouterr().err
    errors = [line for line in err.splitlines() if "error:" in line]
    assert len(errors) == 1 and option in errors[0] and str(path) in errors[0], err
    says = "is a folder" if kind == "a folder" else "no such file"
    assert says in errors[0] and "loading" not in err, err  # before the scenario loads
    assert not out.exists()


@pytest.mark.parametrize(
    ("variable", "says"),
    [
        ("RIDEPOOL_DATA_DIR", "holds no chicago or fleetpy_example/ folder"),
        ("RIDEPOOL_CACHE_DIR", "a file stands where a folder is to be made"),
    ],
)
def test_a_path_error_past_the_options_is_one_error_line(
    variable: str,
    says: str,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    monkeypatch.setenv(variable, str(blocker))
    assert main(["scenario", "show", "--scenario", "fleetpy-example"]) == 2
    err = capsys.readouterr().err
    errors = [line for line in err.splitlines() if line.startswith("ridepool: error:")]
    assert len(errors) == 1 and str(blocker) in errors[0] and says in errors[0], err


def test_an_os_error_without_a_path_is_not_hidden() -> None:
    assert path_error_line(PermissionError(1, "Operation not permitted")) is None
    assert path_error_line(ConnectionResetError(104, "reset", "x")) is None
    line = path_error_line(IsADirectoryError(21, "Is a directory", "/tmp"))
    assert line == "ridepool: error: /tmp: is a folder where a file was expected"


# -- times -------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "seconds"),
    [("7h", 25200), ("7h30m", 27000), ("90m", 5400), ("90m30s", 5430), ("45s", 45),
     ("7:30", 27000), ("7:30:15", 27015), ("0:59", 3540), ("7h59m59s", 28799), ("48h", 172800),
     ("25200", 25200)],
)  # fmt: skip
def test_times_are_read(text: str, seconds: float) -> None:
    assert parse_time_s(text) == seconds


@pytest.mark.parametrize(
    ("text", "says"),
    [
        ("7:75", "minutes 75 must be below 60"),
        ("0:60", "minutes 60 must be below 60"),
        ("7h75m", "minutes 75 must be below 60"),
        ("7:30:60", "seconds 60 must be below 60"),
        ("7m60s", "seconds 60 must be below 60"),
        ("1h60s", "seconds 60 must be below 60"),
        ("30m7h", "give h, m and s once each, in this order"),
        ("7h7h", "give h, m and s once each, in this order"),
        ("7:5", "cannot read time '7:5'"),
    ],
)
def test_minutes_or_seconds_of_60_are_one_error_line(
    text: str, says: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    argv = ["simulate", "--scenario", "fleetpy-example", "--fleet", "2", "--start", text]
    assert main([*argv, "--end", "47h", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    errors = [line for line in err.splitlines() if line.startswith("ridepool: error:")]
    assert len(errors) == 1 and f"--start {text}: " in errors[0] and says in errors[0], err
    assert not out.exists()


# -- a busy port -------------------------------------------------------------------------------


@pytest.mark.redis
def test_a_busy_port_is_one_error_line_and_claims_no_run(
    redis_client: redis.Redis, redis_url: str, prefix: str, capsys: pytest.CaptureFixture[str]
) -> None:
    run = prefix.removeprefix("ridepool:")
    with socket.socket() as other:  # someone else listens there
        other.bind(("127.0.0.1", 0))
        other.listen()
        port = other.getsockname()[1]
        argv = ["dispatcher", "--scenario", "fleetpy-example", "--redis-url", redis_url]
        assert main([*argv, "--run", run, "--port", str(port)]) == 2
    err = capsys.readouterr().err
    assert err.splitlines() == [
        f"ridepool: error: --host 127.0.0.1 --port {port}: cannot listen there: the port is in "
        "use (another dispatcher? `ridepool down`); choose another --port"
    ]
    assert list(redis_client.scan_iter(match=f"{prefix}:*")) == []  # the run was not claimed


NUMBERS = [
    ("--subsample", "0"),
    ("--subsample", "1.5"),
    ("--gamma", "2"),
    ("--gamma", "nan"),
    ("--samples", "0"),
    ("--samples", "two"),
    ("--horizon-s", "-60"),
    ("--horizon-s", "inf"),
    ("--date", "2022-13-01"),
    ("--date", "20220517"),
    ("--seed", "-1"),
    ("--seed", "4294967296"),
    ("--seed", "1.5"),
    ("--value-of-time-ct-per-s", "-1"),
    ("--distance-cost-ct-per-m", "nan"),
]


@pytest.mark.parametrize(("option", "bad"), NUMBERS)
def test_a_number_or_date_out_of_range_is_refused_naming_the_option(
    option: str, bad: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Refused while the command line is read (nothing made, no scenario loaded), naming the
    option and the value."""
    out = tmp_path / "run"
    with pytest.raises(SystemExit) as stop:
        main(["simulate", "--fleet", "2", option, bad, "--out", str(out)])
    assert stop.value.code == 2
    err = capsys.readouterr().err
    errors = [line for line in err.splitlines() if "error:" in line]
    assert len(errors) == 1 and option in errors[0] and repr(bad) in errors[0], err
    assert "Traceback" not in err and not out.exists()


def test_numbers_and_dates_in_range_are_taken() -> None:
    from services.cli_numbers import (
        fraction,
        iso_date,
        non_negative,
        positive_count,
        positive_seconds,
        seed_number,
        unit_interval,
    )

    assert seed_number("0") == 0 and seed_number("4294967295") == 2**32 - 1
    assert non_negative("0") == 0.0 and non_negative("0.25") == 0.25
    assert fraction("1") == 1.0 and fraction("0.25") == 0.25
    assert unit_interval("0") == 0.0 and unit_interval("1") == 1.0
    assert positive_count("3") == 3 and positive_seconds("2700") == 2700.0
    assert iso_date("2022-05-17") == "2022-05-17"


@pytest.mark.parametrize(
    "bad", ["127.0.0.1:8791", "localhost:9", "ftp://127.0.0.1:8000", "http://", "http://h:99999"]
)
def test_a_dispatcher_url_without_scheme_or_host_is_one_error_line(
    bad: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """`replay --dispatcher` is refused while the command line is read (it used to fail at the
    first call as "cannot reach the dispatcher", exit 1), naming the option and the value."""
    out = tmp_path / "run"
    with pytest.raises(SystemExit) as stop:
        main(["replay", "--fleet", "2", "--dispatcher", bad, "--out", str(out)])
    assert stop.value.code == 2
    err = capsys.readouterr().err
    errors = [line for line in err.splitlines() if "error:" in line]
    assert len(errors) == 1 and "--dispatcher" in errors[0] and repr(bad) in errors[0], err
    assert not out.exists()


def test_a_dispatcher_url_is_taken_as_given() -> None:
    from services.cli_numbers import http_url

    for url in ("http://127.0.0.1:8000", "https://dispatch.example.org", "http://[::1]:8000/"):
        assert http_url(url) == url


@pytest.mark.parametrize(
    ("words", "ignored"),
    [
        (["--scenario", "fleetpy-example", "--trips", "TRIPS"], ["--trips"]),
        (["--scenario", "fleetpy-example", "--date", "2022-05-16", "--graphml", "TRIPS"],
         ["--graphml", "--date"]),
        (["--scenario", "fleetpy-example", "--all-dates"], ["--all-dates"]),
        (["--demand", "example_100"], ["--demand"]),
        (["--trips", "TRIPS", "--date", "2022-05-16"], []),
        (["--scenario", "fleetpy-example", "--demand", "example_100"], []),
    ],
)  # fmt: skip
def test_an_option_the_scenario_does_not_read_is_a_warning(
    words: list[str], ignored: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from services.cli_options import scenario_config
    from simulator_client.cli.main import build_parser

    trips = tmp_path / "trips.csv"
    trips.write_text("x\n")
    argv = ["scenario", "show", *[str(trips) if w == "TRIPS" else w for w in words]]
    scenario_config(build_parser().parse_args(argv))
    warnings = [line for line in capsys.readouterr().err.splitlines() if "warning:" in line]
    assert [w.split()[2] for w in warnings] == ignored
