"""Segment one frame with the three-view ensemble and put the labels on the frame's own grid.

The network volume (preprocess stage: [-1, 1], isotropic, the frame's direction) is first
reoriented to LPS by an exact axis permutation/flip (`DICOMOrient`). If the scan is still
oblique, it is resliced (linear) onto a grid aligned with the patient axes, so the axial, coronal
and sagittal networks see the anatomy as they were trained; otherwise it is area-averaged to the
networks' input size. With `roi_locate_size`, a coarse first pass over the whole cube finds the
heart and the networks then see a cube round it at their input size (finer voxels where the
field of view is much wider than the heart). Each view slices the volume along one axis, the
three softmax volumes are averaged, stray components of LV / LA / aorta are dropped, the
probabilities are upsampled (trilinear, near boundaries only) to the network resolution, and the
argmax is mapped to MM-WHS values and resampled (nearest) onto the frame's grid.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import SimpleITK as sitk
import torch
import torch.nn.functional as F

from .. import labels as L
from ..errors import StageError
from ..heart_pose import CUES, reversed_axes
from .dataset import VIEWS
from .labelmap_import import LABEL_PIXEL_TYPE
from .train import WEIGHTS_NAME, load_weights
from .unet import UNet2D, fold_batchnorm

log = logging.getLogger(__name__)
ORIENTATION = "LPS"


@dataclass(frozen=True)
class InferParams:
    weights_dir: str = "resources/models"
    views: tuple[str, ...] = VIEWS
    batch_size: int = 16                # slices per forward pass
    input_size: int = 160               # 0: the size the weights were trained at (shipped: 128; model card)
    skip_empty_slices: bool = True      # slices wholly beyond the scan (or all -1) are background, not run
    channels_last: bool = True          # convolution memory layout: same labels, ~25 % faster on 2 cores (model card)
    # structure -> keep only its 3D components at least this fraction of its largest one
    # (1.0: largest only; the aorta may be two parts when the arch leaves the field of view)
    component_filter: dict = field(default_factory=lambda: {"LV": 1.0, "LA": 1.0, "Ao": 0.35})
    reslice_above_deg: float = 5.0      # oblique scans: reslice onto patient axes (180: never)
    # > 0: a first pass at this size over the whole cube finds the heart, and the networks then
    # see only a cube round it (its bounding box + roi_margin_mm) at input_size: finer voxels
    roi_locate_size: int = 96
    roi_margin_mm: float = 20.0
    roi_min_voxel_mm: float = 1.2       # ... and no smaller than input_size x this (trained on 0.9-2.0 mm)
    # modality -> {structure: weight}: the networks' probabilities of a structure x this before the
    # argmax (calibrated per modality, scripts/calibrate_class_prior.py; others 1; {} none). CT's LA
    # weight: the networks under-call the LA on CT (model card)
    class_prior: dict = field(default_factory=lambda: {"CT": {"LA": 1.492}})
    # modality -> {"A/B": weight}: where A and B are a voxel's two likeliest classes, A's probability
    # x weight (after class_prior; {} none). The networks put the LV's valve boundaries inside the
    # LV on real anatomies (model card)
    boundary_prior: dict = field(default_factory=lambda: {"CT": {"LV/Ao": 4.48, "LV/LA": 1.49},
                                                          "MR": {"LV/Ao": 4.48}})
    # time series: each frame's probabilities + this x each neighbour's in the cycle (`fuse_over_time`,
    # the `fuse_segmentation` rule); 0: off
    temporal_fusion: float = 0.0
    # the networks saw only normal hearts (model card): a pass whose labels show an axis reversed by
    # more than these (mm; `heart_pose.CUES`) is run again on the cube flipped along those axes, kept
    # if the networks are surer of it (`flip_if_surer`; None: never)
    pose_check: dict | None = field(default_factory=lambda: {"lv_right_of_rv_mm": 0.0, "la_in_front_of_lv_mm": 0.0,
                                                             "la_below_lv_mm": 0.0})

    @classmethod
    def from_config(cls, section: dict) -> "InferParams":
        known = {k: (tuple(v) if isinstance(v, list) else v) for k, v in section.items()
                 if k in cls.__dataclass_fields__}
        return cls(**known)


def class_weights(params: InferParams, modality: str | None) -> torch.Tensor | None:
    """`params.class_prior`'s weights for `modality` as one per class, or None (no prior for it)."""
    prior = params.class_prior.get(modality) if modality else None
    if not prior:
        return None
    weights = torch.ones(L.N_CLASSES)
    for name, weight in prior.items():
        if name not in L.MMWHS_LABELS:
            raise StageError(f"segmentation.class_prior.{modality}: unknown structure '{name}' "
                             f"(one of {', '.join(L.MMWHS_LABELS)})")
        if not float(weight) > 0:
            raise StageError(f"segmentation.class_prior.{modality}.{name} must be > 0, not {weight}")
        weights[L.class_index(name)] = float(weight)
    return weights


def boundary_weights(params: InferParams, modality: str | None) -> list[tuple[int, int, float]]:
    """`params.boundary_prior`'s pairs for `modality` as (class A, class B, weight on A)."""
    prior = params.boundary_prior.get(modality) if modality else None
    pairs = []
    for key, weight in (prior or {}).items():
        names = str(key).split("/")
        what = f"segmentation.boundary_prior.{modality}.{key}"
        if len(names) != 2 or names[0] == names[1] or not set(names) <= set(L.CLASS_NAMES):
            raise StageError(f"{what}: not a pair 'A/B' of two classes (of {', '.join(L.CLASS_NAMES)})")
        if not float(weight) > 0:
            raise StageError(f"{what} must be > 0, not {weight}")
        a, b = (L.class_index(n) for n in names)
        if any({a, b} == {c, d} for c, d, _ in pairs):
            raise StageError(f"{what}: that pair is given twice")
        pairs.append((a, b, float(weight)))
    return pairs


@torch.inference_mode()
def weigh_boundaries(probs: torch.Tensor, pairs: list[tuple[int, int, float]]) -> torch.Tensor:
    """In place: where classes A and B are a voxel's two likeliest, A's probability x its weight.
    The pairs are found before any weight is applied, so their order does not matter."""
    if not pairs:
        return probs
    top, total = probs.amax(0), probs.sum(0)
    others = probs.shape[0] - 2
    found = []
    for a, b, _ in pairs:
        # Only where A or B wins, and the lower of the two is at least the mean of the other classes,
        # can they be the two likeliest: the rest of the cube is skipped (a full top-2 over the classes
        # took ~4 x longer; without the mean test a pair with the background, which wins most of
        # the cube, took ~4 x longer too). The mean test has a margin for rounding; the exact test follows.
        pa, pb = probs[a], probs[b]
        candidate = (torch.maximum(pa, pb) >= top) & (others * torch.minimum(pa, pb) >= (total - pa - pb) * (1 - 1e-5))
        where = torch.nonzero(candidate, as_tuple=True)
        column = probs[(slice(None), *where)]           # a copy: its A and B rows may be overwritten
        lower = torch.minimum(column[a], column[b])
        column[[a, b]] = -torch.inf
        pair = lower >= column.amax(0)
        found.append(tuple(w[pair] for w in where))
    for (a, _, weight), where in zip(pairs, found):
        probs[a][where] *= weight
    return probs


@dataclass
class ViewModel:
    view: str
    model: UNet2D
    input_size: int


def load_models(weights_dir: str | os.PathLike, views=VIEWS) -> list[ViewModel]:
    """The view networks from `<weights_dir>/unet_<view>.pt` (BatchNorm folded for speed)."""
    models = []
    for view in views:
        path = Path(weights_dir) / WEIGHTS_NAME.format(view=view)
        if not path.exists():
            raise StageError(f"segmentation weights {path} are missing; train them with "
                             "`snakemake train_segmentation` or set segmentation.weights_dir")
        model, info = load_weights(path)
        if info["view"] != view or info["orientation"] != ORIENTATION:
            raise StageError(f"{path}: weights are for view {info['view']} / {info['orientation']}, "
                             f"not {view} / {ORIENTATION}")
        if info["class_to_label"] != list(L.CLASS_TO_LABEL):
            raise StageError(f"{path}: class order {info['class_to_label']} differs from {L.CLASS_TO_LABEL}")
        models.append(ViewModel(view, fold_batchnorm(model), int(info["input_size"])))
    return models


def _view_slices(volume: torch.Tensor, view: str) -> torch.Tensor:
    """(n, H, W) slices of an LPS array [z, y, x]: axial [y, x], coronal [z, x], sagittal [z, y]."""
    if view == "axial":
        return volume
    if view == "coronal":
        return volume.permute(1, 0, 2)
    if view == "sagittal":
        return volume.permute(2, 0, 1)
    raise ValueError(f"unknown view {view!r}")


def _to_volume_layout(probs: torch.Tensor, view: str) -> torch.Tensor:
    """Slice-major probabilities (n, C, H, W) of `view` back to (C, z, y, x)."""
    if view == "axial":
        return probs.permute(1, 0, 2, 3)
    if view == "coronal":
        return probs.permute(1, 2, 0, 3)
    return probs.permute(1, 2, 3, 0)


@torch.inference_mode()
def predict_probabilities(volume: torch.Tensor, models: list[ViewModel], params: InferParams,
                          scanned: torch.Tensor | None = None) -> torch.Tensor:
    """Mean softmax (C, z, y, x) of the view networks on a cubic LPS volume [z, y, x].

    `scanned` (bool, same shape): voxels within (or next to) the scan's field of view; slices
    without any are not run (background), as their labels would be dropped anyway."""
    n_classes = L.N_CLASSES
    total = torch.zeros((n_classes,) + tuple(volume.shape), dtype=torch.float32)
    for vm in models:
        slices = _view_slices(volume, vm.view)
        model = vm.model.to(memory_format=torch.channels_last) if params.channels_last else vm.model
        out = torch.zeros((slices.shape[0], n_classes) + tuple(slices.shape[1:]), dtype=torch.float32)
        out[:, 0] = 1.0  # skipped (empty) slices: background
        keep = torch.arange(slices.shape[0])
        if params.skip_empty_slices:
            keep = keep[(slices[keep] > -1.0 + 1e-4).flatten(1).any(1)]
            if scanned is not None:
                keep = keep[_view_slices(scanned, vm.view)[keep].flatten(1).any(1)]
        for start in range(0, len(keep), params.batch_size):
            idx = keep[start:start + params.batch_size]
            x = slices[idx].unsqueeze(1).contiguous()
            if params.channels_last:
                x = x.contiguous(memory_format=torch.channels_last)
            out[idx] = torch.softmax(model(x), dim=1).contiguous()
        total += _to_volume_layout(out, vm.view)
    return total / len(models)


def _axis_map(n_fine: int, n_coarse: int):
    """Per fine index along one axis: nearest coarse index, and the two trilinear neighbours + weight
    (align_corners=False convention, source coordinate clamped at the edges as torch does)."""
    coord = (torch.arange(n_fine, dtype=torch.float64) + 0.5) * (n_coarse / n_fine) - 0.5
    nearest = torch.round(coord).clamp(0, n_coarse - 1).long()
    coord = coord.clamp(min=0.0)
    lo = torch.floor(coord).long().clamp(max=n_coarse - 1)
    hi = (lo + 1).clamp(max=n_coarse - 1)
    frac = (coord - lo).clamp(0.0, 1.0).float()
    return nearest, lo, hi, frac


def _argmax_upsampled(probs: torch.Tensor, size: int, winner: np.ndarray | None = None) -> torch.Tensor:
    """argmax over classes of the probabilities upsampled (trilinear) to size³, as uint8.

    Same result as interpolating all classes everywhere, at a fraction of the cost: away from
    label boundaries every trilinear neighbour has the same winner, so only fine voxels whose
    coarse 3x3x3 neighbourhood holds more than one label are interpolated. `winner`:
    `probs.argmax(0)` when the caller has it (the component filter's).
    """
    m = probs.shape[1]
    coarse = (probs.argmax(0) if winner is None else torch.from_numpy(winner)).to(torch.uint8)
    if m == size:
        return coarse
    nearest, lo, hi, frac = _axis_map(size, m)

    index = np.ix_(nearest.numpy(), nearest.numpy(), nearest.numpy())

    def expand(volume):  # nearest-neighbour upsampling (numpy: torch's uint8 index_select is slow)
        return torch.from_numpy(np.ascontiguousarray(volume.numpy()[index]))

    labels = expand(coarse)
    as_float = coarse.float()[None, None]
    edge = (F.max_pool3d(as_float, 3, 1, 1) != -F.max_pool3d(-as_float, 3, 1, 1))[0, 0]
    z, y, x = torch.nonzero(expand(edge), as_tuple=True)
    if len(z) == 0:
        return labels
    table = probs.permute(1, 2, 3, 0).contiguous()  # (m, m, m, C): one gather per corner
    acc = torch.zeros((len(z), probs.shape[0]), dtype=torch.float32)
    for iz, wz in ((lo[z], 1.0 - frac[z]), (hi[z], frac[z])):
        for iy, wy in ((lo[y], 1.0 - frac[y]), (hi[y], frac[y])):
            for ix, wx in ((lo[x], 1.0 - frac[x]), (hi[x], frac[x])):
                acc += (wz * wy * wx)[:, None] * table[iz, iy, ix]
    labels[z, y, x] = acc.argmax(1).to(torch.uint8)
    return labels


@torch.inference_mode()
def keep_large_components(probs: torch.Tensor, c: int, min_fraction: float = 1.0,
                          winner: np.ndarray | None = None) -> bool:
    """In place: where a class wins in a 3D component (26-connected) smaller than `min_fraction`
    of its largest one, its probability is zeroed, so those voxels go to the runner-up class
    (usually a neighbour or background). Stray islands disappear; an aorta whose arch leaves the
    field of view (ascending and descending parts apart) keeps both parts. 1.0: largest only.
    `winner`: `probs.argmax(0)` as numpy, kept up to date in place (the full argmax is the
    costly part: ~0.4 s at 160^3)."""
    from scipy import ndimage

    if winner is None:
        winner = probs.argmax(0).numpy()
    components, n = ndimage.label(winner == c, np.ones((3, 3, 3), bool))
    if n <= 1:
        return False
    sizes = np.bincount(components.ravel())
    sizes[0] = 0
    small = np.zeros(n + 1, bool)
    small[1:] = sizes[1:] < min_fraction * sizes.max()
    if not small.any():
        return False
    where = np.nonzero(small[components])
    index = tuple(torch.from_numpy(w) for w in where)
    probs[c][index] = 0.0
    winner[where] = probs[(slice(None), *index)].argmax(0).numpy()
    return True


def filter_components(probs: torch.Tensor, min_fractions: dict, max_rounds: int = 4) -> np.ndarray:
    """`keep_large_components` for each structure, repeated until nothing changes: voxels taken
    from one class can make a new stray island of another (e.g. a pulmonary-artery part first
    called aorta becomes "LV", its runner-up, once the aorta's stray part is dropped).
    Returns the filtered probabilities' argmax over classes (numpy)."""
    classes = {L.class_index(name): float(f) for name, f in min_fractions.items()}
    winner = probs.argmax(0).numpy()
    for _ in range(max_rounds):
        changed = [keep_large_components(probs, c, f, winner) for c, f in classes.items()]
        if not any(changed):
            break
    return winner


def _cube(centre, side: float, size: int, direction) -> sitk.Image:
    """An empty size³ grid of the cube with this centre, side (mm) and direction. Voxel centres
    follow the area-averaging convention (align_corners=False)."""
    direction = np.asarray(direction, float).reshape(3, 3)
    spacing = side / size
    grid = sitk.Image([size] * 3, sitk.sitkFloat32)
    grid.SetSpacing([spacing] * 3)
    grid.SetDirection(direction.ravel().tolist())
    grid.SetOrigin((np.asarray(centre, float) - direction @ np.full(3, spacing * (size - 1) / 2.0)).tolist())
    return grid


def _cube_geometry(image: sitk.Image, size: int, direction=None) -> sitk.Image:
    """An empty size³ grid over the same cube as `image` (same centre and side), optionally with
    another direction."""
    n = image.GetSize()[0]
    old_dir = np.asarray(image.GetDirection()).reshape(3, 3)
    centre = np.asarray(image.GetOrigin()) + old_dir @ np.full(3, image.GetSpacing()[0] * (n - 1) / 2.0)
    return _cube(centre, image.GetSpacing()[0] * n, size, old_dir if direction is None else direction)


def _rotation_deg(direction) -> float:
    d = np.asarray(direction, float).reshape(3, 3)
    return float(np.degrees(np.arccos(np.clip((np.trace(d) - 1.0) / 2.0, -1.0, 1.0))))


def segment_network_volume(network: sitk.Image, models: list[ViewModel], params: InferParams,
                           frame: sitk.Image | None = None,
                           renormalise: Callable[[sitk.Image], sitk.Image] | None = None,
                           keep: dict | None = None, modality: str | None = None) -> sitk.Image:
    """MM-WHS labels (UInt16) on a fine grid over the network cube (or the heart's cube within
    it, `roi_locate_size`), in patient (LPS) axes (`network_probabilities`). `keep`: given, the
    probabilities, the cube they lie on, the network volume's spacing and the axes along which the
    networks saw the cube flipped ("probabilities", "grid", "fine_spacing", "flips"; `labels_on_cube`
    makes these labels of them)."""
    probs, winner, grid, fine_spacing, flips = network_probabilities(network, models, params, frame, renormalise,
                                                                      modality)
    if keep is not None:
        keep.update(probabilities=probs, grid=grid, fine_spacing=fine_spacing, flips=flips)
    return labels_on_cube(probs, grid, fine_spacing, winner)


def labels_on_cube(probs: torch.Tensor, grid: sitk.Image, fine_spacing: float,
                   winner: np.ndarray | None = None) -> sitk.Image:
    """MM-WHS labels (UInt16) of the probabilities (C, z, y, x) on `grid`, upsampled to (at least)
    the network volume's resolution `fine_spacing` (`winner`: their filtered argmax, if known)."""
    input_size = grid.GetSize()[0]
    fine_size = max(input_size, int(round(grid.GetSpacing()[0] * input_size / fine_spacing)))
    classes = _argmax_upsampled(probs, fine_size, winner).numpy()
    labels = sitk.GetImageFromArray(np.asarray(L.CLASS_TO_LABEL, np.uint16)[classes])
    labels.CopyInformation(_cube_geometry(grid, fine_size))
    return labels


def fuse_over_time(probs: torch.Tensor, grid: sitk.Image, neighbours: list[tuple[torch.Tensor, sitk.Image]],
                   weight: float) -> torch.Tensor:
    """A frame's probabilities (C, z, y, x on `grid`) blended with its neighbours' in time:
    (1 - n w) P + w sum_j P_j, each P_j resampled (linear) from its own cube onto `grid`; where a
    neighbour's cube does not reach, the frame's own P stands in for it. Against neighbours that
    all call a voxel otherwise, the frame's class p holds iff p > 1/2 + n w / (2 (1 - n w)) (0.71 at
    n = 2, w = 0.15): confident voxels keep their class, hesitant ones (label flicker) follow the
    neighbours'."""
    if not neighbours or weight <= 0:
        return probs
    if not weight * len(neighbours) < 1:
        raise StageError(f"temporal fusion weight {weight} x {len(neighbours)} neighbours must be < 1")
    total = probs * (1.0 - weight * len(neighbours))
    for other, other_grid in neighbours:
        for c in range(probs.shape[0]):
            image = sitk.GetImageFromArray(other[c].numpy())
            image.CopyInformation(other_grid)
            moved = torch.from_numpy(sitk.GetArrayFromImage(
                sitk.Resample(image, grid, sitk.Transform(), sitk.sitkLinear, -1.0, sitk.sitkFloat32)))
            total[c] += weight * torch.where(moved < 0, probs[c], moved)
    return total


def network_probabilities(network: sitk.Image, models: list[ViewModel], params: InferParams,
                          frame: sitk.Image | None = None,
                          renormalise: Callable[[sitk.Image], sitk.Image] | None = None,
                          modality: str | None = None):
    """(probabilities, their filtered argmax, the cube they lie on, the network volume's spacing,
    the axes along which the networks saw the cube flipped to give them, e.g. "x" or "" (`flip_if_surer`)):
    the networks' mean softmax (C, z, y, x) over the network cube (or the heart's cube within it,
    `roi_locate_size`), in patient (LPS) axes, and the component filter's winners (numpy).

    `frame` (its grid only): slices of the cube wholly beyond the scan are not segmented.
    `renormalise` (the heart's cube -> a network volume like `network`): the second pass sees the
    scan normalised over the heart's cube (`preprocess.heart_cube_normaliser`), when one is found.

    The axes are first permuted/flipped to the nearest LPS order (exact). If the scan is oblique
    (more than `reslice_above_deg` left after that), the volume is resliced (linear) onto a grid
    aligned with the patient axes, so the views really are axial, coronal and sagittal as in
    training; the corners of the cube that leave that grid count as background.
    """
    size = network.GetSize()
    if len(set(size)) != 1:
        raise StageError(f"network input must be a cube, got size {size}")
    oriented = sitk.DICOMOrient(network, ORIENTATION)
    input_size = params.input_size or models[0].input_size
    divisor = getattr(getattr(models[0].model, "config", None), "divisor", 1)   # the U-Net halves it per level
    for key, value in (("input_size", input_size), ("roi_locate_size", params.roi_locate_size)):
        if value % divisor:
            raise StageError(f"segmentation.{key} {value} is not a multiple of {divisor}, "
                             "which the networks' down-sampling levels need")
    weights = class_weights(params, modality), boundary_weights(params, modality)
    flips, pose_chosen = "", False   # the scan as it is or flipped (`flip_if_surer`), chosen by a first pass
    oblique = _rotation_deg(oriented.GetDirection())
    resliced = oblique > params.reslice_above_deg
    if resliced:
        log.info("oblique scan (%.0f deg from the patient axes): resliced to axial/coronal/sagittal", oblique)
    whole = _cube_geometry(oriented, input_size, np.eye(3) if resliced else None)
    if params.roi_locate_size > 0 and whole.GetSpacing()[0] <= params.roi_min_voxel_mm:
        # the heart's cube keeps voxels of at least roi_min_voxel_mm: it could only be the whole cube
        log.info("the whole cube's %.2f mm voxels are no larger than segmentation.roi_min_voxel_mm (%.2f): "
                 "no %d³ first pass", whole.GetSpacing()[0], params.roi_min_voxel_mm, params.roi_locate_size)
        grid = whole
    elif params.roi_locate_size > 0:
        located = _cube_geometry(whole, params.roi_locate_size)
        _, winner, flips, pose_chosen = flip_if_surer(
            lambda axes: _segment_cube(oriented, located, models, params, frame, sample=resliced, weights=weights,
                                       flips=axes), located, params.pose_check)
        if not pose_chosen:   # e.g. no RV or LA at the first pass's coarse voxels (a chest-wide field of view)
            log.info("the first pass cannot tell how the heart lies: the second pass will")
        grid = _heart_cube(located, winner, params.roi_margin_mm, input_size, params.roi_min_voxel_mm)
        if grid is None:
            log.info("the %d³ first pass found no heart: the whole cube is segmented", params.roi_locate_size)
            grid = whole
        elif grid.GetSpacing()[0] >= whole.GetSpacing()[0] * (1 - 1e-6):
            log.info("the heart found by a %d³ first pass fills the cube: the whole cube is segmented",
                     params.roi_locate_size)
            grid = whole
        else:
            log.info("heart found by a %d³ first pass: a %.0f mm cube round it is segmented at %d³ (%.2f mm voxels, "
                     "%.2f for the whole cube)", params.roi_locate_size, grid.GetSpacing()[0] * input_size,
                     input_size, grid.GetSpacing()[0], whole.GetSpacing()[0])
            if renormalise is not None:
                oriented = sitk.DICOMOrient(renormalise(grid), ORIENTATION)
                log.info("the scan is normalised by its intensities inside that cube for the second pass")
    else:
        grid = whole

    def segment(axes):
        return _segment_cube(oriented, grid, models, params, frame, sample=resliced or grid is not whole,
                             weights=weights, flips=axes)

    if pose_chosen:
        probs, winner = segment(flips)
    else:
        probs, winner, flips, _ = flip_if_surer(segment, grid, params.pose_check)
    return probs, winner, grid, oriented.GetSpacing()[0], flips


def heart_confidence(probs: torch.Tensor, winner: np.ndarray) -> float:
    """The networks' mean share of the winning class (its probability over all, after the priors)
    over the voxels labelled as heart; 0 if there are none."""
    heart = torch.from_numpy(winner != 0)
    if not heart.any():
        return 0.0
    share = probs.max(0).values / probs.sum(0).clamp_min(1e-12)
    return float(share[heart].mean())


_ARRAY_DIM = {"z": 0, "y": 1, "x": 2}
_FLIP_WORDS = {"x": "left to right", "y": "front to back", "z": "top to bottom"}


def flip_if_surer(segment: Callable[[str], tuple[torch.Tensor, np.ndarray]], grid: sitk.Image,
                  pose_check: dict | None) -> tuple[torch.Tensor, np.ndarray, str, bool]:
    """`segment(flips)`'s (probabilities, winners) on `grid`, the axes along which the cube was flipped
    to give them ("" as it is, "x" its left-right mirror...), and whether the heart's pose was decided
    (False where the scan's own labels lack a structure that a cue of `pose_check` needs).

    Where the scan's own labels show axes reversed (`heart_pose.reversed_axes`: the LV to the patient's
    right of the RV, the LA in front of or below the LV, each by more than its limit in `pose_check`),
    the cube flipped along them is segmented too, and kept if the networks are surer of it
    (`heart_confidence`): trained on normal hearts, they segment a mirrored or reversed one badly and
    the flip that undoes it well (model card). Every result lies on `grid`."""
    probs, winner = segment("")
    if not pose_check:
        return probs, winner, "", True
    unknown = set(pose_check) - set(CUES)
    if unknown:
        raise StageError(f"segmentation.pose_check: unknown keys {sorted(unknown)} (known: {', '.join(CUES)})")
    masks = {name: winner == L.class_index(name) for name in ("LV", "RV", "LA")}
    flips, reasons, measured = reversed_axes(masks, grid, pose_check)
    if not flips:
        return probs, winner, "", measured
    flipped_probs, flipped_winner = segment(flips)
    own, flipped = heart_confidence(probs, winner), heart_confidence(flipped_probs, flipped_winner)
    why = " and ".join(reasons)
    turned = " and ".join(_FLIP_WORDS[axis] for axis in flips)
    if flipped <= own:
        log.info("%s; the networks are no surer of the scan flipped %s (confidence %.3f against %.3f): the scan's "
                 "own labels are kept", why, turned, flipped, own)
        return probs, winner, "", True
    log.warning("the networks' labels show %s, and they are surer of the scan flipped %s (confidence %.3f against "
                "%.3f): the flipped scan was segmented and its labels flipped back (%s; segmentation.pose_check)",
                why, turned, flipped, own, _flip_reason(flips))
    return flipped_probs, flipped_winner, flips, True


def _flip_reason(flips: str) -> str:
    if flips == "x":
        return "a dextrocardia, or a header whose left and right are swapped"
    return "a header with an axis reversed, e.g. slices stacked in reverse, or a mirrored heart"


def _segment_cube(oriented: sitk.Image, grid: sitk.Image, models: list[ViewModel], params: InferParams,
                  frame: sitk.Image | None, sample: bool,
                  weights: tuple = (None, []), flips: str = "") -> tuple[torch.Tensor, np.ndarray]:
    """Filtered mean softmax of the networks on `grid`, a cube in the oriented volume (`weights`:
    per class, `class_weights`, then per pair, `boundary_weights`), and its argmax. `sample`: the
    volume is sampled (linear) on it; else `grid` is the oriented volume's own cube and it is
    area-averaged. `flips` (axes of the cube, e.g. "x": left to right; LPS): the networks see the cube
    flipped along them and their probabilities are flipped back onto `grid`."""
    n = oriented.GetSize()[0]
    if not sample:
        volume = torch.from_numpy(sitk.GetArrayFromImage(oriented).astype(np.float32, copy=False))
        m = grid.GetSize()[0]
        if m != n:
            mode = "area" if m < n else "trilinear"
            kwargs = {} if mode == "area" else {"align_corners": False}
            volume = F.interpolate(volume[None, None], size=(m,) * 3, mode=mode, **kwargs)[0, 0]
    else:
        # linear point samples of the fine volume (as the training slices are drawn)
        volume = torch.from_numpy(sitk.GetArrayFromImage(sitk.Resample(
            oriented, grid, sitk.Transform(), sitk.sitkLinear, -1.0, sitk.sitkFloat32)))
    scanned = None if frame is None else torch.from_numpy(_scanned_voxels(frame, grid))
    dims = [_ARRAY_DIM[axis] for axis in flips]
    if dims:
        volume = volume.flip(dims)
        scanned = None if scanned is None else scanned.flip(dims)
    probs = predict_probabilities(volume, models, params, scanned)
    if dims:
        probs = probs.flip([d + 1 for d in dims]).contiguous()
    per_class, pairs = weights
    if per_class is not None:
        probs = probs * per_class[:, None, None, None]
    weigh_boundaries(probs, pairs)
    return probs, filter_components(probs, params.component_filter or {})


def _heart_cube(located: sitk.Image, winner: np.ndarray, margin_mm: float, size: int,
                min_voxel_mm: float = 0.0) -> sitk.Image | None:
    """A size³ cube over the heart found by a first pass on `located` (every labelled class; its
    26-connected parts of at least 5 % of the largest, as a coarse pass may split it), its
    bounding box grown by `margin_mm` and two of `located`'s voxels, its voxels no smaller than
    `min_voxel_mm`, kept within `located`'s cube; None if no heart was found."""
    from scipy import ndimage

    components, n = ndimage.label(winner != 0, np.ones((3, 3, 3), bool))
    if n == 0:
        return None
    sizes = np.bincount(components.ravel())
    sizes[0] = 0
    where = np.nonzero((sizes >= 0.05 * sizes.max())[components])   # [z, y, x]
    lo = np.array([w.min() for w in where][::-1], float) - 0.5     # voxel edges, [x, y, z]
    hi = np.array([w.max() for w in where][::-1], float) + 0.5
    m, spacing = located.GetSize()[0], located.GetSpacing()[0]
    # the margin, plus two coarse voxels: a coarse pass can miss a thin edge of the heart
    side_vox = max(float((hi - lo).max()) + 2.0 * (margin_mm / spacing + 2.0), size * min_voxel_mm / spacing)
    side_vox = min(float(m), side_vox)
    centre = np.clip((lo + hi) / 2.0, side_vox / 2.0 - 0.5, m - 0.5 - side_vox / 2.0)
    centre_mm = located.TransformContinuousIndexToPhysicalPoint(centre.tolist())
    return _cube(centre_mm, side_vox * spacing, size, located.GetDirection())


def _scanned_voxels(frame: sitk.Image, grid: sitk.Image) -> np.ndarray:
    """Voxels of `grid` inside the frame's field of view, grown by one voxel (the trilinear
    upsampling of the labels reads one voxel beyond), as a bool array [z, y, x]."""
    from scipy import ndimage

    ones = sitk.Image(frame.GetSize(), sitk.sitkUInt8) + 1
    ones.CopyInformation(frame)
    inside = sitk.GetArrayFromImage(sitk.Resample(ones, grid, sitk.Transform(), sitk.sitkNearestNeighbor, 0))
    return ndimage.binary_dilation(inside > 0, np.ones((3, 3, 3), bool))


def segment_frame(network: sitk.Image, frame: sitk.Image, models: list[ViewModel],
                  params: InferParams = InferParams(),
                  renormalise: Callable[[sitk.Image], sitk.Image] | None = None,
                  keep: dict | None = None, modality: str | None = None) -> sitk.Image:
    """MM-WHS labels (UInt16) with exactly the frame's size, spacing, origin and direction
    (`renormalise`, `keep`: see `segment_network_volume`; `modality`: `params.class_prior`'s)."""
    t0 = time.perf_counter()
    labels = segment_network_volume(network, models, params, frame, renormalise, keep, modality)
    t1 = time.perf_counter()
    out = sitk.Resample(labels, frame, sitk.Transform(), sitk.sitkNearestNeighbor, 0, LABEL_PIXEL_TYPE)
    log.info("networks %.1f s, resampling onto the frame grid %.1f s", t1 - t0, time.perf_counter() - t1)
    return out


def _frame_grid(frame_path: str | os.PathLike) -> sitk.Image:
    """An empty image with the frame's size, spacing, origin and direction (its voxels unread)."""
    reader = sitk.ImageFileReader()
    reader.SetFileName(str(frame_path))
    reader.ReadImageInformation()
    frame = sitk.Image(list(reader.GetSize()), sitk.sitkUInt8)
    frame.SetSpacing(reader.GetSpacing())
    frame.SetOrigin(reader.GetOrigin())
    frame.SetDirection(reader.GetDirection())
    return frame


def segment_files(network_path: str | os.PathLike, frame_path: str | os.PathLike, output_path: str | os.PathLike,
                  params: InferParams = InferParams(), threads: int = 1,
                  renormalise: Callable[[sitk.Image], sitk.Image] | None = None,
                  modality: str | None = None,
                  probabilities_path: str | os.PathLike | None = None) -> sitk.Image:
    """The `segment` rule's work: read the network input and the frame, segment, write atomically
    (and the networks' probabilities to `probabilities_path`, for `fuse_files`)."""
    from ..imageio import write_image

    torch.set_num_threads(max(1, int(threads)))
    models = load_models(params.weights_dir, params.views)
    network = sitk.ReadImage(str(network_path), sitk.sitkFloat32)
    kept = {} if probabilities_path else None
    labels = segment_frame(network, _frame_grid(frame_path), models, params, renormalise, keep=kept,
                           modality=modality)
    if probabilities_path:
        save_probabilities(probabilities_path, kept["probabilities"], kept["grid"], kept["fine_spacing"])
    write_image(labels, output_path)
    return labels


def save_probabilities(path: str | os.PathLike, probs: torch.Tensor, grid: sitk.Image, fine_spacing: float) -> None:
    """The networks' probabilities of one frame (float16, C x z x y x) and the cube they lie on, atomically."""
    from ..atomic import atomic_path

    with atomic_path(path, suffix=".npz") as tmp:
        np.savez(tmp, probabilities=probs.numpy().astype(np.float16), origin=grid.GetOrigin(),
                 spacing=grid.GetSpacing(), direction=grid.GetDirection(), fine_spacing=fine_spacing)


def load_probabilities(path: str | os.PathLike) -> tuple[torch.Tensor, sitk.Image, float]:
    """(probabilities (C, z, y, x) float32, the cube they lie on, the network volume's spacing)."""
    with np.load(path) as f:
        probs = torch.from_numpy(f["probabilities"].astype(np.float32))
        if probs.ndim != 4 or probs.shape[0] != L.N_CLASSES:
            raise StageError(f"{path}: probabilities of shape {tuple(probs.shape)}, not ({L.N_CLASSES}, z, y, x)")
        grid = sitk.Image(list(probs.shape[1:][::-1]), sitk.sitkUInt8)
        grid.SetOrigin(f["origin"].tolist())
        grid.SetSpacing(f["spacing"].tolist())
        grid.SetDirection(f["direction"].tolist())
        return probs, grid, float(f["fine_spacing"])


def fuse_files(probability_paths: list, frame_path: str | os.PathLike, output_path: str | os.PathLike,
               params: InferParams = InferParams()) -> sitk.Image:
    """The `fuse_segmentation` rule's work: a frame's probabilities (the first path) blended with
    its neighbours' in time (the others; `fuse_over_time`, `params.temporal_fusion` each), the
    component filter and argmax as in `segment_frame`, labels on the frame's grid, written atomically."""
    from ..imageio import write_image

    labels = fused_labels([load_probabilities(path) for path in probability_paths], _frame_grid(frame_path),
                          params.temporal_fusion, params)
    write_image(labels, output_path)
    return labels


def fused_labels(loaded: list[tuple[torch.Tensor, sitk.Image, float]], frame: sitk.Image, weight: float,
                 params: InferParams = InferParams()) -> sitk.Image:
    """MM-WHS labels on the frame's grid of a frame's probabilities (`loaded[0]`: probabilities,
    cube, network spacing, as `load_probabilities` gives) blended with its neighbours' (the rest)."""
    (probs, grid, fine_spacing), *others = loaded
    fused = fuse_over_time(probs, grid, [(p, g) for p, g, _ in others], weight)
    winner = filter_components(fused, params.component_filter or {})
    return sitk.Resample(labels_on_cube(fused, grid, fine_spacing, winner), frame, sitk.Transform(),
                         sitk.sitkNearestNeighbor, 0, LABEL_PIXEL_TYPE)
