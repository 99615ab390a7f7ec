"""Compile every numba kernel once into numba's on-disk cache (``make test`` runs it first).

On a fresh checkout nothing is cached, and the test suite's worker processes (process pools,
Ray workers) would each compile the same kernels at once. This compiles them serially in one
process: the filter's stack (:func:`safety_filter.filter.warm_up`), its batch kernels, point
clustering, and the env's ray casting and collision checks, through a few real steps.
"""

from __future__ import annotations

import time

import gymnasium as gym
import numpy as np

import risk_nav_env  # noqa: F401  (registers the envs)
from safety_filter import CPVolumeCBFFilter, CPVolumeCBFWrapper
from safety_filter.filter import warm_up


def main() -> None:
    """Warm every kernel; print how long it took."""
    start = time.perf_counter()
    warm_up()
    for env_id, preset in (("RiskNav-v0", "recommended"), ("RiskNav-Dynamic-v0", "predictive")):
        env = CPVolumeCBFWrapper(gym.make(env_id), config=preset)
        _, info = env.reset(seed=0)
        for _ in range(3):
            _, _, _, _, info = env.step(np.array([0.5, 0.0], dtype=np.float32))
        filt = CPVolumeCBFFilter(config="paper")
        states = np.stack([info["robot_state"]] * 2)
        points = [info["point_cloud"]] * 2
        labels = [info["point_labels"]] * 2
        filt.filter_point_cloud_batch(states, points, labels, np.array([[0.5, 0.0]] * 2))
        keep = info["point_labels"] >= 0
        filt.filter_point_cloud(info["robot_state"], info["point_cloud"][keep], None, [0.5, 0.0])
        env.close()
    print(f"numba kernels compiled or loaded in {time.perf_counter() - start:.1f} s")


if __name__ == "__main__":
    main()
