# The benchmark's methods (`risknav benchmark --methods NAME,...`): how the policy's actions
# reach the env. Each filtered method is a filter preset plus overrides, as data:
#
#   NAME:
#     label: the name in tables and figures
#     preset: a versioned preset id (safety_filter/presets/<id>.yaml), or a bare name, which
#       follows its family's newest version (resolved when the method runs, and recorded)
#     overrides: FilterConfig keys changed from the preset, in their sections (optional)
#     calibration_loop: "any" for a method that changes the closed loop of the preset's
#       calibration: an ablation, the same factors, no guarantee (optional; default "match")
#
# and an unfiltered one is `filtered: false` with a label. Read by agents/evaluation/episodes.py
# (`METHODS`, in this order); every key is checked when it loads. Every method but the bare
# names `recommended` and `predictive` pins a versioned preset, so that a method name, like a
# preset id, keeps its meaning (these re-run the tables made with them).

# The paper's Table 1 and this package's recommended stack.
recommended:
  label: Recommended (this package; label-free)
  preset: recommended
recommended-v1:
  label: Recommended v1 (the sensor's obstacle labels)
  preset: recommended-v1
recommended-v2:
  label: Recommended v2 (label-free, relaxed fallback)
  preset: recommended-v2
recommended-v3:
  label: Recommended v3 (label-free, held fallback)
  preset: recommended-v3
recommended-v4:
  label: Recommended v4 (label-free, gap cap and swallowed returns)
  preset: recommended-v4
recommended-v5:
  label: Recommended v5 (label-free, the free-space gate)
  preset: recommended-v5
recommended-v6:
  label: Recommended v6 (label-free, fits over the robot cut apart)
  preset: recommended-v6
recommended-v7:
  label: Recommended v7 (label-free, the cut parts calibrated apart)
  preset: recommended-v7
recommended-v8:
  label: Recommended v8 (label-free, the conditional quantile)
  preset: recommended-v8
recommended-v9:
  label: Recommended v9 (label-free, segments across a dropped return)
  preset: recommended-v9
# A setting not in a preset yet, with the preset's calibration (calibration_loop "any": its
# factors were not drawn in this loop): rows of single returns beside the fits.
recommended-return-rows:
  label: Recommended v3 with return rows (no calibration of its own)
  preset: recommended-v3
  overrides: {rows: {return_rows: true}}
  calibration_loop: any
# The tuning study of split_covering before recommended-v6 had calibrations of its own.
recommended-v5-split:
  label: Recommended v5 with covering fits cut (no calibration of its own)
  preset: recommended-v5
  overrides: {perception: {split_covering: 4}}
  calibration_loop: any
proposed:
  label: Proposed (CP + volume CBF)
  preset: paper
no-cp:
  label: Compared 1 (no CP, Delta = 1)
  preset: paper
  overrides: {calibration: {inflate: false}}
no-volume:
  label: Compared 2 (no volume CBF)
  preset: paper
  overrides: {qp: {volume_cbf: false}}
unfiltered:
  label: Unfiltered
  filtered: false

# Ablations of the recommended stack (one component off each; same calibration).
recommended-no-volume:
  label: Recommended v1 without the volume CBF
  preset: recommended-v1
  overrides: {qp: {volume_cbf: false}}
  calibration_loop: any
recommended-no-robust:
  label: Recommended v1 without jitter-robust rows
  preset: recommended-v1
  overrides: {rows: {robust_rows: false}}
  calibration_loop: any
recommended-no-deadlock:
  label: Recommended v1 without deadlock handling
  preset: recommended-v1
  overrides: {deadlock: {deadlock: none}}
  calibration_loop: any
recommended-marginal:
  label: Recommended v1 with one pooled Delta (no groups)
  preset: recommended-v1
  overrides: {calibration: {calibration_mode: marginal}}
  calibration_loop: any

# Moving obstacles: the recommended stack with tracks, one-step prediction regions,
# time-varying rows, the look-ahead evasion, the gatekeeper with its fit fallback and the
# planned escape (preset "predictive"); it without the volume CBF; it without the planned
# escape (before trap_horizon), and that with giving way to a moving obstacle counted toward
# deadlocks (before deadlock_yield); it with velocities over 15 sightings, not 25
# ("predictive-v2"), and that before the evasion's exact contact test
# ("predictive-scaled-evasion"); the preset before its view fits and shrunk velocities
# ("predictive-v1"), and that one before the fit fallback, before the gatekeeper (evasive
# reference only, every track's velocity used) and before the evasion. Every method that
# changes its preset's closed loop uses the preset's calibration with calibration_loop "any"
# (no guarantee for its factors there; each one is an ablation).
predictive:
  label: Predictive (tracks + time-varying rows + evasion + gatekeeper + escape; label-free)
  preset: predictive
predictive-v3:
  label: Predictive v3 (the sensor's obstacle labels)
  preset: predictive-v3
predictive-v4:
  label: Predictive v4 (label-free segments and tracks)
  preset: predictive-v4
predictive-v5:
  label: Predictive v5 (label-free, restarted tracks keep their velocity)
  preset: predictive-v5
predictive-v6:
  label: Predictive v6 (label-free, the least deep backup when all are in contact)
  preset: predictive-v6
predictive-v8:
  label: Predictive v8 (label-free, a look-ahead not told the env's law)
  preset: predictive-v8
predictive-no-volume:
  label: Predictive v3 without the volume CBF
  preset: predictive-v3
  overrides: {qp: {volume_cbf: false}}
  calibration_loop: any
predictive-no-trap:
  label: Predictive without the planned escape (before trap_horizon)
  preset: predictive-v3
  overrides: {trap: {trap_horizon: 0.0}}
  calibration_loop: any
predictive-no-yield:
  label: Predictive, giving way counted toward deadlocks (before yield)
  preset: predictive-v3
  overrides: {trap: {trap_horizon: 0.0}, deadlock: {deadlock_yield: false}}
  calibration_loop: any
predictive-v2:
  label: Predictive with velocities over 15 sightings (before 25)
  preset: predictive-v2
predictive-scaled-evasion:
  label: Predictive, the evasion on scaled regions (before exact)
  preset: predictive-v2
  overrides: {evasion: {evasion_exact_distance: false}}
  calibration_loop: any
predictive-v1:
  label: Predictive before view fits and shrunk velocities
  preset: predictive-v1
predictive-no-fit-fallback:
  label: Predictive, backups certified on the regions only
  preset: predictive-v1
  overrides: {gatekeeper: {gatekeeper_fit_fallback: false}}
  calibration_loop: any
predictive-no-gatekeeper:
  label: Predictive without the gatekeeper (evasive reference only)
  preset: predictive-v1
  overrides: {gatekeeper: {gatekeeper: false}, tracking: {track_min_sightings: 2}}
  calibration_loop: any
predictive-no-evasion:
  label: Predictive without the look-ahead evasion
  preset: predictive-v1
  overrides: {evasion: {evasion_horizon: 0.0}, gatekeeper: {gatekeeper: false},
              tracking: {track_min_sightings: 2}}
  calibration_loop: any
predictive-v5-split:
  label: Predictive v5 with covering fits cut (no calibration of its own)
  preset: predictive-v5
  overrides: {perception: {split_covering: 4}}
  calibration_loop: any
