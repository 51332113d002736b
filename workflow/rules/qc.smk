# Quality control: pictures and metrics per case, evaluation against truth, the cohort report.
# Targets: qc_outputs(case) per case and QC_COHORT_OUTPUTS once (add them to the final targets).
from pathlib import Path

QC = config.get("qc", {})
# truth label maps: qc.truth_dir, or the phantom's truth when running the demo cohort
QC_TRUTH_DIR = QC.get("truth_dir") or (config["demo"]["truth_dir"] if config["cohort"] == DEMO_COHORT else "")


def truth_labels(case):
    """The truth label maps of a case, one per frame that has one (empty: no evaluation)."""
    if not QC_TRUTH_DIR or case not in CASES:
        return []
    folder = Path(QC_TRUTH_DIR) / case / "labels"
    return [str(p) for f in CASES[case].frames if (p := folder / f"frame{f}.nii.gz").exists()]


def has_truth(case):
    return bool(truth_labels(case))


def qc_frames(case, pattern):
    return [f"{RESULTS}/{case}/{pattern.format(frame=f)}" for f in CASES[case].frames]


def qc_motion_inputs(wildcards):
    """The moved meshes and volume curve of a time series (nothing for a single frame)."""
    if not is_time_series(wildcards.case):
        return []
    return qc_frames(wildcards.case, "motion/frame{frame}.vtu") + [
        f"{RESULTS}/{wildcards.case}/motion/volume_curve.csv"]


def qc_outputs(case):
    outputs = [f"{RESULTS}/{case}/qc/{name}" for name in ("metrics.json", "overlay.png", "model.png", "tet_quality.png")]
    if is_time_series(case):
        outputs.append(f"{RESULTS}/{case}/qc/volume_curve.png")
    if has_truth(case):
        outputs.append(f"{RESULTS}/{case}/qc/evaluation.csv")
    return outputs


QC_EVALUATION = f"{RESULTS}/evaluation.csv" if any(has_truth(c) for c in CASES) else ""
QC_COHORT_OUTPUTS = [f"{RESULTS}/cohort_summary.csv", f"{RESULTS}/report.html"]


def qc_params(kind):
    return {"kind": kind, "qc": QC, "results": RESULTS, "logs": LOGS}


rule qc_overlay:
    input:
        reference=f"{RESULTS}/{{case}}/reference.json",
        images=lambda wc: qc_frames(wc.case, "images/frame{frame}.nii.gz"),
        segmentation=lambda wc: qc_frames(wc.case, "segmentation/frame{frame}.nii.gz"),
        cleanup=lambda wc: qc_frames(wc.case, "cleanup/frame{frame}.nii.gz"),
    output:
        png=f"{RESULTS}/{{case}}/qc/overlay.png",
    params:
        **qc_params("overlay"),
        frames=case_frames,
    log:
        case_log("qc_overlay"),
    threads: 1
    conda:
        "../envs/heartmodel.yaml"
    resources:
        mem_mb=2000,
        runtime=10,
    script:
        "../scripts/qc_figure.py"


rule qc_model_figure:
    input:
        surface=f"{RESULTS}/{{case}}/model/remeshed.vtp",
    output:
        png=f"{RESULTS}/{{case}}/qc/model.png",
    params:
        **qc_params("model"),
    log:
        case_log("qc_model_figure"),
    threads: 1
    conda:
        "../envs/heartmodel.yaml"
    resources:
        mem_mb=2000,
        runtime=10,
    script:
        "../scripts/qc_figure.py"


rule qc_tet_quality:
    input:
        mesh=f"{RESULTS}/{{case}}/mesh-complete/mesh-complete.mesh.vtu",
        motion=qc_motion_inputs,
    output:
        png=f"{RESULTS}/{{case}}/qc/tet_quality.png",
    params:
        **qc_params("tet_quality"),
    log:
        case_log("qc_tet_quality"),
    threads: 1
    conda:
        "../envs/heartmodel.yaml"
    resources:
        mem_mb=lambda wc, attempt: 4000 * attempt,
        runtime=20,
    script:
        "../scripts/qc_figure.py"


rule qc_volume_curve:
    input:
        motion=qc_motion_inputs,
    output:
        png=f"{RESULTS}/{{case}}/qc/volume_curve.png",
    params:
        **qc_params("volume_curve"),
        cycle_duration_s=lambda wc: CASES[wc.case].cycle_duration_s,
    log:
        case_log("qc_volume_curve"),
    threads: 1
    conda:
        "../envs/heartmodel.yaml"
    resources:
        mem_mb=lambda wc, attempt: 3000 * attempt,
        runtime=10,
    script:
        "../scripts/qc_figure.py"


rule qc_metrics:
    input:
        mesh=f"{RESULTS}/{{case}}/mesh-complete/mesh-complete.mesh.vtu",
        faces=expand(f"{RESULTS}/{{{{case}}}}/mesh-complete/mesh-surfaces/{{face}}.vtp", face=("wall", "mitral", "aortic")),
        surface=f"{RESULTS}/{{case}}/model/remeshed.vtp",
        record=f"{RESULTS}/{{case}}/qc/mesh.json",
        reference=f"{RESULTS}/{{case}}/reference.json",
        motion=qc_motion_inputs,
    output:
        metrics=f"{RESULTS}/{{case}}/qc/metrics.json",
    params:
        **qc_params("metrics"),
    log:
        case_log("qc_metrics"),
    benchmark:
        f"{RESULTS}/{{case}}/benchmarks/qc_metrics.tsv"
    threads: 1
    conda:
        "../envs/heartmodel.yaml"
    resources:
        mem_mb=lambda wc, attempt: 4000 * attempt,
        runtime=20,
    script:
        "../scripts/qc_metrics.py"


rule qc_evaluate:
    input:
        truth=lambda wc: truth_labels(wc.case),
        segmentation=lambda wc: qc_frames(wc.case, "segmentation/frame{frame}.nii.gz"),
        mesh=f"{RESULTS}/{{case}}/mesh-complete/mesh-complete.mesh.vtu",
        reference=f"{RESULTS}/{{case}}/reference.json",
        motion=qc_motion_inputs,
    output:
        overlap=f"{RESULTS}/{{case}}/qc/evaluation.csv",
        volumes=f"{RESULTS}/{{case}}/qc/evaluation_volumes.csv",
        summary=f"{RESULTS}/{{case}}/qc/evaluation.json",
    params:
        **qc_params("evaluate"),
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
        runtime=30,
    script:
        "../scripts/qc_evaluate.py"


rule cohort_summary:
    input:
        lambda wc: [path for case in CASES for path in qc_outputs(case)],
    output:
        csv=f"{RESULTS}/cohort_summary.csv",
        html=f"{RESULTS}/report.html",
    params:
        qc=QC,
        results=RESULTS,
        logs=LOGS,
        evaluation=QC_EVALUATION,
        cases={name: {"modality": c.modality, "frames": c.frames} for name, c in CASES.items()},
        problems=[{"case": p.case, "path": p.path, "message": p.message} for p in COHORT_PROBLEMS],
    log:
        f"{LOGS}/cohort_summary.log",
    threads: 1
    localrule: True
    conda:
        "../envs/heartmodel.yaml"
    resources:
        mem_mb=2000,
        runtime=10,
    script:
        "../scripts/cohort_summary.py"
