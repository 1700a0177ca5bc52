"""The SDK against the paged mapping list (issue 12): ``mappings()`` fetches every page, and a
mapping named by the caller is looked up by ``?name=``, not by listing every mapping."""

from __future__ import annotations

import pytest

from changecal import sdk
from changecal.sdk import ChangeCal, NotFoundError
from tests.conftest import TABLE2_DISTANCE


def test_mappings_fetches_every_page(cc: ChangeCal, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(sdk, "MAPPINGS_PAGE", 2)
    for i in range(5):
        cc.create_mapping(**{**TABLE2_DISTANCE, "name": f"M{i}", "cell": "a" if i % 2 else "b"})
    assert [m.name for m in cc.mappings()] == [f"M{i}" for i in range(5)]
    assert [m.name for m in cc.mappings(cell="a")] == ["M1", "M3"]


def test_a_name_is_looked_up_by_name(live_server, cc: ChangeCal,
                                     monkeypatch: pytest.MonkeyPatch) -> None:
    for i in range(3):
        cc.create_mapping(**{**TABLE2_DISTANCE, "name": f"M{i}"})
    calls: list[tuple[str, str, dict]] = []
    with ChangeCal(live_server.url, timeout=5.0, retries=0) as fresh:   # nothing cached
        send = fresh._request

        def spy(method: str, path: str, **kw):  # noqa: ANN202
            calls.append((method, path, kw.get("params") or {}))
            return send(method, path, **kw)

        monkeypatch.setattr(fresh, "_request", spy)
        assert fresh.mapping(" M2").name == "M2"
        with pytest.raises(NotFoundError):
            fresh.mapping("m2")   # names are exact, case included
    lookups = [c for c in calls if c[1] == "/mappings"]
    assert [c[2] for c in lookups] == [{"name": "M2"}, {"name": "m2"}], calls
