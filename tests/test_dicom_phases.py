"""A DICOM series holding every phase of the cycle: frames, their order and geometry, the cycle length."""

import os

import numpy as np
import pytest
import SimpleITK as sitk

from heartmodel import dicomio
from heartmodel.cohort import discover_cohort
from heartmodel.errors import InputError
from heartmodel.preprocess import load_frame
from imaging import TiltedBall, oblique_image, write_dicom_series, write_enhanced_dicom

SIZE = (12, 10, 9)
UID = "1.2.826.0.1.3680043.2.1125.77"


def phase_image(phase):
    return sitk.Cast(oblique_image(size=SIZE, seed=10 + phase, low=-500, high=500), sitk.sitkInt16)


def assert_is_phase(frame, phase):
    """`frame` holds phase `phase`'s voxels on its oblique grid."""
    truth = phase_image(phase)
    np.testing.assert_allclose(sitk.GetArrayFromImage(frame), sitk.GetArrayFromImage(truth))
    np.testing.assert_allclose(frame.GetOrigin(), truth.GetOrigin(), atol=1e-4)
    np.testing.assert_allclose(frame.GetSpacing(), truth.GetSpacing(), atol=1e-4)
    np.testing.assert_allclose(frame.GetDirection(), truth.GetDirection(), atol=1e-6)


def write_phases(folder, n_phases=3, tags=lambda phase, k: {}, order=None, drop=None):
    """All phases into one folder and one series; `drop` = (phase, slice) left out."""
    for phase in order or range(n_phases):
        image = phase_image(phase)

        def extra(k, phase=phase):
            return {"0018|1060": f"{100.0 * phase + 0.7 * k:.1f}", **tags(phase, k)}

        write_dicom_series(image, folder, modality="MR", series_uid=UID, prefix=f"p{phase}_",
                           extra_tags=extra, first_instance=1 + phase * SIZE[2])
    if drop is not None:
        (folder / f"p{drop[0]}_{drop[1]:04d}.dcm").unlink()
    return folder


def test_every_phase_is_a_frame_in_time_order_on_the_input_grid(tmp_path):
    # written out of order, with cine-like trigger times that differ from slice to slice
    case = write_phases(tmp_path / "cohort" / "cine", order=[2, 0, 1],
                        tags=lambda phase, k: {"0018|1062": "850"})
    cases, problems = discover_cohort(tmp_path / "cohort")
    assert not problems
    cine = cases["cine"]
    assert cine.frames == ["00", "01", "02"] and cine.modality == "MR"
    assert cine.cycle_duration_s == pytest.approx(0.85)          # NominalInterval, ms
    for phase, source in enumerate(cine.images):
        assert_is_phase(load_frame(source), phase)
    assert not np.allclose(phase_image(0).GetDirection(), np.eye(3).ravel())   # oblique


def test_temporal_position_beats_trigger_time_and_heart_rate_gives_the_cycle(tmp_path):
    # trigger times say 0, 1, 2 but TemporalPositionIdentifier says the reverse
    folder = write_phases(tmp_path / "c" / "case",
                          tags=lambda phase, k: {"0020|0100": str(3 - phase), "0018|1088": "75"})
    phases = dicomio.phase_files(folder)
    assert [p[0].split("/")[-1] for p in phases] == ["p2_0000.dcm", "p1_0000.dcm", "p0_0000.dcm"]
    assert dicomio.cycle_duration_s(folder) == pytest.approx(0.8)    # 60 / 75 bpm
    cases, _ = discover_cohort(tmp_path / "c")
    frame0 = load_frame(cases["case"].images[0])
    np.testing.assert_array_equal(sitk.GetArrayFromImage(frame0), sitk.GetArrayFromImage(phase_image(2)))


def test_implausible_cycle_length_falls_back_to_the_config(tmp_path):
    write_phases(tmp_path / "c" / "case", tags=lambda phase, k: {"0018|1062": "0"})
    cases, _ = discover_cohort(tmp_path / "c", cycle_duration_s=0.9)
    assert cases["case"].cycle_duration_s == pytest.approx(0.9)


def test_an_ordinary_series_is_one_frame_and_keeps_the_config_cycle(tmp_path):
    write_dicom_series(phase_image(0), tmp_path / "c" / "scan", extra_tags={"0018|1062": "700"})
    cases, _ = discover_cohort(tmp_path / "c", cycle_duration_s=1.1)
    assert cases["scan"].frames == ["00"]
    assert cases["scan"].cycle_duration_s == pytest.approx(1.1)      # a single frame has no cycle


@pytest.mark.parametrize("kind, message", [
    ("no_temporal_tags", "no TemporalPositionIdentifier or TriggerTime"),
    ("missing_slice", "same number of phases"),
])
def test_broken_phase_series_are_refused_clearly(tmp_path, kind, message):
    folder = tmp_path / "c" / "case"
    if kind == "no_temporal_tags":
        for phase in range(2):      # positions repeat, nothing says which image is which phase
            write_dicom_series(phase_image(phase), folder, series_uid=UID, prefix=f"p{phase}_",
                               first_instance=1 + phase * SIZE[2])
    else:
        write_phases(folder, drop=(1, 4))
    cases, problems = discover_cohort(tmp_path / "c")
    assert "case" not in cases
    assert len(problems) == 1 and message in problems[0].message
    with pytest.raises(InputError, match=message):
        dicomio.read_series(folder, 0)


def test_a_frame_folder_holding_several_phases_is_refused(tmp_path):
    write_phases(tmp_path / "c" / "case" / "t0")
    write_dicom_series(phase_image(0), tmp_path / "c" / "case" / "t1")
    cases, problems = discover_cohort(tmp_path / "c")
    assert "case" not in cases and "several time frames" in problems[0].message


def test_one_series_per_frame_reads_the_cycle_length_too(tmp_path):
    for k in range(2):
        write_dicom_series(phase_image(k), tmp_path / "c" / "case" / f"t{k}", series_uid=f"{UID}.{k}",
                           extra_tags={"0018|1088": "50"})
    cases, _ = discover_cohort(tmp_path / "c")
    assert cases["case"].frames == ["00", "01"]
    assert cases["case"].cycle_duration_s == pytest.approx(1.2)      # 60 / 50 bpm


def test_phase_counts_are_remembered_on_disk_until_the_folder_changes(tmp_path, monkeypatch):
    folder = write_phases(tmp_path / "c" / "cine")
    cache = tmp_path / "cache"
    cases, _ = discover_cohort(tmp_path / "c", cache_dir=cache)
    assert cases["cine"].frames == ["00", "01", "02"] and len(list(cache.glob("*.json"))) == 1
    dicomio._phase_headers.cache_clear()
    monkeypatch.setattr(dicomio, "read_headers", lambda *args: pytest.fail("headers read again"))
    assert dicomio.phase_count(folder, cache) == 3                   # from the disk cache
    rewritten = folder / "p1_0003.dcm"                               # rewritten in place, folder unchanged
    os.utime(rewritten, ns=(rewritten.stat().st_atime_ns, rewritten.stat().st_mtime_ns + 10**9))
    with pytest.raises(pytest.fail.Exception, match="headers read again"):
        dicomio.phase_count(folder, cache)
    monkeypatch.undo()
    (folder / "p2_0004.dcm").unlink()                                # the folder changed
    with pytest.raises(InputError, match="same number of phases"):
        dicomio.phase_count(folder, cache)


def write_cine_stack(folder, n_phases=3):
    """Cine MR as many scanners export it: one series per slice position, each with every phase."""
    for k in range(SIZE[2]):
        for phase in range(n_phases):
            write_dicom_series(phase_image(phase)[:, :, k:k + 1], folder, modality="MR",
                               series_uid=f"{UID}.{k + 1}", prefix=f"s{k}_p{phase}_", first_instance=phase + 1,
                               extra_tags={"0018|1060": f"{80.0 * phase + 1.3 * k:.1f}", "0018|1062": "900"})
    return folder


def test_one_series_per_slice_is_stacked_and_localisers_are_left_out(tmp_path, caplog):
    folder = write_cine_stack(tmp_path / "c" / "cine")
    # a long-axis view (other orientation and matrix) and a one-slice localiser beside the stack
    write_dicom_series(oblique_image(size=(14, 14, 3), angle_deg=70, seed=3), folder, modality="MR",
                       series_uid=f"{UID}.100", prefix="lax_")
    write_dicom_series(oblique_image(size=(16, 16, 1), angle_deg=0, seed=4), folder, modality="MR",
                       series_uid=f"{UID}.101", prefix="loc_")
    cases, problems = discover_cohort(tmp_path / "c")
    assert not problems
    cine = cases["cine"]
    assert cine.frames == ["00", "01", "02"] and cine.modality == "MR"
    assert cine.cycle_duration_s == pytest.approx(0.9)
    for phase, source in enumerate(cine.images):
        assert_is_phase(load_frame(source), phase)
    assert "left out 4 images" in caplog.text and "from 2 series" in caplog.text


def test_two_series_of_one_volume_and_time_are_refused(tmp_path):
    folder = tmp_path / "c" / "case"
    for k, uid in enumerate([f"{UID}.1", f"{UID}.2"]):      # e.g. two reconstruction kernels
        write_dicom_series(phase_image(k), folder, series_uid=uid, prefix=f"r{k}_",
                           extra_tags={"0018|1060": "350"})
    cases, problems = discover_cohort(tmp_path / "c")
    assert "case" not in cases and "share one slice position and time" in problems[0].message


def test_series_that_form_no_stack_are_refused(tmp_path):
    folder = tmp_path / "c" / "case"
    for k, angle in enumerate([0, 40, 80]):                 # three single-slice views
        write_dicom_series(oblique_image(size=(16, 16, 1), angle_deg=angle, seed=k), folder,
                           series_uid=f"{UID}.{k + 1}", prefix=f"v{k}_")
    cases, problems = discover_cohort(tmp_path / "c")
    assert "case" not in cases and "no 3D stack" in problems[0].message


@pytest.mark.parametrize("modality, rescale, temporal", [("CT", (1.0, -1024.0), "index"), ("MR", (0.5, 0.0), "trigger")])
def test_a_multiframe_file_gives_every_phase_on_its_grid(tmp_path, modality, rescale, temporal):
    # enhanced DICOM: frames shuffled, geometry and time only in the functional groups
    write_enhanced_dicom([phase_image(p) for p in range(3)], tmp_path / "c" / "cine" / "IM0001",
                         modality=modality, rescale=rescale, temporal=temporal, rr_interval_ms=780)
    cases, problems = discover_cohort(tmp_path / "c")
    assert not problems
    cine = cases["cine"]
    assert cine.frames == ["00", "01", "02"] and cine.modality == modality
    assert cine.cycle_duration_s == pytest.approx(0.78)
    for phase, source in enumerate(cine.images):
        assert_is_phase(load_frame(source), phase)


def test_a_multiframe_volume_is_one_frame_also_compressed(tmp_path):
    import pydicom
    from pydicom.uid import RLELossless

    path = write_enhanced_dicom([phase_image(1)], tmp_path / "c" / "scan" / "IM0001", modality="CT")
    ds = pydicom.dcmread(path)
    ds.compress(RLELossless)
    ds.save_as(path)
    cases, _ = discover_cohort(tmp_path / "c")
    assert cases["scan"].frames == ["00"]
    frame = load_frame(cases["scan"].images[0])
    np.testing.assert_array_equal(sitk.GetArrayFromImage(frame), sitk.GetArrayFromImage(phase_image(1)))


def test_a_multiframe_file_without_frame_geometry_is_refused(tmp_path):
    import pydicom
    path = write_enhanced_dicom([phase_image(0)], tmp_path / "c" / "case" / "IM0001")
    ds = pydicom.dcmread(path)
    del ds.PerFrameFunctionalGroupsSequence[3].PlanePositionSequence
    ds.save_as(path)
    cases, problems = discover_cohort(tmp_path / "c")
    assert "case" not in cases and "frame 4" in problems[0].message and "no position" in problems[0].message


def test_a_malformed_header_fails_its_case_only(tmp_path, monkeypatch):
    write_dicom_series(phase_image(0), tmp_path / "c" / "good")
    import pydicom
    bad = write_dicom_series(phase_image(1), tmp_path / "c" / "bad") / "slice0004.dcm"
    ds = pydicom.dcmread(bad)
    ds.ImagePositionPatient = [1.5, 2.0]                     # two numbers
    ds.save_as(bad)
    write_dicom_series(phase_image(2), tmp_path / "c" / "odd")
    cases, problems = discover_cohort(tmp_path / "c")
    assert "good" in cases and "odd" in cases
    assert [p.case for p in problems] == ["bad"] and "malformed ImagePositionPatient" in problems[0].message
    # an unexpected failure inside a library is reported for that case, the others go on
    real = dicomio.phase_count

    def flaky(folder, *args):
        if str(folder).endswith("odd"):
            raise RuntimeError("library hiccup")
        return real(folder, *args)
    monkeypatch.setattr(dicomio, "phase_count", flaky)
    cases, problems = discover_cohort(tmp_path / "c")
    assert "good" in cases and sorted(p.case for p in problems) == ["bad", "odd"]
    assert "RuntimeError: library hiccup" in [p for p in problems if p.case == "odd"][0].message


def test_multiframe_pixels_pydicom_cannot_decode_are_read_by_gdcm(tmp_path, monkeypatch):
    from heartmodel import dicom_enhanced

    def no_decoder(*args, **kwargs):
        raise NotImplementedError("no decoder for JPEG 2000")
    monkeypatch.setattr(dicom_enhanced, "iter_pixels", no_decoder)
    write_enhanced_dicom([phase_image(p) for p in range(2)], tmp_path / "c" / "ct" / "IM0001",
                         modality="CT", rescale=(1.0, -1024.0))
    cases, problems = discover_cohort(tmp_path / "c")
    assert not problems
    for phase, source in enumerate(cases["ct"].images):
        assert_is_phase(load_frame(source), phase)
    # frames that differ in rescale cannot go through GDCM's single rescale
    import pydicom
    path = tmp_path / "c" / "ct" / "IM0001"
    ds = pydicom.dcmread(path)
    ds.PerFrameFunctionalGroupsSequence[0].PixelValueTransformationSequence = pydicom.Sequence([pydicom.Dataset()])
    ds.PerFrameFunctionalGroupsSequence[0].PixelValueTransformationSequence[0].RescaleSlope = 2.0
    ds.PerFrameFunctionalGroupsSequence[0].PixelValueTransformationSequence[0].RescaleIntercept = 0.0
    ds.save_as(path)
    dicomio._phase_headers.cache_clear()
    with pytest.raises(InputError, match="differ in rescale"):
        dicomio.read_series(path.parent, 0)


@pytest.mark.parametrize("tilt_deg, storage", [(0.0, "series"), (18.0, "series"), (12.0, "multiframe")])
def test_a_gantry_tilted_series_lies_where_its_slices_say(tmp_path, caplog, tilt_deg, storage):
    """Each slice of a tilted series is shifted in its own plane: ITK alone would stack them straight."""
    ball = TiltedBall(tilt_deg)
    if storage == "series":
        folder = write_dicom_series(ball.image, tmp_path / "tilted", extra_tags=lambda n: {
            "0020|0032": "\\".join(f"{v:.6f}" for v in ball.slice_position(n))})
    else:
        folder = write_enhanced_dicom([ball.image], tmp_path / "tilted" / "IM0001", modality="CT",
                                      slice_position=ball.slice_position).parent

    with caplog.at_level("WARNING"):
        read = dicomio.read_series(folder)
    assert ("gantry-tilted" in caplog.text) == (tilt_deg > 0)
    ball.assert_read_in_place(read)
    assert np.allclose(read.GetDirection(), ball.image.GetDirection(), atol=1e-6)
