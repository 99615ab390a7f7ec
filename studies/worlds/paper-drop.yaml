# The paper world with only the realistic sensor's dropped returns (5%): a diagnostic world
# (docs/results/label-free.md#track-stability), run on tuning seeds.
base: paper
lidar_dropout_probability: 0.05
