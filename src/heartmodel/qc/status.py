"""Where a case stands: ok / failed (first failure: stage, frame, reason) / incomplete.

Read from the failure markers `results/{case}/status/*.failed` (`heartmodel.stage`) and the
case's final outputs; shared by `qc/metrics.json` and the cohort summary.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path

from .sources import CasePaths, read_failures

STATUSES = ("ok", "failed", "incomplete")


def info(obj, key: str, default=None):
    """A field of a Case / CohortProblem object or of the plain dict a rule passes instead."""
    if isinstance(obj, Mapping):
        return obj.get(key, default)
    return getattr(obj, key, default)


def default_final_outputs(paths: CasePaths, case_info) -> list[Path]:
    """What a finished case has: the svMultiPhysics mesh and, for a time series, the volume curve."""
    outputs = [paths.volume_mesh]
    n_frames = len(info(case_info, "frames") or paths.frames())
    if n_frames > 1:
        outputs.append(paths.volume_curve)
    return outputs


def case_status(paths: CasePaths, case_info=None,
                final_outputs: Callable[[CasePaths, object], list[Path]] = default_final_outputs) -> dict:
    """ok / failed (first failure: stage, frame, reason) / incomplete (nothing failed, not finished)."""
    recorded = sorted(read_failures(paths), key=lambda f: Path(f.marker).stat().st_mtime)
    # a failed QC picture does not make the model fail: it becomes a flag
    qc_failures = [f"{f.stage}: {f.reason}" for f in recorded if f.stage.startswith(("qc_", "cohort_"))]
    failures = [f for f in recorded if not f.stage.startswith(("qc_", "cohort_"))]
    status = _model_status(paths, case_info, final_outputs, failures)
    status["qc_failures"] = qc_failures
    return status


def _model_status(paths: CasePaths, case_info, final_outputs, failures) -> dict:
    if failures:
        first = failures[0]
        more = f" (+{len(failures) - 1} more failure(s))" if len(failures) > 1 else ""
        return {"status": "failed", "failed_stage": first.stage, "failed_frame": first.frame or "",
                "reason": first.reason + more, "failures": [f.__dict__ for f in failures]}
    missing = [p for p in final_outputs(paths, case_info) if not Path(p).exists()]
    if missing:
        return {"status": "incomplete", "failed_stage": "", "failed_frame": "",
                "reason": "not finished, no failure recorded (not run yet, interrupted, or waiting); missing "
                          + ", ".join(str(Path(p).relative_to(paths.root)) for p in missing[:3]),
                "failures": []}
    return {"status": "ok", "failed_stage": "", "failed_frame": "", "reason": "", "failures": []}
