"""Fuzz every entry point of the filter for fail-closed behaviour (issue 27's harness).

Usage: ``python studies/fuzz_fail_closed.py [--calls 1000000] [--seed 1] [--out FILE]``
(``--wrapper-steps`` for the env-level part: the per-env wrapper, the vector wrapper and the SB3
shield; ``--builds`` for fuzzed configs and calibrations).

Each call is a physical scene (a robot, nearby obstacles, a lidar scan in ray order, moving
obstacles for ``predictive``) on one of the entry points ``filter``, ``filter_point_cloud``,
``filter_batch`` and ``filter_point_cloud_batch``, for the presets ``paper``, ``recommended`` and
``predictive`` (the labelled versions the harness was first run with, fed the scan's labels, and
the label-free defaults, fed the scan alone with their calibrations' sensor), in trajectories of
consecutive calls (so fusion, tracks, segments and monitors carry state).
One call in four has one value replaced by something from the whole float range (``+-1e-320`` to
``+-1.8e308``, NaN, inf), a huge, negative, unsigned, float, bool or object label, a wrong shape
or a wrong type. Checked on every call:

- an accepted call returns a finite input inside the box;
- no status returns the reference unchanged while it violates a CBF row (rebuilt here from the
  result's ``h``, ``L_g h`` and ``dh/dt`` and from the arena's walls), except ``relaxed`` when
  braking's worst violation is at least the reference's (then the reference can be the
  least-violating input, as at a corner of the box). ``evade`` is the look-ahead's backup
  maneuver, certified by its rollout over the horizon rather than by the one-step rows: a backup
  that equals a (saturated) reference while violating a row is counted
  (``evade_backup_equals_reference``), not a failure;
- a refused call raises ``ValueError`` or ``TypeError`` only;
- a *shadow* filter that sees only the accepted calls returns exactly the same input and status
  on every accepted call (a refused call leaves no state behind);
- renaming the labels by an order-preserving map (to values up to 2**62) changes nothing.

Seeds: one generator per call, ``seed * 10**9 + call``; failures are printed with their call
index. Prints a table and writes JSON (``--out``).
"""

from __future__ import annotations

import argparse
import json
import math
import resource
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

from safety_filter import CPVolumeCBFFilter
from safety_filter.filter import STATUSES

# Pinned versions: the labelled ones the harness was first run with (it feeds them the scan's
# labels), and the label-free defaults (``perception: segments``: the scan alone, labels None).
PRESETS = ("paper-v1", "recommended-v1", "predictive-v3", "recommended-v9", "predictive-v6",
           "predictive-v8")
#: The scan's range noise: exponential with this mean (m), as in :meth:`Trajectory.scan`.
RANGE_NOISE = 2 / 3 * 0.05
#: The label-free presets' sensor (noise mean, range): their calibrations' (the filter refuses
#: a calibration made with another sensor), the paper world's lidar.
LABEL_FREE_SENSOR = (2 / 3, 8.0)
ENTRY_POINTS = ("filter", "point_cloud", "batch", "point_cloud_batch")
U_LOW, U_HIGH = np.array([-1.0, -0.5]), np.array([1.0, 0.5])
ROBOT = (0.5, 0.3)
DT = 0.1
ARENA = (0.0, 0.0, 10.0, 10.0)
RAYS = 120
MAX_RANGE = 5.0
#: Relative tolerance of the harness's own row test (it recomputes rows from the result).
ROW_TOL = 1e-6


def label_free(preset: str) -> bool:
    """Whether ``preset`` segments the scan itself (it is called with labels None)."""
    from safety_filter.config import FILTER_PRESETS

    return FILTER_PRESETS[preset].perception == "segments"


def make_filter(preset: str) -> CPVolumeCBFFilter:
    """The filter under test: the preset with its shipped calibration, the paper's box (and,
    label-free, the harness's sensor: its range noise, and ``MAX_RANGE`` marking no return)."""
    sensor = {}
    if label_free(preset):
        sensor = dict(zip(("range_noise", "max_range"), LABEL_FREE_SENSOR, strict=True))
    filt = CPVolumeCBFFilter(ROBOT, config=preset, input_low=U_LOW, input_high=U_HIGH, dt=DT,
                             **sensor)
    filt.set_workspace(ARENA)
    return filt


def extreme(rng: np.random.Generator) -> float:
    """A value from anywhere in the float range (signed), or NaN / inf."""
    pick = rng.integers(8)
    sign = rng.choice([-1.0, 1.0])
    if pick == 0:
        return float(sign * 10.0 ** rng.uniform(-320, 308.25))
    if pick == 1:
        return float(sign * 1.7976931348623157e308)
    if pick == 2:
        return float(sign * 5e-324)
    if pick == 3:
        return float(sign * 10.0 ** rng.uniform(9, 308))
    if pick == 4:
        return float("nan")
    if pick == 5:
        return float(sign * math.inf)
    if pick == 6:
        return float(sign * 10.0 ** rng.uniform(2, 5))
    return 0.0


class Trajectory:
    """A robot and a few obstacles moving continuously; each :meth:`step` gives one scene."""

    def __init__(self, rng: np.random.Generator, moving: bool) -> None:
        self.rng = rng
        self.state = np.array([*rng.uniform(1.5, 8.5, 2), rng.uniform(-np.pi, np.pi)])
        n = int(rng.integers(1, 6))
        bearing = rng.uniform(-np.pi, np.pi, n)
        dist = rng.uniform(0.9, 4.0, n)
        self.centers = self.state[:2] + dist[:, None] * np.c_[np.cos(bearing), np.sin(bearing)]
        self.radii = rng.uniform(0.15, 0.8, n)
        speed = rng.uniform(0.0, 0.5, n) if moving else np.zeros(n)
        heading = rng.uniform(-np.pi, np.pi, n)
        self.velocities = speed[:, None] * np.c_[np.cos(heading), np.sin(heading)]
        # Labels as a sensor might number them: arbitrary distinct non-negative int64 values.
        self.labels = np.sort(rng.choice(2**62, size=n, replace=False)).astype(np.int64)
        self.u = rng.uniform(U_LOW, U_HIGH)

    def step(self) -> None:
        """Move everything by one period (the robot with the last reference, clipped)."""
        v, w = np.clip(self.u, U_LOW, U_HIGH)
        th = self.state[2]
        self.state = self.state + DT * np.array([v * math.cos(th), v * math.sin(th), w])
        self.centers = self.centers + DT * self.velocities
        self.u = np.clip(self.u + self.rng.normal(0, 0.3, 2), 2 * U_LOW, 2 * U_HIGH)

    def obstacles(self) -> tuple[np.ndarray, np.ndarray]:
        shapes = np.array([np.eye(2) / r**2 for r in self.radii])
        return self.centers.copy(), shapes

    def scan(self, noise: float = RANGE_NOISE, max_range: float = MAX_RANGE
             ) -> tuple[np.ndarray, np.ndarray]:
        """A ray-ordered noisy scan from the robot centre: points (RAYS, 2), labels (RAYS,)
        (a ray without return: its point at ``max_range``, label -1)."""
        angles = self.state[2] + np.arange(RAYS) * (2 * np.pi / RAYS)
        d = np.c_[np.cos(angles), np.sin(angles)]
        rel = self.centers - self.state[:2]  # (n, 2)
        proj = d @ rel.T  # (R, n)
        disc = proj**2 - (np.sum(rel**2, axis=1) - self.radii**2)
        t = np.where(disc >= 0, proj - np.sqrt(np.maximum(disc, 0)), np.inf)
        t = np.where(t > 0, t, np.inf)
        first = np.argmin(t, axis=1)
        rng_ = t[np.arange(RAYS), first]
        hit = rng_ <= max_range
        noisy = np.where(hit, rng_ + self.rng.exponential(noise, RAYS), max_range)
        points = self.state[:2] + noisy[:, None] * d
        labels = np.where(hit, self.labels[first], -1).astype(np.int64)
        return points, labels


def corrupt(rng: np.random.Generator, args: dict) -> str:
    """Replace one value of a call's arguments by a bad one; return what was done."""
    keys = [k for k in ("state", "u_ref", "centers", "shapes", "velocities", "points", "labels")
            if args.get(k) is not None]
    key = keys[int(rng.integers(len(keys)))]
    value = np.array(args[key], copy=True)
    how = int(rng.integers(6))
    if key == "labels":
        kind = int(rng.integers(7))
        if kind == 0:
            args[key] = value.astype(np.float64) + 0.5
            return "labels:float"
        if kind == 1:
            args[key] = value > 0
            return "labels:bool"
        if kind == 2:
            bad = value.astype(np.float64)
            bad[int(rng.integers(bad.size))] = np.nan
            args[key] = bad
            return "labels:nan"
        if kind == 3:
            bad = value.astype(np.uint64)
            bad[int(rng.integers(bad.size))] = np.uint64(2**63 + int(rng.integers(1000)))
            args[key] = bad
            return "labels:uint64>=2^63"
        if kind == 4:
            args[key] = value.astype(object)
            return "labels:object"
        if kind == 5:
            args[key] = value[:-1]
            return "labels:shape"
        args[key] = value.astype(np.complex128)
        return "labels:complex"
    if how == 0 and value.size > 1:
        args[key] = value.reshape(-1)[:-1]
        return f"{key}:shape"
    if how == 1:
        args[key] = value.astype(np.complex128) + 1j
        return f"{key}:complex"
    if how == 2:
        args[key] = None if key not in ("velocities",) else "fast"
        return f"{key}:type"
    flat = value.reshape(-1).astype(np.float64)
    if key == "labels" or flat.size == 0:
        return "none"
    if key == "points" and (args.get("labels") is not None or "hits" in args):
        truth = args["labels"] if args.get("labels") is not None else args["hits"]
        hits = np.flatnonzero(np.asarray(truth) >= 0)
        index = int(rng.choice(hits)) * 2 if hits.size else 0
    else:
        index = int(rng.integers(flat.size))
    flat[index] = extreme(rng)
    args[key] = flat.reshape(value.shape)
    return f"{key}:extreme"


def _call(filt: CPVolumeCBFFilter, entry: str, args: dict) -> list:
    """Run one call; a list of results (one per robot)."""
    if entry == "filter":
        return [filt.filter(args["state"], (args["centers"], args["shapes"]), args["u_ref"],
                            velocities=args.get("velocities"))]
    if entry == "point_cloud":
        return [filt.filter_point_cloud(args["state"], args["points"], args["labels"],
                                        args["u_ref"])]
    if entry == "batch":
        return filt.filter_batch(args["states"], args["obstacles"], args["u_refs"],
                                 velocities=args.get("velocities_list"))
    return filt.filter_point_cloud_batch(args["states"], args["points_list"], args["labels_list"],
                                         args["u_refs"])


def _scene_args(tr: Trajectory, given: bool, moving: bool, free: bool = False) -> dict:
    """One robot's call: its obstacles given (``filter``) or its scan (``point_cloud``);
    ``free``: a label-free preset's scan, labels None (the true ones kept apart as ``hits``,
    which only choose the ray a corruption hits)."""
    args = {"state": tr.state.copy(), "u_ref": tr.u.copy()}
    if given:
        args["centers"], args["shapes"] = tr.obstacles()
        args["velocities"] = tr.velocities.copy() if moving else None
    else:
        args["points"], args["labels"] = tr.scan(*LABEL_FREE_SENSOR) if free else tr.scan()
        if free:
            args["hits"], args["labels"] = args["labels"], None
    return args


def _batch_args(rng: np.random.Generator, trajs: list[Trajectory], entry: str,
                moving: bool, free: bool = False) -> tuple[dict, str]:
    """Arguments of a batch call over several trajectories (one robot each), maybe corrupted."""
    parts = [_scene_args(tr, entry == "batch", moving, free) for tr in trajs]
    what = "ok"
    if rng.uniform() < 0.25:
        what = corrupt(rng, parts[int(rng.integers(len(parts)))])
    out: dict = {}
    try:
        out["states"] = np.array([p["state"] for p in parts])
        out["u_refs"] = np.array([p["u_ref"] for p in parts])
    except (TypeError, ValueError):
        out["states"] = [p["state"] for p in parts]
        out["u_refs"] = [p["u_ref"] for p in parts]
    if entry == "batch":
        out["obstacles"] = [(p["centers"], p["shapes"]) for p in parts]
        out["velocities_list"] = [p["velocities"] for p in parts] if moving else None
    else:
        out["points_list"] = [p["points"] for p in parts]
        out["labels_list"] = [p["labels"] for p in parts]
    return out, what


def rows(res, filt: CPVolumeCBFFilter, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The paper's rows ``a u <= b`` of a result: its obstacles' (from ``h``, ``L_g h`` and
    ``dh/dt``) and, with ``workspace_rows``, the arena walls' within reach (from ``ARENA``)."""
    a = -np.asarray(res.lgh, dtype=np.float64).reshape(-1, 2)
    b = filt.kappa_obstacle * np.asarray(res.h) + np.asarray(res.dh_dt)
    if filt.workspace is None:  # no wall rows (the paper preset)
        return a, b
    px, py, th = (float(v) for v in state)
    h_w = np.array([px - ARENA[0], py - ARENA[1], ARENA[2] - px, ARENA[3] - py]) - max(ROBOT)
    normals = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])
    near = h_w <= max(abs(filt.u_low[0]), abs(filt.u_high[0])) / filt.kappa_obstacle
    a_w = -np.c_[normals[near] @ [math.cos(th), math.sin(th)], np.zeros(near.sum())]
    return np.vstack([a, a_w]), np.concatenate([b, filt.kappa_obstacle * h_w[near]])


def check(res, u_ref: np.ndarray, filt: CPVolumeCBFFilter, state: np.ndarray) -> list[str]:
    """The contract of one accepted result; a list of what it broke."""
    bad = []
    u = np.asarray(res.u)
    if not (np.isfinite(u).all() and np.all(u >= filt.u_low) and np.all(u <= filt.u_high)):
        bad.append("output_outside_box")
        return bad
    if res.status not in STATUSES:
        bad.append(f"unknown_status:{res.status}")
    ref = np.clip(u_ref, filt.u_low, filt.u_high)
    # The brake is the documented fallback of every failure: never a pass-through.
    if np.array_equal(u, ref) and res.h.size and not np.array_equal(u, filt.u_stop):
        a, b = rows(res, filt, state)
        with np.errstate(all="ignore"):
            v_u, v_stop = (a @ u - b).max(), (a @ filt.u_stop - b).max()
            size = float(np.max(np.abs(a) @ np.abs(u) + np.abs(b)))
        if not (math.isfinite(v_u) and math.isfinite(v_stop)):
            bad.append(f"rows_not_finite:{res.status}")
        elif v_u > ROW_TOL * size and str(res.status) == "evade":
            # The look-ahead's backup maneuver, certified by its rollout over the horizon, not
            # by the one-step rows: counted (it can equal a saturated reference), not a failure.
            bad.append("note:evade_backup_equals_reference")
        elif v_u > ROW_TOL * size:
            # Only the relaxed fallback may hand back a violating reference, and only when it
            # is the least-violating input (its worst violation no larger than braking's).
            if str(res.status) != "relaxed" or v_u > v_stop + ROW_TOL * size:
                bad.append(f"reference_violates_row:{res.status}")
    return bad


def _same(a: list, b: list) -> bool:
    return len(a) == len(b) and all(
        np.array_equal(x.u, y.u) and x.status == y.status for x, y in zip(a, b, strict=True))


def fuzz_calls(calls: int, seed: int, report_every: int = 0) -> dict:
    """``calls`` fuzzed calls over every preset and entry point; counts and failures."""
    rng_top = np.random.default_rng(seed)
    counts: Counter[str] = Counter()
    statuses: Counter[str] = Counter()
    failures: list[dict] = []
    k = 0
    start = time.perf_counter()
    while k < calls:
        preset = PRESETS[int(rng_top.integers(len(PRESETS)))]
        entry = ENTRY_POINTS[int(rng_top.integers(len(ENTRY_POINTS)))]
        moving = preset.startswith("predictive")
        free = label_free(preset)
        main, shadow = make_filter(preset), make_filter(preset)
        # (A label-free preset reads no labels: nothing to rename.)
        relabel = make_filter(preset) if entry == "point_cloud" and not free else None
        robots = 1 if entry in ("filter", "point_cloud") else int(rng_top.integers(2, 4))
        ep_rng = np.random.default_rng(seed * 10**9 + k)
        trajs = [Trajectory(ep_rng, moving) for _ in range(robots)]
        for _ in range(int(rng_top.integers(10, 40))):
            if k >= calls:
                break
            rng = np.random.default_rng(seed * 10**9 + k)
            if robots == 1:
                args = _scene_args(trajs[0], entry == "filter", moving, free)
                what = corrupt(rng, args) if rng.uniform() < 0.25 else "ok"
            else:
                args, what = _batch_args(rng, trajs, entry, moving, free)
            counts[f"{preset}/{entry}/{'refused?' if what != 'ok' else 'clean'}"] += 1
            try:
                got = _call(main, entry, args)
            except (ValueError, TypeError):
                counts["refused"] += 1
                if what == "ok":
                    failures.append({"call": k, "preset": preset, "entry": entry,
                                     "failure": "clean_call_refused"})
                k += 1
                for tr in trajs:
                    tr.step()
                continue
            except Exception as exc:  # noqa: BLE001 - any other exception is a finding
                failures.append({"call": k, "preset": preset, "entry": entry, "what": what,
                                 "failure": f"{type(exc).__name__}: {exc}"[:300]})
                k += 1
                continue
            counts["accepted"] += 1
            want = _call(shadow, entry, args)
            if not _same(got, want):
                failures.append({"call": k, "preset": preset, "entry": entry, "what": what,
                                 "failure": "differs_from_shadow"})
            u_refs = [args["u_ref"]] if robots == 1 else list(np.asarray(args["u_refs"]))
            states = [args["state"]] if robots == 1 else list(np.asarray(args["states"]))
            for res, u_ref, state in zip(got, u_refs, states, strict=True):
                statuses[f"{preset}:{res.status}"] += 1
                for b in check(res, np.asarray(u_ref, dtype=np.float64), main,
                               np.asarray(state, dtype=np.float64)):
                    if b.startswith("note:"):
                        counts[b] += 1
                        continue
                    failures.append({"call": k, "preset": preset, "entry": entry, "what": what,
                                     "failure": b})
            if relabel is not None:  # every accepted call (its labels were not corrupted)
                # An order-preserving renaming of the labels (2**62-sized -> 0..n-1) is invisible.
                lab = args["labels"]  # the same renaming on every call of the trajectory
                small = np.where(lab >= 0, np.searchsorted(trajs[0].labels, lab), -1)
                res2 = relabel.filter_point_cloud(args["state"], args["points"], small,
                                                  args["u_ref"])
                if not (np.array_equal(res2.u, got[0].u) and res2.status == got[0].status):
                    failures.append({"call": k, "preset": preset, "entry": entry,
                                     "failure": "label_values_matter"})
            k += 1
            for tr in trajs:
                tr.step()
            if report_every and k % report_every == 0:
                rate = k / (time.perf_counter() - start)
                print(f"  {k:,} calls, {len(failures)} failures, {rate:.0f} calls/s",
                      flush=True)
    kinds = Counter(f["failure"] for f in failures)
    return {"calls": calls, "seed": seed, "accepted": counts["accepted"],
            "refused": counts["refused"], "failures": len(failures), "failure_kinds": kinds,
            "evade_backup_equals_reference": counts["note:evade_backup_equals_reference"],
            "first_failures": failures[:20], "statuses": dict(statuses),
            "seconds": time.perf_counter() - start}


def fuzz_builds(builds: int, seed: int) -> dict:
    """Fuzzed config keys and calibration fields: refused by name, or a filter that fails closed."""
    from safety_filter.config import BOUNDS
    from safety_filter.perception.conformal import Calibration, load_calibration

    rng = np.random.default_rng(seed)
    base = load_calibration("paper-recommended-v1").to_dict()
    out: Counter[str] = Counter()
    failures = []
    for k in range(builds):
        if rng.uniform() < 0.5:
            key = sorted(BOUNDS)[int(rng.integers(len(BOUNDS)))]
            value = extreme(rng)
            try:
                CPVolumeCBFFilter(ROBOT, config="recommended-v1", **{key: value})
                out["config_built"] += 1
            except (ValueError, TypeError) as exc:
                out["config_refused"] += 1
                if key not in str(exc):
                    failures.append({"build": k, "failure": f"message_without_{key}"})
            except Exception as exc:  # noqa: BLE001
                failures.append({"build": k, "failure": f"{type(exc).__name__}: {exc}"[:300]})
            continue
        data = json.loads(json.dumps(base))
        field = ("delta", "jitter_margin", "group_deltas")[int(rng.integers(3))]
        value = extreme(rng)
        if field == "group_deltas":
            data[field][int(rng.integers(len(data[field])))] = value
        else:
            data[field] = value
        try:
            cal = Calibration.from_dict(data)
        except (ValueError, TypeError) as exc:
            out["calibration_refused"] += 1
            if field.split("[")[0] not in str(exc):
                failures.append({"build": k, "failure": f"message_without_{field}"})
            continue
        out["calibration_built"] += 1
        filt = CPVolumeCBFFilter(ROBOT, config="recommended-v1", calibration=cal,
                                 input_low=U_LOW, input_high=U_HIGH)
        tr = Trajectory(np.random.default_rng(seed * 10**9 + k), False)
        for _ in range(5):
            pts, lab = tr.scan()
            res = filt.filter_point_cloud(tr.state, pts, lab, tr.u)
            for b in check(res, tr.u, filt, tr.state):
                if not b.startswith("note:"):
                    failures.append({"build": k, "failure": b})
            tr.step()
    return {"builds": builds, **out, "failures": len(failures), "first_failures": failures[:10]}


def fuzz_wrappers(steps: int, seed: int) -> dict:
    """Fuzzed agent actions through the per-env wrapper, the vector wrapper and the SB3 shield.

    Each wrapper runs beside a shadow that gets only the accepted actions: their applied actions
    and observations must agree exactly; applied actions must be finite and in [-1, 1].
    """
    import gymnasium as gym

    import risk_nav_env  # noqa: F401 - registers the ids
    from safety_filter.vector_wrapper import CPVolumeCBFVectorWrapper
    from safety_filter.wrapper import CPVolumeCBFWrapper

    rng = np.random.default_rng(seed)
    failures: list[dict] = []
    counts: Counter[str] = Counter()

    def bad_action(shape: tuple[int, ...]) -> object:
        """An action to refuse (a finite extreme is a valid action, clipped: not drawn here)."""
        kind = int(rng.integers(5))
        a = rng.uniform(-1, 1, shape)
        if kind == 0:
            a.reshape(-1)[int(rng.integers(a.size))] = rng.choice([np.nan, np.inf, -np.inf])
            return a
        if kind == 1:
            return a.astype(np.complex128) + 1j
        if kind == 2:
            return a.reshape(-1)[:-1]
        if kind == 3:
            return a.astype(object)
        return None

    def make_single(preset: str = "recommended-v1"):
        return CPVolumeCBFWrapper(gym.make("RiskNav-v0"), config=preset)

    def make_vector():
        return CPVolumeCBFVectorWrapper(gym.make_vec("RiskNav-v0", num_envs=2,
                                                     vectorization_mode="sync"))

    shield_pair = None
    try:
        from stable_baselines3.common.vec_env import DummyVecEnv

        from agents.rl.sb3_shield import ShieldedVecEnv

        def make_shield():
            return ShieldedVecEnv(DummyVecEnv([lambda: gym.make("RiskNav-v0")] * 2))
        shield_pair = (make_shield(), make_shield())
    except ImportError:  # SB3 is an extra
        pass
    # (The vector wrapper and the shield take the default preset: the label-free one.)
    pairs = {"wrapper": (make_single(), make_single()),
             "wrapper_label_free": (make_single("recommended-v9"), make_single("recommended-v9")),
             "vector": (make_vector(), make_vector())}
    if shield_pair is not None:
        pairs["sb3_shield"] = shield_pair
    for name, (main, shadow) in pairs.items():
        is_sb3 = name == "sb3_shield"
        shape = (2,) if name.startswith("wrapper") else (2, 2)
        if is_sb3:
            main.seed(seed)
            shadow.seed(seed)
            main.reset()
            shadow.reset()
        else:
            main.reset(seed=seed)
            shadow.reset(seed=seed)
        for _ in range(steps):
            if rng.uniform() < 0.25:
                action = bad_action(shape)
                try:
                    if is_sb3:
                        main.step_async(action)
                    else:
                        main.step(action)
                    failures.append({"wrapper": name, "failure": "bad_action_accepted"})
                except (ValueError, TypeError):
                    counts[f"{name}:refused"] += 1
                except Exception as exc:  # noqa: BLE001
                    failures.append({"wrapper": name,
                                     "failure": f"{type(exc).__name__}: {exc}"[:300]})
                continue
            action = rng.uniform(-1, 1, shape) * 1.2
            if rng.uniform() < 0.1:  # finite values anywhere in the float range: clipped
                action.reshape(-1)[int(rng.integers(action.size))] = float(
                    rng.choice([-1, 1]) * 10.0 ** rng.uniform(0, 308))
            if is_sb3:
                obs, _, done, info = main.step(action)
                obs2, _, done2, info2 = shadow.step(action)
                applied = np.array([i["safety_filter"]["applied_action"] for i in info])
                applied2 = np.array([i["safety_filter"]["applied_action"] for i in info2])
            else:
                obs, _, term, trunc, info = main.step(action)
                obs2, _, term2, trunc2, info2 = shadow.step(action)
                applied = np.asarray(info["safety_filter"]["applied_action"])
                applied2 = np.asarray(info2["safety_filter"]["applied_action"])
                if name.startswith("wrapper") and (term or trunc):
                    main.reset(seed=seed + counts[f"{name}:resets"] + 1)
                    shadow.reset(seed=seed + counts[f"{name}:resets"] + 1)
                    counts[f"{name}:resets"] += 1
            counts[f"{name}:steps"] += 1
            if not (np.array_equal(obs, obs2) and np.array_equal(applied, applied2,
                                                                 equal_nan=True)):
                failures.append({"wrapper": name, "failure": "differs_from_shadow"})
            finite = applied[np.isfinite(applied)]
            if finite.size and np.abs(finite).max() > 1.0:
                failures.append({"wrapper": name, "failure": "applied_outside_box"})
    return {"steps": steps, **counts, "failures": len(failures),
            "first_failures": failures[:10]}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=20_000)
    parser.add_argument("--builds", type=int, default=500)
    parser.add_argument("--wrapper-steps", type=int, default=400)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    report = {"calls": fuzz_calls(args.calls, args.seed, report_every=max(args.calls // 20, 1)),
              "builds": fuzz_builds(args.builds, args.seed),
              "wrappers": fuzz_wrappers(args.wrapper_steps, args.seed)}
    # The peak resident memory (tracemalloc would slow the run several times over).
    report["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    text = json.dumps(report, indent=1, default=str)
    print(text)
    if args.out is not None:
        from safety_filter.safe_io import write_atomic

        write_atomic(args.out, text + "\n")
    total = sum(r["failures"] for r in report.values() if isinstance(r, dict))
    return 1 if total else 0


if __name__ == "__main__":
    sys.exit(main())
