"""Cleanup of one frame's label map: LV/LA/Ao, largest components, morphology, isotropic grid."""

from heartmodel.geometry.cleanup import CleanupParams, cleanup_label_map
from heartmodel.imageio import read_image, write_image
from heartmodel.stage import run_stage


def main(ctx):
    params = CleanupParams.from_config(snakemake.params.cleanup)
    labels = read_image(snakemake.input.labels)
    cleaned = cleanup_label_map(labels, params, log=ctx.logger.info)
    write_image(cleaned, snakemake.output.cleaned)


run_stage(snakemake, "cleanup", main)  # noqa: F821
