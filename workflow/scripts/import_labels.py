"""Import a given label map: label table -> MM-WHS values, resampled onto the frame's grid."""

import numpy as np
import SimpleITK as sitk

from heartmodel import labels as L
from heartmodel.imageio import write_image
from heartmodel.segmentation.labelmap_import import ImportParams, import_label_map, read_label_map
from heartmodel.stage import run_stage


def main(ctx):
    params = ImportParams.from_config(snakemake.params.label_import)
    label = read_label_map(snakemake.input.label, snakemake.params.index)
    frame = sitk.ReadImage(snakemake.input.image)
    labels = import_label_map(label, frame, params)
    present = set(np.unique(sitk.GetArrayViewFromImage(labels)).tolist())
    ctx.logger.info("imported %s: structures %s", snakemake.input.label,
                    ", ".join(L.LABEL_NAMES[v] for v in sorted(present) if v))
    write_image(labels, snakemake.output.labels)


run_stage(snakemake, "import_labels", main)  # noqa: F821
