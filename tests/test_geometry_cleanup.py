"""Cleanup: LV/LA/Ao only, largest components, physical-ball morphology, LA/Ao separation, grid."""

import numpy as np
import pytest
import SimpleITK as sitk
from scipy import ndimage as ndi

from heartmodel.errors import StageError
from heartmodel.geometry.cleanup import (CleanupParams, cleanup_label_map, dilate, fill_crevices, isotropic_grid,
                                         separate_touching, structure_volume_ml, touches)
from heartmodel.geometry.reference import choose_reference, lv_volumes_ml
from heartmodel.geometry.synthetic import rotation_matrix, synthetic_label_map, voxel_centres
from heartmodel.labels import AO, LA, LV


@pytest.fixture(scope="module")
def labels():
    image, heart = synthetic_label_map(spacing=(1.1, 1.4, 2.2), rotation_deg=30.0)
    return image, heart


@pytest.fixture(scope="module")
def cleaned(labels):
    return cleanup_label_map(labels[0], CleanupParams())


def test_only_three_labels_on_isotropic_grid_with_same_direction(labels, cleaned):
    image, _ = labels
    assert set(np.unique(sitk.GetArrayViewFromImage(cleaned))) == {0, LV, LA, AO}
    assert np.allclose(cleaned.GetSpacing(), 1.2)
    assert np.allclose(cleaned.GetDirection(), image.GetDirection())
    # same physical box: the outer corners agree to within one output voxel

    def corners(img):
        size = np.asarray(img.GetSize()) - 1
        return np.array([img.TransformContinuousIndexToPhysicalPoint(c.tolist())
                         for c in (np.full(3, -0.5), size + 0.5)])
    assert np.abs(corners(image) - corners(cleaned)).max() <= 1.2 * np.sqrt(3)


def test_structures_keep_their_volume_and_place(labels, cleaned):
    image, heart = labels
    # the LV is an ellipsoid of 24 x 22 x 40 mm semi-axes
    true_ml = 4 / 3 * np.pi * 24 * 22 * 40 / 1000
    assert structure_volume_ml(cleaned, LV) == pytest.approx(true_ml, rel=0.04)
    # labelled voxels lie inside the true shape (physical placement on an oblique grid)
    pts = voxel_centres(cleaned)[sitk.GetArrayViewFromImage(cleaned) == LV]
    assert np.mean(heart.lv(pts) < 1.0) > 0.99


def test_la_and_ao_are_separated(cleaned):
    arr = sitk.GetArrayViewFromImage(cleaned)
    la, ao = arr == LA, arr == AO
    assert not touches(la, ao)
    assert touches(arr == LV, la) and touches(arr == LV, ao)
    from scipy import ndimage as ndi
    gap = ndi.distance_transform_edt(~la, sampling=1.2)[ao].min()
    assert gap >= 2.4 - 1e-6


def test_missing_structure_is_named(labels):
    arr = sitk.GetArrayFromImage(labels[0])
    arr[arr == AO] = 0
    bad = sitk.GetImageFromArray(arr)
    bad.CopyInformation(labels[0])
    with pytest.raises(StageError, match="Ao"):
        cleanup_label_map(bad)


def test_largest_component_hole_filling_and_spur_removal(labels):
    image, heart = labels
    arr = sitk.GetArrayFromImage(image)
    pts = voxel_centres(image)
    centre = np.asarray(heart.centre)
    arr[np.linalg.norm(pts - centre, axis=-1) < 2.0] = 0            # a small hole inside the LV
    far = centre + heart.orientation @ np.array([0.0, -40.0, -30.0])
    arr[np.linalg.norm(pts - far, axis=-1) < 5.0] = LV              # a separate LV blob
    out = sitk.GetImageFromArray(arr)
    out.CopyInformation(image)
    cleaned = cleanup_label_map(out)
    got = sitk.GetArrayViewFromImage(cleaned) == LV
    grid_pts = voxel_centres(cleaned)
    assert got[np.linalg.norm(grid_pts - centre, axis=-1) < 1.0].all()      # hole closed
    assert not got[np.linalg.norm(grid_pts - far, axis=-1) < 4.0].any()     # blob dropped


def test_ball_is_physical_on_anisotropic_grid():
    sampling = (2.0, 0.5, 1.0)  # numpy axes z, y, x
    mask = np.zeros((21, 81, 41), bool)
    mask[10, 40, 20] = True
    ball = dilate(mask, sampling, 6.0)
    idx = np.argwhere(ball)
    extent_mm = (idx.max(axis=0) - idx.min(axis=0)) * np.asarray(sampling)
    assert np.allclose(extent_mm, 12.0, atol=1e-9)  # a 6 mm ball along every axis


def test_separate_touching_leaves_gap():
    a = np.zeros((20, 20, 40), bool)
    b = np.zeros_like(a)
    a[5:15, 5:15, 5:20] = True
    b[5:15, 5:15, 20:35] = True
    a2, b2 = separate_touching(a, b, 1.0, 3.0)
    assert not touches(a2, b2)
    za = np.flatnonzero(a2.any(axis=(0, 1))).max()
    zb = np.flatnonzero(b2.any(axis=(0, 1))).min()
    assert zb - za >= 3


def test_isotropic_grid_keeps_direction_and_box():
    image = sitk.Image([30, 20, 10], sitk.sitkUInt8)
    image.SetSpacing([0.7, 1.1, 3.0])
    image.SetDirection(rotation_matrix((1, 2, 3), 40).ravel().tolist())
    image.SetOrigin([5.0, -2.0, 9.0])
    grid = isotropic_grid(image, 1.2)
    assert grid.GetSize() == (18, 19, 25)
    corner = np.asarray(image.TransformContinuousIndexToPhysicalPoint([-0.5] * 3))
    assert np.allclose(grid.TransformContinuousIndexToPhysicalPoint([-0.5] * 3), corner)


def test_reference_choice(labels, cleaned):
    small = sitk.BinaryErode(cleaned == LV, [2, 2, 2])
    other = sitk.Cast(sitk.Mask(cleaned, sitk.Cast(sitk.Or(small, cleaned != LV), sitk.sitkUInt8)), cleaned.GetPixelID())
    vols = lv_volumes_ml({"00": other, "01": cleaned})
    assert vols["01"] > vols["00"]
    assert choose_reference(vols)["frame"] == "01"
    assert choose_reference(vols, "0")["frame"] == "00"
    assert choose_reference(vols, "0")["how"] == "configured"
    with pytest.raises(StageError):
        choose_reference(vols, "7")


def test_a_slit_at_the_junction_is_filled_even_next_to_the_third_structure():
    # As in a predicted CT (seed 45 c02 of the motion benchmark): a one-voxel slit between LV and
    # LA that runs up to within 2 x separation of the Ao. Left open, the two sides of its smoothed
    # surface crossed after remeshing and no tet mesher could fill the model.
    spacing, separation = 1.2, 2.4
    lv, la, ao = (np.zeros((30, 40, 40), bool) for _ in range(3))
    lv[5:25, 5:25, 5:20] = True
    la[5:25, 5:25, 21:35] = True    # slit at x = 20
    ao[5:25, 26:36, 12:20] = True   # a one-voxel gap to the LV at y = 25, 3.4 mm from the LA
    out = fill_crevices({"LV": lv, "LA": la, "Ao": ao}, spacing, 4.0, separation)
    union = out["LV"] | out["LA"] | out["Ao"]
    # the LV/LA slit right up to the Ao, the LV/Ao gap right up to the LA (corners at the blocks'
    # faces are the slits' mouths, which no closing fills)
    assert union[6:24, 6:24, 20].all()
    assert union[6:24, 25, 12:19].all()
    la_to_ao = ndi.distance_transform_edt(~out["Ao"], sampling=(spacing,) * 3)[out["LA"]].min()
    assert la_to_ao >= separation        # the vessels stay apart
    for name, mask in (("LV", lv), ("LA", la), ("Ao", ao)):
        assert (out[name] >= mask).all()  # filling only adds
