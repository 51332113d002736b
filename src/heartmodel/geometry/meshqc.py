"""The mesh quality record (`qc/mesh.json`): tet quality, caps, trimming, fit to the mask."""

from __future__ import annotations

import numpy as np
import SimpleITK as sitk

from ..labels import AO, LA, LV
from .meshutil import FACE_NAMES, WALL, TriMesh, compact
from .planes import cap_planarity, fit_plane
from .quality import tet_quality, triangle_areas, triangle_normals
from .tetmesh import TetModel, point_to_surface_distance

DEFAULT_LIMITS = {"min_dihedral_deg": 5.0, "cap_planarity_mm": 0.01, "surface_to_label_mean_mm": 0.7}


def mask_boundary(label_map: sitk.Image, labels=(LV, LA, AO)) -> TriMesh:
    """The unsmoothed iso-surface (0.5) of the mask: the boundary of its voxels, in LPS mm."""
    from .surface import _marching_cubes, index_to_physical

    mask = np.isin(sitk.GetArrayViewFromImage(label_map), labels)
    raw = _marching_cubes(np.pad(mask, 1))
    raw.points = index_to_physical(label_map, raw.points - 1)
    return compact(raw)


def surface_to_label_distance(points: np.ndarray, label_map: sitk.Image) -> dict:
    d = point_to_surface_distance(points, mask_boundary(label_map))
    return {"mean_mm": float(d.mean()), "max_mm": float(d.max())}


def cap_record(tm: TetModel) -> dict:
    caps = {}
    for fid in sorted(set(np.unique(tm.face_ids)) - {WALL}):
        tris = tm.faces[tm.face_ids == fid]
        nodes = np.unique(tris)
        origin, normal = fit_plane(tm.points[nodes])
        if triangle_normals(tm.points, tris).sum(axis=0) @ normal < 0:
            normal = -normal
        caps[FACE_NAMES.get(int(fid), str(fid))] = {
            "model_face_id": int(fid), "nodes": int(len(nodes)), "triangles": int(len(tris)),
            "planarity_mm": cap_planarity(tm.points[nodes]),
            "area_mm2": float(triangle_areas(tm.points, tris).sum()),
            "centroid": [float(v) for v in origin], "normal": [float(v) for v in normal]}
    return caps


def mesh_quality_record(tm: TetModel, label_map: sitk.Image | None = None, trim: dict | None = None,
                        tetmesh_info: dict | None = None, warnings: list[str] | None = None,
                        limits: dict | None = None) -> dict:
    """Everything QC needs to judge a model; `valid` is False when a hard limit is broken."""
    limits = {**DEFAULT_LIMITS, **(limits or {})}
    record = {"tets": tet_quality(tm.points, tm.tets), "caps": cap_record(tm)}
    wall_nodes = np.unique(tm.faces[tm.face_ids == WALL])
    if label_map is not None:
        record["surface_to_label"] = surface_to_label_distance(tm.points[wall_nodes], label_map)
    if trim:
        record["trimming"] = {face: {k: cut[k] for k in ("vessel", "configured_distance_mm", "distance_mm", "reduced")}
                              for face, cut in trim.get("cuts", {}).items()}
        record["planes"] = trim.get("planes", {})
    if tetmesh_info:
        record["tetmesh"] = tetmesh_info
    problems = []
    t = record["tets"]
    if t["non_positive_tets"]:
        problems.append(f"{t['non_positive_tets']} tets with non-positive volume")
    if t["min_dihedral_deg"] is None or t["min_dihedral_deg"] < limits["min_dihedral_deg"]:
        problems.append(f"min dihedral angle {t['min_dihedral_deg']} deg < {limits['min_dihedral_deg']}")
    for name, cap in record["caps"].items():
        if cap["planarity_mm"] > limits["cap_planarity_mm"]:
            problems.append(f"{name} cap is not planar ({cap['planarity_mm']:.4f} mm)")
    for name in ("mitral", "aortic"):
        if name not in record["caps"]:
            problems.append(f"no {name} cap")
    stl = record.get("surface_to_label")
    if stl and stl["mean_mm"] > limits["surface_to_label_mean_mm"]:
        problems.append(f"wall is {stl['mean_mm']:.2f} mm (mean) from the cleaned mask")
    record["warnings"] = list(warnings or []) + problems
    record["valid"] = not problems
    record["limits"] = limits
    return record
