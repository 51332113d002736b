"""Record how the case's modality was chosen at discovery (sheet, DICOM tag, config, or the
image's intensities) in results/{case}/modality.json and this rule's log."""

from heartmodel.atomic import write_json
from heartmodel.stage import run_stage


def main(ctx):
    record = dict(snakemake.params.decision)  # noqa: F821
    ctx.logger.info("modality %s, from %s: %s", record["modality"], record["source"], record["reason"])
    if record["source"] == "fallback" or (record.get("stats") or {}).get("unsigned_ct_like"):
        ctx.warn(f"modality {record['modality']} may be wrong: {record['reason']}; set it in the samples "
                 "sheet's modality column or default_modality")
    write_json(snakemake.output.record, record)  # noqa: F821


run_stage(snakemake, "modality", main)  # noqa: F821
