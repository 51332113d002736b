"""Cohort summary and report: every case appears, failed ones with their stage and reason."""

import json
import re
import shutil
from pathlib import Path

import pandas as pd
import pytest

from heartmodel.cohort import CohortProblem
from heartmodel.qc import evaluation, figures, synthetic
from heartmodel.qc.metrics import case_record, write_case_metrics
from heartmodel.qc.params import QCParams
from heartmodel.qc.sources import CasePaths, read_volume_curve
from heartmodel.qc.summary import write_cohort_summary

FAST = QCParams(renderer="matplotlib", figure_dpi=50)


def build_cohort(root: Path) -> tuple[dict, list]:
    """ok time series (with truth), ok single frame, a failed, an unfinished case, a discovery problem."""
    results, logs, truth = root / "results", root / "logs", root / "truth"
    synthetic.write_case(results, logs, "ok_cycle", n_frames=4, truth_dir=truth)
    synthetic.write_case(results, logs, "ok_single", n_frames=1)
    synthetic.write_case(results, logs, "bad_seg", failed_stage="segment", reason="no LV found in frame 00")
    synthetic.write_case(results, logs, "halfway", n_frames=1)
    shutil.rmtree(results / "halfway" / "mesh-complete")          # killed while meshing
    for case in ("ok_cycle", "ok_single"):
        paths = CasePaths(results, case)
        metrics = write_case_metrics(results, case, paths.metrics_json, logs, FAST)
        figures.overlay_figure(paths.image("00"), paths.segmentation("00"), paths.cleanup("00"),
                               paths.qc / "overlay.png", FAST)
        figures.model_figure(paths.surface, paths.qc / "model.png", FAST)
        figures.tet_quality_figure(paths.volume_mesh, paths.qc / "tet_quality.png", FAST)
        if case == "ok_cycle":
            figures.volume_curve_figure(metrics, paths.qc / "volume_curve.png", FAST, curve=read_volume_curve(paths))
    evaluation.write_case_evaluation(evaluation.evaluate_case(results, "ok_cycle", truth / "ok_cycle",
                                                              logs_dir=logs), results / "ok_cycle" / "qc")
    cases = {"ok_cycle": {"modality": "CT", "frames": ["00", "01", "02", "03"]},
             "ok_single": {"modality": "MR", "frames": ["00"]},
             "bad_seg": {"modality": "CT", "frames": ["00"]}, "halfway": {"modality": "CT", "frames": ["00"]}}
    problems = [CohortProblem("broken dicom", "/data/broken dicom", "illegal case name: use letters, digits")]
    return cases, problems


@pytest.fixture(scope="module")
def cohort(tmp_path_factory):
    root = tmp_path_factory.mktemp("cohort")
    cases, problems = build_cohort(root)
    rows = write_cohort_summary(root / "results", cases, problems, root / "results" / "cohort_summary.csv",
                                root / "results" / "report.html", logs_dir=root / "logs", params=FAST,
                                out_evaluation=root / "results" / "evaluation.csv")
    return root, rows


def test_summary_has_one_row_per_case_with_status_stage_and_reason(cohort):
    root, _ = cohort
    table = pd.read_csv(root / "results" / "cohort_summary.csv", dtype={"failed_frame": str}).set_index("case")
    assert list(table.index) == ["broken dicom", "ok_cycle", "ok_single", "bad_seg", "halfway"]
    assert table.loc["ok_cycle", "status"] == "ok" and table.loc["ok_single", "status"] == "ok"
    assert table.loc["bad_seg", "status"] == "failed" and table.loc["bad_seg", "failed_stage"] == "segment"
    assert table.loc["bad_seg", "failed_frame"] == "00"
    assert table.loc["bad_seg", "reason"] == "no LV found in frame 00"
    assert table.loc["broken dicom", "failed_stage"] == "discovery"
    assert "illegal case name" in table.loc["broken dicom", "reason"]
    assert table.loc["halfway", "status"] == "incomplete" and "mesh-complete" in table.loc["halfway", "reason"]
    assert table.loc["ok_cycle", "ef"] == pytest.approx(0.48, abs=0.05)
    assert table.loc["ok_cycle", "n_tets"] == 480 and table.loc["ok_cycle", "lv_dice"] > 0.8
    assert table.loc["bad_seg", "wall_time_s"] == pytest.approx(1.5)     # failed cases keep their timings
    assert (root / "results" / "evaluation.csv").exists()


def test_every_case_of_the_cohort_gets_a_metrics_json_with_its_status(cohort):
    root, _ = cohort
    results = root / "results"
    records = {case: json.loads((results / case / "qc" / "metrics.json").read_text(encoding="utf-8"))
               for case in ("ok_cycle", "ok_single", "bad_seg", "halfway")}
    assert {c: r["status"] for c, r in records.items()} == {
        "ok_cycle": "ok", "ok_single": "ok", "bad_seg": "failed", "halfway": "incomplete"}
    bad = records["bad_seg"]
    assert (bad["failed_stage"], bad["failed_frame"], bad["reason"]) == ("segment", "00", "no LV found in frame 00")
    assert bad["frames"] == ["00"] and bad["wall_time_s_total"] == pytest.approx(1.5)   # what it did complete
    halfway = records["halfway"]                                  # killed while meshing: everything before it
    assert "mesh-complete" in halfway["reason"] and halfway["failed_stage"] == ""
    assert halfway["reference_frame"] == "00" and halfway["surface"]["n_triangles"] > 0 and "mesh" not in halfway
    # an ok case keeps the file the qc_metrics rule wrote
    assert records["ok_cycle"] == case_record(results, "ok_cycle", root / "logs", FAST)
    assert records["ok_cycle"]["mesh"]["n_tets"] == 480 and records["ok_cycle"]["reason"] == ""
    assert not (results / "broken dicom").exists()               # no plain folder name: no results folder


def test_report_is_one_file_with_embedded_figures_and_every_case(cohort):
    root, _ = cohort
    page = (root / "results" / "report.html").read_text(encoding="utf-8")
    rows = re.findall(r'<tr class="case-row" data-case="([^"]+)" data-status="([^"]+)"', page)
    assert [r[0] for r in rows] == ["broken dicom", "ok_cycle", "ok_single", "bad_seg", "halfway"]
    images = re.findall(r'<img [^>]*src="([^"]+)"', page)
    assert len(images) == 4 + 3 and all(src.startswith("data:image/png;base64,") for src in images)
    assert "no LV found in frame 00" in page and "stage segment" in page
    assert 'src="http' not in page and "<script" not in page          # opens offline, nothing external


def test_summary_survives_broken_inputs_and_qc_failures(cohort, tmp_path):
    root, _ = cohort
    shutil.copytree(root / "results", tmp_path / "results")
    (tmp_path / "results" / "ok_single" / "qc" / "metrics.json").write_text("{not json")
    marker = tmp_path / "results" / "ok_cycle" / "status" / "qc_overlay.failed"
    marker.parent.mkdir(exist_ok=True)
    marker.write_text("case 'ok_cycle' stage 'qc_overlay': MemoryError\n")
    rows = write_cohort_summary(tmp_path / "results", None, [], logs_dir=root / "logs", params=FAST)
    by_case = {r["case"]: r for r in rows}
    assert by_case["ok_single"]["status"] == "ok"                      # recomputed from the stage outputs
    record = json.loads((tmp_path / "results" / "ok_single" / "qc" / "metrics.json").read_text(encoding="utf-8"))
    assert record["status"] == "ok" and record["mesh"]["n_tets"] == 480   # ... and written again
    assert by_case["ok_cycle"]["status"] == "ok" and "QC failed (qc_overlay" in by_case["ok_cycle"]["flags"]
    assert by_case["bad_seg"]["status"] == "failed"
    assert (tmp_path / "results" / "report.html").stat().st_size > 1000
