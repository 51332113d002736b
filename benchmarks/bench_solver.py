"""The cost of a case's simulation in the real svMultiPhysics: N time steps, then a cycle projected.

    python benchmarks/bench_solver.py results/demo_ct_cycle/simulation [--steps 10] [--ranks 2]
        [--set ls_tolerance=1e-4 --set steps_per_interval=5 ...] [--reference]

Runs the first N steps of the folder's first segment (its XML unchanged but for the step count
and the result-file interval) on `--ranks` MPI ranks and prints: mesh size, seconds per step (the
first step, with the set-up, apart), nonlinear and linear iterations per step, peak memory of
the solver processes, and the projected wall time of one cycle (seconds per step × the folder's
steps per cycle). Accuracy at the last step: how well continuity holds (net outflow over the
throughput) and, with --reference, the velocity and pressure against a run with every tolerance
100× tighter and up to 5× the iterations (relative L2 difference).

`--set KEY=VALUE` rebuilds the folder's XMLs with a changed `simulation` setting first (the
case's mesh and motion files are reused): e.g. `--set steps_per_interval=5` halves the steps per
cycle. Solver: $SVMULTIPHYSICS, `svmultiphysics` on PATH, or ../shared/tools/svmultiphysics.
Figures, not asserts.
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

import numpy as np  # noqa: E402
import psutil  # noqa: E402

from heartmodel.motion.model import load_mesh_complete  # noqa: E402
from heartmodel.svfsi.displacement import read_displacement_file  # noqa: E402
from heartmodel.svfsi.results import (face_fluxes, outward_face_triangles, read_history, read_result,  # noqa: E402
                                      step_summaries)
from heartmodel.svfsi.runtime import find_solver, mpi_launcher  # noqa: E402
from heartmodel.svfsi.simulation import SimulationParams, rebuild_xmls  # noqa: E402

SHARED_INSTALL = Path(__file__).resolve().parents[2] / "shared" / "tools" / "svmultiphysics" / "install-runtime.sh"
TIGHT = {"fsi_tolerance": 100, "ls_tolerance": 100, "ls_ns_gm_tolerance": 100, "ls_ns_cg_tolerance": 100,
         "mesh_tolerance": 100, "mesh_ls_tolerance": 100}
MORE = {"fsi_max_iterations": 5, "ls_max_iterations": 5, "ls_ns_gm_max_iterations": 5,
        "ls_ns_cg_max_iterations": 5, "mesh_max_iterations": 5}


def parse_settings(pairs: list[str]) -> dict:
    out = {}
    for pair in pairs:
        key, _, value = pair.partition("=")
        out[key] = type(getattr(SimulationParams(), key))(float(value) if "." in value or "e" in value else value)
    return out


def run_steps(folder: Path, solver: str, ranks: int, steps: int) -> dict:
    """Run the first segment's first `steps` steps; time, memory and the last result."""
    description = json.loads((folder / "simulation.json").read_text(encoding="utf-8"))
    xml = folder / description["segments"][0]["xml"]
    text = xml.read_text(encoding="utf-8")
    text = re.sub(r"<Number_of_time_steps>\s*\d+\s*<", f"<Number_of_time_steps> {steps} <", text)
    text = re.sub(r"<Increment_in_saving_VTK_files>\s*\d+\s*<", f"<Increment_in_saving_VTK_files> {steps} <", text)
    xml.write_text(text, encoding="utf-8")
    shutil.rmtree(folder / "results", ignore_errors=True)
    launcher = mpi_launcher()
    command = ([launcher, "-n", str(ranks), "--allow-run-as-root"] if launcher else []) + [solver, xml.name]
    start, peak = time.perf_counter(), 0
    with open(folder / "bench.log", "w", encoding="utf-8") as log:
        proc = subprocess.Popen(command, cwd=folder, stdout=log, stderr=subprocess.STDOUT)
        parent = psutil.Process(proc.pid)
        while proc.poll() is None:
            try:
                peak = max(peak, sum(p.memory_info().rss for p in [parent] + parent.children(recursive=True)))
            except psutil.Error:
                pass
            time.sleep(0.2)
    wall = time.perf_counter() - start
    if proc.returncode != 0:
        sys.exit(f"solver failed (exit {proc.returncode}); see {folder / 'bench.log'}")
    steps_run = step_summaries(read_history(folder / "results" / "histor.dat"))
    return {"wall_s": wall, "peak_gb": peak / 1e9, "steps": steps_run, "description": description,
            "result": read_result(folder / "results" / f"result_{steps:03d}.vtu")}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("simulation", type=Path)
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--ranks", type=int, default=2)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--reference", action="store_true", help="also run with tight tolerances and compare")
    args = ap.parse_args()
    solver, how = find_solver(install_scripts=(SHARED_INSTALL,))
    if solver is None:
        sys.exit(f"no svMultiPhysics: {how}")
    print(f"solver: {solver} ({how}); {args.ranks} ranks")
    changes = parse_settings(args.set)
    with tempfile.TemporaryDirectory(prefix="bench_solver_") as tmp:
        runs = {}
        variants = {"chosen": changes}
        if args.reference:
            base = replace(SimulationParams.from_config(json.loads(
                (args.simulation / "simulation.json").read_text(encoding="utf-8"))["settings"]), **changes)
            variants["reference"] = dict(changes, **{k: getattr(base, k) / f for k, f in TIGHT.items()},
                                         **{k: getattr(base, k) * f for k, f in MORE.items()})
        for name, settings in variants.items():
            folder = Path(tmp) / name
            shutil.copytree(args.simulation, folder, ignore=shutil.ignore_patterns("results", "logs"))
            if settings:
                rebuild_xmls(folder, settings)
            runs[name] = run_steps(folder, solver, args.ranks, args.steps)
            report(name, folder, runs[name])
        if args.reference:
            a, b = runs["chosen"]["result"], runs["reference"]["result"]
            for field in ("velocity", "pressure"):
                x, y = getattr(a, field), getattr(b, field)
                print(f"{field} vs reference: relative L2 difference {np.linalg.norm(x - y) / np.linalg.norm(y):.2e}")


def report(name: str, folder: Path, run: dict) -> None:
    d, steps = run["description"], run["steps"]
    model = load_mesh_complete(folder / "mesh-complete")
    later = steps[1:] or steps
    per_step = float(np.mean([s.seconds for s in later]))
    cycle_steps = d["n_time_steps"] / d["n_cycles"]
    fluxes = face_fluxes(run["result"], outward_face_triangles(model))
    throughput = 0.5 * sum(abs(v) for v in fluxes.values())
    wall = read_displacement_file(folder / "wall_displacement.dat")
    print(f"[{name}] {model.n_points} nodes, {len(model.tets)} tets, {len(wall.global_ids)} wall nodes; "
          f"dt {d['time_step_s']:.4g} s, {cycle_steps:.0f} steps per cycle")
    print(f"[{name}] {len(steps)} steps in {run['wall_s']:.1f} s: {per_step:.2f} s per step after the first "
          f"(first {steps[0].seconds or steps[0].seconds:.2f} s + set-up {run['wall_s'] - sum(s.seconds for s in steps):.1f} s)")
    print(f"[{name}] per step: {np.mean([s.nonlinear_iterations for s in steps]):.1f} nonlinear iterations, "
          f"{np.mean([s.linear_iterations for s in steps]):.0f} linear iterations; "
          f"all converged: {all(s.converged for s in steps)}; peak memory {run['peak_gb']:.2f} GB")
    print(f"[{name}] projected: {per_step * cycle_steps / 3600:.2f} h per cycle "
          f"({per_step * 1e3 / model.n_points:.3f} ms per step per 1000 nodes on these ranks)")
    print(f"[{name}] continuity at step {steps[-1].step}: net outflow {sum(fluxes.values()):.4g} mm^3/s of "
          f"{throughput:.4g} throughput ({abs(sum(fluxes.values())) / max(throughput, 1e-30):.2%})")


if __name__ == "__main__":
    main()
