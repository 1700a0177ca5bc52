"""Mappings as a file (issue 13): ``changecal export`` / ``changecal apply`` and the routes
behind them (``GET``/``POST /mappings-file``, ``GET /mappings/{id}/settings``).

Every field round-trips exactly on random valid mappings; the difference is shown before
anything changes; a second apply changes nothing; an invalid file names every problem by its
path; ``--prune`` deletes only within the file's cells; a refused change leaves nothing applied.
The CLI runs against a live service over HTTP (as an integrator runs it).
"""

from __future__ import annotations

import io
from pathlib import Path

import httpx
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from changecal import cellfile
from changecal import schemas as sc
from changecal.cli import main
from changecal.db import Database
from changecal.events import Notifier
from changecal.method import ESTIMATOR_KINDS
from changecal.service import CalibrationService
from tests.conftest import TABLE2_DISTANCE, TABLE2_ROTATION, ok

API = "/api/v1"


@pytest.fixture
def svc(settings):
    db = Database.connect(settings.database_url)
    yield CalibrationService(db, settings, Notifier())
    db.dispose()


# ---------------------------------------------------------------------------- round trip

_finite = dict(allow_nan=False, allow_infinity=False)
_text_chars = st.characters(blacklist_categories=("Cs",), blacklist_characters="\x00")


@st.composite
def mapping_settings(draw) -> dict:
    lo = draw(st.floats(min_value=-1e9, max_value=0, **_finite))
    hi = draw(st.floats(min_value=0, max_value=1e9, **_finite).filter(lambda v: v > lo))
    body = dict(
        name=draw(st.text(_text_chars, min_size=1, max_size=24)),
        description=draw(st.text(_text_chars, max_size=120)),
        task_frame=draw(st.sampled_from(["world", "conveyor"])),
        cell=draw(st.sampled_from(["default", "bench", "cell-3"])),
        coordinate=draw(st.sampled_from([c.value for c in sc.Coordinate])),
        signal=draw(st.sampled_from(["sensor1", "sensor1 - sensor2", "0.5*a + b", "force"])),
        noise_band=draw(st.floats(min_value=0, max_value=1e12, exclude_min=True, **_finite)),
        motion_alters_signal=draw(st.booleans()),
        range_lo=lo, range_hi=hi,
        estimator=draw(st.sampled_from(ESTIMATOR_KINDS)),
        initial_slope=draw(st.floats(min_value=-1e6, max_value=1e6, **_finite).filter(bool)),
        check_by=draw(st.sampled_from(["sensor", "person"])),
        confirm_positions=draw(st.booleans()),
        max_loop_steps=draw(st.integers(1, 100)),
        drift_policy=draw(st.sampled_from(["none", "window", "forgetting", "auto"])),
        drift_window=draw(st.integers(2, 10_000_000)),
        drift_window_age_s=draw(st.floats(min_value=0, max_value=1e9, **_finite)),
        drift_half_life=draw(st.floats(min_value=0, max_value=1e9, exclude_min=True, **_finite)),
    )
    if draw(st.booleans()):
        body["unit"] = draw(st.text(st.characters(whitelist_categories=("L", "N", "P", "S")),
                                    min_size=1, max_size=20))
    if draw(st.booleans()):
        body["tolerance"] = draw(st.floats(min_value=0, max_value=hi - lo, exclude_min=True,
                                           **_finite))
    return body


@settings(max_examples=40, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(given_=mapping_settings())
def test_every_field_round_trips_exactly(svc, given_: dict) -> None:
    try:
        body = sc.MappingCreate.model_validate(given_)
    except Exception:  # a drawn name the API refuses (a lone combining mark, …): not valid
        return
    for m in svc.list_mappings():   # the names of the example before become free
        svc.delete_mapping(m.id, actor="test")
    created = svc.create_mapping(body, actor="test")
    text = cellfile.export(svc, mapping_names=[created.name])
    assert text.startswith("# ")
    doc = yaml.safe_load(text)
    assert list(doc) == ["changecal", "kind", "mappings"]
    assert (doc["changecal"], doc["kind"]) == (1, "mappings")
    (item,) = doc["mappings"]
    # every setting, in MappingCreate's order; nothing of ids, revisions, references
    assert list(item) == [f for f in cellfile.FIELDS if f in item]
    assert not {"id", "revision", "reference", "tolerance_source"} & set(item)
    expected = body.model_dump(mode="json")
    expected["unit"] = body.unit or body.coordinate.default_unit
    if body.tolerance is None:
        del expected["tolerance"]
    assert {k: item[k] for k in expected} == expected
    assert item == cellfile.settings_of(created)
    # and back: the same file changes nothing
    bodies, cells = cellfile.parse(text)
    steps = cellfile.plan(svc.list_mappings(), bodies, cells=cells, prune=False)
    assert [(s.action, s.name, s.changes) for s in steps] == [("unchanged", created.name, [])]


# ---------------------------------------------------------------------------- the CLI


def run(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture
def cli(live_server, capsys, monkeypatch, tmp_path: Path):
    """``changecal …`` against the live service; (exit code, stdout, stderr)."""
    monkeypatch.delenv("CHANGECAL_TOKEN", raising=False)
    monkeypatch.delenv("CHANGECAL_URL", raising=False)

    def _cli(*argv: str) -> tuple[int, str, str]:
        return run(capsys, *argv, "--url", live_server.url)

    return _cli


@pytest.fixture
def http(live_server):
    with httpx.Client(base_url=live_server.url + API, timeout=10) as c:
        yield c


def write(tmp_path: Path, text: str, name: str = "cell.yaml") -> str:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return str(path)


def test_apply_shows_the_difference_applies_with_yes_and_twice_changes_nothing(
        cli, http, tmp_path: Path) -> None:
    d = ok(http.post("/mappings", json={**TABLE2_DISTANCE, "cell": "bench"}))
    code, text, _ = cli("export", "--cell", "bench")
    assert code == 0
    assert "cells:\n- bench\n" in text and "noise_band: 5.0\n" in text
    edited = text.replace("noise_band: 5.0\n", "noise_band: 6.5  # wider, after the new bracket\n")
    edited += ("# the rotation, new\n- name: Rotation\n  cell: bench\n  coordinate: rotation_z\n"
               "  signal: sensor1 - sensor2\n  noise_band: 10\n  motion_alters_signal: true\n"
               "  range_lo: -10\n  range_hi: 10\n  tolerance: 2.5\n")
    path = write(tmp_path, edited)

    code, out, err = cli("apply", path, "--dry-run")
    assert code == 2, err
    assert f"~ change 'Distance' (id {d['id']}) in cell 'bench'\n    noise_band: 5.0 → 6.5\n" in out
    assert "+ create 'Rotation' in cell 'bench'" in out and "    tolerance: 2.5" in out
    assert out.rstrip().endswith("1 to create, 1 to change")
    assert "not applied (--dry-run)" in err
    # without --yes and without a terminal: shown, not applied
    code, out, err = cli("apply", path)
    assert code == 2 and "run with --yes" in err
    (m,) = http.get("/mappings").json()
    assert m["noise_band"] == 5.0

    code, out, err = cli("apply", path, "--yes")
    assert code == 0, err
    assert out.rstrip().endswith("applied: 1 created, 1 changed")
    d, r = http.get("/mappings").json()
    assert (d["noise_band"], d["revision"]) == (6.5, 2)
    assert (r["name"], r["tolerance"], r["tolerance_source"], r["unit"]) == \
        ("Rotation", 2.5, "set", "deg")

    code, out, err = cli("apply", path, "--yes")
    assert (code, err) == (0, "")
    assert out.rstrip().endswith("nothing to change (2 mappings unchanged)")
    assert [m["revision"] for m in http.get("/mappings").json()] == [2, 1]
    # and the export of what was applied is the file again, values and all
    code, again, _ = cli("export", "--cell", "bench")
    exported = yaml.safe_load(again)["mappings"]
    for wrote, now in zip(yaml.safe_load(edited)["mappings"], exported, strict=True):
        assert {k: now[k] for k in wrote} == wrote
    assert exported[1]["unit"] == "deg"   # left out: the coordinate's default


def test_an_invalid_file_names_every_problem_by_its_path(cli, http, tmp_path: Path) -> None:
    path = write(tmp_path, """
changecal: 1
kind: mappings
mappings:
  - {name: Good, coordinate: translation_x, signal: sensor1, noise_band: 5,
     motion_alters_signal: false, range_lo: -10, range_hi: 10}
  - {name: Wide, coordinate: translation_x, signal: sensor1, noise_band: 5,
     motion_alters_signal: false, range_lo: 20, range_hi: 10, colour: red}
  - {name: Bad, coordinate: sideways, signal: "sensor1 +", noise_band: 0,
     motion_alters_signal: false, range_lo: -10, range_hi: 10, tolerance: 1e-3}
  - {name: good, coordinate: translation_x, signal: sensor1, noise_band: 5,
     motion_alters_signal: false, range_lo: -10, range_hi: 10}
""")
    code, out, err = cli("apply", path, "--yes")
    assert code == 1 and out == ""
    lines = err.splitlines()
    assert lines[0] == "changecal: 7 problems, nothing was applied:"
    problems = dict(line.strip().split(": ", 1) for line in lines[1:])
    assert sorted(problems) == [
        "mappings[1].colour", "mappings[1].range_hi",
        "mappings[2].coordinate", "mappings[2].noise_band", "mappings[2].signal",
        "mappings[2].tolerance", "mappings[3].name"]
    assert problems["mappings[1].colour"] == "Extra inputs are not permitted"
    assert problems["mappings[1].range_hi"] == "range_hi (10.0) must be greater than range_lo (20.0)"
    assert problems["mappings[2].noise_band"] == "Input should be greater than 0"
    assert "YAML read '1e-3' as text" in problems["mappings[2].tolerance"]
    assert "looks like mappings[0]'s name 'Good'" in problems["mappings[3].name"]
    assert http.get("/mappings").json() == []   # not even the good one

    code, _, err = cli("apply", write(tmp_path, "changecal: 2\nkind: mapping\nmapings: []\n"))
    assert code == 1
    assert "  mapings: unknown key" in err and "  changecal: must be 1" in err
    assert "  kind: must be 'mappings'" in err and "  mappings: must be a list" in err
    code, _, err = cli("apply", write(tmp_path, "changecal: 1\nmappings: [\n  - name: x\n"))
    assert code == 1 and "not valid YAML: line 3" in err
    code, _, err = cli("apply", str(tmp_path / "missing.yaml"))
    assert code == 1 and "cannot read" in err


def test_prune_deletes_the_files_cells_mappings_it_does_not_name(cli, http, tmp_path) -> None:
    ok(http.post("/mappings", json={**TABLE2_DISTANCE, "cell": "bench"}))
    r = ok(http.post("/mappings", json={**TABLE2_ROTATION, "cell": "bench"}))
    other = ok(http.post("/mappings", json={**TABLE2_DISTANCE, "name": "Elsewhere",
                                            "cell": "cell-3"}))
    _, text, _ = cli("export", "--cell", "bench")
    doc = yaml.safe_load(text)
    doc["mappings"] = [m for m in doc["mappings"] if m["name"] == "Distance"]
    path = write(tmp_path, yaml.safe_dump(doc, sort_keys=False))

    code, out, _ = cli("apply", path, "--yes")       # without --prune: nothing to change
    assert code == 0 and "nothing to change (1 mapping unchanged)" in out
    code, out, _ = cli("apply", path, "--dry-run", "--prune")
    assert code == 2
    assert f"- delete 'Rotation' (id {r['id']}) in cell 'bench'" in out and "Elsewhere" not in out
    code, out, _ = cli("apply", path, "--yes", "--prune")
    assert code == 0 and out.rstrip().endswith("applied: 1 deleted, 1 unchanged")
    live = {m["name"] for m in http.get("/mappings").json()}
    assert live == {"Distance", "Elsewhere"}
    assert http.get(f"/mappings/{other['id']}").json()["deleted_at"] is None
    # the file lists its cells: emptied of mappings, it still prunes bench only
    code, out, _ = cli("apply", write(tmp_path, "changecal: 1\nkind: mappings\ncells: [bench]\n"
                                                "mappings: []\n"), "--yes", "--prune")
    assert code == 0 and out.rstrip().endswith("applied: 1 deleted")
    assert {m["name"] for m in http.get("/mappings").json()} == {"Elsewhere"}


def test_a_refused_change_leaves_nothing_applied(cli, http, tmp_path: Path) -> None:
    d = ok(http.post("/mappings", json=TABLE2_DISTANCE))
    r = ok(http.post("/mappings", json=TABLE2_ROTATION))
    ok(http.post(f"/mappings/{r['id']}/reference",
                 json={"position": 0.0, "readings": {"sensor1": 412, "sensor2": 405}}))
    _, text, _ = cli("export")
    # Distance's change is fine; Rotation's new signal reads a channel its reference lacks
    # (the service refuses that); a new mapping would come last
    edited = (text.replace("noise_band: 5.0", "noise_band: 7.0")
              .replace("signal: sensor1 - sensor2", "signal: sensor1 - sensor3")
              + "- {name: New, coordinate: translation_y, signal: sensor9, noise_band: 1,\n"
                "   motion_alters_signal: false, range_lo: -1, range_hi: 1}\n")
    path = write(tmp_path, edited)
    code, out, err = cli("apply", path, "--yes")
    assert code == 3, err
    assert out == ""   # the dry run itself ran the changes (and rolled them back): refused
    assert err.startswith("changecal: mappings[1] ('Rotation'): the new signal reads channels")
    assert "nothing was applied" in err
    after = {m["name"]: m for m in http.get("/mappings").json()}
    assert set(after) == {"Distance", "Rotation"}
    assert (after["Distance"]["noise_band"], after["Distance"]["revision"]) == (5.0, d["revision"])
    assert after["Rotation"]["signal"] == "sensor1 - sensor2"
    # a file name that looks like another mapping's is refused the same way
    lookalike = http.get(f"/mappings/{d['id']}/settings").text.replace("name: Distance",
                                                                         "name: rotation")
    code, _, err = cli("apply", write(tmp_path, lookalike, "b.yaml"), "--yes")
    assert code == 3 and "looks like the existing mapping 'Rotation'" in err
    assert {m["name"] for m in http.get("/mappings").json()} == {"Distance", "Rotation"}


def test_a_difference_that_changed_since_it_was_shown_is_not_applied(http) -> None:
    d = ok(http.post("/mappings", json=TABLE2_DISTANCE))
    text = http.get(f"/mappings/{d['id']}/settings").text.replace("noise_band: 5.0",
                                                                  "noise_band: 6.0")
    shown = ok(http.post("/mappings-file", json={"file": text}))
    assert shown["dry_run"] and not shown["applied"]
    assert shown["steps"][0]["changes"] == [{"field": "noise_band", "before": 5.0, "after": 6.0}]
    assert http.get(f"/mappings/{d['id']}").json()["noise_band"] == 5.0   # a dry run changes nothing
    ok(http.patch(f"/mappings/{d['id']}", json={"estimator": "linear"}))  # meanwhile
    r = http.post("/mappings-file", json={"file": text, "dry_run": False, "plan": shown["plan"]})
    assert r.status_code == 409 and r.json()["errors"][0]["field"] == "plan"
    assert http.get(f"/mappings/{d['id']}").json()["noise_band"] == 5.0
    again = ok(http.post("/mappings-file", json={"file": text}))
    assert [c["field"] for c in again["steps"][0]["changes"]] == ["noise_band", "estimator"]
    done = ok(http.post("/mappings-file", json={"file": text, "dry_run": False,
                                                "plan": again["plan"]}))
    assert done["applied"]
    m = http.get(f"/mappings/{d['id']}").json()
    assert (m["noise_band"], m["estimator"]) == (6.0, "auto")


def test_one_mapping_by_id_a_rename_and_a_tolerance_left_out(http) -> None:
    d = ok(http.post("/mappings", json={**TABLE2_DISTANCE, "tolerance": 8.0}))
    r = http.get(f"/mappings/{d['id']}/settings")
    assert r.headers["content-type"].startswith("application/yaml")
    assert 'filename="Distance.yaml"' in r.headers["content-disposition"]
    assert "tolerance: 8.0\n" in r.text and "cells:" not in r.text
    text = r.text.replace("name: Distance", "name: Belt distance").replace("tolerance: 8.0\n", "")
    shown = ok(http.post("/mappings-file", json={"file": text, "mapping_id": d["id"]}))
    (step,) = shown["steps"]
    assert (step["action"], step["mapping_id"]) == ("update", d["id"])
    assert step["changes"] == [{"field": "name", "before": "Distance", "after": "Belt distance"}]
    assert "tolerance: the file leaves it out" in step["notes"][0]
    ok(http.post("/mappings-file", json={"file": text, "mapping_id": d["id"], "dry_run": False}))
    m = http.get(f"/mappings/{d['id']}").json()
    assert (m["name"], m["tolerance"], m["tolerance_source"]) == ("Belt distance", 8.0, "set")
    doc = yaml.safe_load(text)
    doc["mappings"].append({**doc["mappings"][0], "name": "Other"})
    two = yaml.safe_dump(doc)
    r = http.post("/mappings-file", json={"file": two, "mapping_id": d["id"]})
    assert r.status_code == 422 and r.json()["errors"][0]["field"] == "mappings"


def test_export_filters_and_its_errors(cli, http) -> None:
    ok(http.post("/mappings", json={**TABLE2_DISTANCE, "cell": "bench"}))
    ok(http.post("/mappings", json=TABLE2_ROTATION))
    code, out, _ = cli("export", "--mapping", "Rotation")
    assert code == 0
    assert [m["name"] for m in yaml.safe_load(out)["mappings"]] == ["Rotation"]
    assert "cells" not in yaml.safe_load(out)   # a pick of mappings is no whole cell
    code, out, _ = cli("export")
    assert yaml.safe_load(out)["cells"] == ["bench", "default"]
    code, out, err = cli("export", "--mapping", "Nope")
    assert (code, out) == (1, "") and "no mapping named 'Nope'" in err


def test_an_unreachable_service_is_exit_4(capsys, monkeypatch, tmp_path: Path) -> None:
    monkeypatch.setenv("CHANGECAL_URL", "http://127.0.0.1:9")
    path = write(tmp_path, "changecal: 1\nkind: mappings\nmappings: []\n")
    code, _, err = run(capsys, "apply", path)
    assert code == 4 and "no answer" in err


def test_characters_yaml_would_break_read_back_exactly(svc) -> None:
    """PyYAML's Unicode output turns U+0085 into a line break: such a file is escaped."""
    for description in ("Kraft in N, Sensor über dem Stößel", "next line\x85 and\u2028 so on"):
        for m in svc.list_mappings():
            svc.delete_mapping(m.id, actor="test")
        created = svc.create_mapping(sc.MappingCreate(**TABLE2_DISTANCE, description=description),
                                     actor="test")
        text = cellfile.export(svc)
        assert yaml.safe_load(text)["mappings"][0]["description"] == description
        assert ("über" in text) == ("über" in description)   # readable where it can be
        bodies, cells = cellfile.parse(text)
        steps = cellfile.plan(svc.list_mappings(), bodies, cells=cells, prune=True)
        assert [(s.action, s.mapping_id) for s in steps] == [("unchanged", created.id)]


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_on_a_terminal_it_asks_first(cli, http, tmp_path: Path, monkeypatch) -> None:
    d = ok(http.post("/mappings", json=TABLE2_DISTANCE))
    text = http.get(f"/mappings/{d['id']}/settings").text
    path = write(tmp_path, text.replace("max_loop_steps: 20", "max_loop_steps: 30"))
    monkeypatch.setattr("sys.stdin", _Terminal("n\n"))
    code, out, err = cli("apply", path)
    assert code == 2 and "max_loop_steps: 20 → 30" in out
    assert "Apply these changes? [y/N]" in out and "not applied" in err
    assert http.get(f"/mappings/{d['id']}").json()["max_loop_steps"] == 20
    monkeypatch.setattr("sys.stdin", _Terminal("y\n"))
    code, out, err = cli("apply", path)
    assert code == 0 and out.rstrip().endswith("applied: 1 changed")
    assert http.get(f"/mappings/{d['id']}").json()["max_loop_steps"] == 30


def test_a_file_that_expands_without_bound_is_refused_at_once() -> None:
    laughs = "changecal: 1\nkind: mappings\na0: &a0 [x, x, x, x, x, x, x, x, x]\n" + "".join(
        f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]\n" for i in range(1, 10))
    for tail in ("mappings: *a9\n", "mappings:\n- {name: x, coordinate: *a9}\n"):
        with pytest.raises(cellfile.FileInvalid) as caught:
            cellfile.parse(laughs + tail)
        assert caught.value.errors == [("file", "holds more than 200000 values once its aliases "
                                                "(*name) are expanded; write the mappings out")]
    with pytest.raises(cellfile.FileInvalid) as caught:
        cellfile.parse("mappings: " + "[" * 100_000)
    assert caught.value.errors[0][0] == "file"
    # aliases within reason are YAML: shared defaults by a merge key
    bodies, _ = cellfile.parse("""
changecal: 1
kind: mappings
mappings:
  - &belt {name: Left, coordinate: translation_x, signal: sensor1, noise_band: 5,
           motion_alters_signal: false, range_lo: -240, range_hi: 240}
  - {<<: *belt, name: Right, signal: sensor2}
""")
    assert [(b.name, b.signal, b.noise_band) for b in bodies] == [("Left", "sensor1", 5.0),
                                                                  ("Right", "sensor2", 5.0)]


def test_a_tolerance_set_by_the_file_shows_it_was_derived(cli, http, tmp_path: Path) -> None:
    d = ok(http.post("/mappings", json=TABLE2_DISTANCE))
    assert d["tolerance_source"] == "derived"
    text = http.get(f"/mappings/{d['id']}/settings").text
    assert "tolerance" not in yaml.safe_load(text)["mappings"][0]
    path = write(tmp_path, text + "  tolerance: 4.0\n")
    code, out, _ = cli("apply", path, "--yes")
    assert code == 0 and "    tolerance: derived → 4.0\n" in out
    m = http.get(f"/mappings/{d['id']}").json()
    assert (m["tolerance"], m["tolerance_source"]) == (4.0, "set")
