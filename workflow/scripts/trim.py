"""Valve planes, LA/Ao cuts inside isolating trimmers, planar caps; ModelFaceID tags."""

from heartmodel.atomic import write_json
from heartmodel.geometry.meshutil import from_polydata, to_polydata
from heartmodel.geometry.trim import TrimParams, trim_and_cap
from heartmodel.imageio import read_image
from heartmodel.stage import run_stage
from heartmodel.vtkio import read_mesh, write_mesh


def main(ctx):
    surface = from_polydata(read_mesh(snakemake.input.surface))
    mask = read_image(snakemake.input.mask)
    model, record = trim_and_cap(surface, mask, TrimParams.from_config(snakemake.params.trim), warn=ctx.warn)
    for face, cut in record["cuts"].items():
        ctx.logger.info("%s cut at %.1f mm (configured %.1f mm), cap area %.0f mm2", face, cut["distance_mm"],
                        cut["configured_distance_mm"], cut["cap_area_mm2"])
    record["warnings"] = list(ctx.warnings)
    write_mesh(to_polydata(model), snakemake.output.trimmed)
    write_json(snakemake.output.record, record)


run_stage(snakemake, "trim", main)  # noqa: F821
