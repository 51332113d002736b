<?xml version="1.0" encoding="UTF-8" ?>
<!--
  svMultiPhysics input: ALE fluid simulation of the left ventricle with prescribed wall motion.
  Rendered by heartmodel (src/heartmodel/svfsi) from resources/templates/svMultiPhysics_lv_ale.xml.

  Case {{ case }}, segment {{ segment.index }} of {{ n_segments }}: {{ segment.phase }},
  time steps {{ segment.first_step }}..{{ segment.last_step }} (t = {{ "%.6f"|format(segment.start_time) }} .. {{ "%.6f"|format(segment.end_time) }} s).
  {{ open_cap|capitalize }} opening open (Neumann pressure), {{ closed_cap }} opening closed (prescribed motion).

  Units: length mm, time s, mass g  =>  density g/mm^3, viscosity g/(mm s) = Pa s, pressure Pa.
    blood density   {{ density_g_cm3 }} g/cm^3 = {{ "%.6g"|format(density) }} g/mm^3
    blood viscosity {{ viscosity_pa_s }} Pa s  = {{ "%.6g"|format(viscosity) }} g/(mm s)
  Motion files (mm, from the reference mesh): {% for f in faces %}{{ f.name }} -> {{ f.motion_file }}{% if not loop.last %}, {% endif %}{% endfor %}.
  Time 0 is the reference frame (frame {{ reference_frame }}, end diastole); cycle {{ "%.6g"|format(period) }} s.

  An XML boundary condition cannot change type in time, so the cycle is run as consecutive
  segments, one XML per phase, each continuing from the previous one's restart file
  (Continue_previous_simulation): run them in order with run_svmultiphysics.sh.
  Number_of_time_steps is the absolute index of the segment's last step.
-->
<svMultiPhysicsFile version="0.1">

<GeneralSimulationParameters>
  <Continue_previous_simulation> {{ "true" if segment.continue_previous else "false" }} </Continue_previous_simulation>
  <Number_of_spatial_dimensions> 3 </Number_of_spatial_dimensions>
  <Number_of_time_steps> {{ segment.last_step }} </Number_of_time_steps>
  <Time_step_size> {{ "%.9g"|format(dt) }} </Time_step_size>
  <Spectral_radius_of_infinite_time_step> {{ spectral_radius }} </Spectral_radius_of_infinite_time_step>
  <Searched_file_name_to_trigger_stop> STOP_SIM </Searched_file_name_to_trigger_stop>
  <Save_results_to_VTK_format> true </Save_results_to_VTK_format>
  <Save_results_in_folder> {{ results_folder }} </Save_results_in_folder>
  <Name_prefix_of_saved_VTK_files> result </Name_prefix_of_saved_VTK_files>
  <Increment_in_saving_VTK_files> {{ vtk_increment }} </Increment_in_saving_VTK_files>
  <Start_saving_after_time_step> 1 </Start_saving_after_time_step>
  <Restart_file_name> {{ restart_name }} </Restart_file_name>
  <Increment_in_saving_restart_files> {{ restart_increment }} </Increment_in_saving_restart_files>
  <Overwrite_restart_file> true </Overwrite_restart_file>
  <Convert_BIN_to_VTK_format> false </Convert_BIN_to_VTK_format>
  <Verbose> true </Verbose>
  <Warning> true </Warning>
  <Debug> false </Debug>
</GeneralSimulationParameters>

<Add_mesh name="{{ mesh_name }}" >
  <Mesh_file_path> {{ mesh_file }} </Mesh_file_path>
{% for f in faces %}
  <Add_face name="{{ f.name }}">
    <Face_file_path> {{ f.face_file }} </Face_file_path>
  </Add_face>
{% endfor %}
  <Domain> 0 </Domain>
</Add_mesh>

<Add_equation type="FSI" >
  <Coupled> true </Coupled>
  <Min_iterations> {{ fsi_min_iterations }} </Min_iterations>
  <Max_iterations> {{ fsi_max_iterations }} </Max_iterations>
  <Tolerance> {{ fsi_tolerance }} </Tolerance>

  <Domain id="0" >
    <Equation> fluid </Equation>
    <Density> {{ "%.6g"|format(density) }} </Density>
    <Viscosity model="Constant" >
      <Value> {{ "%.6g"|format(viscosity) }} </Value>
    </Viscosity>
    <Backflow_stabilization_coefficient> {{ backflow_stabilization }} </Backflow_stabilization_coefficient>
  </Domain>

  <LS type="NS" >
    <Linear_algebra type="fsils" >
      <Preconditioner> fsils </Preconditioner>
    </Linear_algebra>
    <Max_iterations> {{ ls_max_iterations }} </Max_iterations>
    <NS_GM_max_iterations> {{ ls_ns_gm_max_iterations }} </NS_GM_max_iterations>
    <NS_CG_max_iterations> {{ ls_ns_cg_max_iterations }} </NS_CG_max_iterations>
    <Tolerance> {{ ls_tolerance }} </Tolerance>
    <NS_GM_tolerance> {{ ls_ns_gm_tolerance }} </NS_GM_tolerance>
    <NS_CG_tolerance> {{ ls_ns_cg_tolerance }} </NS_CG_tolerance>
    <Krylov_space_dimension> {{ ls_krylov_dimension }} </Krylov_space_dimension>
  </LS>

  <Output type="Spatial" >
    <Velocity> true </Velocity>
    <Pressure> true </Pressure>
    <Displacement> true </Displacement>
    <Vorticity> true </Vorticity>
    <WSS> true </WSS>
  </Output>

{% for f in faces %}
{% if f.fluid_bc == "motion" %}
  <!-- {{ f.name }}: {{ f.note }} -->
  <Add_BC name="{{ f.name }}" >
    <Type> Dir </Type>
    <Time_dependence> General </Time_dependence>
    <Temporal_and_spatial_values_file_path> {{ f.motion_file }} </Temporal_and_spatial_values_file_path>
    <Profile> Flat </Profile>
    <Zero_out_perimeter> false </Zero_out_perimeter>
    <Impose_flux> false </Impose_flux>
    <Impose_on_state_variable_integral> true </Impose_on_state_variable_integral>
  </Add_BC>
{% else %}
  <!-- {{ f.name }}: {{ f.note }} -->
  <Add_BC name="{{ f.name }}" >
    <Type> Neu </Type>
    <Time_dependence> Steady </Time_dependence>
    <Value> {{ "%.6g"|format(open_pressure) }} </Value>
  </Add_BC>
{% endif %}
{% endfor %}
</Add_equation>

<Add_equation type="mesh" >
  <Coupled> true </Coupled>
  <Min_iterations> 1 </Min_iterations>
  <Max_iterations> {{ mesh_max_iterations }} </Max_iterations>
  <Tolerance> {{ mesh_tolerance }} </Tolerance>
  <Poisson_ratio> {{ mesh_poisson_ratio }} </Poisson_ratio>

  <LS type="CG" >
    <Linear_algebra type="fsils" >
      <Preconditioner> fsils </Preconditioner>
    </Linear_algebra>
    <Tolerance> {{ mesh_ls_tolerance }} </Tolerance>
    <Max_iterations> {{ mesh_ls_max_iterations }} </Max_iterations>
  </LS>

  <Output type="Spatial" >
    <Displacement> true </Displacement>
  </Output>

{% for f in faces %}
  <!-- {{ f.name }}: the whole boundary moves as prescribed -->
  <Add_BC name="{{ f.name }}" >
    <Type> Dir </Type>
    <Time_dependence> General </Time_dependence>
    <Temporal_and_spatial_values_file_path> {{ f.motion_file }} </Temporal_and_spatial_values_file_path>
    <Profile> Flat </Profile>
    <Zero_out_perimeter> false </Zero_out_perimeter>
    <Impose_flux> false </Impose_flux>
    <Impose_on_state_variable_integral> true </Impose_on_state_variable_integral>
  </Add_BC>
{% endfor %}
</Add_equation>

</svMultiPhysicsFile>
