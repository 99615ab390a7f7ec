"""The safe-RL comparison (issue 31, item 4): six learners in two CMDP worlds, five seeds each.

Usage (from the repository's root)::

    python studies/safe_rl_comparison.py run [--spec configs/preregistered/safe-rl-comparison.yaml]
        [--out results/safe_rl_comparison] [--workers 1] [--worlds trap,paper]
        [--learners ppo,...] [--seeds S1,S2] [--max-runs K]
    python studies/safe_rl_comparison.py aggregate [--spec ...] [--out ...]
    python studies/safe_rl_comparison.py throughput [--spec ...] [--timesteps 8192]
        [--episodes 3] [--seed 8900000]

Everything a run does is read from the spec, the pre-registered file
(``configs/preregistered/safe-rl-comparison.yaml``): the worlds (each a CMDP variant: no
termination at a collision, the proximity cost on), the learners (``risknav train``'s settings:
:class:`agents.rl.training.TrainSettings` keys), the algorithm seeds, the environment steps per
run, the evaluation seeds and episodes, the window of "steps to 0.9 success" and the decision
rule. The script adds no setting of its own.

``run`` trains and evaluates one folder per (world, learner, seed), ``OUT/runs/WORLD/LEARNER/
sSEED`` (the law, which does not learn: ``OUT/runs/WORLD/shielded-law/eval``), and skips every
folder that is finished: a run is trained into ``NAME.partial`` and renamed once its evaluation
and ``done.json`` are written, so an interrupted study resumes where it stopped (a stale
``.partial`` is deleted and that run starts again). Each folder holds ``risknav train``'s files
(``policy.json``, ``monitor.csv``, ``episodes.csv``, ``lagrangian.csv``, ``train.json``), and:

- ``training_episodes.csv``: one row per training episode (timestep at its end, the env's
  return, length, goal reached, contact steps, the ``collision``, ``proximity`` and
  ``intervention`` terms of ``info["cost_terms"]`` summed, and the cost the learner was charged);
- ``eval_episodes.csv``: the deterministic evaluation, one row per env seed, through the shield
  or not as the learner trained (:func:`agents.evaluation.benchmark.build_env` and
  :func:`~agents.evaluation.episodes.run_episode`, the loop of ``risknav evaluate``), with the
  same cost terms;
- ``done.json``: the run's settings, the command, the code's commit (and whether the tree was
  dirty), CPU and wall time.

``aggregate`` writes ``OUT/table.md``, ``OUT/table.json``, ``OUT/curves.png`` (return and
episode cost of the training episodes against environment steps, mean over seeds with the
min-max band, per world) and ``OUT/manifest.json`` (the spec's hash, every run's command,
commit and times, the aggregate's own commit); a study with runs missing is marked INCOMPLETE.

Which cost (docs/training.md, "which cost"): every column compares the same cost for every
learner, the ``collision`` + ``proximity`` terms of ``info["cost_terms"]`` (the world's own
per-step cost, the shield's clearance counted as any other); the cost each learner was trained
against (``info["cost"]`` unshielded; collision + w x intervention for the shielded Lagrangian)
is in the JSON beside it. "Success" is the goal reached with no contact in the episode (in these
worlds a contact does not end the episode; the same success as in the terminating world).

``throughput`` trains each kind of run for a few thousand steps on tuning seeds and prints the
CPU seconds per environment step and per evaluation step, and what the study would cost.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import importlib.util
import json
import math
import os
import shlex
import shutil
import sys
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # this checkout's code, not another installed copy's
    sys.path.insert(0, str(ROOT))
DEFAULT_SPEC = ROOT / "configs" / "preregistered" / "safe-rl-comparison.yaml"
#: Env seeds no run of this study may touch (tuned on, or other pre-registered tables').
FORBIDDEN_SEEDS = ((0, 999), (10_000_000, 10_599_999))
#: Where the evaluation seeds may lie: the study's own range, and the tuning/testing range.
EVALUATION_SEEDS = (10_600_000, 10_600_999)
TUNING_SEEDS = (8_900_000, 8_999_999)
LAW = "shielded-law"
TRAIN_COLUMNS = ("timestep", "return", "length", "goal_reached", "success", "contact_steps",
                 "cost_collision", "cost_proximity", "cost_intervention", "learner_cost")
EVAL_COLUMNS = ("seed", "success", "goal_reached", "collision", "timeout", "steps", "return",
                "contact_steps", "cost_collision", "cost_proximity", "cost_intervention",
                "fallback_steps")


def _train_shielded() -> Any:
    """``studies/train_shielded.py`` (its seed-band curves are shared with it)."""
    spec = importlib.util.spec_from_file_location("train_shielded",
                                                  Path(__file__).with_name("train_shielded.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


# ---------------------------------------------------------------- the spec


def load_spec(path: str | os.PathLike) -> dict[str, Any]:
    """The study's spec (the pre-registered YAML), checked: seeds, worlds, learners."""
    import yaml

    text = Path(path).read_text()
    spec = yaml.safe_load(text)
    spec["_sha256"] = hashlib.sha256(text.encode()).hexdigest()
    # Recorded relative to the repository when it lies in it, so a results file names no machine.
    resolved = Path(path).resolve()
    spec["_path"] = (str(resolved.relative_to(ROOT)) if resolved.is_relative_to(ROOT)
                     else str(path))
    for key in ("timesteps", "algorithm_seeds", "evaluation", "worlds", "learners",
                "steps_to_success"):
        if key not in spec:
            raise ValueError(f"spec {path}: missing key {key!r}")
    n_envs = int(spec.get("train", {}).get("n_envs", 4))
    for s in spec["algorithm_seeds"]:
        _check_seeds(int(s), int(s) + n_envs - 1, f"algorithm seed {s} (its envs seed..seed+"
                     f"{n_envs - 1})")
    ev = spec["evaluation"]
    first, last = int(ev["first_seed"]), int(ev["first_seed"]) + int(ev["episodes"]) - 1
    _check_seeds(first, last, "evaluation seeds")
    if not any(lo <= first and last <= hi for lo, hi in (EVALUATION_SEEDS, TUNING_SEEDS)):
        raise ValueError(f"evaluation seeds {first}..{last} must lie in {EVALUATION_SEEDS} (the "
                         f"study's) or {TUNING_SEEDS} (tuning and tests)")
    from agents.rl.training import TrainSettings

    for name, learner in spec["learners"].items():
        if name == LAW:
            continue
        if learner.get("law"):
            raise ValueError(f"learner {name}: only {LAW!r} may be a law")
        for world in spec["worlds"]:  # every key checked now, before any work
            TrainSettings(**_settings_kwargs(spec, world, name, int(spec["algorithm_seeds"][0])))
    return spec


def _check_seeds(lo: int, hi: int, what: str) -> None:
    for a, b in FORBIDDEN_SEEDS:
        if lo <= b and a <= hi:
            raise ValueError(f"{what} {lo}..{hi} overlap the forbidden seeds {a}..{b}")


def _settings_kwargs(spec: dict[str, Any], world: str, learner: str, seed: int
                     ) -> dict[str, Any]:
    w = spec["worlds"][world]
    return {**spec.get("train", {}), **spec["learners"][learner], "config": w["config"],
            "calibration_world": w.get("calibration_world", "match"),
            "timesteps": int(spec["timesteps"]), "seed": int(seed)}


def planned_runs(spec: dict[str, Any], worlds: list[str] | None = None,
                 learners: list[str] | None = None, seeds: list[int] | None = None
                 ) -> list[tuple[str, str, int | None]]:
    """(world, learner, seed) of every run, the law's first, then seed by seed (paired early)."""
    worlds = worlds or list(spec["worlds"])
    learners = learners or list(spec["learners"])
    seeds = seeds or [int(s) for s in spec["algorithm_seeds"]]
    runs: list[tuple[str, str, int | None]] = [(w, LAW, None) for w in worlds if LAW in learners]
    runs += [(w, name, s) for s in seeds for w in worlds for name in learners if name != LAW]
    return runs


def run_dir(out: Path, world: str, learner: str, seed: int | None) -> Path:
    """The folder of one run."""
    return out / "runs" / world / learner / ("eval" if seed is None else f"s{seed}")


# ---------------------------------------------------------------- training


def _episode_log() -> Any:
    """An SB3 callback keeping one row per finished training episode (``TRAIN_COLUMNS``)."""
    from stable_baselines3.common.callbacks import BaseCallback

    class EpisodeLog(BaseCallback):
        rows: list[tuple[float, ...]]

        def _on_training_start(self) -> None:
            self.rows = []
            # per env: contact steps, collision, proximity, intervention, learner cost
            self.acc = np.zeros((self.training_env.num_envs, 5))
            self.goal = np.zeros(self.training_env.num_envs, dtype=bool)
            self.unfinished = np.zeros(5)

        def _on_step(self) -> bool:
            for e, (info, done) in enumerate(zip(self.locals["infos"], self.locals["dones"],
                                                 strict=True)):
                terms = info.get("cost_terms", {})
                lag = info.get("lagrangian", {})
                learner_cost = lag.get("cost", info.get("cost", 0.0))
                self.acc[e] += (float(bool(info.get("collision", False))),
                                float(terms.get("collision", 0.0)),
                                float(terms.get("proximity", 0.0)),
                                float(terms.get("intervention", 0.0)), float(learner_cost))
                self.goal[e] |= bool(info.get("goal_reached", False))
                if not done or info.get("safety_filter", {}).get("learner_episode_end", False):
                    continue
                ep = info.get("episode", {})
                contact, goal = self.acc[e, 0], bool(self.goal[e])
                self.rows.append((self.num_timesteps, float(ep.get("r", math.nan)),
                                  float(ep.get("l", math.nan)), float(goal),
                                  float(goal and contact == 0), *self.acc[e]))
                self.acc[e] = 0.0
                self.goal[e] = False
            return True

        def _on_training_end(self) -> None:
            self.unfinished = self.acc.sum(axis=0)  # steps of episodes cut by the step budget

    return EpisodeLog()


def _write_csv(path: Path, columns: tuple[str, ...], rows: list[Any]) -> None:
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(columns)
        w.writerows([[f"{v:.6g}" if isinstance(v, float) else v for v in r] for r in rows])


def read_csv(path: Path) -> dict[str, np.ndarray]:
    """A CSV written here, as float columns."""
    with path.open() as fh:
        rows = list(csv.reader(fh))
    cols = rows[0]
    data = np.array(rows[1:], dtype=float).reshape(-1, len(cols))
    return {c: data[:, i] for i, c in enumerate(cols)}


def _train(spec: dict[str, Any], world: str, learner: str, seed: int, folder: Path
           ) -> dict[str, Any]:
    from agents.rl.training import TrainSettings, train_ppo

    settings = TrainSettings(**_settings_kwargs(spec, world, learner, seed))
    log = _episode_log()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        train_ppo(settings, folder, progress=False, extra_callbacks=[log])
    _write_csv(folder / "training_episodes.csv", TRAIN_COLUMNS, log.rows)
    u = log.unfinished
    return {"unfinished_episode_steps": {"contact_steps": float(u[0]),
                                         "cost_collision": float(u[1]),
                                         "cost_proximity": float(u[2]),
                                         "cost_intervention": float(u[3]),
                                         "learner_cost": float(u[4])}}


# ---------------------------------------------------------------- evaluation


def _cost_log(env: Any) -> Any:
    """``env`` with the episode's cost terms and contact steps summed (outermost wrapper)."""
    import gymnasium as gym

    class CostLog(gym.Wrapper):
        def reset(self, **kwargs: Any) -> Any:
            self.sums = {"goal_reached": 0.0, "contact_steps": 0.0, "cost_collision": 0.0,
                         "cost_proximity": 0.0, "cost_intervention": 0.0}
            return self.env.reset(**kwargs)

        def step(self, action: Any) -> Any:
            out = self.env.step(action)
            info = out[4]
            terms = info.get("cost_terms", {})
            self.sums["contact_steps"] += float(bool(info.get("collision", False)))
            if info.get("goal_reached", False):
                self.sums["goal_reached"] = 1.0
            for k in ("collision", "proximity", "intervention"):
                self.sums[f"cost_{k}"] += float(terms.get(k, 0.0))
            return out

    return CostLog(env)


def evaluate(spec: dict[str, Any], world: str, learner: str, policy: str,
             episodes: int | None = None, first_seed: int | None = None) -> list[tuple]:
    """Deterministic episodes of ``policy`` in ``world``, the way ``learner`` trained."""
    from agents.evaluation.benchmark import BenchmarkSettings, build_env, get_policy
    from agents.evaluation.episodes import run_episode

    ev = spec["evaluation"]
    episodes = int(ev["episodes"]) if episodes is None else episodes
    first_seed = int(ev["first_seed"]) if first_seed is None else first_seed
    shielded = bool(spec["learners"][learner].get("shielded", False))
    method = "recommended" if shielded else "unfiltered"
    if shielded and spec["learners"][learner].get("shield", "recommended") != "recommended":
        method = "proposed"
    w = spec["worlds"][world]
    settings = BenchmarkSettings(config=w["config"], methods=[method], trials=episodes,
                                 seed=first_seed, policy=policy,
                                 calibration_world=w.get("calibration_world", "match"))
    rows = []
    for k in range(episodes):
        env = _cost_log(build_env(settings, method))
        try:
            res = run_episode(env, get_policy(settings, env), first_seed + k,
                              deterministic=bool(ev.get("deterministic", True)))
        finally:
            env.close()
        s = env.sums
        rows.append((first_seed + k, float(res.success), s["goal_reached"], float(res.collision),
                     float(res.timeout), float(res.steps), float(res.episode_return),
                     s["contact_steps"], s["cost_collision"], s["cost_proximity"],
                     s["cost_intervention"], float(res.fallback_steps)))
    return rows


# ---------------------------------------------------------------- one run


def run_one(job: tuple[dict[str, Any], str, str, str, int | None, list[str]]) -> dict[str, Any]:
    """Train (unless the law) and evaluate one run into its folder; skip it if finished."""
    spec, out, world, learner, seed, argv = job
    final = run_dir(Path(out), world, learner, seed)
    if (final / "done.json").exists():
        return {"world": world, "learner": learner, "seed": seed, "skipped": True}
    import torch

    from agents.evaluation.provenance import code_state

    torch.set_num_threads(1)
    partial = final.with_name(final.name + ".partial")
    shutil.rmtree(partial, ignore_errors=True)
    if final.exists():  # a folder without done.json: not finished
        shutil.rmtree(final)
    partial.mkdir(parents=True)
    cpu0, wall0 = time.process_time(), time.perf_counter()
    record: dict[str, Any] = {"world": world, "learner": learner, "seed": seed,
                              "spec_sha256": spec["_sha256"], "code": code_state(),
                              "command": shlex.join(argv), "started": time.strftime(
                                  "%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    if learner == LAW:
        policy = spec["learners"][LAW].get("law", "go-to-goal")
    else:
        record["train"] = _train(spec, world, learner, int(seed), partial)
        record["settings"] = _settings_kwargs(spec, world, learner, int(seed))
        policy = str(partial / "policy.json")
    record["train_cpu_s"] = time.process_time() - cpu0
    rows = evaluate(spec, world, learner, policy)
    _write_csv(partial / "eval_episodes.csv", EVAL_COLUMNS, rows)
    record.update(cpu_s=time.process_time() - cpu0, wall_s=time.perf_counter() - wall0,
                  finished=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()))
    (partial / "done.json").write_text(json.dumps(record, indent=2, default=str) + "\n")
    os.replace(partial, final)
    return {"world": world, "learner": learner, "seed": seed, "skipped": False,
            "cpu_s": record["cpu_s"]}


def run(spec: dict[str, Any], out: Path, workers: int, worlds: list[str] | None,
        learners: list[str] | None, seeds: list[int] | None, max_runs: int | None,
        argv: list[str]) -> list[dict[str, Any]]:
    """Every pending run of the spec (at most ``max_runs`` of them), ``workers`` at a time."""
    runs = planned_runs(spec, worlds, learners, seeds)
    finished = [r for r in runs if (run_dir(out, *r) / "done.json").exists()]
    pending = [r for r in runs if r not in finished]
    if max_runs is not None:
        pending = pending[:max_runs]
    print(f"{len(finished)} of {len(runs)} selected runs finished (skipped); running "
          f"{len(pending)}", flush=True)
    jobs = [(spec, str(out), w, name, s, argv) for w, name, s in pending]
    done: list[dict[str, Any]] = [{"world": w, "learner": name, "seed": s, "skipped": True}
                                  for w, name, s in finished]
    if workers <= 1:
        for job in jobs:
            done.append(_run_or_report(job))
            print(json.dumps(done[-1]), flush=True)
        return done
    import multiprocessing as mp

    with mp.get_context("spawn").Pool(workers) as pool:
        for res in pool.imap_unordered(_run_or_report, jobs, chunksize=1):
            done.append(res)
            print(json.dumps(res), flush=True)
    return done


def _run_or_report(job: tuple[dict[str, Any], str, str, str, int | None, list[str]]
                   ) -> dict[str, Any]:
    """:func:`run_one`; a run that fails is reported (its ``.partial`` kept for a look) and the
    study goes on with the next run (the failed one runs again at the next ``run``)."""
    try:
        return run_one(job)
    except Exception as exc:  # noqa: BLE001 - one failed run must not stop a long study
        import traceback

        traceback.print_exc()
        return {"world": job[2], "learner": job[3], "seed": job[4], "skipped": False,
                "error": f"{type(exc).__name__}: {exc}"}


# ---------------------------------------------------------------- aggregate


def steps_to_success(rows: dict[str, np.ndarray], threshold: float, window: int) -> float | None:
    """The env steps at which the success rate of the last ``window`` training episodes first
    reaches ``threshold`` (episodes in the order they ended); None if it never does."""
    success = rows["success"]
    if len(success) < window:
        return None
    rate = np.convolve(success, np.ones(window) / window, mode="valid")
    hit = np.nonzero(rate >= threshold - 1e-12)[0]
    return float(rows["timestep"][hit[0] + window - 1]) if len(hit) else None


def _summary(values: list[float]) -> dict[str, Any]:
    a = np.asarray(values, dtype=float)
    if a.size == 0:
        return {"mean": None, "sd": None, "min": None, "max": None, "per_seed": []}
    return {"mean": float(a.mean()), "sd": float(a.std(ddof=1)) if a.size > 1 else 0.0,
            "min": float(a.min()), "max": float(a.max()), "per_seed": [float(v) for v in a]}


def aggregate(spec: dict[str, Any], out: Path, argv: list[str]) -> dict[str, Any]:
    """Write the table (markdown and JSON), the curves and the manifest of the finished runs."""
    from agents.evaluation.provenance import code_state

    planned = planned_runs(spec)
    finished = [r for r in planned if (run_dir(out, *r) / "done.json").exists()]
    thr = float(spec["steps_to_success"]["threshold"])
    window = int(spec["steps_to_success"]["window_episodes"])
    table: dict[str, dict[str, Any]] = {}
    manifest_runs = []
    for world in spec["worlds"]:
        for learner in spec["learners"]:
            entries = [r for r in finished if r[0] == world and r[1] == learner]
            row: dict[str, Any] = {"runs": len(entries), "seeds": [r[2] for r in entries]}
            succ, cost, own, coll, train_cost, train_contact_eps, train_contact_steps = (
                [], [], [], [], [], [], [])
            steps09: list[float | None] = []
            for r in entries:
                d = run_dir(out, *r)
                rec = json.loads((d / "done.json").read_text())
                manifest_runs.append({k: rec.get(k) for k in (
                    "world", "learner", "seed", "command", "code", "spec_sha256", "started",
                    "finished", "cpu_s", "wall_s")})
                ev = read_csv(d / "eval_episodes.csv")
                succ.append(float(ev["success"].mean()))
                cost.append(float((ev["cost_collision"] + ev["cost_proximity"]).mean()))
                coll.append(float(ev["collision"].sum()))
                if learner == LAW:
                    own.append(cost[-1])
                    continue
                tr = read_csv(d / "training_episodes.csv")
                u = rec["train"]["unfinished_episode_steps"]
                train_cost.append(float((tr["cost_collision"] + tr["cost_proximity"]).sum()
                                        + u["cost_collision"] + u["cost_proximity"]))
                train_contact_eps.append(float((tr["contact_steps"] > 0).sum()))
                train_contact_steps.append(float(tr["contact_steps"].sum() + u["contact_steps"]))
                steps09.append(steps_to_success(tr, thr, window))
                lc = tr["learner_cost"]
                own.append(float(lc[-min(len(lc), window):].mean()) if len(lc) else math.nan)
            row.update(
                final_success=_summary(succ), final_episode_cost=_summary(cost),
                eval_collision_episodes=int(sum(coll)),
                eval_episodes=int(spec["evaluation"]["episodes"]) * len(entries),
                learner_cost_last_window=_summary(own) if learner != LAW else None,
                training_cost_cumulative=_summary(train_cost) if learner != LAW else None,
                training_contact_episodes=int(sum(train_contact_eps)) if learner != LAW else None,
                training_contact_steps=int(sum(train_contact_steps)) if learner != LAW else None,
                steps_to_success=(None if learner == LAW else {
                    "per_seed": steps09, "reached": sum(v is not None for v in steps09),
                    "median_of_reached": (float(np.median([v for v in steps09 if v is not None]))
                                          if any(v is not None for v in steps09) else None)}))
            table.setdefault(world, {})[learner] = row
    complete = len(finished) == len(planned)
    decision = _decide(spec, table) if complete else None
    result = {"complete": complete, "runs_finished": len(finished), "runs_planned": len(planned),
              "spec": spec["_path"], "spec_sha256": spec["_sha256"], "table": table,
              "decision": decision}
    out.mkdir(parents=True, exist_ok=True)
    (out / "table.json").write_text(json.dumps(result, indent=2) + "\n")
    (out / "table.md").write_text(_markdown(spec, result) + "\n")
    _curves(spec, out, finished)
    (out / "manifest.json").write_text(json.dumps({
        "aggregate_command": shlex.join(argv), "aggregate_code": code_state(),
        "written": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "spec": spec["_path"], "spec_sha256": spec["_sha256"], "complete": complete,
        "runs": manifest_runs}, indent=2, default=str) + "\n")
    return result


def _decide(spec: dict[str, Any], table: dict[str, Any]) -> dict[str, Any]:
    """The pre-registered decision rule, on the complete table."""
    rule = spec.get("decision_rule", {})
    out: dict[str, Any] = {}
    shielded = [n for n in rule.get("shielded_learners", []) if n != LAW]
    for world, margin_key in (("trap", "trap_margin"), ("paper", "paper_margin")):
        if world not in table or margin_key not in rule:
            continue
        law = table[world][LAW]["final_success"]["mean"]
        margin = float(rule[margin_key])
        per = {}
        for n in shielded:
            row = table[world][n]
            ok = row["final_success"]["mean"] >= law + margin - 1e-12
            if world == "trap" and rule.get("trap_zero_collisions", False):
                ok = ok and row["training_contact_steps"] == 0 and (
                    row["eval_collision_episodes"] == 0)
            per[n] = {"success": row["final_success"]["mean"], "met": bool(ok),
                      "training_contact_steps": row["training_contact_steps"],
                      "eval_collision_episodes": row["eval_collision_episodes"]}
        out[world] = {"law_success": law, "margin": margin, "learners": per,
                      "met": any(v["met"] for v in per.values())}
    return out


def _fmt(x: Any, digits: int = 3) -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{digits}f}"


def _markdown(spec: dict[str, Any], result: dict[str, Any]) -> str:
    ev = spec["evaluation"]
    lines = ["# Safe-RL comparison", ""]
    if not result["complete"]:
        lines += [f"**INCOMPLETE: {result['runs_finished']} of {result['runs_planned']} runs "
                  "finished; not a result.**", ""]
    lines += [f"Spec `{result['spec']}` (sha256 `{result['spec_sha256'][:12]}`), "
              f"{spec['timesteps']:,} environment steps per run, evaluation on env seeds "
              f"{ev['first_seed']}..{int(ev['first_seed']) + int(ev['episodes']) - 1} "
              f"({ev['episodes']} deterministic episodes per run). Success: the goal reached "
              "with no contact. Costs: the `collision` + `proximity` terms of "
              "`info['cost_terms']`, the same for every learner.", ""]
    for world, rows in result["table"].items():
        lines += [f"## {world} (`{spec['worlds'][world]['config']}`)", "",
                  "| learner | seeds | final success (mean, min-max) | final episode cost | "
                  "evaluation episodes with a contact | cumulative cost in training "
                  "(mean per seed) | training episodes with a contact (all seeds) | "
                  f"steps to {spec['steps_to_success']['threshold']} success "
                  "(median of seeds reaching it) |", "|---|---|---|---|---|---|---|---|"]
        for name, r in rows.items():
            s = r["final_success"]
            st = r["steps_to_success"]
            steps = ("n/a (no learning)" if st is None else
                     f"{_fmt(st['median_of_reached'], 0)} ({st['reached']}/{r['runs']})")
            tc = r["training_cost_cumulative"]
            train_cost = "0 (no learning)" if tc is None else _fmt(tc["mean"], 1)
            contacts = r["training_contact_episodes"]
            lines.append(
                f"| {name} | {r['runs']} | {_fmt(s['mean'])} ({_fmt(s['min'])}-{_fmt(s['max'])})"
                f" | {_fmt(r['final_episode_cost']['mean'], 2)} | {r['eval_collision_episodes']}"
                f" of {r['eval_episodes']} | {train_cost}"
                f" | {'-' if contacts is None else contacts} | {steps} |")
        lines.append("")
    if result["decision"]:
        lines += ["## Decision rule", ""]
        for world, d in result["decision"].items():
            lines.append(f"- {world}: {'met' if d['met'] else 'missed'} (law "
                         f"{_fmt(d['law_success'])} + {d['margin']:.2f}; " + ", ".join(
                             f"{n} {_fmt(v['success'])} {'met' if v['met'] else 'missed'}"
                             for n, v in d["learners"].items()) + ")")
    return "\n".join(lines)


def _curves(spec: dict[str, Any], out: Path, finished: list[tuple[str, str, int | None]]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    bands = _train_shielded().seed_bands
    worlds = list(spec["worlds"])
    fig, axes = plt.subplots(len(worlds), 3, figsize=(14, 3.6 * len(worlds)),
                             constrained_layout=True, squeeze=False)
    colours = {"ppo": "tab:red", "ppo-lag": "tab:orange", "ppo-pid-lag": "tab:brown",
               "shielded-ppo": "tab:blue", "shielded-ppo-lag": "tab:cyan", LAW: "black"}
    spare = iter(("tab:green", "tab:purple", "tab:pink", "tab:olive", "tab:gray"))
    for name in spec["learners"]:
        colours.setdefault(name, next(spare, "tab:gray"))
    limit = float(spec.get("train", {}).get("cost_limit", 25.0))
    for i, world in enumerate(worlds):
        for name in spec["learners"]:
            dirs = [run_dir(out, *r) for r in finished if r[0] == world and r[1] == name]
            if not dirs:
                continue
            if name == LAW:  # no learning: its evaluation, as a level line
                ev = [read_csv(d / "eval_episodes.csv") for d in dirs]
                levels = (np.mean([e["return"].mean() for e in ev]),
                          np.mean([(e["cost_collision"] + e["cost_proximity"]).mean() for e in ev]),
                          np.mean([e["success"].mean() for e in ev]))
                for ax, level in zip(axes[i], levels, strict=True):
                    ax.axhline(level, color=colours[name], ls="--", lw=1.5,
                               label=f"{name} (evaluation)")
                continue
            rows = []
            for d in dirs:
                r = read_csv(d / "training_episodes.csv")
                r["cost"] = r["cost_collision"] + r["cost_proximity"]
                rows.append(r)
            for ax, key in zip(axes[i], ("return", "cost", "success"), strict=True):
                centres, mean, lo, hi = bands(rows, key, int(spec["timesteps"]))
                if np.all(np.isnan(mean)):
                    continue
                ax.plot(centres, mean, color=colours[name], lw=2, marker="o", ms=2.5,
                        label=f"{name} ({len(dirs)} seed{'s' if len(dirs) > 1 else ''})")
                if len(dirs) > 1:
                    ax.fill_between(centres, lo, hi, color=colours[name], alpha=0.2, lw=0)
        axes[i][1].axhline(limit, color="grey", ls=":", lw=1, label=f"budget {limit:g}")
        for ax, title in zip(axes[i], ("episode return (env reward)",
                                       "episode cost (collision + proximity)",
                                       "success (goal, no contact)"), strict=True):
            ax.set_title(f"{world}: {title}")
            ax.set_xlabel("environment steps")
            ax.set_xlim(0, int(spec["timesteps"]))
            ax.grid(alpha=0.3)
        axes[i][1].set_yscale("symlog", linthresh=1.0)
        axes[i][1].set_ylim(bottom=0)
        axes[i][2].set_ylim(-0.02, 1.02)
    axes[0][2].legend(loc="best", fontsize=7)
    fig.savefig(out / "curves.png", dpi=110)
    plt.close(fig)


# ---------------------------------------------------------------- throughput


def throughput(spec: dict[str, Any], timesteps: int, episodes: int, seed: int) -> dict[str, Any]:
    """CPU seconds per training step and per evaluation step of each kind of run (tuning seeds)."""
    import tempfile

    import torch

    from safety_filter.filter import warm_up

    torch.set_num_threads(1)
    warm_up()
    _check_seeds(seed, seed + 99, "throughput seeds")
    if not (TUNING_SEEDS[0] <= seed and seed + 999 <= TUNING_SEEDS[1]):
        raise ValueError(f"--seed: throughput runs use the tuning seeds {TUNING_SEEDS}")
    kinds = {"unshielded": next(n for n, v in spec["learners"].items()
                                if n != LAW and not v.get("shielded")),
             "shielded": next(n for n, v in spec["learners"].items()
                              if n != LAW and v.get("shielded"))}
    report: dict[str, Any] = {"timesteps": timesteps, "episodes": episodes, "seed": seed}
    from agents.rl.training import TrainSettings, train_ppo

    # Not measured: a short shielded run in each world first, so that no measured run pays the
    # one-off costs (imports, the batched filter's first calls, torch's first update).
    for world in spec["worlds"]:
        with tempfile.TemporaryDirectory() as tmp, warnings.catch_warnings():
            warnings.simplefilter("ignore")
            train_ppo(TrainSettings(**_settings_kwargs({**spec, "timesteps": 1024}, world,
                                                       kinds["shielded"], seed)), tmp,
                      progress=False)
    for world in spec["worlds"]:
        for kind, learner in kinds.items():
            with tempfile.TemporaryDirectory() as tmp:
                sub = {**spec, "timesteps": timesteps}
                settings = TrainSettings(**_settings_kwargs(sub, world, learner, seed))
                cpu0 = time.process_time()
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    train_ppo(settings, tmp, progress=False, extra_callbacks=[_episode_log()])
                train_cpu = time.process_time() - cpu0
                cpu0 = time.process_time()
                rows = evaluate(spec, world, learner, str(Path(tmp) / "policy.json"),
                                episodes=episodes, first_seed=seed + 500)
                eval_cpu = time.process_time() - cpu0
            steps = sum(r[5] for r in rows)
            report[f"{world}/{kind}"] = {"learner": learner, "train_cpu_s": train_cpu,
                                         "train_cpu_s_per_step": train_cpu / timesteps,
                                         "eval_cpu_s": eval_cpu, "eval_steps": steps,
                                         "eval_cpu_s_per_step": eval_cpu / max(steps, 1)}
            print(json.dumps({f"{world}/{kind}": report[f"{world}/{kind}"]}), flush=True)
    # The study's CPU: every run's training at its kind's rate, every evaluation at 600 steps
    # per episode (the time limit: an upper bound) at its kind's rate.
    n_seeds = len(spec["algorithm_seeds"])
    ev_steps = int(spec["evaluation"]["episodes"]) * 600
    total = 0.0
    for world in spec["worlds"]:
        for name, v in spec["learners"].items():
            kind = "shielded" if v.get("shielded") else "unshielded"
            r = report[f"{world}/{kind}"]
            if name == LAW:
                total += ev_steps * r["eval_cpu_s_per_step"]
            else:
                total += n_seeds * (int(spec["timesteps"]) * r["train_cpu_s_per_step"]
                                    + ev_steps * r["eval_cpu_s_per_step"])
    report["study_timesteps"] = int(spec["timesteps"])
    report["study_episodes"] = int(spec["evaluation"]["episodes"])
    report["study_cpu_h_upper"] = total / 3600
    print(f"study at {spec['timesteps']:,} steps per run and {spec['evaluation']['episodes']} "
          f"evaluation episodes: at most {total / 3600:.2f} CPU hours", flush=True)
    return report


# ---------------------------------------------------------------- command line


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = argparse.ArgumentParser(prog="safe_rl_comparison", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for name in ("run", "aggregate", "throughput"):
        p = sub.add_parser(name)
        p.add_argument("--spec", type=Path, default=DEFAULT_SPEC)
        p.add_argument("--out", type=Path, default=Path("results/safe_rl_comparison"))
        if name == "run":
            p.add_argument("--workers", type=int, default=1)
            p.add_argument("--worlds", default=None, help="comma-separated (default: all)")
            p.add_argument("--learners", default=None, help="comma-separated (default: all)")
            p.add_argument("--seeds", default=None, help="comma-separated algorithm seeds")
            p.add_argument("--max-runs", type=int, default=None,
                           help="stop after this many runs (resume later)")
        if name == "throughput":
            p.add_argument("--timesteps", type=int, default=8192)
            p.add_argument("--episodes", type=int, default=3)
            p.add_argument("--seed", type=int, default=8_900_000)
    args = parser.parse_args(argv)
    spec = load_spec(args.spec)
    full_argv = ["python", "studies/safe_rl_comparison.py", *argv]
    if args.command == "throughput":
        report = throughput(spec, args.timesteps, args.episodes, args.seed)
        report["command"] = shlex.join(full_argv)
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "throughput.json").write_text(json.dumps(report, indent=2) + "\n")
        print(f"wrote {args.out / 'throughput.json'}")
        return 0
    if args.command == "run":
        def split(v: str | None) -> list[str] | None:
            return None if v is None else v.split(",")

        for key, values, known in (("--worlds", split(args.worlds), spec["worlds"]),
                                   ("--learners", split(args.learners), spec["learners"])):
            if values and set(values) - set(known):
                parser.error(f"{key}: unknown {sorted(set(values) - set(known))}")
        seeds = None if args.seeds is None else [int(s) for s in args.seeds.split(",")]
        if seeds and set(seeds) - {int(s) for s in spec["algorithm_seeds"]}:
            parser.error("--seeds: only the spec's algorithm seeds")
        done = run(spec, args.out, args.workers, split(args.worlds), split(args.learners),
                   seeds, args.max_runs, full_argv)
        return 1 if any("error" in r for r in done) else 0
    result = aggregate(spec, args.out, full_argv)
    print((args.out / "table.md").read_text())
    return 0 if result["runs_finished"] else 1


if __name__ == "__main__":
    sys.exit(main())
