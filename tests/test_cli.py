"""One consistent command line (README, Command line): help without a command, --version,
the environment variables in one list, times checked, a window without trips, --out checked
before any work."""

from __future__ import annotations

import argparse
import ast
import importlib.metadata
import re
import subprocess
import sys
from pathlib import Path

import pytest

from services.cli_options import out_folder
from services.env_vars import COMPOSE_ONLY, ENVIRONMENT
from simulator_client.cli.main import build_parser, main

ROOT = Path(__file__).resolve().parents[1]
RIDEPOOL = [sys.executable, "-m", "simulator_client.cli"]
SMALL = ["--scenario", "fleetpy-example", "--demand", "example_100", "--fleet", "3"]
SMALL += ["--no-progress", "--json"]


def ridepool(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*RIDEPOOL, *args], capture_output=True, text=True, timeout=120)


def error_lines(err: str) -> list[str]:
    return [line for line in err.splitlines() if line.startswith("ridepool: error:")]


# -- help and version --------------------------------------------------------------------------


def test_bare_ridepool_prints_the_help() -> None:
    done = ridepool()
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("usage: ridepool")
    for command in ("simulate", "replay", "experiment", "report", "env"):
        assert re.search(rf"^\s+{command}\s", done.stdout, re.M), command
    assert "ridepool env" in done.stdout  # the epilog points to the variables


@pytest.mark.parametrize("group", ["scenario", "tokens", "runs", "experiment"])
def test_a_bare_command_group_prints_its_help(
    group: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main([group]) == 0
    assert capsys.readouterr().out.startswith(f"usage: ridepool {group}")


def _commands(parser: argparse.ArgumentParser, words: tuple[str, ...] = ()) -> list:
    """Every (words, parser) of the command tree, the root included."""
    out = [(words, parser)]
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, child in action.choices.items():
                out += _commands(child, (*words, name))
    return out


@pytest.mark.parametrize("words", [w for w, _ in _commands(build_parser())], ids=" ".join)
def test_a_usage_error_is_one_line_naming_the_command(
    words: tuple[str, ...], capsys: pytest.CaptureFixture[str]
) -> None:
    """argparse's own errors (an unknown option, a bad choice, a missing required option) are
    one line and exit 2, like every other input error: no usage block before them."""
    with pytest.raises(SystemExit) as stop:
        main([*words, "--no-such-option-x"])
    assert stop.value.code == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    lines = captured.err.splitlines()  # the unknown option, or a required one missing first
    assert len(lines) == 1 and lines[0].startswith("ridepool") and " error: " in lines[0], lines
    assert lines[0].endswith("--help`)"), lines


def test_a_bad_choice_names_the_command_and_its_help(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as stop:
        main(["simulate", "--fleet", "2", "--repositioning", "smapling", "--out", "x"])
    assert stop.value.code == 2
    assert capsys.readouterr().err.splitlines() == [
        "ridepool simulate: error: argument --repositioning: invalid choice: 'smapling' (choose "
        "from 'none', 'react', 'qt', 'hor', 'sampling') (see `ridepool simulate --help`)"
    ]


def test_version_is_the_package_version() -> None:
    done = ridepool("--version")
    assert done.returncode == 0
    assert done.stdout.strip() == f"ridepool {importlib.metadata.version('ridepool')}"


# -- environment variables ---------------------------------------------------------------------


def names_in_code() -> set[str]:
    """Every RIDEPOOL_* name a string literal of the packages spells (f-string parts too)."""
    found: set[str] = set()
    for top in ("services", "dispatcher", "repositioner", "simulator_client"):
        for path in (ROOT / top).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.Constant) and isinstance(node.value, str):
                    found.update(re.findall(r"\bRIDEPOOL_[A-Z0-9_]+", node.value))
    return found


def listed(name: str) -> bool:
    families = [v.name.split("<")[0] for v in ENVIRONMENT if "<" in v.name]
    names = {v.name for v in ENVIRONMENT} | set(COMPOSE_ONLY)
    return name in names or any(name.startswith(f) for f in families)


def test_every_variable_the_code_reads_is_listed() -> None:
    names = names_in_code()
    assert {"RIDEPOOL_CACHE_DIR", "RIDEPOOL_REDIS_URL", "RIDEPOOL_TOKEN"} <= names
    assert sorted(n for n in names if not listed(n)) == []


def test_ridepool_env_and_the_readme_list_them_all(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["env"]) == 0
    out = capsys.readouterr().out
    readme = (ROOT / "README.md").read_text()
    section = readme.split("## Environment variables", 1)[1].split("\n## ", 1)[0]
    for v in ENVIRONMENT:
        assert re.search(rf"^{re.escape(v.name)}$", out, re.M), v.name
        assert f"`{v.name}`" in section, v.name
    for name in COMPOSE_ONLY:
        assert name in out and f"`{name}`" in section, name
        assert "${" + name in (ROOT / "docker-compose.yml").read_text(), name


def test_ridepool_env_says_what_is_in_use_hiding_secrets(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.setenv("RIDEPOOL_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setenv("RIDEPOOL_REDIS_URL", "redis://:s3cret@127.0.0.1:6380/0")
    monkeypatch.setenv("RIDEPOOL_TOKEN", "rp_abc")
    assert main(["env"]) == 0
    out = capsys.readouterr().out.split("In use here:", 1)[1]
    assert f"cache folder  {tmp_path / 'cache'}" in out and "data folder   " in out
    assert "RIDEPOOL_REDIS_URL=redis://:***@127.0.0.1:6380/0" in out
    assert "RIDEPOOL_TOKEN=***" in out and "s3cret" not in out and "rp_abc" not in out


def test_the_listing_check_catches_a_stray_name() -> None:
    assert listed("RIDEPOOL_DISPATCHER_MAX_SNAP_M")  # a dispatcher setting: the family
    assert not listed("RIDEPOOL_CACHEDIR")


# -- times -------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("times", "says"),
    [
        (["--start", "25h"], "--start 25h (25:00) is not before --end (default 02:00)"),
        (["--start", "2h", "--end", "1h"], "--start 2h (02:00) is not before --end 1h"),
        (["--end", "49h"], "--end 49h: times run from 0h (the scenario's midnight) to 48h"),
        (["--start", "7x"], "--start 7x: cannot read time '7x'"),
    ],
)
@pytest.mark.parametrize("command", ["simulate", "replay"])
def test_a_bad_window_is_one_line_naming_the_option(
    command: str,
    times: list[str],
    says: str,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    out = tmp_path / "run"
    argv = [command, *SMALL, *times, "--out", str(out)]
    if command == "replay":  # nobody listens there: the check comes before any call
        argv += ["--dispatcher", "http://127.0.0.1:9"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert len(error_lines(err)) == 1 and says in err, err
    assert not out.exists()


def test_the_dispatcher_and_worker_check_their_window(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["dispatcher", "--scenario", "fleetpy-example", "--start", "25h"]) == 2
    assert "slice start 25:00" in capsys.readouterr().err
    argv = ["repositioner", "--scenario", "fleetpy-example", "--end", "50h"]
    assert main([*argv, "--redis-url", "redis://127.0.0.1:9/0"]) == 2
    assert "--end 50h: times run from 0h" in capsys.readouterr().err


# -- a window without trips, --out ------------------------------------------------------------


def test_a_window_without_trips_is_a_warning(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "late"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    argv = ["simulate", *SMALL, "--start", "40h", "--end", "41h", "--out", str(out)]
    assert main(argv) == 2  # a non-empty folder, no --overwrite: refused, untouched
    err = capsys.readouterr().err
    assert f"--out {out}: the folder is not empty (give --overwrite" in err
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]

    assert main([*argv, "--overwrite"]) == 0
    err = capsys.readouterr().err
    warnings = [line for line in err.splitlines() if line.startswith("ridepool: warning:")]
    assert len(warnings) == 1 and "no trips in the window 40:00-41:00" in warnings[0]
    assert not error_lines(err)
    assert (out / "kpis.json").exists() and (out / "notes.txt").read_text() == "mine"


def test_a_failed_run_leaves_no_folder(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "a" / "b"
    broken = tmp_path / "not-trips.csv"
    broken.write_text("these,are,not\ntrips,at,all\n")
    argv = ["simulate", *SMALL, "--repositioning", "qt", "--forecast", "historical"]
    argv += ["--history-trips", str(broken), "--out", str(out)]
    assert main(argv) == 2  # the other day's trips are read after --out was made
    assert len(error_lines(capsys.readouterr().err)) == 1
    assert not (tmp_path / "a").exists()


def test_a_failed_replay_leaves_no_folder(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "replay"
    argv = ["replay", *SMALL, "--dispatcher", "http://127.0.0.1:9", "--out", str(out)]
    assert main(argv) == 1  # nobody answers: a ReplayError after --out was made
    assert error_lines(capsys.readouterr().err)
    assert not out.exists()


def test_a_file_as_out_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main(["simulate", *SMALL, "--out", str(blocker)]) == 2
    assert f"--out {blocker}: exists and is not a folder" in capsys.readouterr().err
    assert main(["experiment", "paper", "--quick", "--out", str(blocker)]) == 2
    assert f"--out {blocker}: exists and is not a folder" in capsys.readouterr().err
    assert blocker.read_text() == "x"


def test_experiment_refuses_a_folder_that_is_not_a_grid(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "other.txt").write_text("x")
    assert main(["experiment", "paper", "--quick", "--out", str(tmp_path)]) == 2
    assert "the folder is not empty" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["other.txt"]


@pytest.mark.parametrize("out", ["a-file", "a-folder"])
def test_experiment_dry_run_checks_out_as_the_run_does(
    out: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "a-file").write_text("x")
    (tmp_path / "a-folder").mkdir()
    (tmp_path / "a-folder" / "other.txt").write_text("x")
    argv = ["experiment", "paper", "--quick", "--dry-run", "--out", str(tmp_path / out)]
    assert main(argv) == 2
    captured = capsys.readouterr()
    assert len(error_lines(captured.err)) == 1 and f"--out {tmp_path / out}: " in captured.err
    assert captured.out == ""  # no commands printed
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["a-file", "a-folder", "other.txt"]


def test_experiment_dry_run_makes_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "new" / "grid"
    assert main(["experiment", "paper", "--quick", "--dry-run", "--out", str(out)]) == 0
    assert f"--out {out}/runs/" in capsys.readouterr().out
    assert list(tmp_path.iterdir()) == []


def test_report_refuses_a_non_empty_out(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "run"
    run.mkdir()
    (run / "kpis.json").write_text("{}")
    out = tmp_path / "out"
    out.mkdir()
    (out / "x").write_text("x")
    with pytest.raises(SystemExit) as stop:
        main(["report", str(run), "--out", str(out)])
    assert stop.value.code == 2
    assert "the folder is not empty (give --overwrite" in capsys.readouterr().err


def test_out_folder_removes_only_what_it_made_and_left_empty(tmp_path: Path) -> None:
    target = tmp_path / "x" / "y"
    with pytest.raises(RuntimeError), out_folder(target, overwrite=False):
        (target / "sub" / "deeper").mkdir(parents=True)
        raise RuntimeError("the run failed")
    assert list(tmp_path.iterdir()) == []  # x, y, sub, deeper: all made here, all empty

    with pytest.raises(RuntimeError), out_folder(target, overwrite=False):
        (target / "sub").mkdir()
        (target / "sub" / "part.csv").write_text("written before the failure")
        raise RuntimeError("the run failed")
    assert (target / "sub" / "part.csv").exists()  # a file is never removed

    kept = tmp_path / "existing"
    kept.mkdir()
    with pytest.raises(RuntimeError), out_folder(kept, overwrite=False):
        raise RuntimeError("the run failed")
    assert kept.is_dir()  # not made here: left alone


def test_ctrl_c_is_one_line_exit_130_and_no_folder_left(tmp_path: Path) -> None:
    import signal

    out = tmp_path / "run"
    with subprocess.Popen(
        [sys.executable, "-m", "simulator_client.cli", "simulate", "--scenario",
         "fleetpy-example", "--fleet", "10", "--no-progress", "--out", str(out)],
        stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True,
    ) as proc:  # fmt: skip
        assert proc.stderr is not None
        first = proc.stderr.readline()  # the scenario is loading: the command is under way
        proc.send_signal(signal.SIGINT)
        rest = proc.stderr.read()
        code = proc.wait(timeout=120)
    assert first.startswith("loading"), first
    assert code == 130, rest
    assert "Traceback" not in rest and rest.endswith("ridepool: interrupted\n"), rest
    assert not out.exists()
