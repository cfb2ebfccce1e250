"""The --routing scenario option: validated in one line, carried into the scenario config."""

from __future__ import annotations

import subprocess
import sys

import pytest

from services.cli_options import scenario_config
from services.scenario_build import ScenarioConfig
from simulator_client.cli.main import build_parser


def test_bad_routing_is_one_error_line_naming_the_value() -> None:
    run = subprocess.run(
        [sys.executable, "-m", "simulator_client.cli", "simulate", "--routing", "fast"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert run.returncode == 2
    last = run.stderr.strip().splitlines()[-1]
    assert "--routing" in last and "'fast'" in last and "Traceback" not in run.stderr
    with pytest.raises(ValueError, match="routing must be one of dense, on-demand, auto, got 'x'"):
        ScenarioConfig(routing="x")


def test_routing_reaches_the_scenario_config() -> None:
    args = build_parser().parse_args(
        ["simulate", "--scenario", "fleetpy-example", "--routing", "on-demand"]
        + ["--fleet", "2", "--out", "x"]
    )
    assert scenario_config(args).routing == "on-demand"
    default = build_parser().parse_args(["simulate", "--fleet", "2", "--out", "x"])
    assert scenario_config(default).routing == "auto"
