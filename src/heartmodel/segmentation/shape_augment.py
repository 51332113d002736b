"""New anatomies from a real label map: random affine, elastic and per-chamber deformations.

One label map gives many training shapes: a random affine about the heart's centre (rotation,
anisotropic scaling, shear), a smooth random elastic deformation (B-spline, SimpleITK), each
chamber or vessel grown or shrunk about its own centre (a Gaussian-windowed scaling, so the
neighbours follow smoothly), and sometimes a field of view that cuts the heart (the aorta or the
apex beyond the scan). All of it is one composite transform, applied once with nearest-neighbour
resampling onto an axis-aligned grid (LPS) around the heart; the slicing of `dataset.py` then
adds its own 2D poses, and `synth.py` the image.

SimpleITK does the resampling and the B-spline (torchio's elastic deformation is the same
SimpleITK B-spline); only the chamber scaling field is built here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import SimpleITK as sitk

from .. import labels as L
from ..imageio import index_points
from .dataset import OUTSIDE, random_rotation

CLASS_NAMES = {L.CLASS_TO_LABEL.index(v): L.LABEL_NAMES[v] for v in L.CLASS_TO_LABEL[1:]}


@dataclass(frozen=True)
class ShapeAugmentParams:
    spacing_mm: float = 1.0                       # output grid (training slices are >= 0.9 mm)
    margin_mm: float = 25.0                       # around the deformed heart
    rotation_deg: float = 15.0                    # of the whole heart, about its centre
    scale: tuple[float, float] = (0.85, 1.15)     # per axis (log-uniform): heart size and aspect
    shear: float = 0.08                           # off-diagonal terms of the affine
    elastic_grid_mm: float = 45.0                 # B-spline control point spacing
    elastic_std_mm: float = 4.0                   # control point displacement (normal, per axis)
    chamber_probability: float = 0.6              # each structure is rescaled with this probability ...
    chamber_scale: tuple[float, float] = (0.8, 1.25)  # ... by a factor in this range (log-uniform)
    chamber_field_mm: float = 4.0                 # grid of the chamber displacement field
    fov_cut_probability: float = 0.3              # one side of the grid cuts into the heart
    fov_cut_fraction: tuple[float, float] = (0.1, 0.35)  # of the heart's extent along that axis
    systole_probability: float = 0.0              # the LV wall thickened inwards (end systole) ...
    systole_thickening_mm: tuple[float, float] = (2.0, 7.0)  # ... by this much (uniform)
    systole_min_cavity: float = 0.3               # ... keeping at least this fraction of the cavity


def augment_label_map(classes: sitk.Image, rng: np.random.Generator,
                      params: ShapeAugmentParams = ShapeAugmentParams()) -> sitk.Image:
    """A randomly deformed copy of a class-index map (UInt8, 0..7) on a new grid around the heart.

    Voxels of the output grid whose source point lies outside the input map are `dataset.OUTSIDE`
    (not scanned), so the slicing treats them like a field-of-view border.
    """
    transform, grid = augmentation_transform(classes, rng, params)
    out = sitk.Resample(classes, grid, transform, sitk.sitkNearestNeighbor, OUTSIDE, sitk.sitkUInt8)
    # drawn only when asked for, so that the draws of a recipe without it stay as they were
    if params.systole_probability > 0 and rng.random() < params.systole_probability:
        out = thickened_wall(out, float(rng.uniform(*params.systole_thickening_mm)), params.systole_min_cavity)
    return out


def thickened_wall(classes: sitk.Image, thickening_mm: float, min_cavity: float = 0.3) -> sitk.Image:
    """The LV cavity within `thickening_mm` of the myocardium made myocardium: the small cavity
    and thick wall of end systole, which a deformation of an end-diastolic map does not give (it
    moves the wall with the cavity). At least `min_cavity` of the cavity stays; the cavity next to
    the LA and the aorta stays, so the valves stay open and the wall tapers towards them."""
    myo, lv = L.CLASS_TO_LABEL.index(L.LV_MYO), L.CLASS_TO_LABEL.index(L.LV)
    openings = [L.CLASS_TO_LABEL.index(v) for v in (L.LA, L.AO)]
    array = sitk.GetArrayFromImage(classes)
    cavity = array == lv
    if not cavity.any() or not (array == myo).any():
        return classes

    def distance_to(mask: np.ndarray) -> np.ndarray:
        image = sitk.GetImageFromArray(mask.astype(np.uint8))
        image.CopyInformation(classes)
        return sitk.GetArrayFromImage(sitk.SignedMaurerDistanceMap(
            image, insideIsPositive=False, squaredDistance=False, useImageSpacing=True))

    from_wall = distance_to(array == myo)
    depth = min(thickening_mm, float(np.quantile(from_wall[cavity], 1.0 - min_cavity)))
    opening = np.isin(array, openings)
    far_from_openings = distance_to(opening) > depth if opening.any() else True
    array[cavity & (from_wall <= depth) & far_from_openings] = myo
    out = sitk.GetImageFromArray(array)
    out.CopyInformation(classes)
    return out


def augment_mmwhs(label: sitk.Image, rng: np.random.Generator,
                  params: ShapeAugmentParams = ShapeAugmentParams()) -> sitk.Image:
    """`augment_label_map` for an MM-WHS-valued map: MM-WHS values back (Int16), 0 beyond the map."""
    from .dataset import classes_from_mmwhs

    to_mmwhs = np.zeros(256, np.int16)
    to_mmwhs[: L.N_CLASSES] = L.CLASS_TO_LABEL
    to_mmwhs[OUTSIDE] = 0
    classes = augment_label_map(classes_from_mmwhs(label), rng, params)
    out = sitk.GetImageFromArray(to_mmwhs[sitk.GetArrayViewFromImage(classes)])
    out.CopyInformation(classes)
    return out


def augmentation_transform(classes: sitk.Image, rng: np.random.Generator,
                           params: ShapeAugmentParams = ShapeAugmentParams()) -> tuple[sitk.Transform, sitk.Image]:
    """(output -> input transform, output grid) of one random draw."""
    if not sitk.GetArrayViewFromImage(classes).any():
        raise ValueError("label map is empty")
    points, values = _heart_points(classes)
    centre = points.mean(axis=0)
    affine = _random_affine(centre, rng, params)
    # ITK applies a composite's last transform first: output point -> affine -> elastic ->
    # chamber field, the last two defined around the input heart
    # both fields cover the input heart with a margin wide enough for the whole output grid
    lo, hi = points.min(axis=0) - params.margin_mm * 2, points.max(axis=0) + params.margin_mm * 2
    deformations = [affine, _random_elastic(lo, hi, rng, params)]
    chambers = _chamber_field(points, values, lo, hi, rng, params)
    if chambers is not None:
        deformations.append(chambers)
    transform = sitk.CompositeTransform(deformations[::-1])
    # the output heart lies where the inverse affine sends the input heart (the elastic and
    # chamber fields are small and zero-mean)
    inverse = np.linalg.inv(np.asarray(affine.GetMatrix()).reshape(3, 3))
    grid = _output_grid((points - centre) @ inverse.T + centre, rng, params)
    return transform, grid


def _heart_points(classes: sitk.Image, max_points: int = 40000) -> tuple[np.ndarray, np.ndarray]:
    array = sitk.GetArrayViewFromImage(classes)
    idx = np.argwhere((array > 0) & (array != OUTSIDE))
    idx = idx[:: max(1, len(idx) // max_points)]
    return index_points(classes, idx), array[tuple(idx.T)]


def _random_affine(centre: np.ndarray, rng, params: ShapeAugmentParams) -> sitk.AffineTransform:
    scale = np.exp(rng.uniform(*np.log(params.scale), 3))
    shear = np.eye(3) + rng.uniform(-params.shear, params.shear, (3, 3)) * (1 - np.eye(3))
    matrix = random_rotation(rng, params.rotation_deg) @ shear @ np.diag(1.0 / scale)
    affine = sitk.AffineTransform(3)
    affine.SetCenter(centre.tolist())
    affine.SetMatrix(matrix.ravel().tolist())
    return affine


def _random_elastic(lo: np.ndarray, hi: np.ndarray, rng, params: ShapeAugmentParams) -> sitk.BSplineTransform:
    domain = sitk.Image([2, 2, 2], sitk.sitkUInt8)
    domain.SetOrigin(lo.tolist())
    domain.SetSpacing((hi - lo).tolist())
    mesh = [max(1, int(round(e / params.elastic_grid_mm))) for e in hi - lo]
    bspline = sitk.BSplineTransformInitializer(domain, mesh, order=3)
    n = len(bspline.GetParameters())
    bspline.SetParameters(rng.normal(0.0, params.elastic_std_mm, n).tolist())
    return bspline


def _chamber_field(points, values, lo, hi, rng, params: ShapeAugmentParams):
    """Displacement field that rescales chosen structures about their centres, or None."""
    chosen = [c for c in np.unique(values) if c in CLASS_NAMES and rng.random() < params.chamber_probability]
    if not chosen:
        return None
    size = np.ceil((hi - lo) / params.chamber_field_mm).astype(int) + 1
    axes = [lo[d] + params.chamber_field_mm * np.arange(size[d]) for d in range(3)]
    grid = np.stack(np.meshgrid(axes[2], axes[1], axes[0], indexing="ij")[::-1], -1)  # (z, y, x, 3) as x,y,z
    displacement = np.zeros(grid.shape)
    for c in chosen:
        member = points[values == c]
        c_centre = member.mean(axis=0)
        radius = np.sqrt(((member - c_centre) ** 2).sum(axis=1).mean())
        factor = float(np.exp(rng.uniform(*np.log(params.chamber_scale))))
        offset = grid - c_centre
        window = np.exp(-(offset ** 2).sum(-1) / (2.0 * (1.2 * radius) ** 2))[..., None]
        # output point -> input point: a structure grown by `factor` samples closer to its centre
        displacement += (1.0 / factor - 1.0) * offset * window
    field = sitk.GetImageFromArray(displacement.astype(np.float64), isVector=True)
    field.SetOrigin(lo.tolist())
    field.SetSpacing([params.chamber_field_mm] * 3)
    return sitk.DisplacementFieldTransform(field)


def _output_grid(out_points: np.ndarray, rng, params: ShapeAugmentParams) -> sitk.Image:
    lo, hi = out_points.min(axis=0) - params.margin_mm, out_points.max(axis=0) + params.margin_mm
    if rng.random() < params.fov_cut_probability:
        axis, side = int(rng.integers(3)), int(rng.integers(2))
        extent = out_points[:, axis].max() - out_points[:, axis].min()
        cut = extent * rng.uniform(*params.fov_cut_fraction)
        if side:
            hi[axis] = out_points[:, axis].max() - cut
        else:
            lo[axis] = out_points[:, axis].min() + cut
    size = np.maximum(np.ceil((hi - lo) / params.spacing_mm).astype(int), 8)
    grid = sitk.Image(size.tolist(), sitk.sitkUInt8)
    grid.SetSpacing([params.spacing_mm] * 3)
    grid.SetOrigin(lo.tolist())
    return grid


def structure_volumes_ml(classes: sitk.Image) -> dict[str, float]:
    """Volume (mL) per structure name of a class-index map."""
    counts = np.bincount(sitk.GetArrayViewFromImage(classes).ravel(), minlength=256)
    voxel_ml = float(np.prod(classes.GetSpacing())) / 1000.0
    return {name: counts[c] * voxel_ml for c, name in CLASS_NAMES.items()}
