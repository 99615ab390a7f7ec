"""A first look at the label-free perception in closed loop, on tuning seeds (not a result).

Usage: ``python studies/label_free_first_look.py --world RiskNav-Dynamic-v0
--preset predictive-v3 [--episodes 200] [--seed 7000000]``.

Written before any calibration was made with ``perception="segments"``: it relabels the world's
shipped labelled calibration for the label-free fits (its factors were not made for them: no
coverage guarantee holds; ``calibration_loop="any"``) and runs the go-to-goal law through the
labelled preset with the sensor's labels and without them, on the same seeds. Prints goal /
collision / timeout counts for both. (The label-free presets now ship their own calibrations.)
"""

from __future__ import annotations

import argparse

import gymnasium as gym

import risk_nav_env  # noqa: F401 - registers the ids
from agents.policies import GoToGoalPolicy
from safety_filter import CPVolumeCBFWrapper
from safety_filter.perception.conformal import Calibration, load_calibration

CALIBRATIONS = {("RiskNav-v0", "recommended-v1"): "paper-recommended-v1",
                ("RiskNav-Dense-v0", "recommended-v1"): "dense-recommended-v1",
                ("RiskNav-Dynamic-v0", "predictive-v3"): "dynamic-predictive-v3"}


def run(world: str, preset: str, episodes: int, seed: int, label_free: bool) -> dict[str, int]:
    name = CALIBRATIONS[(world, preset)]
    kwargs: dict = {"config": preset, "calibration": name}
    if label_free:
        from safety_filter.perception.segmentation import SETTINGS

        data = load_calibration(name).to_dict()
        data.pop("fingerprint")
        data["fit"].update(perception="segments", segmentation=SETTINGS)
        kwargs.update(perception="segments", calibration=Calibration.from_dict(data),
                      calibration_loop="any")
    out = {"goal": 0, "collision": 0, "timeout": 0}
    for k in range(episodes):
        env = CPVolumeCBFWrapper(gym.make(world), draw_overlays=False, **kwargs)
        law = GoToGoalPolicy.from_env(env)
        obs, _ = env.reset(seed=seed + k)
        while True:
            action, _ = law.predict(obs, deterministic=True)
            obs, _, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                key = ("collision" if info["collision"] else
                       "goal" if info["goal_reached"] else "timeout")
                out[key] += 1
                break
        env.close()
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--world", default="RiskNav-v0")
    parser.add_argument("--preset", default="recommended-v1")
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--seed", type=int, default=7_000_000)
    args = parser.parse_args()
    for label_free in (False, True):
        got = run(args.world, args.preset, args.episodes, args.seed, label_free)
        print(f"{args.world} {args.preset} {'segments' if label_free else 'oracle-labels'}: "
              f"{got}")


if __name__ == "__main__":
    main()
