# heartmodel workflow configuration. Every key is documented in config/README.md
# and typed in config/config.schema.yaml. Override with `--config key=value` or
# `--configfile my.yaml`.

# --- cohort ------------------------------------------------------------------
cohort: resources/demo_cohort      # folder with one sub-folder per case
samples: ""                        # optional TSV sheet (case, modality, reference_frame, label_map, ...)
results: results                   # where results/{case}/... are written
default_modality: auto             # auto (from frame 00's intensities) | CT | MR, when neither the sheet nor DICOM says
modality_detection:                # default_modality auto: CT or MR from frame 00's intensities (heartmodel.modality)
  air_hu: -500                     # voxels at or below this are air, lung or padding (Hounsfield units)
  air_fraction: 0.01               # CT when at least this fraction of the voxels is air
  negative_hu: -50                 # "clearly negative": at or below this (fat is about -100 HU) ...
  negative_relative: 0.1           # both levels lowered to -this x the 99th percentile (MR interpolation dips stay above)
  negative_fraction: 0.01          # CT when at least this fraction is clearly negative (a crop with little air)
  sample_voxels: 2000000           # statistics from a regular subsample of at most this many voxels
  fallback: CT                     # when the intensities tell nothing (constant, or unreadable at discovery)
label_pattern: "*label*"           # files in a case folder matching this are label maps (import)
cycle_duration_s: 1.0              # cardiac cycle length when the sheet/DICOM does not give it

# --- demo cohort (generated when `cohort` is the demo path and missing) --------
demo:
  seed: 2026
  truth_dir: resources/demo_truth
  frames: 10                      # frames of the beating CT case (demo_ct_cycle)
  coarsen: 1.0                    # >1: larger voxels over the same field of view (quick runs)

# --- preprocessing (stage 1) ---------------------------------------------------
preprocess:
  network_size: 256               # isotropic network grid, voxels per side
  network_spacing: max_extent     # max_extent | mean_extent: side = extent / network_size
  outside_fov: replicate          # network grid beyond the scan: replicate (edge voxels) | constant (-1)
  ct_clip_hu: [-750, 750]         # CT: clip, then divide by the larger magnitude
  mr_percentiles: [20, 99]        # MR: clip to these percentiles, rescale to [-1, 1]
  mr_percentiles_over: heart_cube # heart_cube | image: MR percentiles of the heart's cube (segment stage) or the scan
  max_voxels: 1000000000          # refuse larger volumes
  spacing_range_mm: [0.05, 20.0]  # plausible voxel spacings
  thick_slice_warning_mm: 5.0     # warn when voxels are longer than this along an axis (thick slices)

# --- segmentation (stage 2) ----------------------------------------------------
segmentation:
  weights_dir: resources/models   # unet_{axial,coronal,sagittal}.pt (see resources/models/README.md)
  views: [axial, coronal, sagittal]  # ensemble members (softmax averaged)
  threads: 2                      # torch/ITK threads of one `segment` job
  batch_size: 16                  # slices per forward pass
  input_size: 160                 # network input side in voxels; 0 = the size the weights were trained at (128)
  skip_empty_slices: true         # slices wholly beyond the scan (or all -1) are background, not run
  channels_last: true             # convolution memory layout: identical labels, ~25 % faster on 2 CPU cores
  component_filter: {LV: 1.0, LA: 1.0, Ao: 0.35}  # keep 3D components >= this fraction of the largest (1.0: largest only)
  reslice_above_deg: 5.0          # oblique scans (more than this from the patient axes): reslice to true axial/coronal/sagittal
  roi_locate_size: 96             # > 0: a first pass at this size finds the heart; input_size then covers only a cube round it
  roi_margin_mm: 20.0             # ... that cube: the heart's bounding box + this on every side
  roi_min_voxel_mm: 1.2           # ... and its voxels no smaller than this (the networks were trained on 0.9-2.0 mm)
  class_prior: {CT: {LA: 1.492}}  # modality -> {structure: weight}: probabilities x weight before the argmax (config/README)
  boundary_prior: {CT: {LV/Ao: 4.48, LV/LA: 1.49}, MR: {LV/Ao: 4.48}}  # modality -> {A/B: w}: where A, B are a voxel's two likeliest classes, A's probability x w (config/README)
  pose_check: {lv_right_of_rv_mm: 0.0, la_in_front_of_lv_mm: 0.0, la_below_lv_mm: 0.0}  # labels showing an axis reversed by more than this (mm): the cube flipped back is segmented too, kept if the networks are surer (null: never; config/README)
  temporal_fusion: 0.0            # time series: each frame's probabilities + this x each neighbour's in the cycle before the argmax (0: off; config/README)
  import:                         # label maps given with a case (import_labels rule)
    table: auto                   # auto | mmwhs | mmwhs_1to7 | totalseg_heartchambers_highres | {value: LV/500, ...}
    unknown_values: error         # error | ignore (unknown values become background)
    required: [LV, LA, Ao]        # structures an imported map must contain
    coverage_tolerance_mm: 2.0    # how far the image may reach beyond the label map's grid
  training:                       # `snakemake train_segmentation --cores 2` (not part of the default target)
    out: results/_training/segmentation  # weights, checkpoints, training_log.tsv
    cache: results/_training/segmentation/cache  # generated phantom sources (reused)
    phantom_cases: 20             # training phantoms (random anatomy, phase, grid, CT/MR alternating)
    phantom_seed: 10000           # seed of the first training phantom
    phantom_frames: 2             # cardiac phases per phantom (ED and mid-cycle)
    phantom_lvot_mm: [0.0, 0.0]   # LV outflow tract of the phantoms, drawn in [lo, hi] mm (config/README)
    val_cases: 3                  # validation phantoms (best-checkpoint selection, LR schedule)
    val_seed: 20000
    label_dirs: []                # extra folders of label maps (shapes only; images synthesised)
    label_table: auto             # label table of those maps
    label_exclude: []             # file-name globs left out of label_dirs (held-out anatomies)
    label_variants: 20            # randomly deformed anatomies per label map (see `shape`)
    val_label_variants: 2         # more of them (another seed) in the validation set
    init_weights: null            # folder of unet_<view>.pt to fine-tune from (skips the shared stage)
    base_filters: 12              # U-Net width (paper: 32)
    depth: 5                      # resolution levels incl. bottleneck (paper: 32->512 + 1024 = 6)
    norm: batch                   # batch | group | none
    batch_size: 10
    learning_rate: 1.0e-4         # Adam (SPEC); the shipped weights used 1e-3, see the model card
    lr_factor: 0.8                # learning rate x this ...
    lr_patience: 5                # ... after this many epochs without a validation-Dice gain
    lr_min: 5.0e-6                # floor
    steps_per_epoch: 50
    shared_epochs: 90             # all-views network the view networks start from (0: none)
    view_epochs: 8                # fine-tuning epochs per view
    validation_slices: 48         # per view
    seed: 0
    threads: 1                    # torch threads of the training process (2 spin-waited on a busy 2-core machine)
    workers: 1                    # sample-drawing processes beside it (0: inline)
    view_sample: {}               # `sample` changes for the view fine-tuning, e.g. {class_balance: 0.5}
    class_weights: {}             # loss weight per structure (MM-WHS name: LV, LV_myocardium, LA, ...); others 1
    sample:                       # geometric augmentation of the training slices
      size: 128                   # network input side at inference (recorded in the weights)
      crop: 96                    # training slice side (fully convolutional: cheaper steps, same scale)
      spacing_mm: [0.9, 2.0]      # scaling: voxel size range (log-uniform)
      shift_mm: 25.0              # in-plane shift
      rotation_deg: 25.0          # random 3D rotation of the slice plane
      flip_probability: 0.0       # per in-plane axis; 0 keeps the left/right cues (LV vs RV, LA vs RA)
      foreground_probability: 0.85  # slice through a heart voxel ...
      class_balance: 0.0          # ... of a uniformly drawn structure with this probability (else any heart voxel)
      real_image_probability: 0.5   # phantom sources: their own image instead of a synthetic one
    synth:                        # domain randomisation of synthetic images (SynthSeg-like)
      background_tissues: [2, 6]
      background_smoothness_px: [3.0, 16.0]
      tied_blood_probability: 0.6
      dark_blood_probability: 0.1
      min_myo_contrast: 0.12
      texture_std: [0.0, 0.08]
      blur_px: [0.0, 1.5]
      bias_amplitude: [0.0, 0.35]
      noise_std: [0.0, 0.06]
      gamma_log_std: 0.3
      low_percentile: [0.0, 30.0]
      high_percentile: [97.0, 100.0]
      padding_probability: 0.25
      fat_shell_probability: 0.5  # a tissue hugging the heart (fat), drawn in this fraction of the images
      fat_shell_px: [1.0, 6.0]    # its thickness in pixels (varies smoothly around the heart)
      fat_bright_probability: 0.5 # of bright-blood images: the shell nearly as bright as blood (MR fat)
      fat_bright_ratio: [0.55, 0.9]  # ... its intensity / the blood's
      thick_slice_probability: 0.0  # the sample seen through thick slices (cine MR, thick CT; config/README)
      thick_slice_mm: [3.0, 10.0]   # ... their thickness and spacing
    shape:                        # new anatomies from each label map (one composite deformation, nearest)
      spacing_mm: 1.0             # grid of a deformed map
      margin_mm: 25.0             # around its heart
      rotation_deg: 15.0          # whole-heart rotation about its centre
      scale: [0.85, 1.15]         # per-axis scaling (log-uniform)
      shear: 0.08                 # off-diagonal affine terms
      elastic_grid_mm: 45.0       # B-spline control point spacing
      elastic_std_mm: 4.0         # control point displacement (normal, per axis)
      chamber_probability: 0.6    # each structure is grown or shrunk about its centre with this probability ...
      chamber_scale: [0.8, 1.25]  # ... by a factor in this range (log-uniform)
      chamber_field_mm: 4.0       # grid of that displacement field
      fov_cut_probability: 0.3    # one side of the grid cuts into the heart (vessel or apex beyond the scan)
      fov_cut_fraction: [0.1, 0.35]  # of the heart's extent along that axis
      systole_probability: 0.0    # the LV wall thickened inwards, as at end systole, in this share ...
      systole_thickening_mm: [2.0, 7.0]  # ... by this much
      systole_min_cavity: 0.3     # ... keeping at least this fraction of the LV cavity

# --- geometry (stages 3-7) -----------------------------------------------------
cleanup:
  spacing_mm: 1.2                 # isotropic voxel size of the cleaned mask
  closing_diameter_mm: 5.0        # ball diameter of the hole-filling closing (physical mm)
  opening_diameter_mm: 5.0        # ball diameter of the extrusion-removing opening
  separation_mm: 2.4              # LA and Ao are eroded where they touch until this far apart
  crevice_fill_diameter_mm: 4.0   # LV+LA / LV+Ao closings fill junction slits narrower than this (no slivers); 0 = off
  heart:                          # a plausible LV first, else the frame fails with "no heart found: <what is wrong>"
    min_lv_ml: 10.0               # LV blood pool (its largest component) at least this volume (mL) ...
    max_lv_ml: 500.0              # ... and at most this
    min_lv_diameter_mm: 10.0      # the widest ball inside the LV blood pool (no sheet or thread)
    max_lv_elongation: 5.0        # longest / shortest principal axis of the LV blood pool (no tube)
    min_myocardium_cover: 0.3     # fraction of the LV surface bordering LV myocardium (when any is labelled)
    max_vessel_distance_mm: 30.0  # the LA or the Ao lies within this of the LV
    min_blood_contrast: 1.0       # warn (not fail) where the LV's median is within this many sd of its wall's
    max_lv_right_of_rv_mm: 10.0   # warn (not fail) where the LV's centre lies more than this to the RV's right
  root_recovery:                  # an Ao ending short of the LV: its root bridged from the image's blood pool
    enabled: true
    max_gap_mm: 25.0              # longest blood-pool path from the Ao to the LV that is bridged
    path_tolerance_mm: 5.0        # voxels on Ao->LV paths at most this much longer than the shortest join the bridge
    blood_sigmas: 3.0             # blood-like: brighter than the LV blood pool median - this x its robust spread
    wall_mm: 4.0                  # shell outside the LV whose median intensity is the tissue's
    blood_depth_mm: 2.0           # the LV blood pool's intensities from its voxels this deep inside its label
    min_width_fraction: 0.4       # the bridge's mean cross-section at least this fraction of the Ao's (no seam)
surface:
  smoothing_iterations: 30        # windowed-sinc iterations
  pass_band: 0.05                 # windowed-sinc pass band (smaller = smoother)
  pad_voxels: 2                   # empty border so the surface closes at the FOV edge
trim:
  la_distance_mm: 22.0            # LA cut, parallel to the mitral plane (authors' code: 18)
  ao_distance_mm: 45.0            # Ao cut, parallel to the aortic plane (authors' code: 38)
  retry_step_mm: 2.0              # a vessel too short: move the cut this much towards the valve, retry
  min_distance_mm: 5.0            # ... but not closer than this to the valve
  min_overhang_mm: 3.0            # the vessel must reach this far beyond a cut
  min_label_fraction: 0.5         # share of the trimmed piece that must be the vessel
  max_stub_length_factor: 2.0     # kept vessel wall may reach factor x distance + valve diameter (else: a bend was cut)
  max_rim_diameter_factor: 2.5    # an opening may be this many valve diameters across (else: cut along the vessel)
  fov_margin_mm: 4.0              # vessel wall this close to the image border is FOV-shaped: the cut must lie before it
  min_rim_angle_deg: 20.0         # the wall must meet a cap at least at this angle (a grazing cut leaves sliver tets)
  snap_mm: 0.15                   # vertices this close to a cut plane move onto it (no slivers)
  rim_smoothing_mm: 3.0           # smooth the wall this close to a rim after cutting
  rim_smoothing_iterations: 5
remesh:
  edge_mm: 1.0                    # target surface edge length
  iterations: 6                   # isotropic remeshing iterations
  feature_angle_deg: 60.0         # wall creases sharper than this are kept
  check_surface_distance: false   # refuse edits moving the wall further than the next key (slower)
  max_surface_distance_mm: 0.1    # ... (vertices are re-projected onto the trimmed wall anyway)
  cap_min_angle_deg: 28.0         # minimum triangle angle in the re-triangulated caps
  wall_min_angle_deg: 20.0        # wall triangles with a smaller angle get their vertices relaxed
  min_rim_edge_fraction: 0.3      # rim edges shorter than this x edge_mm are collapsed (no needle, no flat cap ear)
tetmesh:
  edge_mm: 1.5                    # target tet edge length
  backend: auto                   # auto (gmsh if installed, else pytetwild) | gmsh | pytetwild
  min_dihedral_deg: 5.0           # refuse a mesh with a smaller dihedral angle
  optimizers: [default, default, Netgen]  # gmsh optimisers tried in turn while the angle is still too small
  sliver_target_deg: 8.0          # free nodes of tets with a smaller dihedral angle are moved (sliver repair)
  sliver_peel_rounds: 5           # rounds of removing flat boundary tets no node move can fix; 0 = never
  pytetwild_epsilon: 0.001        # fTetWild envelope (fraction of the bounding-box diagonal)
  pytetwild_stop_energy: 10.0     # fTetWild optimisation stops at this AMIPS energy
  max_boundary_deviation_mm: 0.5  # pytetwild: refuse a boundary further than this from the surface
  max_cap_planarity_mm: 0.01      # QC: caps must be planar to this
  max_surface_to_label_mean_mm: 0.7  # QC: mean distance of the wall from the cleaned mask's boundary

# --- motion and solver input (stages 8-10) -------------------------------------
registration:
  source: segmentation            # segmentation (cleaned label maps, as the paper) | image | segmentation+image (elastix)
  method: elastix                 # elastix (the authors' recipe) | demons (fast symmetric forces) | diffeomorphic_demons | bspline | syn
  threads: 2                      # ITK/elastix threads of one `register_frames` job and of each registration (its field depends on it)
  affine: true                    # affine pre-alignment (mean squares) before the deformable stage
  crop_margin_mm: 15.0            # registration domain: mesh bounding box (within the heart) + this
  label_weights: {LV: 1.0, LA: 0.3, Ao: 0.3}   # weights of the per-label distance maps
  clamp_mm: 3.0                   # distance maps saturate at +-this (a soft mask edge)
  outflow_band_mm: 0.0            # > 0: LA/Ao distance maps count only within this of the LV (0: everywhere)
  feature_smooth_mm: 1.0          # Gaussian sigma applied to the feature images
  shrink_factors: [4, 2, 1]       # resolution pyramid (coarse to fine)
  demons_iterations: [60, 40, 10] # demons iterations per pyramid level
  field_sigma_mm: 2.4             # demons regulariser: Gaussian sigma of the displacement field
  affine_iterations: 60
  affine_shrink_factors: [4, 2]   # resolution pyramid of the affine stage
  affine_sampling: 0.25           # fraction of voxels the affine metric samples (1: all)
  bspline_mesh_size: 8            # method bspline: control grid cells per axis
  bspline_iterations: 30          # method bspline: LBFGSB iterations per level
  bspline_sampling: 0.1           # method bspline: fraction of voxels sampled by the metric
  elastix_final_grid_voxels: 18   # method elastix: final B-spline grid spacing, voxels
  elastix_iterations: 256         # ... iterations per resolution
  elastix_grid_factor: 0.8        # ... label maps resampled to this x their finest spacing
  elastix_prealign_resolutions: 4 # ... pyramid levels of its pre-alignment stages (0: none)
  elastix_prealign_coarsening: 2  # ... those stages on a grid this many times coarser (1: the recipe's one grid)
  elastix_prealign_stages: [translation, affine]  # ... which stages, in turn (translation | rigid | affine)
  elastix_label_intensities: {LV_myocardium: 100, LA: 110, LV: 120, Ao: 130}  # ... the label maps as elastix sees them (the recipe's)
  elastix_warm_start: false       # ... each frame's B-spline refines its neighbour's field (nearer the reference)
  elastix_sample_band_mm: 3.0     # ... source segmentation: its samples only within this of a label edge (0: anywhere, the recipe)
  image_weight: 0.5               # source segmentation+image: weight of the scans' metric (labels: 1 - it)
  syn_metric: meansquares         # method syn (needs antspyx): ANTs SyN on the feature images; meansquares | cc
  syn_iterations: [100, 70, 20]   # ... per shrink factor
  syn_gradient_step: 0.25         # ... velocity step
  syn_update_sigma_voxels: 3.0    # ... Gaussian sigma of each update
  syn_total_sigma_voxels: 0.0     # ... of the total field
  seed: 1                         # random sampling seed (affine, bspline, elastix, syn)
  min_label_dice: 0.94           # label sources: a structure agreeing less after registration (Dice) is a warning,
  elastix_fallback_stages: [translation, rigid]   # ... and an LA or Ao below it is registered again with these ([]: never)
  lv_prior:                       # segmentation source: the LV's affine motion where labels show none
    enabled: true                 # (motion along the walls, inside the LV); normal wall motion kept
    blend_mm: 4.0                 # Gaussian sigma of the LV mask weighting it
    wall_band_mm: 3.0             # within this depth of the LV wall only its tangential part is used
    wall_fade_mm: 5.0             # ... fading to all of it over this much deeper
    normal_smooth_mm: 2.0         # smoothing of the LV distance map whose gradient is the wall normal
  propagation:
    min_volume_ratio: 0.02        # every tet keeps >= this fraction of its reference volume
    relax_sweeps: 20              # repair: Jacobi sweeps between checks
    relax_rounds: 30              # repair: checks, each growing the relaxed region by one ring
    relax_rings: 2                # repair: initial node rings around collapsed tets
    boundary_relax: true          # repair, last resort: smooth boundary displacement too
    max_boundary_correction_mm: 0.5   # ... moving no boundary node more than this
    cap_blend_rings: 3            # cap planarisation fades out over this many node rings (0: cap nodes only)
    cap_blend_max_rings: 24       # ... twice as many while tets at a rim collapse, up to this
interpolation:
  n_times: 201                    # motion states per cycle incl. t=0 and t=T (paper: 2000)
  method: cubic                   # cubic (periodic spline) | linear
  pvd_states: 25                  # interpolated states in motion/motion.pvd (0: the frames)
  ed_tolerance_percent: 1.0       # reference frame stays end diastole within this of max volume
simulation:
  n_cycles: 1                     # cardiac cycles simulated
  steps_per_interval: 10          # solver steps per motion-file interval (201 times -> 2000 steps of 0.5 ms for a 1 s cycle)
  density_g_cm3: 1.06             # blood density (written as g/mm^3)
  viscosity_pa_s: 4.0e-3          # blood viscosity (written as g/(mm s), numerically equal)
  open_cap_pressure_pa: 0.0       # Neumann pressure on the open opening
  backflow_stabilization: 0.2
  spectral_radius: 0.5            # generalised-alpha rho_infinity
  fsi_min_iterations: 1             # nonlinear (Newton) iterations of the fluid per time step ...
  fsi_max_iterations: 10
  fsi_tolerance: 1.0e-3             # ... until the residual falls by this
  ls_tolerance: 1.0e-2              # fluid linear solver: svMultiPhysics NS (GMRES on momentum + CG on the Schur complement)
  ls_max_iterations: 15
  ls_ns_gm_max_iterations: 10
  ls_ns_gm_tolerance: 1.0e-2
  ls_ns_cg_max_iterations: 300
  ls_ns_cg_tolerance: 1.0e-2
  ls_krylov_dimension: 250
  mesh_poisson_ratio: 0.3           # mesh-motion (ALE) equation, linear solver CG
  mesh_max_iterations: 10
  mesh_tolerance: 1.0e-4
  mesh_ls_tolerance: 1.0e-4
  mesh_ls_max_iterations: 1000
  vtk_increment: 20               # save results every this many steps
  restart_increment: 100          # write the restart file every this many steps
  decimals: 5                     # digits after the point in the motion files (mm)
  executable: svmultiphysics      # solver command used by run_svmultiphysics.sh (SVMP overrides)
  cost_ms_per_step_per_1k_nodes: 200.0  # solver cost measured by benchmarks/bench_solver.py (demo, 2 cores), for the estimate
  cost_ranks: 2                   # MPI ranks that cost was measured on

# --- quality control: figures, metrics, cohort report, truth evaluation ---------
qc:
  truth_dir: ""                   # truth label maps <truth_dir>/<case>/labels/frameNN.nii.gz; "" = none (demo: demo.truth_dir)
  figure_dpi: 90                  # resolution of the QC pictures
  display_percentiles: [1, 99]    # grey window of the overlay slices (image intensity percentiles)
  overlay_alpha: 0.45             # opacity of the segmentation colours on the slices
  model_views: ["anterior+left", "posterior+right+superior"]  # camera directions (LPS names joined by +)
  renderer: auto                  # auto (VTK offscreen, else matplotlib) | vtk | matplotlib
  render_timeout_s: 120           # give up on VTK rendering after this long (then matplotlib)
  max_plot_triangles: 40000       # matplotlib fallback decimates larger surfaces
  histogram_bins: 60              # bins of the tet quality histograms
  distance_percentile: 95         # HDxx reported beside the maximum Hausdorff distance
  flags:                          # a finished model beyond these is marked "look at" in the report
    min_dihedral_deg: 5.0
    max_radius_ratio: 20.0
    max_cap_planarity_mm: 0.1
    ef_range: [0.2, 0.8]
    min_lv_dice: 0.85
