"""svMultiPhysics mesh-complete export of the tet mesh and its faces."""

from pathlib import Path

from heartmodel.geometry.meshcomplete import write_mesh_complete
from heartmodel.geometry.tetmesh import from_vtu
from heartmodel.stage import run_stage
from heartmodel.vtkio import read_mesh


def main(ctx):
    tm = from_vtu(read_mesh(snakemake.input.volume))
    folder = Path(snakemake.output.volume).parent
    written = write_mesh_complete(tm, folder)
    ctx.logger.info("wrote %s", ", ".join(str(p.relative_to(folder)) for p in written))


run_stage(snakemake, "export_mesh", main)  # noqa: F821
