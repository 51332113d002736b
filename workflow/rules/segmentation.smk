# Stage 2: segmentation — predicted by the three-view U-Net ensemble, or imported from a label map.
#
# Both paths write their own file; `select_segmentation` copies the one that applies to the
# case (label maps given -> imported, else predicted) to segmentation/frame{frame}.nii.gz, the
# path the later stages read. Training (`train_segmentation`) is not part of the default target.
# With `segmentation.temporal_fusion` > 0, `segment` also keeps the networks' probabilities and,
# for a time series, `fuse_segmentation` makes each frame's labels of its own and its neighbours'
# in the cycle (segmentation/fused/), which `select_segmentation` then takes.

SEG = config["segmentation"]
SEG_VIEWS = SEG["views"]
FUSION = float(SEG["temporal_fusion"])
PROBABILITIES = f"{RESULTS}/{{case}}/segmentation/probabilities/frame{{frame}}.npz"


rule segment:
    input:
        network=f"{RESULTS}/{{case}}/network/frame{{frame}}.nii.gz",
        image=f"{RESULTS}/{{case}}/images/frame{{frame}}.nii.gz",
        weights=expand(f"{SEG['weights_dir']}/unet_{{view}}.pt", view=SEG_VIEWS),
    output:
        labels=f"{RESULTS}/{{case}}/segmentation/predicted/frame{{frame}}.nii.gz",
        **({"probabilities": temp(PROBABILITIES)} if FUSION else {}),
    params:
        segmentation={k: v for k, v in SEG.items() if k not in ("import", "training")},
        modality=lambda wc: CASES[wc.case].modality,
        preprocess=config["preprocess"],
    log:
        case_log("segment_frame{frame}"),
    benchmark:
        f"{RESULTS}/{{case}}/benchmarks/segment_frame{{frame}}.tsv"
    threads: SEG["threads"]
    group:
        "frame_prep"
    conda:
        "../envs/heartmodel.yaml"
    resources:
        mem_mb=lambda wc, attempt: 4000 * attempt,
        runtime=lambda wc, attempt: 15 * attempt,
    script:
        "../scripts/segment.py"


if FUSION:

    rule fuse_segmentation:
        input:
            probabilities=lambda wc: fusion_inputs(wc, PROBABILITIES),
            image=f"{RESULTS}/{{case}}/images/frame{{frame}}.nii.gz",
        output:
            labels=f"{RESULTS}/{{case}}/segmentation/fused/frame{{frame}}.nii.gz",
        params:
            segmentation={k: v for k, v in SEG.items() if k not in ("import", "training")},
        log:
            case_log("fuse_segmentation_frame{frame}"),
        benchmark:
            f"{RESULTS}/{{case}}/benchmarks/fuse_segmentation_frame{{frame}}.tsv"
        threads: 1
        conda:
            "../envs/heartmodel.yaml"
        resources:
            mem_mb=lambda wc, attempt: 3000 * attempt,
            runtime=lambda wc, attempt: 10 * attempt,
        script:
            "../scripts/fuse_segmentation.py"


rule import_labels:
    input:
        label=lambda wc: label_source(wc).path,
        image=f"{RESULTS}/{{case}}/images/frame{{frame}}.nii.gz",
    output:
        labels=f"{RESULTS}/{{case}}/segmentation/imported/frame{{frame}}.nii.gz",
    params:
        index=lambda wc: label_source(wc).index,
        label_import=SEG["import"],
    log:
        case_log("import_labels_frame{frame}"),
    benchmark:
        f"{RESULTS}/{{case}}/benchmarks/import_labels_frame{{frame}}.tsv"
    threads: 1
    conda:
        "../envs/heartmodel.yaml"
    resources:
        mem_mb=lambda wc, attempt: 3000 * attempt,
        runtime=lambda wc, attempt: 10 * attempt,
    script:
        "../scripts/import_labels.py"


rule select_segmentation:
    input:
        lambda wc: f"{RESULTS}/{wc.case}/segmentation/{segmentation_source(wc.case, FUSION)}/frame{wc.frame}.nii.gz",
    output:
        f"{RESULTS}/{{case}}/segmentation/frame{{frame}}.nii.gz",
    log:
        case_log("select_segmentation_frame{frame}"),
    threads: 1
    resources:
        mem_mb=200,
        runtime=lambda wc, attempt: 2 * attempt,
    localrule: True
    conda:
        "../envs/heartmodel.yaml"
    shell:
        "cp {input} {output} 2> {log}"


rule train_segmentation:
    input:
        label_dirs=SEG["training"]["label_dirs"],
    output:
        weights=expand(f"{SEG['training']['out']}/unet_{{view}}.pt", view=SEG_VIEWS),
        log_table=f"{SEG['training']['out']}/training_log.tsv",
    params:
        training=SEG["training"],
        views=SEG_VIEWS,
    log:
        f"{LOGS}/_training/train_segmentation.log",
    threads: 2
    conda:
        "../envs/heartmodel.yaml"
    resources:
        mem_mb=lambda wc, attempt: 8000 * attempt,
        runtime=lambda wc, attempt: 240 * attempt,
    script:
        "../scripts/train_segmentation.py"
