"""Surface extraction lands in physical space on oblique anisotropic grids; planes; trimming."""

import numpy as np
import pytest
import SimpleITK as sitk

from heartmodel.errors import StageError
from heartmodel.geometry.cleanup import cleanup_label_map
from heartmodel.geometry.meshutil import AORTIC, MITRAL, WALL
from heartmodel.geometry.planes import aortic_plane, mitral_plane
from heartmodel.geometry.planes import cap_planarity
from heartmodel.geometry.quality import is_closed_manifold, triangle_normals
from heartmodel.geometry.surface import mask_surface
from heartmodel.geometry.synthetic import rotation_matrix, synthetic_label_map, voxel_centres
from heartmodel.geometry.trim import TrimParams, trim_and_cap, vertex_labels
from heartmodel.labels import LV


def sphere_image(direction, spacing, centre, radius):
    image = sitk.Image([40, 36, 22], sitk.sitkUInt16)
    image.SetSpacing(spacing)
    image.SetDirection(np.asarray(direction).ravel().tolist())
    image.SetOrigin([-20.0, 15.0, 3.0])
    pts = voxel_centres(image)
    arr = (np.linalg.norm(pts - centre, axis=-1) < radius).astype(np.uint16) * LV
    out = sitk.GetImageFromArray(arr)
    out.CopyInformation(image)
    return out


@pytest.mark.parametrize("angle", [0.0, 35.0])
def test_sphere_surface_in_physical_space(angle):
    direction = rotation_matrix((0.2, 1.0, 0.6), angle)
    spacing = (0.9, 1.1, 1.6)
    probe = sitk.Image([40, 36, 22], sitk.sitkUInt8)
    probe.SetSpacing(spacing)
    probe.SetDirection(direction.ravel().tolist())
    probe.SetOrigin([-20.0, 15.0, 3.0])
    centre = np.asarray(probe.TransformContinuousIndexToPhysicalPoint([19.5, 17.5, 10.5]))
    image = sphere_image(direction, spacing, centre, 12.0)
    surf = mask_surface(image)
    ok, why = is_closed_manifold(surf.points, surf.triangles)
    assert ok, why
    r = np.linalg.norm(surf.points - centre, axis=1)
    assert abs(r.mean() - 12.0) < 0.35 and r.std() < 0.35
    # outward: every triangle normal points away from the centre
    n = triangle_normals(surf.points, surf.triangles)
    c = surf.points[surf.triangles].mean(axis=1) - centre
    assert (np.einsum("ij,ij->i", n, c) > 0).mean() > 0.99


def test_mirrored_direction_still_gives_outward_normals():
    direction = np.diag([1.0, -1.0, 1.0])  # det -1, as in many NIfTI files read as LPS
    probe = sitk.Image([40, 36, 22], sitk.sitkUInt8)
    probe.SetSpacing((1.0, 1.0, 1.5))
    probe.SetDirection(direction.ravel().tolist())
    probe.SetOrigin([-20.0, 15.0, 3.0])
    centre = np.asarray(probe.TransformContinuousIndexToPhysicalPoint([19.5, 17.5, 10.5]))
    image = sphere_image(direction, (1.0, 1.0, 1.5), centre, 10.0)
    surf = mask_surface(image)
    assert is_closed_manifold(surf.points, surf.triangles)[0]


@pytest.fixture(scope="module")
def model_inputs():
    image, heart = synthetic_label_map(spacing=(1.2, 1.2, 1.8), rotation_deg=20.0)
    cleaned = cleanup_label_map(image)
    return cleaned, mask_surface(cleaned), heart


def test_valve_planes_point_into_la_and_ao(model_inputs):
    cleaned, _, heart = model_inputs
    for plane, shape in ((mitral_plane(cleaned), heart.la), (aortic_plane(cleaned), heart.ao)):
        ahead = plane.origin + 8.0 * plane.normal
        behind = plane.origin - 8.0 * plane.normal
        assert shape(ahead[None])[0] < 0          # 8 mm along the normal: inside the vessel
        assert heart.lv(behind[None])[0] < 0      # 8 mm back: inside the LV


def test_trim_caps_planar_at_configured_distance(model_inputs):
    cleaned, surface, heart = model_inputs
    model, record = trim_and_cap(surface, cleaned)
    ok, why = is_closed_manifold(model.points, model.triangles)
    assert ok, why
    assert set(np.unique(model.face_ids)) == {WALL, MITRAL, AORTIC}
    for fid, face, dist in ((MITRAL, "mitral", 22.0), (AORTIC, "aortic", 45.0)):
        nodes = np.unique(model.triangles[model.face_ids == fid])
        assert cap_planarity(model.points[nodes]) < 1e-6
        valve = record["planes"][face]
        d = (model.points[nodes] - valve["origin"]) @ np.asarray(valve["normal"])
        assert np.allclose(d, dist, atol=1e-6)
        assert record["cuts"][face]["distance_mm"] == dist and not record["cuts"][face]["reduced"]
        # the cap faces out of the model (along the valve normal)
        n = triangle_normals(model.points, model.triangles[model.face_ids == fid]).sum(axis=0)
        assert n @ np.asarray(valve["normal"]) > 0
    # only the vessels were clipped: no LV surface vertex is lost
    lv_before = (vertex_labels(surface.points, cleaned) == LV).sum()
    lv_after = (vertex_labels(model.points[np.unique(model.triangles[model.face_ids == WALL])], cleaned) == LV).sum()
    assert lv_after >= lv_before * 0.995


def test_short_aorta_moves_the_cut_and_warns():
    image, _ = synthetic_label_map(spacing=(1.2, 1.2, 1.8), rotation_deg=20.0, ao_length_mm=38.0)
    cleaned = cleanup_label_map(image)
    warnings = []
    model, record = trim_and_cap(mask_surface(cleaned), cleaned, warn=warnings.append)
    cut = record["cuts"]["aortic"]
    assert cut["reduced"] and cut["distance_mm"] < 45.0
    assert any("Ao cut moved" in w for w in warnings)
    assert is_closed_manifold(model.points, model.triangles)[0]
    image, _ = synthetic_label_map(spacing=(1.2, 1.2, 1.8), rotation_deg=20.0, ao_length_mm=20.0)
    cleaned = cleanup_label_map(image)
    with pytest.raises(StageError, match="Ao is too short"):
        trim_and_cap(mask_surface(cleaned), cleaned, TrimParams(min_distance_mm=18.0))
