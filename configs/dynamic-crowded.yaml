# A dynamic world not tuned for, committed before its first run: RiskNav-Dynamic-v0
# (configs/dynamic.yaml) with more and faster obstacles, 8-12 of them (6-10 there) moving at
# 0.2-0.5 m/s (0.1-0.4 there); everything else inherited. No calibration ships for it: the
# benchmark reads the dynamic world's (`--calibration dynamic`), so its conformal factors are
# used off the world they were calibrated in, and the prediction regions' coverage is not
# guaranteed here.
#   risknav benchmark --config configs/dynamic-crowded.yaml --calibration dynamic \
#       --methods predictive,predictive-no-trap,recommended --trials 1000 --seed 0 --workers 2 \
#       --out results/dynamic_crowded_1000
base: paper
num_obstacles_min: 8
num_obstacles_max: 12
obstacle_speed_min: 0.2
obstacle_speed_max: 0.5
obstacle_motion: constant_velocity
