"""The Snakemake workflow itself: lint, planning over every input kind, a real preprocessing run."""

import numpy as np
import SimpleITK as sitk

from test_cohort import mixed_cohort  # noqa: F401  (fixture)
from workflow_runner import planned_jobs, snakemake


def test_lint_is_clean(tmp_path, mixed_cohort):  # noqa: F811
    proc = snakemake("--lint", tmp=tmp_path, config={"cohort": str(mixed_cohort)}, check=False)
    output = proc.stdout + proc.stderr
    assert proc.returncode == 0 and "Lints for" not in output, output[-3000:]


def test_dry_run_plans_every_frame(tmp_path, mixed_cohort):  # noqa: F811
    proc = snakemake("-n", "--forceall", "--rerun-triggers", "mtime", tmp=tmp_path,
                     config={"cohort": str(mixed_cohort)})
    jobs = planned_jobs(proc.stdout)
    # 4 single-file cases + 3 frames + 4D with 4 + 3 DICOM frames + 1 DICOM + 1 labelled = 16 frames
    assert jobs.get("preprocess_frame") == 16, proc.stdout[-3000:]
    assert "skipping case 'bad name!'" in proc.stderr and "skipping case 'empty'" in proc.stderr


def test_preprocess_run_writes_frames_in_physical_space(tmp_path, mixed_cohort):  # noqa: F811
    snakemake("--until", "preprocess_frame", tmp=tmp_path, config={"cohort": str(mixed_cohort)})
    written = sitk.ReadImage(str(tmp_path / "results" / "dicom_frames" / "images" / "frame02.nii.gz"))
    original = sitk.ReadImage(str(mixed_cohort / "dicom_frames" / "t3" / "slice0000.dcm"))
    assert written.GetSize()[:2] == original.GetSize()[:2]
    np.testing.assert_allclose(written.GetOrigin(), original.GetOrigin(), atol=1e-3)
    assert (tmp_path / "logs" / "four_d" / "preprocess_frame03.log").exists()
    assert len(list((tmp_path / "results").glob("*/images/frame*.nii.gz"))) == 16


def test_temporal_fusion_plans_a_fusion_per_frame_of_each_predicted_time_series(tmp_path, mixed_cohort):  # noqa: F811
    from workflow_runner import ROOT
    overrides = tmp_path / "fusion.yaml"
    overrides.write_text("segmentation:\n  temporal_fusion: 0.15\n", encoding="utf-8")
    plain = planned_jobs(snakemake("-n", "--forceall", "--rerun-triggers", "mtime", tmp=tmp_path,
                                   config={"cohort": str(mixed_cohort)}).stdout)
    proc = snakemake("-n", "--forceall", "--rerun-triggers", "mtime", "--configfile",
                     str(ROOT / "config" / "config.yaml"), str(overrides), tmp=tmp_path,
                     config={"cohort": str(mixed_cohort)})
    jobs = planned_jobs(proc.stdout)
    assert "fuse_segmentation" not in plain
    # the time series' predicted frames: 3 frames + 4D with 4 + 3 DICOM frames (single volumes are not fused)
    assert jobs.get("fuse_segmentation") == 10 and jobs.get("segment") == plain.get("segment"), proc.stdout[-3000:]
    # frame 00 of the 4-frame series reads its own probabilities, then frame 03's and frame 01's
    block = proc.stdout.split("four_d/fuse_segmentation_frame00.log")[0]
    inputs = [line for line in block.splitlines() if line.strip().startswith("input:")][-1]
    probabilities = [p.strip().split("/")[-1] for p in inputs.split(",") if p.strip().endswith(".npz")]
    assert probabilities == ["frame00.npz", "frame03.npz", "frame01.npz"], inputs
