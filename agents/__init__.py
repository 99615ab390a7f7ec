"""Policies (go-to-goal law, PPO), training, evaluation, benchmarks and the ``risknav`` CLI."""
