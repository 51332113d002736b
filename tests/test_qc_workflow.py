"""The QC rules inside Snakemake: lint-clean, and a real run from stage outputs to the report.

The stage rules are being written by others, so the run uses a small Snakefile that includes
only `common.smk` and `qc.smk`, on results folders shaped like the stage outputs.
"""

import json
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
import SimpleITK as sitk

from heartmodel.imageio import write_image
from heartmodel.qc import synthetic

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def workflow(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("qcflow")
    cohort = tmp / "cohort"
    grid = synthetic.frame_grid()
    for case, frames in (("cycle", 2),):          # one case keeps the run short: 7 jobs
        for f in range(frames):
            write_image(sitk.Cast(grid, sitk.sitkInt16), cohort / case / f"phase{f}.nii.gz")
        synthetic.write_case(tmp / "results", tmp / "logs", case, n_frames=frames, truth_dir=tmp / "truth")
    (cohort / "empty").mkdir()                    # a discovery problem
    snakefile = tmp / "Snakefile"
    snakefile.write_text(
        f'configfile: "{ROOT}/config/config.yaml"\n'
        f'include: "{ROOT}/workflow/rules/common.smk"\n'
        f'include: "{ROOT}/workflow/rules/qc.smk"\n\n'
        "rule all:\n    input:\n        [p for c in CASES for p in QC_OUTPUTS[c]] + QC_COHORT_OUTPUTS,\n"
        "    default_target: True\n")
    overrides = tmp / "overrides.yaml"
    overrides.write_text(json.dumps({"cohort": str(cohort), "results": str(tmp / "results"),
                                     "logs": str(tmp / "logs"),
                                     "qc": {"truth_dir": str(tmp / "truth"), "renderer": "matplotlib",
                                            "figure_dpi": 50}}))
    return tmp, snakefile, overrides


def run(workflow, *args, check=True):
    tmp, snakefile, overrides = workflow
    proc = subprocess.run([sys.executable, "-m", "snakemake", "-s", str(snakefile), "--configfile", str(overrides),
                           "--cores", "2", *args], cwd=ROOT, capture_output=True, text=True,
                          encoding="utf-8", errors="replace", timeout=600)
    if check and proc.returncode:
        raise AssertionError(proc.stdout[-3000:] + proc.stderr[-6000:])
    return proc


def test_qc_rules_are_lint_clean(workflow):
    proc = run(workflow, "--lint", check=False)
    lints = [line for line in (proc.stdout + proc.stderr).splitlines() if line.startswith("Lints for") and
             ("qc.smk" in line or "rule qc_" in line or "rule cohort_summary" in line)]
    assert not lints, proc.stdout[-4000:]


@pytest.mark.slow
def test_run_writes_every_qc_output_and_the_report(workflow):
    tmp, _, _ = workflow
    run(workflow)
    results = tmp / "results"
    for name in ["overlay.png", "model.png", "tet_quality.png", "volume_curve.png", "metrics.json", "evaluation.csv"]:
        assert (results / "cycle" / "qc" / name).stat().st_size > 0, name
    assert (tmp / "logs" / "cycle" / "qc_metrics.log").exists()
    summary = pd.read_csv(results / "cohort_summary.csv").set_index("case")
    assert summary.loc["cycle", "status"] == "ok" and summary.loc["cycle", "n_frames"] == 2
    assert summary.loc["empty", "status"] == "failed" and summary.loc["empty", "failed_stage"] == "discovery"
    evaluation = pd.read_csv(results / "evaluation.csv", dtype={"frame": str})
    assert set(evaluation["frame"]) == {"00", "01"} and evaluation["dice"].gt(0.5).all()
    page = (results / "report.html").read_text(encoding="utf-8")
    assert page.count('<tr class="case-row"') == 2 and page.count("data:image/png;base64,") == 4
    metrics = json.loads((results / "cycle" / "qc" / "metrics.json").read_text(encoding="utf-8"))
    assert metrics["status"] == "ok"
    hours = metrics["simulation"]["estimated_hours_per_cycle"]        # the solver's cost, stated
    assert hours > 0 and summary.loc["cycle", "solver_hours_per_cycle"] == pytest.approx(hours)
    assert "estimated solver time per cycle (h)" in page
    # the summary's pass over every case's metrics.json leaves Snakemake nothing to rerun
    dry = run(workflow, "-n")
    assert "Nothing to be done" in dry.stdout + dry.stderr, dry.stdout[-3000:]


HANDLER = """
from heartmodel.qc.params import QCParams
from heartmodel.qc.summary import write_cohort_summary


def write_qc_summary():
    try:
        write_cohort_summary(RESULTS, CASES, COHORT_PROBLEMS, f"{RESULTS}/cohort_summary.csv",
                             f"{RESULTS}/report.html", logs_dir=LOGS, params=QCParams.from_config(config.get("qc")),
                             out_evaluation=QC_EVALUATION or None)
    except Exception as exc:  # the summary must never hide the run's own error
        print(f"WARNING: cohort summary not written: {exc}", file=sys.stderr)


onsuccess:
    write_qc_summary()


onerror:
    write_qc_summary()
"""


@pytest.mark.slow
def test_onerror_handler_writes_the_summary_when_a_case_fails(tmp_path):
    """The handler snippet given to the lead: after a failed run the summary names the stage,
    and every case has its qc/metrics.json, the failed one written by the handler."""
    cohort = tmp_path / "cohort"
    for case in ("broken", "fine"):
        write_image(sitk.Cast(synthetic.frame_grid(), sitk.sitkInt16), cohort / case / "image.nii.gz")
        synthetic.write_case(tmp_path / "results", tmp_path / "logs", case, n_frames=1)
    (tmp_path / "results" / "broken" / "mesh-complete" / "mesh-complete.mesh.vtu").unlink()
    snakefile = tmp_path / "Snakefile"
    snakefile.write_text(
        f'configfile: "{ROOT}/config/config.yaml"\n'
        f'include: "{ROOT}/workflow/rules/common.smk"\n'
        f'include: "{ROOT}/workflow/rules/qc.smk"\n'
        + HANDLER +
        "\nrule all:\n    input:\n        f\"{RESULTS}/broken/mesh-complete/mesh-complete.mesh.vtu\",\n"
        "        f\"{RESULTS}/fine/qc/metrics.json\",\n\n"
        "rule fail_tetmesh:\n    output:\n        f\"{RESULTS}/{{case}}/mesh-complete/mesh-complete.mesh.vtu\",\n"
        "    run:\n"
        "        from heartmodel.atomic import write_text\n"
        "        from heartmodel.stage import failure_marker\n"
        "        write_text(failure_marker(RESULTS, wildcards.case, 'tetmesh'),\n"
        "                   f\"case '{wildcards.case}' stage 'tetmesh': fTetWild gave no tets\")\n"
        "        raise ValueError('tetmesh failed')\n")
    overrides = tmp_path / "overrides.yaml"
    overrides.write_text(json.dumps({"cohort": str(cohort), "results": str(tmp_path / "results"),
                                     "logs": str(tmp_path / "logs")}))
    proc = run((tmp_path, snakefile, overrides), "--keep-going", check=False)
    assert proc.returncode != 0, proc.stderr[-3000:]
    summary = pd.read_csv(tmp_path / "results" / "cohort_summary.csv").set_index("case")
    assert summary.loc["broken", "status"] == "failed" and summary.loc["broken", "failed_stage"] == "tetmesh"
    assert summary.loc["broken", "reason"] == "fTetWild gave no tets"
    assert "fTetWild gave no tets" in (tmp_path / "results" / "report.html").read_text(encoding="utf-8")
    records = {case: json.loads((tmp_path / "results" / case / "qc" / "metrics.json").read_text(encoding="utf-8"))
               for case in ("broken", "fine")}
    broken, fine = records["broken"], records["fine"]
    assert (broken["status"], broken["failed_stage"]) == ("failed", "tetmesh")
    assert broken["reason"] == "fTetWild gave no tets"
    # the stages before tetmesh completed: their metrics are there, the tet mesh's are not
    assert broken["reference_frame"] == "00" and broken["lv_volume_source"] == "reference.json"
    assert broken["edv_ml"] > 0 and broken["surface"]["n_triangles"] > 0 and "mesh" not in broken
    assert broken["trimming"]["trim"]["aortic_distance_mm"] == 30.0
    assert (fine["status"], fine["failed_stage"], fine["reason"], fine["qc_failures"]) == ("ok", "", "", [])
    assert fine["mesh"]["n_tets"] == 480 and (tmp_path / "logs" / "fine" / "qc_metrics.log").exists()  # the rule's
    assert summary.loc["fine", "status"] == "ok"
