# heartmodel workflow configuration. Every key is documented in config/README.md
# and typed in config/config.schema.yaml. Override with `--config key=value` or
# `--configfile my.yaml`.

# --- cohort ------------------------------------------------------------------
cohort: resources/demo_cohort      # folder with one sub-folder per case
samples: ""                        # optional TSV sheet (case, modality, reference_frame, label_map, ...)
results: results                   # where results/{case}/... are written
default_modality: CT               # CT or MR, when neither the sheet nor DICOM says
label_pattern: "*label*"           # files in a case folder matching this are label maps (import)
cycle_duration_s: 1.0              # cardiac cycle length when the sheet/DICOM does not give it

# --- demo cohort (generated when `cohort` is the demo path and missing) --------
demo:
  seed: 2026
  truth_dir: resources/demo_truth

# --- preprocessing (stage 1) ---------------------------------------------------
preprocess:
  network_size: 256               # isotropic network grid, voxels per side
  network_spacing: max_extent     # max_extent | mean_extent: side = extent / network_size
  ct_clip_hu: [-750, 750]         # CT: clip, then divide by the larger magnitude
  mr_percentiles: [20, 99]        # MR: clip to these percentiles, rescale to [-1, 1]
  max_voxels: 1000000000          # refuse larger volumes
  spacing_range_mm: [0.05, 20.0]  # plausible voxel spacings

# --- segmentation (stage 2) ----------------------------------------------------
segmentation: {}

# --- geometry (stages 3-7) -----------------------------------------------------
cleanup: {}
surface: {}
trim: {}
remesh: {}
tetmesh: {}

# --- motion and solver input (stages 8-10) -------------------------------------
registration: {}
interpolation: {}
simulation: {}
