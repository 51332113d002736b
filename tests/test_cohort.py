"""Cohort discovery over every supported input kind, sheets and bad cases."""

from pathlib import Path

import pytest
import SimpleITK as sitk

from heartmodel.cohort import FrameSource, discover_cohort, natural_sorted
from imaging import oblique_image, write_dicom_series


def write(image, path):
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    sitk.WriteImage(image, str(path))


def join_4d(frames):
    return sitk.JoinSeries(frames)


@pytest.fixture
def mixed_cohort(tmp_path):
    """One case of every input kind plus two broken ones."""
    root = tmp_path / "cohort"
    img = oblique_image(size=(12, 10, 9))
    write(img, root / "single_nii" / "scan.nii.gz")
    write(img, root / "single_mha" / "scan.mha")
    write(img, root / "single_nrrd" / "scan.nrrd")
    write(img, root / "single_mhd" / "scan.mhd")
    for phase in (10, 2, 1):
        write(oblique_image(size=(12, 10, 9), seed=phase), root / "frames" / f"x_phase{phase}.nii.gz")
    write(join_4d([oblique_image(size=(12, 10, 9), seed=s) for s in range(4)]), root / "four_d" / "cine.nii.gz")
    for k in (1, 3, 2):
        write_dicom_series(oblique_image(size=(12, 10, 9), seed=k, low=-500, high=500),
                           root / "dicom_frames" / f"t{k}", modality="MR")
    write_dicom_series(oblique_image(size=(12, 10, 9), low=-500, high=500), root / "dicom_one", modality="CT")
    write(img, root / "with_labels" / "scan.nii.gz")
    write(sitk.Cast(img > 0, sitk.sitkUInt8), root / "with_labels" / "scan_label.nii.gz")
    write(img, root / "bad name!" / "scan.nii.gz")
    (root / "empty").mkdir(parents=True)
    (root / "empty" / "notes.txt").write_text("nothing here")
    return root


def test_every_input_kind_is_discovered(mixed_cohort):
    cases, problems = discover_cohort(mixed_cohort)
    assert set(cases) == {"single_nii", "single_mha", "single_nrrd", "single_mhd", "frames", "four_d",
                          "dicom_frames", "dicom_one", "with_labels"}
    for name in ("single_nii", "single_mha", "single_nrrd", "single_mhd", "dicom_one", "with_labels"):
        assert cases[name].frames == ["00"], name
    frames = cases["frames"]
    assert [Path(s.path).name for s in frames.images] == ["x_phase1.nii.gz", "x_phase2.nii.gz", "x_phase10.nii.gz"]
    assert cases["four_d"].images == [FrameSource(str(mixed_cohort / "four_d" / "cine.nii.gz"), i) for i in range(4)]
    assert [Path(s.path).name for s in cases["dicom_frames"].images] == ["t1", "t2", "t3"]
    assert cases["dicom_frames"].modality == "MR"        # from the DICOM tag
    assert cases["dicom_one"].modality == "CT"
    labelled = cases["with_labels"]
    assert labelled.has_label_maps and Path(labelled.label_maps[0].path).name == "scan_label.nii.gz"
    assert [Path(s.path).name for s in labelled.images] == ["scan.nii.gz"]   # the label map is no frame
    reasons = {p.case: p.message for p in problems}
    assert set(reasons) == {"bad name!", "empty"}
    assert "illegal case name" in reasons["bad name!"]
    assert "no readable image" in reasons["empty"]


def test_samples_sheet_beats_discovery(mixed_cohort, tmp_path):
    sheet = tmp_path / "samples.tsv"
    sheet.write_text("case\tmodality\treference_frame\tcycle_duration_s\tlabel_map\tsite\n"
                     "frames\tMR\t2\t0.8\t\tA\n"
                     "single_nii\t\t\t\tother_label.nii.gz\tB\n"
                     "missing_case\tCT\t\t\t\t\n")
    cases, problems = discover_cohort(mixed_cohort, samples=sheet)
    assert set(cases) == {"frames"}
    assert cases["frames"].modality == "MR" and cases["frames"].reference_frame == "02"
    assert cases["frames"].cycle_duration_s == pytest.approx(0.8)
    assert cases["frames"].overrides == {"site": "A"}
    reasons = {p.case: p.message for p in problems}
    assert "other_label.nii.gz" in reasons["single_nii"] and "does not exist" in reasons["single_nii"]
    assert "does not exist" in reasons["missing_case"]


def test_label_maps_must_match_frames(tmp_path):
    root = tmp_path / "c"
    for k in range(3):
        write(oblique_image(size=(8, 8, 8), seed=k), root / "ts" / f"f{k}.nii.gz")
    write(sitk.Cast(oblique_image(size=(8, 8, 8)) > 0, sitk.sitkUInt8), root / "ts" / "f0_label.nii.gz")
    cases, problems = discover_cohort(root)
    assert not cases and "1 label map frame(s) for 3 image frame(s)" in problems[0].message


def test_unknown_modality_and_bad_reference_are_problems(mixed_cohort, tmp_path):
    sheet = tmp_path / "s.tsv"
    sheet.write_text("case\tmodality\treference_frame\nframes\tPET\t\nfour_d\t\t9\n")
    cases, problems = discover_cohort(mixed_cohort, samples=sheet)
    reasons = {p.case: p.message for p in problems}
    assert not cases
    assert "PET" in reasons["frames"] and "frame index below 4" in reasons["four_d"]


def test_natural_sort():
    assert natural_sorted(["p10", "p2", "P1", "p1b"]) == ["P1", "p1b", "p2", "p10"]


def test_missing_cohort_is_reported(tmp_path):
    cases, problems = discover_cohort(tmp_path / "nope")
    assert not cases and "does not exist" in problems[0].message


def test_truncated_file_is_reported_not_raised(tmp_path):
    root = tmp_path / "c"
    write(oblique_image(size=(8, 8, 8)), root / "ok" / "a.nii.gz")
    bad = root / "broken" / "a.nii.gz"
    bad.parent.mkdir(parents=True)
    bad.write_bytes(b"\x1f\x8b\x08garbage")
    cases, problems = discover_cohort(root)
    assert set(cases) == {"ok"}
    assert problems[0].case == "broken" and "unreadable" in problems[0].message
