# heartmodel: cardiac CT/MR images -> simulation-ready left-ventricle models.
# Run `snakemake --cores 2` (see README.md); configuration in config/config.yaml.
import re

from snakemake.utils import min_version, validate

min_version("9.0")


configfile: "config/config.yaml"


validate(config, "config/config.schema.yaml")


include: "workflow/rules/common.smk"
include: "workflow/rules/preprocess.smk"
include: "workflow/rules/segmentation.smk"
include: "workflow/rules/geometry.smk"
include: "workflow/rules/motion.smk"
include: "workflow/rules/qc.smk"
include: "workflow/rules/targets.smk"


rule all:
    input:
        final_outputs,
    default_target: True


onsuccess:
    write_qc_summary()


onerror:
    write_qc_summary()
