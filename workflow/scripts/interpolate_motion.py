"""Stage 9: periodic interpolation over the cycle, checks of every state, LV volume curve and EF."""

import json

import numpy as np

from heartmodel.imageio import read_image
from heartmodel.motion import cycle
from heartmodel.motion.interpolate import InterpolationParams
from heartmodel.motion.model import load_mesh_model, read_points
from heartmodel.motion.propagate import PropagationParams
from heartmodel.motion.volume import lv_tets, mask_lv_volume_ml
from heartmodel.stage import run_stage


def main(ctx):
    inp, out = snakemake.input, snakemake.output
    params = InterpolationParams.from_config(snakemake.params.interpolation)
    propagation = PropagationParams.from_config(snakemake.params.registration.get("propagation"))
    frames = list(snakemake.params.frames)
    reference = json.loads(open(inp.reference).read())["frame"]
    model = load_mesh_model(inp.mesh, {"wall": inp.wall, "mitral": inp.mitral, "aortic": inp.aortic})
    frame_points = [read_points(p, model) for p in inp.frames]
    offset = float(np.linalg.norm(frame_points[frames.index(reference)] - model.points, axis=1).max())
    if offset > 0.01:
        ctx.warn(f"reference-frame mesh differs from mesh-complete by {offset:.3f} mm (caps not planar?): "
                 f"the motion files start with this displacement")
    lv_mask = lv_tets(model, read_image(inp.reference_mask))
    mask_lv = {f: mask_lv_volume_ml(read_image(p)) for f, p in zip(frames, inp.masks)}
    motion = cycle.interpolate_cycle(model, frame_points, frames, reference,
                                     float(snakemake.params.cycle_duration_s), lv_mask, params, propagation)
    if motion.repaired_states:
        ctx.warn(f"{len(motion.repaired_states)} interpolated states had collapsed tets and were repaired")
    cycle.write_volume_csv(out.csv, motion, mask_lv)
    cycle.write_ef_csv(out.ef, motion, mask_lv)
    cycle.write_volume_plot(out.png, motion, ctx.case, mask_lv)
    cycle.write_trajectory(out.trajectory, motion, model)
    cycle.write_pvd(out.pvd, out.states, motion, model, dict(zip(frames, inp.frames)))
    summary = cycle.write_summary(out.summary, motion, {"reference_offset_mm": offset,
                                                         "lv_tets": int(lv_mask.sum())}, mask_lv)
    ctx.logger.info("summary: %s", summary)


run_stage(snakemake, "interpolate_motion", main)  # noqa: F821
