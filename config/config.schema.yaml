$schema: "https://json-schema.org/draft/2020-12/schema"
description: heartmodel workflow configuration (documented in config/README.md)
type: object
properties:
  cohort:
    type: string
    description: folder with one sub-folder per case
  samples:
    type: string
    description: optional TSV samples sheet; empty = auto-discovery
  results:
    type: string
  logs:
    type: string
    default: logs
  default_modality:
    type: string
    enum: [CT, MR]
  label_pattern:
    type: string
  cycle_duration_s:
    type: number
    exclusiveMinimum: 0
  demo:
    type: object
    properties:
      seed: {type: integer}
      truth_dir: {type: string}
    required: [seed, truth_dir]
  preprocess:
    type: object
    properties:
      network_size: {type: integer, minimum: 16, maximum: 1024}
      network_spacing: {type: string, enum: [max_extent, mean_extent]}
      ct_clip_hu:
        type: array
        items: {type: number}
        minItems: 2
        maxItems: 2
      mr_percentiles:
        type: array
        items: {type: number, minimum: 0, maximum: 100}
        minItems: 2
        maxItems: 2
      max_voxels: {type: integer, minimum: 1}
      spacing_range_mm:
        type: array
        items: {type: number, exclusiveMinimum: 0}
        minItems: 2
        maxItems: 2
    required: [network_size, network_spacing, ct_clip_hu, mr_percentiles]
    additionalProperties: false
  # --- sections owned by the stage areas (each typed below by its area) ---
  segmentation:
    type: object
  cleanup:
    type: object
  surface:
    type: object
  trim:
    type: object
  remesh:
    type: object
  tetmesh:
    type: object
  registration:
    type: object
  interpolation:
    type: object
  simulation:
    type: object
required: [cohort, results, default_modality, label_pattern, cycle_duration_s, demo, preprocess]
