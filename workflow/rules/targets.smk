# What `snakemake` builds for each case.


def case_outputs(case):
    return [f"{RESULTS}/{case}/images/frame{frame}.nii.gz" for frame in CASES[case].frames]


def final_outputs(wildcards=None):
    return [path for case in CASES for path in case_outputs(case)]
