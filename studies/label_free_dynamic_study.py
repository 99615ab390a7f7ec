"""Why the label-free perception collides more than the labelled one in RiskNav-Dynamic-v0.

A tuning study (not a result): tuning seeds 7,200,000 .. 7,209,999 only. It runs the go-to-goal
law through ``predictive-v3`` with the sensor's labels and with ``perception="segments"`` (the
shipped labelled calibration relabelled for the segments, ``calibration_loop="any"``: no
coverage claim) on the same seeds, prints the outcome counts and the seeds where only the
label-free run collides, and (``--diagnose SEED``) replays one label-free episode and logs, for
the last steps before its collision, the track ids on the colliding obstacle's rays (the env's
``info["point_labels"]``: truth, for diagnosis only), track births and deaths, and the velocity
estimate of the track against the obstacle's true velocity.

Usage::

    python studies/label_free_dynamic_study.py --episodes 300 --seed 7200000
    python studies/label_free_dynamic_study.py --diagnose 7200042
"""

from __future__ import annotations

import argparse
import json
import time

import gymnasium as gym
import numpy as np

import risk_nav_env  # noqa: F401 - registers the ids
from agents.policies import GoToGoalPolicy
from safety_filter import CPVolumeCBFWrapper
from safety_filter.perception.conformal import Calibration, load_calibration

CALIBRATIONS = {("RiskNav-v0", "recommended-v1"): "paper-recommended-v1",
                ("RiskNav-Dynamic-v0", "predictive-v3"): "dynamic-predictive-v3"}
SEEDS = range(7_200_000, 7_210_000)
#: The commit that introduced segmentation version 2 (``--v1`` reads its parent's tracker).
V2_COMMIT = "0a2af0c"


def make(world: str, preset: str, label_free: bool) -> CPVolumeCBFWrapper:
    """The wrapped env: labelled, or label-free with the relabelled calibration."""
    name = CALIBRATIONS[(world, preset)]
    # calibration_loop="any" for both: the presets' closed loop may move while other work is
    # under way; both runs then use the same loop, which is what this paired study compares.
    kwargs: dict = {"config": preset, "calibration": name, "calibration_loop": "any"}
    if label_free:
        from safety_filter.perception.segmentation import SETTINGS

        data = load_calibration(name).to_dict()
        data.pop("fingerprint")
        data["fit"].update(perception="segments", segmentation=SETTINGS)
        kwargs.update(perception="segments", calibration=Calibration.from_dict(data))
    return CPVolumeCBFWrapper(gym.make(world), draw_overlays=False, **kwargs)


def episode(env: CPVolumeCBFWrapper, seed: int, hook=None) -> tuple[str, int]:
    """Outcome and length of one go-to-goal episode."""
    if seed not in SEEDS:
        raise ValueError(f"seed {seed} is outside the tuning range of this study")
    law = GoToGoalPolicy.from_env(env)
    obs, info = env.reset(seed=seed)
    steps = 0
    while True:
        action, _ = law.predict(obs, deterministic=True)
        obs, _, terminated, truncated, info = env.step(action)
        steps += 1
        if hook is not None:
            hook(env, info, steps)
        if terminated or truncated:
            return ("collision" if info["collision"] else
                    "goal" if info["goal_reached"] else "timeout"), steps


def run(world: str, preset: str, episodes: int, seed: int, label_free: bool) -> dict[int, str]:
    """Outcome per seed."""
    env = make(world, preset, label_free)
    out = {s: episode(env, s)[0] for s in range(seed, seed + episodes)}
    env.close()
    return out


def diagnose(world: str, preset: str, seed: int, last: int = 30) -> list[str]:
    """Replay one label-free episode; log its last ``last`` steps (truth, for diagnosis only).

    Per step, for the obstacle hit at the end (least true scaling factor at the collision): its
    distance, true velocity, the track ids on its rays (with ray counts), for each such track
    its age in scans, its velocity estimate in the rows and the other obstacles whose rays it
    also holds (a merge); the tracks born and deleted in that scan.
    """
    env = make(world, preset, True)
    sf = env.safety_filter
    log: list[dict] = []
    state = {"prev": None, "born": {}, "ids": set()}

    def hook(env, info, step):
        prev = state["prev"]
        state["prev"] = info
        res = env.last_result
        tracks = set(sf._segments._ids)
        born, died = tracks - state["ids"], state["ids"] - tracks
        state["ids"] = tracks
        for t in born:
            state["born"][t] = step
        base = env.unwrapped
        truth_state = info["robot_state_true"]
        log.append({"step": step, "truth": None if prev is None else
                    np.asarray(prev["point_labels"]), "ray": res.ray_labels,
                    "labels": res.labels, "vel": res.velocities,
                    "true_vel": np.asarray(info["obstacle_velocities"]).copy(),
                    "gamma": base._collides.gamma(truth_state).copy(),
                    "born": sorted(born), "died": sorted(died), "status": res.status,
                    "born_at": dict(state["born"])})

    outcome, steps = episode(env, seed, hook)
    env.close()
    lines = [f"seed {seed}: {outcome} after {steps} steps"]
    k = int(np.argmin(log[-1]["gamma"]))
    for row in log[-last:]:
        truth, ray = row["truth"], row["ray"]
        if truth is None or ray is None:
            continue
        mine = ray[truth == k]
        ids, counts = np.unique(mine[mine >= 0], return_counts=True)
        parts = []
        for t, c in zip(ids.tolist(), counts.tolist(), strict=True):
            others = sorted(set(truth[(ray == t) & (truth != k)].tolist()))
            j = np.flatnonzero(row["labels"] == t)
            v = row["vel"][j[0]] if j.size and row["vel"] is not None else np.full(2, np.nan)
            age = row["step"] - row["born_at"].get(t, 0)
            parts.append(f"t{t}x{c} age{age} v=({v[0]:+.2f},{v[1]:+.2f})"
                         + (f" +obs{others}" if others else ""))
        tv = row["true_vel"][k]
        lines.append(f"  {row['step']:4d} g={row['gamma'][k]:.2f} rays={int((truth == k).sum())}"
                     f" true v=({tv[0]:+.2f},{tv[1]:+.2f}) | {'; '.join(parts) or 'unseen'}"
                     f" | born {row['born']} died {row['died']} {row['status']}")
    return lines


def velocity_errors(world: str, preset: str, episodes: int, seed: int, label_free: bool,
                    radius: float = 3.0) -> dict[str, float]:
    """Open-loop quality of the tracks: velocity error of each obstacle near the robot.

    For every step and every obstacle hit within ``radius`` m of the robot, the error of the
    velocity in the rows of the fit holding most of its hits (truth, for diagnosis only); the
    share of those with an error above 0.5 m/s, and among them the share whose fit also holds
    another obstacle's hits (merged) or whose obstacle's hits are spread over several fits.
    """
    env = make(world, preset, label_free)
    errors, merged, spread = [], [], []
    prev: dict = {}

    def hook(env, info, step):
        res = env.last_result
        truth = np.asarray(prev["info"]["point_labels"])
        ray = res.ray_labels if label_free else truth
        pts = np.asarray(prev["info"]["point_cloud"])
        pos = np.asarray(prev["info"]["robot_state"])[:2]
        vel = np.asarray(prev["info"]["obstacle_velocities"])
        prev["info"] = info
        if res.velocities is None:
            return
        for k in np.unique(truth[truth >= 0]):
            mine = truth == k
            if np.hypot(*(pts[mine] - pos).T).min() > radius:
                continue
            ids, counts = np.unique(ray[mine], return_counts=True)
            t = ids[np.argmax(counts)]
            j = np.flatnonzero(res.labels == t)
            if not j.size:
                continue
            errors.append(float(np.hypot(*(res.velocities[j[0]] - vel[k]))))
            merged.append(bool(((ray == t) & ~mine & (truth >= 0)).any()))
            spread.append(ids.size > 1)

    for s in range(seed, seed + episodes):
        prev["info"] = None
        if s not in SEEDS:
            raise ValueError(f"seed {s} is outside the tuning range of this study")
        law = GoToGoalPolicy.from_env(env)
        obs, prev["info"] = env.reset(seed=s)
        while True:
            action, _ = law.predict(obs, deterministic=True)
            obs, _, terminated, truncated, info = env.step(action)
            hook(env, info, 0)
            if terminated or truncated:
                break
    env.close()
    e, m, sp = np.array(errors), np.array(merged), np.array(spread)
    big = e > 0.5
    return {"samples": int(e.size), "rms": float(np.sqrt(np.mean(e**2))),
            "p95": float(np.quantile(e, 0.95)), "over_0.5": float(big.mean()),
            "of_which_merged": float(m[big].mean()) if big.any() else 0.0,
            "of_which_spread": float(sp[big].mean()) if big.any() else 0.0,
            "merged": float(m.mean()), "spread": float(sp.mean())}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--world", default="RiskNav-Dynamic-v0")
    parser.add_argument("--preset", default="predictive-v3")
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--seed", type=int, default=7_200_000)
    parser.add_argument("--only", choices=("labelled", "free", "both"), default="both")
    parser.add_argument("--out", default=None, help="JSON file for the per-seed outcomes")
    parser.add_argument("--diagnose", type=int, nargs="*", default=None,
                        help="replay these seeds label-free and log the steps before the end")
    parser.add_argument("--velocity-errors", type=int, default=0,
                        help="episodes of the open-loop velocity-error summary (both runs)")
    parser.add_argument("--last", type=int, default=30, help="steps logged by --diagnose")
    parser.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                        help="override segmentation SETTINGS for a candidate (tuning only)")
    parser.add_argument("--v1", action="store_true", help="the version-1 tracker (before)")
    args = parser.parse_args()
    from safety_filter.perception.segmentation import SETTINGS

    if args.v1:
        # The version-1 tracker, read from git (the commit before version 2), for the paired
        # before/after counts; its settings as the filter recorded them.
        import subprocess
        import types

        import safety_filter.perception.segmentation as seg

        source = subprocess.run(["git", "show", f"{V2_COMMIT}^:safety_filter/perception/"
                                 "segmentation.py"], capture_output=True, text=True,
                                check=True).stdout
        old = types.ModuleType("_segmentation_v1")
        exec(compile(source, "segmentation_v1.py", "exec"), old.__dict__)  # noqa: S102
        seg.SegmentTracker = old.SegmentTracker
        SETTINGS.clear()
        SETTINGS.update({"version": 1, "incidence_deg": 10.0, "quantile": 0.99, "gate": 0.5,
                         "max_misses": 10})
    for item in args.set:
        key, value = item.split("=", 1)
        if key not in SETTINGS:
            raise SystemExit(f"unknown segmentation setting {key!r}")
        kind = type(SETTINGS[key])
        SETTINGS[key] = (value == "True") if kind is bool else kind(value)
    if args.velocity_errors:
        for label_free in {"labelled": (False,), "free": (True,),
                           "both": (False, True)}[args.only]:
            got = velocity_errors(args.world, args.preset, args.velocity_errors, args.seed,
                                  label_free)
            print(f"{'free' if label_free else 'labelled'}: "
                  + ", ".join(f"{k} {v:.3g}" for k, v in got.items()), flush=True)
        return
    if args.diagnose:
        for s in args.diagnose:
            print("\n".join(diagnose(args.world, args.preset, s, args.last)), flush=True)
        return
    if not (args.seed in SEEDS and args.seed + args.episodes - 1 in SEEDS):
        raise SystemExit("seeds outside 7,200,000 .. 7,209,999")
    res = {}
    for label_free in {"labelled": (False,), "free": (True,), "both": (False, True)}[args.only]:
        t0 = time.time()
        got = run(args.world, args.preset, args.episodes, args.seed, label_free)
        key = "free" if label_free else "labelled"
        res[key] = got
        counts = {k: sum(v == k for v in got.values()) for k in ("goal", "collision", "timeout")}
        print(f"{args.world} {args.preset} {key}: {counts} ({time.time() - t0:.0f} s)",
              flush=True)
    if "free" in res:
        only = sorted(s for s, v in res["free"].items() if v == "collision"
                      and res.get("labelled", {}).get(s) != "collision")
        print("label-free-only collisions:", only)
    if args.out:
        with open(args.out, "w") as f:
            json.dump({k: {str(s): v for s, v in d.items()} for k, d in res.items()}, f)


if __name__ == "__main__":
    main()
