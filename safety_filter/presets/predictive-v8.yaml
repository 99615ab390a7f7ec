# Filter preset predictive-v8: predictive-v6 with a look-ahead not told the env's law
# (prediction: walls-reach). predictive-v6 and every earlier version moved each tracked region at
# constant velocity and reflected it off the arena border exactly as RiskNav-Dynamic-v0 moves its
# obstacles. Here the arena walls are a known map and nothing more: per track, a constant
# velocity or a constant turn rate (the smaller BIC over its window); from the first look-ahead
# step at which a centre's path leaves the arena, its region stays at that contact point and
# grows by the track's speed times the time since the contact (plus two steps), so whatever the
# obstacle does at a wall at up to its speed (reflect, slide, stop, turn back) is covered.
# Nothing of the env's motion model or of its obstacles' velocities is read. (predictive-v7, the
# 'walls' prediction alone, a centre stopping at the wall, was a candidate that did not ship.)
# Tuning seeds 8,998,000..8,998,299 in the dynamic, random-walk, stop-and-go and crowd worlds
# (300 each), predictive-v6's calibration for both: collisions 4 against v6's 5 in 1,200 (only
# it 3 / only v6 4), goals 1,162 against 1,170 (15 / 23, exact McNemar p = 0.26).
# The only definition of this preset: every key is listed, and it never changes meaning
# (a change is a new version). The 'calibration' named is the one made for the dynamic world;
# the wrappers pick the one made for the env's world.
qp:  # the paper's CBF-QP, its fallback and its solver
  kappa_obstacle: 3.3  # 1/s, class-K gain kappa_i of the collision CBFs
  kappa_volume: 1.1  # 1/s, class-K gain kappa_v of the volume CBF
  gamma_0: 1.2  # h_i = gamma_i - gamma_0 (gamma > 1: robot and obstacle disjoint)
  volume_0: 0.01  # (m/s)(rad/s), h_v = V - V_0
  qp_weight: [1.0, 0.1]  # M = diag(w_v, w_omega) of ||u - u_ref||_M^2
  volume_cbf: true  # the volume-CBF row; False is the paper's Compared method 2
  fallback: relaxed  # when the QP is infeasible: least-violating input, or u = 0
  backend: native  # safety_filter.backends: "native", "osqp", "clarabel", "scs"
calibration:  # the conformal factors
  inflate: true  # conformal inflation; False is the paper's Compared method 1 (Delta = 1)
  calibration: dynamic-predictive-v8  # shipped name or JSON path; None: use `delta`
  delta: null  # explicit Delta (only without a calibration); None: 1
  calibration_mode: mondrian  # one Delta, or one per group (distance x hits)
  part_group: false  # mondrian: the cut parts (split_covering) get a group of their own
  conformal_variant: marginal  # the calibration's quantile: "marginal" or "conditional"
  confidence_delta: null  # conditional: P(coverage < 1 - alpha) over draws
perception:  # labels and fits (must match the calibration's; the filter checks)
  perception: segments  # the sensor's labels, or label-free "segments"
  min_semi_axis: 0.2  # m, floor on fitted semi-axes; None: the calibration's
  ray_window: 2  # rays each side in the minimum filter of ranges (0: raw hits)
  fusion_scans: 0  # previous scans fused (moved with their tracks' velocities; 0: off)
  fit_depth: 1.0  # m, an obstacle's outermost hits add points this far behind them
  fit_depth_along: view  # behind along "ray" (their own rays) or "view" (mean bearing)
  segment_gap_widths: 0.0  # label-free: hits this many robot widths apart always break (0: off)
  free_space_gate: 0.0  # m, label-free: drop new hits in the last scan's free space (0: off)
  split_covering: 0  # label-free: cut fits that contain the robot, this deep (0: off)
  segment_bridge: 0  # label-free: rays without return a segment may span (0: off)
rows:  # rows robust to scan-to-scan jitter of h, wall rows, return rows
  robust_rows: true  # also require h_i + dt L_g h_i u >= eps (eps: calibrated bound)
  jitter_margin: null  # eps; None: the calibration's conformal jitter bound
  workspace_rows: true  # keep-in CBF rows for the workspace walls (the env's arena)
  return_rows: false  # also a CBF row per angular sector for its nearest raw return
  return_margin: 0.1  # m, each return is moved this far toward the robot for its row
  return_sectors: 16  # sectors around the robot, one return row each at most
  swallowed_returns: false  # rows of the returns of any fit whose region covers the robot
deadlock:  # detection and the circulation escape
  deadlock: circulation  # "none" or "circulation"
  deadlock_window: 2.0  # s, no progress for this long (while filtered) is a deadlock
  deadlock_distance: 0.15  # m, "no progress": net displacement over the window below this
  escape_duration: 2.5  # s, how long the circulation reference replaces u_ref
  escape_speed: 0.5  # m/s, forward speed of the circulation reference
  escape_gain: 2.0  # 1/s, heading gain of the circulation reference
  deadlock_yield: true  # steps spent giving way to a moving obstacle are no deadlock
tracking:  # moving obstacles' tracks, velocities and predicted regions
  motion: tracked  # "static" (the paper) or "tracked": velocities, prediction, dh/dt
  track_window: 25  # scans in each track's velocity fit (motion "tracked")
  max_obstacle_speed: 2.0  # m/s, velocity estimates are capped at this speed
  track_min_sightings: 2  # a track's velocity is used once it was seen this often
  track_shrinkage: 0.6  # s^2, (centre noise / prior speed)^2: slopes pulled toward 0
  sweep_horizon: 0.0  # s, a moving obstacle's region also covers its path this far ahead
  prediction: walls-reach  # the look-ahead's: "reflect", "walls" or "walls-reach" (docs)
  restart_inherit: 1.0  # m, label-free: a restarted track hands on its velocity (0: off)
evasion:  # the look-ahead evasive reference
  evasion_horizon: 3.0  # s, look-ahead of the evasive reference (0: off)
  evasion_exact_distance: true  # the evasion's contact test: exact disc-ellipse distance
  horizon_calibration: null  # multi-step regions of the look-ahead (None: off)
gatekeeper:  # backup maneuvers that certify the filtered input
  gatekeeper: true  # apply the QP's input only if a backup maneuver after it stays clear
  gatekeeper_horizon: 0.0  # s, how long the backups must stay clear (0: evasion_horizon)
  gatekeeper_fit_fallback: true  # no backup clear of the regions: certify on the fits
  gatekeeper_velocity_error: 0.0  # m/s, regions grow this fast over the look-ahead
  gatekeeper_least_violation: true  # every backup in contact: follow the one reaching least deep
trap:  # the escape planned when the evasion keeps retreating
  trap_horizon: 8.0  # s, look-ahead of the escape planned when retreating (0: off)
  trap_window: 1.0  # s, the evasion retreats this long in a row before one is planned
  trap_min_clear: 6.0  # s, an escape is committed to only if it stays clear this long
  trap_replan: true  # an escape that stops being clear is replanned at once (no window)
