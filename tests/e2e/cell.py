"""A tiny stand-in for the robot cell: the paper's two mappings and a controller that speaks
plain HTTP to the service (what a robot controller does), with GP2D12-like signals."""

from __future__ import annotations

import math
from collections.abc import Callable

import httpx

from tests.conftest import TABLE2_DISTANCE, TABLE2_ROTATION

S_REF = 400.0  # sensor 1 at the reference
P_REF = 350.0  # the robot's x at the reference, mm

Post = Callable[..., dict]


def distance_signal(x: float) -> float:
    """Sensor 1 (raw) with the rod displaced by x mm: falls nonlinearly, like a GP2D12."""
    return S_REF - 150.0 * math.tanh(x / 120.0) - 0.1 * x


def rotation_signal(angle: float) -> float:
    """sensor1 - sensor2 with the rod turned by `angle` degrees."""
    return 90.0 * math.atan(angle / 4.0)


def table2(post: Post, *, check_by: str = "sensor") -> tuple[dict, dict]:
    """Both mappings of the paper's Table 2, with their references recorded."""
    d = post("/mappings", {**TABLE2_DISTANCE, "check_by": check_by})
    r = post("/mappings", TABLE2_ROTATION)
    d = post(f"/mappings/{d['id']}/reference", {"position": P_REF, "readings": {"sensor1": S_REF}})
    r = post(f"/mappings/{r['id']}/reference",
             {"position": 0.0, "readings": {"sensor1": 300.0, "sensor2": 300.0}})
    return d, r


def attempt(post: Post, mapping_id: int, x: float) -> dict:
    """One Case-1 execution: estimate, move, check by the second sensor; search when wrong."""
    a = post(f"/mappings/{mapping_id}/attempts", {"readings": {"sensor1": distance_signal(x)}})
    if abs(a["x_est"] - x) < 8.0:
        return post(f"/attempts/{a['id']}/check", {"right": True})
    post(f"/attempts/{a['id']}/check", {"right": False, "guidance": "search"})
    return post(f"/attempts/{a['id']}/position", {"position": P_REF + x})


def corrective_loop(post: Post, mapping_id: int, angle: float) -> dict:
    """One Case-2 execution: rotate by each move the service tells until aligned."""
    applied = 0.0

    def readings() -> dict:
        return {"readings": {"sensor1": 300.0 + rotation_signal(angle - applied), "sensor2": 300.0}}

    loop = post(f"/mappings/{mapping_id}/loops", readings())
    while loop["move"] is not None:
        applied += loop["move"]
        loop = post(f"/loops/{loop['id']}/readings", {**readings(), "after_move": loop["move_number"]})
    return loop


class OperatorClient:
    """The robot controller and the integrator's scripts: plain HTTP with an operator token."""

    def __init__(self, base: str, token: str) -> None:
        self.client = httpx.Client(base_url=f"{base}/api/v1", timeout=15,
                                   headers={"Authorization": f"Bearer {token}"})

    def post(self, path: str, body: dict | None = None) -> dict:
        r = self.client.post(path, json=body if body is not None else {})
        assert r.status_code in (200, 201), r.text
        return r.json()

    def get(self, path: str, **params) -> dict | list:
        r = self.client.get(path, params=params)
        assert r.status_code == 200, r.text
        return r.json()


def every_page_cell(post: Post) -> tuple[dict, dict]:
    """The paper's two mappings with something on every page: three searched tuples, a
    corrective loop, and an attempt waiting for a person (so the guidance queue has a step)."""
    d, r = table2(post, check_by="person")
    for x in (-150.0, -40.0, 70.0):
        a = post(f"/mappings/{d['id']}/attempts", {"readings": {"sensor1": distance_signal(x)}})
        post(f"/attempts/{a['id']}/check", {"right": False, "guidance": "manual"})
        post(f"/attempts/{a['id']}/confirm")
        post(f"/attempts/{a['id']}/position", {"position": P_REF + x})
    corrective_loop(post, r["id"], -8.0)
    a = post(f"/mappings/{d['id']}/attempts", {"readings": {"sensor1": distance_signal(20.0)}})
    post(f"/attempts/{a['id']}/check", {"right": False, "guidance": "manual"})
    return d, r


def every_page(*mappings: dict) -> list[tuple[str, str]]:
    """Every page of the app as (route, test id that says it has loaded): the list, the new
    mapping form, the guidance queue, and each tab of each mapping."""
    routes = [("mappings", "mappings-page"), ("mappings/new", "mapping-editor"),
              ("guidance", "guidance-page")]
    for m in mappings:
        routes += [(f"mappings/{m['id']}/{tab}", ready) for tab, ready in
                   (("function", "function-tab"), ("history", "history-tab"), ("data", "data-tab"),
                    ("reference", "reference-step"), ("settings", "mapping-editor"))]
    return routes
