"""A small synthetic LV model with its motion over a cycle, as the solver-input stage gets it."""

from pathlib import Path

import numpy as np

from heartmodel.motion import cycle
from heartmodel.motion.interpolate import InterpolationParams
from heartmodel.motion.propagate import PropagationParams
from heartmodel.motion.synthetic import SyntheticHeart, mesh_complete_model
from heartmodel.motion.volume import lv_tets


def synthetic_motion(root: Path, period: float, n_times: int, n_frames: int = 6, edge_mm: float = 4.0):
    """(mesh model, trajectory dict) of the synthetic heart beating; mesh-complete in root/mesh-complete."""
    heart = SyntheticHeart()
    model = mesh_complete_model(heart, root / "mesh-complete", edge_mm=edge_mm)
    frames = [f"{k:02d}" for k in range(n_frames)]
    frame_points = [model.points + heart.displacement(model.points, k / n_frames) for k in range(n_frames)]
    lv = lv_tets(model, heart.label_map(heart.reference_grid(spacing=2.0), 0.0))
    motion = cycle.interpolate_cycle(model, frame_points, frames, "00", period, lv,
                                     InterpolationParams(n_times=n_times, pvd_states=0), PropagationParams())
    cycle.write_trajectory(root / "trajectory.npz", motion, model)
    with np.load(root / "trajectory.npz") as data:
        return model, {k: data[k] for k in data.files}
