"""The dispatcher answers as its OpenAPI document says: schemathesis (examples, coverage and
fuzzing phases, then stateful sequences) against a real uvicorn and a real Redis, with an operator
token: no 5xx, every status it answers is documented for that operation, every body (refusals
included) matches the documented schema, and the documented content types.

Left out, with the reason: `positive_data_acceptance` (a schema-valid body may still be refused:
a point 500 m from the network, a bbox of three numbers, a time before the clock);
`unsupported_method` and `allow_header_conformance` (Starlette routes `GET /requests/bulk` to
`/requests/{request_id}` and lists in `Allow` only the methods of the first route of a path);
and `GET /stream`, an event stream that does not end (tests/test_map_stream.py reads it).
The seed is fixed and hypothesis keeps no database: the same cases every run."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import redis
from auth_helpers import operator_token
from dispatch_harness import tiny_scenario
from live_server import serving

from dispatcher.api.app import create_app
from dispatcher.api.settings import DispatcherSettings
from services.state.redis_store import RedisFleetStore

pytestmark = pytest.mark.redis

EXCLUDED_CHECKS = ("positive_data_acceptance", "unsupported_method", "allow_header_conformance")
SEED = 20261218
MAX_EXAMPLES = 25
"""Cases per operation and phase (a bound on the run's size; 22 operations)."""


def schemathesis_exe() -> str:
    exe = Path(sys.executable).with_name("schemathesis")
    return str(exe) if exe.exists() else shutil.which("schemathesis") or "schemathesis"


def test_every_answer_is_one_the_openapi_document_gives(
    redis_client: redis.Redis, prefix: str, tmp_path: Path
):
    store = RedisFleetStore(redis_client, prefix=prefix)
    scenario = tiny_scenario(8, [(30.0, 0, 5), (90.0, 2, 7)])
    settings = DispatcherSettings(start_s=0.0, end_s=3600.0, repositioning=False)
    app = create_app(settings, store=store, scenario=scenario)
    with serving(app) as url:
        token = operator_token(app)
        done = subprocess.run(
            [
                schemathesis_exe(), "run", f"{url}/openapi.json",
                "--header", f"Authorization: Bearer {token}",
                "--checks", "all",
                "--exclude-checks", ",".join(EXCLUDED_CHECKS),
                "--exclude-path", "/stream",
                "--max-examples", str(MAX_EXAMPLES),
                "--seed", str(SEED),
                "--generation-database", "none",
                "--workers", "1",
                "--request-timeout", "60",
                "--no-color",
            ],
            capture_output=True,
            text=True,
            timeout=900,
            cwd=tmp_path,  # its cache (.schemathesis/) goes there, not into the checkout
        )  # fmt: skip
    report = done.stdout[-6000:] + done.stderr[-2000:]
    assert done.returncode == 0, report
    counts = re.search(r"(\d+) generated, (\d+) passed", done.stdout)
    assert counts is not None, report
    generated, passed = (int(n) for n in counts.groups())
    assert generated == passed and generated > 20 * MAX_EXAMPLES, report
