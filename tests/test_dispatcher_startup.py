"""`ridepool dispatcher`'s start-up failures: one `ridepool: error:` line and exit code 2, no
traceback (the store is opened and the run claimed before uvicorn starts)."""

from __future__ import annotations

import socket
import subprocess
import sys

import pytest
import redis

from dispatcher.api.cli import redacted
from services.state.redis_store import RedisFleetStore
from simulator_client.cli.main import main

START_UP_S = 120  # a bound on a hung start, not a timing assertion


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_an_unreachable_redis_is_one_error_line() -> None:
    url = f"redis://:secret@127.0.0.1:{_free_port()}/0"  # nobody listens there
    command = [sys.executable, "-m", "simulator_client.cli", "dispatcher", "--scenario",
               "fleetpy-example", "--redis-url", url, "--port", str(_free_port())]  # fmt: skip
    done = subprocess.run(command, capture_output=True, text=True, timeout=START_UP_S)
    assert done.returncode == 2, done.stderr
    (line,) = done.stderr.splitlines()
    assert line.startswith(f"ridepool: error: Redis at {redacted(url)} does not answer: ")
    assert "secret" not in done.stderr and "Traceback" not in done.stderr


def test_redacted_hides_only_the_password() -> None:
    assert redacted("redis://:pw@host:6380/1") == "redis://:***@host:6380/1"
    assert redacted("redis://user:pw@host/0") == "redis://user:***@host/0"
    assert redacted("redis://127.0.0.1:6379/0") == "redis://127.0.0.1:6379/0"


@pytest.mark.redis
def test_a_run_of_other_settings_is_one_error_line(
    redis_url: str, redis_client: redis.Redis, prefix: str, capsys
) -> None:
    run = prefix.removeprefix("ridepool:")
    RedisFleetStore(redis_client, prefix=prefix).claim_run({"start_s": "3600.0"})
    code = main(
        ["dispatcher", "--scenario", "fleetpy-example", "--redis-url", redis_url, "--run", run,
         "--port", str(_free_port())]
    )  # fmt: skip
    assert code == 2
    assert capsys.readouterr().err.splitlines() == [
        f"ridepool: error: run {run!r}: start_s: this dispatcher has 0.0, the run has 3600.0 "
        "(start the dispatcher with the run's settings, or give another --run)"
    ]


def test_an_option_out_of_range_is_one_error_line_naming_it(capsys) -> None:
    url = f"redis://127.0.0.1:{_free_port()}/0"  # never reached: the options are refused first
    code = main(["dispatcher", "--speed", "-1", "--ack-timeout-s", "0", "--redis-url", url])
    err = capsys.readouterr().err
    assert code == 2
    assert err == (
        "ridepool: error: --ack-timeout-s=0.0: Input should be greater than 0; "
        "--speed=-1.0: Input should be greater than 0\n"
    )
