"""Label map -> mesh-complete on a small oblique, anisotropic synthetic heart: validity and accuracy."""

from pathlib import Path

import numpy as np
import pytest
import vtk
from vtk.util import numpy_support as nps

from heartmodel.geometry import GeometryParams, build_model
from heartmodel.geometry.meshcomplete import MESH_COMPLETE_FILES, read_mesh_complete, write_mesh_complete
from heartmodel.geometry.meshqc import mesh_quality_record
from heartmodel.geometry.meshutil import AORTIC, MITRAL, WALL, TriMesh
from heartmodel.geometry.remesh import RemeshParams
from heartmodel.geometry.surface import _marching_cubes
from heartmodel.geometry.synthetic import synthetic_label_map
from heartmodel.geometry.tetmesh import (TetmeshParams, boundary_faces, from_vtu, gmsh_available,
                                         point_to_surface_distance, tetrahedralize, to_vtu)
from heartmodel.geometry.trim import cap_loops
from heartmodel.geometry.planes import Plane
from heartmodel.geometry.quality import signed_tet_volumes

DATA = Path(__file__).parent / "data"

SCALE = 0.7


def small_params():
    p = GeometryParams()
    p.trim.la_distance_mm, p.trim.ao_distance_mm = 22.0 * SCALE, 45.0 * SCALE
    p.remesh = RemeshParams(edge_mm=1.4)
    if gmsh_available():
        p.tetmesh = TetmeshParams(edge_mm=2.2)
    else:  # the fallback mesher is slow: coarser and looser so the test stays short
        p.tetmesh = TetmeshParams(edge_mm=3.0, pytetwild_epsilon=3e-3, pytetwild_stop_energy=30.0)
    return p


def truth_surface(heart, lo, hi, step=0.5) -> TriMesh:
    axes = [np.arange(lo[k], hi[k] + step, step) for k in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    inside = heart.union(grid.reshape(-1, 3)).reshape(grid.shape[:3]) < 0
    mesh = _marching_cubes(np.ascontiguousarray(inside.transpose(2, 1, 0)))
    mesh.points = lo + mesh.points * step
    return mesh


@pytest.fixture(scope="module")
def built():
    labels, heart = synthetic_label_map(spacing=(1.0, 1.3, 1.9), rotation_deg=33.0, scale=SCALE)
    return labels, heart, build_model(labels, small_params())


def test_model_is_valid(built):
    _, _, res = built
    record = mesh_quality_record(res.tets, res.cleaned, res.trim_record, res.tets.info)
    assert record["valid"], record["warnings"]
    t = record["tets"]
    assert t["non_positive_tets"] == 0 and t["min_tet_volume_mm3"] > 0
    assert t["min_dihedral_deg"] >= 5.0
    for name in ("mitral", "aortic"):
        assert record["caps"][name]["planarity_mm"] <= 0.01
        assert record["caps"][name]["area_mm2"] > 50
    assert record["surface_to_label"]["mean_mm"] < 0.5
    # tet volume equals the volume enclosed by the remeshed surface (the boundary is kept)
    enclosed = TriMesh(res.remeshed.points, res.remeshed.triangles)
    from heartmodel.geometry.quality import mesh_volume_ml
    assert t["volume_ml"] == pytest.approx(mesh_volume_ml(enclosed.points, enclosed.triangles), rel=0.01)


def test_wall_matches_true_boundary(built):
    _, heart, res = built
    lo, hi = res.tets.points.min(axis=0) - 4, res.tets.points.max(axis=0) + 4
    truth = truth_surface(heart, lo, hi)
    wall_nodes = np.unique(res.tets.faces[res.tets.face_ids == WALL])
    d = point_to_surface_distance(res.tets.points[wall_nodes], truth)
    assert d.mean() < 0.7, d.mean()


def test_mesh_complete_files(built, tmp_path):
    _, _, res = built
    write_mesh_complete(res.tets, tmp_path)
    tm, objects = read_mesh_complete(tmp_path)
    ug = objects["mesh-complete.mesh.vtu"]
    n_points, n_tets = ug.GetNumberOfPoints(), ug.GetNumberOfCells()
    gid = ug.GetPointData().GetArray("GlobalNodeID")
    assert gid.GetDataType() == vtk.VTK_INT and np.array_equal(nps.vtk_to_numpy(gid), np.arange(1, n_points + 1))
    tets = nps.vtk_to_numpy(ug.GetCells().GetConnectivityArray()).reshape(-1, 4)
    assert (signed_tet_volumes(tm.points, tets) > 0).all()
    total = 0
    for rel in MESH_COMPLETE_FILES[1:]:
        pd = objects[rel]
        for name, where in (("GlobalNodeID", pd.GetPointData()), ("GlobalElementID", pd.GetCellData()),
                            ("ModelFaceID", pd.GetCellData())):
            assert where.GetArray(name) is not None and where.GetArray(name).GetDataType() == vtk.VTK_INT, (rel, name)
        nodes = nps.vtk_to_numpy(pd.GetPointData().GetArray("GlobalNodeID"))
        parents = nps.vtk_to_numpy(pd.GetCellData().GetArray("GlobalElementID"))
        tri = nps.vtk_to_numpy(pd.GetPolys().GetConnectivityArray()).reshape(-1, 3)
        assert nodes.min() >= 1 and nodes.max() <= n_points and parents.min() >= 1 and parents.max() <= n_tets
        face_nodes = nodes[tri] - 1
        parent_nodes = tets[parents - 1]
        assert all(np.isin(face_nodes[i], parent_nodes[i]).all() for i in range(len(tri)))
        # coordinates agree with the volume mesh
        coords = nps.vtk_to_numpy(pd.GetPoints().GetData())
        assert np.allclose(coords, tm.points[nodes - 1])
        if rel.startswith("mesh-surfaces/"):
            total += len(tri)
            fid = {"wall": WALL, "mitral": MITRAL, "aortic": AORTIC}[rel.split("/")[1][:-4]]
            assert set(nps.vtk_to_numpy(pd.GetCellData().GetArray("ModelFaceID"))) == {fid}
    assert total == objects["mesh-complete.exterior.vtp"].GetNumberOfCells() == len(boundary_faces(tets)[0])
    assert objects["walls_combined.vtp"].GetNumberOfCells() == objects["mesh-surfaces/wall.vtp"].GetNumberOfCells()


def test_volume_vtu_round_trip(built):
    _, _, res = built
    back = from_vtu(to_vtu(res.tets))
    assert np.array_equal(back.tets, res.tets.tets) and np.array_equal(back.faces, res.tets.faces)
    assert np.array_equal(back.face_ids, res.tets.face_ids)


def capped_cylinder(radius=6.0, length=14.0, edge=1.0) -> TriMesh:
    """An open tube along an oblique axis, capped: mitral cap at one end, aortic at the other."""
    n_around = int(round(2 * np.pi * radius / edge))
    n_along = int(round(length / edge)) + 1
    a = np.linspace(0, 2 * np.pi, n_around, endpoint=False)
    z = np.linspace(0, length, n_along)
    pts = np.array([[radius * np.cos(t + 0.5 * (k % 2) * a[1]), radius * np.sin(t + 0.5 * (k % 2) * a[1]), zz]
                    for k, zz in enumerate(z) for t in a])
    tris = []
    for k in range(n_along - 1):
        for i in range(n_around):
            p0, p1 = k * n_around + i, k * n_around + (i + 1) % n_around
            q0, q1 = p0 + n_around, p1 + n_around
            tris += [[p0, p1, q0], [p1, q1, q0]] if k % 2 == 0 else [[p0, p1, q1], [p0, q1, q0]]
    from heartmodel.geometry.synthetic import rotation_matrix
    rot = rotation_matrix((1.0, 2.0, 0.5), 40.0)
    axis = rot[:, 2]
    wall = TriMesh(pts @ rot.T + [3.0, -4.0, 5.0], np.asarray(tris), np.full(len(tris), WALL, np.int32))
    start = Plane(np.array([3.0, -4.0, 5.0]), -axis)
    end = Plane(np.array([3.0, -4.0, 5.0]) + length * axis, axis)
    return cap_loops(wall, {"mitral": start, "aortic": end}, max_edge_mm=edge)


def test_pytetwild_route_keeps_tags_and_planar_caps():
    """The fallback mesher moves the boundary: tags are transferred, caps re-projected, deviation measured."""
    model = capped_cylinder()
    from heartmodel.geometry.planes import cap_planarity
    from heartmodel.geometry.quality import is_closed_manifold
    assert is_closed_manifold(model.points, model.triangles)[0]
    tm = tetrahedralize(model, TetmeshParams(edge_mm=1.5, backend="pytetwild"))
    assert set(np.unique(tm.face_ids)) == {WALL, MITRAL, AORTIC}
    assert (signed_tet_volumes(tm.points, tm.tets) > 0).all()
    dev = tm.info["boundary_deviation_mm"]
    assert dev["max"] <= 0.5 and dev["mean"] < 0.1
    for fid in (MITRAL, AORTIC):
        assert cap_planarity(tm.points[np.unique(tm.faces[tm.face_ids == fid])]) < 1e-6
    volume = signed_tet_volumes(tm.points, tm.tets).sum()
    assert volume == pytest.approx(np.pi * 36.0 * 14.0, rel=0.03)


@pytest.mark.skipif(not gmsh_available(), reason="gmsh not installed")
def test_gmsh_route_keeps_the_surface_exactly():
    model = capped_cylinder()
    tm = tetrahedralize(model, TetmeshParams(edge_mm=1.5, backend="gmsh"))
    assert np.array_equal(tm.points[:len(model.points)], model.points)
    assert tm.info["boundary_deviation_mm"]["max"] == 0.0
    assert len(tm.faces) == len(model.triangles)


@pytest.mark.skipif(not gmsh_available(), reason="gmsh not installed")
def test_netgen_pass_frees_a_sliver_the_default_optimiser_keeps():
    # The remeshed surface of a coarse CT phantom's model (v6 networks' labels, the Slurm test's
    # 3 mm tets): two default gmsh passes leave a sliver between two interior nodes (4.35 deg).
    from heartmodel.errors import StageError
    from heartmodel.geometry.meshutil import from_polydata
    from heartmodel.geometry.quality import dihedral_angles
    from heartmodel.vtkio import read_mesh

    model = from_polydata(read_mesh(DATA / "sliver_surface_3mm.vtp"))
    with pytest.raises(StageError, match="dihedral angle"):
        tetrahedralize(model, TetmeshParams(edge_mm=3.0, backend="gmsh", optimizers=("default", "default")))
    tm = tetrahedralize(model, TetmeshParams(edge_mm=3.0, backend="gmsh"))
    assert dihedral_angles(tm.points, tm.tets).min() >= 5.0
    assert (signed_tet_volumes(tm.points, tm.tets) > 0).all()
    assert np.array_equal(tm.points[:len(model.points)], model.points)  # the surface kept exactly
    assert len(tm.faces) == len(model.triangles)
    assert np.array_equal(np.sort(tm.face_ids), np.sort(model.face_ids))


@pytest.mark.skipif(not gmsh_available(), reason="gmsh not installed")
def test_a_self_intersecting_surface_is_a_gmsh_failure_not_an_empty_mesh():
    # The remeshed surface of a predicted CT reference (motion benchmark seed 45, c02) touches
    # itself at one point: HXT fails and TetGen (algorithm 1) prints a PLC error and returns no
    # tets, which must count as a failure (`backend: auto` then falls back to pytetwild), not
    # reach the sliver repair as an empty mesh.
    from heartmodel.errors import StageError
    from heartmodel.geometry.meshutil import from_polydata
    from heartmodel.vtkio import read_mesh

    model = from_polydata(read_mesh(DATA / "self_intersecting_surface.vtp"))
    with pytest.raises(StageError, match="algorithm 1: no tetrahedra"):
        tetrahedralize(model, TetmeshParams(backend="gmsh"))


@pytest.mark.skipif(not gmsh_available(), reason="gmsh not installed")
@pytest.mark.parametrize("labels", [
    # that case from its label map (the benchmark's cleaned reference): a one-voxel slit between
    # LV and LA next to the Ao made the remeshed wall cross itself; cleanup now fills it
    "junction_slit_labels.nii.gz",
    # seed 43 c05 frame 4: a 0.06 mm mitral rim edge left a 3.35 deg sliver; remesh collapses it
    "short_rim_edge_labels.nii.gz",
])
def test_predicted_label_maps_that_had_no_tet_mesh_now_mesh_with_gmsh(labels):
    import SimpleITK as sitk

    from heartmodel.geometry.quality import dihedral_angles

    params = GeometryParams()
    params.tetmesh.backend = "gmsh"  # no fallback: gmsh itself must mesh it
    tets = build_model(sitk.ReadImage(str(DATA / labels)), params).tets
    assert (signed_tet_volumes(tets.points, tets.tets) > 0).all()
    assert dihedral_angles(tets.points, tets.tets).min() >= params.tetmesh.min_dihedral_deg


@pytest.mark.skipif(not gmsh_available(), reason="gmsh not installed")
def test_gmsh_mesh_does_not_depend_on_the_thread_count():
    # A cluster job and a laptop run give a rule different thread counts: same model.
    model = capped_cylinder(radius=9.0, length=24.0)
    one, two = (tetrahedralize(model, TetmeshParams(edge_mm=1.2, backend="gmsh"), threads=t) for t in (1, 2))
    assert np.array_equal(one.points, two.points) and np.array_equal(one.tets, two.tets)


def test_tet_mesh_keeps_the_trimmed_models_extent(built):
    """register_frames crops its fields to the trimmed model's bounding box (upstream of remesh and
    tetmesh, so their settings do not re-register the frames): that is the tet mesh's box too."""
    from heartmodel.motion.registration import crop_to_heart

    _, _, res = built
    lo, hi = res.trimmed.points.min(axis=0), res.trimmed.points.max(axis=0)
    np.testing.assert_allclose(res.tets.points.min(axis=0), lo, atol=0.5)
    np.testing.assert_allclose(res.tets.points.max(axis=0), hi, atol=0.5)
    grid = res.cleaned

    def index_box(points):
        (crop,) = crop_to_heart([grid], [grid], 15.0, points)
        first = np.asarray(grid.TransformPhysicalPointToIndex(crop.GetOrigin()))
        return first, first + np.asarray(crop.GetSize())

    (mesh_lo, mesh_hi), (model_lo, model_hi) = index_box(res.tets.points), index_box(res.trimmed.points)
    # the same crop as by the mesh nodes, to a voxel (the margin covers the mesh many times over)
    assert np.abs(model_lo - mesh_lo).max() <= 1 and np.abs(model_hi - mesh_hi).max() <= 1


def test_a_sliver_pinned_at_a_cap_rim_is_peeled():
    """A flat tet whose nodes all lie on the boundary, three of them on a cap's rim, cannot be
    repaired by moving nodes: it is removed and the face it covered becomes cap (its three nodes
    lie on the cap plane)."""
    from heartmodel.geometry.quality import dihedral_angles
    from heartmodel.geometry.tetmesh import boundary_faces, peel_boundary_slivers

    points = np.array([[0, 0, -10.0], [0, 0, 0], [10, 0, 0], [0, 10, 0], [3, 3, 0.2]])   # node 4: wall
    tets = np.array([[0, 1, 3, 2], [1, 2, 3, 4]])
    faces, _ = boundary_faces(tets)
    face_ids = np.where(np.isin(faces, 4).any(axis=1), 1, 3)
    assert dihedral_angles(points, tets[1:]).min() < 5.0
    kept, faces, face_ids, removed = peel_boundary_slivers(points, tets, faces, face_ids, 5.0)
    assert removed == 1 and kept.tolist() == [[0, 1, 3, 2]]
    assert len(faces) == 4 and (face_ids == 3).all()
