"""Broken inputs fail their own case with a clear reason; the good cases beside them complete."""

import gzip
import json
from pathlib import Path

import nibabel
import numpy as np
import SimpleITK as sitk

from imaging import oblique_image, write_dicom_series
from workflow_runner import snakemake


def write(image, path):
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    sitk.WriteImage(image, str(path))


def build_bad_cohort(root: Path) -> None:
    good = oblique_image(size=(12, 10, 9))
    write(good, root / "good" / "scan.nii.gz")
    # a good case whose name holds the label pattern: its image is no label map
    write(good, root / "oddlabels" / "oddlabels_phase0.nii.gz")
    labels = sitk.Cast(sitk.BinaryThreshold(good, 0, 2000, 3, 0), sitk.sitkUInt8)
    write(labels, root / "oddlabels" / "oddlabels_label.nii.gz")
    # truncated gzip: header readable, voxel data cut off
    write(oblique_image(size=(30, 30, 30)), root / "truncated" / "scan.nii.gz")
    data = (root / "truncated" / "scan.nii.gz").read_bytes()
    (root / "truncated" / "scan.nii.gz").write_bytes(data[: len(data) // 3])
    # a 2D image
    flat = sitk.GetImageFromArray(np.zeros((20, 20), np.float32))
    write(flat, root / "flat2d" / "scan.nii.gz")
    # single slice volume
    write(oblique_image(size=(20, 20, 1)), root / "one_slice" / "scan.nii.gz")
    # NaNs
    nan = oblique_image(size=(10, 10, 10))
    nan[2, 2, 2] = float("nan")
    write(nan, root / "nan" / "scan.mha")
    # absurd spacing
    write(oblique_image(size=(10, 10, 10), spacing=(1, 1, 80)), root / "absurd" / "scan.nii.gz")
    # frames on different grids
    write(oblique_image(size=(10, 10, 10)), root / "mixed_grid" / "p1.nii.gz")
    write(oblique_image(size=(10, 10, 12)), root / "mixed_grid" / "p2.nii.gz")
    # 4D with one frame
    write(sitk.JoinSeries([oblique_image(size=(10, 10, 10))]), root / "four_d_one" / "cine.nii.gz")
    # three values per voxel (ITK reads it as 3D: it must not pass for a 4D image with one frame)
    grey = sitk.GetArrayFromImage(oblique_image(size=(10, 10, 10)))
    write(sitk.GetImageFromArray(np.stack([grey] * 3, axis=-1), isVector=True), root / "vector" / "scan.nii.gz")
    # 5D: a NIfTI whose 5th axis is not a vector intent
    (root / "five_d").mkdir()
    nibabel.save(nibabel.Nifti1Image(np.zeros((10, 10, 10, 1, 3), np.float32), np.eye(4)),
                 str(root / "five_d" / "scan.nii.gz"))
    # a good case with a sheared affine (a gantry-tilted CT converted without tilt correction), which ITK refuses
    (root / "sheared").mkdir()
    tilted = np.array([[0.8, 0, 0, 0], [0, 0.8, 0.5, 0], [0, 0, 2.0, 0], [0, 0, 0, 1]])
    nibabel.save(nibabel.Nifti1Image(grey.T.copy(), tilted), str(root / "sheared" / "scan.nii.gz"))
    # DICOM: two series in one folder, and a series with a missing slice
    write_dicom_series(oblique_image(size=(10, 10, 8), low=-500, high=500), root / "two_series", series_uid="1.2.3.1")
    write_dicom_series(oblique_image(size=(10, 10, 8), seed=3, low=-500, high=500), root / "two_series",
                       series_uid="1.2.3.2", prefix="other")
    holey = write_dicom_series(oblique_image(size=(10, 10, 8), low=-500, high=500), root / "holey_dicom")
    (holey / "slice0004.dcm").unlink()


def test_bad_cases_fail_alone_with_clear_reasons(tmp_path):
    root = tmp_path / "cohort"
    build_bad_cohort(root)
    proc = snakemake("--keep-going", "--until", "preprocess_frame", tmp=tmp_path,
                     config={"cohort": str(root)}, check=False)
    results = tmp_path / "results"
    for good in ("good", "oddlabels", "sheared"):
        assert (results / good / "images" / "frame00.nii.gz").exists(), proc.stderr[-3000:]
        assert json.loads((results / good / "qc" / "metrics.json").read_text(encoding="utf-8"))["status"] != "failed"
    sheared = sitk.ReadImage(str(results / "sheared" / "images" / "frame00.nii.gz"))
    direction = np.asarray(sheared.GetDirection()).reshape(3, 3)
    assert np.allclose(direction @ direction.T, np.eye(3), atol=1e-5)
    expected = {
        "truncated": "unreadable or truncated",
        "flat2d": "2D",
        "one_slice": "too thin",
        "nan": "NaN",
        "absurd": "spacing",
        "mixed_grid": "differs from frame 00",
        "holey_dicom": "incomplete",
    }
    for case, words in expected.items():
        markers = list((results / case / "status").glob("*.failed"))
        assert markers, f"{case}: no failure record\n{proc.stderr[-3000:]}"
        reason = markers[0].read_text(encoding="utf-8")
        assert f"case '{case}'" in reason and "stage 'preprocess'" in reason and words in reason, reason
        assert not list((results / case / "images").glob("*.nii.gz")) or case == "mixed_grid"
        metrics = json.loads((results / case / "qc" / "metrics.json").read_text(encoding="utf-8"))
        assert metrics["status"] == "failed" and metrics["failed_stage"] == "preprocess", metrics
        assert words in metrics["reason"]
    # problems found while discovering the cohort are reported before any job runs, and recorded
    assert "four_d_one" in proc.stderr and "single time frame" in proc.stderr
    assert "two_series" in proc.stderr and "2 DICOM series cover the same slice positions" in proc.stderr
    for case, words in (("four_d_one", "single time frame"), ("two_series", "2 DICOM series"),
                        ("vector", "3 values per voxel"), ("five_d", "5D image")):
        assert case in proc.stderr and words in proc.stderr
        metrics = json.loads((results / case / "qc" / "metrics.json").read_text(encoding="utf-8"))
        assert metrics["status"] == "failed" and metrics["failed_stage"] == "discovery" and words in metrics["reason"]
    assert proc.returncode != 0     # snakemake itself reports the failed jobs


def test_gzip_helper_is_really_truncated(tmp_path):
    """Guard for the fixture: the truncated file must not decompress."""
    build_bad_cohort(tmp_path)
    data = (tmp_path / "truncated" / "scan.nii.gz").read_bytes()
    try:
        gzip.decompress(data)
        raise AssertionError("truncated file decompressed")
    except EOFError:
        pass
