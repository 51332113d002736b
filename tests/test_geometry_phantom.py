"""Phantom label maps (oblique, anisotropic, aorta cut by the FOV) give valid, accurate models."""

from dataclasses import replace

import numpy as np
import pytest

phantom = pytest.importorskip("heartmodel.phantom")

from heartmodel.geometry import GeometryParams, build_model  # noqa: E402
from heartmodel.geometry.meshqc import mesh_quality_record  # noqa: E402
from heartmodel.geometry.meshutil import WALL, TriMesh  # noqa: E402
from heartmodel.geometry.remesh import RemeshParams  # noqa: E402
from heartmodel.geometry.surface import _marching_cubes, windowed_sinc  # noqa: E402
from heartmodel.geometry.tetmesh import TetmeshParams, gmsh_available, point_to_surface_distance  # noqa: E402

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


@pytest.mark.parametrize("name", list(CASES))
def test_phantom_case_gives_valid_model(name):
    params = replace(phantom.PhantomParams(n_frames=1), **CASES[name])
    case = phantom.generate_phantom(params, seed=11)
    gp = GeometryParams(remesh=RemeshParams(edge_mm=1.4), tetmesh=TetmeshParams(edge_mm=2.2))
    if not gmsh_available():  # the fallback mesher is slow: keep the test short
        gp.tetmesh = TetmeshParams(edge_mm=3.5, pytetwild_epsilon=3e-3, pytetwild_stop_energy=30.0)
    res = build_model(case.labels[0], gp)
    record = mesh_quality_record(res.tets, res.cleaned, res.trim_record, res.tets.info, res.warnings)
    assert record["valid"], record["warnings"]
    assert record["tets"]["non_positive_tets"] == 0 and record["tets"]["min_dihedral_deg"] >= 5.0
    assert max(c["planarity_mm"] for c in record["caps"].values()) <= 0.01
    if params.fov_truncate_aorta:
        assert record["trimming"]["aortic"]["reduced"]
        assert any("Ao cut moved" in w for w in record["warnings"])
    wall = np.unique(res.tets.faces[res.tets.face_ids == WALL])
    lo, hi = res.tets.points.min(axis=0) - 4, res.tets.points.max(axis=0) + 4
    d = point_to_surface_distance(res.tets.points[wall], true_surface(case.anatomy, lo, hi))
    assert d.mean() < 0.7, d.mean()
