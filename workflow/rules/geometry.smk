# Stages 3-7: cleaned masks, reference frame, surface, trimmed/capped model, remesh, tets, export.


rule cleanup:
    input:
        labels=f"{RESULTS}/{{case}}/segmentation/frame{{frame}}.nii.gz",
        image=f"{RESULTS}/{{case}}/images/frame{{frame}}.nii.gz",  # blood pool for a lost aortic root
    output:
        cleaned=f"{RESULTS}/{{case}}/cleanup/frame{{frame}}.nii.gz",
        record=f"{RESULTS}/{{case}}/cleanup/frame{{frame}}.json",
    params:
        cleanup=config["cleanup"],
    log:
        case_log("cleanup_frame{frame}"),
    benchmark:
        f"{RESULTS}/{{case}}/benchmarks/cleanup_frame{{frame}}.tsv"
    threads: 1
    conda:
        "../envs/heartmodel.yaml"
    resources:
        mem_mb=lambda wc, attempt: 4000 * attempt,
        runtime=lambda wc, attempt: 10 * attempt,
    script:
        "../scripts/cleanup.py"


rule reference_frame:
    input:
        cleaned=lambda wc: [f"{RESULTS}/{wc.case}/cleanup/frame{f}.nii.gz" for f in case_frames(wc)],
    output:
        record=f"{RESULTS}/{{case}}/reference.json",
        mask=f"{RESULTS}/{{case}}/model/reference_mask.nii.gz",
    params:
        frames=case_frames,
        configured=lambda wc: CASES[wc.case].reference_frame,
    log:
        case_log("reference_frame"),
    threads: 1
    conda:
        "../envs/heartmodel.yaml"
    resources:
        mem_mb=lambda wc, attempt: 2000 * attempt,
        runtime=lambda wc, attempt: 5 * attempt,
    script:
        "../scripts/reference_frame.py"


rule surface:
    input:
        mask=rules.reference_frame.output.mask,
    output:
        surface=f"{RESULTS}/{{case}}/model/surface.vtp",
    params:
        surface=config["surface"],
    log:
        case_log("surface"),
    benchmark:
        f"{RESULTS}/{{case}}/benchmarks/surface.tsv"
    threads: 1
    group:
        "model"
    conda:
        "../envs/heartmodel.yaml"
    resources:
        mem_mb=lambda wc, attempt: 2000 * attempt,
        runtime=lambda wc, attempt: 5 * attempt,
    script:
        "../scripts/surface.py"


rule trim:
    input:
        surface=rules.surface.output.surface,
        mask=rules.reference_frame.output.mask,
    output:
        trimmed=f"{RESULTS}/{{case}}/model/trimmed.vtp",
        record=f"{RESULTS}/{{case}}/model/trim.json",
    params:
        trim=config["trim"],
    log:
        case_log("trim"),
    benchmark:
        f"{RESULTS}/{{case}}/benchmarks/trim.tsv"
    threads: 1
    group:
        "model"
    conda:
        "../envs/heartmodel.yaml"
    resources:
        mem_mb=lambda wc, attempt: 2000 * attempt,
        runtime=lambda wc, attempt: 5 * attempt,
    script:
        "../scripts/trim.py"


rule remesh:
    input:
        trimmed=rules.trim.output.trimmed,
    output:
        remeshed=f"{RESULTS}/{{case}}/model/remeshed.vtp",
    params:
        remesh=config["remesh"],
    log:
        case_log("remesh"),
    benchmark:
        f"{RESULTS}/{{case}}/benchmarks/remesh.tsv"
    threads: 1
    group:
        "model"
    conda:
        "../envs/heartmodel.yaml"
    resources:
        mem_mb=lambda wc, attempt: 2000 * attempt,
        runtime=lambda wc, attempt: 10 * attempt,
    script:
        "../scripts/remesh.py"


rule tetmesh:
    input:
        remeshed=rules.remesh.output.remeshed,
    output:
        volume=f"{RESULTS}/{{case}}/model/volume.vtu",
        record=f"{RESULTS}/{{case}}/model/tetmesh.json",
    params:
        tetmesh=config["tetmesh"],
    log:
        case_log("tetmesh"),
    benchmark:
        f"{RESULTS}/{{case}}/benchmarks/tetmesh.tsv"
    threads: 1  # gmsh runs on one thread (reproducible mesh); only the pytetwild fallback uses more
    group:
        "model"
    conda:
        "../envs/heartmodel.yaml"
    resources:
        mem_mb=lambda wc, attempt: 4000 * attempt,
        runtime=lambda wc, attempt: 30 * attempt,
    script:
        "../scripts/tetmesh.py"


rule export_mesh:
    input:
        volume=rules.tetmesh.output.volume,
    output:
        volume=f"{RESULTS}/{{case}}/mesh-complete/mesh-complete.mesh.vtu",
        exterior=f"{RESULTS}/{{case}}/mesh-complete/mesh-complete.exterior.vtp",
        walls=f"{RESULTS}/{{case}}/mesh-complete/walls_combined.vtp",
        wall=f"{RESULTS}/{{case}}/mesh-complete/mesh-surfaces/wall.vtp",
        mitral=f"{RESULTS}/{{case}}/mesh-complete/mesh-surfaces/mitral.vtp",
        aortic=f"{RESULTS}/{{case}}/mesh-complete/mesh-surfaces/aortic.vtp",
    log:
        case_log("export_mesh"),
    benchmark:
        f"{RESULTS}/{{case}}/benchmarks/export_mesh.tsv"
    threads: 1
    group:
        "model"
    conda:
        "../envs/heartmodel.yaml"
    resources:
        mem_mb=lambda wc, attempt: 2000 * attempt,
        runtime=lambda wc, attempt: 5 * attempt,
    script:
        "../scripts/export_mesh.py"


rule mesh_quality:
    input:
        volume=rules.export_mesh.output.volume,
        faces=[
            rules.export_mesh.output.exterior,
            rules.export_mesh.output.wall,
            rules.export_mesh.output.mitral,
            rules.export_mesh.output.aortic,
        ],
        mask=rules.reference_frame.output.mask,
        trim=rules.trim.output.record,
        tetmesh=rules.tetmesh.output.record,
    output:
        record=f"{RESULTS}/{{case}}/qc/mesh.json",
    params:
        limits={
            "min_dihedral_deg": (config["tetmesh"] or {}).get("min_dihedral_deg", 5.0),
            "cap_planarity_mm": (config["tetmesh"] or {}).get("max_cap_planarity_mm", 0.01),
            "surface_to_label_mean_mm": (config["tetmesh"] or {}).get("max_surface_to_label_mean_mm", 0.7),
        },
    log:
        case_log("mesh_quality"),
    threads: 1
    group:
        "model"
    conda:
        "../envs/heartmodel.yaml"
    resources:
        mem_mb=lambda wc, attempt: 2000 * attempt,
        runtime=lambda wc, attempt: 5 * attempt,
    script:
        "../scripts/mesh_quality.py"
