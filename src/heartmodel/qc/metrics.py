"""Per-case QC metrics (`results/{case}/qc/metrics.json`) gathered from the stage outputs.

Everything optional is optional: a single-frame case has no motion, a failed case may have
only benchmarks and logs. `case_metrics(..., light=True)` skips reading meshes and images,
so the cohort summary can describe failed cases quickly.

Every case gets a metrics.json, failed or not: the `qc_metrics` rule writes it for a case
whose model is finished, and the cohort summary (`update_case_metrics`, after every run)
for the others, which Snakemake never runs `qc_metrics` for. Fields: docs/ARCHITECTURE.md.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np

from ..atomic import write_json
from ..cohort import CASE_NAME
from ..labels import LV
from . import meshstats
from .params import QCParams
from .sources import (CasePaths, VolumeCurve, find_key, finite, log_warnings, read_benchmarks,
                      read_failures, read_json, read_volume_curve, reference_frame, reference_volumes,
                      stage_of)
from .status import case_status

log = logging.getLogger(__name__)

FACES = ("wall", "mitral", "aortic")
# where the case stands (heartmodel.qc.status), written right after "case"
STATUS_FIELDS = ("status", "failed_stage", "failed_frame", "reason", "qc_failures")


def volume_stats(frames: dict[str, float], curve: VolumeCurve | None = None) -> dict:
    """EDV, ESV, stroke volume and EF; the dense interpolated curve wins over frame samples."""
    values = list(curve.volumes_ml) if curve and len(curve.volumes_ml) > len(frames) else list(frames.values())
    if len(values) < 2:
        return {"edv_ml": values[0] if values else None, "esv_ml": None, "stroke_volume_ml": None, "ef": None}
    edv, esv = max(values), min(values)
    ef = curve.ef if curve and curve.ef is not None else ((edv - esv) / edv if edv > 0 else None)
    return {"edv_ml": edv, "esv_ml": esv, "stroke_volume_ml": edv - esv, "ef": ef}


def label_volume_ml(path: Path, label: int = LV) -> float | None:
    import SimpleITK as sitk

    try:
        image = sitk.ReadImage(str(path))
    except RuntimeError:
        return None
    count = int((sitk.GetArrayViewFromImage(image) == label).sum())
    return count * float(np.prod(image.GetSpacing())) / 1000.0


def lv_volumes(paths: CasePaths, curve: VolumeCurve | None, light: bool) -> tuple[dict[str, float], str]:
    if curve and curve.frames:
        return curve.frames, "motion/volume_curve.csv"
    volumes = reference_volumes(paths)
    if volumes:
        return volumes, "reference.json"
    if light:
        return {}, ""
    volumes = {f: v for f in paths.frames() if paths.segmentation(f).exists()
               and (v := label_volume_ml(paths.segmentation(f))) is not None}
    return volumes, "segmentation LV label" if volumes else ""


def read_grid(path: Path):
    from ..vtkio import read_mesh

    try:
        return read_mesh(path)
    except (OSError, KeyError):
        return None


def cap_metrics(paths: CasePaths) -> dict:
    caps = {}
    for name in ("mitral", "aortic"):
        surface = read_grid(paths.face(name))
        if surface is None or surface.GetNumberOfPoints() < 3:
            continue
        points = meshstats.points_of(surface)
        centroid, normal, planarity = meshstats.fit_plane(points)
        triangles = meshstats.cells_of(surface, 5, 3)
        caps[name] = {"planarity_mm": planarity, "area_mm2": meshstats.triangle_area(points, triangles),
                      "centroid": centroid.tolist(), "normal": normal.tolist(), "n_nodes": int(len(points))}
    return caps


def surface_metrics(paths: CasePaths) -> dict:
    surface = read_grid(paths.surface)
    if surface is None:
        return {}
    ids = meshstats.face_ids(surface)
    out = {"n_points": int(surface.GetNumberOfPoints()), "n_triangles": int(surface.GetNumberOfCells())}
    if ids is not None:
        out["triangles_per_face"] = {FACES[i - 1] if 1 <= i <= 3 else str(i): int((ids == i).sum())
                                     for i in np.unique(ids)}
    return out


def motion_metrics(paths: CasePaths) -> dict:
    """Min tet volume / dihedral angle and mesh volume of every moved frame."""
    frames = {}
    for frame in paths.motion_frames():
        grid = read_grid(paths.motion(frame))
        if grid is None:
            continue
        points, tets = meshstats.tets_of(grid)
        if not len(tets):
            continue
        volumes = meshstats.signed_tet_volumes(points, tets)
        frames[frame] = {"min_tet_volume_mm3": float(volumes.min()), "n_inverted": int((volumes <= 0).sum()),
                         "min_dihedral_deg": float(meshstats.dihedral_angles_deg(points, tets).min()),
                         "mesh_volume_ml": meshstats.mesh_volume_ml(points, tets)}
    return frames


def simulation_metrics(paths: CasePaths) -> dict:
    """The solver run the simulation folder sets up, and its estimated cost."""
    sim = read_json(paths.simulation_json)
    if not sim:
        return {}
    cost = sim.get("estimated_cost") or {}
    return {"n_time_steps": sim.get("n_time_steps"), "time_step_s": sim.get("time_step_s"),
            "n_cycles": sim.get("n_cycles"), "n_segments": len(sim.get("segments") or []),
            "n_nodes": sim.get("n_nodes"), "estimated_hours_per_cycle": cost.get("hours_per_cycle"),
            "estimated_seconds_per_step": cost.get("seconds_per_step"), "estimated_cost_basis": cost.get("basis")}


def timing_metrics(paths: CasePaths) -> dict:
    runs = read_benchmarks(paths)
    per_stage: dict[str, float] = {}
    for name, run in runs.items():
        per_stage[stage_of(name)] = per_stage.get(stage_of(name), 0.0) + run["s"]
    rss = [r["max_rss_mb"] for r in runs.values() if r["max_rss_mb"] is not None]
    return {"wall_time_s_per_rule": per_stage, "wall_time_s_total": sum(per_stage.values()),
            "peak_rss_mb": max(rss) if rss else None, "jobs": runs}


def cleanup_records(paths: CasePaths) -> dict:
    """`cleanup/frameNN.json` per frame that has one (heart check measures, root recovery)."""
    return {f: r for f in paths.frames() if (r := read_json(paths.cleanup_record(f))) is not None}


def mesh_record_warnings(record: dict) -> list[str]:
    found = find_key(record, "warnings", "warning")
    if isinstance(found, str):
        return [found]
    return [str(w) for w in found] if isinstance(found, list) else []


def merge_warnings(recorded: list[str], logged: list[str]) -> list[str]:
    """Stage warnings are both logged and recorded in mesh.json: list each once."""
    out = list(recorded)
    for line in logged:
        message = line.split(": ", 1)[-1]
        if not any(message in r or r in message for r in recorded):
            out.append(line)
    return out


def trimming(record: dict) -> dict:
    """Whatever the geometry stage recorded about trimming (distances used, reductions)."""
    out = {}
    for key, value in record.items():
        if "trim" in str(key).lower() or "distance" in str(key).lower():
            out[key] = value
        elif isinstance(value, dict):
            inner = trimming(value)
            if inner:
                out[key] = inner
    return out


def flags_for(metrics: dict, params: QCParams) -> list[str]:
    """Short reasons to look twice at a finished model."""
    f, flags = params.flags, []
    mesh = metrics.get("mesh") or {}
    if (v := finite(mesh.get("min_dihedral_deg"))) is not None and v < f.min_dihedral_deg:
        flags.append(f"min dihedral {v:.1f} deg < {f.min_dihedral_deg:g}")
    if (v := finite(mesh.get("max_radius_ratio"))) is not None and v > f.max_radius_ratio:
        flags.append(f"radius ratio {v:.1f} > {f.max_radius_ratio:g}")
    for name, cap in (metrics.get("caps") or {}).items():
        if (v := finite(cap.get("planarity_mm"))) is not None and v > f.max_cap_planarity_mm:
            flags.append(f"{name} cap not planar ({v:.2f} mm)")
    if (v := finite(metrics.get("min_tet_volume_mm3"))) is not None and v <= 0:
        flags.append(f"inverted tets (min volume {v:.3g} mm3)")
    if (v := finite(metrics.get("ef"))) is not None and not (f.ef_range[0] <= v <= f.ef_range[1]):
        flags.append(f"EF {v:.0%} outside {f.ef_range[0]:.0%}-{f.ef_range[1]:.0%}")
    if (metrics.get("mesh_record") or {}).get("valid") is False:
        flags.append("geometry stage marked the mesh not valid")
    recovered = {f: r["root_recovery"] for f, r in (metrics.get("cleanup") or {}).items()
                 if isinstance(r, dict) and isinstance(r.get("root_recovery"), dict)}
    if recovered:
        widest = max(recovered.values(), key=lambda r: finite(r.get("gap_mm")) or 0.0)
        flags.append(f"aortic root recovered from the image in {len(recovered)} frame(s) ({', '.join(sorted(recovered))}; "
                     f"widest gap {finite(widest.get('gap_mm')) or 0.0:.1f} mm, "
                     f"{finite(widest.get('volume_ml')) or 0.0:.1f} mL relabelled Ao)")
    if metrics.get("warnings"):
        flags.append(f"{len(metrics['warnings'])} warning(s)")
    return flags


def case_metrics(results: str | Path, case: str, logs_dir: str | Path = "logs",
                 params: QCParams | None = None, light: bool = False) -> dict:
    params = params or QCParams()
    paths = CasePaths(Path(results), case)
    record = read_json(paths.mesh_json) or {}
    curve = read_volume_curve(paths)
    volumes, source = lv_volumes(paths, curve, light)
    metrics: dict = {"case": case, "frames": paths.frames(), "reference_frame": reference_frame(paths),
                     "lv_volume_ml": volumes, "lv_volume_source": source}
    metrics.update(volume_stats(volumes, curve))
    if curve and curve.ef is not None:
        metrics["ef"] = curve.ef
    metrics["trimming"] = trimming(record)
    metrics["cleanup"] = cleanup_records(paths)
    if not light:
        grid = read_grid(paths.volume_mesh)
        if grid is not None:
            metrics["mesh"] = meshstats.tet_quality(*meshstats.tets_of(grid)).as_dict()
        metrics["surface"] = surface_metrics(paths)
        metrics["caps"] = cap_metrics(paths)
        metrics["motion"] = motion_metrics(paths)
        minima = [m["min_tet_volume_mm3"] for m in metrics["motion"].values()]
        if "mesh" in metrics:
            minima.append(metrics["mesh"]["min_volume_mm3"])
        metrics["min_tet_volume_mm3"] = min(minima) if minima else None
        model = {f: m["mesh_volume_ml"] for f, m in metrics["motion"].items()}
        if not model and "mesh" in metrics:
            model[metrics["reference_frame"] or "00"] = metrics["mesh"]["volume_ml"]
        metrics["model_volume_ml"] = model
    metrics["simulation"] = simulation_metrics(paths)
    metrics.update(timing_metrics(paths))
    metrics["warnings"] = merge_warnings(mesh_record_warnings(record), log_warnings(logs_dir, case))
    metrics["failures"] = [f.__dict__ for f in read_failures(paths)]
    metrics["mesh_record"] = record
    metrics["flags"] = flags_for(metrics, params)
    return metrics


def with_status(metrics: dict, status: dict) -> dict:
    """The metrics.json record: `case`, the status fields, then the metrics (older status fields replaced)."""
    fields = {k: status.get(k, [] if k == "qc_failures" else "") for k in STATUS_FIELDS}
    rest = {k: v for k, v in metrics.items() if k not in ("case", *STATUS_FIELDS)}
    return {"case": metrics.get("case"), **fields, **rest}


def case_record(results: str | Path, case: str, logs_dir: str | Path = "logs", params: QCParams | None = None,
                status: dict | None = None, case_info=None, light: bool = False) -> dict:
    """metrics.json of a case in any state: its status (`heartmodel.qc.status.case_status` unless
    given) and every metric of the stages whose outputs are there."""
    if status is None:
        status = case_status(CasePaths(Path(results), case), case_info)
    return with_status(case_metrics(results, case, logs_dir, params, light=light), status)


def write_case_metrics(results: str | Path, case: str, out_json: str | Path, logs_dir: str | Path = "logs",
                       params: QCParams | None = None, case_info=None) -> dict:
    """The `qc_metrics` rule's record. A marker of an earlier failed `qc_metrics` is left out:
    `run_stage` removes it once this job succeeds."""
    metrics = case_record(results, case, logs_dir, params, case_info=case_info)
    metrics["qc_failures"] = [q for q in metrics["qc_failures"] if not q.startswith("qc_metrics: ")]
    metrics["failures"] = [f for f in metrics["failures"] if f["stage"] != "qc_metrics"]
    write_json(out_json, metrics)
    return metrics


def update_case_metrics(results: str | Path, case: str, status: dict, logs_dir: str | Path = "logs",
                        params: QCParams | None = None) -> dict:
    """Make `qc/metrics.json` of a case say where the case stands now (`status`), and return it.

    The cohort summary calls this for every case after each run. An ok case keeps the file
    `qc_metrics` wrote (Snakemake keeps its metrics current); only its status fields and
    failure records are brought up to date, and its time stamp is kept so Snakemake's view of
    it does not change. A case that is not ok (or whose file is missing or unreadable) is
    measured from whatever stage outputs it has, again whenever its status changed or a file
    of its results folder is newer than its metrics.json.
    """
    paths = CasePaths(Path(results), case)
    path = paths.metrics_json
    record = read_json(path)
    failures = [f.__dict__ for f in read_failures(paths)]
    if record is not None and status["status"] == "ok":
        updated = with_status({**record, "failures": failures}, status)
        if updated != record:
            _write(path, updated, keep_mtime=True)
        return updated
    if record is not None and with_status(record, status) == record and not _newer_files(paths.root, path):
        return record
    try:
        metrics = case_metrics(results, case, logs_dir, params)
    except Exception as exc:  # an odd stage output must not cost the case its record
        log.exception("metrics of case %s", case)
        metrics = case_metrics(results, case, logs_dir, params, light=True)
        metrics["metrics_error"] = f"{type(exc).__name__}: {exc}"
    record = with_status(metrics, status)
    _write(path, record)
    if any(f["stage"] == "qc_metrics" for f in failures):
        _older_than_inputs(paths)
    return record


def write_discovery_failure(results: str | Path, case: str, reason: str, path: str = "") -> Path | None:
    """metrics.json of a case refused before any job ran (discovery): status failed, its reason.

    Written only for a legal case name (one plain folder name), and only when it changes.
    """
    if not CASE_NAME.match(case or ""):
        return None
    target = CasePaths(Path(results), case).metrics_json
    record = with_status({"case": case, "path": path},
                         {"status": "failed", "failed_stage": "discovery", "failed_frame": "", "reason": reason})
    if read_json(target) != record:
        _write(target, record)
    return target


def _write(path: Path, record: dict, keep_mtime: bool = False) -> None:
    try:
        stat = path.stat() if keep_mtime else None
        write_json(path, record)
        if stat is not None:
            os.utime(path, ns=(stat.st_atime_ns, stat.st_mtime_ns))
    except OSError as exc:  # a read-only results folder: the summary still shows the record
        log.warning("could not write %s: %s", path, exc)


def _newer_files(root: Path, than: Path) -> bool:
    """Whether a file under `root` (temporary files aside) changed after `than` was written."""
    mtime = than.stat().st_mtime_ns
    return any(p != than and not p.name.startswith(".") and p.is_file() and p.stat().st_mtime_ns > mtime
               for p in root.rglob("*"))


def _older_than_inputs(paths: CasePaths) -> None:
    """After `qc_metrics` failed, a record written here must not look to Snakemake like that
    rule's up-to-date output (it would never run again): date it before the newest of the
    rule's inputs."""
    inputs = [paths.volume_mesh, paths.surface, paths.mesh_json, paths.reference_json, paths.volume_curve]
    times = [p.stat().st_mtime_ns for p in inputs if p.exists()]
    if times and paths.metrics_json.exists():
        stamp = max(times) - 1_000_000_000
        os.utime(paths.metrics_json, ns=(stamp, stamp))
