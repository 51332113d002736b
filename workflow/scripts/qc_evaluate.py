"""Segmentation, model volume and EF of one case against its truth label maps."""

from pathlib import Path

from heartmodel.errors import StageError
from heartmodel.qc.evaluation import evaluate_case, format_table, write_case_evaluation
from heartmodel.qc.params import QCParams
from heartmodel.stage import run_stage


def main(ctx):
    params = QCParams.from_config(snakemake.params.qc)
    results = Path(snakemake.output.overlap).parents[2]      # results/{case}/qc/evaluation.csv
    evaluation = evaluate_case(results, ctx.case, snakemake.params.truth,
                               params.distance_percentile, snakemake.params.logs)
    if evaluation is None:
        raise StageError(f"no truth label maps in {snakemake.params.truth}")
    write_case_evaluation(evaluation, Path(snakemake.output.overlap).parent)
    ctx.logger.info("against truth:\n%s", format_table([evaluation]))


run_stage(snakemake, "qc_evaluate", main)  # noqa: F821
