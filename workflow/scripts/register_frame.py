"""Stage 8a: displacement field from the reference frame to one frame (identity for the reference)."""

import json

from vtk.util.numpy_support import vtk_to_numpy

from heartmodel.atomic import write_json
from heartmodel.imageio import read_image, write_image
from heartmodel.motion.registration import RegistrationParams, identity_field, register_frame
from heartmodel.stage import run_stage
from heartmodel.vtkio import read_mesh


def main(ctx):
    params = RegistrationParams.from_config(snakemake.params.registration)
    reference = json.loads(open(snakemake.input.reference).read())["frame"]
    reference_labels = read_image(snakemake.input.reference_mask)
    if ctx.frame == reference:
        field, info = identity_field(reference_labels, params.crop_margin_mm), {"identity": True}
        ctx.logger.info("frame %s is the reference frame: identity", ctx.frame)
    else:
        frame_labels = read_image(snakemake.input.frame_mask)
        # the trimmed model's points: the bounding box of the mesh built from it (crop region)
        model_points = vtk_to_numpy(read_mesh(snakemake.input.model).GetPoints().GetData())
        images = dict(zip(snakemake.params.frames, snakemake.input.images))
        scans = (read_image(images[reference]), read_image(images[ctx.frame])) if images else None
        if params.source == "image":
            result = register_frame(*scans, params, crop_masks=[reference_labels, frame_labels],
                                    crop_points=model_points)
        else:
            result = register_frame(reference_labels, frame_labels, params, crop_points=model_points, images=scans)
        field, info = result.field, result.info
        ctx.logger.info("registered frame %s to reference %s: %s", ctx.frame, reference, info)
        if info["min_jacobian"] <= 0:
            ctx.warn(f"registration field folds (min Jacobian {info['min_jacobian']:.3f}); "
                     f"the mesh is repaired or rejected by propagation")
    info["reference_frame"] = reference
    write_image(field, snakemake.output.field)
    write_json(snakemake.output.info, info)


run_stage(snakemake, "register_frame", main)  # noqa: F821
