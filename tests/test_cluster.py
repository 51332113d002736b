"""Cluster execution: the profiles, the checks of the cluster test, and a real Slurm run.

The Slurm test (`@pytest.mark.slurm`) runs tests/cluster/run_slurm_test.sh --pipeline, which
installs slurm-wlm/munge if needed, starts a one-node cluster, runs the whole workflow on two
small phantom cases (every rule, from preprocessing to solver input and QC) through
profiles/slurm and compares with a local run. It runs by default
wherever it can (Linux, root, Slurm+munge installed or apt-get to install them) and skips
with the reason otherwise; `-m "not slurm"` or HEARTMODEL_SKIP_SLURM=1 leave it out.
See docs/cluster.md.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import SimpleITK as sitk

from workflow_runner import ROOT, planned_jobs

sys.path.insert(0, str(ROOT / "tests" / "cluster"))
from check_submissions import check  # noqa: E402
from compare_results import compare_trees  # noqa: E402
from make_cohort import LAYOUT, make_cohort  # noqa: E402

SCRIPT = ROOT / "tests" / "cluster" / "run_slurm_test.sh"
SLURM_TOOLS = ("sbatch", "squeue", "scontrol", "sinfo", "slurmctld", "slurmd", "munged", "mungekey")
SYSTEM_CONF = Path("/etc/slurm/slurm.conf")
# Normal run ~5 min on 2 cores: install (~20 s on a fresh machine) + start + the Slurm run (~3-5 min,
# the local run beside it). The limits are safety nets against a hang, far above that (CI allows
# 90 min for the whole suite), not timed assertions: the time taken is printed, and speed is
# measured by the script's timings (--summary: timings_s), not by these limits.
SLURM_TEST_TIMEOUT_S = 40 * 60
SNAKEMAKE_RUN_TIMEOUT_S = 30 * 60   # each Snakemake run inside the script (its --timeout)
# Every rule that runs code, from images to solver input and QC: each must go through sbatch.
PIPELINE_RULES = {"preprocess_frame", "network_input", "segment", "import_labels", "cleanup", "reference_frame",
                  "surface", "trim", "remesh", "tetmesh", "export_mesh", "mesh_quality", "register_frames",
                  "propagate_frame", "interpolate_motion", "simulation_input", "qc_overlay", "qc_model_figure",
                  "qc_tet_quality", "qc_volume_curve", "qc_metrics"}
# Rules Snakemake runs in the main process (localrules: no script, or a few lines of Python).
LOCAL_RULES = {"all", "select_segmentation", "cohort_summary", "modality"}


# --- profiles ------------------------------------------------------------------------------

def stage_targets(results: str) -> list[str]:
    """Every frame of the generated cohort in physical space, and one network input: both
    preprocessing rules, both cases, 4 jobs (the full pipeline would not stay quick)."""
    return [f"{results}/{case}/images/frame{i:02d}.nii.gz" for case, names in LAYOUT.items()
            for i in range(len(names))] + [f"{results}/single/network/frame00.nii.gz"]


def dry_run(tmp_path, cohort, *options):
    targets = stage_targets(str(tmp_path / "results"))
    # Targets first: --config takes every word after it.
    proc = subprocess.run(
        [sys.executable, "-m", "snakemake", *targets, "-n", *options, "--config", f"results={tmp_path / 'results'}",
         f"logs={tmp_path / 'logs'}", f"cohort={cohort}"], cwd=ROOT, capture_output=True, text=True,
        encoding="utf-8", errors="replace", timeout=300)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    return proc.stdout + proc.stderr


def test_default_profile_is_used_and_slurm_profile_plans_the_same_jobs(tmp_path):
    cohort = tmp_path / "cohort"
    make_cohort(cohort)
    local = dry_run(tmp_path, cohort)
    assert "Using workflow specific profile profiles/default" in local
    # Every key of profiles/slurm must be a real option: a misspelt one fails the parse.
    cluster = dry_run(tmp_path, cohort, "--workflow-profile", "profiles/slurm")
    assert "Using workflow specific profile profiles/slurm" in cluster
    assert planned_jobs(cluster) == planned_jobs(local) == {"preprocess_frame": 3, "network_input": 1}


# --- the checks the cluster test relies on ---------------------------------------------------

DRY_RUN = """Job stats:
job                 count
----------------  -------
preprocess_frame        2
all                     1
total                   3
"""
RUN = """SLURM run ID: abc-1
rule preprocess_frame:
Job 1 has been submitted with SLURM jobid 11 (log: x/11.log).
rule preprocess_frame:
Job 2 has been submitted with SLURM jobid 12 (log: x/12.log).
localrule all:
"""
CTLD = ("[t] _slurm_rpc_submit_batch_job: JobId=11 InitPrio=1 usec=1\n"
        "[t] _slurm_rpc_submit_batch_job: JobId=12 InitPrio=1 usec=1\n")
SLURMD = ("[t] launch task StepId=11.0 request from UID:0\n"
          "[t] launch task StepId=12.0 request from UID:0\n")


def scontrol_line(job_id, wildcards, state="COMPLETED", exit_code="0:0", name="abc-1", unit="rule_preprocess_frame"):
    return (f"JobId={job_id} JobName={name} JobState={state} ExitCode={exit_code} "
            f"Comment=rule_preprocess_frame_wildcards_{wildcards}  StdOut=/l/{unit}/{wildcards}/{job_id}.log\n")


SCONTROL = scontrol_line(11, "a_00") + scontrol_line(12, "b_00") + scontrol_line(5, "a_00", name="older-run")


def test_submission_check_accepts_one_completed_sbatch_job_per_cluster_job():
    report = check(DRY_RUN, RUN, CTLD, SLURMD, SCONTROL)
    assert report["ok"], report["problems"]
    assert report["expected_cluster_jobs"] == {"preprocess_frame": 2}
    assert report["local_rules"] == ["all"] and report["slurm_jobs"] == {"rule preprocess_frame": 2}


def test_submission_check_counts_a_group_job_as_one_submission():
    run = ("SLURM run ID: abc-1\nGroup job frameprep (jobs in lexicogr. order):\n"
           "    rule preprocess_frame:\n    rule preprocess_frame:\n"
           "Job e11f has been submitted with SLURM jobid 11 (log: x/11.log).\nlocalrule all:\n")
    group = scontrol_line(11, "", unit="group_frameprep_preprocess_frame")
    report = check(DRY_RUN, run, CTLD.splitlines(True)[0], SLURMD, group)
    assert report["ok"], report["problems"]
    assert report["group_jobs"] == 1 and report["sbatch_submissions"] == 1
    # The same group job seen as two submissions is wrong.
    assert not check(DRY_RUN, run, CTLD, SLURMD, group)["ok"]


@pytest.mark.parametrize("what, texts", [
    ("a job that never reached sbatch", dict(ctld=CTLD.splitlines(True)[0], scontrol=scontrol_line(11, "a_00"))),
    ("a failed job", dict(scontrol=scontrol_line(11, "a_00") + scontrol_line(12, "b_00", "FAILED", "1:0"))),
    ("a job without its srun step", dict(slurmd=SLURMD.splitlines(True)[0])),
    ("a planned job never sent to the cluster",
     dict(run=RUN.replace("rule preprocess_frame:\nJob 2 has been submitted with SLURM jobid 12 (log: x/12.log).\n",
                          ""),
          ctld=CTLD.splitlines(True)[0], scontrol=scontrol_line(11, "a_00"))),
    ("a job resubmitted (retry)", dict(ctld=CTLD + CTLD.splitlines(True)[1].replace("12", "13"),
                                       scontrol=SCONTROL + scontrol_line(13, "b_00"))),
])
def test_submission_check_reports_what_is_missing(what, texts):
    report = check(DRY_RUN, texts.get("run", RUN), texts.get("ctld", CTLD), texts.get("slurmd", SLURMD),
                   texts.get("scontrol", SCONTROL))
    assert not report["ok"] and report["problems"], what


def test_result_comparison_finds_value_geometry_and_missing_file_differences(tmp_path):
    make_cohort(tmp_path / "a", seed=3)
    shutil.copytree(tmp_path / "a", tmp_path / "b")
    (tmp_path / "b" / "single" / "benchmarks").mkdir()
    (tmp_path / "b" / "single" / "benchmarks" / "t.tsv").write_text("s\n1.0\n")  # timings: ignored
    assert compare_trees(tmp_path / "a", tmp_path / "b")["ok"]

    # The same voxels re-encoded (other pixel-data compression) still count as equal.
    path = tmp_path / "b" / "frames" / "phase1.nii.gz"
    sitk.WriteImage(sitk.ReadImage(str(path)), str(path), useCompression=False)
    report = compare_trees(tmp_path / "a", tmp_path / "b")
    assert report["ok"] and "frames/phase1.nii.gz" in report["equal_values"] + report["byte_identical"]

    image = sitk.ReadImage(str(path))
    array = sitk.GetArrayFromImage(image)
    array[1, 2, 3] += 1.0
    changed = sitk.GetImageFromArray(array)
    changed.CopyInformation(image)
    sitk.WriteImage(changed, str(path))
    moved = sitk.ReadImage(str(tmp_path / "b" / "single" / "volume.nii.gz"))
    moved.SetOrigin(tuple(np.add(moved.GetOrigin(), (0.0, 0.0, 0.01))))
    sitk.WriteImage(moved, str(tmp_path / "b" / "single" / "volume.nii.gz"))
    (tmp_path / "b" / "frames" / "phase2.nii.gz").unlink()
    report = compare_trees(tmp_path / "a", tmp_path / "b")
    assert not report["ok"]
    assert "voxel values" in report["different"]["frames/phase1.nii.gz"]
    assert "Origin" in report["different"]["single/volume.nii.gz"]
    assert report["only_in_first"] == ["frames/phase2.nii.gz"]


def test_result_comparison_of_meshes_checks_points_connectivity_and_tags(tmp_path):
    import pyvista as pv

    surface = pv.Sphere(theta_resolution=8, phi_resolution=8)
    surface.cell_data["ModelFaceID"] = np.ones(surface.n_cells, dtype=np.int32)
    for side in ("a", "b"):
        (tmp_path / side / "case" / "model").mkdir(parents=True)
    surface.save(tmp_path / "a" / "case" / "model" / "remeshed.vtp")
    surface.save(tmp_path / "b" / "case" / "model" / "remeshed.vtp", binary=False)  # other bytes, same mesh
    report = compare_trees(tmp_path / "a", tmp_path / "b")
    assert report["ok"] and report["equal_values"] == ["case/model/remeshed.vtp"]

    for change, message in [("tag", "ModelFaceID"), ("faces", "connectivity"), ("points", "coordinates")]:
        other = surface.copy()
        if change == "tag":
            other.cell_data["ModelFaceID"][0] = 2
        elif change == "faces":
            faces = other.faces.reshape(-1, 4).copy()
            faces[0, 1:] = faces[0, [2, 1, 3]]  # one triangle flipped
            other.faces = faces.ravel()
        else:
            other.points[0] += 0.01
        other.save(tmp_path / "b" / "case" / "model" / "remeshed.vtp")
        assert message in compare_trees(tmp_path / "a", tmp_path / "b")["different"]["case/model/remeshed.vtp"]


# --- the real thing ---------------------------------------------------------------------------

def slurm_unavailable_reason() -> str | None:
    if os.environ.get("HEARTMODEL_SKIP_SLURM") == "1":
        return "HEARTMODEL_SKIP_SLURM=1"
    if not sys.platform.startswith("linux"):
        return "the Slurm test needs Linux"
    if os.geteuid() != 0:
        return "the Slurm test needs root (it installs slurm-wlm/munge and runs slurmctld/slurmd)"
    if not shutil.which("apt-get") and not all(shutil.which(t) or Path("/usr/sbin", t).exists()
                                               for t in SLURM_TOOLS):
        return "the Slurm test needs Slurm and munge installed, or apt-get to install them"
    return None


def run_script(args: list[str], timeout: float) -> tuple[int, str]:
    """Run the cluster script in its own process group. On timeout TERM that group: the script's
    EXIT trap stops its Snakemake run, cancels jobs, stops the daemons (each in a session of its
    own) and restores /etc/slurm; KILL only if that takes longer than 90 s."""
    proc = subprocess.Popen(["bash", str(SCRIPT), *args], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, encoding="utf-8", errors="replace",
                            start_new_session=True,
                            env={**os.environ, "PYTHON": sys.executable})
    try:
        out, _ = proc.communicate(timeout=timeout)
        return proc.returncode, out
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            out, _ = proc.communicate(timeout=90)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            out, _ = proc.communicate()
        pytest.fail(f"the Slurm test ran past {timeout} s (a hang: it normally takes ~5 min) and was stopped:\n"
                    f"{out[-6000:]}")


def running_daemon(pid: int) -> str | None:
    try:
        name = Path(f"/proc/{pid}/comm").read_text(encoding="utf-8").strip()
    except OSError:
        return None
    return name if name in ("munged", "slurmctld", "slurmd") else None


@pytest.mark.slurm
@pytest.mark.skipif(slurm_unavailable_reason() is not None, reason=str(slurm_unavailable_reason()))
def test_workflow_on_slurm_submits_every_job_and_matches_local_run(tmp_path, capsys):
    conf_before = SYSTEM_CONF.read_bytes() if SYSTEM_CONF.exists() else None
    summary_path = tmp_path / "summary.json"
    start = time.monotonic()
    rc, out = run_script(["--pipeline", "--summary", str(summary_path), "--timeout", str(SNAKEMAKE_RUN_TIMEOUT_S)],
                         SLURM_TEST_TIMEOUT_S)
    took = f"the Slurm test took {time.monotonic() - start:.0f} s (limit {SLURM_TEST_TIMEOUT_S} s)"
    if rc == 77:
        pytest.skip(next((line for line in out.splitlines() if line.startswith("SKIP:")), out[-500:]))
    assert rc == 0, f"{took}\n{out[-8000:]}"

    summary = json.loads(summary_path.read_text(encoding="utf-8"))
    with capsys.disabled():
        print(f"\n{took}; timings (s): {summary['timings_s']}")
    run = summary["runs"]["slurm"]
    submissions, comparison = run["submissions"], run["comparison"]
    expected = submissions["expected_cluster_jobs"]
    assert set(expected) == PIPELINE_RULES and set(submissions["local_rules"]) <= LOCAL_RULES
    assert expected["register_frames"] == 1 and expected["propagate_frame"] == 3  # the time series' frames
    assert (submissions["sbatch_submissions"] == len(submissions["slurm_job_ids"])
            == sum(submissions["slurm_jobs"].values()))
    assert submissions["ok"] and not submissions["problems"]

    compared = set(comparison["byte_identical"] + comparison["equal_values"])
    assert comparison["ok"] and not comparison["different"]
    for result in ("scan/segmentation/frame00.nii.gz", "scan/mesh-complete/mesh-complete.mesh.vtu",
                   "beating/motion/frame02.vtu", "beating/simulation/mesh-complete/mesh-complete.mesh.vtu",
                   "beating/qc/metrics.json"):
        assert result in compared
    assert any(name.startswith("beating/simulation/") and name.endswith(".xml") for name in compared)

    # Clean-up: the daemons it started are gone, and /etc/slurm/slurm.conf is as it was.
    assert summary["daemon_pids"] and not [p for p in summary["daemon_pids"] if running_daemon(p)]
    assert (SYSTEM_CONF.read_bytes() if SYSTEM_CONF.exists() else None) == conf_before
