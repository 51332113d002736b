"""Training samples: 2D slices of label maps (and, where there is one, the image) at random poses.

A `Source` is one labelled volume: a class-index label map (0..7, `labels.CLASS_TO_LABEL` order)
in physical space, and optionally its normalised image on any grid. Each sample draws a fresh
slice plane: random spacing (scaling), centre (shift, biased towards the heart), small rotation
and optional flip, for one view. The slice grid is built in the patient (LPS) frame exactly as
inference slices the LPS-oriented network volume, so axial/coronal/sagittal mean the same in
both. The image of a sample is either synthesised from the label slice (domain randomisation,
`synth.py`) or, for sources that have one, the real image with milder intensity changes.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import SimpleITK as sitk

from .. import labels as L
from ..imageio import index_points
from .synth import SynthParams, intensity_augment, synthesise, thick_slices

VIEWS = ("axial", "coronal", "sagittal")
OUTSIDE = 255  # class value marking slice pixels outside the source grid
# columns = (slice column axis, slice row axis, slice normal) in LPS for each view; rows of the
# 2D slice run along the second column. Matches `infer.slice_volume` on an LPS-oriented array
# [z, y, x]: axial [y, x], coronal [z, x], sagittal [z, y].
_VIEW_AXES = {
    "axial": np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1]], float).T,
    "coronal": np.array([[1, 0, 0], [0, 0, 1], [0, 1, 0]], float).T,
    "sagittal": np.array([[0, 1, 0], [0, 0, 1], [1, 0, 0]], float).T,
}


@dataclass(frozen=True)
class SampleParams:
    size: int = 128                                   # network input side at inference (recorded in the weights)
    crop: int = 96                                    # training slice side (0: size); the net is fully convolutional
    spacing_mm: tuple[float, float] = (0.9, 2.0)      # scaling: voxel size range (log-uniform)
    shift_mm: float = 25.0                            # in-plane shift of the heart from the centre
    rotation_deg: float = 25.0                        # random 3D rotation of the slice plane
    flip_probability: float = 0.0                     # per in-plane axis; 0: keep left/right cues
    foreground_probability: float = 0.85              # slice plane through a heart voxel ...
    class_balance: float = 0.0                        # ... of a uniformly drawn structure (else any heart voxel)
    real_image_probability: float = 0.5               # use the source's own image when it has one


@dataclass
class Source:
    """One labelled volume. `classes`: UInt8 class indices; `image`: normalised [-1, 1] or None."""
    name: str
    classes: sitk.Image
    image: sitk.Image | None = None
    _foreground: np.ndarray = field(default=None, repr=False)
    _foreground_classes: np.ndarray = field(default=None, repr=False)

    def foreground_points(self, max_points: int = 20000) -> np.ndarray:
        """Physical points of (a subsample of) the heart voxels, for slice placement."""
        if self._foreground is None:
            array = sitk.GetArrayViewFromImage(self.classes)
            idx = np.argwhere((array > 0) & (array != OUTSIDE))  # OUTSIDE: beyond a deformed map's scan
            if len(idx) == 0:
                raise ValueError(f"source {self.name}: label map is empty")
            # every class keeps at least ~max_points/7 points (small vessels too)
            keep = []
            for c in np.unique(array[tuple(idx.T)]):
                members = np.flatnonzero(array[tuple(idx.T)] == c)
                keep.append(members[:: max(1, len(members) // (max_points // 7))])
            idx = idx[np.concatenate(keep)]
            self._foreground_classes = array[tuple(idx.T)].copy()
            self._foreground = index_points(self.classes, idx)
        return self._foreground

    def foreground_point(self, rng: np.random.Generator, class_balance: float) -> np.ndarray:
        """A random heart point; with probability `class_balance`, of a uniformly drawn structure."""
        points = self.foreground_points()
        if rng.random() < class_balance:
            present = np.unique(self._foreground_classes)
            members = np.flatnonzero(self._foreground_classes == present[rng.integers(len(present))])
            return points[members[rng.integers(len(members))]]
        # plain draw: weight points by the voxels they stand for, i.e. uniform over heart voxels
        return points[rng.choice(len(points), p=self._voxel_weights())]

    def _voxel_weights(self) -> np.ndarray:
        if not hasattr(self, "_weights"):
            counts = np.bincount(sitk.GetArrayViewFromImage(self.classes).ravel(), minlength=256)
            per_point = np.bincount(self._foreground_classes, minlength=256)
            w = counts[self._foreground_classes] / per_point[self._foreground_classes]
            self._weights = w / w.sum()
        return self._weights


def classes_from_mmwhs(label: sitk.Image) -> sitk.Image:
    """MM-WHS values -> class indices 0..7 (UInt8); any other value becomes background."""
    array = sitk.GetArrayViewFromImage(label)
    out = np.zeros(array.shape, np.uint8)
    for index, value in enumerate(L.CLASS_TO_LABEL):
        if value:
            out[array == value] = index
    image = sitk.GetImageFromArray(out)
    image.CopyInformation(label)
    return image


def random_rotation(rng: np.random.Generator, max_deg: float) -> np.ndarray:
    axis = rng.standard_normal(3)
    axis /= np.linalg.norm(axis)
    angle = np.radians(rng.uniform(0.0, max_deg))
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def slice_grid(centre, spacing: float, size: int, view: str, rotation: np.ndarray) -> sitk.Image:
    """A size x size x 1 grid through `centre`, oriented for `view` and rotated by `rotation`."""
    direction = rotation @ _VIEW_AXES[view]
    grid = sitk.Image([size, size, 1], sitk.sitkUInt8)
    grid.SetSpacing([spacing] * 3)
    grid.SetDirection(direction.ravel().tolist())
    half = spacing * (size - 1) / 2.0
    grid.SetOrigin((np.asarray(centre) - direction @ np.array([half, half, 0.0])).tolist())
    return grid


def sample_slice(source: Source, view: str, rng: np.random.Generator, params: SampleParams,
                 synth: SynthParams) -> tuple[np.ndarray, np.ndarray]:
    """(image float32 [-1, 1] (size, size), classes int64 (size, size)) for one random slice."""
    spacing = float(np.exp(rng.uniform(*np.log(params.spacing_mm))))
    points = source.foreground_points()
    if rng.random() < params.foreground_probability:
        centre = source.foreground_point(rng, params.class_balance)
    else:  # anywhere within the heart's bounding box, enlarged
        lo, hi = points.min(axis=0) - 20.0, points.max(axis=0) + 20.0
        centre = rng.uniform(lo, hi)
    rotation = random_rotation(rng, params.rotation_deg)
    normal = rotation @ _VIEW_AXES[view][:, 2]
    # shift the field of view in-plane only, so the slice stays where it was placed
    shift = rng.uniform(-params.shift_mm, params.shift_mm, 3)
    centre = centre + shift - normal * shift.dot(normal)
    grid = slice_grid(centre, spacing, params.crop or params.size, view, rotation)
    classes = sitk.GetArrayFromImage(sitk.Resample(source.classes, grid, sitk.Transform(),
                                                   sitk.sitkNearestNeighbor, OUTSIDE, sitk.sitkUInt8))[0]
    outside = classes == OUTSIDE  # beyond the source's grid: not scanned, like padding at inference
    classes[outside] = 0
    if source.image is not None and rng.random() < params.real_image_probability:
        image = sitk.GetArrayFromImage(sitk.Resample(source.image, grid, sitk.Transform(), sitk.sitkLinear,
                                                     -1.0, sitk.sitkFloat32))[0]
        image = intensity_augment(image, rng, synth)
    else:
        image = synthesise(classes, rng, synth)
    # Drawn only when enabled, so that the samples of a seed stay those of the weights trained without it.
    if synth.thick_slice_probability > 0 and rng.random() < synth.thick_slice_probability:
        thickness_px = rng.uniform(*synth.thick_slice_mm) / spacing
        image = np.clip(thick_slices(image, thickness_px, rng.uniform(0.0, 180.0), rng.random()), -1.0, 1.0)
    image[outside] = -1.0
    for axis in (0, 1):
        if rng.random() < params.flip_probability:
            image, classes = np.flip(image, axis), np.flip(classes, axis)
    return np.ascontiguousarray(image, np.float32), np.ascontiguousarray(classes, np.int64)


def sample_batch(sources: list[Source], views: list[str], batch_size: int, rng: np.random.Generator,
                 params: SampleParams, synth: SynthParams) -> tuple[np.ndarray, np.ndarray]:
    """(images (B, 1, S, S), classes (B, S, S)); each sample from a random source and view."""
    images, classes = [], []
    for _ in range(batch_size):
        source = sources[rng.integers(len(sources))]
        view = views[rng.integers(len(views))]
        image, cls = sample_slice(source, view, rng, params, synth)
        images.append(image)
        classes.append(cls)
    return np.stack(images)[:, None], np.stack(classes)
