# Generated from the params dataclasses by `python -m shared.docs`: the defaults of every
# section (the paper's Table 1 where it gives one). For reference only: no process loads it
# unless named with --config. Copy it to start your own config file.
bus:
  mode: peer
  listen:
  - tcp/127.0.0.1:0
  connect:
  - tcp/127.0.0.1:0
  multicast_scouting: false
  gossip_scouting: true
  shared_memory: false
  block_when_congested: true
  prefix: doorway
  robot: tb3
  router_listen:
  - tcp/127.0.0.1:0
  security:
    enabled: false
    certs_dir: ''
    connect_wait_s: 20.0
    count_denials: true
run:
  family: house
  layout_seed: 1
  layout_file: ''
  seed: 1
  start_index: -1
  window_s: 300.0
  lockstep: true
  lockstep_timeout_s: 1.0
  pipeline:
    map_to_navigator_ticks: 1
    goal_to_navigator_ticks: 1
    goal_to_sim_ticks: 1
    anchors_to_scheduler_ticks: 1
  pose_source: slam
  realtime_factor: 1.0
  sync_timeout_s: 0.5
  tick_horizon_ticks: 64
  max_degraded_ticks: 50
  max_lost_ticks: 20
  rejoin_wait_s: 60.0
  rejoin_fetch_timeout_s: 3.0
  hold_for:
  - recorder
  - slam
  - perception
  - anchors
  - mapping
  - navigator
  - scheduler
  gil_switch_interval_s: 0.001
  out_root: ''
  queue_max_per_topic: 64
robot:
  max_linear_mps: 0.26
  max_angular_rps: 1.82
  max_linear_accel_mps2: 2.5
  max_linear_decel_mps2: 2.5
  max_angular_accel_rps2: 3.2
  footprint_radius_m: 0.22
  clearance_m: 0.05
  squeeze_radius_m: 1.0
echo:
  reply: true
sim:
  tick_s: 0.1
  sensors:
    camera:
      width_px: 320
      height_px: 240
      hfov_rad: 1.047
      height_m: 0.2
      forward_m: 0.064
      every_n_ticks: 2
      near_m: 0.05
      far_m: 10.0
      depth_sigma_a_m: 0.0012
      depth_sigma_b_per_m: 0.0019
      depth_sigma_z0_m: 0.4
      shader: flat
    lidar:
      beams: 360
      every_n_ticks: 2
      angle_min_rad: 0.0
      range_min_m: 0.12
      range_max_m: 3.5
      sigma_m: 0.01
      height_m: 0.132
  odometry:
    drift: true
    linear_sigma_frac: 0.02
    angular_sigma_frac: 0.05
  scene:
    leaf_shade: 0.8
    floor_margin_m: 1.0
    ceiling: true
    ceiling_color:
    - 0.92
    - 0.92
    - 0.9
    ambient_range:
    - 0.25
    - 0.4
    sun_range:
    - 1.5
    - 3.0
    point_lights_max: 2
    point_range:
    - 2.0
    - 6.0
    point_light_z_m: 2.3
  collision_step_m: 0.005
  render_device: auto
perception:
  detector:
    confidence: 0.36
    nms_iou: 0.45
  heuristics:
    min_aspect_ratio: 0.5
    max_aspect_ratio: 6.0
    min_width_ratio: 0.04
    max_width_ratio: 0.85
    edge_margin_px: 2.0
    reject_side_touch: true
    reject_top_touch: false
    reject_bottom_touch: false
  gate:
    depth_min_m: 0.35
    depth_max_m: 10.0
    patch_scale: 0.68
    patch_min_px: 9
    patch_max_px: 81
    min_valid_samples: 4
    eta_d: 0.08
    plane_residual_m: 0.05
    eta_p: 0.2
    eta_g: 0.18
    w_plane: 0.4
    w_rmse: 0.3
    w_depth: 0.2
    w_orient: 0.1
    min_orient_score: 0.5
  position:
    band_top_frac: 0.2
    band_bottom_frac: 0.55
    strip_frac: 0.15
    strip_min_px: 3
    strip_max_px: 16
    border_margin_px: 4.0
    near_percentile: 20.0
    min_column_samples: 3
    near_tol_m: 0.25
    near_tol_rel: 0.05
    min_wall_columns: 2
    min_jamb_separation_m: 0.4
    max_jamb_separation_m: 3.0
    min_incidence_deg: 15.0
    min_opening_m: 0.4
    wall_offset_m: 0.06
  detector_weights: ''
  max_candidates: 20
slam:
  resolution_m: 0.05
  likelihood_sigma_m: 0.05
  keyframe_distance_m: 0.3
  keyframe_angle_rad: 0.5
  local_map_keyframes: 10
  min_match_score: 0.1
  loop_closing: true
  loop_search_radius_m: 3.0
  loop_min_travel_m: 6.0
  loop_chain_keyframes: 4
  loop_min_score: 0.5
  loop_gate: true
  loop_shape_from_match: true
  loop_require_refined: true
  loop_gate_chi2: 11.34
  matcher:
    linear_window_m: 0.2
    angular_window_rad: 0.15
    coarse_block_cells: 4
    max_blocks: 2000
    penalise: true
    distance_variance_penalty_m2: 0.003
    angle_variance_penalty_rad2: 0.0005
    minimum_distance_penalty: 0.5
    minimum_angle_penalty: 0.9
    refine: true
    refine_truncate_m: 0.08
    refine_prior: true
    refine_point_sigma_m: 0.02
    refine_prior_sigma_xy_m: 0.02
    refine_prior_sigma_yaw_rad: 0.02
    refine_normal_max_angle_rad: 0.6
    scan_normal_neighbours: 3
    scan_normal_gap_m: 0.15
    refine_max_iterations: 8
    min_points: 20
  loop_matcher:
    linear_window_m: 1.0
    angular_window_rad: 0.35
    coarse_block_cells: 8
    max_blocks: 2000
    penalise: false
    distance_variance_penalty_m2: 0.003
    angle_variance_penalty_rad2: 0.0005
    minimum_distance_penalty: 0.5
    minimum_angle_penalty: 0.9
    refine: true
    refine_truncate_m: 0.08
    refine_prior: false
    refine_point_sigma_m: 0.02
    refine_prior_sigma_xy_m: 0.02
    refine_prior_sigma_yaw_rad: 0.02
    refine_normal_max_angle_rad: 0.6
    scan_normal_neighbours: 3
    scan_normal_gap_m: 0.15
    refine_max_iterations: 8
    min_points: 20
  graph:
    odometry_sigma_xy_m: 0.005
    odometry_sigma_yaw_rad: 0.003
    loop_sigma_xy_m: 0.03
    loop_sigma_yaw_rad: 0.015
    loop_kernel: none
    loop_kernel_width: 3.0
    relinearize_threshold: 0.01
    closure_updates: 3
anchors:
  w_det: 0.6
  w_geo: 0.4
  match_radius_m: 0.5
  lambda_: 0.7
  beta: 0.3
  gamma: 0.98
  decay_after_misses: 5
  recent_misses: 20
  active_q: 0.6
  remove_after_misses: 80
mapping:
  occupancy:
    resolution_m: 0.05
    margin_m: 1.0
    p_hit: 0.7
    p_miss: 0.4
    clamp_min_logodds: -2.0
    clamp_max_logodds: 3.5
    ray_step_fraction: 0.5
    clear_on_max_range: true
  submaps:
    replace_m: 0.025
    replace_rad: 0.006
    reach_margin_m: 1.0
  semantic:
    rho: 0.2
    delta: 0.99
    conflict_occupancy: 0.7
    conflict_reset_value: 0.5
    footprint_radius_cells: 0
    active_threshold: 0.001
  semantic_enabled: true
  depth:
    enabled: true
    z_min_m: 0.01
    z_max_m: 0.2
    max_range_m: 3.0
    wall_band_m: 0.1
    pixel_stride: 4
    p_hit: 0.7
    p_miss: 0.4
    clamp_min_logodds: -2.0
    clamp_max_logodds: 3.5
    occupied_threshold: 0.65
  rejoin_timeout_s: 30.0
navigator:
  costmap:
    inflation_radius_m: 0.55
    cost_scaling_factor: 3.0
    occupied_threshold: 65
    unknown_traversable: true
    unknown_cost: 2.0
    neutral_cost: 50.0
    cost_factor: 0.8
  planner:
    goal_tolerance_search_m: 0.5
    start_escape_search_m: 0.5
    coarse_factor: 4
    corridor_halfwidth_blocks: 1
  rpp:
    lookahead_time_s: 1.5
    min_lookahead_m: 0.3
    max_lookahead_m: 0.9
    use_velocity_scaled_lookahead: true
    use_rotate_to_heading: true
    rotate_to_heading_min_angle_rad: 0.785
    rotate_to_heading_angular_vel_rad_s: 1.8
    use_regulated_linear_velocity_scaling: true
    regulated_linear_scaling_min_radius_m: 0.9
    regulated_linear_scaling_min_speed_m_s: 0.25
    use_cost_regulated_linear_velocity_scaling: true
    cost_scaling_dist_m: 0.6
    cost_scaling_gain: 1.0
    approach_velocity_scaling_dist_m: 0.6
    min_approach_linear_velocity_m_s: 0.05
    use_collision_detection: true
    max_allowed_time_to_collision_s: 1.0
    max_robot_pose_search_dist_m: 2.0
    use_close_tracking: true
    tracking_lookahead_factor: 0.5
    min_tracking_lookahead_m: 0.15
  recovery:
    sequence:
    - spin
    - wait
    - backup
    spin_dist_rad: 1.57
    spin_max_vel_rad_s: 1.0
    spin_min_vel_rad_s: 0.4
    spin_accel_rad_s2: 3.2
    wait_duration_s: 5.0
    backup_dist_m: 0.3
    backup_speed_m_s: 0.05
    backup_check_ahead_s: 2.0
    time_allowance_s: 10.0
  replan_period_s: 1.0
  goal_tolerance_m: 0.25
  progress_required_movement_m: 0.5
  progress_time_allowance_s: 10.0
  max_recoveries: 6
  controller_failure_tolerance_s: 0.3
  goal_timeout_s: 300.0
  default_dt_s: 0.1
  obstacle_memory_s: 5.0
scheduler:
  replan_period_s: 1.0
  switch_ratio: 1.3
  goal_match_radius_m: 1.0
  finish_within_m: 2.5
  blacklist_radius_m: 0.5
  stall_blacklist_radius_m: 2.0
  blacklist_expiry_s: 60.0
  retry_blacklisted_before_done: true
  done_confirm_s: 6.0
  on_the_way_ratio: 1.15
  progress_window_s: 30.0
  progress_min_gain_m2: 0.5
  progress_min_approach_m: 0.5
  blacklist_clear_radius_m: 1.5
  hold_anchor_bonus: true
  return_to_start: false
  frontier:
    min_frontier_size_m: 0.75
    free_threshold: 25
    fallback_min_size_m: 0.25
    bridge_cells: 1
  utility:
    strategy: doorway
    lambda_info: 1.0
    lambda_cost: 0.5
    lambda_anchor: 3.0
    tau_d_m: 2.0
    sensor_radius_m: 3.5
    retain_ratio: 1.2
    ratio_floor: 0.05
    potential_scale: 3.0
    gain_scale: 1.0
  rooms:
    doorway_min_q: 0.4
    merge_radius_m: 0.5
    cut_radius_m: 0.8
    cut_clearance_m: 0.55
    core_clearance_m: 0.5
    narrow_cuts: false
    gap_cuts: true
    gap_min_m: 0.6
    gap_max_m: 1.3
    gap_depth_m: 0.25
    min_room_m2: 1.0
    tour_exact_max: 7
    crumb_info_m2: 0.5
    crumb_ratio: 0.25
    visible_gain: true
    gain_rays: 120
    room_tour: true
    tour_step: 0.05
    room_rank_step: 0.3
  path_cost:
    downsample_cells: 4
    crop_margin_m: 0.5
    start_search_radius_m: 0.5
recorder:
  metrics:
    anchor_match_radius_m: 0.5
    coverage_thresholds:
    - 0.5
    - 0.8
    - 0.9
    - 0.95
    rpe_distance_m: 1.0
  profile: default
  mcap:
    compression: zstd
    chunk_size_bytes: 1048576
    flush_period_s: 1.0
    exclude_topics: []
    max_bytes: 2147483648
  foxglove:
    enabled: true
    map_period_s: 1.0
    trajectory_period_s: 1.0
    jpeg_quality: 80
    depth_period_s: 1.0
    depth_stride: 2
  live:
    enabled: false
    host: 127.0.0.1
    port: 8765
    backlog_messages: 1024
  ground_truth_timeout_s: 10.0
  finish_wait_s: 10.0
  status_timeout_s: 2.0
  max_pending_per_topic: 4096
  slice_s: 0.05
  niceness: 10
