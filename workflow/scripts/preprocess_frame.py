"""Read one frame (any supported format), validate it, write it as NIfTI in ITK physical space."""

from heartmodel.imageio import write_image
from heartmodel.preprocess import PreprocessParams, check_same_grid, load_frame, thick_slice_warning
from heartmodel.stage import run_stage


def main(ctx):
    params = PreprocessParams.from_config(snakemake.params.preprocess)
    source = snakemake.params.source
    image = load_frame(source, params)
    first = snakemake.params.first_source
    if first != source:
        check_same_grid(image, load_frame(first, params), f"frame {ctx.frame} ({source})")
    elif warning := thick_slice_warning(image, params):  # once per case: its frames share one grid
        ctx.logger.warning("%s", warning)
    ctx.logger.info("read %s: size %s, spacing %s mm", source, image.GetSize(),
                    tuple(round(s, 3) for s in image.GetSpacing()))
    write_image(image, snakemake.output.image)


run_stage(snakemake, "preprocess", main)  # noqa: F821
