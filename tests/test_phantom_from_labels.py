"""Scans rendered from a label map (phantom.from_labels): the evaluation generator of the model card."""

import numpy as np
import pytest
import SimpleITK as sitk

from heartmodel import labels as L
from heartmodel.modality import ModalityParams, detect_modality
from heartmodel.phantom.from_labels import LabelRenderParams, grid_overrides, render_label_map
from heartmodel.segmentation.toy import toy_heart_labels


COARSE = {"spacing_xy_mm": (1.4, 1.8), "spacing_z_mm": (2.0, 2.6)}  # the toy map is on a 2 mm grid


@pytest.fixture(scope="module")
def heart():
    return toy_heart_labels(size=(64, 60, 56), spacing=(2.0, 2.0, 2.0))


def _eroded(labels: sitk.Image, value: int) -> np.ndarray:
    mask = sitk.BinaryErode(sitk.Cast(labels == value, sitk.sitkUInt8), [2, 2, 2])
    return sitk.GetArrayFromImage(mask).astype(bool)


@pytest.mark.parametrize("contrast", ["CT", "MR"])
def test_rendered_scan_is_oblique_anisotropic_and_its_labels_are_the_map_on_its_grid(heart, contrast):
    image, labels = render_label_map(heart, np.random.default_rng(1), LabelRenderParams(contrast=contrast, **COARSE))
    direction = np.asarray(image.GetDirection()).reshape(3, 3)
    assert np.degrees(np.arccos(np.clip(np.abs(np.diag(direction)).min(), -1, 1))) > 1.0  # oblique
    assert image.GetSpacing()[2] != image.GetSpacing()[0]
    assert labels.GetSize() == image.GetSize() and labels.GetDirection() == image.GetDirection()
    same = sitk.Resample(heart, image, sitk.Transform(), sitk.sitkNearestNeighbor, 0, heart.GetPixelID())
    assert np.array_equal(sitk.GetArrayViewFromImage(same), sitk.GetArrayViewFromImage(labels))
    present = set(np.unique(sitk.GetArrayViewFromImage(labels)))
    assert set(L.CLASS_TO_LABEL) <= present


def test_ct_intensities_are_hounsfield_and_mr_is_bright_blood(heart):
    ct, labels = render_label_map(heart, np.random.default_rng(2), LabelRenderParams(contrast="CT", **COARSE))
    hu = sitk.GetArrayFromImage(ct)
    lv, myo = _eroded(labels, L.LV), _eroded(labels, L.LV_MYO)
    assert 220 < hu[lv].mean() < 520 and 40 < hu[myo].mean() < 170
    assert (hu < -600).mean() > 0.05  # lungs
    assert detect_modality(hu, ModalityParams()).modality == "CT"
    mr, labels = render_label_map(heart, np.random.default_rng(2), LabelRenderParams(contrast="MR", **COARSE))
    au = sitk.GetArrayFromImage(mr)
    lv, myo = _eroded(labels, L.LV), _eroded(labels, L.LV_MYO)
    assert au.min() >= 0 and au[lv].mean() > 2.0 * au[myo].mean()
    assert detect_modality(au, ModalityParams()).modality == "MR"


def test_thick_slices_average_across_the_slice_and_keep_the_grid(heart):
    thick = {"spacing_xy_mm": (1.4, 1.8), "spacing_z_mm": (7.0, 8.0), "blur_mm": (0.1, 0.1), "ct_noise_hu": (0.0, 0.0)}
    sampled, labels = render_label_map(heart, np.random.default_rng(3), LabelRenderParams(contrast="CT", **thick))
    profiled, labels_p = render_label_map(heart, np.random.default_rng(3),
                                          LabelRenderParams(contrast="CT", slice_profile_mm=1.0, **thick))
    for a, b in [(sampled, profiled), (labels, labels_p)]:
        assert (a.GetSize(), a.GetOrigin(), a.GetSpacing(), a.GetDirection()) == \
               (b.GetSize(), b.GetOrigin(), b.GetSpacing(), b.GetDirection())
    assert np.array_equal(sitk.GetArrayViewFromImage(labels), sitk.GetArrayViewFromImage(labels_p))
    hu, hu_p = sitk.GetArrayFromImage(sampled), sitk.GetArrayFromImage(profiled)
    # Where the blood pool ends within a slice, that slice mixes blood and wall: values between
    # the two that the slice's centre alone never shows.
    between = lambda a: np.count_nonzero((a > 160) & (a < 230))  # noqa: E731  (wall 70-140, blood 250-500)
    lv = sitk.GetArrayViewFromImage(labels) == L.LV
    assert between(hu_p[lv]) > 3 * between(hu[lv]) + 10
    # Away from any edge a slice is what its centre is.
    inner = _eroded(labels, L.LV)
    assert np.median(np.abs(hu_p[inner] - hu[inner])) < 5.0


def test_grid_overrides_average_only_the_slices_given():
    assert grid_overrides(slice_mm=("6", "10")) == {"spacing_z_mm": (6.0, 10.0), "slice_profile_mm": 1.0}
    assert grid_overrides(margin_mm=(20, 45), inplane_mm=(1.2, 1.8)) == {"margin_mm": (20.0, 45.0),
                                                                        "spacing_xy_mm": (1.2, 1.8)}
    assert grid_overrides() == {}


@pytest.mark.parametrize("direction", [np.diag([1.0, -1.0, 1.0]), np.array([[0, 1, 0], [-1, 0, 0], [0, 0, 1.0]])])
@pytest.mark.parametrize("axis", ["x", "z"])
def test_flip_patient_axes_reverses_one_patient_axis_on_the_same_grid(direction, axis):
    from heartmodel.heart_pose import centre_mm
    from heartmodel.phantom.from_labels import flip_patient_axes
    from heartmodel.segmentation.toy import toy_heart_labels

    label = toy_heart_labels(size=(40, 38, 36), spacing=(3.0, 3.2, 3.5), direction=direction)
    flipped = flip_patient_axes(label, axis)
    for key in ("GetSize", "GetSpacing", "GetOrigin", "GetDirection"):
        assert getattr(flipped, key)() == getattr(label, key)()
    a, b = sitk.GetArrayViewFromImage(label), sitk.GetArrayViewFromImage(flipped)
    assert np.array_equal(np.bincount(a.ravel()), np.bincount(b.ravel()))
    grid_centre = np.asarray(label.TransformContinuousIndexToPhysicalPoint([(n - 1) / 2 for n in label.GetSize()]))
    k = "xyz".index(axis)
    for value in (L.LV, L.RV, L.AO):
        before, after = centre_mm(a == value, label), centre_mm(b == value, flipped)
        # reflected about the grid's centre along that patient axis, the other two kept
        assert after[k] - grid_centre[k] == pytest.approx(grid_centre[k] - before[k], abs=1.0)
        assert np.allclose(np.delete(after, k), np.delete(before, k), atol=1.0)
