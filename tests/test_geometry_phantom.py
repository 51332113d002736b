"""Phantom label maps (oblique, anisotropic, aorta cut by the FOV) give valid, accurate models."""

from dataclasses import replace

import numpy as np
import pytest

phantom = pytest.importorskip("heartmodel.phantom")

from heartmodel.geometry import GeometryParams  # noqa: E402
from heartmodel.geometry.cleanup import cleanup_label_map  # noqa: E402
from heartmodel.geometry.meshqc import mesh_quality_record  # noqa: E402
from heartmodel.geometry.meshutil import AORTIC, MITRAL, WALL, TriMesh  # noqa: E402
from heartmodel.geometry.planes import cap_planarity  # noqa: E402
from heartmodel.geometry.quality import is_closed_manifold  # noqa: E402
from heartmodel.geometry.remesh import remesh_model  # noqa: E402
from heartmodel.geometry.surface import mask_surface  # noqa: E402
from heartmodel.geometry.trim import trim_and_cap  # noqa: E402
from heartmodel.geometry.remesh import RemeshParams  # noqa: E402
from heartmodel.geometry.surface import _marching_cubes, windowed_sinc  # noqa: E402
from heartmodel.geometry.tetmesh import (TetmeshParams, gmsh_available, point_to_surface_distance,  # noqa: E402
                                         tetrahedralize)

# anatomy codes of the phantom's classify(): 2 LA, 3 LV, 6 Ao
MODEL_CODES = (2, 3, 6)

# more cases (MR contrast, other grids and orientations) are timed by benchmarks/bench_geometry.py
CASES = {
    "ct_fov_cuts_aorta": dict(contrast="CT", spacing_mm=(1.6, 1.6, 2.4), size=(110, 110, 64),
                              rotation_deg=(-20.0, 15.0, -30.0), fov_truncate_aorta=True,
                              truncate_aorta_at_mm=30.0),
}


def true_surface(anatomy, lo, hi, step=1.0) -> TriMesh:
    axes = [np.arange(lo[k], hi[k] + step, step) for k in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    inside = np.isin(anatomy.classify(grid.reshape(-1, 3)), MODEL_CODES).reshape(grid.shape[:3])
    mesh = _marching_cubes(np.ascontiguousarray(inside.transpose(2, 1, 0)))
    mesh.points = lo + mesh.points * step
    return windowed_sinc(mesh, 20, 0.1)  # the staircase of the sampling is not the truth either


@pytest.fixture(scope="module", params=list(CASES))
def phantom_model(request):
    params = replace(phantom.PhantomParams(n_frames=1), **CASES[request.param])
    case = phantom.generate_phantom(params, seed=11)
    gp = GeometryParams(remesh=RemeshParams(edge_mm=1.4), tetmesh=TetmeshParams(edge_mm=2.2))
    cleaned = cleanup_label_map(case.labels[0], gp.cleanup)
    warnings = []
    trimmed, trim_record = trim_and_cap(mask_surface(cleaned, gp.surface), cleaned, gp.trim, warn=warnings.append)
    return params, case, gp, cleaned, trim_record, warnings, remesh_model(trimmed, gp.remesh)


def test_phantom_surface_model(phantom_model):
    params, case, _, _, trim_record, warnings, model = phantom_model
    assert is_closed_manifold(model.points, model.triangles)[0]
    for fid in (MITRAL, AORTIC):
        assert cap_planarity(model.points[np.unique(model.triangles[model.face_ids == fid])]) <= 0.01
    if params.fov_truncate_aorta:
        assert trim_record["cuts"]["aortic"]["reduced"]
        assert any("Ao cut moved" in w for w in warnings)
    wall = np.unique(model.triangles[model.face_ids == WALL])
    lo, hi = model.points.min(axis=0) - 4, model.points.max(axis=0) + 4
    d = point_to_surface_distance(model.points[wall], true_surface(case.anatomy, lo, hi))
    assert d.mean() < 0.7, d.mean()


@pytest.mark.skipif(not gmsh_available(), reason="phantom tets need gmsh (the fallback is covered in test_geometry_pipeline)")
def test_phantom_tet_model(phantom_model):
    _, _, gp, cleaned, trim_record, warnings, model = phantom_model
    tets = tetrahedralize(model, gp.tetmesh)
    record = mesh_quality_record(tets, cleaned, trim_record, tets.info, warnings)
    assert record["valid"], record["warnings"]
    assert record["tets"]["non_positive_tets"] == 0 and record["tets"]["min_dihedral_deg"] >= 5.0
    assert max(c["planarity_mm"] for c in record["caps"].values()) <= 0.01
