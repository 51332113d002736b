"""results/cohort_summary.csv and the self-contained results/report.html for the whole cohort."""

from pathlib import Path

from heartmodel.qc.params import QCParams
from heartmodel.qc.summary import write_cohort_summary
from heartmodel.stage import run_stage


def main(ctx):
    results = Path(snakemake.output.csv).parent              # results/cohort_summary.csv
    rows = write_cohort_summary(results, snakemake.params.cases, snakemake.params.problems,
                                snakemake.output.csv, snakemake.output.html, logs_dir=snakemake.params.logs,
                                params=QCParams.from_config(snakemake.params.qc),
                                out_evaluation=getattr(snakemake.output, "evaluation", None))
    ctx.logger.info("%d case(s): %s", len(rows), ", ".join(f"{r['case']} {r['status']}" for r in rows))


run_stage(snakemake, "cohort_summary", main)  # noqa: F821
