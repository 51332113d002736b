"""Read what svMultiPhysics wrote for a simulation folder: its convergence history and result files.

Used to check a run (tests, the solver benchmark): did each time step converge, are velocity and
pressure finite, and does the computed mesh displacement on the boundary follow the prescribed
motion files. Formats, as svMultiPhysics b5fbed03 writes them:

- `histor.dat`: one line per nonlinear iteration of each equation,
  `FS 12-3s 4.1e+01 [-80 9.1e-05 9.1e-05 5.1e-04] [3 -18 52]` = equation (FS fluid/FSI, MS mesh),
  time step-iteration (`s`: results were saved at this step), wall-clock seconds since the run
  started, then [residual drop in dB from the step's first iteration, Ri/R1, Ri/R0, R/Ri] and
  [linear iterations, linear residual drop in dB, % of the time in the linear solver]; a bracket
  written `!` instead marks a residual that grew by over 20 dB (first) or a linear solve that did
  not converge (second). An equation is done when Ri/R1 or Ri/R0 is at most its tolerance, or at
  its iteration limit (svMultiPhysics Integrator::corrector).
- `result_NNN.vtu`: the mesh-complete points in their GlobalNodeID order with point arrays
  Velocity, Pressure, Displacement (from the reference mesh), ...
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import StageError
from ..vtkio import read_mesh
from .displacement import DisplacementFile, read_displacement_file

_HISTORY_LINE = re.compile(
    r"^\s*(?P<eq>[A-Z]{2})\s+(?P<step>\d+)-(?P<it>\d+)s?\s+(?P<t>\S+)\s+"
    r"[\[!]\s*(?P<db>-?\d+)\s+(?P<r1>\S+)\s+(?P<r0>\S+)\s+(?P<rr>\S+)\s*[\]!]\s+"
    r"(?P<lsopen>[\[!])\s*(?P<lsit>-?\d+)\s+(?P<lsdb>-?\d+)\s+(?P<pc>-?\d+)\s*[\]!]")


@dataclass(frozen=True)
class Iteration:
    equation: str           # "FS" (fluid/FSI) or "MS" (mesh)
    step: int               # absolute time-step index
    iteration: int          # nonlinear iteration within the step, from 1
    elapsed_s: float        # wall-clock seconds since the run started
    residual_db: int        # residual relative to the step's first iteration, in dB
    relative_residual: float  # Ri/R1: to the step's first iteration
    initial_relative_residual: float  # Ri/R0: to the run's first iteration
    linear_iterations: int
    linear_converged: bool

    def meets(self, tolerance: float) -> bool:
        return min(self.relative_residual, self.initial_relative_residual) <= tolerance


def read_history(path: str | os.PathLike) -> list[Iteration]:
    """Every nonlinear iteration logged in histor.dat (several runs append to one file)."""
    path = Path(path)
    if not path.is_file():
        raise StageError(f"no solver history {path}")
    rows = []
    for line in path.read_text(encoding="utf-8", errors="replace").splitlines():
        m = _HISTORY_LINE.match(line)
        if m:
            rows.append(Iteration(m["eq"], int(m["step"]), int(m["it"]), float(m["t"]), int(m["db"]),
                                  float(m["r1"]), float(m["r0"]), int(m["lsit"]), m["lsopen"] == "["))
    return rows


@dataclass(frozen=True)
class StepSummary:
    step: int
    nonlinear_iterations: int   # of the fluid (FS) equation
    converged: bool             # its last fluid iteration met the tolerance (else: stopped at the limit)
    residual_db: int            # the fluid residual drop over the step's iterations
    linear_iterations: int      # all linear iterations of the step, both equations
    linear_failures: int        # linear solves that did not converge
    seconds: float              # wall-clock time of the step


def step_summaries(history: list[Iteration], fluid_tolerance: float) -> list[StepSummary]:
    """One summary per time step, in the order the steps ran (`fluid_tolerance`: the FSI equation's)."""
    by_step: dict[int, list[Iteration]] = {}
    for row in history:
        by_step.setdefault(row.step, []).append(row)
    summaries, previous_end = [], None
    for step, rows in by_step.items():
        fluid = [r for r in rows if r.equation == "FS"] or rows
        end = max(r.elapsed_s for r in rows)
        # the first step of a run (segment) counts from the start of its time loop
        seconds = end - previous_end if previous_end is not None and end >= previous_end else end
        summaries.append(StepSummary(step, len(fluid), fluid[-1].meets(fluid_tolerance),
                                     min(r.residual_db for r in fluid),
                                     sum(max(r.linear_iterations, 0) for r in rows),
                                     sum(not r.linear_converged for r in rows), seconds))
        previous_end = end
    return summaries


@dataclass
class Result:
    points: np.ndarray          # (n, 3) reference positions, GlobalNodeID order
    velocity: np.ndarray        # (n, 3)
    pressure: np.ndarray        # (n,)
    displacement: np.ndarray    # (n, 3) mesh displacement from the reference


def read_result(path: str | os.PathLike) -> Result:
    from vtk.util.numpy_support import vtk_to_numpy

    mesh = read_mesh(path)
    data = mesh.GetPointData()
    arrays = {}
    for name in ("Velocity", "Pressure", "Displacement"):
        array = data.GetArray(name)
        if array is None:
            raise StageError(f"{path}: solver result has no point array {name}")
        arrays[name] = vtk_to_numpy(array).astype(float)
    return Result(vtk_to_numpy(mesh.GetPoints().GetData()).astype(float), arrays["Velocity"],
                  arrays["Pressure"].reshape(-1), arrays["Displacement"])


def prescribed_displacement(motion: DisplacementFile, time: float) -> np.ndarray:
    """The face's displacement at `time` as the solver reads the file: linear, periodic in the last time."""
    period = float(motion.times[-1])
    t = float(np.mod(time, period))
    k = int(np.clip(np.searchsorted(motion.times, t, side="right") - 1, 0, len(motion.times) - 2))
    w = (t - motion.times[k]) / (motion.times[k + 1] - motion.times[k])
    return (1 - w) * motion.displacement[k] + w * motion.displacement[k + 1]


def boundary_tracking_error(simulation_dir: str | os.PathLike, result: Result, time: float,
                            motion_files: dict[str, str]) -> dict[str, float]:
    """Per face, the largest distance (mesh units) between computed and prescribed displacement."""
    errors = {}
    for face, name in motion_files.items():
        motion = read_displacement_file(Path(simulation_dir) / name)
        computed = result.displacement[motion.global_ids - 1]
        errors[face] = float(np.linalg.norm(computed - prescribed_displacement(motion, time), axis=1).max())
    return errors


def outward_face_triangles(model) -> dict[str, np.ndarray]:
    """Each face's triangles (node indices) ordered so their normals point out of the mesh."""
    opposite = {}
    for tet in model.tets:
        for k in range(4):
            opposite[tuple(sorted(np.delete(tet, k).tolist()))] = tet[k]
    oriented = {}
    x = model.points
    for name, tri in model.face_triangles.items():
        tri = np.array(tri, copy=True)
        inner = np.array([opposite[tuple(sorted(t))] for t in tri.tolist()])
        normal = np.cross(x[tri[:, 1]] - x[tri[:, 0]], x[tri[:, 2]] - x[tri[:, 0]])
        inward = np.einsum("ij,ij->i", normal, x[inner] - x[tri[:, 0]]) > 0
        tri[inward] = tri[inward][:, ::-1]
        oriented[name] = tri
    return oriented


def face_fluxes(result: Result, triangles: dict[str, np.ndarray]) -> dict[str, float]:
    """Outward flux of the fluid velocity through each face of the moved mesh (mesh units^3 / time).

    Incompressible flow: their sum is zero (what leaves through the open cap equals the volume the
    wall and the closed cap sweep), so the sum measures how well continuity was solved.
    """
    x = result.points + result.displacement
    fluxes = {}
    for name, tri in triangles.items():
        area_normal = 0.5 * np.cross(x[tri[:, 1]] - x[tri[:, 0]], x[tri[:, 2]] - x[tri[:, 0]])
        mean_velocity = result.velocity[tri].mean(axis=1)
        fluxes[name] = float(np.einsum("ij,ij->", area_normal, mean_velocity))
    return fluxes
