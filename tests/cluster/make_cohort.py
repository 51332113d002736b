"""Write a tiny cohort for the cluster test.

Default: one single-volume case and one two-frame case of noise volumes, small, oblique and
anisotropic (non-identity direction): enough for the preprocessing stages, in seconds.
`--pipeline`: small phantom hearts that go through every stage: a labelled three-frame time
series (label-map import, motion, solver input) and a single CT frame without labels (the
segmentation networks).
Usage: python make_cohort.py OUT_DIR [--seed N] [--pipeline]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import SimpleITK as sitk


def oblique_volume(rng: np.random.Generator, size=(24, 20, 12), spacing=(0.9, 1.2, 2.5),
                   origin=(-10.0, 25.0, 90.0), angle_deg=23.0) -> sitk.Image:
    image = sitk.GetImageFromArray(rng.uniform(-1000, 1200, size=size[::-1]).astype(np.float32))
    image.SetSpacing(spacing)
    image.SetOrigin(origin)
    # Rotation about the (1, 2, 3) axis: a proper, oblique direction matrix.
    axis = np.array([1.0, 2.0, 3.0]) / np.linalg.norm([1.0, 2.0, 3.0])
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    a = np.radians(angle_deg)
    image.SetDirection((np.eye(3) + np.sin(a) * k + (1 - np.cos(a)) * k @ k).ravel().tolist())
    return image


# Case name -> image files (frames in natural order).
LAYOUT = {"single": ["volume.nii.gz"], "frames": ["phase1.nii.gz", "phase2.nii.gz"]}


def make_cohort(out: Path, seed: int = 7) -> dict[str, int]:
    """Return case name -> number of frames written."""
    rng = np.random.default_rng(seed)
    for case, names in LAYOUT.items():
        (out / case).mkdir(parents=True, exist_ok=True)
        for name in names:
            sitk.WriteImage(oblique_volume(rng), str(out / case / name))
    return {case: len(names) for case, names in LAYOUT.items()}


# Small phantom grids (oblique, anisotropic) keep a whole-pipeline run to about a minute.
PHANTOM_GRID = dict(size=(96, 96, 64), spacing_mm=(1.8, 1.8, 2.6))
PIPELINE_FRAMES = {"beating": 3, "scan": 1}
# Coarser meshes than the defaults, for the same reason (a config file for --configfile).
PIPELINE_CONFIG = {"remesh": {"edge_mm": 2.0}, "tetmesh": {"edge_mm": 3.0}, "interpolation": {"n_times": 21}}


def make_pipeline_cohort(out: Path, seed: int = 7) -> dict[str, int]:
    """Phantom cases for the whole pipeline; return case name -> number of frames written."""
    from heartmodel.phantom import PhantomParams, generate_phantom, write_phantom_case

    beating = generate_phantom(PhantomParams(n_frames=PIPELINE_FRAMES["beating"], **PHANTOM_GRID), seed=seed)
    write_phantom_case(beating, out / "beating", None, layout="frames", label_in_case=True)
    scan = generate_phantom(PhantomParams(n_frames=1, contrast="CT", **PHANTOM_GRID), seed=seed + 1)
    write_phantom_case(scan, out / "scan", None, layout="single")
    return dict(PIPELINE_FRAMES)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--pipeline", action="store_true", help="phantom cases for every stage")
    parser.add_argument("--config-out", type=Path, help="with --pipeline: write the coarse-mesh config here")
    args = parser.parse_args()
    if args.config_out:
        import yaml

        args.config_out.parent.mkdir(parents=True, exist_ok=True)
        args.config_out.write_text(yaml.safe_dump(PIPELINE_CONFIG), encoding="utf-8")
    for case, frames in (make_pipeline_cohort if args.pipeline else make_cohort)(args.out, args.seed).items():
        print(f"{case}: {frames} frame(s)")
