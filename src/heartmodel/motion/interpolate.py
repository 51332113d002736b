"""Periodic interpolation of node positions through the frames (stage 9).

Time axis: frames are equally spaced over the cycle (frame k at k * T / n_frames after frame
00). The *simulation* time starts at the reference frame (the mesh the solver reads), so
tau = (t - t_ref) mod T; the states are sampled at tau_j = j * T / (n_times - 1), j = 0..n_times-1,
so the first state is the reference mesh (zero displacement) and the last one (tau = T) equals
the first: the solver's periodic, piecewise-linear reading of the file closes the cycle.

Every interpolated state gets its cap nodes projected onto their least-squares plane again
(interpolating coplanar sets does not keep them coplanar) and is checked for collapsed tets,
vectorised over chunks of states; a collapsed state is repaired like a frame or fails.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Iterator

import numpy as np
from scipy.interpolate import CubicSpline, interp1d

from ..errors import StageError
from .meshops import fit_plane, planarity_mm, project_to_plane, signed_tet_volumes
from .model import CAP_NAMES, MeshModel
from .propagate import PropagationParams, repair

# states evaluated together: bounds the temporary arrays to ~ this many tet-states
_TET_STATES_PER_CHUNK = 4_000_000


@dataclass
class InterpolationParams:
    n_times: int = 201          # states per cycle incl. tau = 0 and tau = T (paper: 2000)
    method: str = "cubic"       # cubic (periodic cubic spline) | linear
    pvd_states: int = 25        # states written to the ParaView series (0: the frames only)
    ed_tolerance_percent: float = 1.0   # reference frame stays end diastole within this of max LV volume

    @classmethod
    def from_config(cls, cfg: dict | None) -> "InterpolationParams":
        cfg = dict(cfg or {})
        known = {f.name for f in fields(cls)}
        unknown = sorted(map(str, set(cfg) - known))
        if unknown:
            raise StageError(f"unknown interpolation config keys: {', '.join(unknown)}")
        params = cls(**cfg)
        if params.n_times < 3:
            raise StageError("interpolation.n_times must be at least 3")
        if params.method not in ("cubic", "linear"):
            raise StageError(f"interpolation.method must be 'cubic' or 'linear', not '{params.method}'")
        return params


def frame_times(n_frames: int, period: float) -> np.ndarray:
    """Cycle time of each frame (s) from frame 00: equally spaced."""
    return np.arange(n_frames) * period / n_frames


def simulation_times(n_times: int, period: float) -> np.ndarray:
    return np.linspace(0.0, period, n_times)


class Trajectory:
    """Node positions as a periodic function of simulation time tau (0 = reference frame)."""

    def __init__(self, frame_points: np.ndarray, reference_index: int, period: float, method: str = "cubic"):
        n_frames = len(frame_points)
        if n_frames < 2:
            raise StageError("motion needs at least 2 frames")
        if period <= 0:
            raise StageError(f"cycle duration must be positive, got {period}")
        self.period = float(period)
        self.n_nodes = frame_points.shape[1]
        order = [(reference_index + k) % n_frames for k in range(n_frames)]
        taus = np.arange(n_frames + 1) * period / n_frames
        values = np.concatenate([frame_points[order], frame_points[order[:1]]]).reshape(n_frames + 1, -1)
        if method == "cubic" and n_frames >= 3:
            self._f = CubicSpline(taus, values, axis=0, bc_type="periodic")
        else:
            self._f = interp1d(taus, values, axis=0, kind="linear", assume_sorted=True)
        self.frame_taus = taus[:-1]
        self.frame_order = order

    def __call__(self, tau: np.ndarray) -> np.ndarray:
        tau = np.mod(np.atleast_1d(np.asarray(tau, float)), self.period)
        return self._f(tau).reshape(len(tau), self.n_nodes, 3)

    def frame_tau(self, frame_index: int) -> float:
        return float(self.frame_taus[self.frame_order.index(frame_index)])


def project_caps_states(model: MeshModel, states: np.ndarray) -> np.ndarray:
    """Cap nodes of every state (s, n, 3) projected onto that state's cap plane."""
    for name in CAP_NAMES:
        nodes = model.faces.get(name)
        if nodes is None or len(nodes) < 3:
            continue
        centroid, normal = fit_plane(states[:, nodes])
        states[:, nodes] = project_to_plane(states[:, nodes], centroid, normal)
    return states


@dataclass
class StateChunk:
    indices: np.ndarray         # state indices j
    taus: np.ndarray
    points: np.ndarray          # (s, n, 3), caps projected, repaired
    volumes: np.ndarray         # (s, m) tet volumes (mm^3, reference orientation positive)


def iter_states(model: MeshModel, trajectory: Trajectory, taus: np.ndarray,
                propagation: PropagationParams) -> Iterator[tuple[StateChunk, dict]]:
    """Interpolated, cap-projected, checked states in chunks (with per-chunk repair info)."""
    ref_vol = model.volumes()
    per_chunk = max(1, _TET_STATES_PER_CHUNK // max(len(model.tets), 1))
    for start in range(0, len(taus), per_chunk):
        idx = np.arange(start, min(start + per_chunk, len(taus)))
        states = project_caps_states(model, trajectory(taus[idx]))
        volumes = model.orientation * signed_tet_volumes(states, model.tets)
        bad_states = np.nonzero((volumes < propagation.min_volume_ratio * ref_vol).any(axis=1))[0]
        repaired = []
        for s in bad_states:
            states[s], _ = repair(model, states[s], propagation, what=f"interpolated state at t={taus[idx[s]]:.4f} s")
            volumes[s] = model.volumes(states[s])
            repaired.append(int(idx[s]))
        yield StateChunk(idx, taus[idx], states, volumes), {"repaired_states": repaired}


def cap_planarity(model: MeshModel, states: np.ndarray) -> dict[str, float]:
    out = {}
    for name in CAP_NAMES:
        nodes = model.faces.get(name)
        if nodes is not None and len(nodes) >= 3:
            out[name] = float(planarity_mm(states[:, nodes]).max())
    return out
