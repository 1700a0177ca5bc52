"""The OpenAPI schema says what each operation can answer (issue 12): every operation listed the
same six error codes, /ping included. Now each lists only those it can return, by what it takes
(``routes.operation_errors``); and a loop's ``move`` says which way it goes."""

from __future__ import annotations

from fastapi import APIRouter, FastAPI
from fastapi.testclient import TestClient

from changecal.api.routes import ERRORS, document_errors
from changecal.schemas import ErrorBody
from tests.api.conftest import API

MANAGED = {"401", "403", "404", "409", "413", "422", "503"}
# operations whose 404 is for an id in the query, declared by the route itself
QUERY_ID_404 = {("GET", "/events/stream")}


def operations(client: TestClient) -> dict[tuple[str, str], dict]:
    schema = client.get("/openapi.json").json()
    return {(method.upper(), path.removeprefix(API)): op
            for path, item in schema["paths"].items() for method, op in item.items()}


def errors_of(op: dict) -> set[str]:
    return set(op["responses"]) & MANAGED


def test_ping_lists_no_error_and_health_only_the_database(client):
    ops = operations(client)
    assert errors_of(ops["GET", "/ping"]) == set()
    assert errors_of(ops["GET", "/health"]) == {"503"}
    assert errors_of(ops["GET", "/info"]) == set()


def test_a_route_with_a_path_id_lists_404_and_one_without_does_not(client):
    ops = operations(client)
    assert errors_of(ops["GET", "/mappings/{mapping_id}"]) == {"401", "403", "404", "422", "503"}
    assert errors_of(ops["GET", "/mappings"]) == {"401", "403", "422", "503"}
    assert errors_of(ops["POST", "/mappings"]) == {"401", "403", "409", "413", "422", "503"}
    # a write without a body: no 413
    assert errors_of(ops["POST", "/attempts/{attempt_id}/confirm"]) == {
        "401", "403", "404", "409", "422", "503"}
    assert errors_of(ops["GET", "/whoami"]) == {"401", "403", "503"}


def test_every_operation_lists_what_it_takes(client):
    for (method, path), op in operations(client).items():
        errors = errors_of(op)
        if "{" in path:
            assert "404" in errors, (method, path, errors)
        else:   # only where the route says so itself (an id in the query)
            assert "404" not in errors or (method, path) in QUERY_ID_404, (method, path, errors)
        assert ("409" in errors) == (method != "GET"), (method, path, errors)
        assert ("413" in errors) == ("requestBody" in op), (method, path, errors)
        takes_input = bool(op.get("parameters")) or "requestBody" in op
        assert ("422" in errors) == takes_input, (method, path, errors)
        assert ({"401", "403"} <= errors) == bool(op.get("security")), (method, path, errors)
        for code in errors:
            assert op["responses"][code]["content"]["application/json"]["schema"] == {
                "$ref": "#/components/schemas/ErrorBody"}


def test_what_ping_lists_is_what_it_answers(client):
    # no input is looked at: a query string cannot make /ping a 422
    r = client.get(f"{API}/ping", params={"limit": "x"})
    assert r.status_code == 200, r.text


def test_a_loops_move_says_which_way_it_goes(client):
    schema = client.get("/openapi.json").json()
    step = schema["components"]["schemas"]["LoopStepPublic"]["properties"]
    for text in (step["move"]["description"],
                 schema["paths"][f"{API}/mappings/{{mapping_id}}/loops"]["post"]["description"]):
        assert "f(x* − c)" in text and "+Δ" in text, text
    assert "relative" in step["move"]["description"]
    assert "cumulative correction" in step["correction"]["description"]


def test_a_route_may_declare_an_error_its_inputs_do_not_show() -> None:
    router = APIRouter(responses=ERRORS)

    @router.get("/things", name="things",
                responses={404: {"model": ErrorBody, "description": "Unknown ?owner"}})
    def things(owner: int) -> list[int]:
        return [owner]

    app = FastAPI(generate_unique_id_function=lambda route: route.name)  # as the service's
    app.include_router(router)
    schema = document_errors(app.openapi(), router.routes)
    assert set(schema["paths"]["/things"]["get"]["responses"]) == {"200", "404", "422"}
