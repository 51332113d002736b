"""Choose the reference frame (configured, else largest LV volume) and copy its cleaned mask."""

from heartmodel.atomic import write_json
from heartmodel.geometry.reference import choose_reference, lv_volumes_ml
from heartmodel.imageio import read_image, write_image
from heartmodel.stage import run_stage


def main(ctx):
    frames = list(snakemake.params.frames)
    cleaned = {frame: read_image(path) for frame, path in zip(frames, snakemake.input.cleaned)}
    record = choose_reference(lv_volumes_ml(cleaned), snakemake.params.configured)
    ctx.logger.info("reference frame %s (%s)", record["frame"], record["how"])
    write_image(cleaned[record["frame"]], snakemake.output.mask)
    write_json(snakemake.output.record, record)


run_stage(snakemake, "reference_frame", main)  # noqa: F821
