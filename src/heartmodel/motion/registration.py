"""Non-rigid registration of the reference frame to another frame (stage 8).

Direction: the reference frame is the *fixed* image and the other frame the *moving* one. An
ITK registration transform maps fixed-image points to moving-image points, so the result T
sends a point of the reference anatomy (a mesh node) to where that anatomy is in the frame:
x_frame = x_ref + u(x_ref). It is stored as a displacement field u (vector image, LPS mm) on
the reference grid, cropped to the heart, whatever method produced it.

The default is the authors' elastix recipe (`elastix.py`: its own translation -> affine ->
B-spline). Every label registration records how well the frame's labels, pulled back by the
field, agree with the reference's (`label_agreement`); with elastix, a frame whose LA or Ao it
leaves behind is registered again with other pre-alignment stages and the better field kept.
The other methods are coarse to fine: an optional affine stage (mean squares)
initialises a multi-resolution demons (fast symmetric forces, or diffeomorphic), a B-spline
registration (LBFGSB) or ANTs SyN (`syn.py`); on label maps the LV's own affine motion then fills
in what they cannot show (`lvprior`).
"""

from __future__ import annotations

import time
from contextlib import contextmanager
from dataclasses import dataclass, field, fields

import numpy as np
import SimpleITK as sitk

from .. import labels as lab
from ..errors import StageError
from ..imageio import same_grid
from .elastix import (RECIPE_LABEL_INTENSITIES, RECIPE_PREALIGN_STAGES, elastix_available, elastix_registration,
                      itk_module, label_intensities)
from .features import FeatureParams, image_feature, label_feature, require_lv
from .lvprior import LVPriorParams, apply_lv_prior
from .syn import METRICS as SYN_METRICS
from .syn import syn_available, syn_displacement

METHODS = ("demons", "diffeomorphic_demons", "bspline", "elastix", "syn")
SOURCES = ("segmentation", "image", "segmentation+image")
PREALIGN_STAGES = ("translation", "rigid", "affine")   # elastix default parameter maps before the B-spline


@dataclass
class RegistrationParams:
    source: str = "segmentation"        # segmentation (cleaned label maps) | image | segmentation+image (elastix)
    method: str = "elastix"             # elastix | demons | diffeomorphic_demons | bspline | syn (optional extra)
    affine: bool = True                 # affine pre-alignment before the deformable stage
    crop_margin_mm: float = 15.0        # registration domain: heart bounding box + this margin
    label_weights: dict = field(default_factory=lambda: {"LV": 1.0, "LA": 0.3, "Ao": 0.3})
    clamp_mm: float = 3.0               # signed distance maps saturate here (a soft mask edge)
    outflow_band_mm: float = 0.0        # > 0: LA/Ao features only within this of the LV (fading over clamp_mm)
    feature_smooth_mm: float = 1.0      # Gaussian sigma of the feature images
    shrink_factors: list = field(default_factory=lambda: [4, 2, 1])
    demons_iterations: list = field(default_factory=lambda: [60, 40, 10])
    field_sigma_mm: float = 2.4         # demons regulariser: Gaussian sigma of the field
    affine_iterations: int = 60
    affine_shrink_factors: list = field(default_factory=lambda: [4, 2])   # pyramid of the affine stage
    affine_sampling: float = 0.25       # fraction of voxels the affine metric samples (1: all)
    bspline_mesh_size: int = 8          # B-spline control grid cells per axis
    bspline_iterations: int = 30        # LBFGSB iterations per level
    bspline_sampling: float = 0.1       # fraction of voxels sampled by the metric
    elastix_final_grid_voxels: int = 18  # method elastix: final B-spline grid spacing (voxels of its grid)
    elastix_iterations: int = 256       # ... iterations per resolution
    elastix_grid_factor: float = 0.8    # ... its grid spacing = this x the finest spacing of the frame
    elastix_prealign_resolutions: int = 4   # ... pyramid levels of its pre-alignment stages (0: none)
    elastix_prealign_coarsening: int = 2    # ... those stages on a grid this many times coarser (1: the recipe)
    elastix_prealign_stages: list = field(default_factory=lambda: list(RECIPE_PREALIGN_STAGES))   # ... which, in turn
    elastix_label_intensities: dict = field(default_factory=lambda: dict(RECIPE_LABEL_INTENSITIES))   # ... structure -> value
    elastix_warm_start: bool = False    # ... each frame starts from the field of its neighbour nearer the reference
    elastix_sample_band_mm: float = 3.0   # ... label maps alone: samples only within this of a label edge (0: anywhere)
    image_weight: float = 0.5           # source segmentation+image: weight of the scans' metric (labels: 1 - it)
    syn_metric: str = "meansquares"     # method syn (antspyx): meansquares | cc
    syn_iterations: list = field(default_factory=lambda: [100, 70, 20])   # ... per shrink factor
    syn_gradient_step: float = 0.25     # ... velocity step
    syn_update_sigma_voxels: float = 3.0   # ... Gaussian sigma of each update (voxels of its level)
    syn_total_sigma_voxels: float = 0.0    # ... of the total field (0: none)
    seed: int = 1                       # random sampling seed (affine, bspline, elastix, syn)
    threads: int = 2                    # ITK threads of a registration: its field depends on this number
    min_label_dice: float = 0.94        # label sources: a structure agreeing less after registration is a warning ...
    elastix_fallback_stages: list = field(default_factory=lambda: ["translation", "rigid"])   # ... and an LA or Ao
    # below it has elastix register the frame again with these pre-alignment stages, keeping the better ([]: never)
    lv_prior: dict = field(default_factory=dict)   # {enabled, blend_mm, wall_band_mm, ...} (LVPriorParams)

    @classmethod
    def from_config(cls, cfg: dict | None) -> "RegistrationParams":
        cfg = dict(cfg or {})
        known = {f.name for f in fields(cls)}
        unknown = sorted(map(str, set(cfg) - known - {"propagation"}))   # `propagation`: PropagationParams'
        if unknown:
            raise StageError(f"unknown registration config keys: {', '.join(unknown)}")
        params = cls(**{k: v for k, v in cfg.items() if k in known})
        params.validate()
        return params

    def validate(self) -> None:
        if self.source not in SOURCES:
            raise StageError(f"registration.source must be one of {', '.join(SOURCES)}, not '{self.source}'")
        if self.source == "segmentation+image" and self.method != "elastix":
            raise StageError("registration.source 'segmentation+image' needs method 'elastix' "
                             f"(the one method registering both at once), not '{self.method}'")
        if int(self.elastix_prealign_resolutions) < 0:
            raise StageError("registration.elastix_prealign_resolutions must be >= 0 (0: no translation "
                             f"or affine stage), not {self.elastix_prealign_resolutions}")
        if int(self.elastix_prealign_coarsening) < 1:
            raise StageError("registration.elastix_prealign_coarsening must be >= 1 (1: the B-spline's grid), "
                             f"not {self.elastix_prealign_coarsening}")
        stages = list(self.elastix_prealign_stages)
        if not stages or any(s not in PREALIGN_STAGES for s in stages):
            raise StageError("registration.elastix_prealign_stages must be a non-empty list of "
                             f"{', '.join(PREALIGN_STAGES)} (no stage: elastix_prealign_resolutions 0), not {stages}")
        fallback = list(self.elastix_fallback_stages)
        if any(s not in PREALIGN_STAGES for s in fallback):
            raise StageError(f"registration.elastix_fallback_stages must list {', '.join(PREALIGN_STAGES)} "
                             f"([]: no fallback), not {fallback}")
        values = dict(self.elastix_label_intensities)
        if ("LV" not in values or set(values) - set(lab.MMWHS_LABELS)
                or any(not isinstance(v, (int, float)) or v <= 0 for v in values.values())):
            raise StageError("registration.elastix_label_intensities must give the LV and any of "
                             f"{', '.join(lab.MMWHS_LABELS)} each a positive intensity (background is 0), not {values}")
        if self.elastix_warm_start and self.method != "elastix":
            raise StageError(f"registration.elastix_warm_start needs method 'elastix', not '{self.method}'")
        if not isinstance(self.threads, int) or self.threads < 1:
            raise StageError(f"registration.threads must be a whole number >= 1, not {self.threads}")
        if float(self.elastix_sample_band_mm) < 0:
            raise StageError(f"registration.elastix_sample_band_mm must be >= 0 (0: samples anywhere), "
                             f"not {self.elastix_sample_band_mm}")
        if not 0.0 <= float(self.min_label_dice) <= 1.0:
            raise StageError(f"registration.min_label_dice must lie in [0, 1], not {self.min_label_dice}")
        if not 0.0 <= float(self.image_weight) <= 1.0:
            raise StageError(f"registration.image_weight must lie in [0, 1], not {self.image_weight}")
        if self.method not in METHODS:
            raise StageError(f"registration.method must be one of {', '.join(METHODS)}, not '{self.method}'")
        if "demons" in self.method and len(self.demons_iterations) != len(self.shrink_factors):
            raise StageError("registration.demons_iterations needs one entry per shrink factor")
        if self.syn_metric not in SYN_METRICS:
            raise StageError(f"registration.syn_metric must be one of {', '.join(SYN_METRICS)}, "
                             f"not '{self.syn_metric}'")
        if self.method == "syn" and len(self.syn_iterations) != len(self.shrink_factors):
            raise StageError("registration.syn_iterations needs one entry per shrink factor")
        if self.method == "syn" and not syn_available():
            raise StageError("registration.method 'syn' needs antspyx, which is not installed "
                             "(pip install --no-deps antspyx)")
        if self.method == "elastix" and not elastix_available():
            raise StageError("registration.method 'elastix' needs itk-elastix, which is not installed "
                             "(pip install itk-elastix, or pip install -r requirements.txt)")
        unknown = sorted(set(self.lv_prior) - {"enabled"} - set(LVPriorParams.__dataclass_fields__))
        if unknown:
            raise StageError(f"unknown registration.lv_prior keys: {', '.join(unknown)}")

    @property
    def lv_prior_enabled(self) -> bool:
        return bool(self.lv_prior.get("enabled", True))

    def lv_prior_params(self) -> LVPriorParams:
        return LVPriorParams(**{k: float(v) for k, v in self.lv_prior.items() if k != "enabled"})

    def features(self) -> FeatureParams:
        return FeatureParams(label_weights=dict(self.label_weights), clamp_mm=self.clamp_mm,
                             smooth_mm=self.feature_smooth_mm, outflow_band_mm=self.outflow_band_mm)


@dataclass
class RegistrationResult:
    field: sitk.Image                   # VectorFloat32 displacement (mm) on the cropped reference grid
    info: dict


# --- geometry helpers ----------------------------------------------------------------------

def on_reference_grid(image: sitk.Image, reference: sitk.Image, is_label: bool) -> sitk.Image:
    """`image` resampled onto the reference grid when the grids differ (nearest for labels).

    Grids equal within `same_grid`'s tolerance (e.g. one written to NIfTI, whose header stores
    float32) get the reference's geometry exactly: ITK's filters refuse a 5e-6 mm difference.
    """
    if same_grid(image, reference):
        if image.GetOrigin() == reference.GetOrigin() and image.GetSpacing() == reference.GetSpacing() \
                and image.GetDirection() == reference.GetDirection():
            return image
        out = sitk.Image(image)
        out.CopyInformation(reference)
        return out
    interp = sitk.sitkNearestNeighbor if is_label else sitk.sitkLinear
    return sitk.Resample(image, reference, sitk.Transform(), interp, 0.0, image.GetPixelID())


def crop_to_heart(images: list[sitk.Image], masks: list[sitk.Image], margin_mm: float,
                  points: np.ndarray | None = None) -> list[sitk.Image]:
    """Crop images (same grid) to the bounding box of the masks' foreground (and of `points`,
    physical, when given: the intersection) grown by the margin."""
    size = np.asarray(images[0].GetSize())
    lo, hi = np.zeros(3, int), size - 1
    if masks:
        union = None
        for m in masks:
            a = sitk.GetArrayViewFromImage(m) > 0
            union = a if union is None else (union | a)
        if not union.any():
            raise StageError("label map is empty: nothing to register")
        nz = np.nonzero(union)
        lo = np.array([nz[2].min(), nz[1].min(), nz[0].min()])
        hi = np.array([nz[2].max(), nz[1].max(), nz[0].max()])
    if points is not None and len(points):
        grid = images[0]
        direction = np.asarray(grid.GetDirection()).reshape(3, 3)
        index = ((np.asarray(points) - np.asarray(grid.GetOrigin())) @ direction) / np.asarray(grid.GetSpacing())
        lo = np.maximum(lo, np.floor(index.min(axis=0)).astype(int))
        hi = np.minimum(hi, np.ceil(index.max(axis=0)).astype(int))
        if np.any(hi < lo):
            raise StageError("the mesh lies outside the label map: nothing to register")
    pad = np.ceil(margin_mm / np.asarray(images[0].GetSpacing())).astype(int)
    lo = np.maximum(lo - pad, 0)
    hi = np.minimum(hi + pad, size - 1)
    extent = (hi - lo + 1).tolist()
    return [sitk.RegionOfInterest(img, extent, lo.tolist()) for img in images]


def identity_field(reference_labels: sitk.Image, margin_mm: float) -> sitk.Image:
    """Zero displacement on the cropped reference grid (the reference frame itself)."""
    (grid,) = crop_to_heart([reference_labels], [reference_labels], margin_mm)
    zeros = np.zeros(sitk.GetArrayViewFromImage(grid).shape + (3,), np.float32)
    out = sitk.GetImageFromArray(zeros, isVector=True)
    out.CopyInformation(grid)
    return out


# --- registration ----------------------------------------------------------------------------

@contextmanager
def fixed_threads(threads: int, elastix: bool):
    """ITK's threads (SimpleITK's, and elastix's when `elastix`) set to `threads` for the block.

    elastix sums its metric over the samples thread by thread, and 256 iterations carry the last
    digits' difference into the field: one against two threads moved it by 0.23 mm on average over
    the synthetic heart (up to 1.2 mm). So the config, not the cores a job happens to get, sets it.
    """
    modules = [sitk.ProcessObject] + ([itk_module().MultiThreaderBase] if elastix else [])
    before = [m.GetGlobalDefaultNumberOfThreads() for m in modules]
    for m in modules:
        m.SetGlobalDefaultNumberOfThreads(int(threads))
    try:
        yield
    finally:
        for m, n in zip(modules, before):
            m.SetGlobalDefaultNumberOfThreads(n)


def register_frame(reference: sitk.Image, frame: sitk.Image, params: RegistrationParams,
                   crop_masks: list[sitk.Image] | None = None,
                   crop_points: np.ndarray | None = None,
                   images: tuple[sitk.Image, sitk.Image] | None = None, initial=None) -> RegistrationResult:
    """Displacement field from the reference frame to `frame`.

    Segmentation mode: `reference` and `frame` are label maps (they also define the crop).
    Image mode: they are intensity images; `crop_masks` (label maps, any grid) define the crop.
    Segmentation+image mode: label maps, and `images` the two frames' scans (any grid).
    `crop_points` (the mesh nodes, or the points of the trimmed model it is built from: the same
    bounding box) narrow the crop further to their bounding box + margin: the field is only
    needed where the mesh is. `initial` (method elastix): the `field` of another frame's result
    against the same reference, which this registration refines (a warm start). It runs on
    `params.threads` threads whatever the process's default (`fixed_threads`).
    """
    with fixed_threads(params.threads, elastix=params.method == "elastix"):
        return _register_frame(reference, frame, params, crop_masks, crop_points, images, initial)


def _register_frame(reference: sitk.Image, frame: sitk.Image, params: RegistrationParams,
                    crop_masks: list[sitk.Image] | None, crop_points: np.ndarray | None,
                    images: tuple[sitk.Image, sitk.Image] | None, initial) -> RegistrationResult:
    start = time.perf_counter()
    is_label = params.source != "image"
    frame = on_reference_grid(frame, reference, is_label)
    if crop_masks is None:
        crop_masks = [reference, frame] if is_label else []
    crop_masks = [on_reference_grid(m, reference, True) for m in crop_masks]
    scans = []
    if params.source == "segmentation+image":
        if images is None:
            raise StageError("registration.source 'segmentation+image' needs the frames' scans")
        scans = [on_reference_grid(sitk.Cast(im, sitk.sitkFloat32), reference, False) for im in images]
    fixed_raw, moving_raw, *scans = crop_to_heart([reference, frame, *scans], crop_masks, params.crop_margin_mm,
                                                  crop_points)
    if is_label and params.method == "elastix":
        # elastix registers the label maps themselves; its inputs serve the diagnostics (no distance maps: 0.5 s)
        for labels in (fixed_raw, moving_raw):
            require_lv(labels)
        fixed, moving = (label_intensities(m, params.elastix_label_intensities) for m in (fixed_raw, moving_raw))
    elif is_label:
        fixed = label_feature(fixed_raw, params.features())
        moving = label_feature(moving_raw, params.features())
    else:
        fixed = image_feature(fixed_raw, params.feature_smooth_mm)
        moving = image_feature(moving_raw, params.feature_smooth_mm)
    t_features = time.perf_counter() - start
    use_affine = params.affine and params.method != "elastix"    # elastix has its own translation -> affine
    affine = affine_stage(fixed, moving, params) if use_affine else sitk.AffineTransform(3)
    t_affine = time.perf_counter() - start - t_features

    def elastix_field(prealign_stages) -> sitk.Image:
        return elastix_registration(
            fixed_raw, moving_raw, is_label, params.elastix_final_grid_voxels, params.elastix_iterations,
            params.elastix_grid_factor, params.seed, images=tuple(scans) if scans else None,
            image_weight=params.image_weight, prealign_resolutions=params.elastix_prealign_resolutions,
            prealign_coarsening=params.elastix_prealign_coarsening,
            prealign_stages=tuple(prealign_stages), intensities=params.elastix_label_intensities,
            initial=initial, sample_band_mm=params.elastix_sample_band_mm)

    if params.method == "elastix":
        displacement = elastix_field(params.elastix_prealign_stages)
    elif params.method == "bspline":
        displacement = bspline_stage(fixed, moving, affine, params)
    elif params.method == "syn":
        displacement = syn_displacement(
            fixed, moving, affine, metric=params.syn_metric, gradient_step=params.syn_gradient_step,
            update_sigma_voxels=params.syn_update_sigma_voxels, total_sigma_voxels=params.syn_total_sigma_voxels,
            iterations=params.syn_iterations, shrink_factors=params.shrink_factors,
            smoothing_voxels=[f / 2 if f > 1 else 0 for f in params.shrink_factors], seed=params.seed)
    else:
        displacement = demons_stage(fixed, moving, affine, params)
    t_deformable = time.perf_counter() - start - t_features - t_affine
    lv_prior = is_label and params.lv_prior_enabled and params.method != "elastix"   # the authors' recipe as is
    if lv_prior:
        lv_only = FeatureParams(label_weights={"LV": 1.0}, clamp_mm=params.clamp_mm, smooth_mm=params.feature_smooth_mm)
        lv_affine = affine_stage(label_feature(fixed_raw, lv_only), label_feature(moving_raw, lv_only), params)
        displacement = apply_lv_prior(displacement, lv_affine, fixed_raw, params.lv_prior_params())
    agreement = label_agreement(fixed_raw, moving_raw, displacement) if is_label else {}
    fallback = None
    if _fallback_needed(params, agreement, initial):
        # a stub the pre-alignment moved along its vessel (a global stretch the B-spline cannot undo there)
        retry = elastix_field(params.elastix_fallback_stages)
        retry_agreement = label_agreement(fixed_raw, moving_raw, retry)
        kept = min(retry_agreement.values()) > min(agreement.values())
        fallback = {"stages": list(params.elastix_fallback_stages), "kept": kept,
                    "label_dice_first": agreement, "label_dice_fallback": retry_agreement}
        if kept:
            displacement, agreement = retry, retry_agreement
    t_fallback = time.perf_counter() - start - t_features - t_affine - t_deformable
    info = {
        "method": params.method, "source": params.source,
        "grid_size": list(fixed.GetSize()), "spacing_mm": list(fixed.GetSpacing()),
        "seconds": round(time.perf_counter() - start, 2),
        "seconds_features": round(t_features, 2), "seconds_affine": round(t_affine, 2),
        "seconds_deformable": round(t_deformable, 2), "lv_prior": lv_prior, "warm_start": initial is not None,
    }
    info.update(field_diagnostics(displacement, fixed, moving))
    if is_label:
        info["label_dice_before"] = label_agreement(fixed_raw, moving_raw, None)
        info["label_dice_after"] = agreement
    if fallback is not None:
        info["prealign_fallback"] = {**fallback, "seconds": round(t_fallback, 2)}
    return RegistrationResult(field=sitk.Cast(displacement, sitk.sitkVectorFloat32), info=info)


def register_to_reference(reference_labels: sitk.Image, frame_labels: sitk.Image, params: RegistrationParams,
                          crop_points: np.ndarray | None = None,
                          scans: tuple[sitk.Image, sitk.Image] | None = None, initial=None) -> RegistrationResult:
    """`register_frame` fed what `params.source` registers: the two frames' label maps
    (segmentation), their scans cropped round both label maps (image), or both
    (segmentation+image). `scans` are (reference, frame) and needed unless the source is
    segmentation. `initial`: a warm start (`register_frame`)."""
    if params.source == "segmentation":
        scans = None
    elif scans is None:
        raise StageError(f"registration.source '{params.source}' needs the frames' scans")
    if params.source == "image":
        return register_frame(*scans, params, crop_masks=[reference_labels, frame_labels], crop_points=crop_points,
                              initial=initial)
    return register_frame(reference_labels, frame_labels, params, crop_points=crop_points, images=scans,
                          initial=initial)


def warm_start_order(frames: list, reference) -> list[tuple]:
    """(frame, neighbour) in the order a warm-started registration needs them: the frames of the
    cycle reached from the reference one step at a time, forwards over the first half of the
    cycle and backwards (through the last frame) over the rest, so that end systole is reached
    through its neighbours rather than in one jump. The reference's neighbour is None; every
    other frame's comes before it."""
    n, r = len(frames), frames.index(reference)
    steps = sorted(range(n), key=lambda d: min(d, n - d))    # 0, 1, n-1, 2, n-2, ...
    order = []
    for d in steps:
        if d == 0:
            order.append((frames[r], None))
        else:
            towards = -1 if d <= n // 2 else 1          # first half forwards, the rest backwards
            order.append((frames[(r + d) % n], frames[(r + d + towards) % n]))
    return order


def affine_stage(fixed: sitk.Image, moving: sitk.Image, params: RegistrationParams) -> sitk.Transform:
    """Affine transform (fixed -> moving points), centred on the fixed feature's centre."""
    transform = sitk.AffineTransform(3)
    transform.SetCenter(_grid_centre(fixed))
    reg = sitk.ImageRegistrationMethod()
    reg.SetMetricAsMeanSquares()
    if params.affine_sampling < 1.0:          # 12 parameters: a random subset of voxels suffices
        reg.SetMetricSamplingStrategy(reg.RANDOM)
        reg.SetMetricSamplingPercentage(params.affine_sampling, params.seed)
    reg.SetInterpolator(sitk.sitkLinear)
    reg.SetOptimizerAsRegularStepGradientDescent(learningRate=2.0, minStep=1e-3,
                                                 numberOfIterations=params.affine_iterations,
                                                 gradientMagnitudeTolerance=1e-6)
    reg.SetOptimizerScalesFromPhysicalShift()
    levels = list(params.affine_shrink_factors) or [1]
    reg.SetShrinkFactorsPerLevel(levels)
    reg.SetSmoothingSigmasPerLevel([0.0] * len(levels))
    reg.SetInitialTransform(transform, inPlace=True)
    reg.Execute(fixed, moving)
    return transform


def demons_stage(fixed: sitk.Image, moving: sitk.Image, initial: sitk.Transform,
                 params: RegistrationParams) -> sitk.Image:
    """Multi-resolution demons; returns a VectorFloat64 displacement field on `fixed`'s grid."""
    levels = list(zip(params.shrink_factors, params.demons_iterations))
    pyramid = [(_shrink(fixed, f), _shrink(moving, f), it) for f, it in levels]
    coarse = pyramid[0][0]
    current = sitk.TransformToDisplacementField(initial, sitk.sitkVectorFloat64, coarse.GetSize(),
                                                coarse.GetOrigin(), coarse.GetSpacing(), coarse.GetDirection())
    for f_img, m_img, iterations in pyramid:
        if not same_grid(current, f_img):
            current = sitk.Resample(current, f_img, sitk.Transform(), sitk.sitkLinear, 0.0,
                                    sitk.sitkVectorFloat64)
        if iterations <= 0:
            continue
        demons = (sitk.DiffeomorphicDemonsRegistrationFilter() if params.method == "diffeomorphic_demons"
                  else sitk.FastSymmetricForcesDemonsRegistrationFilter())
        demons.SetNumberOfIterations(int(iterations))
        demons.SetUseImageSpacing(True)
        demons.SetSmoothDisplacementField(True)
        # the same width in voxels at every level (field_sigma_mm at the finest): coarse levels
        # find a smooth, large-scale motion, finer ones add local detail
        demons.SetStandardDeviations(max(params.field_sigma_mm / fixed.GetSpacing()[0], 0.5))
        current = demons.Execute(f_img, m_img, current)
    if not same_grid(current, fixed):
        current = sitk.Resample(current, fixed, sitk.Transform(), sitk.sitkLinear, 0.0, sitk.sitkVectorFloat64)
    return current


def bspline_stage(fixed: sitk.Image, moving: sitk.Image, initial: sitk.Transform,
                  params: RegistrationParams) -> sitk.Image:
    """B-spline (LBFGSB, mean squares) on top of the affine; returned as a displacement field."""
    n_levels = len(params.shrink_factors)
    bspline = sitk.BSplineTransformInitializer(fixed, [params.bspline_mesh_size] * 3, order=3)
    reg = sitk.ImageRegistrationMethod()
    reg.SetMetricAsMeanSquares()
    reg.SetMetricSamplingStrategy(reg.RANDOM)
    reg.SetMetricSamplingPercentage(params.bspline_sampling, params.seed)
    reg.SetInterpolator(sitk.sitkLinear)
    reg.SetOptimizerAsLBFGSB(gradientConvergenceTolerance=1e-5, numberOfIterations=params.bspline_iterations,
                             maximumNumberOfCorrections=5, maximumNumberOfFunctionEvaluations=1000,
                             costFunctionConvergenceFactor=1e7)
    reg.SetShrinkFactorsPerLevel(list(params.shrink_factors))
    reg.SetSmoothingSigmasPerLevel([0.0] * n_levels)
    reg.SetMovingInitialTransform(initial)
    # one control grid for all levels (LBFGSB keeps its first level's scales, so the grid
    # cannot be refined between levels)
    reg.SetInitialTransform(bspline, inPlace=True)
    reg.Execute(fixed, moving)
    total = sitk.CompositeTransform([initial, bspline])   # bspline applied first, then the affine
    return sitk.TransformToDisplacementField(total, sitk.sitkVectorFloat64, fixed.GetSize(),
                                             fixed.GetOrigin(), fixed.GetSpacing(), fixed.GetDirection())


# --- diagnostics -----------------------------------------------------------------------------

def jacobian_determinant(displacement: sitk.Image) -> np.ndarray:
    """det(I + du/dx) per voxel in physical space (honours the grid direction)."""
    u = sitk.GetArrayFromImage(displacement).astype(np.float64)      # (z, y, x, 3)
    spacing = np.asarray(displacement.GetSpacing())
    direction = np.asarray(displacement.GetDirection()).reshape(3, 3)
    # g[i][k] = du_i / d(xi_k), xi_k physical distance along grid axis k (x, y, z)
    g = [np.gradient(u[..., i], *spacing[::-1])[::-1] for i in range(3)]
    # J = I + g D^T, one (z, y, x) array per entry; its determinant written out (4x faster than a batched LAPACK det)
    j = [[float(i == c) + sum(g[i][k] * direction[c, k] for k in range(3)) for c in range(3)] for i in range(3)]
    return (j[0][0] * (j[1][1] * j[2][2] - j[1][2] * j[2][1]) - j[0][1] * (j[1][0] * j[2][2] - j[1][2] * j[2][0])
            + j[0][2] * (j[1][0] * j[2][1] - j[1][1] * j[2][0]))


def field_diagnostics(displacement: sitk.Image, fixed: sitk.Image, moving: sitk.Image) -> dict:
    det = jacobian_determinant(displacement)
    mag = np.linalg.norm(sitk.GetArrayViewFromImage(displacement), axis=-1)
    # feature mismatch before/after, on a half-resolution grid (cheap, enough for a record)
    coarse = _shrink(fixed, 2)
    f = sitk.GetArrayViewFromImage(coarse)
    transform = sitk.DisplacementFieldTransform(sitk.Cast(displacement, sitk.sitkVectorFloat64))
    warped = sitk.Resample(moving, coarse, transform, sitk.sitkLinear, 0.0)
    unwarped = sitk.Resample(moving, coarse, sitk.Transform(), sitk.sitkLinear, 0.0)
    band = f > 1e-3                                      # ignore the far field (0)
    before = float(np.sqrt(np.mean((f - sitk.GetArrayViewFromImage(unwarped))[band] ** 2)))
    after = float(np.sqrt(np.mean((f - sitk.GetArrayViewFromImage(warped))[band] ** 2)))
    return {"min_jacobian": float(det.min()), "max_displacement_mm": float(mag.max()),
            "mean_displacement_mm": float(mag.mean()),
            "rms_difference_before": round(before, 4), "rms_difference_after": round(after, 4)}


def _fallback_needed(params: RegistrationParams, agreement: dict, initial) -> bool:
    """elastix with pre-alignment stages (not a warm start, which has none) left the LA or Ao
    below `min_label_dice`, and other stages are given to try."""
    stages = list(params.elastix_fallback_stages)
    return (params.method == "elastix" and initial is None and params.elastix_prealign_resolutions > 0
            and bool(stages) and stages != list(params.elastix_prealign_stages)
            and any(d < params.min_label_dice for s, d in agreement.items() if s != "LV"))


def label_agreement(fixed_labels: sitk.Image, moving_labels: sitk.Image, displacement: sitk.Image | None) -> dict:
    """Dice, per structure of the fixed label map (LV, LA, Ao), between it and the moving map pulled
    back by the displacement (None: as they lie). The labels themselves, not the features a method
    registered: a frame whose field leaves one structure far from its labels (e.g. a stub moved
    along the vessel, which its features cannot show) is told from the others by this."""
    transform = sitk.Transform() if displacement is None else \
        sitk.DisplacementFieldTransform(sitk.Cast(displacement, sitk.sitkVectorFloat64))
    pulled = sitk.GetArrayFromImage(sitk.Resample(moving_labels, fixed_labels, transform, sitk.sitkNearestNeighbor, 0))
    fixed = sitk.GetArrayViewFromImage(fixed_labels)
    dice = {}
    for name in ("LV", "LA", "Ao"):
        a, b = fixed == lab.MMWHS_LABELS[name], pulled == lab.MMWHS_LABELS[name]
        if a.any():
            dice[name] = round(float(2.0 * np.count_nonzero(a & b) / (np.count_nonzero(a) + np.count_nonzero(b))), 4)
    return dice


def _shrink(image: sitk.Image, factor: int) -> sitk.Image:
    return image if factor <= 1 else sitk.BinShrink(image, [int(factor)] * 3)


def _grid_centre(image: sitk.Image) -> tuple[float, ...]:
    centre = (np.asarray(image.GetSize()) - 1) / 2.0
    return image.TransformContinuousIndexToPhysicalPoint(centre.tolist())
