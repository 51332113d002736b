"""Domain randomisation: synthetic training images from label maps (after SynthSeg, Billot et al. 2023).

Given a 2D slice of class indices (0 background, 1..7 heart structures), draw an image whose
contrast, noise, blur, bias field and resolution are random, so a network trained on them learns
shape and context rather than one scanner's intensities, and works on CT and MR alike. The
background (lungs, body wall, spine, fat: not in a heart label map) is split into random smooth
pseudo-tissues, and in some images one more tissue hugs the heart (the fat round it, nearly as
bright as blood on bright-blood MR). Two realistic modes are mixed in because both real CT
(contrast-enhanced blood) and bright-blood MR give every blood pool nearly the same intensity, so
chambers must be told apart by shape: `tied_blood_probability` draws one blood intensity for all
cavities.
The output is normalised to [-1, 1] like the pipeline's network input (CT-like window or MR-like
percentiles), with optional out-of-field-of-view padding at -1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from .. import labels as L

# class indices (see labels.CLASS_TO_LABEL)
MYO_CLASS = L.CLASS_TO_LABEL.index(L.LV_MYO)
BLOOD_CLASSES = [L.CLASS_TO_LABEL.index(v) for v in (L.LA, L.LV, L.RA, L.RV, L.AO, L.PA)]


@dataclass(frozen=True)
class SynthParams:
    background_tissues: tuple[int, int] = (2, 6)      # number of random pseudo-tissues in the background
    background_smoothness_px: tuple[float, float] = (3.0, 16.0)  # sigma of the smooth noise that shapes them
    tied_blood_probability: float = 0.6   # all blood pools share one intensity (CT, bright-blood MR)
    dark_blood_probability: float = 0.1   # of tied draws: blood darker than myocardium (black-blood MR)
    min_myo_contrast: float = 0.12        # |blood - myocardium| at least this when tied
    texture_std: tuple[float, float] = (0.0, 0.08)    # per-tissue intensity spread
    blur_px: tuple[float, float] = (0.0, 1.5)         # Gaussian blur sigma (resolution, partial volume)
    bias_amplitude: tuple[float, float] = (0.0, 0.35) # log-amplitude of a smooth multiplicative field
    noise_std: tuple[float, float] = (0.0, 0.06)      # additive noise after blur
    gamma_log_std: float = 0.3                        # contrast change: x ** exp(N(0, s))
    low_percentile: tuple[float, float] = (0.0, 30.0)   # MR-like normalisation window
    high_percentile: tuple[float, float] = (97.0, 100.0)
    padding_probability: float = 0.25     # part of the slice outside the field of view (-1)
    fat_shell_probability: float = 0.5    # a tissue hugging the heart (epicardial and mediastinal fat)
    fat_shell_px: tuple[float, float] = (1.0, 6.0)    # its thickness (varies smoothly around the heart)
    fat_bright_probability: float = 0.5   # of bright-blood draws: the shell nearly as bright as blood (MR)
    fat_bright_ratio: tuple[float, float] = (0.55, 0.9)  # ... its intensity / the blood's
    thick_slice_probability: float = 0.0  # the sample seen as a scan with thick slices (`thick_slices`)
    thick_slice_mm: tuple[float, float] = (3.0, 10.0)  # ... their thickness and spacing


def synthesise(classes: np.ndarray, rng: np.random.Generator, params: SynthParams = SynthParams()) -> np.ndarray:
    """A random image (float32 in [-1, 1], same shape) for a 2D slice of class indices."""
    shape = classes.shape
    tissue = classes.astype(np.int32)
    n_bg = int(rng.integers(params.background_tissues[0], params.background_tissues[1] + 1))
    tissue = np.where(tissue == 0, L.N_CLASSES + _pseudo_tissues(shape, n_bg, rng, params), tissue)
    n_tissues = L.N_CLASSES + n_bg
    shell = _fat_shell(classes > 0, rng, params) if rng.random() < params.fat_shell_probability else None
    if shell is not None:
        tissue[shell] = n_tissues
        n_tissues += 1

    means = rng.uniform(0.0, 1.0, n_tissues)
    if rng.random() < params.tied_blood_probability:
        _tie_blood(means, rng, params)
        blood = means[BLOOD_CLASSES].mean()
        if shell is not None and blood > 0.5 and rng.random() < params.fat_bright_probability:
            means[-1] = blood * rng.uniform(*params.fat_bright_ratio)
    spread = rng.uniform(*params.texture_std, n_tissues)
    image = means[tissue] + spread[tissue] * rng.standard_normal(shape)

    sigma = rng.uniform(*params.blur_px, 2)  # anisotropic: slice thickness differs from in-plane
    image = ndimage.gaussian_filter(image, sigma)
    image = image * np.exp(_smooth_field(shape, rng, rng.uniform(*params.bias_amplitude), coarse=4))
    image = image + rng.uniform(*params.noise_std) * rng.standard_normal(shape)
    image = _gamma(image, rng, params.gamma_log_std)
    image = _normalise(image, rng, params)
    if rng.random() < params.padding_probability:
        image[~_field_of_view(shape, rng)] = -1.0
    return image.astype(np.float32)


def intensity_augment(image: np.ndarray, rng: np.random.Generator, params: SynthParams = SynthParams()) -> np.ndarray:
    """Milder changes for a real (already normalised) image: gamma, bias, noise, blur."""
    inside = image > -1.0 + 1e-6
    x = (image + 1.0) / 2.0
    x = ndimage.gaussian_filter(x, rng.uniform(0.0, params.blur_px[1] / 2))
    x = x * np.exp(_smooth_field(x.shape, rng, rng.uniform(0.0, params.bias_amplitude[1] / 2), coarse=4))
    x = x + rng.uniform(0.0, params.noise_std[1] / 2) * rng.standard_normal(x.shape)
    x = np.clip(x, 0.0, None) ** np.exp(rng.normal(0.0, params.gamma_log_std / 2))
    out = np.clip(2.0 * x - 1.0, -1.0, 1.0)
    out[~inside] = -1.0
    return out.astype(np.float32)


def thick_slices(image: np.ndarray, thickness_px: float, angle_deg: float, phase: float) -> np.ndarray:
    """`image` as a scan whose slices are `thickness_px` thick and apart along the in-plane direction
    `angle_deg` shows it once resliced: each slice the mean across its thickness (box profile), and
    between slice centres (`phase` of a slice past the first pixel) the linear interpolation of two.

    A 2D stand-in for a 3D acquisition (cine MR 6-10 mm, thick CT reconstructions): it cannot mix
    what lies across the training slice's own plane.
    """
    if thickness_px <= 1.0:
        return image
    # Rotated so that the slices are rows; reshape=False maps back onto the same pixels.
    rows = ndimage.rotate(image, angle_deg, reshape=False, order=1, mode="nearest")
    mean = ndimage.uniform_filter1d(rows, size=max(2, int(round(thickness_px))), axis=0, mode="nearest")
    n, m = rows.shape
    centres = np.arange(phase * thickness_px, n, thickness_px)
    cols = np.arange(m, dtype=float)
    slab = ndimage.map_coordinates(mean, np.meshgrid(centres, cols, indexing="ij"), order=1, mode="nearest")
    back = np.meshgrid((np.arange(n) - centres[0]) / thickness_px, cols, indexing="ij")
    rows = ndimage.map_coordinates(slab, back, order=1, mode="nearest")
    return ndimage.rotate(rows, -angle_deg, reshape=False, order=1, mode="nearest").astype(image.dtype)


def _fat_shell(heart: np.ndarray, rng, params) -> np.ndarray | None:
    """Background pixels within a smoothly varying distance of the heart: the fat around it.

    On bright-blood MR it is nearly as bright as blood, so a vessel's edge is where its label
    ends, not where the bright signal does (without it the networks call that fat LA and aorta).
    """
    if not heart.any() or heart.all():
        return None
    distance = ndimage.distance_transform_edt(~heart)
    thickness = rng.uniform(*params.fat_shell_px) * np.exp(_smooth_field(heart.shape, rng, 0.3, coarse=4))
    return (~heart) & (distance <= thickness)


def _pseudo_tissues(shape, n, rng, params) -> np.ndarray:
    """n smooth random regions covering the slice (argmax of smooth noise fields)."""
    sigma = rng.uniform(*params.background_smoothness_px)
    fields = np.stack([ndimage.gaussian_filter(rng.standard_normal(shape), sigma) for _ in range(n)])
    return np.argmax(fields, axis=0).astype(np.int32)


def _tie_blood(means: np.ndarray, rng, params) -> None:
    blood = rng.uniform(0.45, 1.0)
    if rng.random() < params.dark_blood_probability:
        blood = rng.uniform(0.0, 0.35)
    means[BLOOD_CLASSES] = np.clip(blood + rng.normal(0.0, 0.03, len(BLOOD_CLASSES)), 0.0, 1.0)
    myo = means[MYO_CLASS]
    if abs(myo - blood) < params.min_myo_contrast:
        # push the myocardium away from the blood, towards the side with room
        myo = blood - params.min_myo_contrast if blood > 0.5 else blood + params.min_myo_contrast
        means[MYO_CLASS] = float(np.clip(myo + rng.uniform(-0.05, 0.0) * np.sign(blood - myo), 0.0, 1.0))


def _smooth_field(shape, rng, amplitude: float, coarse: int) -> np.ndarray:
    """A smooth random field: a coarse grid of normal values upsampled (cubic) to `shape`."""
    if amplitude <= 0:
        return np.zeros(shape)
    small = rng.standard_normal((coarse, coarse))
    field = ndimage.zoom(small, [s / coarse for s in shape], order=3, mode="nearest")
    return amplitude * field[: shape[0], : shape[1]]


def _gamma(image: np.ndarray, rng, log_std: float) -> np.ndarray:
    lo, hi = image.min(), image.max()
    x = (image - lo) / max(hi - lo, 1e-6)
    return x ** np.exp(rng.normal(0.0, log_std))


def _normalise(image: np.ndarray, rng, params) -> np.ndarray:
    lo, hi = np.percentile(image, [rng.uniform(*params.low_percentile), rng.uniform(*params.high_percentile)])
    if hi <= lo:
        hi = lo + 1e-3
    return np.clip(2.0 * (image - lo) / (hi - lo) - 1.0, -1.0, 1.0)


def _field_of_view(shape, rng) -> np.ndarray:
    """A random axis-aligned rectangle holding most of the slice (the rest is outside the scan)."""
    mask = np.zeros(shape, bool)
    sl = []
    for n in shape:
        keep = int(n * rng.uniform(0.55, 1.0))
        start = int(rng.integers(0, n - keep + 1))
        sl.append(slice(start, start + keep))
    mask[tuple(sl)] = True
    return mask
