# Stage 1: frames in physical space and the network input.


rule preprocess_frame:
    input:
        source=lambda wc: frame_source(wc).path,
    output:
        image=f"{RESULTS}/{{case}}/images/frame{{frame}}.nii.gz",
    params:
        source=frame_source,
        first_source=lambda wc: CASES[wc.case].images[0],
        preprocess=config["preprocess"],
    log:
        case_log("preprocess_frame{frame}"),
    benchmark:
        f"{RESULTS}/{{case}}/benchmarks/preprocess_frame{{frame}}.tsv"
    threads: 1
    group:
        "frame_prep"
    conda:
        "../envs/heartmodel.yaml"
    resources:
        mem_mb=lambda wc, attempt: 2000 * attempt,
        runtime=lambda wc, attempt: 10 * attempt,
    script:
        "../scripts/preprocess_frame.py"


rule network_input:
    input:
        image=rules.preprocess_frame.output.image,
    output:
        network=f"{RESULTS}/{{case}}/network/frame{{frame}}.nii.gz",
    params:
        modality=lambda wc: CASES[wc.case].modality,
        preprocess=config["preprocess"],
    log:
        case_log("network_input_frame{frame}"),
    benchmark:
        f"{RESULTS}/{{case}}/benchmarks/network_input_frame{{frame}}.tsv"
    threads: 1
    group:
        "frame_prep"
    conda:
        "../envs/heartmodel.yaml"
    resources:
        mem_mb=lambda wc, attempt: 3000 * attempt,
        runtime=lambda wc, attempt: 10 * attempt,
    script:
        "../scripts/network_input.py"


rule modality:
    output:
        record=f"{RESULTS}/{{case}}/modality.json",
    params:
        decision=lambda wc: {"modality": CASES[wc.case].modality, **CASES[wc.case].modality_decision},
    log:
        case_log("modality"),
    threads: 1
    localrule: True
    conda:
        "../envs/heartmodel.yaml"
    resources:
        mem_mb=lambda wc, attempt: 500 * attempt,
        runtime=lambda wc, attempt: 5 * attempt,
    script:
        "../scripts/modality.py"
