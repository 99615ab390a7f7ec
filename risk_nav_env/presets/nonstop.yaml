# RiskNav-v0 with a robot that cannot stop: the paper world and robot, everything inherited,
# except that the forward speed is bounded below, v in [0.2, 1.0] m/s (a car-like input set).
# The action's first entry maps affinely onto [v_min, v_max]. With u = 0 outside the input box,
# "brake" is no longer an escape, so the CBF-QP can be infeasible even when every h_i >= 0:
# the setting in which the volume CBF's feasibility claim can be tested (issue 12).
# Committed before its first benchmark run; its tables are reported whatever they show.
base: paper
v_min: 0.2
