"""Synthetic beating-heart phantom: CT/MR-like images, MM-WHS label maps and ground truth.

    from heartmodel.phantom import PhantomParams, generate_phantom, write_phantom_case
    case = generate_phantom(PhantomParams(n_frames=10, contrast="CT"), seed=0)
"""

from .generate import PhantomCase, generate_phantom, write_phantom_case
from .params import PhantomParams


def make_demo_cohort(*args, **kwargs):
    from .demo import make_demo_cohort as _make

    return _make(*args, **kwargs)


__all__ = ["PhantomParams", "PhantomCase", "generate_phantom", "write_phantom_case", "make_demo_cohort"]
