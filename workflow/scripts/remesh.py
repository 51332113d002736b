"""Isotropic remeshing of the trimmed model; sharp rims, planar caps, tags kept."""

from heartmodel.geometry.meshutil import from_polydata, to_polydata
from heartmodel.geometry.remesh import RemeshParams, remesh_model
from heartmodel.stage import run_stage
from heartmodel.vtkio import read_mesh, write_mesh


def main(ctx):
    model = from_polydata(read_mesh(snakemake.input.trimmed))
    remeshed = remesh_model(model, RemeshParams.from_config(snakemake.params.remesh))
    ctx.logger.info("remeshed: %d points, %d triangles", len(remeshed.points), len(remeshed.triangles))
    write_mesh(to_polydata(remeshed), snakemake.output.remeshed)


run_stage(snakemake, "remesh", main)  # noqa: F821
