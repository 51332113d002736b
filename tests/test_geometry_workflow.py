"""The geometry rules run on their own, from an imported label map to qc/mesh.json."""

import json

import numpy as np
import SimpleITK as sitk
import yaml

from heartmodel.geometry.synthetic import synthetic_label_map
from heartmodel.labels import AO, LA, LV
from workflow_runner import ROOT, snakemake

SCALE = 0.6


def write_case(folder):
    labels, _ = synthetic_label_map(spacing=(1.2, 1.4, 2.0), rotation_deg=28.0, scale=SCALE)
    arr = sitk.GetArrayFromImage(labels)
    hu = np.where(np.isin(arr, (LV, LA, AO)), 350, np.where(arr > 0, 80, -900)).astype(np.int16)
    image = sitk.GetImageFromArray(hu)
    image.CopyInformation(labels)
    folder.mkdir(parents=True)
    sitk.WriteImage(image, str(folder / "image.nii.gz"))
    sitk.WriteImage(labels, str(folder / "image_label.nii.gz"))


def test_geometry_rules_from_label_map(tmp_path):
    cohort = tmp_path / "cohort"
    write_case(cohort / "syn")
    # the stage input as the segmentation area leaves it; only the geometry rules run
    segmentation = tmp_path / "results" / "syn" / "segmentation" / "frame00.nii.gz"
    segmentation.parent.mkdir(parents=True)
    sitk.WriteImage(sitk.ReadImage(str(cohort / "syn" / "image_label.nii.gz")), str(segmentation))
    image = tmp_path / "results" / "syn" / "images" / "frame00.nii.gz"  # and preprocess's frame (cleanup reads it)
    image.parent.mkdir(parents=True)
    sitk.WriteImage(sitk.Cast(sitk.ReadImage(str(cohort / "syn" / "image.nii.gz")), sitk.sitkFloat32), str(image))
    overrides = tmp_path / "small.yaml"  # a small, coarse model keeps the run short
    overrides.write_text(yaml.safe_dump({
        "trim": {"la_distance_mm": 22 * SCALE, "ao_distance_mm": 45 * SCALE},
        "remesh": {"edge_mm": 1.5},
        "tetmesh": {"edge_mm": 3.0, "pytetwild_epsilon": 0.003, "pytetwild_stop_energy": 30.0},
    }))
    target = str(tmp_path / "results" / "syn" / "qc" / "mesh.json")
    # an option after the --config values ends them; config files: the defaults, then the overrides
    rules = ["cleanup", "reference_frame", "surface", "trim", "remesh", "tetmesh", "export_mesh", "mesh_quality"]
    snakemake("--configfile", str(ROOT / "config" / "config.yaml"), str(overrides), "--allowed-rules", *rules,
              "--rerun-incomplete", target, tmp=tmp_path, config={"cohort": str(cohort)})
    results = tmp_path / "results" / "syn"
    record = json.loads((results / "qc" / "mesh.json").read_text(encoding="utf-8"))
    assert record["valid"], record["warnings"]
    assert record["tets"]["non_positive_tets"] == 0
    reference = json.loads((results / "reference.json").read_text(encoding="utf-8"))
    assert reference["frame"] == "00" and reference["lv_volume_ml"]["00"] > 10
    cleaned = sitk.ReadImage(str(results / "cleanup" / "frame00.nii.gz"))
    assert np.allclose(cleaned.GetSpacing(), 1.2)
    cleanup = json.loads((results / "cleanup" / "frame00.json").read_text(encoding="utf-8"))
    assert cleanup["root_recovery"] is None and cleanup["heart"]["lv_ml"] > 10  # the Ao touched the LV
    trim = json.loads((results / "model" / "trim.json").read_text(encoding="utf-8"))
    assert trim["cuts"]["mitral"]["distance_mm"] == 22 * SCALE
    for rel in ("mesh-complete.mesh.vtu", "mesh-complete.exterior.vtp", "walls_combined.vtp",
                "mesh-surfaces/wall.vtp", "mesh-surfaces/mitral.vtp", "mesh-surfaces/aortic.vtp"):
        assert (results / "mesh-complete" / rel).stat().st_size > 0
    for log in ("cleanup_frame00", "reference_frame", "surface", "trim", "remesh", "tetmesh", "export_mesh"):
        assert (tmp_path / "logs" / "syn" / f"{log}.log").exists(), log
