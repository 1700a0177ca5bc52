"""HTTP routes: they translate requests to service calls and nothing more."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Annotated, Any

from fastapi import Body, Query, Response
from fastapi.routing import APIRoute
from pydantic import BaseModel

from changecal.api.deps import get_principal, get_service
from changecal.schemas import ErrorBody, MappingUpdate, ReasonIn, SensorResetIn

# Every error an operation may answer; ``document_errors`` keeps in each operation's schema only
# those it can answer.
ERRORS: dict[int | str, dict] = {
    401: {"model": ErrorBody, "description": "No or unknown API token"},
    403: {"model": ErrorBody, "description": "The token's role does not allow this, or a write "
          "from another site's page"},
    404: {"model": ErrorBody, "description": "Unknown id"},
    409: {"model": ErrorBody, "description": "The step does not fit the current state"},
    410: {"model": ErrorBody, "description": "The mapping was deleted (`deleted_at` says when); "
          "its history stays readable"},
    413: {"model": ErrorBody, "description": "The body is larger than the service accepts"},
    422: {"model": ErrorBody, "description": "Invalid input; `errors` names each field"},
    503: {"model": ErrorBody, "description": "Database unavailable; retry (see Retry-After)"},
}


def as_json(model: BaseModel) -> Response:
    """``model`` serialised once, straight to JSON by pydantic: for the hot routes, which declare
    the model as their ``response_model`` (the schema) and skip FastAPI's validation of what
    the service built from validated data already."""
    return Response(model.__pydantic_serializer__.to_json(model), media_type="application/json")


def optional_body(model: type[BaseModel]) -> Any:
    """The body of a route whose fields all have defaults: it may be left out altogether (no
    body, or an empty one, is the defaults), and the schema says it is optional."""
    required = [name for name, f in model.model_fields.items() if f.is_required()]
    assert not required, f"{model.__name__} has required fields {required}"
    return Annotated[model, Body(default_factory=model)]


#: ``limit`` and ``offset`` of a list route that had none: 100 by default, at most 1000.
Limit = Annotated[int, Query(ge=1, le=1000, description="At most this many (1 to 1000).")]
Offset = Annotated[int, Query(ge=0, le=2**31, description="Skip this many first.")]

ReasonBody = optional_body(ReasonIn)
SensorResetBody = optional_body(SensorResetIn)
MappingUpdateBody = optional_body(MappingUpdate)


#: Path parameters whose object belongs to a mapping that may have been deleted (a 410).
GONE_PARAMS = ("mapping_id", "tuple_id", "episode_id")


def _uses(route: APIRoute, calls: tuple[Any, ...]) -> bool:
    todo = [route.dependant]
    while todo:
        dep = todo.pop()
        if dep.call in calls:
            return True
        todo.extend(dep.dependencies)
    return False


def operation_errors(route: APIRoute, operation: dict) -> set[int]:
    """The error statuses of ``ERRORS`` that an operation can answer, from what it takes:

    - 401, 403: it needs a token (its schema has ``security``);
    - 404: its path names something by id (a path parameter); 410: that is a mapping, or a
      tuple or drift episode of one, or a reference reading names one (it may be deleted);
    - 409: it writes (any method but GET and HEAD): a state that does not fit, a change made at
      the same moment;
    - 413: it takes a body; 422: it takes any input (parameters, headers, a body);
    - 503: it reads the database (the service, or a token to look up);

    and any of them the route declares in its own decorator (``responses={404: ...}``: a
    stream of an unknown ``?mapping_id=``, say), which the inputs alone do not show.
    """
    codes = {int(code) for code, response in route.responses.items()
             if str(code).isdigit() and int(code) in ERRORS and response is not ERRORS[int(code)]}
    if operation.get("security"):
        codes |= {401, 403}
    if "{" in route.path:
        codes.add(404)
    if any(f"{{{name}}}" in route.path for name in GONE_PARAMS) or \
            route.path.endswith("/reference-readings"):
        codes.add(410)
    if set(route.methods or ()) - {"GET", "HEAD"}:
        codes.add(409)
    if "requestBody" in operation:
        codes.add(413)
    if operation.get("parameters") or "requestBody" in operation:
        codes.add(422)
    if _uses(route, (get_service, get_principal)):
        codes.add(503)
    return codes


def document_errors(schema: dict, routes: Iterable[APIRoute]) -> dict:
    """Leave in each operation of ``schema`` only the statuses of ``ERRORS`` it can answer
    (``operation_errors``); other statuses a route declares stay as they are. Operations are
    found by their id, the route's name (``main._operation_id``)."""
    by_id = {route.name: route for route in routes}
    managed = {str(code) for code in ERRORS}
    for item in schema.get("paths", {}).values():
        for operation in item.values():
            route = by_id.get(operation.get("operationId")) if isinstance(operation, dict) else None
            if route is None:
                continue
            keep = {str(code) for code in operation_errors(route, operation)}
            responses = operation.get("responses", {})
            for code in list(responses):
                if code in managed and code not in keep:
                    del responses[code]
    return schema
