"""LV volume over the cycle, ejection fraction and cardiac phases (stage 9).

Two volumes per state: the whole model (the fluid domain: LV + LA and aortic stubs) and the
LV part of it: the tets whose centroid lies in the LV label of the reference frame (nearest
label for centroids just outside the mask), followed through the cycle with the mesh. EF and
the phases come from the LV part. Systole runs from the largest to the smallest LV volume
(the mitral opening is closed, the aortic one open); diastole is the rest of the cycle.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
import SimpleITK as sitk
from scipy.ndimage import distance_transform_edt, map_coordinates

from .. import labels as lab
from ..atomic import atomic_path
from .model import MeshModel

SYSTOLE, DIASTOLE = "systole", "diastole"


def nearest_label_image(labels: sitk.Image) -> tuple[np.ndarray, sitk.Image]:
    """Label array where every background voxel takes the label of the nearest labelled voxel."""
    array = sitk.GetArrayFromImage(labels)
    if not np.any(array):
        return array, labels
    _, index = distance_transform_edt(array == 0, sampling=labels.GetSpacing()[::-1], return_indices=True)
    return array[tuple(index)], labels


def lv_tets(model: MeshModel, reference_labels: sitk.Image) -> np.ndarray:
    """Boolean mask of the tets whose centroid is (nearest to) the LV label in the reference frame."""
    filled, grid = nearest_label_image(reference_labels)
    centroids = model.points[model.tets].mean(axis=1)
    direction = np.asarray(grid.GetDirection()).reshape(3, 3)
    index = ((centroids - np.asarray(grid.GetOrigin())) @ direction) / np.asarray(grid.GetSpacing())
    values = map_coordinates(filled, index[:, ::-1].T, order=0, mode="nearest")
    return values == lab.LV


def mask_lv_volume_ml(labels: sitk.Image) -> float:
    """LV blood-pool volume of a label map (voxel count x voxel volume)."""
    voxel = float(np.prod(labels.GetSpacing()))
    return float(np.count_nonzero(sitk.GetArrayViewFromImage(labels) == lab.LV)) * voxel / 1000.0


def ejection_fraction(volumes: np.ndarray) -> float:
    v = np.asarray(volumes, float)
    return float((v.max() - v.min()) / v.max()) if v.max() > 0 else float("nan")


@dataclass
class Phases:
    ed_tau: float       # end diastole (largest LV volume), simulation time
    es_tau: float       # end systole (smallest LV volume)
    period: float

    def phase_at(self, tau: np.ndarray) -> np.ndarray:
        """'systole' for tau in [ED, ES) (cyclically), else 'diastole'."""
        tau = np.mod(np.asarray(tau, float), self.period)
        since_ed = np.mod(tau - self.ed_tau, self.period)
        systole_length = np.mod(self.es_tau - self.ed_tau, self.period)
        return np.where(since_ed < systole_length, SYSTOLE, DIASTOLE)


def cardiac_phases(taus: np.ndarray, lv_volume: np.ndarray, period: float,
                   ed_tolerance_percent: float = 1.0) -> Phases:
    """ED at the largest LV volume, ES at the smallest. The reference frame (tau = 0) is the
    chosen end diastole: it stays ED when its volume is within `ed_tolerance_percent` of the
    largest one (a cubic spline overshoots a little next to the maximum)."""
    taus = np.asarray(taus, float)
    keep = taus < period - 1e-12          # the last state (tau = T) repeats the first
    t, v = taus[keep], np.asarray(lv_volume, float)[keep]
    ed = float(t[np.argmax(v)])
    if v[0] >= v.max() * (1.0 - ed_tolerance_percent / 100.0):
        ed = float(t[0])
    return Phases(ed_tau=ed, es_tau=float(t[np.argmin(v)]), period=float(period))


def plot_volume_curve(path: str | os.PathLike, taus: np.ndarray, lv: np.ndarray, model: np.ndarray,
                      frame_taus: np.ndarray, frame_lv: np.ndarray, frame_model: np.ndarray,
                      mask_lv: np.ndarray | None, phases: Phases, title: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4), dpi=110)
    systole = (phases.phase_at(taus) == SYSTOLE) & (np.asarray(taus) < phases.period - 1e-12)
    ax.fill_between(taus, 0, 1, where=systole, transform=ax.get_xaxis_transform(), color="0.9",
                    label="systole (aortic open)")
    ax.plot(taus, model, color="tab:gray", label="model (LV + stubs), interpolated")
    ax.plot(taus, lv, color="tab:red", label="LV part of the mesh, interpolated")
    ax.plot(frame_taus, frame_model, "o", color="tab:gray", ms=4)
    ax.plot(frame_taus, frame_lv, "o", color="tab:red", ms=4, label="frames")
    if mask_lv is not None:
        ax.plot(frame_taus, mask_lv, "x", color="k", ms=5, label="LV label map")
    ax.set_xlabel("time since reference frame (s)")
    ax.set_ylabel("volume (mL)")
    ax.set_title(title)
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)
