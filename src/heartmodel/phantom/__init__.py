"""Synthetic beating-heart phantom: CT/MR-like images, MM-WHS label maps and ground truth.

    from heartmodel.phantom import PhantomParams, generate_phantom, write_phantom_case, make_demo_cohort
    case = generate_phantom(PhantomParams(n_frames=10, contrast="CT"), seed=0)
    case.images, case.labels          # one 3D sitk.Image per frame, same oblique anisotropic grid
    case.lv_volume_ml                 # LV voxel count x voxel volume, per frame
    case.truth                        # dict (also written as truth.json)
    case.displacement(points, frame)  # true motion of end-diastolic (frame 0) points, mm
    write_phantom_case(case, image_dir, truth_dir, layout="frames" | "4d" | "single" | "dicom")

Modules: `params` (PhantomParams), `shapes` (implicit ellipsoids and tubes), `anatomy` (the
end-diastolic heart and thorax), `motion` (volume curve and invertible LV deformation),
`imaging` (grid, intensities, blur, bias, noise), `generate` (cases and files), `dicom`
(DICOM series writer), `demo` (the bundled demo cohort and its CLI).
"""

from .generate import PhantomCase, generate_phantom, write_phantom_case
from .params import PhantomParams


def make_demo_cohort(*args, **kwargs):
    """See `heartmodel.phantom.demo.make_demo_cohort`."""
    from .demo import make_demo_cohort as _make

    return _make(*args, **kwargs)


__all__ = ["PhantomParams", "PhantomCase", "generate_phantom", "write_phantom_case", "make_demo_cohort"]
