"""The API documentation page works without internet: Swagger UI comes from the service."""

from __future__ import annotations

import re


def test_docs_page_loads_swagger_ui_from_the_service_not_a_cdn(client) -> None:
    r = client.get("/docs")
    assert r.status_code == 200 and "text/html" in r.headers["content-type"]
    assert "cdn." not in r.text and "https://" not in r.text
    assets = re.findall(r"""(?:src|href)=['"]([^'"]+)['"]""", r.text)
    assert any(a.endswith("swagger-ui-bundle.js") for a in assets), assets
    for path in assets:
        got = client.get(path)
        assert got.status_code == 200, (path, got.status_code)
        assert len(got.content) > 500, path
    assert "/openapi.json" in r.text
    assert client.get("/openapi.json").json()["info"]["title"] == "ChangeCal"
