"""Policies, RL training, evaluation and benchmarks, calibration, experiments, the ``risknav`` CLI.

Subpackages by role, each importing only those below it (``tests/test_import_layering.py``):

- :mod:`agents.policies`: the go-to-goal law, learned-policy wrappers (PPO, residual) and the
  pickle-free policy format (the bottom: imports no other part of ``agents``);
- :mod:`agents.evaluation`: the evaluation loop and the benchmark's methods, the benchmark
  harness, the engines (local, Ray), run folders and their provenance, latency, figures; with
  :mod:`agents.validation`, the checks of user input the library shares with the CLI;
- :mod:`agents.calibration`: conformal calibration data (random poses, closed loop);
- :mod:`agents.rl`: training (SB3), the shield and residual VecEnvs, Lagrangian learners;
- :mod:`agents.experiments`: sweeps, the demo, the kernel warm-up;
- :mod:`agents.cli`: the ``risknav`` command line, on top.

The flat module paths of 0.2.0 (``agents.benchmark``, ``agents.training``, ...) still import, with
a ``DeprecationWarning``, until 0.4.0 (:mod:`agents._moved`).
"""
