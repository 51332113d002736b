# What `snakemake` builds for each case, and the cohort summary written after every run.
from heartmodel.qc.params import QCParams


def case_outputs(case):
    """Static model + QC for every case (and how its modality was chosen); motion and solver
    input for time series."""
    outputs = [
        f"{RESULTS}/{case}/modality.json",
        f"{RESULTS}/{case}/mesh-complete/mesh-complete.mesh.vtu",
        f"{RESULTS}/{case}/qc/mesh.json",
    ]
    if is_time_series(case):
        outputs.append(f"{RESULTS}/{case}/simulation")
    return outputs + QC_OUTPUTS[case]


def final_outputs(wildcards=None):
    return [path for case in CASES for path in case_outputs(case)] + QC_COHORT_OUTPUTS


def write_qc_summary():
    """Runs after every run (success or failure), so failed cases are listed too."""
    # Imported here, not above: it pulls in VTK (~1 s), and every cluster job parses this file.
    from heartmodel.qc.summary import write_cohort_summary

    try:
        write_cohort_summary(RESULTS, CASES, COHORT_PROBLEMS, f"{RESULTS}/cohort_summary.csv",
                             f"{RESULTS}/report.html", logs_dir=LOGS,
                             params=QCParams.from_config(config.get("qc")),
                             out_evaluation=QC_EVALUATION or None)
    except Exception as exc:  # the summary must never hide the run's own error
        print(f"WARNING: cohort summary not written: {exc}", file=sys.stderr)
