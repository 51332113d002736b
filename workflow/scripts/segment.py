"""Segment one frame with the three-view U-Net ensemble; labels on the frame's own grid."""

from heartmodel.preprocess import PreprocessParams, heart_cube_normaliser
from heartmodel.segmentation.infer import InferParams, segment_files
from heartmodel.stage import run_stage


def main(ctx):
    params = InferParams.from_config(snakemake.params.segmentation)
    # MR percentiles over the heart's cube (preprocess.mr_percentiles_over): the frame is read then
    renormalise = heart_cube_normaliser(snakemake.input.image, snakemake.params.modality,
                                        PreprocessParams.from_config(snakemake.params.preprocess))
    labels = segment_files(snakemake.input.network, snakemake.input.image, snakemake.output.labels,
                           params, threads=ctx.threads, renormalise=renormalise, modality=snakemake.params.modality,
                           probabilities_path=snakemake.output.get("probabilities"))
    ctx.logger.info("labels on the frame grid %s (weights: %s, views: %s)", labels.GetSize(),
                    params.weights_dir, ", ".join(params.views))


run_stage(snakemake, "segment", main)  # noqa: F821
