"""Render the svMultiPhysics solver XML from the template and check what it references."""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from pathlib import Path

import jinja2

from ..errors import StageError

TEMPLATES = Path(__file__).resolve().parents[3] / "resources" / "templates"
TEMPLATE = TEMPLATES / "svMultiPhysics_lv_ale.xml"
RUN_SCRIPT_TEMPLATE = TEMPLATES / "run_svmultiphysics.sh"
PATH_TAGS = ("Mesh_file_path", "Face_file_path", "Temporal_and_spatial_values_file_path")


def render(template_path: str | os.PathLike, **values) -> str:
    """Fill the Jinja2 template; a value the template needs but is not given is an error."""
    template_path = Path(template_path)
    if not template_path.exists():
        raise StageError(f"solver XML template {template_path} does not exist")
    env = jinja2.Environment(loader=jinja2.FileSystemLoader(str(template_path.parent)),
                             undefined=jinja2.StrictUndefined, trim_blocks=True, lstrip_blocks=True,
                             keep_trailing_newline=True, autoescape=False)
    try:
        return env.get_template(template_path.name).render(**values)
    except jinja2.UndefinedError as exc:
        raise StageError(f"solver XML template {template_path.name}: {exc}") from None


def referenced_paths(xml_text: str) -> list[str]:
    """Every file path the solver will open (mesh, faces, motion files)."""
    root = ET.fromstring(xml_text.encode())
    return [el.text.strip() for tag in PATH_TAGS for el in root.iter(tag) if el.text and el.text.strip()]


def check_solver_xml(xml_text: str, folder: str | os.PathLike) -> ET.Element:
    """Parse the XML and make sure every referenced file exists relative to `folder`."""
    try:
        root = ET.fromstring(xml_text.encode())
    except ET.ParseError as exc:
        raise StageError(f"rendered solver XML does not parse: {exc}") from None
    if root.tag != "svMultiPhysicsFile":
        raise StageError(f"solver XML root is <{root.tag}>, expected <svMultiPhysicsFile>")
    missing = [p for p in referenced_paths(xml_text) if not (Path(folder) / p).is_file()]
    if missing:
        raise StageError(f"solver XML names files that do not exist: {', '.join(sorted(set(missing)))}")
    faces = {el.get("name") for el in root.iter("Add_face")}
    for eq in root.iter("Add_equation"):
        for bc in eq.iter("Add_BC"):
            if bc.get("name") not in faces:
                raise StageError(f"solver XML: boundary condition on unknown face '{bc.get('name')}'")
    return root
