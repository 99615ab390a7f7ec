# The paper world with only the realistic sensor's spurious returns (1%): a diagnostic world
# (docs/results/label-free.md#track-stability), run on tuning seeds.
base: paper
lidar_spurious_probability: 0.01
