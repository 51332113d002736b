"""Marching cubes + windowed-sinc smoothing of the reference mask, in physical space."""

from heartmodel.geometry.meshutil import to_polydata
from heartmodel.geometry.quality import surface_checks
from heartmodel.geometry.surface import SurfaceParams, mask_surface
from heartmodel.imageio import read_image
from heartmodel.stage import run_stage
from heartmodel.vtkio import write_mesh


def main(ctx):
    surface = mask_surface(read_image(snakemake.input.mask), SurfaceParams.from_config(snakemake.params.surface))
    checks = surface_checks(surface.points, surface.triangles)
    ctx.logger.info("surface: %s", checks)
    if checks["euler_characteristic"] != 2:
        ctx.warn(f"the surface is not a topological sphere (Euler characteristic {checks['euler_characteristic']})")
    write_mesh(to_polydata(surface), snakemake.output.surface)


run_stage(snakemake, "surface", main)  # noqa: F821
