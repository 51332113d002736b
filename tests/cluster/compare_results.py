"""Compare two results folders of the same cohort (e.g. a local run and a Slurm run).

Every file below either folder must exist in both. Images and meshes count as equal when
their geometry and values agree (byte equality is reported but not required: compressed
files may differ in headers); text/JSON files must agree after each run's own results
path (and any --alias pair, e.g. the two logs folders) is replaced by a placeholder.
Records of the run (benchmark tables, the cohort summary and report with their timings,
wall-time and peak-memory keys in JSON files) are skipped.
Usage: python compare_results.py LOCAL_RESULTS OTHER_RESULTS [--alias A B]... [--json OUT] [--atol 0]
Exit status 0 when all compared files agree, 1 otherwise.
"""

from __future__ import annotations

import argparse
import filecmp
import json
import sys
from pathlib import Path

import numpy as np

IMAGE_SUFFIXES = (".nii.gz", ".nii", ".mha", ".mhd", ".nrrd")
MESH_SUFFIXES = (".vtp", ".vtu", ".vtk")
# Records of the run rather than results: timings, peak memory, the time they were written.
SKIPPED_DIRS = {"benchmarks"}
SKIPPED_FILES = {"cohort_summary.csv", "report.html"}
GEOMETRY_ATOL = 1e-6  # mm for origin/spacing, unitless for the direction cosines
# JSON keys that time the run (wall-clock seconds, peak memory), not describe the result.
RUN_RECORD_PREFIXES = ("seconds", "wall_time_s", "mesh_time_s", "generation_s", "max_rss", "peak_rss")
RUN_RECORD_KEYS = {"jobs"}  # qc/metrics.json: each job's benchmark figures


def without_run_records(value):
    if isinstance(value, dict):
        return {k: without_run_records(v) for k, v in value.items()
                if k not in RUN_RECORD_KEYS and not str(k).startswith(RUN_RECORD_PREFIXES)}
    if isinstance(value, list):
        return [without_run_records(v) for v in value]
    return value


def relative_files(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*")
            if p.is_file() and not SKIPPED_DIRS.intersection(p.relative_to(root).parts)
            and p.name not in SKIPPED_FILES and not p.name.startswith(".")}


def compare_images(a: Path, b: Path, atol: float) -> str | None:
    import SimpleITK as sitk

    ia, ib = sitk.ReadImage(str(a)), sitk.ReadImage(str(b))
    for what in ("GetSize", "GetNumberOfComponentsPerPixel", "GetPixelIDValue"):
        if getattr(ia, what)() != getattr(ib, what)():
            return f"{what[3:]} differs: {getattr(ia, what)()} vs {getattr(ib, what)()}"
    # NIfTI keeps the direction as a float32 quaternion: a rewrite moves it by ~1e-8.
    for what in ("GetOrigin", "GetSpacing", "GetDirection"):
        if not np.allclose(getattr(ia, what)(), getattr(ib, what)(), rtol=1e-7, atol=GEOMETRY_ATOL):
            return f"{what[3:]} differs: {getattr(ia, what)()} vs {getattr(ib, what)()}"
    va, vb = sitk.GetArrayViewFromImage(ia), sitk.GetArrayViewFromImage(ib)
    if not np.allclose(va, vb, rtol=0, atol=atol, equal_nan=True):
        return f"voxel values differ (max |diff| {np.nanmax(np.abs(va.astype(float) - vb)):.3g})"
    return None


def compare_meshes(a: Path, b: Path, atol: float) -> str | None:
    import pyvista as pv

    ma, mb = pv.read(str(a)), pv.read(str(b))
    if (ma.n_points, ma.n_cells) != (mb.n_points, mb.n_cells):
        return f"points/cells differ: {(ma.n_points, ma.n_cells)} vs {(mb.n_points, mb.n_cells)}"
    if not np.allclose(ma.points, mb.points, rtol=0, atol=atol):
        return "point coordinates differ"
    # Connectivity: polygons/lines/vertices of a surface, cells and their types of a volume.
    for attr in ("faces", "lines", "verts", "strips", "cells", "celltypes"):
        if hasattr(ma, attr) and not np.array_equal(getattr(ma, attr), getattr(mb, attr)):
            return f"cell connectivity ({attr}) differs"
    for kind in ("point_data", "cell_data", "field_data"):
        da, db = getattr(ma, kind), getattr(mb, kind)
        if set(da.keys()) != set(db.keys()):
            return f"{kind} arrays differ: {sorted(da.keys())} vs {sorted(db.keys())}"
        for name in da.keys():
            xa, xb = np.asarray(da[name]), np.asarray(db[name])
            if xa.shape != xb.shape or (xa.dtype.kind in "fiub" and not np.allclose(xa, xb, rtol=0, atol=atol)):
                return f"{kind} array '{name}' differs"
    return None


def compare_text(a: Path, b: Path, aliases: list[tuple[str, str]]) -> str | None:
    ta, tb = a.read_text(encoding="utf-8", errors="replace"), b.read_text(encoding="utf-8", errors="replace")
    for i, (path_a, path_b) in enumerate(aliases):
        ta, tb = ta.replace(path_a, f"<path{i}>"), tb.replace(path_b, f"<path{i}>")
    if a.suffix == ".json":
        try:
            ja, jb = without_run_records(json.loads(ta)), without_run_records(json.loads(tb))
            return None if ja == jb else "JSON content differs"
        except json.JSONDecodeError as exc:
            return f"unreadable JSON: {exc}"
    return None if ta == tb else "text differs"


def compare_trees(root_a: Path, root_b: Path, atol: float = 0.0,
                  aliases: list[tuple[str, str]] = ()) -> dict:
    # Longest paths first, so a folder inside an aliased folder is replaced as a whole.
    aliases = sorted([(str(root_a), str(root_b)), *aliases], key=lambda pair: -len(pair[0]))
    files_a, files_b = relative_files(root_a), relative_files(root_b)
    report = {"only_in_first": sorted(files_a - files_b), "only_in_second": sorted(files_b - files_a),
              "byte_identical": [], "equal_values": [], "different": {}}
    for rel in sorted(files_a & files_b):
        a, b = root_a / rel, root_b / rel
        if filecmp.cmp(a, b, shallow=False):
            report["byte_identical"].append(rel)
            continue
        if rel.endswith(IMAGE_SUFFIXES):
            problem = compare_images(a, b, atol)
        elif rel.endswith(MESH_SUFFIXES):
            problem = compare_meshes(a, b, atol)
        else:
            problem = compare_text(a, b, aliases)
        if problem:
            report["different"][rel] = problem
        else:
            report["equal_values"].append(rel)
    report["ok"] = bool(files_a) and not (report["only_in_first"] or report["only_in_second"] or report["different"])
    return report


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("first", type=Path)
    parser.add_argument("second", type=Path)
    parser.add_argument("--json", type=Path, help="write the full report here")
    parser.add_argument("--atol", type=float, default=0.0, help="tolerance for voxel values/coordinates")
    parser.add_argument("--alias", nargs=2, action="append", default=[], metavar=("A", "B"),
                        help="path A in the first tree's text files means path B in the second's")
    args = parser.parse_args(argv)
    report = compare_trees(args.first, args.second, args.atol, [tuple(pair) for pair in args.alias])
    if args.json:
        args.json.write_text(json.dumps(report, indent=1))
    print(f"compared {len(report['byte_identical']) + len(report['equal_values']) + len(report['different'])} "
          f"files: {len(report['byte_identical'])} byte-identical, {len(report['equal_values'])} equal in value, "
          f"{len(report['different'])} different, {len(report['only_in_first'])} only in {args.first}, "
          f"{len(report['only_in_second'])} only in {args.second}")
    for rel, problem in report["different"].items():
        print(f"  DIFFERENT {rel}: {problem}")
    for rel in report["only_in_first"] + report["only_in_second"]:
        print(f"  MISSING on one side: {rel}")
    return 0 if report["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
