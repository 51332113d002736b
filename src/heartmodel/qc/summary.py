"""The cohort summary: one row per case (ok / failed / incomplete), CSV + the HTML report.

`write_cohort_summary` only scans the results folder (failure markers, QC metrics, figures),
so it can run at any time: from a `cohort_summary` rule, and from the Snakefile's
`onsuccess:` / `onerror:` handlers after a run in which some cases failed.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterable, Mapping
from pathlib import Path

from ..atomic import atomic_path, write_text
from .metrics import case_record, update_case_metrics, write_discovery_failure
from .params import QCParams
from .sources import CasePaths, finite, read_json
from .status import STATUSES, case_status, default_final_outputs, info  # noqa: F401  (also imported from here)

log = logging.getLogger(__name__)

SUMMARY_COLUMNS = ["case", "status", "failed_stage", "failed_frame", "reason", "modality", "n_frames",
                   "reference_frame", "edv_ml", "esv_ml", "stroke_volume_ml", "ef", "n_nodes", "n_tets",
                   "min_dihedral_deg", "max_radius_ratio", "min_tet_volume_mm3", "mitral_planarity_mm",
                   "aortic_planarity_mm", "wall_time_s", "peak_rss_mb", "solver_hours_per_cycle", "n_warnings",
                   "flags", "lv_dice", "lv_assd_mm", "ef_error_points"]


def summary_row(case: str, status: dict, metrics: dict, evaluation: dict | None, case_info=None) -> dict:
    mesh = metrics.get("mesh") or {}
    caps = metrics.get("caps") or {}
    evaluation = evaluation or {}
    row = {"case": case, **{k: status[k] for k in ("status", "failed_stage", "failed_frame", "reason")},
           "modality": info(case_info, "modality", ""),
           "n_frames": len(info(case_info, "frames") or metrics.get("frames") or []) or None,
           "reference_frame": metrics.get("reference_frame") or "",
           **{k: finite(metrics.get(k)) for k in ("edv_ml", "esv_ml", "stroke_volume_ml", "ef",
                                                   "min_tet_volume_mm3")},
           "n_nodes": mesh.get("n_points"), "n_tets": mesh.get("n_tets"),
           "min_dihedral_deg": finite(mesh.get("min_dihedral_deg")),
           "max_radius_ratio": finite(mesh.get("max_radius_ratio")),
           "mitral_planarity_mm": finite((caps.get("mitral") or {}).get("planarity_mm")),
           "aortic_planarity_mm": finite((caps.get("aortic") or {}).get("planarity_mm")),
           "wall_time_s": finite(metrics.get("wall_time_s_total")), "peak_rss_mb": finite(metrics.get("peak_rss_mb")),
           "solver_hours_per_cycle": finite((metrics.get("simulation") or {}).get("estimated_hours_per_cycle")),
           "n_warnings": len(metrics.get("warnings") or []),
           "flags": "; ".join(metrics.get("flags") or []),
           "lv_dice": finite((evaluation.get("mean_dice") or {}).get("LV")),
           "lv_assd_mm": finite((evaluation.get("mean_assd_mm") or {}).get("LV")),
           "ef_error_points": finite(evaluation.get("pipeline_ef_error_points"))}
    return row


def _case_names(results_dir: Path, cases) -> list[str]:
    if cases is None:   # everything that reached the results folder
        return sorted(p.name for p in results_dir.iterdir() if p.is_dir() and
                      any((p / sub).exists() for sub in ("images", "status", "qc")))
    return list(cases.keys()) if isinstance(cases, Mapping) else list(cases)


def collect_cases(results_dir: str | Path, cases=None, problems: Iterable = (), logs_dir: str | Path = "logs",
                  params: QCParams | None = None, final_outputs=default_final_outputs,
                  write_metrics: bool = True) -> list[dict]:
    """Everything the summary and the report show, one dict per case (problems first).

    With `write_metrics` every case's `qc/metrics.json` is brought up to date on the way
    (`heartmodel.qc.metrics.update_case_metrics`): failed and unfinished cases get one too.
    """
    params = params or QCParams()
    results_dir = Path(results_dir)
    entries = []
    refused = set()
    for problem in problems or ():
        reason = info(problem, "message", str(problem))
        refused.add(info(problem, "case", "?"))
        if write_metrics:
            write_discovery_failure(results_dir, info(problem, "case", "?"), reason, str(info(problem, "path", "")))
        entries.append({"row": {**{c: None for c in SUMMARY_COLUMNS}, "case": info(problem, "case", "?"),
                                "status": "failed", "failed_stage": "discovery", "failed_frame": "",
                                "reason": reason, "n_warnings": 0, "flags": ""},
                        "path": info(problem, "path", ""), "metrics": {}, "evaluation": None, "failures": []})
    for case in (c for c in _case_names(results_dir, cases) if c not in refused):
        info_of = cases[case] if isinstance(cases, Mapping) else None
        paths = CasePaths(results_dir, case)
        try:
            status = case_status(paths, info_of, final_outputs)
            metrics = (update_case_metrics(results_dir, case, status, logs_dir, params) if write_metrics
                       else read_json(paths.metrics_json) or case_record(results_dir, case, logs_dir, params,
                                                                          status, light=True))
            evaluation = read_json(paths.qc / "evaluation.json")
            row = summary_row(case, status, metrics, evaluation, info_of)
            extra = [f"QC failed ({q})" for q in status["qc_failures"]]
            if (row["lv_dice"] is not None and row["lv_dice"] < params.flags.min_lv_dice):
                extra.append(f"LV Dice {row['lv_dice']:.3f} vs truth")
            row["flags"] = "; ".join(filter(None, [row["flags"], *extra]))
        except Exception as exc:  # one odd case must not cost the whole summary
            log.exception("summary of case %s", case)
            status, metrics, evaluation = {"failures": []}, {}, None
            row = {**{c: None for c in SUMMARY_COLUMNS}, "case": case, "status": "failed",
                   "failed_stage": "qc", "reason": f"could not summarise: {type(exc).__name__}: {exc}"}
        entries.append({"row": row, "path": str(paths.root), "metrics": metrics, "evaluation": evaluation,
                        "failures": status.get("failures", []), "qc_dir": paths.qc})
    return entries


def write_summary_csv(rows: list[dict], out_csv: str | Path) -> None:
    import pandas as pd

    frame = pd.DataFrame(rows, columns=SUMMARY_COLUMNS)
    with atomic_path(out_csv) as tmp:
        frame.to_csv(tmp, index=False, float_format="%.6g")


def write_cohort_evaluation(results_dir: str | Path, cases, out_csv: str | Path) -> bool:
    """Concatenate the cases' qc/evaluation*.csv into out_csv (+ `_volumes` beside it)."""
    import pandas as pd

    results_dir, out_csv = Path(results_dir), Path(out_csv)
    wrote = False
    for name, target in (("evaluation.csv", out_csv),
                         ("evaluation_volumes.csv", out_csv.with_name(out_csv.stem + "_volumes.csv"))):
        parts = [pd.read_csv(p, dtype={"frame": str}) for c in _case_names(results_dir, cases)
                 if (p := results_dir / c / "qc" / name).exists() and p.stat().st_size > 0]
        parts = [p for p in parts if not p.empty]
        if parts:
            with atomic_path(target) as tmp:
                pd.concat(parts, ignore_index=True).to_csv(tmp, index=False, float_format="%.6g")
            wrote = True
    return wrote


def _shareable(path: Path) -> None:
    """Temporary files are created owner-only; the report is meant to be passed around."""
    mask = os.umask(0)
    os.umask(mask)
    os.chmod(path, 0o666 & ~mask)


def write_cohort_summary(results_dir: str | Path, cases=None, problems: Iterable = (),
                         out_csv: str | Path | None = None, out_html: str | Path | None = None,
                         logs_dir: str | Path = "logs", params: QCParams | None = None,
                         out_evaluation: str | Path | None = None, title: str = "heartmodel cohort report",
                         final_outputs=default_final_outputs, write_metrics: bool = True) -> list[dict]:
    """Write `cohort_summary.csv` and the self-contained `report.html`; returns the summary rows.

    `cases`: the cohort's cases (dict name -> heartmodel.cohort.Case, or names; None = every
    case folder under results_dir); `problems`: heartmodel.cohort.CohortProblem list (cases
    that never got a job: their metrics.json says only that, with the reason). First every
    case's `qc/metrics.json` is brought up to date (`write_metrics`), so a failed case has one as
    well, with its status, failure and the metrics of the stages it completed. Never raises for a
    single broken case.
    """
    from .report import render_report

    results_dir = Path(results_dir)
    out_csv = Path(out_csv) if out_csv else results_dir / "cohort_summary.csv"
    out_html = Path(out_html) if out_html else results_dir / "report.html"
    entries = collect_cases(results_dir, cases, problems, logs_dir, params, final_outputs, write_metrics)
    rows = [e["row"] for e in entries]
    write_summary_csv(rows, out_csv)
    if out_evaluation is not None:
        write_cohort_evaluation(results_dir, cases, out_evaluation)
    write_text(out_html, render_report(entries, title=title, evaluation_csv=out_evaluation))
    for path in (out_csv, out_html, out_evaluation):
        if path is not None and Path(path).exists():
            _shareable(Path(path))
    counts = {s: sum(r["status"] == s for r in rows) for s in STATUSES}
    log.info("cohort summary: %s -> %s, %s", ", ".join(f"{n} {s}" for s, n in counts.items()), out_csv, out_html)
    return rows
