"""The whole cycle of a case: interpolated states, volume curve, EF, phases and outputs (stage 9).

`interpolate_cycle` runs once over all states (chunked) and keeps only what later stages need:
volumes per state, the boundary nodes' displacement (for the solver files) and a few states
for the ParaView series. Writers put them on disk atomically.
"""

from __future__ import annotations

import io
import os
from dataclasses import dataclass, field
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np
import vtk

from ..atomic import atomic_path, write_json, write_text
from .interpolate import InterpolationParams, Trajectory, cap_planarity, iter_states, simulation_times
from .model import MeshModel, moved_grid
from .propagate import PropagationParams
from .volume import Phases, cardiac_phases, ejection_fraction, plot_volume_curve


@dataclass
class CycleMotion:
    period: float
    reference_frame: str
    frames: list[str]
    taus: np.ndarray                    # (n_times,) simulation time of each state
    model_volume_ml: np.ndarray         # (n_times,)
    lv_volume_ml: np.ndarray            # (n_times,)
    min_volume_ratio: np.ndarray        # (n_times,) smallest tet volume / reference volume
    boundary_nodes: np.ndarray          # (b,) 0-based node indices (all face nodes)
    boundary_displacement: np.ndarray   # (n_times, b, 3) float32, mm from the reference mesh
    frame_taus: np.ndarray              # (n_frames,) simulation time of each frame (frame order)
    frame_model_volume_ml: np.ndarray
    frame_lv_volume_ml: np.ndarray
    phases: Phases
    cap_planarity_mm: dict
    repaired_states: list
    pvd_states: dict = field(default_factory=dict)   # state index -> points

    @property
    def ef(self) -> float:
        """LV ejection fraction of the measured frames (the interpolated curve dips a little
        below the frames around end systole: cubic undershoot)."""
        return ejection_fraction(self.frame_lv_volume_ml)

    @property
    def interpolated_ef(self) -> float:
        return ejection_fraction(self.lv_volume_ml)

    def summary(self, mask_lv_ml: np.ndarray | None = None) -> dict:
        lv = self.frame_lv_volume_ml
        out = {
            "reference_frame": self.reference_frame,
            "cycle_duration_s": self.period,
            "n_times": int(len(self.taus)),
            "lv_edv_ml": float(lv.max()), "lv_esv_ml": float(lv.min()),
            "ef": self.ef,                                  # LV ejection fraction of the frames (fraction)
            "lv_ef_percent": 100.0 * self.ef,
            "interpolated_lv_ef_percent": 100.0 * self.interpolated_ef,
            "model_ef_percent": 100.0 * ejection_fraction(self.frame_model_volume_ml),
            "ed_time_s": self.phases.ed_tau, "es_time_s": self.phases.es_tau,
            "systole_s": [self.phases.ed_tau, self.phases.es_tau],
            "min_volume_ratio": float(self.min_volume_ratio.min()),
            "cap_planarity_mm": self.cap_planarity_mm,
            "repaired_states": self.repaired_states,
            "time_origin": "simulation time 0 = reference frame",
        }
        if mask_lv_ml is not None:
            out["mask_lv_ef_percent"] = 100.0 * ejection_fraction(mask_lv_ml)
        return out


def interpolate_cycle(model: MeshModel, frame_points: list[np.ndarray], frames: list[str],
                      reference_frame: str, period: float, lv_tet_mask: np.ndarray,
                      params: InterpolationParams, propagation: PropagationParams) -> CycleMotion:
    """Interpolate the frames over one cycle and measure every state."""
    stacked = np.stack(frame_points)
    ref_index = frames.index(reference_frame)
    trajectory = Trajectory(stacked, ref_index, period, params.method)
    taus = simulation_times(params.n_times, period)
    boundary = np.nonzero(model.boundary)[0]
    n = len(taus)
    model_ml, lv_ml, ratio = np.zeros(n), np.zeros(n), np.zeros(n)
    disp = np.zeros((n, len(boundary), 3), np.float32)
    ref_vol = model.volumes()
    planarity: dict[str, float] = {}
    repaired: list[int] = []
    keep = set(_pvd_indices(n, params.pvd_states))
    pvd = {}
    for chunk, info in iter_states(model, trajectory, taus, propagation):
        repaired += info["repaired_states"]
        j = chunk.indices
        model_ml[j] = chunk.volumes.sum(axis=1) / 1000.0
        lv_ml[j] = chunk.volumes[:, lv_tet_mask].sum(axis=1) / 1000.0
        ratio[j] = (chunk.volumes / ref_vol).min(axis=1)
        disp[j] = (chunk.points[:, boundary] - model.points[boundary]).astype(np.float32)
        for name, value in cap_planarity(model, chunk.points).items():
            planarity[name] = max(planarity.get(name, 0.0), value)
        for s, jj in enumerate(j.tolist()):
            if jj in keep:
                pvd[jj] = chunk.points[s].copy()
    frame_vol = np.stack([model.volumes(p) for p in stacked[trajectory.frame_order]])
    return CycleMotion(
        period=float(period), reference_frame=reference_frame, frames=list(frames), taus=taus,
        model_volume_ml=model_ml, lv_volume_ml=lv_ml, min_volume_ratio=ratio,
        boundary_nodes=boundary, boundary_displacement=disp,
        frame_taus=trajectory.frame_taus.copy(),
        frame_model_volume_ml=frame_vol.sum(axis=1) / 1000.0,
        frame_lv_volume_ml=frame_vol[:, lv_tet_mask].sum(axis=1) / 1000.0,
        phases=cardiac_phases(taus, lv_ml, period, params.ed_tolerance_percent), cap_planarity_mm=planarity,
        repaired_states=repaired, pvd_states=pvd)


def _pvd_indices(n_times: int, n_states: int) -> list[int]:
    if n_states <= 0:
        return []
    # the last state repeats the first: spread the series over [0, T)
    return sorted(set(np.linspace(0, n_times - 1, n_states, endpoint=False).round().astype(int).tolist()))


# --- writers ------------------------------------------------------------------------------

def frame_order_ids(motion: CycleMotion) -> list[str]:
    ref = motion.frames.index(motion.reference_frame)
    n = len(motion.frames)
    return [motion.frames[(ref + k) % n] for k in range(n)]


def write_volume_csv(path: str | os.PathLike, motion: CycleMotion,
                     mask_lv_ml: dict[str, float] | None = None) -> None:
    """One row per frame (kind=frame) and per interpolated state (kind=interpolated)."""
    buf = io.StringIO()
    buf.write("kind,frame,time_s,model_volume_ml,lv_volume_ml,mask_lv_volume_ml,phase\n")
    phase_frames = motion.phases.phase_at(motion.frame_taus)
    for fid, tau, vm, vl, ph in zip(frame_order_ids(motion), motion.frame_taus, motion.frame_model_volume_ml,
                                    motion.frame_lv_volume_ml, phase_frames):
        mask = f"{mask_lv_ml[fid]:.4f}" if mask_lv_ml and fid in mask_lv_ml else ""
        buf.write(f"frame,{fid},{tau:.6f},{vm:.4f},{vl:.4f},{mask},{ph}\n")
    for tau, vm, vl, ph in zip(motion.taus, motion.model_volume_ml, motion.lv_volume_ml,
                               motion.phases.phase_at(motion.taus)):
        buf.write(f"interpolated,,{tau:.6f},{vm:.4f},{vl:.4f},,{ph}\n")
    write_text(path, buf.getvalue())


def write_ef_csv(path: str | os.PathLike, motion: CycleMotion,
                 mask_lv_ml: dict[str, float] | None = None) -> None:
    """One row: EDV, ESV and EF of the LV part of the mesh (frames; interpolated curve beside)."""
    lv = motion.frame_lv_volume_ml
    mask = ejection_fraction([mask_lv_ml[f] for f in motion.frames]) if mask_lv_ml else float("nan")
    write_text(path, "edv_ml,esv_ml,ef_percent,interpolated_ef_percent,mask_ef_percent,ed_time_s,es_time_s\n"
               f"{lv.max():.4f},{lv.min():.4f},{100 * motion.ef:.3f},{100 * motion.interpolated_ef:.3f},"
               f"{100 * mask:.3f},{motion.phases.ed_tau:.6f},{motion.phases.es_tau:.6f}\n")


def write_volume_plot(path: str | os.PathLike, motion: CycleMotion, case: str,
                      mask_lv_ml: dict[str, float] | None = None) -> None:
    mask = None
    if mask_lv_ml:
        mask = np.array([mask_lv_ml.get(f, np.nan) for f in frame_order_ids(motion)])
    title = (f"{case}: LV EF {100 * motion.ef:.1f} % (EDV {motion.frame_lv_volume_ml.max():.1f} mL, "
             f"ESV {motion.frame_lv_volume_ml.min():.1f} mL; frames)")
    plot_volume_curve(path, motion.taus, motion.lv_volume_ml, motion.model_volume_ml, motion.frame_taus,
                      motion.frame_lv_volume_ml, motion.frame_model_volume_ml, mask, motion.phases, title)


def write_trajectory(path: str | os.PathLike, motion: CycleMotion, model: MeshModel) -> None:
    """What the solver-input stage needs, in one compressed file."""
    with atomic_path(path, suffix=".npz") as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(
                fh, taus=motion.taus, period=motion.period,
                boundary_nodes=motion.boundary_nodes,
                boundary_global_ids=model.global_ids[motion.boundary_nodes],
                boundary_displacement=motion.boundary_displacement,
                lv_volume_ml=motion.lv_volume_ml, model_volume_ml=motion.model_volume_ml,
                ed_tau=motion.phases.ed_tau, es_tau=motion.phases.es_tau,
                reference_frame=motion.reference_frame)


def write_pvd(pvd_path: str | os.PathLike, states_dir: str | os.PathLike, motion: CycleMotion,
              model: MeshModel, frame_files: dict[str, str] | None = None) -> list[Path]:
    """ParaView series of the moving mesh: the interpolated states kept in `motion.pvd_states`,
    or (when none were kept) the per-frame meshes `frame_files` at their times."""
    pvd_path, states_dir = Path(pvd_path), Path(states_dir)
    states_dir.mkdir(parents=True, exist_ok=True)
    entries, written = [], []
    if motion.pvd_states:
        for j in sorted(motion.pvd_states):
            path = states_dir / f"state{j:04d}.vtu"
            _write_vtu_fast(moved_grid(model, motion.pvd_states[j]), path)
            entries.append((motion.taus[j], path))
            written.append(path)
    elif frame_files:
        for fid, tau in zip(frame_order_ids(motion), motion.frame_taus):
            entries.append((tau, Path(frame_files[fid])))
    lines = ['<?xml version="1.0"?>',
             '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">', "  <Collection>"]
    for tau, path in entries:
        rel = os.path.relpath(path, pvd_path.parent)
        lines.append(f'    <DataSet timestep="{tau:.6f}" group="" part="0" file={quoteattr(rel)}/>')
    lines += ["  </Collection>", "</VTKFile>", ""]
    write_text(pvd_path, "\n".join(lines))
    return written


def _write_vtu_fast(grid, path: Path) -> None:
    """Binary .vtu with light zlib compression: ~5x faster than the default level, ~3 % larger
    (the series holds many full meshes)."""
    writer = vtk.vtkXMLUnstructuredGridWriter()
    writer.SetInputData(grid)
    writer.SetDataModeToAppended()
    compressor = vtk.vtkZLibDataCompressor()
    compressor.SetCompressionLevel(1)
    writer.SetCompressor(compressor)
    with atomic_path(path) as tmp:
        writer.SetFileName(str(tmp))
        if not writer.Write():
            raise OSError(f"could not write {path}")


def write_summary(path: str | os.PathLike, motion: CycleMotion, extra: dict | None = None,
                  mask_lv_ml: dict[str, float] | None = None) -> dict:
    mask = np.array([mask_lv_ml[f] for f in motion.frames]) if mask_lv_ml else None
    data = motion.summary(mask)
    if extra:
        data.update(extra)
    write_json(path, data)
    return data
