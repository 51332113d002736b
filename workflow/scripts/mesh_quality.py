"""Mesh quality record qc/mesh.json from the exported mesh, the reference mask and the trim record."""

import json
from pathlib import Path

from heartmodel.atomic import write_json
from heartmodel.geometry.meshcomplete import read_mesh_complete
from heartmodel.geometry.meshqc import mesh_quality_record
from heartmodel.imageio import read_image
from heartmodel.stage import run_stage


def main(ctx):
    tm, _ = read_mesh_complete(Path(snakemake.input.volume).parent)
    trim = json.loads(Path(snakemake.input.trim).read_text(encoding="utf-8"))
    info = json.loads(Path(snakemake.input.tetmesh).read_text(encoding="utf-8"))
    record = mesh_quality_record(tm, read_image(snakemake.input.mask), trim, info,
                                 warnings=trim.get("warnings", []), limits=snakemake.params.limits)
    for problem in record["warnings"]:
        ctx.warn(problem)
    write_json(snakemake.output.record, record)


run_stage(snakemake, "mesh_quality", main)  # noqa: F821
