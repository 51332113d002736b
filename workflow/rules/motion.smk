# Stages 8-10 (time series only): registration, mesh motion, time interpolation, solver input.
# Single-frame cases stop at the static model: targets request `results/{case}/simulation`
# only when is_time_series(case). The registration images are inputs only when registration uses
# them (registration.source: image or segmentation+image); the reference frame is known at run
# time, so all frames are listed.


rule register_frames:
    # one job per case: elastix's ITK modules load once (~12 s), not once per frame
    input:
        reference=f"{RESULTS}/{{case}}/reference.json",
        reference_mask=f"{RESULTS}/{{case}}/model/reference_mask.nii.gz",
        frame_masks=lambda wc: [f"{RESULTS}/{wc.case}/cleanup/frame{f}.nii.gz" for f in case_frames(wc)],
        # the field is needed around the model only: the trimmed model has the mesh's extent and
        # lies upstream of remesh/tetmesh, so their settings do not re-register the frames
        model=f"{RESULTS}/{{case}}/model/trimmed.vtp",
        images=lambda wc: [f"{RESULTS}/{wc.case}/images/frame{f}.nii.gz" for f in case_frames(wc)]
        if config["registration"].get("source", "segmentation") != "segmentation" else [],
    output:
        # frameNN.nii.gz (displacement field) and frameNN.json (diagnostics) for every frame
        folder=directory(f"{RESULTS}/{{case}}/registration"),
    params:
        registration=config["registration"],
        frames=case_frames,
    log:
        case_log("register_frames"),
    benchmark:
        f"{RESULTS}/{{case}}/benchmarks/register_frames.tsv"
    threads: config["registration"]["threads"]
    conda:
        "../envs/heartmodel.yaml"
    resources:
        mem_mb=lambda wc, attempt: 3000 * attempt,
        runtime=lambda wc, attempt: (10 + len(case_frames(wc))) * attempt,
    script:
        "../scripts/register_frames.py"


rule propagate_frame:
    input:
        registration=rules.register_frames.output.folder,
        mesh=f"{RESULTS}/{{case}}/mesh-complete/mesh-complete.mesh.vtu",
        wall=f"{RESULTS}/{{case}}/mesh-complete/mesh-surfaces/wall.vtp",
        mitral=f"{RESULTS}/{{case}}/mesh-complete/mesh-surfaces/mitral.vtp",
        aortic=f"{RESULTS}/{{case}}/mesh-complete/mesh-surfaces/aortic.vtp",
    output:
        mesh=f"{RESULTS}/{{case}}/motion/frame{{frame}}.vtu",
        info=f"{RESULTS}/{{case}}/motion/frame{{frame}}.json",
    params:
        registration=config["registration"],
    log:
        case_log("propagate_frame{frame}"),
    benchmark:
        f"{RESULTS}/{{case}}/benchmarks/propagate_frame{{frame}}.tsv"
    threads: 1
    group:
        "motion_frame"
    conda:
        "../envs/heartmodel.yaml"
    resources:
        mem_mb=lambda wc, attempt: 2000 * attempt,
        runtime=lambda wc, attempt: 10 * attempt,
    script:
        "../scripts/propagate_frame.py"


rule interpolate_motion:
    input:
        frames=lambda wc: [f"{RESULTS}/{wc.case}/motion/frame{f}.vtu" for f in case_frames(wc)],
        masks=lambda wc: [f"{RESULTS}/{wc.case}/cleanup/frame{f}.nii.gz" for f in case_frames(wc)],
        reference=f"{RESULTS}/{{case}}/reference.json",
        reference_mask=f"{RESULTS}/{{case}}/model/reference_mask.nii.gz",
        mesh=f"{RESULTS}/{{case}}/mesh-complete/mesh-complete.mesh.vtu",
        wall=f"{RESULTS}/{{case}}/mesh-complete/mesh-surfaces/wall.vtp",
        mitral=f"{RESULTS}/{{case}}/mesh-complete/mesh-surfaces/mitral.vtp",
        aortic=f"{RESULTS}/{{case}}/mesh-complete/mesh-surfaces/aortic.vtp",
    output:
        csv=f"{RESULTS}/{{case}}/motion/volume_curve.csv",
        ef=f"{RESULTS}/{{case}}/motion/ejection_fraction.csv",
        png=f"{RESULTS}/{{case}}/motion/volume_curve.png",
        summary=f"{RESULTS}/{{case}}/motion/summary.json",
        trajectory=f"{RESULTS}/{{case}}/motion/trajectory.npz",
        pvd=f"{RESULTS}/{{case}}/motion/motion.pvd",
        states=directory(f"{RESULTS}/{{case}}/motion/states"),
    params:
        frames=case_frames,
        cycle_duration_s=lambda wc: CASES[wc.case].cycle_duration_s,
        interpolation=config["interpolation"],
        registration=config["registration"],
    log:
        case_log("interpolate_motion"),
    benchmark:
        f"{RESULTS}/{{case}}/benchmarks/interpolate_motion.tsv"
    threads: 1
    conda:
        "../envs/heartmodel.yaml"
    resources:
        mem_mb=lambda wc, attempt: 4000 * attempt,
        runtime=lambda wc, attempt: 20 * attempt,
    script:
        "../scripts/interpolate_motion.py"


rule simulation_input:
    input:
        trajectory=rules.interpolate_motion.output.trajectory,
        template="resources/templates/svMultiPhysics_lv_ale.xml",
        run_script="resources/templates/run_svmultiphysics.sh",
        exterior=f"{RESULTS}/{{case}}/mesh-complete/mesh-complete.exterior.vtp",
        walls=f"{RESULTS}/{{case}}/mesh-complete/walls_combined.vtp",
        mesh=f"{RESULTS}/{{case}}/mesh-complete/mesh-complete.mesh.vtu",
        wall=f"{RESULTS}/{{case}}/mesh-complete/mesh-surfaces/wall.vtp",
        mitral=f"{RESULTS}/{{case}}/mesh-complete/mesh-surfaces/mitral.vtp",
        aortic=f"{RESULTS}/{{case}}/mesh-complete/mesh-surfaces/aortic.vtp",
    output:
        folder=directory(f"{RESULTS}/{{case}}/simulation"),
    params:
        simulation=config["simulation"],
    log:
        case_log("simulation_input"),
    benchmark:
        f"{RESULTS}/{{case}}/benchmarks/simulation_input.tsv"
    threads: 1
    conda:
        "../envs/heartmodel.yaml"
    resources:
        mem_mb=lambda wc, attempt: 2000 * attempt,
        runtime=lambda wc, attempt: 20 * attempt,
    script:
        "../scripts/simulation_input.py"
