"""Tetrahedralisation of the remeshed model; the tagged boundary travels in the .vtu field data."""

from heartmodel.atomic import write_json
from heartmodel.geometry.meshutil import from_polydata
from heartmodel.geometry.tetmesh import TetmeshParams, tetrahedralize, to_vtu
from heartmodel.stage import run_stage
from heartmodel.vtkio import read_mesh, write_mesh


def main(ctx):
    model = from_polydata(read_mesh(snakemake.input.remeshed))
    tm = tetrahedralize(model, TetmeshParams.from_config(snakemake.params.tetmesh), threads=ctx.threads,
                        log=ctx.logger.info)
    tm.info.update(nodes=int(len(tm.points)), tets=int(len(tm.tets)))
    ctx.logger.info("tet mesh: %s", tm.info)
    write_mesh(to_vtu(tm), snakemake.output.volume)
    write_json(snakemake.output.record, tm.info)


run_stage(snakemake, "tetmesh", main)  # noqa: F821
