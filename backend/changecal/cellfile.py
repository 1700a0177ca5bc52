"""Mappings as a file (issue 13): a cell's set-up as YAML, exported and applied declaratively.

The file::

    changecal: 1          # the format's version
    kind: mappings
    cells: [bench]        # optional: the cells the file describes whole (``--prune``'s scope)
    mappings:
      - name: My distance
        cell: bench
        coordinate: translation_x
        ...

Each mapping holds what ``MappingCreate`` takes (its settings: no ids, revisions, references
or tuples), in ``MappingCreate``'s field order; a field left out takes ``MappingCreate``'s
default, except ``tolerance``: left out, it is derived (a tolerance a person set stays set,
with a note, because the API cannot turn it back to derived). Comments are allowed.

Applying matches mappings by name (``mapping_id`` instead: one mapping, perhaps renamed),
shows the difference (create, change field from → to, unchanged, and with ``prune`` delete
the mappings of the file's cells that the file does not name), validates every mapping
through the API's own schemas and checks (every problem at once, each named by its path in
the file, ``mappings[2].noise_band``) and then runs every change in one transaction of the
service: the whole file or nothing. A dry run runs the same transaction and rolls it back, so
that it finds what the real run would refuse. The difference has a digest (``plan``): applied
with it, a file whose difference has changed meanwhile is refused (409) rather than applying
something that was never shown.

Only ``yaml.safe_load`` and ``yaml.safe_dump`` are used.
"""

from __future__ import annotations

import hashlib
import json
from types import SimpleNamespace
from typing import Any, Literal

import yaml
from pydantic import BaseModel, Field, TypeAdapter
from pydantic import ValidationError as PydanticValidationError

from changecal import names
from changecal import repository as repo
from changecal import schemas as sc
from changecal.errors import ChangeCalError, Conflict, Invalid
from changecal.service import CalibrationService
from changecal.service.mappings import check_range, check_tolerance

VERSION = 1
KIND = "mappings"
#: A mapping's settings, in the file's order: what a new mapping takes.
FIELDS: tuple[str, ...] = tuple(sc.MappingCreate.model_fields)
#: Settings whose value, when the service derived it, is left out of the file (``X_source``).
DERIVED = ("tolerance",)
TOP_KEYS = ("changecal", "kind", "cells", "mappings")
MAX_FILE_CHARS = 2_000_000
MAX_NODES = 200_000   # values in a file, aliases expanded (about 5000 mappings)

HEADER = (
    "# ChangeCal mappings: their settings, not their learned points or references.\n"
    "# Check it with `changecal apply FILE --dry-run`, apply it with `changecal apply FILE`.\n"
    "# Mappings are matched by name; a field left out takes its default (tolerance: derived).\n"
)

_CELLS = TypeAdapter(list[sc.CellName])


class FileInvalid(Invalid):
    """The file cannot be applied: every problem, each with its path in the file."""

    def __init__(self, problems: list[tuple[str, str]]) -> None:
        shown = "; ".join(f"{p}: {m}" for p, m in problems[:5])
        more = f" (and {len(problems) - 5} more)" if len(problems) > 5 else ""
        n = len(problems)
        super().__init__(f"the file has {n} problem{'s' if n != 1 else ''}, nothing was "
                         f"applied: {shown}{more}", errors=problems)


# ---------------------------------------------------------------------------- results


class FieldChange(BaseModel):
    field: str
    before: Any = Field(description="The value now (null for a new mapping).")
    after: Any = Field(description="The value the file gives (null for a deleted mapping).")


class MappingFileStep(BaseModel):
    action: Literal["create", "update", "delete", "unchanged"]
    name: str
    cell: str
    mapping_id: int | None = Field(description="The mapping changed (null: a new one).")
    path: str | None = Field(description="Where the file has it (`mappings[0]`); null for a "
                             "mapping the file does not name (a delete).")
    changes: list[FieldChange] = Field(description="create: every setting; update: the ones "
                                       "that differ; delete, unchanged: none.")
    notes: list[str] = []


class MappingsFileDocument(BaseModel):
    """What the file holds (as YAML): its schema, for the API's documentation."""

    changecal: Literal[1] = Field(description="The file format's version.")
    kind: Literal["mappings"]
    cells: list[str] | None = Field(default=None, description="The cells the file describes "
                                    "whole: `prune` deletes their mappings the file does not "
                                    "name. Left out: the cells its mappings name.")
    mappings: list[sc.MappingCreate]


class MappingFileApplyIn(sc.Strict_):
    file: str = Field(max_length=MAX_FILE_CHARS, description="The file's text (YAML), as "
                      "`changecal export` writes it.")
    dry_run: sc.Bool = Field(default=True, description="Only show the difference (and every "
                             "problem): nothing is changed. The default.")
    prune: sc.Bool = Field(default=False, description="Also delete the mappings of the file's "
                           "cells (`cells`, else those its mappings name) that it does not "
                           "name.")
    mapping_id: int | None = Field(default=None, ge=1, le=2**62, description="The file holds "
                                   "one mapping: apply it to this one (whatever its name in "
                                   "the file, so a rename) instead of matching by name.")
    plan: str | None = Field(default=None, max_length=64, description="The `plan` of the dry "
                             "run that was shown: when the difference is no longer that one, "
                             "nothing is applied (409).")


class MappingFileResult(BaseModel):
    dry_run: bool
    applied: bool = Field(description="The changes were made (false for a dry run and when "
                          "there was nothing to change).")
    plan: str = Field(description="A digest of the difference: send it back with the apply.")
    steps: list[MappingFileStep] = Field(description="One per mapping of the file, in its "
                                         "order, then the deletes.")
    summary: str = Field(description="e.g. `1 to create, 2 to change, 3 unchanged` (once "
                         "applied: `1 created, 2 changed, 3 unchanged`).")


# ---------------------------------------------------------------------------- export


def settings_of(mapping: sc.MappingPublic) -> dict[str, Any]:
    """The mapping's settings as the file holds them, in ``FIELDS`` order."""
    data = mapping.model_dump(mode="json")
    out = {f: data[f] for f in FIELDS if data.get(f) is not None}
    for f in DERIVED:
        if data.get(f"{f}_source") != "set":
            out.pop(f, None)
    return out


def dump(mappings: list[sc.MappingPublic], *, cells: list[str] | None = None) -> str:
    """The file for these mappings; ``cells``: the cells it describes whole."""
    doc: dict[str, Any] = {"changecal": VERSION, "kind": KIND}
    if cells is not None:
        doc["cells"] = sorted(cells)
    doc["mappings"] = [settings_of(m) for m in mappings]
    text = yaml.safe_dump(doc, sort_keys=False, allow_unicode=True, default_flow_style=False,
                          width=100)
    if yaml.safe_load(text) != doc:
        # PyYAML writes a few characters (U+0085, …) as line breaks in plain Unicode: escaped
        # (\xFC for ü), every value reads back exactly
        text = yaml.safe_dump(doc, sort_keys=False, allow_unicode=False,
                              default_flow_style=False, width=100)
    return HEADER + text


def export(svc: CalibrationService, *, cell: str | None = None,
           mapping_names: list[str] | None = None) -> str:
    """Every mapping that is not deleted (of ``cell``; named ``mapping_names``), as a file."""
    rows = svc.list_mappings(cell=cell)
    if mapping_names:
        wanted = [names.normal(n) for n in mapping_names]
        by_name = {m.name: m for m in rows}
        missing = [n for n in wanted if n not in by_name]
        if missing:
            where = f" in cell '{cell}'" if cell is not None else ""
            raise Invalid(f"no mapping named {', '.join(repr(n) for n in missing)}{where}",
                          field="mapping")
        rows = [by_name[n] for n in dict.fromkeys(wanted)]
        return dump(rows)
    cells = [cell] if cell is not None else sorted({m.cell for m in rows})
    return dump(rows, cells=cells)


# ---------------------------------------------------------------------------- parse


def _message(err: dict) -> str:
    msg = str(err.get("msg", "invalid")).removeprefix("Value error, ")
    value = err.get("input")
    if err.get("type") in ("float_type", "int_type", "float_parsing") and isinstance(value, str):
        try:
            float(value)
        except ValueError:
            pass
        else:   # YAML 1.1 reads 1e-3 (no dot, or no sign in the exponent) as text
            msg += (f" (YAML read {value!r} as text: write a number with a dot and a signed "
                    "exponent, e.g. 1.0e-3, or 0.001)")
    return msg


def _path(base: str, loc: tuple | list) -> str:
    out = base
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else f".{part}"
    return out


def _number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _service_checks(body: Any) -> list[tuple[str, str]]:
    """What the service checks of a new mapping beyond its schema (the range, the tolerance)."""
    out = []
    if not (_number(body.range_lo) and _number(body.range_hi)):
        return out
    try:
        check_range(body.range_lo, body.range_hi)
    except ChangeCalError as exc:
        out.append((str(exc.field), exc.message))
    if _number(body.tolerance):
        try:
            check_tolerance(body.tolerance, body.range_lo, body.range_hi)
        except ChangeCalError as exc:
            out.append((str(exc.field), exc.message))
    return out


def _too_big(data: Any, limit: int | None = None) -> bool:
    """More than ``MAX_NODES`` values with aliases expanded (a YAML alias is a reference, so
    a few lines can stand for billions of values: "billion laughs")."""
    budget = MAX_NODES if limit is None else limit
    todo = [data]
    while todo:
        item = todo.pop()
        budget -= 1
        if budget < 0:
            return True
        if isinstance(item, dict):
            todo.extend(item.keys())
            todo.extend(item.values())
        elif isinstance(item, list):
            todo.extend(item)
    return False


def parse(text: str) -> tuple[list[sc.MappingCreate], list[str] | None]:
    """The file's mappings (validated as the API validates them) and its ``cells``; a
    :class:`FileInvalid` with every problem otherwise."""
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
        why = getattr(exc, "problem", None) or str(exc)
        raise FileInvalid([("file", f"not valid YAML: {where}{why}")]) from None
    except RecursionError:
        raise FileInvalid([("file", "nested too deeply to be a file of mappings")]) from None
    if _too_big(data):
        raise FileInvalid([("file", f"holds more than {MAX_NODES} values once its aliases "
                                    "(*name) are expanded; write the mappings out")])
    if not isinstance(data, dict):
        raise FileInvalid([("file", "must be a YAML mapping with `changecal: 1`, `kind: "
                                    "mappings` and `mappings:` (a list)")])
    problems: list[tuple[str, str]] = []
    for key in data:
        if key not in TOP_KEYS:
            problems.append((str(key), f"unknown key; a file has {', '.join(TOP_KEYS)}"))
    if data.get("changecal") != VERSION or isinstance(data.get("changecal"), bool):
        problems.append(("changecal", f"must be {VERSION} (the file format's version), got "
                                      f"{data.get('changecal')!r}"))
    if data.get("kind") != KIND:
        problems.append(("kind", f"must be '{KIND}', got {data.get('kind')!r}"))
    cells: list[str] | None = None
    if data.get("cells") is not None:
        try:
            cells = _CELLS.validate_python(data["cells"])
        except PydanticValidationError as exc:
            problems += [(_path("cells", e["loc"]), _message(e)) for e in exc.errors()]
    items = data.get("mappings")
    if not isinstance(items, list):
        problems.append(("mappings", "must be a list of mappings (`mappings: []` for none)"))
        items = []
    out: list[sc.MappingCreate] = []
    seen: dict[str, tuple[int, str]] = {}   # names.key -> where and how the file has it
    for i, item in enumerate(items):
        where = f"mappings[{i}]"
        if not isinstance(item, dict):
            problems.append((where, "must be a mapping of settings (name: …, coordinate: …)"))
            continue
        try:
            body = sc.MappingCreate.model_validate(item)
        except PydanticValidationError as exc:
            errors = exc.errors()
            problems += [(_path(where, e["loc"]), _message(e)) for e in errors]
            # the range and the tolerance, where their own values are valid: every problem
            bad = {e["loc"][0] for e in errors if e["loc"]}
            view = SimpleNamespace(**{
                f: float(item[f]) if f not in bad and _number(item.get(f)) else None
                for f in ("range_lo", "range_hi", "tolerance")})
            problems += [(f"{where}.{f}", msg) for f, msg in _service_checks(view)]
            continue
        problems += [(f"{where}.{f}", msg) for f, msg in _service_checks(body)]
        key = names.key(body.name)
        if key in seen:
            j, first = seen[key]
            problems.append((f"{where}.name", (
                f"'{body.name}' is mappings[{j}]'s name already (names are unique)"
                if first == body.name else
                f"'{body.name}' looks like mappings[{j}]'s name '{first}' (names that differ "
                "only in case, width, invisible characters or spacing are taken for one "
                "another)")))
        else:
            seen[key] = (i, body.name)
        out.append(body)
    if problems:
        raise FileInvalid(problems)
    return out, cells


# ---------------------------------------------------------------------------- plan


def _wanted(body: sc.MappingCreate, have: dict[str, Any] | None) -> tuple[dict[str, Any], list[str]]:
    """The settings the file asks for (defaults filled in as the service fills them), and
    notes."""
    want = body.model_dump(mode="json")
    notes: list[str] = []
    if want.get("unit") is None:
        want["unit"] = body.coordinate.default_unit
    for f in DERIVED:
        if want.get(f) is None:
            want.pop(f, None)
            if have is not None and f in have:
                want[f] = have[f]
                notes.append(f"{f}: the file leaves it out, so it would be derived, but it was "
                             f"set ({have[f]!r}) and stays so; write it in the file to change it")
    return want, notes


def plan(current: list[sc.MappingPublic], bodies: list[sc.MappingCreate], *,
         cells: list[str] | None, prune: bool, mapping_id: int | None = None
         ) -> list[MappingFileStep]:
    """What applying the file would do, against the mappings as they are (not deleted)."""
    by_name = {m.name: m for m in current}
    by_id = {m.id: m for m in current}
    if mapping_id is not None:
        if len(bodies) != 1:
            raise FileInvalid([("mappings", f"must hold exactly one mapping to apply to mapping "
                                            f"{mapping_id}, it holds {len(bodies)}")])
        if prune:
            raise Invalid("prune applies a file to whole cells, not to one mapping",
                          field="prune")
        if mapping_id not in by_id:
            raise Invalid(f"mapping {mapping_id} does not exist or was deleted",
                          field="mapping_id")
    steps: list[MappingFileStep] = []
    matched: set[int] = set()
    for i, body in enumerate(bodies):
        existing = by_id[mapping_id] if mapping_id is not None else by_name.get(body.name)
        have = settings_of(existing) if existing is not None else None
        want, notes = _wanted(body, have)
        if existing is None or have is None:
            steps.append(MappingFileStep(
                action="create", name=body.name, cell=body.cell, mapping_id=None,
                path=f"mappings[{i}]", notes=notes,
                changes=[FieldChange(field=f, before=None, after=v) for f, v in want.items()]))
            continue
        matched.add(existing.id)
        changes = [FieldChange(field=f, before=have.get(f), after=v) for f, v in want.items()
                   if have.get(f) != v]
        steps.append(MappingFileStep(
            action="update" if changes else "unchanged", name=existing.name, cell=existing.cell,
            mapping_id=existing.id, path=f"mappings[{i}]", changes=changes, notes=notes))
    if prune:
        scope = set(cells) if cells is not None else {b.cell for b in bodies}
        for m in current:
            if m.cell in scope and m.id not in matched:
                steps.append(MappingFileStep(action="delete", name=m.name, cell=m.cell,
                                             mapping_id=m.id, path=None, changes=[]))
    return steps


def digest(steps: list[MappingFileStep]) -> str:
    todo = [s.model_dump(mode="json", exclude={"notes"}) for s in steps
            if s.action != "unchanged"]
    return hashlib.sha256(json.dumps(todo, sort_keys=True).encode()).hexdigest()[:16]


def summary(steps: list[MappingFileStep], *, done: bool = False) -> str:
    counts = {a: sum(s.action == a for s in steps) for a in ("create", "update", "delete",
                                                              "unchanged")}
    if not counts["create"] + counts["update"] + counts["delete"]:
        n = counts["unchanged"]
        return f"nothing to change ({n} mapping{'s' if n != 1 else ''} unchanged)"
    words = ({"create": "created", "update": "changed", "delete": "deleted"} if done else
             {"create": "to create", "update": "to change", "delete": "to delete"})
    words["unchanged"] = "unchanged"
    return ", ".join(f"{n} {words[a]}" for a, n in counts.items() if n)


# ---------------------------------------------------------------------------- apply


class _DryRun(Exception):
    """Raised inside the transaction of a dry run: everything it did is rolled back."""


def _run(svc: CalibrationService, steps: list[MappingFileStep],
         bodies: list[sc.MappingCreate], *, actor: str) -> None:
    """Every step, deletes first (their names become free), then changes, then creates; a
    refusal names the mapping's path in the file."""
    order = {"delete": 0, "update": 1, "create": 2}
    for step in sorted((s for s in steps if s.action in order), key=lambda s: order[s.action]):
        index = int(step.path[9:-1]) if step.path else None
        try:
            if step.action == "delete":
                assert step.mapping_id is not None
                svc.delete_mapping(step.mapping_id, actor=actor)
            elif step.action == "update":
                assert step.mapping_id is not None
                changes = {c.field: c.after for c in step.changes}
                if "coordinate" in changes and index is not None:
                    # else the service gives the new coordinate its default unit
                    changes["unit"] = _wanted(bodies[index], None)[0]["unit"]
                svc.update_mapping(step.mapping_id, sc.MappingUpdate.model_validate(changes),
                                   actor=actor)
            else:
                assert index is not None
                body = bodies[index]
                svc.create_mapping(body.model_copy(update={"unit": body.unit or
                                                           body.coordinate.default_unit}),
                                   actor=actor)
        except ChangeCalError as exc:
            where = step.path or f"'{step.name}'"
            errors = [(f"{where}.{f}" if step.path else f"{where} ({f})", msg)
                      for f, msg in exc.errors] or [(where, exc.message)]
            raise type(exc)(f"{where} ('{step.name}'): {exc.message}; nothing was applied",
                            errors=errors) from None


def apply(svc: CalibrationService, body: MappingFileApplyIn, *, actor: str) -> MappingFileResult:
    """Show (``dry_run``) or apply the file, whole or not at all."""
    bodies, cells = parse(body.file)
    result: MappingFileResult | None = None
    try:
        with svc.transaction() as session:
            current = svc.mappings.public(session, repo.list_mappings(session))
            steps = plan(current, bodies, cells=cells, prune=body.prune,
                         mapping_id=body.mapping_id)
            plan_id = digest(steps)
            todo = any(s.action != "unchanged" for s in steps)
            # (nothing left to do: the file's state is reached, e.g. a retried apply)
            if not body.dry_run and todo and body.plan is not None and body.plan != plan_id:
                raise Conflict("the mappings have changed since the difference was shown: "
                               "nothing was applied; look at the difference again",
                               field="plan")
            _run(svc, steps, bodies, actor=actor)
            applied = todo and not body.dry_run
            result = MappingFileResult(dry_run=body.dry_run, applied=applied, plan=plan_id,
                                       steps=steps, summary=summary(steps, done=applied))
            if body.dry_run or not todo:
                raise _DryRun
    except _DryRun:
        pass
    assert result is not None
    return result


# ---------------------------------------------------------------------------- text


def _show(value: Any) -> str:
    return json.dumps(value, ensure_ascii=False) if isinstance(value, str) else (
        "null" if value is None else json.dumps(value))


def describe(result: MappingFileResult) -> str:
    """The difference in words, as ``changecal apply`` prints it."""
    marks = {"create": "+", "update": "~", "delete": "-", "unchanged": "="}
    words = {"create": "create", "update": "change", "delete": "delete", "unchanged": "unchanged"}
    lines = []
    for s in result.steps:
        ident = f" (id {s.mapping_id})" if s.mapping_id is not None else ""
        lines.append(f"{marks[s.action]} {words[s.action]} '{s.name}'{ident} in cell "
                     f"'{s.cell}'")
        for c in s.changes:
            if s.action == "create":
                lines.append(f"    {c.field}: {_show(c.after)}")
            else:
                before = "derived" if c.before is None and c.field in DERIVED else _show(c.before)
                lines.append(f"    {c.field}: {before} → {_show(c.after)}")
        for note in s.notes:
            lines.append(f"    note: {note}")
    lines.append(result.summary)
    return "\n".join(lines)
