"""Mappings as a file (``changecal.cellfile``): export as YAML, show the difference, apply."""

from __future__ import annotations

from typing import Annotated
from urllib.parse import quote

from fastapi import APIRouter, Path, Query, Response
from pydantic import AfterValidator

from changecal import cellfile, names
from changecal.api.deps import Operator, ServiceDep, Viewer
from changecal.api.routes import ERRORS

router = APIRouter(tags=["mappings"], responses=ERRORS)
YAML = "application/yaml"

def _file_schema() -> dict:
    """The file's schema, its types referring to the API's components (MappingCreate is the
    body of ``create_mapping``, so it and what it uses are there)."""
    schema = cellfile.MappingsFileDocument.model_json_schema(
        ref_template="#/components/schemas/{model}")
    schema.pop("$defs", None)
    return schema


_YAML_RESPONSE = {200: {"content": {YAML: {"schema": _file_schema()}},
                        "description": "The file (YAML): `changecal: 1`, `kind: mappings`, "
                                       "`mappings` (and `cells`)."}}


def _yaml(text: str, filename: str) -> Response:
    """The file, with its name as a download: ASCII in ``filename`` (others become "-"), the
    name itself in ``filename*`` (RFC 6266)."""
    ascii_ = "".join(c if c.isascii() and (c.isalnum() or c in "-_.") else "-"
                     for c in filename)[:100].strip("-") or "mappings"
    exact = quote(f"{filename[:100]}.yaml", safe="")
    return Response(text, media_type=f"{YAML}; charset=utf-8", headers={
        "Content-Disposition": f"attachment; filename=\"{ascii_}.yaml\"; filename*=UTF-8''{exact}"})


@router.get("/mappings-file", name="export_mappings", response_class=Response,
            responses=_YAML_RESPONSE)
def export_mappings(
    svc: ServiceDep, _who: Viewer,
    cell: Annotated[str | None, Query(min_length=1, max_length=names.MAX_LENGTH, description=
        "Only the mappings of this cell (the file then names it under `cells`, for "
        "`--prune`)."), AfterValidator(names.normal)] = None,
    mapping: Annotated[list[str] | None, Query(max_length=1000, description=
        "Only the mappings of these names (repeat it); an unknown name is a 422.")] = None,
) -> Response:
    """The settings of every mapping that is not deleted, as the YAML file that `POST
    /mappings-file` (and `changecal apply`) takes."""
    return _yaml(cellfile.export(svc, cell=cell, mapping_names=mapping),
                 cell or "mappings")


@router.get("/mappings/{mapping_id}/settings", name="get_mapping_settings",
            response_class=Response, responses=_YAML_RESPONSE)
def get_mapping_settings(svc: ServiceDep, _who: Viewer, mapping_id: int = Path(
        ge=1, le=2**62, description="The mapping's id.")) -> Response:
    """This mapping's settings as a file of one mapping (YAML)."""
    m = svc.get_mapping(mapping_id)
    return _yaml(cellfile.dump([m]), m.name)


@router.post("/mappings-file", name="apply_mappings_file")
def apply_mappings_file(body: cellfile.MappingFileApplyIn, svc: ServiceDep,
                        who: Operator) -> cellfile.MappingFileResult:
    """Show the difference a file of mappings makes (`dry_run`, the default), or apply it:
    mappings matched by name are changed, new ones created, and with `prune` the mappings of
    the file's cells it does not name are deleted, all in one transaction. A file with
    problems is a 422 listing every one by its path in the file (`mappings[2].noise_band`);
    nothing is applied then, nor when any change is refused (409, naming the mapping)."""
    return cellfile.apply(svc, body, actor=who.actor)
