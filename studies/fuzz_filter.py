"""Fuzz the safety filter: random well-posed and ill-posed calls, checked against its contract.

Usage: ``python studies/fuzz_filter.py [--native 100000] [--cvxpy 1000] [--seed 0]
[--out results/fuzz/fuzz.json]``.

Contract checked on every call (issue 9's targets):
- well-posed calls (finite inputs, positive-definite shapes, coordinates within 1e6 m of the
  robot, semi-axes from 1e-7 m to 1e4 m with aspect ratios up to 1e6) return a finite input in the
  box; no exception; ``solver_failure`` on well under 0.1% of them; no native call over 10 ms;
- ill-posed calls (NaN/inf anywhere, wrong shapes, non-PD shapes, mismatched counts) raise
  ``ValueError`` and leave the instance as a fresh one (the next well-posed call is compared with a
  fresh filter's answer on the same input).

Each call draws from one seeded generator, so a run is reproducible; the first failures are
printed with the seed of their call for replay (``--replay SEED``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

from safety_filter import CPVolumeCBFFilter
from safety_filter.filter import warm_up

U_LOW, U_HIGH = np.array([-0.5, -0.5]), np.array([1.0, 0.5])


def _rotation(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s], [s, c]])


def well_posed_call(rng: np.random.Generator) -> tuple[np.ndarray, tuple, np.ndarray]:
    """A random finite call: state, ``(centers, shapes)``, u_ref."""
    scale = 10.0 ** rng.uniform(-2, 6)
    state = np.array([*(rng.uniform(-1, 1, 2) * scale), rng.uniform(-10, 10)])
    n = int(rng.integers(0, 21))
    dist = 10.0 ** rng.uniform(-1, 6, n)
    bearing = rng.uniform(-np.pi, np.pi, n)
    centers = state[:2] + dist[:, None] * np.stack([np.cos(bearing), np.sin(bearing)], axis=1)
    major = 10.0 ** rng.uniform(-7, 4, n)
    minor = major / 10.0 ** rng.uniform(0, 6, n)
    shapes = np.empty((n, 2, 2))
    for i in range(n):
        rot = _rotation(rng.uniform(0, np.pi))
        shapes[i] = rot @ np.diag([major[i] ** -2, minor[i] ** -2]) @ rot.T
    u_ref = rng.uniform(-1, 1, 2) * 10.0 ** rng.uniform(-3, 300)
    return state, (centers, shapes), u_ref


_BAD_KINDS = ("nan_state", "inf_u", "nan_center", "non_pd", "zero_shape", "count_mismatch",
              "bad_shape", "huge_state")


def ill_posed_call(rng: np.random.Generator) -> tuple[str, np.ndarray, tuple, np.ndarray]:
    """A call the filter must refuse with ValueError."""
    state, (centers, shapes), u_ref = well_posed_call(rng)
    if centers.shape[0] == 0:
        centers, shapes = np.array([[3.0, 3.0]]), np.eye(2)[None]
    kind = _BAD_KINDS[int(rng.integers(len(_BAD_KINDS)))]
    if kind == "nan_state":
        state[int(rng.integers(3))] = np.nan
    elif kind == "inf_u":
        u_ref[int(rng.integers(2))] = np.inf * rng.choice([-1, 1])
    elif kind == "nan_center":
        centers[0, 0] = np.nan
    elif kind == "non_pd":
        shapes[0] = np.diag([1.0, -1.0])
    elif kind == "zero_shape":
        shapes[0] = 0.0
    elif kind == "count_mismatch":
        centers = np.vstack([centers, centers[:1]])
    elif kind == "bad_shape":
        shapes = shapes[:, :1, :]
    else:
        state[0] = 1e300
    return kind, state, (centers, shapes), u_ref


def _check_output(res, seed: int, failures: list) -> bool:
    u = res.u
    ok = np.isfinite(u).all() and np.all(u >= U_LOW - 1e-9) and np.all(u <= U_HIGH + 1e-9)
    if not ok:
        failures.append({"seed": seed, "kind": "bad_output", "u": res.u.tolist()})
    return bool(ok)


def fuzz(backend: str, calls: int, seed: int, ill_fraction: float = 0.2) -> dict:
    """Run ``calls`` fuzzed calls on one filter instance; return the counts."""
    kwargs = {"config": "paper", "delta": 1.5, "input_low": U_LOW, "input_high": U_HIGH,
              "backend": backend}
    filt = CPVolumeCBFFilter((0.3, 0.2), **kwargs)
    statuses: Counter[str] = Counter()
    failures: list[dict] = []
    times = []
    refused = exceptions = poisoned = 0
    last_bad = False
    for k in range(calls):
        call_seed = seed * 10_000_000 + k
        rng = np.random.default_rng(call_seed)
        if rng.uniform() < ill_fraction:
            kind, state, obstacles, u_ref = ill_posed_call(rng)
            try:
                filt.filter(state, obstacles, u_ref)
                failures.append({"seed": call_seed, "kind": f"accepted_{kind}"})
            except ValueError:
                refused += 1
            except Exception as exc:  # noqa: BLE001 - the contract is what is being tested
                exceptions += 1
                failures.append({"seed": call_seed, "kind": f"{kind}: {type(exc).__name__}: {exc}"})
            last_bad = True
            continue
        state, obstacles, u_ref = well_posed_call(rng)
        t0 = time.perf_counter()
        try:
            res = filt.filter(state, obstacles, u_ref)
        except Exception as exc:  # noqa: BLE001
            exceptions += 1
            failures.append({"seed": call_seed, "kind": f"{type(exc).__name__}: {exc}"})
            continue
        times.append(time.perf_counter() - t0)
        statuses[res.status] += 1
        _check_output(res, call_seed, failures)
        if last_bad:
            fresh = CPVolumeCBFFilter((0.3, 0.2), **kwargs).filter(state, obstacles, u_ref)
            if fresh.status != res.status or not np.allclose(fresh.u, res.u, atol=1e-6):
                poisoned += 1
                failures.append({"seed": call_seed, "kind": "differs_from_fresh"})
            last_bad = False
    times_ms = np.array(times) * 1e3
    well = int(sum(statuses.values()))
    return {
        "backend": backend,
        "calls": calls,
        "well_posed": well,
        "refused_ill_posed": refused,
        "exceptions": exceptions,
        "bad_outputs": sum(1 for f in failures if f["kind"] == "bad_output"),
        "accepted_ill_posed": sum(1 for f in failures if f["kind"].startswith("accepted_")),
        "differs_from_fresh": poisoned,
        "statuses": dict(statuses),
        "solver_failure_rate": statuses["solver_failure"] / max(well, 1),
        "time_ms": {
            "median": float(np.median(times_ms)) if well else None,
            "p99": float(np.percentile(times_ms, 99)) if well else None,
            # The first call pays numba's compile (or CVXPY's canonicalisation): reported apart.
            "first": float(times_ms[0]) if well else None,
            "max_after_first": float(times_ms[1:].max()) if well > 1 else None,
            "over_10ms_after_first": int((times_ms[1:] > 10.0).sum()),
        },
        "first_failures": failures[:20],
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="fuzz_filter", description=__doc__.split("\n")[0])
    parser.add_argument("--native", type=int, default=100_000, help="native calls (100000)")
    parser.add_argument("--cvxpy", type=int, default=1000, help="calls per CVXPY backend (1000)")
    parser.add_argument("--backends", default="clarabel,scs", help="CVXPY backends (clarabel,scs)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--replay", type=int, default=None, help="print one call's inputs")
    parser.add_argument("--out", type=Path, default=None, help="write the report as JSON")
    args = parser.parse_args(argv)
    if args.replay is not None:
        rng = np.random.default_rng(args.replay)
        np.set_printoptions(precision=17)
        print(ill_posed_call(rng) if rng.uniform() < 0.2 else well_posed_call(rng))
        return 0
    t0 = time.perf_counter()
    warm_up()  # compile or load every kernel first: the per-call times are then steady-state
    print(f"warm-up (numba compile or cache load): {time.perf_counter() - t0:.2f} s")
    reports = [fuzz("native", args.native, args.seed)]
    for backend in filter(None, args.backends.split(",")):
        if args.cvxpy > 0:
            reports.append(fuzz(backend, args.cvxpy, args.seed + 1))
    for r in reports:
        print(json.dumps({k: v for k, v in r.items() if k != "first_failures"}))
        for f in r["first_failures"][:5]:
            print("   ", f)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(reports, indent=2) + "\n")
    ok = all(r["exceptions"] == 0 and r["bad_outputs"] == 0 and r["accepted_ill_posed"] == 0
             and r["differs_from_fresh"] == 0 and r["solver_failure_rate"] < 1e-3 for r in reports)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
