"""Engines compared: benchmark trials per second with 1 and 2 workers, local and Ray (a benchmark).

Usage: ``python benchmarks/bench_engine.py [--trials 40] [--methods proposed] [--tasks 1000]
[--out results/engine]``. Two tables, same machine, same run:

- The same benchmark jobs (``risknav benchmark --config paper --methods METHODS --trials
  TRIALS``) on the local engine and on Ray (a local cluster of WORKERS CPUs, started and shut
  down inside the timed run, as ``--engine ray`` does), 1 and 2 workers, run back to back:
  wall clock end to end (pool or cluster start, warm-up, trials), trials per second, the speedup
  over 1 worker of the same engine, and the steady rate (trials per second from the first result
  to the last, i.e. without the start-up). Every run's per-trial outcomes are checked equal.
  CPU s/trial: the CPU time of the worker process per trial (what a core costs per trial
  whatever the load; its inverse is the trials per second per free core).
- Ray's cost per task: no-op jobs, one per task, on a 1-CPU local cluster (already started):
  the wall clock per task is the scheduling overhead a chunk pays once.

The machine may be shared: the load average before and after is printed with the tables.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from dataclasses import asdict
from pathlib import Path

from agents.evaluation.benchmark import BenchmarkSettings, _task, _worker_init
from agents.evaluation.engine import EngineSpec, auto_chunk_size, run_jobs


def cpu_timed_task(job: tuple) -> tuple:
    """``_task`` and the CPU seconds its process spent on it (a load-independent trial cost)."""
    t0 = time.process_time()
    out = _task(job)
    return out, time.process_time() - t0


def timed_run(jobs: list, spec: EngineSpec) -> dict:
    start = time.perf_counter()
    stamps, outcomes, cpu = [], {}, []
    for i, ((_, _, res), cpu_s) in run_jobs(cpu_timed_task, jobs, spec,
                                            initializer=_worker_init):
        stamps.append(time.perf_counter() - start)
        cpu.append(cpu_s)
        d = res.to_dict()
        outcomes[i] = {k: v for k, v in d.items() if k not in ("runtime_s", "filter_s")}
    wall = time.perf_counter() - start
    n = len(jobs)
    steady = (n - 1) / (stamps[-1] - stamps[0]) if n > 1 and stamps[-1] > stamps[0] else None
    return {"wall_s": wall, "trials_per_s": n / wall, "steady_trials_per_s": steady,
            "first_result_s": stamps[0], "cpu_s_per_trial": sum(cpu) / n, "outcomes": outcomes}


def noop(x: int) -> int:
    return x


def task_overhead(tasks: int) -> dict:
    import ray

    ray.init(address="local", num_cpus=1, include_dashboard=False, logging_level="ERROR",
             _node_ip_address="127.0.0.1")
    try:
        list(run_jobs(noop, list(range(20)), EngineSpec("ray", chunk_size=1)))  # worker up
        t0 = time.perf_counter()
        list(run_jobs(noop, list(range(tasks)), EngineSpec("ray", chunk_size=1)))
        per_task = (time.perf_counter() - t0) / tasks
        t0 = time.perf_counter()
        list(run_jobs(noop, list(range(tasks)), EngineSpec("ray", chunk_size=tasks)))
        one_chunk = time.perf_counter() - t0
    finally:
        ray.shutdown()
    return {"tasks": tasks, "per_task_ms": 1e3 * per_task, "one_chunk_of_all_ms": 1e3 * one_chunk}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=40)
    ap.add_argument("--methods", default="proposed")
    ap.add_argument("--tasks", type=int, default=1000, help="no-op tasks for the overhead")
    ap.add_argument("--out", default=None, help="folder for engine.json (default: print only)")
    args = ap.parse_args()
    st = BenchmarkSettings(config="paper", methods=args.methods.split(","), trials=args.trials)
    jobs = [(asdict(st), m, i) for i in range(st.trials) for m in st.methods]
    load_before = os.getloadavg()
    runs = {}
    for engine in ("local", "ray"):
        for workers in (1, 2):
            runs[(engine, workers)] = timed_run(jobs, EngineSpec(engine, workers))
            print(f"{engine} x{workers}: {runs[(engine, workers)]['wall_s']:.1f} s", flush=True)
    reference = runs[("local", 1)]["outcomes"]
    same = all(r["outcomes"] == reference for r in runs.values())
    overhead = task_overhead(args.tasks)
    load_after = os.getloadavg()
    print(f"\n{len(jobs)} trials ({args.methods}, paper config, seeds 0..{args.trials - 1}); "
          f"{os.cpu_count()} CPUs, {platform.processor() or platform.machine()}, load average "
          f"before {load_before[0]:.2f}, after {load_after[0]:.2f}; per-trial outcomes equal "
          f"across all runs: {same}\n")
    print("| engine | workers | wall clock (s) | trials/s | speedup | steady trials/s "
          "| steady speedup | first result (s) | CPU s/trial |")
    print("|---|---|---|---|---|---|---|---|---|")
    for (engine, workers), r in runs.items():
        base = runs[(engine, 1)]
        print(f"| {engine} | {workers} | {r['wall_s']:.1f} | {r['trials_per_s']:.3f} "
              f"| {r['trials_per_s'] / base['trials_per_s']:.2f}x "
              f"| {r['steady_trials_per_s']:.3f} "
              f"| {r['steady_trials_per_s'] / base['steady_trials_per_s']:.2f}x "
              f"| {r['first_result_s']:.1f} | {r['cpu_s_per_trial']:.3f} |")
    print(f"\nRay, no-op jobs one per task on a 1-CPU local cluster: "
          f"{overhead['per_task_ms']:.2f} ms per task ({overhead['tasks']} tasks); all "
          f"{overhead['tasks']} in one task: {overhead['one_chunk_of_all_ms']:.1f} ms. "
          f"Automatic chunk for these {len(jobs)} jobs on 2 CPUs: "
          f"{auto_chunk_size(len(jobs), 2)} trials per task.")
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        payload = {"trials": len(jobs), "methods": args.methods, "equal_outcomes": same,
                   "load_average": [load_before, load_after], "overhead": overhead,
                   "runs": [{"engine": e, "workers": w,
                             **{k: v for k, v in r.items() if k != "outcomes"}}
                            for (e, w), r in runs.items()]}
        (out / "engine.json").write_text(json.dumps(payload, indent=1) + "\n")


if __name__ == "__main__":
    main()
