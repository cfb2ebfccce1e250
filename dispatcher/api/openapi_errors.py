"""The refusals in the OpenAPI document: every operation lists the error statuses it can answer,
each with the body it really has.

FastAPI's generated document knows only its own 422, with its own body (`HTTPValidationError`: a
list under "detail"), while every refusal of this service is `{"detail": "<field>=<value>: <why>"}`
(errors.py; the 422 of a malformed body or parameter adds the single `errors`, a lost run adds
`"error": "run_lost"`), and the authentication (auth.py), the body limit (limits.py) and the
service's exceptions add 400, 401, 403, 404, 409, 413, 503 and 504. A client generated from the
document would not expect them, or would misread them. `document_errors` edits the generated
document once (as `_tag_operations` in app.py does): one `ErrorAnswer` schema, and per operation
the statuses of the rules below.

- 400: a body that is not UTF-8 or not a body at all (FastAPI's "error parsing the body").
- 401, 403: every operation but the open ones (`GET /healthz`) when tokens are required.
- 404: an operation with a path id, or a body (it names vehicles and requests by id).
- 409: an operation with a body, and DELETE (a transition the record's state forbids, a
  duplicate, a stale write).
- 413: an operation with a body (`--max-body-bytes`, `--max-bulk-body-bytes`).
- 422: an operation with parameters or a body (a value that does not parse or is out of range).
- 503: every operation (the store busy, unreachable or without the run; not ready yet).
- 504: `POST /clock` (the repositioner's answer to a tick did not come in time).
"""

from __future__ import annotations

from collections.abc import Collection
from typing import Any

ERROR_SCHEMA = "ErrorAnswer"
FIELD_ERROR_SCHEMA = "FieldError"
METHODS = ("get", "post", "put", "patch", "delete")

MEANING = {
    400: "The body could not be read (not UTF-8).",
    401: "No token, or an unknown or revoked one (`WWW-Authenticate: Bearer`).",
    403: "The token's role may not call this, or the object is not its own.",
    404: "An unknown vehicle or request id.",
    409: "The record's state forbids it (a duplicate, an illegal transition, a stale write).",
    413: "The body is over the size limit.",
    422: "A field or parameter does not parse or is out of range: named, with its value.",
    503: "The store is busy, unreachable or lost the run (`error`: `run_lost`); retry later "
    "unless the run is lost.",
    504: "The repositioner did not answer the tick in time.",
}

SCHEMAS: dict[str, dict[str, Any]] = {
    FIELD_ERROR_SCHEMA: {
        "title": FIELD_ERROR_SCHEMA,
        "type": "object",
        "required": ["field", "message"],
        "properties": {
            "field": {"type": "string", "title": "Field", "description": "e.g. vehicles[0].node"},
            "value": {
                "type": "string",
                "title": "Value",
                "description": "the value given, as JSON, shortened",
            },
            "message": {
                "type": "string",
                "title": "Message",
                "description": "<field>=<value>: <why>",
            },
        },
    },
    ERROR_SCHEMA: {
        "title": ERROR_SCHEMA,
        "type": "object",
        "required": ["detail"],
        "properties": {
            "detail": {
                "type": "string",
                "title": "Detail",
                "description": "one line: <field>=<value>: <why>",
            },
            "errors": {
                "type": "array",
                "title": "Errors",
                "items": {"$ref": f"#/components/schemas/{FIELD_ERROR_SCHEMA}"},
                "description": "each field's error (a malformed body or parameter)",
            },
            "error": {
                "type": "string",
                "enum": ["run_lost"],
                "title": "Error",
                "description": "the store lost the run: no retry will help",
            },
        },
    },
}


def error_statuses(
    path: str,
    method: str,
    operation: dict[str, Any],
    *,
    auth: bool,
    open_operations: Collection[tuple[str, str]],
) -> list[int]:
    """The error statuses `operation` (`method` on `path`) can answer (module docstring)."""
    parameters = operation.get("parameters", [])
    has_body = "requestBody" in operation
    has_path_id = any(p.get("in") == "path" for p in parameters)
    statuses = {503}
    if auth and (method.upper(), path) not in open_operations:
        statuses |= {401, 403}
    if has_body:
        statuses |= {400, 404, 409, 413, 422}
    if has_path_id:
        statuses.add(404)
    if parameters:
        statuses.add(422)
    if method == "delete":
        statuses.add(409)
    if (path, method) == ("/clock", "post"):
        statuses.add(504)
    return sorted(statuses)


def document_errors(
    schema: dict[str, Any], *, auth: bool, open_operations: Collection[tuple[str, str]]
) -> None:
    """Edit the generated `schema` in place: the `ErrorAnswer` schema and every operation's error
    responses. FastAPI's `HTTPValidationError` and `ValidationError` go when nothing else refers
    to them."""
    components = schema.setdefault("components", {}).setdefault("schemas", {})
    components.update(SCHEMAS)
    body = {"application/json": {"schema": {"$ref": f"#/components/schemas/{ERROR_SCHEMA}"}}}
    for path, operations in schema.get("paths", {}).items():
        for method in METHODS:
            operation = operations.get(method)
            if operation is None:
                continue
            responses = operation.setdefault("responses", {})
            statuses = error_statuses(
                path, method, operation, auth=auth, open_operations=open_operations
            )
            for status in statuses:
                responses[str(status)] = {"description": MEANING[status], "content": body}
    text = repr(schema["paths"])
    for name in ("HTTPValidationError", "ValidationError"):
        if f"#/components/schemas/{name}'" not in text:
            components.pop(name, None)


__all__ = ["ERROR_SCHEMA", "document_errors", "error_statuses"]
