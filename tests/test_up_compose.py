"""docker-compose.yml runs the commands `ridepool up` runs, and they are valid `ridepool` commands.

No Docker engine here: the compose file is read as YAML, its `${VAR:-default}` filled with the
defaults, and every service's command parsed by the `ridepool` parser.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import pytest

from simulator_client.cli.main import build_parser
from simulator_client.up.command import redis_child, service_argv

yaml = pytest.importorskip("yaml")

COMPOSE = Path(__file__).resolve().parents[1] / "docker-compose.yml"
_VAR = re.compile(r"\$\{[A-Z_]+:-([^}]*)\}")


def compose() -> dict[str, Any]:
    return yaml.safe_load(_VAR.sub(lambda m: m.group(1), COMPOSE.read_text()))


def parsed(argv: list[str]) -> dict[str, Any]:
    ns = vars(build_parser().parse_args(argv))
    ns.pop("func")
    return ns


def up_args() -> Any:
    return build_parser().parse_args([
        "up", "--scenario", "chicago", "--seed", "0", "--start", "7h", "--end", "9h",
        "--redis-url", "redis://:pw@redis:6379/0", "--run", "default", "--host", "0.0.0.0",
        "--port", "8000", "--repositioning", "react", "--forecast", "perfect",
    ])  # fmt: skip


@pytest.mark.parametrize("service", ["dispatcher", "repositioner"])
def test_compose_runs_the_command_ridepool_up_runs(service):
    command = [str(word) for word in compose()["services"][service]["command"]]
    assert parsed(command) == parsed(service_argv(up_args(), service))


def test_compose_services_wait_on_health_and_replay_is_one_shot():
    services = compose()["services"]
    assert set(services) == {"redis", "dispatcher", "repositioner", "replay"}
    for name in ("redis", "dispatcher", "repositioner"):
        assert services[name]["healthcheck"]["test"]
    assert services["dispatcher"]["depends_on"] == {"redis": {"condition": "service_healthy"}}
    from simulator_client.up.command import REDIS_PERSISTENCE

    redis_command = services["redis"]["command"][-1]  # sh -c "exec redis-server ..."
    assert " ".join(f'"{w}"' if w == "" else w for w in REDIS_PERSISTENCE) in redis_command
    assert services["redis"]["volumes"] == ["redis:/data"]
    replay = services["replay"]
    assert replay["profiles"] == ["replay"] and replay["restart"] == "no"
    assert replay["depends_on"] == {
        "dispatcher": {"condition": "service_healthy"},
        "repositioner": {"condition": "service_healthy"},
    }
    replay_args = parsed([str(w) for w in replay["command"]])
    worker_args = parsed([str(w) for w in services["repositioner"]["command"]])
    for key in ("scenario", "seed", "start", "end", "repositioning", "forecast"):
        assert replay_args[key] == worker_args[key], key
    health = [str(w) for w in services["repositioner"]["healthcheck"]["test"][2:]]
    assert parsed(health)["check_health"] is True


def test_compose_redis_wants_a_password_and_is_not_on_the_host():
    services = compose()["services"]
    redis = services["redis"]
    assert "ports" not in redis
    assert 'redis-server --requirepass "$$RIDEPOOL_REDIS_PASSWORD"' in redis["command"][-1]
    for name in ("dispatcher", "repositioner"):
        url = services[name]["environment"]["RIDEPOOL_REDIS_URL"]
        assert url.startswith("redis://:${RIDEPOOL_REDIS_PASSWORD:?") and url.endswith(
            "@redis:6379/0"
        )
    for name in ("dispatcher", "repositioner", "replay"):  # no URL (nor password) in a command
        assert not any("redis://" in str(w) for w in services[name]["command"]), name
    assert "RIDEPOOL_TOKEN" in services["replay"]["environment"]  # passed on from the shell


def test_service_argv_keeps_a_password_off_the_command_line():
    from simulator_client.up.command import service_env

    args = up_args()
    assert not any("pw" in w for w in service_argv(args, "dispatcher"))
    assert service_env(args) == {"RIDEPOOL_REDIS_URL": "redis://:pw@redis:6379/0"}
    args.redis_url = "redis://127.0.0.1:6379/0"
    words = service_argv(args, "repositioner")
    assert words[words.index("--redis-url") + 1] == "redis://127.0.0.1:6379/0"
    assert service_env(args) is None


def test_up_starts_redis_only_for_a_local_url(monkeypatch, tmp_path):
    monkeypatch.setattr("shutil.which", lambda name: "/usr/bin/redis-server")
    child = redis_child("redis://127.0.0.1:6400/0", tmp_path / "r")
    assert child is not None and child.argv[:3] == ["/usr/bin/redis-server", "--port", "6400"]
    flags = " ".join(child.argv)
    assert "--appendonly yes --appendfsync everysec" in flags and (tmp_path / "r").is_dir()
    assert child.argv[-2:] == ["--dir", str(tmp_path / "r")]
    assert redis_child("redis://redis.example:6379/0") is None
    monkeypatch.setattr("shutil.which", lambda name: None)
    assert redis_child("redis://localhost:6379/0") is None


def test_up_refuses_a_port_in_use_before_starting_anything(capsys):
    import socket

    from simulator_client.cli.main import main

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        argv = ["up", "--port", str(port), "--redis-url", "redis://127.0.0.1:9/0", "--no-redis"]
        assert main(argv) == 1
    assert f"--port {port}: the port is in use" in capsys.readouterr().err
