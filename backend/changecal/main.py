"""The ChangeCal service: the FastAPI application and its start-up checks."""

from __future__ import annotations

import asyncio
import logging
import weakref
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from importlib.resources import files

import anyio
from fastapi import APIRouter, Depends, FastAPI
from fastapi.middleware.cors import CORSMiddleware
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import HTMLResponse
from fastapi.routing import APIRoute
from fastapi.staticfiles import StaticFiles

from changecal import __version__
from changecal.api import errors
from changecal.api.guard import HostCheck, RequestGuard, SecurityHeaders
from changecal.api.query import known_query_only
from changecal.api.routes import (
    attempts,
    document_errors,
    history,
    loops,
    mappingfile,
    mappings,
    nd,
    sensors,
    system,
    tuples,
)
from changecal.config import Settings, get_settings
from changecal.db import Database
from changecal.events import Notifier
from changecal.migrate import upgrade
from changecal.service import CalibrationService

log = logging.getLogger("changecal")

API_PREFIX = "/api/v1"

PLACEHOLDER = """<!doctype html><html lang="en"><head><meta charset="utf-8">
<title>ChangeCal</title><style>body{font:16px system-ui;margin:3rem auto;max-width:40rem}</style>
</head><body><h1>ChangeCal</h1><p>The calibration service is running.</p>
<ul><li><a href="/docs">API documentation (OpenAPI)</a></li>
<li><a href="/api/v1/mappings">Mappings (JSON)</a></li></ul>
<p>The browser app is not built; <code>make run</code> builds it.</p></body></html>"""


class TokensMissing(RuntimeError):
    pass


async def _expire_attempts(service: CalibrationService, settings: Settings) -> None:
    """Every minute (sooner for a short timeout): cancel attempts that waited too long."""
    interval = min(60.0, settings.attempt_timeout_hours * 3600.0 / 10.0)
    while True:
        await asyncio.sleep(interval)
        try:
            await anyio.to_thread.run_sync(service.expire_attempts)
        except Exception:  # the database is away: try again next time
            log.warning("could not expire timed-out attempts", exc_info=True)


def check_startup(settings: Settings, service: CalibrationService) -> None:
    """Refuse to serve a non-loopback address without API tokens."""
    if settings.tokens_required and service.active_token_count() == 0:
        raise TokensMissing(
            f"refusing to start on {settings.host}: this address needs API tokens and none "
            "exists. Create one first: changecal tokens create --name admin --role admin"
        )


def _operation_id(route: APIRoute) -> str:
    return route.name


def _tokens_optional_in_schema(app: FastAPI) -> None:
    """Open on loopback: the schema says a token may be sent, not that it must."""
    generate = app.openapi

    def openapi() -> dict:
        if app.openapi_schema is None:
            schema = generate()
            for item in schema.get("paths", {}).values():
                for operation in item.values():
                    if isinstance(operation, dict) and operation.get("security"):
                        operation["security"] = [*operation["security"], {}]
            app.openapi_schema = schema
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]


def _document_errors(app: FastAPI, routers: list[APIRouter]) -> None:
    """Each operation lists only the error statuses it can answer (``routes.document_errors``)."""
    generate = app.openapi
    routes = [r for router in routers for r in router.routes if isinstance(r, APIRoute)]

    def openapi() -> dict:
        if app.openapi_schema is None:
            app.openapi_schema = document_errors(generate(), routes)
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]


#: Where the API documentation page's Swagger UI files are served (no CDN: works offline).
DOCS_ASSETS = "/docs-assets"


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or get_settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        if settings.migrate_on_start:
            upgrade(settings.database_url)
        db = Database.connect(settings.database_url,
                              busy_timeout_ms=settings.sqlite_busy_timeout_ms)
        service = CalibrationService(db, settings, Notifier())
        check_startup(settings, service)
        app.state.service = service
        sweeper = asyncio.get_running_loop().create_task(_expire_attempts(service, settings))
        try:
            yield
        finally:
            sweeper.cancel()
            db.dispose()

    app = FastAPI(
        title="ChangeCal",
        version=__version__,
        summary="Online calibration of one-dimensional sensors for robot cells.",
        description=(
            "Robot controllers send raw sensor readings; ChangeCal answers how far the part has "
            "moved, and learns the sensor's change function from every search, confirmation "
            "and corrective loop. After Deiterding & Henrich."
        ),
        lifespan=lifespan,
        generate_unique_id_function=_operation_id,
        docs_url=None,   # served below from fastapi-offline's Swagger UI files: a cell PC is
        redoc_url=None,  # often offline, and FastAPI's default page loads Swagger UI from a CDN
    )
    app.state.settings = settings
    app.state.event_hubs = weakref.WeakKeyDictionary()  # one event hub per event loop
    errors.install(app)
    # The pages the service writes itself: their inline script or style is allowed by its hash.
    docs_html = get_swagger_ui_html(
        openapi_url=app.openapi_url or "/openapi.json", title="ChangeCal API",
        swagger_js_url=f"{DOCS_ASSETS}/swagger-ui-bundle.js",
        swagger_css_url=f"{DOCS_ASSETS}/swagger-ui.css",
        swagger_favicon_url=f"{DOCS_ASSETS}/favicon.png").body.decode()
    index = settings.frontend_dir / "index.html"
    pages = {"/docs": docs_html} | ({} if index.is_file() else {"/": PLACEHOLDER})
    # Outermost last: the security headers, the Host check, then CORS, then the guard of writes
    # and bodies (inside CORS, so that its refusals of an allowed origin carry CORS headers); see
    # api/guard.py.
    app.add_middleware(RequestGuard, settings=settings)
    if settings.cors_origins:
        app.add_middleware(CORSMiddleware, allow_origins=settings.cors_origins,
                           allow_methods=["*"], allow_headers=["*"])
    app.add_middleware(HostCheck, allowed=settings.allowed_host_names)
    app.add_middleware(SecurityHeaders, pages=pages)
    # every API route: a query parameter it does not take is a 422 (api/query.py)
    checked = [Depends(known_query_only)]
    for module in (mappings, mappingfile, attempts, loops, tuples, sensors, history, system, nd):
        app.include_router(module.router, prefix=API_PREFIX, dependencies=checked)
    app.include_router(mappings.drift_router, prefix=API_PREFIX, dependencies=checked)
    # each operation's schema lists the errors it can answer (routes.document_errors)
    _document_errors(app, [mappings.drift_router, *(m.router for m in (
        mappings, mappingfile, attempts, loops, tuples, sensors, history, system, nd))])

    if not settings.tokens_required:
        _tokens_optional_in_schema(app)

    app.mount(DOCS_ASSETS, StaticFiles(directory=str(files("fastapi_offline") / "static")),
              name="docs-assets")

    @app.get("/docs", include_in_schema=False)
    def docs() -> HTMLResponse:
        return HTMLResponse(docs_html)  # the page whose inline script the policy allows

    if index.is_file():
        app.mount("/", StaticFiles(directory=settings.frontend_dir, html=True), name="frontend")
    else:
        @app.get("/", include_in_schema=False)
        def placeholder() -> HTMLResponse:
            return HTMLResponse(PLACEHOLDER)

    return app
