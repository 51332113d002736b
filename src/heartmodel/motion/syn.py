"""Registration with ANTs SyN (antspyx): a diffeomorphic deformable stage.

SyN (Avants et al. 2008) integrates a smooth velocity: its field is invertible by construction,
the reference for diffeomorphic registration in the field. Here it runs on the same feature
images as the demons (label distance maps or scaled intensities), after the same affine stage,
through `antsRegistration` itself (antspyx wraps the ANTs binaries). antspyx is an optional
extra: `pip install --no-deps antspyx` (22 MB; its metadata pins older numpy and scipy than ours,
hence `--no-deps`: it runs with ours).
"""

from __future__ import annotations

import os
import tempfile

import SimpleITK as sitk

from ..errors import StageError

METRICS = {"meansquares": "MeanSquares", "cc": "CC"}     # config name -> antsRegistration's


def syn_available() -> bool:
    try:
        import ants  # noqa: F401
        return hasattr(ants, "registration")
    except ImportError:
        return False


def syn_displacement(fixed: sitk.Image, moving: sitk.Image, initial: sitk.Transform, *,
                     metric: str = "meansquares", cc_radius: int = 2, gradient_step: float = 0.25,
                     update_sigma_voxels: float = 3.0, total_sigma_voxels: float = 0.0,
                     iterations=(100, 70, 20), shrink_factors=(4, 2, 1), smoothing_voxels=(2, 1, 0),
                     seed: int = 1) -> sitk.Image:
    """Displacement (VectorFloat64, mm) on `fixed`'s grid sending fixed points into `moving`:
    the SyN field composed with `initial` (an affine, fixed -> moving points)."""
    if not syn_available():
        raise StageError("registration.method 'syn' needs antspyx (pip install --no-deps antspyx)")
    import ants
    if len(iterations) != len(shrink_factors) or len(smoothing_voxels) != len(shrink_factors):
        raise StageError("registration.syn: iterations, shrink factors and smoothing need one entry per level")
    metric_name = METRICS.get(metric.lower())
    if metric_name is None:
        raise StageError(f"registration.syn_metric must be 'meansquares' or 'cc', not '{metric}'")
    with tempfile.TemporaryDirectory(prefix="heartmodel-syn-") as scratch:
        paths = {name: os.path.join(scratch, name) for name in
                 ("fixed.nii", "moving.nii", "initial.mat", "out_")}
        sitk.WriteImage(sitk.Cast(fixed, sitk.sitkFloat32), paths["fixed.nii"])
        sitk.WriteImage(sitk.Cast(moving, sitk.sitkFloat32), paths["moving.nii"])
        sitk.WriteTransform(initial, paths["initial.mat"])
        metric_arg = (f"{metric_name}[{paths['fixed.nii']},{paths['moving.nii']},1,"
                      f"{int(cc_radius) if metric_name == 'CC' else 0}]")
        args = ["--dimensionality", "3", "--float", "1", "--random-seed", str(int(seed)),
                "--collapse-output-transforms", "1",
                "--initial-moving-transform", paths["initial.mat"],
                "--metric", metric_arg,
                "--transform", f"SyN[{gradient_step},{update_sigma_voxels},{total_sigma_voxels}]",
                "--convergence", f"[{'x'.join(str(int(i)) for i in iterations)},1e-6,10]",
                "--shrink-factors", "x".join(str(int(f)) for f in shrink_factors),
                "--smoothing-sigmas", "x".join(str(float(s)) for s in smoothing_voxels) + "vox",
                "--output", paths["out_"]]
        try:
            ants.registration(args, None)
        except RuntimeError as exc:
            raise StageError(f"ANTs SyN failed: {exc}") from None
        forward = sorted((f for f in os.listdir(scratch) if f.startswith("out_") and
                          (f.endswith("Warp.nii.gz") and "Inverse" not in f or f.endswith(".mat"))),
                         reverse=True)       # [1Warp, 0GenericAffine]: ANTs' forward order
        if not forward:
            raise StageError("ANTs SyN wrote no transform")
        # one displacement field of the whole chain, composed by ANTs itself
        fixed_ants = ants.image_read(paths["fixed.nii"])
        composed = ants.apply_transforms(fixed_ants, fixed_ants, [os.path.join(scratch, f) for f in forward],
                                         compose=os.path.join(scratch, "total_"))
        field = sitk.ReadImage(composed, sitk.sitkVectorFloat64)
    field.CopyInformation(fixed)     # NIfTI round trip: same grid, float32 header rounding
    return field
