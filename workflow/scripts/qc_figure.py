"""One QC picture of a case (which one: params.kind): overlay, model, volume curve, tet quality."""

from pathlib import Path

from heartmodel.qc import figures
from heartmodel.qc.metrics import case_metrics, motion_metrics
from heartmodel.qc.params import QCParams
from heartmodel.qc.sources import CasePaths, read_volume_curve, reference_frame
from heartmodel.stage import run_stage


def main(ctx):
    params = QCParams.from_config(snakemake.params.qc)
    kind, out = snakemake.params.kind, snakemake.output.png
    results = Path(out).parents[2]                 # results/{case}/qc/<figure>.png
    paths = CasePaths(results, ctx.case)
    if kind == "overlay":
        frame = reference_frame(paths) or paths.frames()[0]
        figures.overlay_figure(paths.image(frame), paths.segmentation(frame), paths.cleanup(frame), out, params,
                               title=f"{ctx.case}: frame {frame} (reference)")
    elif kind == "model":
        used = figures.model_figure(snakemake.input.surface, out, params, title=f"{ctx.case}: model faces")
        ctx.logger.info("model rendered with %s", used)
    elif kind == "volume_curve":
        metrics = case_metrics(results, ctx.case, snakemake.params.logs, params, light=True)
        metrics["model_volume_ml"] = {f: m["mesh_volume_ml"] for f, m in motion_metrics(paths).items()}
        figures.volume_curve_figure(metrics, out, params, snakemake.params.cycle_duration_s,
                                    curve=read_volume_curve(paths), title=ctx.case)
    elif kind == "tet_quality":
        figures.tet_quality_figure(snakemake.input.mesh, out, params, motion=motion_metrics(paths) or None,
                                   title=f"{ctx.case}: tet quality")
    else:
        raise ValueError(f"unknown QC figure kind '{kind}'")


run_stage(snakemake, f"qc_{snakemake.params.kind}", main)  # noqa: F821
