"""Stage 10: ready-to-run svMultiPhysics folder (mesh, motion files per face, XML per phase)."""

from pathlib import Path

import numpy as np

from heartmodel.stage import run_stage
from heartmodel.svfsi.simulation import SimulationParams, build_simulation


def main(ctx):
    inp = snakemake.input
    params = SimulationParams.from_config(snakemake.params.simulation)
    with np.load(inp.trajectory) as data:
        trajectory = {k: data[k] for k in data.files}
    description = build_simulation(snakemake.output.folder, Path(inp.mesh).parent, trajectory, params,
                                   ctx.case, template=inp.template,
                                   run_script_template=inp.run_script)
    ctx.logger.info("simulation: %d steps of %.3g s in %d segments (%s)", description["n_time_steps"],
                    description["time_step_s"], len(description["segments"]),
                    ", ".join(f"{s['phase']} {s['first_step']}-{s['last_step']}" for s in description["segments"]))


run_stage(snakemake, "simulation_input", main)  # noqa: F821
