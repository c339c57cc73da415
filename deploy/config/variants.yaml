# Named overlays on the configuration (`--variant NAME`). Each names only the keys it changes.

# The paper's arms (Table 4): the baseline is eq. 13 with lambda_A = 0.
baseline:
  scheduler: {utility: {strategy: utility}}
proposed:
  scheduler: {utility: {strategy: doorway}}

# The paper's reduced variants (Table 5).
reduced_gate:     # depth validity only: no plane-fit, score or orientation thresholds
  scheduler: {utility: {strategy: doorway}}
  perception: {gate: {eta_p: 0.0, eta_g: 0.0, min_orient_score: 0.0}}
reduced_anchor:   # no temporal fusion: q follows the latest fused score
  scheduler: {utility: {strategy: doorway}}
  anchors: {lambda_: 0.0, beta: 1.0}

# Strict ablations.
no_gate:          # every threshold off; a plane must still be fittable to place the doorway
  scheduler: {utility: {strategy: doorway}}
  perception: {gate: {min_valid_samples: 3, eta_d: 0.0, eta_p: 0.0, eta_g: 0.0, min_orient_score: 0.0}}
no_anchor_memory: # anchors forget at the first cycle without a match
  scheduler: {utility: {strategy: doorway}}
  anchors: {lambda_: 0.0, beta: 1.0, decay_after_misses: 1, recent_misses: 0, remove_after_misses: 1}
no_semantic_layer:
  scheduler: {utility: {strategy: doorway}}
  mapping: {semantic_enabled: false}

# Classic strategies on the same stack.
nearest:
  scheduler: {utility: {strategy: nearest}}
explore_lite:     # its published rule: an aborted or stalled goal is blacklisted for good
  scheduler: {utility: {strategy: explore_lite}, blacklist_expiry_s: .inf, retry_blacklisted_before_done: false}

# Our own strategy (services/scheduler/rooms.py): rooms cut at remembered doorways, finished one
# at a time in tour order; and its ablation, rooms from the map's geometry alone.
rooms:
  scheduler: {utility: {strategy: rooms}}
rooms_geometric:
  scheduler: {utility: {strategy: rooms_geometric}}

# Localization (issue 18; docs/architecture.md "Localization (SLAM)"). By default the sim's
# wheel odometry slips and the stages work with the SLAM service's estimate (slam_drift names
# that); drift_odometry works with the slipping odometry alone, true_pose with the sim's truth
# (no drift, no SLAM: the ablation, and with sim.sensors.lidar.every_n_ticks=1 every episode
# before the defaults changed).
slam_drift:
  sim: {odometry: {drift: true}}
  run: {pose_source: slam}
drift_odometry:
  sim: {odometry: {drift: true}}
  run: {pose_source: odometry}
true_pose:
  sim: {odometry: {drift: false}}
  run: {pose_source: odometry}
