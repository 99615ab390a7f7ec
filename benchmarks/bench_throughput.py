"""Training throughput, shielded against unshielded: what RL users wait for (a benchmark).

Usage: ``python benchmarks/bench_throughput.py [--timesteps 20000] [--loop-steps 3000]
[--out results/throughput]``. Two tables, same machine, same run:

- SB3 PPO with 4 envs (``DummyVecEnv``, ``configs/ppo.yaml``, the settings of ``risknav train``):
  environment steps per second of ``model.learn``, unshielded and shielded through
  :class:`~agents.rl.sb3_shield.ShieldedVecEnv` with the paper and the recommended preset (as
  ``risknav train --shielded [--shield paper]`` trains).
- A plain vector loop (random forward-biased actions, 4 sub-envs of ``gym.make_vec``): steps per
  second unshielded, with one ``CPVolumeCBFWrapper`` per sub-env, and with one
  ``CPVolumeCBFVectorWrapper`` filtering all sub-envs in one batch; paper and recommended presets.

Every compiled kernel is warmed up first (``safety_filter.filter.warm_up``); the configurations
take turns in the order listed, so slow drifts of machine load hit all of them.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def sb3_steps_per_s(shield: str | None, timesteps: int, seed: int) -> float:
    """Steps/s of ``risknav train``'s PPO (4 envs, no evaluation, no TensorBoard log) for
    ``timesteps`` steps; ``shield``: None (unshielded), "paper" or "recommended"."""
    from agents.rl.training import TrainSettings, train_ppo

    settings = TrainSettings(config="configs/ppo.yaml", timesteps=timesteps, seed=seed,
                             shielded=shield is not None, shield=shield or "recommended",
                             eval_freq=0, tensorboard=False)
    with tempfile.TemporaryDirectory() as tmp:
        train_ppo(settings, tmp, progress=False)
        meta = json.loads((Path(tmp) / "train.json").read_text())
    return float(meta["steps_per_s"])


def loop_steps_per_s(mode: str, preset: str, steps: int, n_envs: int, seed: int) -> float:
    """Steps/s (over all sub-envs) of a plain vector loop; ``mode``: none, per-env, batched."""
    import gymnasium as gym

    import risk_nav_env  # noqa: F401 - registers RiskNav-v0
    from agents.evaluation import resolve_calibration
    from safety_filter import CPVolumeCBFVectorWrapper, CPVolumeCBFWrapper

    cal = resolve_calibration()
    kwargs = cal.wrapper_kwargs(preset)
    wrappers = [lambda env: CPVolumeCBFWrapper(env, config=preset, **kwargs)] if (
        mode == "per-env") else None
    envs = gym.make_vec("RiskNav-v0", num_envs=n_envs, vectorization_mode="sync",
                        wrappers=wrappers, config="paper")
    if mode == "batched":
        envs = CPVolumeCBFVectorWrapper(envs, config=preset, **kwargs)
    rng = np.random.default_rng(seed)
    envs.reset(seed=seed)
    actions = rng.uniform(-1, 1, (steps, n_envs, 2)).astype(np.float32)
    actions[..., 0] = 0.5 + 0.5 * np.abs(actions[..., 0])
    start = time.perf_counter()
    for k in range(steps):
        envs.step(actions[k])
    wall = time.perf_counter() - start
    envs.close()
    return steps * n_envs / wall


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="bench_throughput", description=__doc__.split("\n")[0])
    parser.add_argument("--timesteps", type=int, default=20_000, help="PPO steps per run (20000)")
    parser.add_argument("--loop-steps", type=int, default=3000, help="vector steps per run (3000)")
    parser.add_argument("--envs", type=int, default=4, help="sub-envs (4)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None, help="write throughput.{json,md} here")
    args = parser.parse_args(argv)
    from safety_filter.filter import warm_up

    warm_up()
    loop = {}
    for mode, preset in (("none", "-"), ("per-env", "paper"), ("batched", "paper"),
                         ("per-env", "recommended"), ("batched", "recommended")):
        loop[f"{mode}/{preset}"] = loop_steps_per_s(mode, preset if preset != "-" else "paper",
                                                    args.loop_steps, args.envs, args.seed)
        print(f"loop {mode:8s} {preset:12s} {loop[f'{mode}/{preset}']:8.0f} steps/s", flush=True)
    sb3 = {}
    for shield in (None, "paper", "recommended"):
        key = shield or "unshielded"
        sb3[key] = sb3_steps_per_s(shield, args.timesteps, args.seed)
        print(f"sb3 {key}: {sb3[key]:.0f} steps/s", flush=True)
    base = loop["none/-"]
    lines = [
        f"SB3 PPO, {args.envs} envs (DummyVecEnv, configs/ppo.yaml), {args.timesteps} steps:",
        "",
        "| training | steps/s | vs unshielded |",
        "|---|---|---|",
        f"| unshielded | {sb3['unshielded']:.0f} | 1.00 |",
        *(f"| shielded ({p} preset, ShieldedVecEnv: one batch) | {sb3[p]:.0f} | "
          f"{sb3[p] / sb3['unshielded']:.2f} |" for p in ("paper", "recommended")),
        "",
        f"Plain vector loop, {args.envs} sub-envs of `gym.make_vec`, {args.loop_steps} steps:",
        "",
        "| filter | preset | steps/s | vs unshielded |",
        "|---|---|---|---|",
    ]
    for key, value in loop.items():
        mode, preset = key.split("/")
        label = {"none": "none (unshielded)", "per-env": "CPVolumeCBFWrapper per sub-env",
                 "batched": "CPVolumeCBFVectorWrapper (one batch)"}[mode]
        lines.append(f"| {label} | {preset} | {value:.0f} | {value / base:.2f} |")
    table = "\n".join(lines)
    print("\n" + table)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "throughput.json").write_text(json.dumps(
            {"sb3": sb3, "loop": loop, "settings": vars(args) | {"out": str(args.out)},
             "machine": {"platform": platform.platform(), "python": platform.python_version()}},
            indent=2) + "\n")
        (args.out / "throughput.md").write_text(
            "# Training throughput\n\n`python benchmarks/bench_throughput.py "
            f"--timesteps {args.timesteps} --loop-steps {args.loop_steps} --out {args.out}`\n\n"
            + table + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
