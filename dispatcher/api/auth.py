"""Who may call what: bearer tokens (`services.state.tokens`) and the roles' rules.

`install_auth(app, enabled=...)` makes `authorize` a dependency of every route the app gets
afterwards (so call it before `include_router`): a route is **operator-only unless `POLICY`
names it**, so an endpoint added without a thought for roles is safe. `/healthz` is open.

    operator   everything
    vehicle    its own `/vehicles/{vehicle_id}` (its schedule included), its own events (the
               multi-vehicle `POST /vehicles/events` only for its own id), `GET /clock`, the
               network and zone reads
    rider      `POST /requests` (and bulk), `GET`/`DELETE /requests/{request_id}` of the
               requests it posted (the record keeps the token's id), `GET /clock`, the network
               and zone reads

Answers: 401 (with `WWW-Authenticate: Bearer`) for a missing, unknown or revoked token; 403 for
a role that may not call the route or an object not its own. The messages name neither the
token nor the object's state: for a rider, a request of another and a request that does not
exist get the same 403, so ids cannot be probed. GET routes also take the token as
`?access_token=` (a browser's EventSource cannot set headers); other methods only the header.
Without auth (`--no-auth`, loopback only) every caller is an operator.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Annotated, Any

from fastapi import Depends, FastAPI, HTTPException, Request, Security
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from starlette.routing import compile_path

from dispatcher.api.errors import NotReady
from services.ids import RequestId, VehicleId
from services.state.protocol import UnknownRequest
from services.state.records import RequestRecord
from services.state.tokens import Role, TokenRecord, authenticate

OPEN = frozenset({("GET", "/healthz")})
"""Routes that need no token."""
_READS_FOR_ALL = frozenset({Role.VEHICLE, Role.RIDER})
POLICY: dict[tuple[str, str], frozenset[Role]] = {
    ("GET", "/clock"): _READS_FOR_ALL,
    ("GET", "/network"): _READS_FOR_ALL,
    ("GET", "/network/nodes"): _READS_FOR_ALL,
    ("GET", "/network/edges"): _READS_FOR_ALL,
    ("GET", "/zones"): _READS_FOR_ALL,
    ("POST", "/requests"): frozenset({Role.RIDER}),
    ("POST", "/requests/bulk"): frozenset({Role.RIDER}),
    ("GET", "/requests/{request_id}"): frozenset({Role.RIDER}),
    ("DELETE", "/requests/{request_id}"): frozenset({Role.RIDER}),
    ("GET", "/vehicles/{vehicle_id}"): frozenset({Role.VEHICLE}),
    ("POST", "/vehicles/{vehicle_id}/events"): frozenset({Role.VEHICLE}),
    ("POST", "/vehicles/events"): frozenset({Role.VEHICLE}),  # the route checks each id
}
"""Roles besides `operator` that may call a route (method, path template); any other route is
the operator's alone. A vehicle is held to its own `{vehicle_id}` and a rider to its own
`{request_id}` wherever the path names one."""

_bearer = HTTPBearer(
    auto_error=False,
    description="A token of `ridepool tokens create` (docs/SERVICES.md, Authentication).",
)
NO_TOKEN = "authentication required: send the header Authorization: Bearer <token>"
BAD_TOKEN = "invalid or revoked token"


@dataclass(frozen=True, slots=True)
class Principal:
    """The caller: its role, its token's id (None without auth) and, for a vehicle, its id."""

    role: Role
    token_id: str | None = None
    vehicle_id: VehicleId | None = None

    @staticmethod
    def of(record: TokenRecord) -> Principal:
        return Principal(record.role, record.token_id, record.vehicle_id)

    @property
    def is_operator(self) -> bool:
        return self.role is Role.OPERATOR

    def may_use_vehicle(self, vehicle_id: int) -> bool:
        return self.is_operator or (self.role is Role.VEHICLE and self.vehicle_id == vehicle_id)

    def may_use_request(self, record: RequestRecord | None) -> bool:
        if self.is_operator:
            return True
        return (
            self.role is Role.RIDER
            and record is not None
            and record.owner is not None
            and record.owner == self.token_id
        )


NO_AUTH = Principal(Role.OPERATOR)


def forbidden(detail: str) -> HTTPException:
    return HTTPException(status_code=403, detail=detail)


def _unauthorized(detail: str) -> HTTPException:
    return HTTPException(status_code=401, detail=detail, headers={"WWW-Authenticate": "Bearer"})


def authorize(
    request: Request,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Security(_bearer)],
) -> Principal:
    """The caller of this route, if its token allows it; else 401 / 403 (module docstring).

    A plain `def`: the token lookup is a store round trip, run in the thread pool."""
    path = _path(request)
    if (request.method, path) in OPEN:
        return NO_AUTH
    core = getattr(request.app.state, "core", None)
    if not getattr(request.app.state, "auth", True):
        return NO_AUTH
    token = _token_of(request, credentials)
    if core is None:
        raise NotReady("the dispatcher is starting (scenario and store not loaded yet)")
    record = authenticate(core.store.tokens, token)
    if record is None:
        # a Redis restarted without persistence lost the tokens with the run: say that
        core.store.check_run()  # RunLost -> 503 run_lost
        raise _unauthorized(BAD_TOKEN)
    principal = Principal.of(record)
    if principal.is_operator:
        return principal
    params = request.path_params
    if principal.role not in _roles(request.method, path, params):
        raise forbidden(f"a {principal.role.value} token may not call {request.method} {path}")
    if "vehicle_id" in params and not _same_int(params["vehicle_id"], principal.vehicle_id):
        raise forbidden("a vehicle token may use only its own vehicle")
    if "request_id" in params:
        if not principal.may_use_request(_request_or_none(core, params["request_id"])):
            raise forbidden("this token may use only the requests it created")
    return principal


def _int_params(path: str) -> str:
    return re.sub(r"\{(\w+)\}", r"{\1:int}", path)


_COMPILED = [
    (method, compile_path(_int_params(path))[0], frozenset(compile_path(path)[2]), roles)
    for (method, path), roles in POLICY.items()
]
"""The policy's paths as regexes; ids as ints, so `/vehicles/{vehicle_id}` does not take
`/vehicles/nearby` (a route added later stays the operator's)."""


def _roles(method: str, path: str, params: Mapping[str, Any]) -> frozenset[Role]:
    """The roles `POLICY` lets call this route: the one whose method and path match the call
    and whose parameters are the route's (else it is another route: nobody's but the
    operator's)."""
    for m, regex, names, roles in _COMPILED:
        if m == method and regex.match(path) and names == set(params):
            return roles
    return frozenset()


def _path(request: Request) -> str:
    """The called path, without the app's root path (behind a proxy)."""
    path = request.url.path
    root = request.scope.get("root_path", "")
    return path[len(root) :] if root and path.startswith(root) else path


def _token_of(request: Request, credentials: HTTPAuthorizationCredentials | None) -> str:
    if credentials is not None and credentials.credentials:
        return credentials.credentials
    if request.headers.get("authorization"):
        raise _unauthorized(NO_TOKEN)  # a header of another scheme, or a malformed one
    if request.method == "GET":
        query = request.query_params.get("access_token")
        if query:
            return query
    raise _unauthorized(NO_TOKEN)


def _same_int(text: Any, vehicle_id: VehicleId | None) -> bool:
    try:
        return vehicle_id is not None and int(text) == int(vehicle_id)
    except (TypeError, ValueError):
        return False


def _request_or_none(core: Any, text: Any) -> RequestRecord | None:
    try:
        return core.store.get_request(RequestId(int(text)))  # type: ignore[no-any-return]
    except (TypeError, ValueError, UnknownRequest):
        return None


PrincipalDep = Annotated[Principal, Depends(authorize)]
"""The caller, in a route that needs it (the same call as the app-wide check: run once)."""


def install_auth(app: FastAPI, *, enabled: bool) -> None:
    """Every route included after this needs a token (module docstring); the OpenAPI schema
    shows the bearer scheme on them (so `/docs` can authorise) and none on the open routes."""
    app.state.auth = enabled
    app.router.dependencies.append(Depends(authorize))
    build: Callable[[], dict[str, Any]] = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            schema = build()
            for method, path in OPEN:
                operation = schema.get("paths", {}).get(path, {}).get(method.lower())
                if operation is not None:
                    operation.pop("security", None)
            app.openapi_schema = schema
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]
