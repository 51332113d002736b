"""Segment one frame with the three-view U-Net ensemble; labels on the frame's own grid."""

from heartmodel.segmentation.infer import InferParams, segment_files
from heartmodel.stage import run_stage


def main(ctx):
    params = InferParams.from_config(snakemake.params.segmentation)
    labels = segment_files(snakemake.input.network, snakemake.input.image, snakemake.output.labels,
                           params, threads=ctx.threads)
    ctx.logger.info("labels on the frame grid %s (weights: %s, views: %s)", labels.GetSize(),
                    params.weights_dir, ", ".join(params.views))


run_stage(snakemake, "segment", main)  # noqa: F821
