# Quality control: pictures and metrics per case, evaluation against truth, the cohort report.
# Targets: QC_OUTPUTS[case] per case and QC_COHORT_OUTPUTS once (add them to the final targets).
from heartmodel.qc import targets as qc_targets

QC = config.get("qc", {})
QC_TRUTH_DIR = qc_targets.truth_dir_for(QC, config, DEMO_COHORT)
QC_TRUTH = {name: qc_targets.truth_labels(QC_TRUTH_DIR, name, c.frames) for name, c in CASES.items()}
QC_OUTPUTS = {name: qc_targets.qc_outputs(RESULTS, name, c.frames, bool(QC_TRUTH[name])) for name, c in CASES.items()}
QC_EVALUATION = f"{RESULTS}/evaluation.csv" if any(QC_TRUTH.values()) else ""
QC_COHORT_OUTPUTS = [f"{RESULTS}/cohort_summary.csv", f"{RESULTS}/report.html"] + (
    [QC_EVALUATION] if QC_EVALUATION else [])


rule qc_overlay:
    input:
        reference=f"{RESULTS}/{{case}}/reference.json",
        images=lambda wc: qc_targets.frame_paths(RESULTS, wc.case, CASES[wc.case].frames, "images/frame{frame}.nii.gz"),
        segmentation=lambda wc: qc_targets.frame_paths(
            RESULTS, wc.case, CASES[wc.case].frames, "segmentation/frame{frame}.nii.gz"
        ),
        cleanup=lambda wc: qc_targets.frame_paths(RESULTS, wc.case, CASES[wc.case].frames, "cleanup/frame{frame}.nii.gz"),
    output:
        png=f"{RESULTS}/{{case}}/qc/overlay.png",
    params:
        kind="overlay",
        qc=QC,
        logs=LOGS,
    log:
        case_log("qc_overlay"),
    threads: 1
    conda:
        "../envs/heartmodel.yaml"
    resources:
        mem_mb=lambda wc, attempt: 2000 * attempt,
        runtime=lambda wc, attempt: 10 * attempt,
    script:
        "../scripts/qc_figure.py"


rule qc_model_figure:
    input:
        surface=f"{RESULTS}/{{case}}/model/remeshed.vtp",
    output:
        png=f"{RESULTS}/{{case}}/qc/model.png",
    params:
        kind="model",
        qc=QC,
        logs=LOGS,
    log:
        case_log("qc_model_figure"),
    threads: 1
    conda:
        "../envs/heartmodel.yaml"
    resources:
        mem_mb=lambda wc, attempt: 2000 * attempt,
        runtime=lambda wc, attempt: 10 * attempt,
    script:
        "../scripts/qc_figure.py"


rule qc_tet_quality:
    input:
        mesh=f"{RESULTS}/{{case}}/mesh-complete/mesh-complete.mesh.vtu",
        motion=lambda wc: qc_targets.motion_inputs(RESULTS, wc.case, CASES[wc.case].frames),
    output:
        png=f"{RESULTS}/{{case}}/qc/tet_quality.png",
    params:
        kind="tet_quality",
        qc=QC,
        logs=LOGS,
    log:
        case_log("qc_tet_quality"),
    threads: 1
    conda:
        "../envs/heartmodel.yaml"
    resources:
        mem_mb=lambda wc, attempt: 4000 * attempt,
        runtime=lambda wc, attempt: 20 * attempt,
    script:
        "../scripts/qc_figure.py"


rule qc_volume_curve:
    input:
        motion=lambda wc: qc_targets.motion_inputs(RESULTS, wc.case, CASES[wc.case].frames),
    output:
        png=f"{RESULTS}/{{case}}/qc/volume_curve.png",
    params:
        kind="volume_curve",
        qc=QC,
        logs=LOGS,
        cycle_duration_s=lambda wc: CASES[wc.case].cycle_duration_s,
    log:
        case_log("qc_volume_curve"),
    threads: 1
    conda:
        "../envs/heartmodel.yaml"
    resources:
        mem_mb=lambda wc, attempt: 3000 * attempt,
        runtime=lambda wc, attempt: 10 * attempt,
    script:
        "../scripts/qc_figure.py"


rule qc_metrics:
    input:
        mesh=f"{RESULTS}/{{case}}/mesh-complete/mesh-complete.mesh.vtu",
        faces=expand(f"{RESULTS}/{{{{case}}}}/mesh-complete/mesh-surfaces/{{face}}.vtp", face=("wall", "mitral", "aortic")),
        surface=f"{RESULTS}/{{case}}/model/remeshed.vtp",
        record=f"{RESULTS}/{{case}}/qc/mesh.json",
        reference=f"{RESULTS}/{{case}}/reference.json",
        motion=lambda wc: qc_targets.motion_inputs(RESULTS, wc.case, CASES[wc.case].frames),
        simulation=lambda wc: qc_targets.simulation_inputs(RESULTS, wc.case, CASES[wc.case].frames),
    output:
        metrics=f"{RESULTS}/{{case}}/qc/metrics.json",
    params:
        qc=QC,
        logs=LOGS,
    log:
        case_log("qc_metrics"),
    benchmark:
        f"{RESULTS}/{{case}}/benchmarks/qc_metrics.tsv"
    threads: 1
    conda:
        "../envs/heartmodel.yaml"
    resources:
        mem_mb=lambda wc, attempt: 4000 * attempt,
        runtime=lambda wc, attempt: 20 * attempt,
    script:
        "../scripts/qc_metrics.py"


rule qc_evaluate:
    input:
        truth=lambda wc: QC_TRUTH[wc.case],
        segmentation=lambda wc: qc_targets.frame_paths(
            RESULTS, wc.case, CASES[wc.case].frames, "segmentation/frame{frame}.nii.gz"
        ),
        mesh=f"{RESULTS}/{{case}}/mesh-complete/mesh-complete.mesh.vtu",
        reference=f"{RESULTS}/{{case}}/reference.json",
        motion=lambda wc: qc_targets.motion_inputs(RESULTS, wc.case, CASES[wc.case].frames),
    output:
        overlap=f"{RESULTS}/{{case}}/qc/evaluation.csv",
        volumes=f"{RESULTS}/{{case}}/qc/evaluation_volumes.csv",
        summary=f"{RESULTS}/{{case}}/qc/evaluation.json",
    params:
        qc=QC,
        logs=LOGS,
        truth=lambda wc: f"{QC_TRUTH_DIR}/{wc.case}",
    log:
        case_log("qc_evaluate"),
    benchmark:
        f"{RESULTS}/{{case}}/benchmarks/qc_evaluate.tsv"
    threads: 1
    conda:
        "../envs/heartmodel.yaml"
    resources:
        mem_mb=lambda wc, attempt: 4000 * attempt,
        runtime=lambda wc, attempt: 30 * attempt,
    script:
        "../scripts/qc_evaluate.py"


rule cohort_summary:
    input:
        [path for outputs in QC_OUTPUTS.values() for path in outputs],
    output:
        csv=f"{RESULTS}/cohort_summary.csv",
        html=f"{RESULTS}/report.html",
        **({"evaluation": QC_EVALUATION} if QC_EVALUATION else {}),
    params:
        qc=QC,
        logs=LOGS,
        cases={name: {"modality": c.modality, "frames": c.frames} for name, c in CASES.items()},
        problems=[{"case": p.case, "path": p.path, "message": p.message} for p in COHORT_PROBLEMS],
    log:
        f"{LOGS}/cohort_summary.log",
    threads: 1
    localrule: True
    conda:
        "../envs/heartmodel.yaml"
    resources:
        mem_mb=lambda wc, attempt: 2000 * attempt,
        runtime=lambda wc, attempt: 10 * attempt,
    script:
        "../scripts/cohort_summary.py"
