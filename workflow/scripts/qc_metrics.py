"""QC metrics of one case -> results/{case}/qc/metrics.json."""

from pathlib import Path

from heartmodel.qc.metrics import write_case_metrics
from heartmodel.qc.params import QCParams
from heartmodel.stage import run_stage


def main(ctx):
    params = QCParams.from_config(snakemake.params.qc)
    results = Path(snakemake.output.metrics).parents[2]      # results/{case}/qc/metrics.json
    metrics = write_case_metrics(results, ctx.case, snakemake.output.metrics, snakemake.params.logs, params)
    for flag in metrics["flags"]:
        ctx.logger.info("flag: %s", flag)


run_stage(snakemake, "qc_metrics", main)  # noqa: F821
