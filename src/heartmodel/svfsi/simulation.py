"""Assemble a ready-to-run svMultiPhysics simulation folder (stage 10).

    simulation/
      mesh-complete/...                    copy of the mesh-complete export (the solver's mesh)
      wall_displacement.dat                prescribed motion, one file per face
      mitral_displacement.dat
      aortic_displacement.dat
      solver_01_systole.xml, ...           one XML per phase segment, run in order
      run_svmultiphysics.sh                runs the segments, each continuing the previous
      simulation.json                      segments, time step, units, phases

Valve phases: in systole (LV volume falling, from end diastole to end systole) the aortic
opening is open (Neumann pressure) and the mitral one closed (it moves with the prescribed,
wall-like motion); in diastole the reverse. The mesh equation moves the whole boundary
(wall and both caps) as prescribed in every segment. svMultiPhysics cannot switch a boundary
condition's type in time, so each phase is its own XML, restarting from the previous
segment's restart file; time and time-step index continue across segments.

Units: the mesh is in mm, time in s; with mass in g, pressure comes out in Pa. Blood density
1.06 g/cm^3 = 1.06e-3 g/mm^3, viscosity 4.0e-3 Pa s = 4.0e-3 g/(mm s).
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np

from ..atomic import write_json, write_text
from ..errors import StageError
from ..vtkio import read_mesh
from .displacement import check_times, write_displacement_file
from .solver_xml import RUN_SCRIPT_TEMPLATE, TEMPLATE, check_solver_xml, render

FACES = ("wall", "mitral", "aortic")
SYSTOLE, DIASTOLE = "systole", "diastole"
OPEN_IN = {SYSTOLE: "aortic", DIASTOLE: "mitral"}
RESTART_NAME = "stFile"                  # the solver writes results/<name>_last.bin
MESH_FILE = "mesh-complete/mesh-complete.mesh.vtu"


@dataclass
class SimulationParams:
    n_cycles: int = 1                   # cardiac cycles to simulate
    steps_per_interval: int = 10        # solver steps between two motion-file times
    density_g_cm3: float = 1.06         # blood
    viscosity_pa_s: float = 4.0e-3      # blood (Newtonian)
    open_cap_pressure_pa: float = 0.0   # Neumann pressure on the open opening
    backflow_stabilization: float = 0.2
    spectral_radius: float = 0.5        # generalised-alpha rho_infinity
    fsi_min_iterations: int = 1
    fsi_max_iterations: int = 10
    fsi_tolerance: float = 1.0e-3
    ls_tolerance: float = 1.0e-2
    ls_max_iterations: int = 15
    ls_ns_gm_max_iterations: int = 10
    ls_ns_gm_tolerance: float = 1.0e-2
    ls_ns_cg_max_iterations: int = 300
    ls_ns_cg_tolerance: float = 1.0e-2
    ls_krylov_dimension: int = 250
    mesh_poisson_ratio: float = 0.3
    mesh_max_iterations: int = 10
    mesh_tolerance: float = 1.0e-4
    mesh_ls_tolerance: float = 1.0e-4
    mesh_ls_max_iterations: int = 1000
    vtk_increment: int = 20             # save results every this many steps
    restart_increment: int = 100        # write the restart file every this many steps
    decimals: int = 5                   # displacement digits after the point (mm)
    executable: str = "svmultiphysics"  # default solver command in run_svmultiphysics.sh
    cost_ms_per_step_per_1k_nodes: float = 200.0  # measured solver cost, for the estimate
    cost_ranks: int = 2                 # MPI ranks that cost was measured on

    @classmethod
    def from_config(cls, cfg: dict | None) -> "SimulationParams":
        cfg = dict(cfg or {})
        known = {f.name for f in fields(cls)}
        unknown = sorted(map(str, set(cfg) - known))
        if unknown:
            raise StageError(f"unknown simulation config keys: {', '.join(unknown)}")
        params = cls(**cfg)
        if params.n_cycles < 1 or params.steps_per_interval < 1:
            raise StageError("simulation.n_cycles and simulation.steps_per_interval must be >= 1")
        return params

    @property
    def density(self) -> float:             # g/mm^3
        return self.density_g_cm3 * 1e-3

    @property
    def viscosity(self) -> float:           # g/(mm s): 1 Pa s = 1 kg/(m s) = 1 g/(mm s)
        return self.viscosity_pa_s


@dataclass
class Segment:
    index: int
    phase: str
    first_step: int         # 1-based index of the segment's first time step
    last_step: int
    dt: float
    continue_previous: bool

    @property
    def start_time(self) -> float:
        return (self.first_step - 1) * self.dt

    @property
    def end_time(self) -> float:
        return self.last_step * self.dt

    @property
    def xml_name(self) -> str:
        return f"solver_{self.index:02d}_{self.phase}.xml"


def phase_segments(period: float, n_intervals: int, params: SimulationParams,
                   ed_tau: float, es_tau: float) -> list[Segment]:
    """Consecutive runs of time steps with the same valve phase over all cycles."""
    steps_per_cycle = n_intervals * params.steps_per_interval
    dt = period / steps_per_cycle
    n_steps = steps_per_cycle * params.n_cycles
    mid = (np.arange(1, n_steps + 1) - 0.5) * dt            # step k covers ((k-1) dt, k dt]
    since_ed = np.mod(mid - ed_tau, period)
    systole = since_ed < np.mod(es_tau - ed_tau, period)
    phases = np.where(systole, SYSTOLE, DIASTOLE)
    segments, start = [], 0
    for k in range(1, n_steps + 1):
        if k == n_steps or phases[k] != phases[start]:
            segments.append(Segment(index=len(segments) + 1, phase=str(phases[start]), first_step=start + 1,
                                    last_step=k, dt=dt, continue_previous=bool(segments)))
            start = k
    return segments


def face_global_ids(face_path: str | os.PathLike) -> np.ndarray:
    from vtk.util.numpy_support import vtk_to_numpy

    face = read_mesh(face_path)
    array = face.GetPointData().GetArray("GlobalNodeID")
    if array is None:
        raise StageError(f"{face_path}: point array GlobalNodeID is missing")
    return vtk_to_numpy(array).astype(np.int64)


def build_simulation(out_dir: str | os.PathLike, mesh_complete_dir: str | os.PathLike, trajectory: dict,
                     params: SimulationParams, case: str, template: str | os.PathLike = TEMPLATE,
                     run_script_template: str | os.PathLike = RUN_SCRIPT_TEMPLATE) -> dict:
    """Write the simulation folder; returns the description written to simulation.json."""
    out, src = Path(out_dir), Path(mesh_complete_dir)
    taus = np.asarray(trajectory["taus"], float)
    period = float(trajectory["period"])
    check_times(taus, period, "interpolated motion")
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    shutil.copytree(src, out / "mesh-complete")
    index_of = {int(g): i for i, g in enumerate(np.asarray(trajectory["boundary_global_ids"]).tolist())}
    disp = np.asarray(trajectory["boundary_displacement"])
    faces = []
    for name in FACES:
        face_file = Path("mesh-complete") / "mesh-surfaces" / f"{name}.vtp"
        if not (out / face_file).exists():
            raise StageError(f"mesh-complete has no face {face_file}")
        ids = face_global_ids(out / face_file)
        missing = [g for g in ids.tolist() if g not in index_of]
        if missing:
            raise StageError(f"face {name}: {len(missing)} nodes have no motion (GlobalNodeID {missing[:5]}...)")
        rows = np.array([index_of[g] for g in ids.tolist()])
        motion_file = f"{name}_displacement.dat"
        write_displacement_file(out / motion_file, taus, ids, disp[:, rows], params.decimals)
        faces.append({"name": name, "face_file": face_file.as_posix(), "motion_file": motion_file,
                      "n_nodes": int(len(ids))})
    timing = {"period_s": period, "motion_times": int(len(taus)), "ed_time_s": float(trajectory["ed_tau"]),
              "es_time_s": float(trajectory["es_tau"]),
              "reference_frame": str(np.asarray(trajectory.get("reference_frame", "")))}
    return write_solver_inputs(out, case, faces, timing, params, template, run_script_template)


def write_solver_inputs(out: Path, case: str, faces: list[dict], timing: dict, params: SimulationParams,
                        template: str | os.PathLike = TEMPLATE,
                        run_script_template: str | os.PathLike = RUN_SCRIPT_TEMPLATE) -> dict:
    """The XML of every segment, the run script and simulation.json, for motion files already written."""
    period = timing["period_s"]
    segments = phase_segments(period, timing["motion_times"] - 1, params, timing["ed_time_s"], timing["es_time_s"])
    for seg in segments:
        open_cap = OPEN_IN[seg.phase]
        closed_cap = "mitral" if open_cap == "aortic" else "aortic"
        seg_faces = []
        for f in faces:
            entry = dict(f)
            if f["name"] == open_cap:
                entry.update(fluid_bc="pressure", note=f"open in {seg.phase}: Neumann pressure")
            elif f["name"] == "wall":
                entry.update(fluid_bc="motion", note="prescribed motion")
            else:
                entry.update(fluid_bc="motion", note=f"closed in {seg.phase}: moves like the wall")
            seg_faces.append(entry)
        text = render(template, case=case, segment=seg, n_segments=len(segments), open_cap=open_cap,
                      closed_cap=closed_cap, faces=seg_faces, dt=seg.dt, period=period,
                      reference_frame=timing["reference_frame"], mesh_name="lv", mesh_file=MESH_FILE,
                      results_folder="results", restart_name=RESTART_NAME, density=params.density,
                      viscosity=params.viscosity, open_pressure=params.open_cap_pressure_pa,
                      **{f.name: getattr(params, f.name) for f in fields(params)})
        check_solver_xml(text, out)
        write_text(out / seg.xml_name, text)
    write_text(out / "run_svmultiphysics.sh", render(run_script_template, case=case, segments=segments,
                                                      executable=params.executable, restart_name=RESTART_NAME))
    n_nodes = read_mesh(out / MESH_FILE).GetNumberOfPoints()
    description = {
        "case": case, "units": {"length": "mm", "time": "s", "mass": "g", "pressure": "Pa",
                                "density": "g/mm^3", "viscosity": "g/(mm s) = Pa s"},
        "density_g_mm3": params.density, "viscosity_g_mm_s": params.viscosity,
        **timing, "n_cycles": params.n_cycles, "time_step_s": segments[0].dt,
        "n_time_steps": segments[-1].last_step, "n_nodes": int(n_nodes),
        "faces": faces,
        "segments": [{"xml": s.xml_name, "phase": s.phase, "open": OPEN_IN[s.phase],
                      "first_step": s.first_step, "last_step": s.last_step,
                      "start_time_s": s.start_time, "end_time_s": s.end_time} for s in segments],
        "estimated_cost": estimated_cost(n_nodes, segments[-1].last_step, params),
        "settings": asdict(params),
    }
    write_json(out / "simulation.json", description)
    for path in out.iterdir():            # temp-file writes are private (0600); share like the mesh
        if path.is_file():
            path.chmod(0o755 if path.suffix == ".sh" else 0o644)
    return description


def estimated_cost(n_nodes: int, n_steps: int, params: SimulationParams) -> dict:
    """Wall time of the whole run from the measured cost per step and mesh node (linear in both)."""
    per_step = params.cost_ms_per_step_per_1k_nodes * n_nodes / 1e6
    hours = per_step * n_steps / 3600
    return {"seconds_per_step": float(f"{per_step:.3g}"), "n_time_steps": int(n_steps),
            "hours": float(f"{hours:.3g}"), "hours_per_cycle": float(f"{hours / params.n_cycles:.3g}"),
            "mpi_ranks": params.cost_ranks,
            "basis": (f"{params.cost_ms_per_step_per_1k_nodes:g} ms per time step per 1000 mesh nodes on "
                      f"{params.cost_ranks} MPI ranks (simulation.cost_ms_per_step_per_1k_nodes, measured with "
                      "benchmarks/bench_solver.py)")}


def rebuild_xmls(folder: str | os.PathLike, changes: dict, template: str | os.PathLike = TEMPLATE,
                 run_script_template: str | os.PathLike = RUN_SCRIPT_TEMPLATE) -> dict:
    """Rewrite a simulation folder's XMLs, run script and simulation.json with changed settings.

    Settings that change the motion files themselves (`decimals`) need the simulation_input rule.
    """
    folder = Path(folder)
    old = json.loads((folder / "simulation.json").read_text(encoding="utf-8"))
    if "decimals" in changes:
        raise StageError("simulation.decimals changes the motion files: rerun the simulation_input rule")
    params = SimulationParams.from_config({**old["settings"], **changes})
    for seg in old["segments"]:
        (folder / seg["xml"]).unlink(missing_ok=True)
    timing = {k: old[k] for k in ("period_s", "motion_times", "ed_time_s", "es_time_s", "reference_frame")}
    return write_solver_inputs(folder, old["case"], old["faces"], timing, params, template, run_script_template)
