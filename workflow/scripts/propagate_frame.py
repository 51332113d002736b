"""Stage 8b: the reference tet mesh moved into one frame (caps planar, no collapsed tet)."""

from pathlib import Path

from heartmodel.atomic import write_json
from heartmodel.imageio import read_image
from heartmodel.motion.model import load_mesh_model, moved_grid
from heartmodel.motion.propagate import PropagationParams, propagate_mesh
from heartmodel.stage import run_stage
from heartmodel.vtkio import write_mesh


def main(ctx):
    inp = snakemake.input
    params = PropagationParams.from_config(snakemake.params.registration.get("propagation"))
    model = load_mesh_model(inp.mesh, {"wall": inp.wall, "mitral": inp.mitral, "aortic": inp.aortic})
    field = read_image(Path(inp.registration) / f"frame{ctx.frame}.nii.gz")
    result = propagate_mesh(model, field, params, what=f"frame {ctx.frame}")
    if result.info["collapsed_tets_initial"]:
        ctx.warn(f"{result.info['collapsed_tets_initial']} tets collapsed under the registration and "
                 f"were repaired (boundary correction {result.info['boundary_correction_mm']:.3f} mm)")
    if result.info["nodes_kept_inside_caps"]:
        ctx.warn(f"planarising the caps turned tets at a rim inside out; {result.info['nodes_kept_inside_caps']} "
                 "wall nodes near the caps were pushed back inside the cap planes")
    if result.info["cap_blend_rings_used"] > params.cap_blend_rings:
        ctx.warn(f"planarising the caps over {params.cap_blend_rings} node rings collapsed tets at a rim; "
                 f"the correction was faded over {result.info['cap_blend_rings_used']} rings")
    ctx.logger.info("frame %s: %s", ctx.frame, result.info)
    write_mesh(moved_grid(model, result.points), snakemake.output.mesh)
    write_json(snakemake.output.info, result.info)


run_stage(snakemake, "propagate_frame", main)  # noqa: F821
