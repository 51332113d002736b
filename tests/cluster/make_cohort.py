"""Write a tiny cohort for the cluster test: one single-volume case and one two-frame case.

The volumes are small, oblique and anisotropic (non-identity direction), so the Slurm run
exercises the same physical-space handling as a local run without costing time.
Usage: python make_cohort.py OUT_DIR [--seed N]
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


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("--seed", type=int, default=7)
    args = parser.parse_args()
    for case, frames in make_cohort(args.out, args.seed).items():
        print(f"{case}: {frames} frame(s)")
