"""The generated simulation folder runs in the real svMultiPhysics solver.

A coarse synthetic LV model (≈1.7 k nodes) moving through a cycle: its whole first segment
(systole) and the first steps of the second (diastole, continuing from the restart file), run with
`run_svmultiphysics.sh` on 2 MPI ranks. Only the last segment's step count is lowered.

Solver: $SVMULTIPHYSICS, else `svmultiphysics` on PATH, else ../shared/tools/svmultiphysics/
install-runtime.sh. Without one the test skips; HEARTMODEL_REQUIRE_SOLVER=1 (set by .ci/run)
turns that skip into a failure.
"""

import json
import os
import re
from pathlib import Path

import numpy as np
import pytest

from heartmodel.motion.model import load_mesh_complete
from heartmodel.svfsi.results import (boundary_tracking_error, face_fluxes, outward_face_triangles, read_history,
                                      read_result, step_summaries)
from heartmodel.svfsi.runtime import find_solver, run_simulation
from heartmodel.svfsi.simulation import SimulationParams, build_simulation

from simulation_case import synthetic_motion

SHARED_INSTALL = Path(__file__).resolve().parents[2] / "shared" / "tools" / "svmultiphysics" / "install-runtime.sh"
EXTRA_STEPS = 3             # steps of the second segment, after the restart
TRACKING_TOL_MM = 1e-6      # computed vs prescribed boundary displacement
CONTINUITY_TOL = 0.05       # |net outflow| / throughput, once the start-up transient has passed


@pytest.fixture(scope="module")
def solver():
    path, how = find_solver(install_scripts=(SHARED_INSTALL,))
    if path is None:
        reason = f"no svMultiPhysics solver found ({how})"
        if os.environ.get("HEARTMODEL_REQUIRE_SOLVER") == "1":
            pytest.fail(reason + "; HEARTMODEL_REQUIRE_SOLVER=1 demands it")
        pytest.skip(reason)
    return path


@pytest.fixture(scope="module")
def solver_run(solver, tmp_path_factory):
    root = tmp_path_factory.mktemp("solver")
    model, trajectory = synthetic_motion(root, period=0.9, n_times=31)
    params = SimulationParams(steps_per_interval=1, vtk_increment=1)
    folder = root / "simulation"
    description = build_simulation(folder, root / "mesh-complete", trajectory, params, "synthetic")
    segments = description["segments"]
    assert [s["phase"] for s in segments[:2]] == ["systole", "diastole"] and segments[0]["last_step"] >= 8
    last_step = segments[1]["first_step"] + EXTRA_STEPS - 1
    xml = folder / segments[1]["xml"]
    text, n = re.subn(r"<Number_of_time_steps>\s*\d+\s*</Number_of_time_steps>",
                      f"<Number_of_time_steps> {last_step} </Number_of_time_steps>", xml.read_text(encoding="utf-8"))
    assert n == 1
    xml.write_text(text, encoding="utf-8")
    for extra in segments[2:]:               # the chain under test ends with the second segment
        (folder / extra["xml"]).unlink()
    script = folder / "run_svmultiphysics.sh"
    script.write_text("".join(line for line in script.read_text(encoding="utf-8").splitlines(keepends=True)
                              if not any(f" {s['xml']} " in line for s in segments[2:])), encoding="utf-8")
    run = run_simulation(folder, solver, ranks=2, timeout_s=1800)
    return folder, description, last_step, run


def test_solver_runs_both_segments(solver_run):
    folder, description, last_step, run = solver_run
    assert run.returncode == 0, run.stdout + run.stderr
    for seg in description["segments"][:2]:
        log = (folder / "logs" / seg["xml"].replace(".xml", ".log")).read_text(encoding="utf-8", errors="replace")
        assert "Parse error" not in log and "Exception" not in log
    results = folder / "results"
    assert sorted(p.name for p in results.glob("result_*.vtu")) == [f"result_{k:03d}.vtu"
                                                                   for k in range(1, last_step + 1)]


def test_every_step_reduces_the_residual(solver_run):
    folder, description, last_step, run = solver_run
    steps = []
    for seg in description["segments"][:2]:
        history = step_summaries(read_history(folder / "logs" / seg["xml"].replace(".xml", ".histor.dat")),
                                 description["settings"]["fsi_tolerance"])
        steps += [s.step for s in history]
        for s in history:     # 30 ms steps on a 4 mm mesh: Newton may stop at its limit, but far down
            assert s.residual_db <= -40, f"step {s.step}: fluid residual fell only {s.residual_db} dB"
            assert s.linear_iterations > 0 and s.linear_failures == 0
    assert steps == list(range(1, last_step + 1))        # the second run went on from the first


def test_boundary_follows_the_prescribed_motion(solver_run):
    folder, description, last_step, run = solver_run
    motion_files = {f["name"]: f["motion_file"] for f in description["faces"]}
    dt = description["time_step_s"]
    boundary = description["segments"][1]["first_step"]
    moved = 0.0
    for step in (1, boundary - 1, boundary, last_step):
        result = read_result(folder / "results" / f"result_{step:03d}.vtu")
        assert np.isfinite(result.velocity).all() and np.isfinite(result.pressure).all()
        errors = boundary_tracking_error(folder, result, step * dt, motion_files)
        assert max(errors.values()) <= TRACKING_TOL_MM, f"step {step}: {errors}"
        moved = max(moved, float(np.abs(result.displacement).max()))
    assert moved > 1.0                                   # the check is not on a mesh at rest


def test_flow_is_driven_and_conserves_volume(solver_run):
    folder, description, last_step, run = solver_run
    model = load_mesh_complete(folder / "mesh-complete")
    triangles = outward_face_triangles(model)
    first = description["segments"][0]
    ejected = 0.0
    for step in range(5, first["last_step"] + 1):       # systole after the start from rest
        fluxes = face_fluxes(read_result(folder / "results" / f"result_{step:03d}.vtu"), triangles)
        throughput = 0.5 * sum(abs(v) for v in fluxes.values())
        assert abs(sum(fluxes.values())) <= CONTINUITY_TOL * throughput, (step, fluxes)
        ejected += fluxes["aortic"] * description["time_step_s"]
    assert ejected > 1000.0                              # mm^3 leave through the open aortic cap
    summary = json.loads((folder / "simulation.json").read_text(encoding="utf-8"))
    assert summary["segments"][0]["open"] == "aortic"
