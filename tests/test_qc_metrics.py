"""QC metrics: tolerant readers of the stage outputs, tet measures, metrics.json of a case."""

import json
import os

import numpy as np
import pytest
import vtk
from vtk.util.numpy_support import vtk_to_numpy

from heartmodel.geometry.meshutil import to_unstructured_grid
from heartmodel.qc import meshstats, synthetic
from heartmodel.qc.metrics import STATUS_FIELDS, case_metrics, update_case_metrics, write_case_metrics
from heartmodel.qc.params import QCParams
from heartmodel.qc.sources import CasePaths, log_warnings, read_benchmarks, read_failures, read_volume_curve
from heartmodel.qc.status import case_status
from heartmodel.vtkio import read_mesh, write_mesh


def test_regular_tet_measures():
    points = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], float)
    tets = np.array([[0, 1, 2, 3]])
    assert np.allclose(meshstats.dihedral_angles_deg(points, tets), np.degrees(np.arccos(1 / 3)))
    assert meshstats.radius_ratio(points, tets)[0] == pytest.approx(1.0)
    assert abs(meshstats.signed_tet_volumes(points, tets)[0]) == pytest.approx(8 / 3)


def test_tet_measures_agree_with_brute_force_and_vtk():
    rng = np.random.default_rng(1)
    points, tets = synthetic.box_tets((0, 0, 0), cells=(3, 3, 2))
    points = points + rng.normal(0, 0.6, points.shape)
    grid = to_unstructured_grid(points, tets)
    quality = vtk.vtkMeshQuality()
    quality.SetInputData(grid)
    quality.SetTetQualityMeasureToRadiusRatio()
    quality.Update()
    vtk_ratio = vtk_to_numpy(quality.GetOutput().GetCellData().GetArray("Quality"))
    assert np.allclose(meshstats.radius_ratio(points, tets), vtk_ratio, rtol=1e-8)
    # dihedral angle of edge (i, j) = angle between the normals of the two faces at the edge
    p = points[tets]
    angles = meshstats.dihedral_angles_deg(points, tets)
    for e, ((i, j), (k, l)) in enumerate(zip(meshstats.EDGES, meshstats.OPPOSITE)):
        n1 = np.cross(p[:, j] - p[:, i], p[:, k] - p[:, i])
        n2 = np.cross(p[:, j] - p[:, i], p[:, l] - p[:, i])
        cos = np.einsum("ij,ij->i", n1, n2) / np.linalg.norm(n1, axis=1) / np.linalg.norm(n2, axis=1)
        assert np.allclose(angles[:, e], np.degrees(np.arccos(np.clip(cos, -1, 1))), atol=1e-8)


def test_readers_are_tolerant(tmp_path):
    paths = CasePaths(tmp_path, "c")
    assert read_failures(paths) == [] and read_benchmarks(paths) == {} and read_volume_curve(paths) is None
    (paths.status).mkdir(parents=True)
    (paths.status / "segment_frame03.failed").write_text("case 'c' stage 'segment' frame 03: no LV found\n")
    (paths.status / "trim.failed").write_text("")
    failures = {f.stage: f for f in read_failures(paths)}
    assert failures["segment"].frame == "03" and failures["segment"].reason == "no LV found"
    assert failures["trim"].reason == "(empty failure record)"
    paths.benchmarks.mkdir(parents=True)
    (paths.benchmarks / "tetmesh.tsv").write_text("s\th:m:s\tmax_rss\n3.5\t0:00:03\t120.0\n")
    (paths.benchmarks / "broken.tsv").write_text("garbage")
    assert read_benchmarks(paths) == {"tetmesh": {"s": 3.5, "max_rss_mb": 120.0}}
    (paths.root / "motion").mkdir()
    paths.volume_curve.write_text("time_s,frame,lv_volume_ml,ef\n0.0,0,120,55\n0.05,,118,\n0.1,1,90,\n0.15,,70,\n")
    curve = read_volume_curve(paths)
    assert curve.frames == {"00": 120.0, "01": 90.0} and curve.ef == pytest.approx(0.55)
    assert curve.volumes_ml == [120.0, 118.0, 90.0, 70.0]
    (tmp_path / "logs" / "c").mkdir(parents=True)
    (tmp_path / "logs" / "c" / "trim.log").write_text(
        "2026-01-01 10:00:00,000 INFO [trim:c] start\n2026-01-01 10:00:00,000 WARNING [trim:c] Ao cut moved to 30 mm\n")
    assert log_warnings(tmp_path / "logs", "c") == ["trim: Ao cut moved to 30 mm"]


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    root = tmp_path_factory.mktemp("qcm")
    synthetic.write_case(root / "results", root / "logs", "ts", n_frames=4)
    return root


def test_case_metrics_of_a_time_series(results):
    out = results / "results" / "ts" / "qc" / "metrics.json"
    write_case_metrics(results / "results", "ts", out, results / "logs")
    metrics = json.loads(out.read_text(encoding="utf-8"))
    volumes = metrics["lv_volume_ml"]
    assert list(volumes) == ["00", "01", "02", "03"]
    assert metrics["edv_ml"] == pytest.approx(max(volumes.values()))
    assert metrics["ef"] == pytest.approx(1 - min(volumes.values()) / max(volumes.values()))
    assert metrics["mesh"]["n_tets"] == 480 and metrics["mesh"]["n_inverted"] == 0
    # the moved frames shrink the box in z: the smallest tet is in the most contracted frame
    assert metrics["min_tet_volume_mm3"] == pytest.approx(metrics["motion"]["02"]["min_tet_volume_mm3"])
    assert metrics["min_tet_volume_mm3"] < metrics["mesh"]["min_volume_mm3"]
    assert metrics["caps"]["mitral"]["planarity_mm"] == pytest.approx(0, abs=1e-9)
    assert metrics["caps"]["mitral"]["area_mm2"] == pytest.approx(160.0)
    assert metrics["wall_time_s_per_rule"]["tetmesh"] == pytest.approx(12.25)
    assert metrics["wall_time_s_total"] == pytest.approx(12.25 + 4 * 1.5)
    assert any("trimming distance reduced" in w for w in metrics["warnings"])
    assert any("slice gap" in w for w in metrics["warnings"])
    assert metrics["trimming"]["trim"]["aortic_distance_mm"] == 30.0


def test_inverted_tets_in_a_frame_are_flagged(results, tmp_path):
    import shutil

    case = tmp_path / "results" / "ts"
    shutil.copytree(results / "results" / "ts", case)
    paths = CasePaths(tmp_path / "results", "ts")
    points, tets = meshstats.tets_of(read_mesh(paths.motion("01")))
    # push a corner of one tet through its opposite face
    points[tets[0, 3]] = points[tets[0, :3]].mean(axis=0) - 50 * np.cross(
        points[tets[0, 1]] - points[tets[0, 0]], points[tets[0, 2]] - points[tets[0, 0]])
    write_mesh(to_unstructured_grid(points, tets), paths.motion("01"))
    metrics = case_metrics(tmp_path / "results", "ts", tmp_path / "logs", QCParams())
    assert metrics["motion"]["01"]["n_inverted"] >= 1 and metrics["min_tet_volume_mm3"] < 0
    assert any("inverted tets" in f for f in metrics["flags"])


def test_light_metrics_of_a_failed_case(tmp_path):
    synthetic.write_case(tmp_path / "results", tmp_path / "logs", "bad", failed_stage="segment")
    metrics = case_metrics(tmp_path / "results", "bad", tmp_path / "logs", light=True)
    assert metrics["failures"][0]["stage"] == "segment" and "LV label missing" in metrics["failures"][0]["reason"]
    assert metrics["lv_volume_ml"] == {} and metrics["wall_time_s_total"] == pytest.approx(1.5)


def late_failure(tmp_path, results):
    """The 4-frame case failed while moving frame 02: model, caps and the other frames are there."""
    import shutil

    shutil.copytree(results / "results" / "ts", tmp_path / "results" / "late")
    paths = CasePaths(tmp_path / "results", "late")
    paths.motion("02").unlink()
    paths.volume_curve.unlink()
    paths.status.mkdir(exist_ok=True)
    (paths.status / "propagate_frame_frame02.failed").write_text(
        "case 'late' stage 'propagate_frame' frame 02: 3 inverted tets at the mitral rim\n")
    return paths


def test_a_failed_case_gets_a_record_with_its_failure_and_what_it_completed(results, tmp_path):
    paths = late_failure(tmp_path, results)
    returned = update_case_metrics(paths.results, "late", case_status(paths), tmp_path / "logs")
    record = json.loads(paths.metrics_json.read_text(encoding="utf-8"))
    assert record == returned
    assert list(record)[:6] == ["case", "status", "failed_stage", "failed_frame", "reason", "qc_failures"]
    assert (record["case"], record["status"], record["failed_stage"], record["failed_frame"]) == (
        "late", "failed", "propagate_frame", "02")
    assert record["reason"] == "3 inverted tets at the mitral rim" and record["qc_failures"] == []
    assert [(f["stage"], f["frame"]) for f in record["failures"]] == [("propagate_frame", "02")]
    # every stage before the failure is measured: the mesh and caps, the frames that did move
    assert record["mesh"]["n_tets"] == 480 and record["caps"]["mitral"]["area_mm2"] == pytest.approx(160.0)
    assert record["surface"]["n_triangles"] > 0 and record["trimming"]["trim"]["aortic_distance_mm"] == 30.0
    assert sorted(record["motion"]) == ["00", "01", "03"]
    assert record["lv_volume_source"] == "reference.json" and len(record["lv_volume_ml"]) == 4
    assert record["reference_frame"] == "00" and record["ef"] > 0.3
    assert record["wall_time_s_per_rule"]["tetmesh"] == pytest.approx(12.25)
    # nothing changed: not measured or written again
    mtime = paths.metrics_json.stat().st_mtime_ns
    assert update_case_metrics(paths.results, "late", case_status(paths), tmp_path / "logs") == record
    assert paths.metrics_json.stat().st_mtime_ns == mtime


def test_a_failed_case_is_measured_again_when_its_results_change(results, tmp_path):
    paths = late_failure(tmp_path, results)
    update_case_metrics(paths.results, "late", case_status(paths), tmp_path / "logs")
    old = paths.metrics_json.stat().st_mtime_ns
    paths.motion("03").unlink()                                         # rerun: frame 03 failed too
    (paths.status / "propagate_frame_frame03.failed").write_text("case 'late' stage 'propagate_frame' frame 03: x\n")
    os.utime(paths.status / "propagate_frame_frame03.failed", ns=(old + 10**9, old + 10**9))
    record = update_case_metrics(paths.results, "late", case_status(paths), tmp_path / "logs")
    assert sorted(record["motion"]) == ["00", "01"] and record["reason"].endswith("(+1 more failure(s))")


def test_an_ok_case_keeps_the_file_qc_metrics_wrote(results, tmp_path):
    import shutil

    shutil.copytree(results / "results" / "ts", tmp_path / "results" / "ts")
    paths = CasePaths(tmp_path / "results", "ts")
    written = write_case_metrics(paths.results, "ts", paths.metrics_json, tmp_path / "logs")
    assert written["status"] == "ok" and written["failed_stage"] == written["reason"] == ""
    before = paths.metrics_json.read_bytes()
    assert update_case_metrics(paths.results, "ts", case_status(paths), tmp_path / "logs") == written
    assert paths.metrics_json.read_bytes() == before
    # a file from before the status fields: they are added, the metrics and the time stamp kept
    legacy = {k: v for k, v in written.items() if k not in STATUS_FIELDS}
    paths.metrics_json.write_text(json.dumps(legacy))
    os.utime(paths.metrics_json, ns=(10**18, 10**18))
    assert update_case_metrics(paths.results, "ts", case_status(paths), tmp_path / "logs") == written
    assert json.loads(paths.metrics_json.read_text()) == written and paths.metrics_json.stat().st_mtime_ns == 10**18
    # a later stage failed after qc_metrics had run: the case's record says so
    paths.status.mkdir(exist_ok=True)
    (paths.status / "simulation_input.failed").write_text("case 'ts' stage 'simulation_input': no template\n")
    record = update_case_metrics(paths.results, "ts", case_status(paths), tmp_path / "logs")
    assert (record["status"], record["failed_stage"], record["reason"]) == ("failed", "simulation_input", "no template")
    assert record["mesh"] == written["mesh"] and json.loads(paths.metrics_json.read_text()) == record


def test_a_record_written_after_qc_metrics_failed_leaves_that_rule_to_run_again(results, tmp_path):
    import shutil

    shutil.copytree(results / "results" / "ts", tmp_path / "results" / "ts")
    paths = CasePaths(tmp_path / "results", "ts")
    paths.metrics_json.unlink(missing_ok=True)                           # the failed job left none
    paths.status.mkdir(exist_ok=True)
    (paths.status / "qc_metrics.failed").write_text("case 'ts' stage 'qc_metrics': MemoryError\n")
    record = update_case_metrics(paths.results, "ts", case_status(paths), tmp_path / "logs")
    assert record["status"] == "ok" and record["qc_failures"] == ["qc_metrics: MemoryError"]
    assert record["mesh"]["n_tets"] == 480
    # Snakemake reruns a rule whose output is older than an input; the next summary keeps it so
    inputs = (paths.volume_mesh, paths.surface, paths.mesh_json, paths.reference_json, paths.volume_curve)
    stamp = paths.metrics_json.stat().st_mtime_ns
    assert stamp < max(p.stat().st_mtime_ns for p in inputs)
    update_case_metrics(paths.results, "ts", case_status(paths), tmp_path / "logs")
    assert paths.metrics_json.stat().st_mtime_ns == stamp
    # and the rule's own record leaves out its earlier failure (removed when the job succeeds)
    rewritten = write_case_metrics(paths.results, "ts", paths.metrics_json, tmp_path / "logs")
    assert rewritten["qc_failures"] == [] and not [f for f in rewritten["failures"] if f["stage"] == "qc_metrics"]
