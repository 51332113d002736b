"""Training sources: phantom cases (random anatomies, phases, grids, contrasts) and label-map folders."""

from __future__ import annotations

import fnmatch
import logging
import os
from dataclasses import replace
from pathlib import Path

import numpy as np
import SimpleITK as sitk

from ..imageio import is_image_file, write_image
from .dataset import Source, classes_from_mmwhs
from .labelmap_import import read_mmwhs
from .shape_augment import ShapeAugmentParams, augment_label_map

log = logging.getLogger(__name__)


def random_phantom_params(rng: np.random.Generator, contrast: str, n_frames: int, lvot_mm=(0.0, 0.0)):
    """PhantomParams with randomised anatomy, cardiac function, image grid and imaging physics; the LV outflow
    tract `lvot_mm` (lo, hi) is drawn after everything else, so the other parameters do not depend on it."""
    from ..phantom import PhantomParams

    u = rng.uniform
    base = PhantomParams()
    spacing_xy = u(0.8, 1.5)
    spacing_z = u(1.0, 2.5)
    fov = u(150.0, 200.0)
    params = replace(
        base, n_frames=n_frames, contrast=contrast,
        edv_ml=u(100.0, 190.0), ef=u(0.35, 0.65), lv_long_axis_mm=u(76.0, 98.0),
        myo_thickness_mm=u(7.0, 12.0), base_descent_mm=u(6.0, 16.0),
        mitral_diameter_mm=base.mitral_diameter_mm * u(0.9, 1.1),
        aortic_diameter_mm=base.aortic_diameter_mm * u(0.9, 1.1),
        aorta_diameter_mm=u(23.0, 32.0), aorta_length_mm=u(55.0, 75.0), scale=u(0.88, 1.12),
        heart_rotation_deg=tuple(u(-12.0, 12.0, 3)), anatomy_jitter=u(0.03, 0.08),
        size=(int(fov / spacing_xy), int(fov / spacing_xy), int(fov * u(0.6, 1.0) / spacing_z)),
        spacing_mm=(spacing_xy, spacing_xy, spacing_z), rotation_deg=tuple(u(-35.0, 35.0, 3)),
        fov_shift_mm=tuple(u(-15.0, 15.0, 3)), fov_truncate_aorta=bool(rng.random() < 0.15),
        blur_mm=u(0.5, 1.4), noise_sigma=(18.0 if contrast == "CT" else 25.0) * u(0.4, 2.0),
        mr_bias=u(0.05, 0.4), ct_blood_hu=u(250.0, 500.0))
    params = replace(params, ct_right_blood_hu=params.ct_blood_hu * u(0.55, 1.0))
    return replace(params, lvot_mm=u(*lvot_mm)) if lvot_mm[1] > 0 else params


def phantom_case_sources(seed: int, contrast: str, n_frames: int = 2, randomise: bool = True,
                         cache_dir: str | os.PathLike | None = None, lvot_mm=(0.0, 0.0)) -> list[Source]:
    """One phantom case as sources: per frame the class map and the pipeline-normalised image; `lvot_mm`:
    the range of its LV outflow tract (`PhantomParams.lvot_mm`; not randomised: the range's mean)."""
    from ..phantom import PhantomParams, generate_phantom
    from ..preprocess import normalise_intensity

    outflow = f"_lvot{lvot_mm[0]:g}-{lvot_mm[1]:g}" if lvot_mm[1] > 0 else ""   # another anatomy: its own cache
    names = [f"phantom{seed}_{contrast}{outflow}_f{k}" for k in range(n_frames)]
    cached = _read_cache(cache_dir, names)
    if cached is not None:
        return cached
    rng = np.random.default_rng([seed, 4242])
    for _ in range(20):
        params = random_phantom_params(rng, contrast, n_frames, lvot_mm) if randomise else PhantomParams(
            n_frames=n_frames, contrast=contrast, lvot_mm=float(np.mean(lvot_mm)))
        try:
            case = generate_phantom(params, seed=seed)
            break
        except ValueError as exc:  # an impossible random anatomy: draw again
            log.info("phantom %d: %s; drawing other parameters", seed, exc)
    else:
        raise RuntimeError(f"phantom {seed}: no valid random anatomy in 20 draws")
    sources = []
    for name, image, label in zip(names, case.images, case.labels):
        norm = sitk.GetImageFromArray(normalise_intensity(sitk.GetArrayViewFromImage(image), contrast))
        norm.CopyInformation(image)
        sources.append(Source(name, classes_from_mmwhs(label), norm))
    _write_cache(cache_dir, sources)
    log.info("phantom %d (%s): %d frames, grid %s", seed, contrast, n_frames, case.images[0].GetSize())
    return sources


def label_map_sources(folder: str | os.PathLike, table="auto", exclude: tuple[str, ...] = (),
                      variants: int = 0, seed: int = 0, keep_original: bool = True,
                      shape: ShapeAugmentParams = ShapeAugmentParams(),
                      cache_dir: str | os.PathLike | None = None) -> list[Source]:
    """Every label map file in `folder` not matching an `exclude` glob (shapes only: their images
    are synthesised), plus `variants` randomly deformed anatomies of each (`shape_augment`),
    drawn from `seed` (cached by map name, seed and deformation settings when `cache_dir` is given)."""
    sources = []
    paths = sorted(p for p in Path(folder).iterdir() if is_image_file(p)
                   and not any(fnmatch.fnmatch(p.name, pattern) for pattern in exclude))
    for path in paths:
        stem = path.name.split(".")[0]
        names = [f"{stem}_shape{seed}_{_tag(shape)}_{k}" for k in range(variants)]
        cached = _read_cache(cache_dir, names, with_image=False) if variants else []
        if keep_original or cached is None:
            mmwhs = read_mmwhs(path, table)
            original = Source(path.name, classes_from_mmwhs(_coarsen(mmwhs)), None)
            log.info("label map %s: grid %s", path.name, mmwhs.GetSize())
        if keep_original:
            sources.append(original)
        if cached is None:
            rng = np.random.default_rng([seed, 6151, *path.name.encode()])
            cached = [Source(n, augment_label_map(original.classes, rng, shape), None) for n in names]
            _write_cache(cache_dir, cached)
            log.info("label map %s: %d deformed anatomies (seed %d)", path.name, variants, seed)
        sources += cached
    return sources


def _coarsen(label: sitk.Image, spacing_mm: float = 0.8) -> sitk.Image:
    """Fine label maps are resampled (nearest) to ~0.8 mm: training slices are >= 0.9 mm anyway."""
    if min(label.GetSpacing()) >= spacing_mm:
        return label
    new_spacing = [max(s, spacing_mm) for s in label.GetSpacing()]
    size = [int(round(n * s / t)) for n, s, t in zip(label.GetSize(), label.GetSpacing(), new_spacing)]
    grid = sitk.Image(size, label.GetPixelID())
    grid.SetSpacing(new_spacing)
    grid.SetDirection(label.GetDirection())
    grid.SetOrigin(label.TransformContinuousIndexToPhysicalPoint(
        [0.5 * (t / s - 1.0) for s, t in zip(label.GetSpacing(), new_spacing)]))
    return sitk.Resample(label, grid, sitk.Transform(), sitk.sitkNearestNeighbor, 0, label.GetPixelID())


def _tag(params) -> str:
    """Short digest of a settings dataclass: a cache entry made with other settings is not reused."""
    import hashlib
    import json
    from dataclasses import asdict

    return hashlib.sha1(json.dumps(asdict(params), sort_keys=True).encode()).hexdigest()[:6]


def _cache_paths(cache_dir, name):
    return Path(cache_dir) / f"{name}_classes.nii.gz", Path(cache_dir) / f"{name}_image.nii.gz"


def _read_cache(cache_dir, names, with_image: bool = True):
    if cache_dir is None:
        return None
    paths = [_cache_paths(cache_dir, n) for n in names]
    if not all(c.exists() and (i.exists() or not with_image) for c, i in paths):
        return None
    return [Source(n, sitk.ReadImage(str(c)), sitk.ReadImage(str(i)) if with_image else None)
            for n, (c, i) in zip(names, paths)]


def _write_cache(cache_dir, sources):
    if cache_dir is None:
        return
    for s in sources:
        c, i = _cache_paths(cache_dir, s.name)
        write_image(s.classes, c)
        if s.image is not None:
            write_image(s.image, i)
