"""Query strings: a parameter that a route does not take is a 422 naming it, never silently
ignored (``GET /mappings?name=…`` was ignored before that filter existed, and answered every
mapping; ``?limt=5`` would be ignored the same way).

Only routes that take query parameters check (the lists, the change function, …): a route
that takes none, like ``/ping`` or ``GET /mappings/{id}``, has no parameter to misspell and
ignores a query string (a cache-buster, say). A caller who may not use the route at all hears
that first (401, 403), as it would with a valid query.
"""

from __future__ import annotations

from fastapi import Request
from fastapi.routing import APIRoute

from changecal.api.deps import PRINCIPAL_STATE, Principal, authenticate, bearer
from changecal.errors import Forbidden, Invalid

_CACHE = "_changecal_query_params"   # kept on the route itself


def declared_query(route: APIRoute) -> frozenset[str]:
    """The query parameters a route takes, its dependencies' included (by alias)."""
    names = getattr(route, _CACHE, None)
    if names is None:
        found: set[str] = set()
        todo = [route.dependant]
        while todo:
            dep = todo.pop()
            found.update(p.alias for p in dep.query_params)
            todo.extend(dep.dependencies)
        names = frozenset(found)
        setattr(route, _CACHE, names)
    return names


def _required_role(route: APIRoute):  # noqa: ANN202
    todo = [route.dependant]
    while todo:
        dep = todo.pop()
        role = getattr(dep.call, "required_role", None)
        if role is not None:
            return role
        todo.extend(dep.dependencies)
    return None


async def _may_call(request: Request, route: APIRoute) -> None:
    """401 or 403 when the caller may not call the route at all (only asked on a refusal)."""
    role = _required_role(route)
    if role is None:
        return
    principal = request.scope.get("state", {}).get(PRINCIPAL_STATE)
    if not isinstance(principal, Principal):
        principal = authenticate(request.app.state.service, request.app.state.settings,
                                 await bearer(request), request.headers)
    if principal.role.rank < role.rank:
        raise Forbidden(f"this needs the {role.value} role; the token has {principal.role.value}")


async def known_query_only(request: Request) -> None:
    """A dependency of every API route: 422 for a query parameter the route does not take."""
    route = request.scope.get("route")
    if not isinstance(route, APIRoute):
        return
    declared = declared_query(route)
    if not declared:
        return
    unknown = list(dict.fromkeys(k for k in request.query_params if k not in declared))
    if not unknown:
        return
    await _may_call(request, route)
    takes = ", ".join(sorted(declared))
    message = f"unknown query parameter; this route takes {takes}"
    raise Invalid(f"unknown query parameter{'s' if len(unknown) > 1 else ''} "
                  f"{', '.join(unknown)}: {request.method} {route.path} takes {takes}",
                  errors=[(f"query.{name}", message) for name in unknown])
