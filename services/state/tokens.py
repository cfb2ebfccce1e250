"""API tokens: who may call the dispatcher, in which role. Only a hash of each token is stored.

A token is `rp_` + `secrets.token_urlsafe(32)` (256 random bits), shown once when created. The
prefix makes a leaked token easy to recognise and keeps it from starting with `-`, which a command
line would read as an option (`--token -x...`). The store keeps its SHA-256 digest with a
`TokenRecord` (id, role, vehicle id, creation time, label). Tokens are not a run's: they live
under `TOKENS_KEY`, outside every run's prefix, so they outlive runs and `ridepool tokens create`
works before a dispatcher starts. A revoked token is deleted.

Roles: `operator` (everything), `vehicle` (bound to one vehicle id), `rider` (its own requests);
`dispatcher.api.auth` decides what each may call.

Two `TokenStore`s keep the same contract (tests/test_token_store.py): `MemoryTokenStore` and
`RedisTokenStore` (a hash `ridepool:tokens`: digest -> the record's JSON). Every `FleetStore`
has one as its `tokens` attribute.
"""

from __future__ import annotations

import contextlib
import enum
import hashlib
import hmac
import secrets
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import TYPE_CHECKING, Protocol

import orjson

from services.ids import VehicleId

if TYPE_CHECKING:
    import redis

TOKENS_KEY = "ridepool:tokens"
"""The Redis hash of every token (not under a run's prefix: `Keys.for_run` refuses "tokens")."""
TOKEN_BYTES = 32
TOKEN_PREFIX = "rp_"
MAX_LABEL_CHARS = 200


class Role(enum.StrEnum):
    OPERATOR = "operator"
    VEHICLE = "vehicle"
    RIDER = "rider"


@dataclass(frozen=True, slots=True)
class TokenRecord:
    """What the store keeps of a token: never the token itself."""

    token_id: str
    role: Role
    vehicle_id: VehicleId | None
    """The one vehicle a `vehicle` token speaks for; None for the other roles."""
    created_at: str
    """ISO 8601, UTC, seconds."""
    label: str | None
    digest: str
    """SHA-256 of the token, hex."""

    def public(self) -> dict[str, object]:
        """The record without its digest (what `ridepool tokens list` shows)."""
        return {
            "token_id": self.token_id,
            "role": self.role.value,
            "vehicle_id": None if self.vehicle_id is None else int(self.vehicle_id),
            "created_at": self.created_at,
            "label": self.label,
        }

    def to_json(self) -> bytes:
        return orjson.dumps({**self.public(), "digest": self.digest})

    @staticmethod
    def from_json(text: str | bytes) -> TokenRecord:
        obj = orjson.loads(text)
        vid = obj["vehicle_id"]
        return TokenRecord(
            token_id=str(obj["token_id"]),
            role=Role(obj["role"]),
            vehicle_id=None if vid is None else VehicleId(int(vid)),
            created_at=str(obj["created_at"]),
            label=obj["label"],
            digest=str(obj["digest"]),
        )


def digest_of(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


def new_token(
    role: Role | str,
    *,
    vehicle_id: int | None = None,
    label: str | None = None,
    now: Callable[[], datetime] = lambda: datetime.now(UTC),
) -> tuple[str, TokenRecord]:
    """A fresh token and its record; `ValueError` naming the option for a bad combination."""
    try:
        role = Role(role)
    except ValueError:
        raise ValueError(f"role={role!r}: choose one of {[r.value for r in Role]}") from None
    if role is Role.VEHICLE and vehicle_id is None:
        raise ValueError("role='vehicle' needs vehicle_id (the vehicle it speaks for)")
    if role is not Role.VEHICLE and vehicle_id is not None:
        raise ValueError(f"vehicle_id={vehicle_id}: only a 'vehicle' token is bound to a vehicle")
    if vehicle_id is not None and not 0 <= int(vehicle_id) < 2**63:
        raise ValueError(f"vehicle_id={vehicle_id}: must be an int in [0, 2**63)")
    if label is not None and not 0 < len(label) <= MAX_LABEL_CHARS:
        raise ValueError(f"label={label[:40]!r}: must be 1-{MAX_LABEL_CHARS} characters")
    token = TOKEN_PREFIX + secrets.token_urlsafe(TOKEN_BYTES)
    record = TokenRecord(
        token_id=secrets.token_hex(6),
        role=role,
        vehicle_id=None if vehicle_id is None else VehicleId(int(vehicle_id)),
        created_at=now().astimezone(UTC).replace(microsecond=0).isoformat(),
        label=label,
        digest=digest_of(token),
    )
    return token, record


def authenticate(store: TokenStore, token: str) -> TokenRecord | None:
    """The record of `token`, None for an unknown (or revoked) one."""
    digest = digest_of(token)
    record = store.token_by_digest(digest)
    # the lookup is by digest already; the constant-time compare keeps it so if a store ever
    # looks up by a prefix or an id
    if record is None or not hmac.compare_digest(record.digest, digest):
        return None
    return record


class TokenStore(Protocol):
    def add_token(self, record: TokenRecord) -> None:
        """Store a new token's record (`ValueError` if its id or digest is taken)."""
        ...

    def token_by_digest(self, digest: str) -> TokenRecord | None: ...

    def tokens(self) -> list[TokenRecord]:
        """Every token's record, oldest first (then by id)."""
        ...

    def revoke_token(self, token_id: str) -> bool:
        """Delete the token of that id; False if there is none."""
        ...


def _sorted(records: list[TokenRecord]) -> list[TokenRecord]:
    return sorted(records, key=lambda r: (r.created_at, r.token_id))


class MemoryTokenStore:
    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._by_digest: dict[str, TokenRecord] = {}

    def add_token(self, record: TokenRecord) -> None:
        with self._lock:
            if record.digest in self._by_digest or any(
                r.token_id == record.token_id for r in self._by_digest.values()
            ):
                raise ValueError(f"token_id={record.token_id!r}: a token with it is stored")
            self._by_digest[record.digest] = record

    def token_by_digest(self, digest: str) -> TokenRecord | None:
        with self._lock:
            return self._by_digest.get(digest)

    def tokens(self) -> list[TokenRecord]:
        with self._lock:
            return _sorted(list(self._by_digest.values()))

    def revoke_token(self, token_id: str) -> bool:
        with self._lock:
            for digest, record in self._by_digest.items():
                if record.token_id == token_id:
                    del self._by_digest[digest]
                    return True
            return False


class RedisTokenStore:
    """Tokens in the hash `key` (digest -> record JSON); Redis errors as `BackendError`."""

    def __init__(self, client: redis.Redis, *, key: str = TOKENS_KEY) -> None:
        self._r = client
        self.key = key

    def add_token(self, record: TokenRecord) -> None:
        with _backend("add_token"):
            if any(r.token_id == record.token_id for r in self.tokens()):
                raise ValueError(f"token_id={record.token_id!r}: a token with it is stored")
            if not self._r.hsetnx(self.key, record.digest, record.to_json()):
                raise ValueError(f"token_id={record.token_id!r}: its digest is stored")

    def token_by_digest(self, digest: str) -> TokenRecord | None:
        with _backend("token_by_digest"):
            raw = self._r.hget(self.key, digest)
        return None if raw is None else TokenRecord.from_json(raw)

    def tokens(self) -> list[TokenRecord]:
        with _backend("tokens"):
            raw = self._r.hvals(self.key)
        return _sorted([TokenRecord.from_json(v) for v in raw])

    def revoke_token(self, token_id: str) -> bool:
        with _backend("revoke_token"):
            for record in self.tokens():
                if record.token_id == token_id:
                    return bool(self._r.hdel(self.key, record.digest))
        return False


@contextlib.contextmanager
def _backend(what: str) -> Iterator[None]:
    """Re-raise a Redis error as the store's `BackendError`, naming the call."""
    from redis.exceptions import RedisError

    from services.state.protocol import BackendError

    try:
        yield
    except RedisError as exc:
        raise BackendError(f"{what}: Redis failed: {exc}") from exc
