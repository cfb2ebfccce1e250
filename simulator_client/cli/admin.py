"""`ridepool tokens` and `ridepool runs`: the API tokens and the runs a Redis server holds.

Both work on Redis directly, with or without a dispatcher running: tokens live under
`ridepool:tokens` (`services.state.tokens`), runs under `ridepool:<run>:` (`services.state.runs`).
`tokens create` prints the new token and nothing else on stdout (a script can capture it); it is
shown once, only its SHA-256 is stored.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from typing import Any

from services.state.redis_url import DEFAULT_REDIS_URL, REDIS_URL_ENV, redacted, why_refused


def add_redis_option(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--redis-url",
        default=os.environ.get(REDIS_URL_ENV, DEFAULT_REDIS_URL),
        help=f"Redis server, redis://[:password@]host[:port][/db] (default ${REDIS_URL_ENV} "
        f"or {DEFAULT_REDIS_URL})",
    )


def add_admin_parsers(sub: Any) -> None:
    tok = sub.add_parser(
        "tokens",
        help="create, list and revoke API tokens (operator, vehicle, rider)",
        description="API tokens of the dispatcher (docs/SERVICES.md, Authentication). They are "
        "kept in Redis under ridepool:tokens, outside every run, so they work before and after "
        "a dispatcher starts; a revoked token is refused at once.",
    )
    tok_sub = tok.add_subparsers(dest="action", required=True, metavar="ACTION")
    create = tok_sub.add_parser("create", help="make a token; print it (only it) on stdout")
    create.add_argument(
        "--role",
        required=True,
        choices=("operator", "vehicle", "rider"),
        help="operator: every endpoint; vehicle: its own vehicle's; rider: its own requests "
        "(required)",
    )
    create.add_argument(
        "--vehicle-id",
        type=int,
        default=None,
        help="--role vehicle: the vehicle id the token speaks for (required there; default none)",
    )
    create.add_argument(
        "--label", default=None, help="a note shown by `tokens list` (default none)"
    )
    add_redis_option(create)
    create.set_defaults(func=cmd_tokens_create)
    listing = tok_sub.add_parser("list", help="the tokens (never the secrets), oldest first")
    listing.add_argument("--json", action="store_true", help="one JSON array")
    add_redis_option(listing)
    listing.set_defaults(func=cmd_tokens_list)
    revoke = tok_sub.add_parser("revoke", help="delete a token: it is refused (401) at once")
    revoke.add_argument(
        "token_id",
        metavar="ID",
        help="the id `tokens list` shows, or the token's secret itself (rp_...; never echoed)",
    )
    add_redis_option(revoke)
    revoke.set_defaults(func=cmd_tokens_revoke)

    runs = sub.add_parser(
        "runs",
        help="list, show and delete the runs a Redis server holds",
        description="The runs under ridepool:<run> on a Redis server: their settings, clock, "
        "key count and whether their last batch committed (then their keys expire after the "
        "dispatcher's --keep-s).",
    )
    runs_sub = runs.add_subparsers(dest="action", required=True, metavar="ACTION")
    rl = runs_sub.add_parser("list", help="every run: name, settings, clock, keys, finished")
    rl.add_argument("--json", action="store_true", help="one JSON array")
    add_redis_option(rl)
    rl.set_defaults(func=cmd_runs_list)
    rs = runs_sub.add_parser("show", help="one run as JSON")
    rs.add_argument("run", metavar="RUN", help="the run's name (`ridepool runs list`)")
    add_redis_option(rs)
    rs.set_defaults(func=cmd_runs_show)
    rd = runs_sub.add_parser("delete", help="delete every key of a run (stop its services first)")
    rd.add_argument("run", metavar="RUN", help="the run's name (`ridepool runs list`)")
    add_redis_option(rd)
    rd.set_defaults(func=cmd_runs_delete)


class RedisUnavailable(Exception):
    pass


def open_redis(url: str) -> Any:
    """A client of `url` that answered PING; `RedisUnavailable` (one line) if none does."""
    import redis

    try:
        client = redis.Redis.from_url(url, socket_connect_timeout=2.0, socket_timeout=10.0)
    except ValueError as exc:
        raise ValueError(f"--redis-url {redacted(url)}: {exc}") from None
    try:
        client.ping()
    except redis.RedisError as exc:
        client.close()
        raise RedisUnavailable(f"--redis-url {redacted(url)}: {why_refused(exc)}") from None
    return client


def _with_redis(url: str, body: Any) -> int:
    from services.cli_options import stderr_line

    try:
        client = open_redis(url)
    except RedisUnavailable as exc:
        stderr_line(f"ridepool: error: {exc}")
        return 1
    try:
        return int(body(client))
    finally:
        client.close()


def _out(text: str) -> None:
    sys.stdout.write(text + "\n")
    sys.stdout.flush()


# -- tokens ---------------------------------------------------------------------------------------


def cmd_tokens_create(args: argparse.Namespace) -> int:
    from services.cli_options import stderr_line
    from services.state.tokens import RedisTokenStore, new_token

    token, record = new_token(args.role, vehicle_id=args.vehicle_id, label=args.label)

    def body(client: Any) -> int:
        RedisTokenStore(client).add_token(record)
        _out(token)
        bound = "" if record.vehicle_id is None else f" for vehicle {record.vehicle_id}"
        stderr_line(f"ridepool tokens: created {record.role.value} token {record.token_id}{bound}")
        return 0

    return _with_redis(args.redis_url, body)


def cmd_tokens_list(args: argparse.Namespace) -> int:
    from services.state.tokens import RedisTokenStore

    def body(client: Any) -> int:
        records = [r.public() for r in RedisTokenStore(client).tokens()]
        if args.json:
            _out(json.dumps(records))
            return 0
        _out(f"{'ID':<14}{'ROLE':<10}{'VEHICLE':<9}{'CREATED':<27}LABEL")
        for r in records:
            vid = "" if r["vehicle_id"] is None else str(r["vehicle_id"])
            label = r["label"] or ""
            _out(f"{r['token_id']:<14}{r['role']:<10}{vid:<9}{r['created_at']:<27}{label}")
        return 0

    return _with_redis(args.redis_url, body)


def cmd_tokens_revoke(args: argparse.Namespace) -> int:
    from services.cli_options import stderr_line
    from services.state.tokens import TOKEN_PREFIX, RedisTokenStore, authenticate

    def body(client: Any) -> int:
        store = RedisTokenStore(client)
        token_id = args.token_id
        if token_id.startswith(TOKEN_PREFIX):  # a secret: revoke its token, never echo it
            record = authenticate(store, token_id)
            if record is None:
                stderr_line("ridepool: error: no token has that secret (see `tokens list`)")
                return 2
            token_id = record.token_id
        if not store.revoke_token(token_id):
            stderr_line(f"ridepool: error: no token with id {token_id!r} (see `tokens list`)")
            return 2
        stderr_line(f"ridepool tokens: revoked {token_id}")
        return 0

    return _with_redis(args.redis_url, body)


# -- runs -----------------------------------------------------------------------------------------


def cmd_runs_list(args: argparse.Namespace) -> int:
    from services.state.runs import run_info, run_names

    def body(client: Any) -> int:
        infos = [i for i in (run_info(client, n) for n in run_names(client)) if i is not None]
        if args.json:
            _out(json.dumps([i.public() for i in infos]))
            return 0
        _out(f"{'RUN':<24}{'CLOCK':>10} {'KEYS':>7} {'FINISHED':<9}SETTINGS")
        for i in infos:
            clock = "" if i.clock_s is None else f"{i.clock_s:g}"
            shown = " ".join(f"{k}={v}" for k, v in sorted(i.settings.items()))
            _out(f"{i.name:<24}{clock:>10} {i.keys:>7} {'yes' if i.finished else 'no':<9}{shown}")
        return 0

    return _with_redis(args.redis_url, body)


def cmd_runs_show(args: argparse.Namespace) -> int:
    from services.cli_options import stderr_line
    from services.state.runs import run_info

    def body(client: Any) -> int:
        info = run_info(client, args.run)
        if info is None:
            stderr_line(f"ridepool: error: no run {args.run!r} on {redacted(args.redis_url)}")
            return 2  # an input that names nothing
        _out(json.dumps(info.public(), indent=2))
        return 0

    return _with_redis(args.redis_url, body)


def cmd_runs_delete(args: argparse.Namespace) -> int:
    from services.cli_options import stderr_line
    from services.state.runs import delete_run

    def body(client: Any) -> int:
        count = delete_run(client, args.run)
        if count == 0:
            stderr_line(f"ridepool: error: no run {args.run!r} on {redacted(args.redis_url)}")
            return 2  # an input that names nothing
        stderr_line(f"ridepool runs: deleted run {args.run!r} ({count} keys)")
        return 0

    return _with_redis(args.redis_url, body)
