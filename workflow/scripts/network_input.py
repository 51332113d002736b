"""Normalise a frame's intensities and resample it onto the isotropic network grid."""

import SimpleITK as sitk

from heartmodel.imageio import write_image
from heartmodel.preprocess import PreprocessParams, network_input
from heartmodel.stage import run_stage


def main(ctx):
    params = PreprocessParams.from_config(snakemake.params.preprocess)
    frame = sitk.ReadImage(snakemake.input.image)
    volume = network_input(frame, snakemake.params.modality, params)
    ctx.logger.info("%s normalised onto %s grid, spacing %.3f mm", snakemake.params.modality,
                    volume.GetSize(), volume.GetSpacing()[0])
    write_image(volume, snakemake.output.network)


run_stage(snakemake, "network_input", main)  # noqa: F821
