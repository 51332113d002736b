"""QC metrics: tolerant readers of the stage outputs, tet measures, metrics.json of a case."""

import json

import numpy as np
import pytest
import vtk
from vtk.util.numpy_support import vtk_to_numpy

from heartmodel.qc import meshstats, synthetic
from heartmodel.qc.metrics import case_metrics, write_case_metrics
from heartmodel.qc.params import QCParams
from heartmodel.qc.sources import CasePaths, log_warnings, read_benchmarks, read_failures, read_volume_curve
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
    grid = synthetic.unstructured(points, tets)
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
    write_mesh(synthetic.unstructured(points, tets), paths.motion("01"))
    metrics = case_metrics(tmp_path / "results", "ts", tmp_path / "logs", QCParams())
    assert metrics["motion"]["01"]["n_inverted"] >= 1 and metrics["min_tet_volume_mm3"] < 0
    assert any("inverted tets" in f for f in metrics["flags"])


def test_light_metrics_of_a_failed_case(tmp_path):
    synthetic.write_case(tmp_path / "results", tmp_path / "logs", "bad", failed_stage="segment")
    metrics = case_metrics(tmp_path / "results", "bad", tmp_path / "logs", light=True)
    assert metrics["failures"][0]["stage"] == "segment" and "LV label missing" in metrics["failures"][0]["reason"]
    assert metrics["lv_volume_ml"] == {} and metrics["wall_time_s_total"] == pytest.approx(1.5)
