# risknav sweep configs/sweeps/paper-noise.yaml: how the paper world's lidar range noise affects
# the proposed filter against Compared method 1 (no conformal inflation). Small on purpose
# (3 points x 2 methods x 10 trials: about a minute on one core); raise `trials` for a study.
# Format: see agents/experiments/sweep.py (or the README, "Running on Ray / sweeps").
name: paper-noise
config: paper
methods: [proposed, no-cp]
trials: 10
seed: 0
# The paper calibration was made at the paper world's noise: at the other noise levels it is a
# calibration of another world, which the wrapper refuses unless told this is such a study.
benchmark:
  calibration_world: any
sweep:
  # m, scale of the exponential range noise (the paper world's value: 0.667)
  env.range_noise_scale: [0.33, 0.667, 1.0]
