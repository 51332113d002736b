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


# --- case names that contain the label pattern (issue #15) ----------------------------------------

def label_of(image):
    return sitk.Cast(image > 0, sitk.sitkUInt8)


def frame(seed=0):
    return oblique_image(size=(12, 10, 9), seed=seed)


def names(sources):
    return [Path(s.path).name for s in sources]


def test_case_name_holding_the_pattern_keeps_its_images_in_every_layout(tmp_path):
    root = tmp_path / "cohort"
    # single file: the reported case, and one without a label map
    write(frame(), root / "oddlabels" / "oddlabels_phase0.nii.gz")
    write(label_of(frame()), root / "oddlabels" / "oddlabels_label.nii.gz")
    write(frame(), root / "unlabelled_01" / "unlabelled_01.nii.gz")
    # several frame files, with and without label maps
    for k in (2, 0, 1):
        write(frame(k), root / "unlabelled_07" / f"unlabelled_07_phase{k}.nii.gz")
        write(label_of(frame(k)), root / "unlabelled_07" / f"unlabelled_07_phase{k}_label.nii.gz")
        write(frame(k), root / "unlabelled_08" / f"unlabelled_08_phase{k}.nii.gz")
    # one 4D NIfTI and its 4D label map
    write(join_4d([frame(s) for s in range(3)]), root / "labelled_cine" / "labelled_cine.nii.gz")
    write(join_4d([label_of(frame(s)) for s in range(3)]), root / "labelled_cine" / "labelled_cine_label.nii.gz")
    # DICOM series folders (one per frame) named after the case, a label map per frame beside them
    for k in (1, 0):
        write_dicom_series(frame(k), root / "labelled_dicom" / f"labelled_dicom_t{k}", modality="MR",
                           prefix="labelled_dicom_")
        write(label_of(frame(k)), root / "labelled_dicom" / f"labelled_dicom_t{k}_label.nii.gz")
    # one DICOM series in the case folder, slices and label map named after the case
    write_dicom_series(frame(), root / "labelled_one", prefix="labelled_one_")
    write(label_of(frame()), root / "labelled_one" / "labelled_one_label.nii.gz")
    cases, problems = discover_cohort(root)
    assert not problems, [str(p) for p in problems]
    odd = cases["oddlabels"]
    assert names(odd.images) == ["oddlabels_phase0.nii.gz"] and names(odd.label_maps) == ["oddlabels_label.nii.gz"]
    assert names(cases["unlabelled_01"].images) == ["unlabelled_01.nii.gz"] and not cases["unlabelled_01"].label_maps
    ts = cases["unlabelled_07"]
    assert names(ts.images) == [f"unlabelled_07_phase{k}.nii.gz" for k in range(3)]
    assert names(ts.label_maps) == [f"unlabelled_07_phase{k}_label.nii.gz" for k in range(3)]
    assert names(cases["unlabelled_08"].images) == [f"unlabelled_08_phase{k}.nii.gz" for k in range(3)]
    assert not cases["unlabelled_08"].label_maps
    cine = cases["labelled_cine"]
    assert [(Path(s.path).name, s.index) for s in cine.images] == [("labelled_cine.nii.gz", i) for i in range(3)]
    assert [(Path(s.path).name, s.index) for s in cine.label_maps] == [("labelled_cine_label.nii.gz", i)
                                                                     for i in range(3)]
    dicom = cases["labelled_dicom"]
    assert names(dicom.images) == ["labelled_dicom_t0", "labelled_dicom_t1"] and dicom.modality == "MR"
    assert names(dicom.label_maps) == ["labelled_dicom_t0_label.nii.gz", "labelled_dicom_t1_label.nii.gz"]
    one = cases["labelled_one"]
    assert one.images == [FrameSource(str(root / "labelled_one"))]
    assert names(one.label_maps) == ["labelled_one_label.nii.gz"]


def test_files_named_otherwise_than_the_case_are_told_apart_by_their_own_part_and_voxels(tmp_path):
    root = tmp_path / "cohort"
    # a study prefix holding the pattern, case folders named otherwise
    for k in range(2):
        write(frame(k), root / "p7" / f"unlabelled_07_phase{k}.nii.gz")
    write(frame(), root / "p8" / "unlabelled_08.nii.gz")
    write(frame(), root / "p9" / "unlabelled_09_ct.nii.gz")
    write(label_of(frame()), root / "p9" / "unlabelled_09_label.nii.gz")
    # label maps whose names share the pattern as prefix, beside DICOM frames: the voxels say labels
    for phase in ("ed", "es"):
        write_dicom_series(frame(), root / "dicom_ed_es" / phase)
        write(label_of(frame()), root / "dicom_ed_es" / f"label_{phase}.nii.gz")
    cases, problems = discover_cohort(root)
    assert not problems, [str(p) for p in problems]
    assert names(cases["p7"].images) == ["unlabelled_07_phase0.nii.gz", "unlabelled_07_phase1.nii.gz"]
    assert names(cases["p8"].images) == ["unlabelled_08.nii.gz"]
    assert names(cases["p9"].images) == ["unlabelled_09_ct.nii.gz"]
    assert names(cases["p9"].label_maps) == ["unlabelled_09_label.nii.gz"]
    assert names(cases["dicom_ed_es"].images) == ["ed", "es"]
    assert names(cases["dicom_ed_es"].label_maps) == ["label_ed.nii.gz", "label_es.nii.gz"]


def test_a_case_whose_label_maps_cannot_be_told_fails_alone_and_the_sheet_settles_it(tmp_path):
    root = tmp_path / "cohort"
    # a binary mask given as the image: both files look like label maps by name and voxels
    write(label_of(frame(1)), root / "labelled" / "labelled_mask.nii.gz")
    write(label_of(frame(2)), root / "labelled" / "labelled_seg.nii.gz")
    write(frame(), root / "fine" / "scan.nii.gz")
    cases, problems = discover_cohort(root)
    assert set(cases) == {"fine"}
    (problem,) = problems
    text = str(problem)
    assert "case 'labelled' stage 'discovery'" in text
    assert "cannot tell the label maps from the images" in text
    assert "labelled_mask.nii.gz" in text and "labelled_seg.nii.gz" in text
    assert "label_map column" in text and "*label*" in text
    sheet = tmp_path / "samples.tsv"
    sheet.write_text("case\tlabel_map\nlabelled\tlabelled_seg.nii.gz\nfine\t\n")
    cases, problems = discover_cohort(root, samples=sheet)
    assert not problems and set(cases) == {"labelled", "fine"}
    assert names(cases["labelled"].images) == ["labelled_mask.nii.gz"]
    assert names(cases["labelled"].label_maps) == ["labelled_seg.nii.gz"]


def test_label_maps_named_in_the_sheet_are_no_frames(tmp_path):
    root = tmp_path / "cohort"
    write(frame(), root / "a" / "ct.nii.gz")
    write(label_of(frame()), root / "a" / "seg.nii.gz")          # does not match the pattern
    sheet = tmp_path / "samples.tsv"
    sheet.write_text("case\tlabel_map\na\t seg.nii.gz \n")
    cases, problems = discover_cohort(root, samples=sheet)
    assert not problems
    assert names(cases["a"].images) == ["ct.nii.gz"] and names(cases["a"].label_maps) == ["seg.nii.gz"]


def test_label_map_look_from_the_voxels(tmp_path):
    from heartmodel.cohort import looks_like_label_map

    write(frame(), tmp_path / "ct.nii.gz")                                     # float, many values
    write(sitk.Cast(frame(), sitk.sitkInt16), tmp_path / "ct_int.nii.gz")      # integer, many values
    write(label_of(frame()), tmp_path / "seg.nii.gz")
    write(sitk.Cast(label_of(frame()), sitk.sitkFloat32) * 500, tmp_path / "seg_float.nii.gz")
    assert not looks_like_label_map(tmp_path / "ct.nii.gz")
    assert not looks_like_label_map(tmp_path / "ct_int.nii.gz")
    assert looks_like_label_map(tmp_path / "seg.nii.gz")
    assert looks_like_label_map(tmp_path / "seg_float.nii.gz")
