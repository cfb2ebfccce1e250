"""The token store's contract, against the memory store and a Redis store on a real server."""

from __future__ import annotations

import pytest
from conftest import StoreCase

from services.state.protocol import FleetStore
from services.state.tokens import Role, authenticate, digest_of, new_token


def test_a_token_authenticates_by_its_hash_only(store: FleetStore) -> None:
    token, record = new_token("rider", label="app 1")
    store.tokens.add_token(record)
    assert token not in record.to_json().decode()  # only the digest is kept
    assert record.digest == digest_of(token) and len(token) >= 43  # 32 random bytes
    assert authenticate(store.tokens, token) == record
    assert authenticate(store.tokens, token + "x") is None
    assert authenticate(store.tokens, "") is None


def test_tokens_are_listed_oldest_first_and_revoked(case: StoreCase) -> None:
    tokens = case.store.tokens
    made = [new_token(role, vehicle_id=vid) for role, vid in [("operator", None), ("vehicle", 4)]]
    for _, record in made:
        tokens.add_token(record)
    ids = {r.token_id for _, r in made}
    # another process sees them (a shared test Redis may hold other tests' tokens too)
    listed = [r for r in case.reopen().tokens.tokens() if r.token_id in ids]
    assert {r.token_id for r in listed} == ids
    assert [r.created_at for r in listed] == sorted(r.created_at for r in listed)
    vehicle = next(r for r in listed if r.role is Role.VEHICLE)
    assert vehicle.vehicle_id == 4 and vehicle.public()["vehicle_id"] == 4
    assert "digest" not in vehicle.public()
    assert tokens.revoke_token(vehicle.token_id) is True
    assert tokens.revoke_token(vehicle.token_id) is False
    assert authenticate(case.reopen().tokens, made[1][0]) is None
    assert authenticate(case.reopen().tokens, made[0][0]) is not None


def test_a_token_id_or_digest_is_stored_once(store: FleetStore) -> None:
    _, record = new_token("operator")
    store.tokens.add_token(record)
    with pytest.raises(ValueError, match=f"token_id={record.token_id!r}"):
        store.tokens.add_token(record)


@pytest.mark.parametrize(
    ("role", "vehicle_id", "message"),
    [
        ("vehicle", None, "role='vehicle' needs vehicle_id"),
        ("rider", 3, "vehicle_id=3: only a 'vehicle' token is bound"),
        ("driver", None, "role='driver': choose one of"),
        ("vehicle", -1, r"vehicle_id=-1: must be an int in \[0, 2\*\*63\)"),
    ],
)
def test_a_bad_token_request_names_the_option(role, vehicle_id, message) -> None:
    with pytest.raises(ValueError, match=message):
        new_token(role, vehicle_id=vehicle_id)


@pytest.mark.redis
def test_redis_tokens_are_outside_every_run(redis_client, prefix) -> None:
    from services.state.redis_store import RedisFleetStore
    from services.state.runs import delete_run

    store = RedisFleetStore(redis_client, prefix=prefix)
    store.claim_run({"seed": "0"})
    _, record = new_token("operator")
    store.tokens.add_token(record)
    try:
        assert redis_client.hexists("ridepool:tokens", record.digest)
        delete_run(redis_client, prefix.removeprefix("ridepool:"))  # the run goes, the token stays
        assert not redis_client.exists(store.keys.run)
        assert store.tokens.token_by_digest(record.digest) == record
    finally:
        store.tokens.revoke_token(record.token_id)


def test_a_new_token_is_read_as_an_option_value_on_a_command_line() -> None:
    # token_urlsafe draws '-' as a first character once in 64; `--token -x...` is then an error
    from simulator_client.cli.main import build_parser

    parser = build_parser()
    for _ in range(2000):
        token, _record = new_token("operator")
        args = parser.parse_args(["replay", "--token", token, "--fleet", "3", "--out", "o"])
        assert args.token == token
