"""A frame's predicted labels from its networks' probabilities blended with its neighbours' in the cycle."""

from heartmodel.segmentation.infer import InferParams, fuse_files
from heartmodel.stage import run_stage


def main(ctx):
    params = InferParams.from_config(snakemake.params.segmentation)
    paths = list(snakemake.input.probabilities)
    labels = fuse_files(paths, snakemake.input.image, snakemake.output.labels, params)
    ctx.logger.info("probabilities blended with %d neighbouring frame(s), weight %.3g each; labels on the "
                    "frame grid %s", len(paths) - 1, params.temporal_fusion, labels.GetSize())


run_stage(snakemake, "fuse_segmentation", main)  # noqa: F821
