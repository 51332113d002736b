"""The cost of a case's simulation in the real svMultiPhysics: N time steps, then a cycle projected.

    python benchmarks/bench_solver.py results/demo_ct_cycle/simulation [--steps 10] [--ranks 2]
        [--variant "fsi_tolerance=1e-3" --variant "steps_per_interval=5,fsi_tolerance=1e-3" ...]
        [--reference]

Runs the first N steps of the folder's first segment (its XML unchanged but for the step count
and the result-file interval) on `--ranks` MPI ranks and prints: mesh size, seconds per step (the
first step, with the set-up, apart), nonlinear and linear iterations per step, peak memory of
the solver processes, and the projected wall time of one cycle (seconds per step × the folder's
steps per cycle). Accuracy at the last step: how well continuity holds (net outflow over the
throughput) and, with --reference, the velocity and pressure against one run with every
tolerance 100× tighter, up to 5× the iterations and the folder's own time step, at the same time
(relative L2 difference).

Each `--variant` rebuilds the XMLs with changed `simulation` settings (comma-separated KEY=VALUE;
the case's mesh and motion files are reused) and is measured beside the folder as it is: e.g.
`steps_per_interval=5` halves the steps per cycle. Solver: $SVMULTIPHYSICS, `svmultiphysics` on
PATH, or ../shared/tools/svmultiphysics. Figures, not asserts.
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
from heartmodel.svfsi.runtime import find_solver, solver_command  # noqa: E402
from heartmodel.svfsi.simulation import SimulationParams, rebuild_xmls  # noqa: E402

SHARED_INSTALL = Path(__file__).resolve().parents[2] / "shared" / "tools" / "svmultiphysics" / "install-runtime.sh"
TIGHT = {"fsi_tolerance": 100, "ls_tolerance": 100, "ls_ns_gm_tolerance": 100, "ls_ns_cg_tolerance": 100,
         "mesh_tolerance": 100, "mesh_ls_tolerance": 100}
MORE = {"fsi_max_iterations": 5, "ls_max_iterations": 5, "ls_ns_gm_max_iterations": 5,
        "ls_ns_cg_max_iterations": 5, "mesh_max_iterations": 5}


def parse_settings(text: str) -> dict:
    out = {}
    for pair in filter(None, (p.strip() for p in text.split(","))):
        key, _, value = pair.partition("=")
        kind = type(getattr(SimulationParams(), key))
        out[key] = kind(float(value)) if kind is not str else value
    return out


def run_steps(folder: Path, solver: str, ranks: int, steps: int, save_every: int | None = None) -> dict:
    """Run the first segment's first `steps` steps; time, memory and the saved results."""
    description = json.loads((folder / "simulation.json").read_text(encoding="utf-8"))
    xml = folder / description["segments"][0]["xml"]
    text = xml.read_text(encoding="utf-8")
    text = re.sub(r"<Number_of_time_steps>\s*\d+\s*<", f"<Number_of_time_steps> {steps} <", text)
    text = re.sub(r"<Increment_in_saving_VTK_files>\s*\d+\s*<",
                  f"<Increment_in_saving_VTK_files> {save_every or steps} <", text)
    xml.write_text(text, encoding="utf-8")
    shutil.rmtree(folder / "results", ignore_errors=True)
    command, env = solver_command(solver, xml.name, ranks)
    start, peak = time.perf_counter(), 0
    with open(folder / "bench.log", "w", encoding="utf-8") as log:
        proc = subprocess.Popen(command, cwd=folder, env=env, stdout=log, stderr=subprocess.STDOUT)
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
    steps_run = step_summaries(read_history(folder / "results" / "histor.dat"),
                               description["settings"]["fsi_tolerance"])
    return {"wall_s": wall, "peak_gb": peak / 1e9, "steps": steps_run, "description": description,
            "folder": folder, "result": read_result(folder / "results" / f"result_{steps:03d}.vtu")}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("simulation", type=Path)
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--ranks", type=int, default=2)
    ap.add_argument("--variant", action="append", default=[], metavar="KEY=VALUE,...")
    ap.add_argument("--reference", action="store_true", help="also run with tight tolerances and compare")
    ap.add_argument("--reference-settings", metavar="KEY=VALUE,...",
                    help="the reference's settings instead of the tight tolerances (its time step stays the folder's)")
    ap.add_argument("--only-variants", action="store_true", help="do not also run the folder as it is")
    ap.add_argument("--compare-every", type=int, metavar="K",
                    help="compare with the reference every K steps of each variant (default: the last step)")
    args = ap.parse_args()
    solver, how = find_solver(install_scripts=(SHARED_INSTALL,))
    if solver is None:
        sys.exit(f"no svMultiPhysics: {how}")
    print(f"solver: {solver} ({how}); {args.ranks} ranks")
    base = SimulationParams.from_config(
        json.loads((args.simulation / "simulation.json").read_text(encoding="utf-8"))["settings"])
    variants = {} if args.only_variants and args.variant else {"as is": {}}
    variants.update({v: parse_settings(v) for v in args.variant})
    with tempfile.TemporaryDirectory(prefix="bench_solver_") as tmp:
        runs = {}
        for k, (name, settings) in enumerate(variants.items()):
            folder = Path(tmp) / f"v{k}"
            shutil.copytree(args.simulation, folder, ignore=shutil.ignore_patterns("results", "logs"))
            if settings:
                rebuild_xmls(folder, settings)
            runs[name] = run_steps(folder, solver, args.ranks, args.steps, save_every=args.compare_every)
            report(name, folder, runs[name])
        if not args.reference:
            return
        # one reference at the folder's own time step, saved every step, reaching every variant's end time
        ratios = {name: base.steps_per_interval / replace(base, **settings).steps_per_interval
                  for name, settings in variants.items()}
        tight = {**{k: getattr(base, k) / f for k, f in TIGHT.items()},
                 **{k: getattr(base, k) * f for k, f in MORE.items()}}
        settings = parse_settings(args.reference_settings) if args.reference_settings else tight
        settings.pop("steps_per_interval", None)
        folder = Path(tmp) / "reference"
        shutil.copytree(args.simulation, folder, ignore=shutil.ignore_patterns("results", "logs"))
        rebuild_xmls(folder, settings)
        reference = run_steps(folder, solver, args.ranks, round(args.steps * max(ratios.values())), save_every=1)
        report("reference", folder, reference)
        every = args.compare_every or args.steps
        for name, run in runs.items():
            for step in range(every, args.steps + 1, every):
                mine = read_result(run["folder"] / "results" / f"result_{step:03d}.vtu")
                other = read_result(folder / "results" / f"result_{round(step * ratios[name]):03d}.vtu")
                diffs = ", ".join(
                    f"{field} {np.linalg.norm(getattr(mine, field) - getattr(other, field)) / np.linalg.norm(getattr(other, field)):.2e}"
                    for field in ("velocity", "pressure"))
                t = step * run["description"]["time_step_s"]
                print(f"[{name}] at t = {t * 1e3:.2f} ms vs reference, relative L2 difference: {diffs}")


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
          f"(first {steps[0].seconds:.2f} s + set-up {run['wall_s'] - sum(s.seconds for s in steps):.1f} s)")
    print(f"[{name}] per step: {np.mean([s.nonlinear_iterations for s in steps]):.1f} nonlinear iterations, "
          f"{np.mean([s.linear_iterations for s in steps]):.0f} linear iterations; "
          f"steps converged: {sum(s.converged for s in steps)}/{len(steps)}, linear solves not converged: "
          f"{sum(s.linear_failures for s in steps)}; peak memory {run['peak_gb']:.2f} GB")
    print(f"[{name}] projected: {per_step * cycle_steps / 3600:.2f} h per cycle "
          f"({per_step * 1e6 / model.n_points:.0f} ms per step per 1000 nodes on these ranks)")
    print(f"[{name}] continuity at step {steps[-1].step}: net outflow {sum(fluxes.values()):.4g} mm^3/s of "
          f"{throughput:.4g} throughput ({abs(sum(fluxes.values())) / max(throughput, 1e-30):.2%})")


if __name__ == "__main__":
    main()
