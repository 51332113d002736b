"""Anatomy-aware cleanup: a lost aortic root is recovered from the image's blood pool (or the frame
fails saying what is missing), and a scan without a plausible LV fails as "no heart found"."""

import numpy as np
import pytest
import SimpleITK as sitk
from scipy import ndimage as ndi

from heartmodel.errors import StageError
from heartmodel.geometry.cleanup import CleanupParams, cleanup_label_map, cleanup_with_record, touches
from heartmodel.geometry.heart_check import HeartCheckParams, check_heart
from heartmodel.geometry.planes import aortic_plane, mitral_plane
from heartmodel.geometry.root_recovery import RootRecoveryParams
from heartmodel.geometry.synthetic import synthetic_label_map, voxel_centres
from heartmodel.labels import AO, LA, LV, LV_MYO, RV
from heartmodel.qc.metrics import flags_for
from heartmodel.qc.params import QCParams

GRIDS = {"oblique": dict(spacing=(1.1, 1.4, 2.2), rotation_deg=30.0),
         "thick_slices": dict(spacing=(0.8, 0.8, 3.0), rotation_deg=50.0)}


def contrast_ct(labels: sitk.Image, heart, walls_mm: float = 2.0, seed: int = 0, blood_hu: float = 350.0,
                right_blood_hu: float = 330.0) -> sitk.Image:
    """A contrast-CT-like image of the synthetic heart (HU): blood 350, myocardium 100, tissue 40,
    RV 330, the atrial and aortic walls (100) where LA and Ao meet, noise 15 HU."""
    arr = sitk.GetArrayViewFromImage(labels)
    pts = voxel_centres(labels)
    lv, la, ao = heart.lv(pts), heart.la(pts), heart.ao(pts)
    hu = np.where(heart.union(pts) < 0, blood_hu, np.where(arr == LV_MYO, 100.0, 40.0))
    hu[arr == RV] = right_blood_hu
    hu[(lv > 0) & (np.abs(la - ao) < walls_mm) & (np.minimum(la, ao) < 0)] = 100.0
    hu += np.random.default_rng(seed).normal(0.0, 15.0, hu.shape)
    image = sitk.GetImageFromArray(hu.astype(np.float32))
    image.CopyInformation(labels)
    return image


def lost_root(grid="oblique", relabel=0, dark=False, gap_mm=8.0, walls_mm=2.0):
    """The synthetic heart with the Ao's first `gap_mm` above the LV labelled `relabel` (as the
    networks did on a real CT); `dark`: the image shows tissue there instead of blood."""
    labels, heart = synthetic_label_map(**GRIDS[grid])
    image = contrast_ct(labels, heart, walls_mm)
    arr = sitk.GetArrayFromImage(labels)
    gap = (arr == AO) & (heart.lv(voxel_centres(labels)) < gap_mm)
    arr[gap] = relabel
    if dark:
        pixels = sitk.GetArrayFromImage(image)
        pixels[gap] = 100.0 + np.random.default_rng(1).normal(0.0, 15.0, int(gap.sum()))
        image = sitk.GetImageFromArray(pixels)
        image.CopyInformation(labels)
    broken = sitk.GetImageFromArray(arr)
    broken.CopyInformation(labels)
    return broken, image, labels, heart


def angle_deg(a, b) -> float:
    return float(np.degrees(np.arccos(np.clip(abs(np.dot(a, b)), 0.0, 1.0))))


@pytest.mark.parametrize("grid, relabel", [("oblique", 0), ("thick_slices", LA)])
def test_lost_root_is_recovered_from_the_blood_pool(grid, relabel):
    broken, image, intact, _ = lost_root(grid, relabel)
    with pytest.raises(StageError, match="Ao does not touch the LV.*no image"):
        cleanup_label_map(broken)                      # without the image: the old failure, with its reason
    warnings = []
    cleaned, record = cleanup_with_record(broken, image=image, warn=warnings.append)
    info = record["root_recovery"]
    assert info["voxels"] > 0 and 3.0 < info["volume_ml"] < 8.0        # the 8 mm of a 22 mm wide tube
    assert 8.0 <= info["gap_mm"] <= 13.0 and info["path_mm"] <= info["gap_mm"] + 3.0
    name = "background" if relabel == 0 else "LA"
    assert info["relabelled"].get(name, 0) >= 0.9 * info["voxels"]
    assert warnings == record["warnings"] and "aortic root recovered from the image" in warnings[0]
    arr = sitk.GetArrayViewFromImage(cleaned)
    assert touches(arr == LV, arr == AO) and touches(arr == LV, arr == LA)
    # the valve planes are where the intact label map puts them (physical mm, oblique grid)
    reference = cleanup_label_map(intact)
    for fit in (aortic_plane, mitral_plane):
        got, want = fit(cleaned), fit(reference)
        assert np.linalg.norm(got.origin - want.origin) < 1.5
        assert angle_deg(got.normal, want.normal) < 5.0


def test_blood_statistics_come_from_inside_an_over_called_lv():
    """An LV labelled 4.5 mm into its wall on a blurred scan (as the networks' end-systolic LV on
    an MR rendering): the label's rim is a ramp from blood to wall. Its whole-label spread says
    the image has no contrast; its inside says blood is blood."""
    broken, image, _, _ = lost_root("oblique", 0)
    image = sitk.SmoothingRecursiveGaussian(image, 3.0)
    arr = sitk.GetArrayFromImage(broken)
    rim = ndi.distance_transform_edt(arr != LV, sampling=np.array(broken.GetSpacing()[::-1])) <= 4.5
    arr[rim & (arr == LV_MYO)] = LV
    over_called = sitk.GetImageFromArray(arr)
    over_called.CopyInformation(broken)
    whole_label = CleanupParams(root_recovery=RootRecoveryParams(blood_depth_mm=0.0))
    with pytest.raises(StageError, match="does not tell blood from tissue"):
        cleanup_label_map(over_called, image=image, params=whole_label)
    cleaned, record = cleanup_with_record(over_called, image=image)
    info = record["root_recovery"]
    assert 3.0 < info["volume_ml"] < 8.0 and info["blood_sigma"] < 0.25 * (info["blood_median"] - info["wall_median"])
    arr = sitk.GetArrayViewFromImage(cleaned)
    assert touches(arr == LV, arr == AO)


@pytest.mark.parametrize("rv_side", [-1, 1])
def test_an_lv_on_the_patients_right_of_the_rv_is_flagged(rv_side):
    """RV on the patient's right (-x in LPS) as in a heart, or on the left: a header with left and right swapped
    (or a dextrocardia) goes on, with a warning."""
    labels, _ = synthetic_label_map(**GRIDS["oblique"])
    arr = sitk.GetArrayFromImage(labels)
    offset = voxel_centres(labels) - voxel_centres(labels)[arr == LV].mean(axis=0)
    arr[arr == RV] = 0
    arr[(arr == 0) & (rv_side * offset[..., 0] > 20.0) & (np.linalg.norm(offset, axis=-1) < 45.0)] = RV
    moved = sitk.GetImageFromArray(arr)
    moved.CopyInformation(labels)
    warnings = []
    _, record = cleanup_with_record(moved, warn=warnings.append)
    flagged = [w for w in warnings if "to the patient's right of the RV" in w]
    assert len(flagged) == (rv_side == 1) and flagged == [w for w in record["warnings"] if w in flagged]
    right = record["heart"]["lv_right_of_rv_mm"]
    assert (right > HeartCheckParams().max_lv_right_of_rv_mm) == (rv_side == 1) and abs(right) > 20.0


@pytest.mark.parametrize("blood_hu", [350.0, 160.0, 100.0])
def test_a_scan_without_blood_pool_contrast_is_flagged(blood_hu):
    """Blood at the myocardium's HU (a non-contrast CT): the labels still look like a heart, so the frame goes on,
    with a warning that the LV cannot be told from its wall; a contrast CT, even a weak one, has none."""
    labels, heart = synthetic_label_map(**GRIDS["oblique"])
    image = contrast_ct(labels, heart, blood_hu=blood_hu, right_blood_hu=blood_hu)
    warnings = []
    _, record = cleanup_with_record(labels, image=image, warn=warnings.append)
    low = [w for w in warnings if "hardly stands out from its myocardium" in w]
    assert len(low) == (blood_hu == 100.0) and low == [w for w in record["warnings"] if w in low]
    contrast = record["heart"]["blood_contrast"]
    assert (contrast < HeartCheckParams().min_blood_contrast) == (blood_hu == 100.0)
    assert contrast == pytest.approx((blood_hu - 100.0) / 15.0, abs=0.5)     # the noise's sd: 15 HU


@pytest.mark.parametrize("relabel", [0, LA])
def test_no_blood_pool_path_fails_naming_the_missing_connection(relabel):
    broken, image, _, _ = lost_root("oblique", relabel, dark=True)
    with pytest.raises(StageError, match=r"Ao does not reach the LV \(it ends [\d.]+ mm from it\) and the image "
                                         r"shows no blood-pool path between them"):
        cleanup_with_record(broken, image=image)


def test_a_seam_of_la_blood_is_no_root():
    # no wall between LA and Ao in the image: LA blood meets the Ao's side and the LV, but is no root
    broken, image, _, _ = lost_root("thick_slices", LA, dark=True, walls_mm=0.0)
    with pytest.raises(StageError, match="seam"):
        cleanup_with_record(broken, image=image)


def test_far_ao_and_disabled_recovery_fail_with_reasons():
    broken, image, _, _ = lost_root("oblique", 0)
    params = CleanupParams.from_config({"root_recovery": {"max_gap_mm": 4.0}})
    with pytest.raises(StageError, match=r"Ao does not reach the LV: the Ao ends [\d.]+ mm from it, farther"):
        cleanup_with_record(broken, params, image=image)
    params = CleanupParams.from_config({"root_recovery": {"enabled": False}})
    with pytest.raises(StageError, match="root_recovery.enabled is false"):
        cleanup_with_record(broken, params, image=image)


def test_recovery_never_runs_when_the_ao_touches_the_lv():
    labels, heart = synthetic_label_map(**GRIDS["oblique"])
    image = contrast_ct(labels, heart)
    cleaned, record = cleanup_with_record(labels, image=image)
    assert record["root_recovery"] is None and record["warnings"] == []
    assert np.array_equal(sitk.GetArrayViewFromImage(cleaned), sitk.GetArrayViewFromImage(cleanup_label_map(labels)))
    assert record["heart"]["lv_ml"] == pytest.approx(4 / 3 * np.pi * 24 * 22 * 40 / 1000, rel=0.05)


def test_image_on_another_grid_is_resampled():
    broken, image, _, _ = lost_root("oblique", 0)
    coarse = sitk.Resample(image, [s // 2 for s in image.GetSize()], sitk.Transform(), sitk.sitkLinear,
                           image.GetOrigin(), [2 * s for s in image.GetSpacing()], image.GetDirection())
    _, record = cleanup_with_record(broken, image=coarse)
    assert record["root_recovery"]["voxels"] > 0


def _relabelled(change):
    labels, heart = synthetic_label_map(**GRIDS["oblique"])
    arr = sitk.GetArrayFromImage(labels)
    change(arr, heart, voxel_centres(labels))
    out = sitk.GetImageFromArray(arr)
    out.CopyInformation(labels)
    return out


def _no_lv(arr, heart, pts):
    arr[arr == LV] = 0


def _tiny_lv(arr, heart, pts):
    arr[(arr == LV) & (np.linalg.norm(pts - np.asarray(heart.centre), axis=-1) > 8.0)] = LV_MYO


def _sheet_lv(arr, heart, pts):  # the myocardium called LV: a thin shell
    lv = arr == LV
    arr[arr == LV_MYO] = LV
    arr[lv] = 0


def _no_myocardium_around(arr, heart, pts):  # myocardium labelled, but elsewhere (the RV)
    arr[arr == LV_MYO] = 0
    arr[arr == RV] = LV_MYO


def _no_vessels(arr, heart, pts):
    arr[np.isin(arr, (LA, AO))] = 0


@pytest.mark.parametrize("change, reason", [
    (_no_lv, "has no LV blood pool"),
    (_tiny_lv, r"LV blood pool is [\d.]+ mL, outside the plausible 10-500 mL"),
    (_sheet_lv, r"only [\d.]+ mm thick"),
    (_no_myocardium_around, "borders LV myocardium"),
    (_no_vessels, "neither an LA nor an Ao"),
])
def test_no_plausible_lv_is_no_heart_found(change, reason):
    with pytest.raises(StageError, match=f"^no heart found: .*{reason}"):
        cleanup_label_map(_relabelled(change))


def test_a_tube_is_no_ventricle():
    labels, heart = synthetic_label_map(**GRIDS["oblique"], ao_length_mm=120.0)
    arr = sitk.GetArrayFromImage(labels)
    tube = heart.ao(voxel_centres(labels)) < 0
    arr[arr == LV] = 0
    arr[tube] = LV                                    # a vessel called LV: plausible volume and width
    with pytest.raises(StageError, match=r"^no heart found: .*times longer than wide"):
        check_heart(arr, np.asarray(labels.GetSpacing())[::-1])


def _end_systolic(keep_radial: float):
    """The oblique synthetic map with the LV cavity beyond `keep_radial` x its widest radius
    turned myocardium (the wall thickens inwards); and its end-diastolic LV volume (mL)."""
    labels, _ = synthetic_label_map(**GRIDS["oblique"])
    arr = sitk.GetArrayFromImage(labels)
    lv = np.argwhere(arr == LV)
    pts = lv * np.asarray(labels.GetSpacing())[::-1]
    centred = pts - pts.mean(axis=0)
    axis = np.linalg.eigh(np.cov(centred.T))[1][:, -1]
    radial = np.linalg.norm(centred - np.outer(centred @ axis, axis), axis=1)
    arr[tuple(lv[radial > keep_radial * radial.max()].T)] = LV_MYO
    return arr, np.asarray(labels.GetSpacing())[::-1], len(lv) * np.prod(labels.GetSpacing()) / 1000.0


def test_an_end_systolic_ventricle_is_a_heart():
    """A narrow cavity inside a thick wall (end systole, EF about 0.65) is longer than 4 times its
    width and still a heart."""
    arr, sampling, end_diastole_ml = _end_systolic(0.45)
    m = check_heart(arr, sampling)
    assert m["lv_elongation"] > 4.0 and m["lv_ml"] < 0.4 * end_diastole_ml


def test_a_narrow_end_systolic_cavity_is_no_sheet():
    """A cavity 14.5 mm wide is a ventricle at end systole (a true end-systolic map of the motion
    benchmark was 14.4 mm wide and refused by the former 15 mm limit); the myocardium called LV
    (8.8 mm, above) is not. The synthetic cavity is a longer cylinder than a real one: its
    elongation is not what is tested here."""
    arr, sampling, _ = _end_systolic(0.3)
    m = check_heart(arr, sampling, HeartCheckParams(max_lv_elongation=np.inf))
    assert HeartCheckParams().min_lv_diameter_mm < m["lv_diameter_mm"] < 15.0


def test_heart_check_measures_and_config():
    labels, _ = synthetic_label_map(**GRIDS["thick_slices"])
    m = check_heart(sitk.GetArrayViewFromImage(labels), np.asarray(labels.GetSpacing())[::-1])
    assert 40.0 < m["lv_diameter_mm"] < 50.0        # the ellipsoid's 2 x 22 mm minor axis
    assert 1.5 < m["lv_elongation"] < 2.1            # 40 / 22
    assert m["myocardium_cover"] > 0.6 and m["la_distance_mm"] < 3.5 and m["ao_distance_mm"] < 3.5
    params = CleanupParams.from_config({"heart": {"min_lv_ml": 300}, "root_recovery": {"max_gap_mm": 10}})
    assert params.heart == HeartCheckParams(min_lv_ml=300.0) and params.root_recovery.max_gap_mm == 10.0
    with pytest.raises(StageError, match="no heart found"):
        cleanup_label_map(labels, params)
    with pytest.raises(ValueError, match="unknown cleanup.root_recovery keys"):
        CleanupParams.from_config({"root_recovery": {"gap": 1}})


def test_recovered_root_is_a_report_flag():
    info = {"voxels": 1466, "volume_ml": 4.97, "gap_mm": 10.7, "path_mm": 11.3}
    flags = flags_for({"cleanup": {"00": {"root_recovery": info}, "01": {"root_recovery": None}}}, QCParams())
    assert flags == ["aortic root recovered from the image in 1 frame(s) "
                     "(00; widest gap 10.7 mm, 5.0 mL relabelled Ao)"]
    assert flags_for({"cleanup": {"00": {"root_recovery": None}}}, QCParams()) == []
