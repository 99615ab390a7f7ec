"""Experiments built on the evaluation: sweeps, the demo, the kernel warm-up.

- :mod:`agents.experiments.sweep`: a grid of env / filter / benchmark overrides x methods x
  seeds, resumable, on any engine (``risknav sweep``);
- :mod:`agents.experiments.demo`: the small paper benchmark with its table and Figures 2-3
  (``risknav demo``);
- :mod:`agents.experiments.warm_up`: compile the numba kernels once (``risknav warm-up``).
"""
