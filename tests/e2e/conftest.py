"""End-to-end fixtures: the built browser app (frontend/dist) served by a live service on a fresh
SQLite database, driven by Debian's chromium through Playwright (never a downloaded browser;
the session's ``browser`` fixture is in tests/conftest.py).

Skips, with the reason, when frontend/dist is not built (`make` builds it before the tests) or
when chromium or the playwright package is missing. Screenshots go to
test-artifacts/screenshots/ as the tests run.
"""

from __future__ import annotations

import re
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from changecal.config import Settings
from tests.conftest import LiveServer, make_tokens, migrated_sqlite, ok

ROOT = Path(__file__).resolve().parents[2]
DIST = ROOT / "frontend" / "dist"
SCREENSHOTS = ROOT / "test-artifacts" / "screenshots"
DESKTOP = {"width": 1280, "height": 800}
TABLET = {"width": 820, "height": 1180}


@pytest.fixture(scope="session")
def database_url(tmp_path_factory: pytest.TempPathFactory) -> str:
    """SQLite only: the browser tests are about the app, the database tests cover PostgreSQL."""
    return migrated_sqlite(tmp_path_factory, "e2e-db")


@pytest.fixture
def app_settings(settings: Settings) -> Settings:
    """The suite's settings (fresh, wiped database) with the built browser app."""
    if not (DIST / "index.html").is_file():
        pytest.skip("frontend/dist is not built: run `npm ci && npm run build` in frontend/ (make does)")
    return settings.model_copy(update={"frontend_dir": DIST})


@pytest.fixture
def app_server(app_settings: Settings) -> Iterator[LiveServer]:
    with LiveServer(app_settings) as server:
        yield server


@pytest.fixture
def secured(app_settings: Settings) -> Iterator[tuple[LiveServer, dict[str, str]]]:
    """A service that requires tokens (so a viewer and an operator differ), with a viewer and
    an operator token made before it starts."""
    s = app_settings.model_copy(update={"auth": "required"})
    tokens = make_tokens(s, ("viewer", "operator"))
    with LiveServer(s) as server:
        yield server, tokens


def wait_js(page, expression: str, arg: Any = None, timeout: float = 15_000) -> Any:
    """Until ``expression`` (or the function, called with ``arg``) is truthy in the page; its
    value. Playwright's ``wait_for_function`` evaluates its predicate with ``eval``, which the
    service's Content-Security-Policy forbids (script-src 'self'); ``page.evaluate`` is run by
    the browser's debugger, which the policy does not govern."""
    deadline = time.monotonic() + timeout / 1000
    while not (value := page.evaluate(expression, arg)):
        if time.monotonic() > deadline:
            raise TimeoutError(f"still false after {timeout:.0f} ms: {expression}")
        page.wait_for_timeout(50)
    return value


class Browser:
    """One browser context on one server, with a screenshot helper and its console errors (page
    errors and violations of the service's Content-Security-Policy)."""

    def __init__(self, browser, base: str, test_name: str, viewport: dict | None = None) -> None:
        self.context = browser.new_context(viewport=viewport or DESKTOP, accept_downloads=True)
        self.context.set_default_timeout(15_000)
        self.page = self.context.new_page()
        self.base = base
        self.errors: list[str] = []
        self.page.on("pageerror", lambda e: self.errors.append(str(e)))
        self.page.on("console", lambda m: self.errors.append(m.text)
                     if "Content Security Policy" in m.text else None)
        self.prefix = re.sub(r"[^a-z0-9]+", "-", test_name.lower().removeprefix("test_")).strip("-")
        SCREENSHOTS.mkdir(parents=True, exist_ok=True)

    def open(self, route: str = "mappings") -> None:
        self.page.goto(f"{self.base}/#/{route}")

    def shot(self, name: str, full_page: bool = True) -> Path:
        path = SCREENSHOTS / f"{self.prefix}--{name}.png"
        self.page.wait_for_timeout(150)  # let the plots settle
        if full_page:
            self.page.evaluate("window.scrollTo(0, 0)")  # the sticky top bar stays on top
        self.page.screenshot(path=str(path), full_page=full_page)
        return path

    def close(self) -> None:
        self.context.close()


@pytest.fixture
def ui(browser, app_server: LiveServer, request: pytest.FixtureRequest) -> Iterator[Browser]:
    b = Browser(browser, app_server.url, request.node.name)
    yield b
    b.close()
    assert not b.errors, f"errors in the page: {b.errors}"


@pytest.fixture
def api(app_server: LiveServer) -> Iterator[httpx.Client]:
    """The robot controller's side: plain HTTP against the same live service."""
    with httpx.Client(base_url=f"{app_server.url}/api/v1", timeout=10) as client:
        yield client


@pytest.fixture
def post(api: httpx.Client) -> Callable[..., dict]:
    def _post(path: str, body: dict | None = None) -> dict:
        return ok(api.post(path, json=body if body is not None else {}))

    return _post
