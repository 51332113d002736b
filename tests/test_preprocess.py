"""Stage 1: geometry is kept exactly; the network input has the documented range and grid."""

import numpy as np
import pytest
import SimpleITK as sitk

from heartmodel.cohort import FrameSource
from heartmodel.errors import InputError
from heartmodel.preprocess import (PreprocessParams, check_same_grid, heart_cube_normaliser, load_frame,
                                   network_grid, network_input, normalise_intensity, thick_slice_warning,
                                   to_frame_grid)
from imaging import oblique_image, write_dicom_series


def sample(image, point):
    """Value of the voxel that contains physical `point`."""
    return image[image.TransformPhysicalPointToIndex(point)]


@pytest.mark.parametrize("suffix", [".nii.gz", ".mha", ".nrrd", "dicom"])
def test_written_frame_overlays_input(tmp_path, suffix):
    original = oblique_image(size=(30, 24, 14), low=-900, high=900)
    original = sitk.Cast(original, sitk.sitkInt16)
    path = tmp_path / ("in" if suffix == "dicom" else f"in{suffix}")
    if suffix == "dicom":
        write_dicom_series(original, path)
    else:
        sitk.WriteImage(original, str(path))
    frame = load_frame(FrameSource(str(path)))
    out = tmp_path / "frame00.nii.gz"
    sitk.WriteImage(frame, str(out))
    written = sitk.ReadImage(str(out))
    rng = np.random.default_rng(1)
    for _ in range(50):
        idx = [int(rng.integers(0, s)) for s in original.GetSize()]
        point = original.TransformIndexToPhysicalPoint(idx)
        assert sample(written, point) == pytest.approx(original[idx], abs=1e-3)
    np.testing.assert_allclose(written.GetDirection(), original.GetDirection(), atol=1e-5)
    assert not np.allclose(written.GetDirection(), np.eye(3).ravel())   # the test image is oblique


def test_4d_frame_extraction_keeps_geometry(tmp_path):
    frames = [oblique_image(size=(10, 9, 8), seed=s) for s in range(3)]
    four_d = sitk.JoinSeries(frames)
    path = tmp_path / "cine.nii.gz"
    sitk.WriteImage(four_d, str(path))
    frame = load_frame(FrameSource(str(path), 2))
    np.testing.assert_allclose(sitk.GetArrayFromImage(frame), sitk.GetArrayFromImage(frames[2]), atol=1e-3)
    np.testing.assert_allclose(frame.GetOrigin(), frames[2].GetOrigin(), atol=1e-4)
    np.testing.assert_allclose(frame.GetDirection(), frames[2].GetDirection(), atol=1e-5)


def test_network_input_range_and_grid():
    frame = oblique_image(size=(40, 30, 16), spacing=(0.7, 0.9, 2.2), low=-1500, high=2000)
    params = PreprocessParams(network_size=64)
    net = network_input(frame, "CT", params)
    array = sitk.GetArrayFromImage(net)
    assert net.GetSize() == (64, 64, 64)
    assert array.min() >= -1.0 and array.max() <= 1.0
    assert array.max() == pytest.approx(1.0) and array.min() == pytest.approx(-1.0)
    extent = np.array(frame.GetSize()) * np.array(frame.GetSpacing())
    np.testing.assert_allclose(net.GetSpacing(), [extent.max() / 64] * 3)
    np.testing.assert_allclose(net.GetDirection(), frame.GetDirection())
    # same physical centre
    centre = lambda im: np.array(im.TransformContinuousIndexToPhysicalPoint([(s - 1) / 2 for s in im.GetSize()]))
    np.testing.assert_allclose(centre(net), centre(frame), atol=1e-6)


def test_network_grid_maps_back_exactly():
    """A label volume on the network grid resampled back lands on the frame's voxels."""
    frame = oblique_image(size=(30, 20, 12), spacing=(1.0, 1.0, 2.0))
    grid = network_grid(frame, 48)
    # label = 1 on the half-space x_phys > centre x, drawn on the network grid
    idx = np.stack(np.meshgrid(*[np.arange(48)] * 3, indexing="ij"), -1).reshape(-1, 3)
    pts = np.asarray(grid.GetOrigin()) + (np.asarray(grid.GetDirection()).reshape(3, 3) @ (idx * grid.GetSpacing()[0]).T).T
    cx = np.asarray(frame.TransformContinuousIndexToPhysicalPoint([14.5, 9.5, 5.5]))[0]
    labels = (pts[:, 0] > cx).reshape(48, 48, 48).transpose(2, 1, 0).astype(np.uint8)
    label_img = sitk.GetImageFromArray(labels)
    label_img.CopyInformation(grid)
    back = to_frame_grid(label_img, frame)
    assert back.GetSize() == frame.GetSize() and back.GetOrigin() == frame.GetOrigin()
    fidx = np.stack(np.meshgrid(*[np.arange(s) for s in frame.GetSize()], indexing="ij"), -1).reshape(-1, 3)
    fpts = np.array([frame.TransformIndexToPhysicalPoint(i.tolist()) for i in fidx])
    expected = fpts[:, 0] > cx
    got = np.array([back[i.tolist()] for i in fidx]).astype(bool)
    # only voxels within one network voxel of the boundary may differ
    near = np.abs(fpts[:, 0] - cx) < grid.GetSpacing()[0]
    assert np.all(got[~near] == expected[~near])


def test_mr_normalisation_uses_percentiles():
    rng = np.random.default_rng(0)
    array = rng.gamma(2.0, 100.0, size=(20, 20, 20))
    out = normalise_intensity(array, "MR", mr_percentiles=(20, 99))
    lo, hi = np.percentile(array, [20, 99])
    assert out.min() == pytest.approx(-1) and out.max() == pytest.approx(1)
    assert np.mean(out == -1) == pytest.approx(0.2, abs=0.01)
    mid = (lo + hi) / 2
    assert normalise_intensity(np.array([lo, mid, hi, array.max()]), "CT").shape == (4,)
    assert out[np.unravel_index(np.argmin(np.abs(array - mid)), array.shape)] == pytest.approx(0, abs=0.01)


def _wide_mr_field():
    """An oblique, anisotropic MR-like frame: a small bright blood pool (1000) in dark myocardium
    (300), the wide rest of the field dark (0) but for a shell of bright fat (600, 4 % of the
    voxels) far from it, and a cube round the heart."""
    frame = oblique_image(size=(96, 96, 60), spacing=(1.0, 1.0, 1.6))
    z, y, x = np.indices((60, 96, 96))
    r = np.sqrt((x - 48) ** 2 + (y - 48) ** 2 + ((z - 30) * 1.6) ** 2)
    array = np.where(r < 5, 1000.0, np.where(r < 9, 300.0, 0.0)).astype(np.float32)
    array[(r > 30) & (r < 33)] = 600.0
    image = sitk.GetImageFromArray(array)
    image.CopyInformation(frame)
    cube = sitk.Image([16] * 3, sitk.sitkFloat32)
    cube.SetSpacing([1.5] * 3)
    cube.SetDirection(frame.GetDirection())
    centre = np.asarray(frame.TransformContinuousIndexToPhysicalPoint([48.0, 48.0, 30.0]))
    cube.SetOrigin((centre - np.asarray(frame.GetDirection()).reshape(3, 3) @ np.full(3, 1.5 * 7.5)).tolist())
    return image, cube, frame.TransformContinuousIndexToPhysicalPoint([79.5, 48.0, 30.0])   # in the fat


def test_mr_percentiles_over_the_heart_cube_keep_a_small_blood_pool_apart_from_the_fat():
    frame, cube, fat_point = _wide_mr_field()
    params = PreprocessParams(network_size=64)
    blood = frame.TransformContinuousIndexToPhysicalPoint([48.0, 48.0, 30.0])
    whole = network_input(frame, "MR", params)
    assert sample(whole, blood) == pytest.approx(1.0) and sample(whole, fat_point) == pytest.approx(1.0)  # one value
    over_cube = network_input(frame, "MR", params, heart_cube=cube)
    assert sample(over_cube, blood) == pytest.approx(1.0)
    assert sample(over_cube, fat_point) < 0.5                    # the fat is no longer as bright as the blood
    assert over_cube.GetSize() == whole.GetSize() and over_cube.GetOrigin() == whole.GetOrigin()
    ct = network_input(frame, "CT", params, heart_cube=cube)   # CT: a fixed HU window, no percentiles
    np.testing.assert_array_equal(sitk.GetArrayFromImage(ct), sitk.GetArrayFromImage(network_input(frame, "CT", params)))


def test_the_heart_cube_normaliser_applies_to_mr_only_and_reads_the_frame_when_asked(tmp_path):
    frame, cube, _ = _wide_mr_field()
    over_cube = PreprocessParams(network_size=64)            # the default: heart_cube
    assert heart_cube_normaliser(frame, "CT", over_cube) is None
    assert heart_cube_normaliser(frame, "MR", PreprocessParams(network_size=64, mr_percentiles_over="image")) is None
    path = tmp_path / "frame.nii.gz"
    normalise = heart_cube_normaliser(path, "MR", over_cube)   # not read yet: the file does not exist
    sitk.WriteImage(frame, str(path))
    np.testing.assert_allclose(sitk.GetArrayFromImage(normalise(cube)), sitk.GetArrayFromImage(   # NIfTI's
        network_input(frame, "MR", over_cube, heart_cube=cube)), atol=1e-5)                      # float32 header
    with pytest.raises(InputError, match="mr_percentiles_over must be"):
        heart_cube_normaliser(frame, "MR", PreprocessParams(mr_percentiles_over="heart"))


def test_ct_normalisation_window():
    out = normalise_intensity(np.array([-2000, -750, 0, 375, 750, 3000]), "CT")
    np.testing.assert_allclose(out, [-1, -1, 0, 0.5, 1, 1])


@pytest.mark.parametrize("size,spacing,message", [
    ((20, 20, 1), (1, 1, 1), "too thin"),
    ((20, 20, 20), (1, 1, 50), "spacing"),
])
def test_bad_volumes_are_refused(tmp_path, size, spacing, message):
    img = oblique_image(size=size, spacing=spacing)
    path = tmp_path / "x.nii.gz"
    sitk.WriteImage(img, str(path))
    with pytest.raises(InputError, match=message):
        load_frame(FrameSource(str(path)))


def test_non_finite_values_are_refused(tmp_path):
    img = oblique_image(size=(10, 10, 10))
    img[3, 3, 3] = float("nan")
    path = tmp_path / "nan.mha"
    sitk.WriteImage(img, str(path))
    with pytest.raises(InputError, match="NaN"):
        load_frame(FrameSource(str(path)))


def test_frames_on_different_grids_are_refused():
    a = oblique_image(size=(10, 10, 10))
    b = oblique_image(size=(10, 10, 11))
    with pytest.raises(InputError, match="differs from frame 00"):
        check_same_grid(b, a, "frame 01")


@pytest.mark.parametrize("outside, expected", [("replicate", 0.5), ("constant", -1.0)])
def test_network_grid_beyond_the_scan_repeats_its_edge_or_is_minus_one(outside, expected):
    # A thin oblique slab: most of the network cube lies beyond it. Its edge voxels are 375 HU
    # (0.5 after normalisation), its inside random.
    frame = oblique_image(size=(30, 26, 8), spacing=(1.0, 1.2, 2.5), low=-1000, high=1000)
    array = sitk.GetArrayFromImage(frame)
    inside = array[1:-1, 1:-1, 1:-1].copy()
    array[:] = 375.0
    array[1:-1, 1:-1, 1:-1] = inside
    edged = sitk.GetImageFromArray(array)
    edged.CopyInformation(frame)
    net = network_input(edged, "CT", PreprocessParams(network_size=48, outside_fov=outside))
    values = sitk.GetArrayFromImage(net).ravel()
    # network voxels whose centre lies beyond the scan (more than half a voxel outside)
    points = np.array([net.TransformIndexToPhysicalPoint((int(i), int(j), int(k)))
                       for k in range(0, 48, 3) for j in range(0, 48, 3) for i in range(0, 48, 3)])
    index = np.array([edged.TransformPhysicalPointToContinuousIndex(p.tolist()) for p in points])
    beyond = np.any((index < -0.5) | (index > np.array(edged.GetSize()) - 0.5), axis=1)
    sampled = values.reshape(48, 48, 48)[::3, ::3, ::3].ravel()
    assert beyond.mean() > 0.3
    assert np.allclose(sampled[beyond], expected)


def test_unknown_outside_fov_mode_is_refused():
    with pytest.raises(InputError, match="outside_fov"):
        network_input(oblique_image(), "CT", PreprocessParams(network_size=16, outside_fov="mirror"))


def test_index_points_are_itks_physical_points_on_an_oblique_anisotropic_grid():
    from heartmodel.imageio import index_points

    image = oblique_image(size=(30, 24, 14), low=0, high=1)
    index_zyx = np.array([[0, 0, 0], [13, 23, 29], [5, 7, 11]])
    expected = [image.TransformIndexToPhysicalPoint([int(i) for i in idx[::-1]]) for idx in index_zyx]
    np.testing.assert_allclose(index_points(image, index_zyx), expected, atol=1e-9)
    assert not np.allclose(np.asarray(image.GetDirection()), np.eye(3).ravel())   # oblique for real
    assert len(set(image.GetSpacing())) > 1                                       # anisotropic


def test_thick_slices_are_warned_about_whichever_axis_is_long():
    for spacing in [(1.4, 1.4, 8.0), (8.0, 1.4, 1.4)]:
        image = oblique_image(size=(12, 10, 6), spacing=spacing)
        warning = thick_slice_warning(image)
        assert warning and "8.0 mm" in warning and "thick_slice_warning_mm" in warning
    assert thick_slice_warning(oblique_image(size=(12, 10, 6), spacing=(0.8, 0.8, 5.0))) is None  # CT 5 mm: measured fine
    assert thick_slice_warning(oblique_image(size=(12, 10, 6), spacing=(1.4, 1.4, 8.0)),
                               PreprocessParams(thick_slice_warning_mm=10.0)) is None
