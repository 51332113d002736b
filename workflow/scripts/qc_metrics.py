"""QC metrics of one case -> results/{case}/qc/metrics.json."""

import _srcpath  # noqa: F401  (makes src/ importable)

from heartmodel.qc.metrics import write_case_metrics
from heartmodel.qc.params import QCParams
from heartmodel.stage import run_stage


def main(ctx):
    params = QCParams.from_config(snakemake.params.qc)
    metrics = write_case_metrics(snakemake.params.results, ctx.case, snakemake.output.metrics,
                                 snakemake.params.logs, params)
    for flag in metrics["flags"]:
        ctx.logger.info("flag: %s", flag)


run_stage(snakemake, "qc_metrics", main)  # noqa: F821
