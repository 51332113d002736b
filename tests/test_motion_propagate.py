"""Propagation (stage 8b): the reference mesh moved by a field, caps planar, no collapsed tet."""

import re

import numpy as np
import pytest
import SimpleITK as sitk
from scipy.spatial import cKDTree

from heartmodel.errors import StageError
from heartmodel.motion.meshops import planarity_mm
from heartmodel.motion.model import load_mesh_complete, moved_grid, read_points
from heartmodel.motion.propagate import PropagationParams, project_caps, propagate_mesh, sample_field
from heartmodel.motion.synthetic import SyntheticHeart, grid_points, mesh_complete_model, write_mesh_complete
from heartmodel.vtkio import read_mesh, write_mesh


def field_from(grid: sitk.Image, function) -> sitk.Image:
    """Vector image of function(points) (n, 3) sampled at every voxel of `grid`."""
    values = function(grid_points(grid)).reshape(tuple(grid.GetSize()[::-1]) + (3,))
    field = sitk.GetImageFromArray(values.astype(np.float32), isVector=True)
    field.CopyInformation(grid)
    return field


@pytest.fixture(scope="module")
def case(tmp_path_factory):
    h = SyntheticHeart()
    folder = tmp_path_factory.mktemp("mesh")
    model = mesh_complete_model(h, folder / "mesh-complete", edge_mm=4.0)
    grid = h.reference_grid(spacing=1.5)
    return h, model, grid, folder


def test_model_reads_faces_and_ids(case):
    _, model, _, _ = case
    assert set(model.faces) == {"wall", "mitral", "aortic"}
    assert (model.volumes() > 0).all()
    assert model.boundary.sum() < model.n_points            # there are interior nodes
    for name in ("mitral", "aortic"):
        assert planarity_mm(model.points[model.faces[name]]) < 1e-9
    # rim nodes of a cap are wall nodes too
    assert np.intersect1d(model.faces["mitral"], model.faces["wall"]).size > 0


def test_known_motion_is_reproduced(case, tmp_path):
    h, model, grid, _ = case
    t = 0.3
    field = field_from(grid, lambda p: h.displacement(p, t))
    result = propagate_mesh(model, field, PropagationParams())
    truth = model.points + h.displacement(model.points, t)
    # the true motion bends the aortic cap slightly: compare with its projection too
    truth, _ = project_caps(model, truth)
    error = np.linalg.norm(result.points - truth, axis=1)
    assert error.max() < 0.3           # trilinear sampling of a smooth field
    assert result.info["cap_planarity_mm"]["mitral"] < 0.01
    assert result.info["cap_planarity_mm"]["aortic"] < 0.01
    assert result.info["min_volume_ratio"] >= 0.02
    # written mesh: same connectivity and arrays, new points, a displacement array
    path = tmp_path / "frame.vtu"
    write_mesh(moved_grid(model, result.points), path)
    grid_out = read_mesh(path)
    assert grid_out.GetNumberOfCells() == len(model.tets)
    assert grid_out.GetPointData().GetArray("GlobalNodeID") is not None
    assert grid_out.GetCellData().GetArray("GlobalElementID") is not None
    np.testing.assert_allclose(read_points(path, model), result.points)


def test_interior_collapse_is_repaired(case):
    """A sharp bump pushing one interior region through its neighbours inverts tets there;
    relaxing the interior displacement (boundary fixed) removes the inversion."""
    _, model, grid, _ = case
    interior = np.nonzero(~model.boundary)[0]
    depth = cKDTree(model.points[model.boundary]).query(model.points[interior])[0]
    centre = model.points[interior[np.argmax(depth)]]
    assert depth.max() > 6.0

    def bump(p):
        d = np.linalg.norm(p - centre, axis=1)
        return np.outer(6.0 * np.exp(-(d / 2.0) ** 2), [1.0, 0.0, 0.0])

    field = field_from(grid, bump)
    raw = model.points + sample_field(field, model.points)[0]
    assert (model.volumes(raw) <= 0).any()                     # the field does invert tets
    result = propagate_mesh(model, field, PropagationParams())
    assert result.info["collapsed_tets_initial"] > 0
    assert (model.volumes(result.points) >= 0.02 * model.volumes()).all()
    assert result.info["boundary_correction_mm"] <= 0.5


def cap_dome(model, depth_mm, falloff_mm):
    """Displacement bending the mitral cap into a dome towards the LV (centre `depth_mm`, rim 0),
    fading with distance from the cap plane over `falloff_mm`."""
    from heartmodel.motion.meshops import fit_plane
    cap = model.faces["mitral"]
    centre, normal = fit_plane(model.points[cap])
    inward = normal if np.dot(model.points.mean(axis=0) - centre, normal) > 0 else -normal
    radius = np.linalg.norm(model.points[cap] - centre, axis=1).max()

    def dome(p):
        rel = p - centre
        along = rel @ normal
        across2 = np.sum(rel ** 2, axis=1) - along ** 2
        size = depth_mm * np.clip(1 - across2 / radius ** 2, 0, None) * np.exp(-0.5 * (along / falloff_mm) ** 2)
        return size[:, None] * inward[None, :]
    return dome


def test_bent_cap_is_planarised_without_crushing_its_rim(case):
    """Projecting the cap nodes of a smoothly bent opening onto their plane pushes the rim past
    the wall nodes below it; fading the correction over a few node rings does not."""
    _, model, grid, _ = case
    field = field_from(grid, cap_dome(model, depth_mm=9.0, falloff_mm=10.0))
    with pytest.raises(StageError, match="fold.*at the mitral cap rim") as failure:   # rim tets: no repair
        propagate_mesh(model, field, PropagationParams(cap_blend_rings=0))
    assert "the cap planarisation (the field alone keeps every tet" in str(failure.value)
    blended = propagate_mesh(model, field, PropagationParams())
    assert blended.info["collapsed_tets_initial"] == 0
    assert blended.info["cap_planarity_mm"]["mitral"] < 1e-9
    assert (model.volumes(blended.points) >= 0.02 * model.volumes()).all()


def test_a_cap_planarised_past_its_rim_keeps_the_wall_below_it(case):
    """A deep, wide bend (12 mm): the field keeps every tet, the faded planarisation turns slivers
    at the rim inside out; the wall nodes near the cap pushed back under its plane keep them."""
    from heartmodel.motion.propagate import planarise_caps
    _, model, grid, _ = case
    field = field_from(grid, cap_dome(model, depth_mm=12.0, falloff_mm=20.0))
    moved = model.points + sample_field(field, model.points)[0]
    reference = model.volumes()
    assert (model.volumes(moved) / reference).min() > 0.5
    planar, _ = planarise_caps(model, moved, PropagationParams().cap_blend_rings)
    assert (model.volumes(planar) / reference).min() < 0       # the failure is real
    result = propagate_mesh(model, field, PropagationParams())
    assert result.info["nodes_kept_inside_caps"] > 0 and result.info["boundary_correction_mm"] == 0
    assert (model.volumes(result.points) >= 0.4 * reference).all()
    assert result.info["cap_planarity_mm"]["mitral"] < 1e-9
    assert abs(model.volumes(result.points).sum() / model.volumes(planar).sum() - 1) < 0.005


def test_a_bend_of_the_cap_alone_is_undone_at_the_cap(case):
    """A field bending only the cap (sharp fall-off) is best undone at the cap nodes: the
    planarisation keeps whichever leaves the larger smallest tet volume."""
    from heartmodel.motion.propagate import planarise_caps
    _, model, grid, _ = case
    field = field_from(grid, cap_dome(model, depth_mm=6.0, falloff_mm=2.0))
    moved = model.points + sample_field(field, model.points)[0]
    ratio = lambda points: (model.volumes(points) / model.volumes()).min()
    cap_only, _ = planarise_caps(model, moved, 0)
    chosen, planarity = planarise_caps(model, moved, 3)
    assert ratio(chosen) >= ratio(cap_only) > 0.02
    assert planarity["mitral"] < 1e-9


def test_planarisation_fades_over_more_rings_while_a_rim_collapses(case, monkeypatch):
    """Seed 34 c04 of bench_motion_labels (CT, LV EF 64 %): the field kept every tet >= 0.28 of its
    volume, the cap faded over 3 rings crushed 10 mitral-rim tets (-0.08) and keeping the wall
    inside did not help (-0.22); over 6 rings every tet kept >= 0.11. The ladder: twice the rings
    while tets collapse, the first without a collapse, never beyond cap_blend_max_rings."""
    import heartmodel.motion.propagate as propagate
    _, model, _, _ = case
    inverted = model.points.copy()
    tet = model.tets[0]
    inverted[tet[0]] = 2 * inverted[tet[1:]].mean(axis=0) - inverted[tet[0]]   # through its opposite face
    assert (model.volumes(inverted) < 0).any()
    tried = []

    def planarise(model_, points, rings):
        tried.append(rings)
        return (inverted if rings < 6 else points), {}

    monkeypatch.setattr(propagate, "planarise_caps", planarise)
    monkeypatch.setattr(propagate, "keep_inside_caps", lambda model_, planar, rings: (planar, 0))
    points, kept, rings = propagate.planarise_without_collapse(model, model.points, PropagationParams())
    assert tried == [3, 6] and rings == 6 and kept == 0 and np.array_equal(points, model.points)
    tried.clear()
    points, _, rings = propagate.planarise_without_collapse(
        model, model.points, PropagationParams(cap_blend_max_rings=5))
    assert tried == [3] and rings == 3 and np.array_equal(points, inverted)   # no wider fade allowed
    tried.clear()
    points, _, rings = propagate.planarise_without_collapse(
        model, model.points, PropagationParams(cap_blend_rings=0))
    assert tried == [0] and rings == 0 and np.array_equal(points, inverted)   # 0: the cap nodes only
    tried.clear()
    points, _, rings = propagate.planarise_without_collapse(model, inverted, PropagationParams())
    assert tried == [3] and rings == 3      # the field itself folds: no wider fade, the repair's turn


def test_folding_boundary_fails_clearly(case):
    _, model, grid, _ = case
    rng = np.random.default_rng(0)
    noise = rng.normal(0, 6.0, size=tuple(grid.GetSize()[::-1]) + (3,)).astype(np.float32)
    field = sitk.GetImageFromArray(noise, isVector=True)
    field.CopyInformation(grid)
    with pytest.raises(StageError, match="fold|collapsed") as failure:
        propagate_mesh(model, field, PropagationParams(), what="frame 03")
    message = str(failure.value)
    assert message.startswith("frame 03") and "min Jacobian" in message and "LPS (" in message
    assert "the registration field collapses" in message
    assert re.search(r"collapses \d+ tets .*\((\d+ (wall|interior|(mitral|aortic) cap( rim)?)(, )?)+\)", message)


def test_nodes_outside_the_field_fail(case):
    _, model, grid, _ = case
    small = sitk.RegionOfInterest(field_from(grid, lambda p: np.zeros_like(p)), [5, 5, 5], [0, 0, 0])
    with pytest.raises(StageError, match="outside the registration field"):
        propagate_mesh(model, small, PropagationParams())


def test_mixed_orientation_mesh_is_refused(case, tmp_path):
    h, _, _, _ = case
    points, tets, faces = h.tet_mesh(edge_mm=4.0)
    tets = tets.copy()
    tets[0] = tets[0][[1, 0, 2, 3]]
    write_mesh_complete(tmp_path / "mc", points, tets, faces)
    with pytest.raises(StageError, match="orientation"):
        load_mesh_complete(tmp_path / "mc")
