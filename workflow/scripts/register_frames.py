"""Stage 8a: displacement fields from the reference frame to every frame of the case (identity
for the reference), in one job: loading ITK's Python modules for elastix takes ~12 s, once per
case rather than once per frame."""

import json
import time
from pathlib import Path

from vtk.util.numpy_support import vtk_to_numpy

from heartmodel.atomic import write_json
from heartmodel.imageio import read_image, write_image
from heartmodel.motion.registration import RegistrationParams, identity_field, register_to_reference, warm_start_order
from heartmodel.stage import run_stage
from heartmodel.vtkio import read_mesh


def main(ctx):
    inp = snakemake.input
    params = RegistrationParams.from_config(snakemake.params.registration)
    frames = list(snakemake.params.frames)
    reference = json.loads(Path(inp.reference).read_text())["frame"]
    reference_labels = read_image(inp.reference_mask)
    # the trimmed model's points: the bounding box of the mesh built from it (crop region)
    model_points = vtk_to_numpy(read_mesh(inp.model).GetPoints().GetData())
    masks = dict(zip(frames, inp.frame_masks))
    images = dict(zip(frames, inp.images))
    reference_scan = read_image(images[reference]) if images else None
    folder = Path(snakemake.output.folder)
    folder.mkdir(parents=True, exist_ok=True)
    # a warm start needs each frame's neighbour nearer the reference registered first
    order = warm_start_order(frames, reference) if params.elastix_warm_start else [(f, None) for f in frames]
    fields = {}   # the warm start's: each frame's field starts its farther neighbour's
    for frame, neighbour in order:
        ctx.frame = frame   # a failure's message names this frame (the reference's too)
        start = time.perf_counter()
        if frame == reference:
            field, info = identity_field(reference_labels, params.crop_margin_mm), {"identity": True}
            ctx.logger.info("frame %s is the reference frame: identity", frame)
        else:
            scans = (reference_scan, read_image(images[frame])) if images else None
            result = register_to_reference(reference_labels, read_image(masks[frame]), params,
                                           crop_points=model_points, scans=scans, initial=fields.get(neighbour))
            field, info = result.field, result.info
            if params.elastix_warm_start:
                fields[frame] = result.field
                info["warm_start_from"] = neighbour if neighbour in fields else None
            ctx.logger.info("registered frame %s to reference %s in %.1f s: %s", frame, reference,
                            time.perf_counter() - start, info)
            if info["min_jacobian"] <= 0:
                ctx.warn(f"frame {frame}: registration field folds (min Jacobian {info['min_jacobian']:.3f}); "
                         f"the mesh is repaired or rejected by propagation")
            fallback = info.get("prealign_fallback")
            if fallback:
                first = ", ".join(f"{s} {d:.3f}" for s, d in fallback["label_dice_first"].items())
                again = ", ".join(f"{s} {d:.3f}" for s, d in fallback["label_dice_fallback"].items())
                ctx.warn(f"frame {frame}: the labels agreed only to Dice {first} after registration; registered again "
                         f"with pre-alignment {fallback['stages']} (registration.elastix_fallback_stages): {again}, "
                         + ("kept" if fallback["kept"] else "not better, the first field kept"))
            poor = {s: d for s, d in info.get("label_dice_after", {}).items() if d < params.min_label_dice}
            if poor:
                ctx.warn(f"frame {frame}: after registration the reference's labels agree with this frame's only to "
                         + ", ".join(f"Dice {d:.3f} ({s})" for s, d in poor.items())
                         + f" (registration.min_label_dice {params.min_label_dice:g}): that part of the model may "
                         "not follow this frame; check its segmentation")
        info["reference_frame"] = reference
        write_image(field, folder / f"frame{frame}.nii.gz")
        write_json(folder / f"frame{frame}.json", info)


run_stage(snakemake, "register_frames", main)  # noqa: F821
