# The paper world with only the realistic sensor's pose noise (5 cm, 1 deg): a diagnostic world
# (docs/results/label-free.md#track-stability), run on tuning seeds.
base: paper
pose_noise_position: 0.05
pose_noise_heading: 0.017453292519943295
