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
    enum: [auto, CT, MR]
    description: auto = from frame 00's intensities (modality_detection); CT/MR forces it
  modality_detection:
    type: object
    properties:
      air_hu: {type: number}
      air_fraction: {type: number, exclusiveMinimum: 0, maximum: 1}
      negative_hu: {type: number, maximum: 0}
      negative_relative: {type: number, minimum: 0}
      negative_fraction: {type: number, exclusiveMinimum: 0, maximum: 1}
      sample_voxels: {type: integer, minimum: 1000}
      fallback: {type: string, enum: [CT, MR]}
    additionalProperties: false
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
      frames: {type: integer, minimum: 1, maximum: 60}
      coarsen: {type: number, minimum: 0.25, maximum: 8}
    required: [seed, truth_dir]
  preprocess:
    type: object
    properties:
      network_size: {type: integer, minimum: 16, maximum: 1024}
      network_spacing: {type: string, enum: [max_extent, mean_extent]}
      outside_fov: {type: string, enum: [replicate, constant]}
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
      mr_percentiles_over: {type: string, enum: [image, heart_cube]}
      max_voxels: {type: integer, minimum: 1}
      spacing_range_mm:
        type: array
        items: {type: number, exclusiveMinimum: 0}
        minItems: 2
        maxItems: 2
      thick_slice_warning_mm: {type: number, exclusiveMinimum: 0}
    required: [network_size, network_spacing, ct_clip_hu, mr_percentiles]
    additionalProperties: false
  # --- sections owned by the stage areas (each typed below by its area) ---
  segmentation:
    type: object
    properties:
      weights_dir: {type: string}
      views:
        type: array
        items: {type: string, enum: [axial, coronal, sagittal]}
        minItems: 1
        uniqueItems: true
      threads: {type: integer, minimum: 1}
      batch_size: {type: integer, minimum: 1}
      input_size: {type: integer, minimum: 0}
      skip_empty_slices: {type: boolean}
      channels_last: {type: boolean}
      reslice_above_deg: {type: number, minimum: 0, maximum: 180}
      roi_locate_size: {type: integer, minimum: 0}
      roi_margin_mm: {type: number, minimum: 0}
      roi_min_voxel_mm: {type: number, minimum: 0}
      pose_check:
        type: [object, "null"]
        additionalProperties: false
        properties:
          lv_right_of_rv_mm: {type: [number, "null"]}
          la_in_front_of_lv_mm: {type: [number, "null"]}
          la_below_lv_mm: {type: [number, "null"]}
      temporal_fusion: {type: number, minimum: 0, exclusiveMaximum: 0.5}
      class_prior:
        type: object
        propertyNames: {enum: [CT, MR]}
        additionalProperties:
          type: object
          propertyNames: {enum: [LV_myocardium, LA, LV, RA, RV, Ao, PA]}
          additionalProperties: {type: number, exclusiveMinimum: 0}
      boundary_prior:
        type: object
        propertyNames: {enum: [CT, MR]}
        additionalProperties:
          type: object
          propertyNames:
            pattern: "^(LV_myocardium|LA|LV|RA|RV|Ao|PA|background)/(LV_myocardium|LA|LV|RA|RV|Ao|PA|background)$"
          additionalProperties: {type: number, exclusiveMinimum: 0}
      component_filter:
        type: object
        propertyNames: {enum: [LV_myocardium, LA, LV, RA, RV, Ao, PA]}
        additionalProperties: {type: number, minimum: 0, maximum: 1}
      import:
        type: object
        properties:
          table:
            oneOf:
              - {type: string, enum: [auto, mmwhs, mmwhs_1to7, totalseg_heartchambers_highres]}
              - {type: object, additionalProperties: {type: [integer, string]}}
          unknown_values: {type: string, enum: [error, ignore]}
          required:
            type: array
            items: {type: string, enum: [LV_myocardium, LA, LV, RA, RV, Ao, PA]}
          coverage_tolerance_mm: {type: number, minimum: 0}
        additionalProperties: false
      training:
        type: object
        properties:
          out: {type: string}
          cache: {type: string}
          phantom_cases: {type: integer, minimum: 0}
          phantom_seed: {type: integer}
          phantom_frames: {type: integer, minimum: 1}
          phantom_lvot_mm: {type: array, items: {type: number, minimum: 0}, minItems: 2, maxItems: 2}
          val_cases: {type: integer, minimum: 0}
          val_seed: {type: integer}
          label_dirs: {type: array, items: {type: string}}
          label_table: {type: [string, object]}
          label_exclude: {type: array, items: {type: string}}
          label_variants: {type: integer, minimum: 0}
          val_label_variants: {type: integer, minimum: 0}
          init_weights: {type: [string, "null"]}
          base_filters: {type: integer, minimum: 1}
          depth: {type: integer, minimum: 2, maximum: 8}
          norm: {type: string, enum: [batch, group, none]}
          batch_size: {type: integer, minimum: 1}
          learning_rate: {type: number, exclusiveMinimum: 0}
          lr_factor: {type: number, exclusiveMinimum: 0, maximum: 1}
          lr_patience: {type: integer, minimum: 0}
          lr_min: {type: number, minimum: 0}
          steps_per_epoch: {type: integer, minimum: 1}
          shared_epochs: {type: integer, minimum: 0}
          view_epochs: {type: integer, minimum: 0}
          validation_slices: {type: integer, minimum: 1}
          seed: {type: integer}
          threads: {type: integer, minimum: 1}
          workers: {type: integer, minimum: 0}
          sample: {type: object}
          view_sample: {type: object}
          class_weights:
            type: object
            additionalProperties: {type: number, exclusiveMinimum: 0}
          synth: {type: object}
          shape: {type: object}
        additionalProperties: false
    additionalProperties: false
  cleanup:
    type: object
    properties:
      spacing_mm: {type: number, exclusiveMinimum: 0}
      closing_diameter_mm: {type: number, minimum: 0}
      opening_diameter_mm: {type: number, minimum: 0}
      separation_mm: {type: number, minimum: 0}
      crevice_fill_diameter_mm: {type: number, minimum: 0}
      heart:
        type: object
        properties:
          min_lv_ml: {type: number, minimum: 0}
          max_lv_ml: {type: number, exclusiveMinimum: 0}
          min_lv_diameter_mm: {type: number, minimum: 0}
          max_lv_elongation: {type: number, minimum: 1}
          min_myocardium_cover: {type: number, minimum: 0, maximum: 1}
          max_vessel_distance_mm: {type: number, exclusiveMinimum: 0}
          min_blood_contrast: {type: number, minimum: 0}
          max_lv_right_of_rv_mm: {type: number}
        additionalProperties: false
      root_recovery:
        type: object
        properties:
          enabled: {type: boolean}
          max_gap_mm: {type: number, exclusiveMinimum: 0}
          path_tolerance_mm: {type: number, minimum: 0}
          blood_sigmas: {type: number, minimum: 0}
          wall_mm: {type: number, exclusiveMinimum: 0}
          blood_depth_mm: {type: number, minimum: 0}
          min_width_fraction: {type: number, minimum: 0}
        additionalProperties: false
    additionalProperties: false
  surface:
    type: object
    properties:
      smoothing_iterations: {type: integer, minimum: 0}
      pass_band: {type: number, exclusiveMinimum: 0, maximum: 2}
      pad_voxels: {type: integer, minimum: 1}
    additionalProperties: false
  trim:
    type: object
    properties:
      la_distance_mm: {type: number, exclusiveMinimum: 0}
      ao_distance_mm: {type: number, exclusiveMinimum: 0}
      retry_step_mm: {type: number, exclusiveMinimum: 0}
      min_distance_mm: {type: number, exclusiveMinimum: 0}
      min_overhang_mm: {type: number, minimum: 0}
      min_label_fraction: {type: number, minimum: 0, maximum: 1}
      max_stub_length_factor: {type: number, exclusiveMinimum: 0}
      max_rim_diameter_factor: {type: number, exclusiveMinimum: 0}
      fov_margin_mm: {type: number, minimum: 0}
      min_rim_angle_deg: {type: number, minimum: 0, maximum: 90}
      snap_mm: {type: number, minimum: 0}
      rim_smoothing_mm: {type: number, minimum: 0}
      rim_smoothing_iterations: {type: integer, minimum: 0}
    additionalProperties: false
  remesh:
    type: object
    properties:
      edge_mm: {type: number, exclusiveMinimum: 0}
      iterations: {type: integer, minimum: 1}
      feature_angle_deg: {type: number, minimum: 0, maximum: 180}
      check_surface_distance: {type: boolean}
      max_surface_distance_mm: {type: number, exclusiveMinimum: 0}
      cap_min_angle_deg: {type: number, minimum: 0, maximum: 34}
      wall_min_angle_deg: {type: number, minimum: 0, maximum: 60}
      min_rim_edge_fraction: {type: number, minimum: 0, maximum: 0.9}
    additionalProperties: false
  tetmesh:
    type: object
    properties:
      edge_mm: {type: number, exclusiveMinimum: 0}
      backend: {type: string, enum: [auto, gmsh, pytetwild]}
      min_dihedral_deg: {type: number, minimum: 0, maximum: 70}
      optimizers: {type: array, items: {type: string, enum: [default, Netgen, Relocate3D]}}
      sliver_target_deg: {type: number, minimum: 0, maximum: 70}
      sliver_peel_rounds: {type: integer, minimum: 0}
      pytetwild_epsilon: {type: number, exclusiveMinimum: 0}
      pytetwild_stop_energy: {type: number, exclusiveMinimum: 0}
      max_boundary_deviation_mm: {type: number, exclusiveMinimum: 0}
      max_cap_planarity_mm: {type: number, exclusiveMinimum: 0}
      max_surface_to_label_mean_mm: {type: number, exclusiveMinimum: 0}
    additionalProperties: false
  registration:
    type: object
    properties:
      source: {type: string, enum: [segmentation, image, segmentation+image]}
      method: {type: string, enum: [demons, diffeomorphic_demons, bspline, elastix, syn]}
      threads: {type: integer, minimum: 1}
      affine: {type: boolean}
      crop_margin_mm: {type: number, minimum: 0}
      label_weights:
        type: object
        properties:
          LV: {type: number, minimum: 0}
          LA: {type: number, minimum: 0}
          Ao: {type: number, minimum: 0}
        additionalProperties: false
      clamp_mm: {type: number, exclusiveMinimum: 0}
      outflow_band_mm: {type: number, minimum: 0}
      feature_smooth_mm: {type: number, minimum: 0}
      shrink_factors:
        type: array
        items: {type: integer, minimum: 1}
        minItems: 1
      demons_iterations:
        type: array
        items: {type: integer, minimum: 0}
        minItems: 1
      field_sigma_mm: {type: number, exclusiveMinimum: 0}
      affine_iterations: {type: integer, minimum: 1}
      affine_shrink_factors:
        type: array
        items: {type: integer, minimum: 1}
      affine_sampling: {type: number, exclusiveMinimum: 0, maximum: 1}
      bspline_mesh_size: {type: integer, minimum: 1}
      bspline_iterations: {type: integer, minimum: 1}
      bspline_sampling: {type: number, exclusiveMinimum: 0, maximum: 1}
      elastix_final_grid_voxels: {type: integer, minimum: 1}
      elastix_iterations: {type: integer, minimum: 1}
      elastix_grid_factor: {type: number, exclusiveMinimum: 0}
      elastix_prealign_resolutions: {type: integer, minimum: 0}
      elastix_prealign_coarsening: {type: integer, minimum: 1}
      elastix_prealign_stages:
        type: array
        minItems: 1
        items: {type: string, enum: [translation, rigid, affine]}
      elastix_label_intensities:
        type: object
        required: [LV]
        propertyNames: {enum: [LV_myocardium, LA, LV, RA, RV, Ao, PA]}
        additionalProperties: {type: number, exclusiveMinimum: 0}
      elastix_warm_start: {type: boolean}
      elastix_sample_band_mm: {type: number, minimum: 0}
      image_weight: {type: number, minimum: 0, maximum: 1}
      syn_metric: {type: string, enum: [meansquares, cc]}
      syn_iterations:
        type: array
        items: {type: integer, minimum: 0}
        minItems: 1
      syn_gradient_step: {type: number, exclusiveMinimum: 0}
      syn_update_sigma_voxels: {type: number, minimum: 0}
      syn_total_sigma_voxels: {type: number, minimum: 0}
      seed: {type: integer}
      min_label_dice: {type: number, minimum: 0, maximum: 1}
      elastix_fallback_stages:
        type: array
        items: {type: string, enum: [translation, rigid, affine]}
      lv_prior:
        type: object
        properties:
          enabled: {type: boolean}
          blend_mm: {type: number, exclusiveMinimum: 0}
          wall_band_mm: {type: number, minimum: 0}
          wall_fade_mm: {type: number, exclusiveMinimum: 0}
          normal_smooth_mm: {type: number, minimum: 0}
        additionalProperties: false
      propagation:
        type: object
        properties:
          min_volume_ratio: {type: number, minimum: 0, exclusiveMaximum: 1}
          relax_sweeps: {type: integer, minimum: 1}
          relax_rounds: {type: integer, minimum: 1}
          relax_rings: {type: integer, minimum: 0}
          boundary_relax: {type: boolean}
          max_boundary_correction_mm: {type: number, minimum: 0}
          cap_blend_rings: {type: integer, minimum: 0}
          cap_blend_max_rings: {type: integer, minimum: 0}
        additionalProperties: false
    additionalProperties: false
  interpolation:
    type: object
    properties:
      n_times: {type: integer, minimum: 3}
      method: {type: string, enum: [cubic, linear]}
      pvd_states: {type: integer, minimum: 0}
      ed_tolerance_percent: {type: number, minimum: 0}
    additionalProperties: false
  simulation:
    type: object
    properties:
      n_cycles: {type: integer, minimum: 1}
      steps_per_interval: {type: integer, minimum: 1}
      density_g_cm3: {type: number, exclusiveMinimum: 0}
      viscosity_pa_s: {type: number, exclusiveMinimum: 0}
      open_cap_pressure_pa: {type: number}
      backflow_stabilization: {type: number, minimum: 0}
      spectral_radius: {type: number, minimum: 0, maximum: 1}
      fsi_min_iterations: {type: integer, minimum: 1}
      fsi_max_iterations: {type: integer, minimum: 1}
      fsi_tolerance: {type: number, exclusiveMinimum: 0}
      ls_tolerance: {type: number, exclusiveMinimum: 0}
      ls_max_iterations: {type: integer, minimum: 1}
      ls_ns_gm_max_iterations: {type: integer, minimum: 1}
      ls_ns_gm_tolerance: {type: number, exclusiveMinimum: 0}
      ls_ns_cg_max_iterations: {type: integer, minimum: 1}
      ls_ns_cg_tolerance: {type: number, exclusiveMinimum: 0}
      ls_krylov_dimension: {type: integer, minimum: 1}
      mesh_poisson_ratio: {type: number, minimum: 0, exclusiveMaximum: 0.5}
      mesh_max_iterations: {type: integer, minimum: 1}
      mesh_tolerance: {type: number, exclusiveMinimum: 0}
      mesh_ls_tolerance: {type: number, exclusiveMinimum: 0}
      mesh_ls_max_iterations: {type: integer, minimum: 1}
      vtk_increment: {type: integer, minimum: 1}
      restart_increment: {type: integer, minimum: 1}
      decimals: {type: integer, minimum: 1, maximum: 12}
      executable: {type: string}
      cost_ms_per_step_per_1k_nodes: {type: number, exclusiveMinimum: 0}
      cost_ranks: {type: integer, minimum: 1}
    additionalProperties: false
  qc:
    type: object
    properties:
      truth_dir: {type: string}
      figure_dpi: {type: integer, minimum: 20, maximum: 600}
      display_percentiles:
        type: array
        items: {type: number, minimum: 0, maximum: 100}
        minItems: 2
        maxItems: 2
      overlay_alpha: {type: number, minimum: 0, maximum: 1}
      model_views:
        type: array
        items: {type: string, pattern: "^(anterior|posterior|left|right|superior|inferior)(\\+(anterior|posterior|left|right|superior|inferior))*$"}
        minItems: 1
      renderer: {type: string, enum: [auto, vtk, matplotlib]}
      render_timeout_s: {type: number, exclusiveMinimum: 0}
      max_plot_triangles: {type: integer, minimum: 100}
      histogram_bins: {type: integer, minimum: 5}
      distance_percentile: {type: number, minimum: 50, maximum: 100}
      flags:
        type: object
        properties:
          min_dihedral_deg: {type: number, minimum: 0}
          max_radius_ratio: {type: number, minimum: 1}
          max_cap_planarity_mm: {type: number, minimum: 0}
          ef_range:
            type: array
            items: {type: number, minimum: 0, maximum: 1}
            minItems: 2
            maxItems: 2
          min_lv_dice: {type: number, minimum: 0, maximum: 1}
        additionalProperties: false
    additionalProperties: false
required: [cohort, results, default_modality, label_pattern, cycle_duration_s, demo, preprocess]
