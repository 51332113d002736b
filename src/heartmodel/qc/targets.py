"""Paths the QC rules need and make, as plain functions (rule files hold rules only: lint)."""

from __future__ import annotations

from pathlib import Path

QC_FILES = ("metrics.json", "overlay.png", "model.png", "tet_quality.png")


def truth_dir_for(qc_config: dict, config: dict, demo_cohort: str) -> str:
    """qc.truth_dir, or the phantom's truth when the demo cohort runs; '' = no truth."""
    if (qc_config or {}).get("truth_dir"):
        return qc_config["truth_dir"]
    return config["demo"]["truth_dir"] if config["cohort"] == demo_cohort else ""


def truth_labels(truth_dir: str, case: str, frames: list[str]) -> list[str]:
    """The truth label maps of a case, one per frame that has one (empty: no evaluation)."""
    if not truth_dir:
        return []
    folder = Path(truth_dir) / case / "labels"
    return [str(p) for f in frames if (p := folder / f"frame{f}.nii.gz").exists()]


def frame_paths(results: str, case: str, frames: list[str], pattern: str) -> list[str]:
    return [f"{results}/{case}/{pattern.format(frame=f)}" for f in frames]


def motion_inputs(results: str, case: str, frames: list[str]) -> list[str]:
    """The moved meshes and volume curve of a time series (nothing for a single frame)."""
    if len(frames) < 2:
        return []
    return frame_paths(results, case, frames, "motion/frame{frame}.vtu") + [f"{results}/{case}/motion/volume_curve.csv"]


def simulation_inputs(results: str, case: str, frames: list[str]) -> list[str]:
    """The solver input folder of a time series (its cost goes into the metrics)."""
    return [f"{results}/{case}/simulation"] if len(frames) > 1 else []


def qc_outputs(results: str, case: str, frames: list[str], with_truth: bool) -> list[str]:
    outputs = [f"{results}/{case}/qc/{name}" for name in QC_FILES]
    if len(frames) > 1:
        outputs.append(f"{results}/{case}/qc/volume_curve.png")
    if with_truth:
        outputs.append(f"{results}/{case}/qc/evaluation.csv")
    return outputs
