"""Train the three view networks (phantoms + optional label-map folders); resumable."""

import json

from heartmodel.segmentation.train import main as train_main
from heartmodel.stage import run_stage

DATA_KEYS = ("out", "cache", "phantom_cases", "phantom_seed", "phantom_frames", "val_cases", "val_seed",
             "label_dirs", "label_table", "label_exclude", "label_variants", "val_label_variants", "init_weights")


def main(ctx):
    section = dict(snakemake.params.training)
    argv = ["--out", section["out"], "--cache", section["cache"],
            "--phantom-cases", str(section["phantom_cases"]), "--phantom-seed", str(section["phantom_seed"]),
            "--phantom-frames", str(section["phantom_frames"]), "--val-cases", str(section["val_cases"]),
            "--val-seed", str(section["val_seed"]), "--label-table", str(section["label_table"]),
            "--views", ",".join(snakemake.params.views)]
    for folder in section["label_dirs"]:
        argv += ["--label-dir", folder]
    for pattern in section["label_exclude"]:
        argv += ["--label-exclude", pattern]
    argv += ["--label-variants", str(section["label_variants"]),
             "--val-label-variants", str(section["val_label_variants"])]
    if section["init_weights"]:
        argv += ["--init-weights", section["init_weights"]]
    for key, value in section.items():
        if key not in DATA_KEYS:
            argv += ["--set", f"{key}={json.dumps(value)}"]
    ctx.logger.info("python -m heartmodel.segmentation.train %s", " ".join(argv))
    train_main(argv, configure_logging=False)


run_stage(snakemake, "train_segmentation", main)  # noqa: F821
