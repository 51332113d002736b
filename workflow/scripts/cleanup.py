"""Cleanup of one frame's label map: heart check, LV/LA/Ao, largest components, morphology, isotropic
grid; an aortic root the segmentation lost is recovered from the frame's image (and said so)."""

from heartmodel.atomic import write_json
from heartmodel.geometry.cleanup import CleanupParams, cleanup_with_record
from heartmodel.imageio import read_image, write_image
from heartmodel.stage import run_stage


def main(ctx):
    params = CleanupParams.from_config(snakemake.params.cleanup)
    labels = read_image(snakemake.input.labels)
    image = read_image(snakemake.input.image)
    cleaned, record = cleanup_with_record(labels, params, log=ctx.logger.info, image=image, warn=ctx.warn)
    heart = record["heart"]
    ctx.logger.info("heart check: LV blood pool %.1f mL, %.1f mm across, elongation %.2f", heart["lv_ml"],
                    heart["lv_diameter_mm"], heart["lv_elongation"])
    write_image(cleaned, snakemake.output.cleaned)
    write_json(snakemake.output.record, record)


run_stage(snakemake, "cleanup", main)  # noqa: F821
