"""Modality from the image when neither the samples sheet nor DICOM says (`default_modality: auto`)."""

import json
from pathlib import Path

import numpy as np
import pytest
import SimpleITK as sitk

from heartmodel import modality as M
from heartmodel.cohort import discover_cohort
from heartmodel.modality import ModalityParams, detect_modality
from heartmodel.phantom import PhantomParams, generate_phantom
from heartmodel.preprocess import PreprocessParams, network_input
from imaging import write_dicom_series
from workflow_runner import snakemake

SMALL = dict(size=(84, 84, 52), spacing_mm=(2.2, 2.2, 3.0))


@pytest.fixture(scope="module")
def ct_image():
    return generate_phantom(PhantomParams(n_frames=1, contrast="CT", **SMALL), seed=3).images[0]


@pytest.fixture(scope="module")
def mr_image():
    return generate_phantom(PhantomParams(n_frames=1, contrast="MR", **SMALL), seed=3).images[0]


def write(image, path):
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    sitk.WriteImage(image, str(path))
    return Path(path)


def resampled(image, interpolator):
    """`image` turned a little on its own grid: B-spline or sinc interpolation dips below zero
    beside the hard edges (MR of non-negative values that comes back with small negatives)."""
    image = sitk.Cast(image, sitk.sitkFloat32)
    turn = sitk.Euler3DTransform()
    turn.SetCenter(image.TransformContinuousIndexToPhysicalPoint([s / 2 for s in image.GetSize()]))
    turn.SetRotation(0.2, 0.3, 0.1)
    return sitk.Resample(image, image, turn, interpolator, 0.0)


def tight_ct_crop(seed=0):
    """A CT crop around the heart with no air or lung: soft tissue, contrast blood, a fat layer
    (-100 HU, about 5 % of the voxels), noise and blur; every value above -500."""
    z, y, x = np.mgrid[:48, :48, :48].astype(float)
    r = np.sqrt((x - 24) ** 2 + (y - 24) ** 2 + (z - 24) ** 2)
    hu = np.full(r.shape, 45.0)
    hu[r < 14] = 380.0
    hu[(r > 19) & (r < 20.5)] = -100.0
    hu += np.random.default_rng(seed).normal(0, 18, hu.shape)
    image = sitk.SmoothingRecursiveGaussian(sitk.GetImageFromArray(hu.astype(np.float32)), 0.6)
    image.SetSpacing((0.8, 0.8, 0.8))
    return image


def test_ct_and_mr_phantoms_are_told_apart(ct_image, mr_image):
    ct = detect_modality(sitk.GetArrayFromImage(ct_image))
    mr = detect_modality(sitk.GetArrayFromImage(mr_image))
    assert (ct.modality, ct.source) == ("CT", "image") and "air" in ct.reason
    assert (mr.modality, mr.source) == ("MR", "image") and "non-negative" in mr.reason
    assert ct.stats["air_fraction"] > 0.2 and mr.stats["min"] >= 0


def test_ct_crop_with_little_air_is_ct_by_its_negative_fat():
    array = sitk.GetArrayFromImage(tight_ct_crop())
    assert array.min() > -500
    decision = detect_modality(array)
    assert decision.modality == "CT" and "little air" in decision.reason and "fat" in decision.reason


@pytest.mark.parametrize("interpolator", [sitk.sitkBSpline, sitk.sitkLanczosWindowedSinc], ids=["bspline", "sinc"])
@pytest.mark.parametrize("scale", [1.0, 60.0, 0.001])
def test_mr_with_small_negatives_from_interpolation_stays_mr(mr_image, interpolator, scale):
    array = sitk.GetArrayFromImage(resampled(mr_image, interpolator)) * scale
    assert array.min() < -0.1 * scale * np.percentile(array / scale, 99)    # real dips, any scale
    decision = detect_modality(array)
    assert decision.modality == "MR", decision.reason
    assert "negatives small against their range" in decision.reason


def test_z_scored_mr_is_mr(mr_image):
    array = sitk.GetArrayFromImage(mr_image)
    assert detect_modality((array - array.mean()) / array.std()).modality == "MR"


def test_ct_without_its_rescale_is_normalised_like_mr_and_said_so(ct_image, mr_image):
    decision = detect_modality(sitk.GetArrayFromImage(ct_image).astype(np.float32) + 1024.0)
    assert decision.modality == "MR" and "without its rescale" in decision.reason and decision.stats["unsigned_ct_like"]
    assert "without its rescale" not in detect_modality(sitk.GetArrayFromImage(mr_image)).reason


def test_constant_or_empty_volume_falls_back_and_says_so():
    decision = detect_modality(np.full((10, 10, 10), 7.0))
    assert (decision.modality, decision.source) == ("CT", "fallback") and "fallback" in decision.reason
    assert detect_modality(np.full((4, 4, 4), np.nan), ModalityParams(fallback="MR")).modality == "MR"


def test_statistics_come_from_a_subsample(ct_image):
    array = sitk.GetArrayFromImage(ct_image)
    stats = M.intensity_stats(array, ModalityParams(sample_voxels=10_000))
    assert stats["voxels"] <= 10_000 * 1.5 and stats["voxels"] < array.size
    assert detect_modality(array, ModalityParams(sample_voxels=10_000)).modality == "CT"


# --- discovery: precedence, one decision per case, the cache ------------------------------------

@pytest.fixture
def cohort(tmp_path, ct_image, mr_image):
    root = tmp_path / "cohort"
    write(mr_image, root / "mr" / "scan.nii.gz")
    write(ct_image, root / "ct" / "scan.nii.gz")
    write(tight_ct_crop(), root / "ct_crop" / "scan.nii.gz")
    return root


def test_mr_nifti_without_sheet_is_detected_and_normalised_as_mr(cohort, mr_image):
    cases, problems = discover_cohort(cohort)        # default_modality auto
    assert not problems
    assert {n: c.modality for n, c in cases.items()} == {"mr": "MR", "ct": "CT", "ct_crop": "CT"}
    assert cases["mr"].modality_decision["source"] == "image" and cases["mr"].modality_decision["reason"]
    params = PreprocessParams(network_size=32)
    frame = sitk.Cast(mr_image, sitk.sitkFloat32)
    net = sitk.GetArrayFromImage(network_input(frame, cases["mr"].modality, params))
    np.testing.assert_array_equal(net, sitk.GetArrayFromImage(network_input(frame, "MR", params)))
    assert not np.array_equal(net, sitk.GetArrayFromImage(network_input(frame, "CT", params)))


def test_config_forces_and_sheet_and_dicom_beat_it(cohort, tmp_path, mr_image):
    forced, _ = discover_cohort(cohort, default_modality="CT")
    assert forced["mr"].modality == "CT" and forced["mr"].modality_decision["source"] == "config"
    sheet = tmp_path / "samples.tsv"
    sheet.write_text("case\tmodality\nct\tMR\nmr\t\n")
    cases, problems = discover_cohort(cohort, samples=sheet, default_modality="CT")
    assert not problems
    assert (cases["ct"].modality, cases["ct"].modality_decision["source"]) == ("MR", "sheet")
    assert (cases["mr"].modality, cases["mr"].modality_decision["source"]) == ("CT", "config")
    cases, _ = discover_cohort(cohort, samples=sheet)
    assert (cases["mr"].modality, cases["mr"].modality_decision["source"]) == ("MR", "image")
    # the DICOM tag beats detection: CT-like values in a series tagged MR
    write_dicom_series(sitk.Cast(sitk.GetImageFromArray(np.linspace(-1000, 800, 12 * 10 * 9).reshape(9, 10, 12)),
                                 sitk.sitkFloat32), cohort / "tagged", modality="MR")
    cases, _ = discover_cohort(cohort)
    assert (cases["tagged"].modality, cases["tagged"].modality_decision["source"]) == ("MR", "dicom")


def test_a_time_series_gets_one_decision_from_frame_00(tmp_path, mr_image, ct_image):
    root = tmp_path / "c"
    mr = sitk.Cast(mr_image, sitk.sitkFloat32)
    ct = sitk.Cast(ct_image, sitk.sitkFloat32)
    write(sitk.JoinSeries([mr, ct, ct]), root / "cine" / "cine.nii.gz")     # frame 00 MR-like
    for k, image in enumerate((ct, mr, mr)):
        write(image, root / "files" / f"phase{k}.nii.gz")                   # frame 00 CT-like
    cases, _ = discover_cohort(root)
    assert cases["cine"].modality == "MR" and cases["cine"].frames == ["00", "01", "02"]
    assert cases["files"].modality == "CT"


def test_decisions_are_cached_per_file_and_settings(cohort, tmp_path, monkeypatch, mr_image):
    cache = tmp_path / "cache"
    first, _ = discover_cohort(cohort, modality_cache_dir=cache)
    assert len(list(cache.glob("*.json"))) == 3

    def no_reading(source):
        raise AssertionError(f"read {source} again")

    monkeypatch.setattr(M, "read_frame_array", no_reading)
    again, _ = discover_cohort(cohort, modality_cache_dir=cache)
    assert {n: c.modality_decision for n, c in again.items()} == {n: c.modality_decision for n, c in first.items()}
    monkeypatch.undo()
    # a rewritten image or other settings decide again
    write(sitk.GetImageFromArray(np.full((8, 8, 8), -1000.0, np.float32) + np.arange(8.0)), cohort / "mr" / "scan.nii.gz")
    cases, _ = discover_cohort(cohort, modality_cache_dir=cache)
    assert cases["mr"].modality == "CT"
    discover_cohort(cohort, modality_cache_dir=cache, modality_detection={"air_fraction": 0.5})
    assert len(list(cache.glob("*.json"))) == 3 + 1 + 3


def test_unreadable_voxels_fall_back_and_leave_the_error_to_preprocessing(tmp_path, monkeypatch, mr_image):
    write(mr_image, tmp_path / "c" / "a" / "scan.nii.gz")

    def broken(source):
        raise RuntimeError("voxel data cut off")

    monkeypatch.setattr(M, "read_frame_array", broken)
    cases, problems = discover_cohort(tmp_path / "c")
    assert not problems and cases["a"].modality == "CT"
    assert cases["a"].modality_decision["source"] == "fallback" and "cut off" in cases["a"].modality_decision["reason"]


def test_bad_modality_settings_are_refused(cohort, tmp_path):
    sheet = tmp_path / "s.tsv"
    sheet.write_text("case\tmodality\nmr\tPET\n")
    _, problems = discover_cohort(cohort, samples=sheet)
    assert "PET" in problems[0].message
    _, problems = discover_cohort(cohort, default_modality="guess")
    assert problems and "auto, CT, MR" in problems[0].message


# --- the workflow records the decision -----------------------------------------------------------

def test_workflow_logs_and_records_the_decision(tmp_path, mr_image):
    root = tmp_path / "cohort"
    write(mr_image, root / "mr" / "scan.nii.gz")
    snakemake(str(tmp_path / "results" / "mr" / "modality.json"), tmp=tmp_path, config={"cohort": str(root)})
    record = json.loads((tmp_path / "results" / "mr" / "modality.json").read_text())
    assert record["modality"] == "MR" and record["source"] == "image" and record["stats"]["min"] >= 0
    log = (tmp_path / "logs" / "mr" / "modality.log").read_text()
    assert "modality MR, from image: MR: no Hounsfield air" in log
    assert list((tmp_path / "results" / ".cache" / "modality").glob("*.json"))
