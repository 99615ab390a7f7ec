"""Per-step latency of the whole safety filter, native against CVXPY (a benchmark, not a test).

One call of :meth:`~safety_filter.filter.CPVolumeCBFFilter.filter_point_cloud` is timed: the
ellipse fits, one scaling SOCP per obstacle with its derivatives, the volume SDP and the QP.
Inputs are realistic: a RiskNav scene with ``N`` obstacles placed around the robot within lidar
range (disjoint, semi-axes 0.4-1.0 m, so every one is seen), robot poses jittered near the
centre, and the labelled noisy point cloud of the env's lidar at each pose. Every backend gets
the same poses and clouds. The first calls (numba loading, CVXPY compilation per row count) are
warm-up and not timed.
"""

from __future__ import annotations

import math
import platform
import time
from typing import Any

import numpy as np

#: Obstacle counts of the table.
DEFAULT_COUNTS = (2, 4, 8, 16)


def make_scene(n: int, rng: np.random.Generator, centre: tuple[float, float] = (10.0, 10.0)
               ) -> list[Any]:
    """``n`` disjoint ellipses in a ring 1.6-6.5 m around ``centre`` (rejection sampling)."""
    from safety_filter.geometry import Ellipse

    obstacles: list[Ellipse] = []
    discs: list[tuple[float, float, float]] = []
    while len(obstacles) < n:
        for _ in range(10_000):
            r = rng.uniform(1.6, 6.5)
            phi = rng.uniform(-math.pi, math.pi)
            cx, cy = centre[0] + r * math.cos(phi), centre[1] + r * math.sin(phi)
            a, b = rng.uniform(0.4, 1.0, 2)
            bound = max(a, b)
            if r - bound < 1.4:
                continue
            if all(math.hypot(cx - x, cy - y) > bound + rad + 0.2 for x, y, rad in discs):
                discs.append((cx, cy, bound))
                obstacles.append(Ellipse.from_axes((cx, cy), (a, b), rng.uniform(0, math.pi)))
                break
        else:  # pragma: no cover - the ring has room for far more than 16
            raise RuntimeError(f"could not place {n} obstacles")
    return obstacles


def make_inputs(n: int, samples: int, seed: int = 0, config: Any = "paper"
                ) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """``samples`` (state, points, labels, u_ref) tuples of a scene with ``n`` obstacles."""
    import gymnasium as gym

    import risk_nav_env  # noqa: F401

    rng = np.random.default_rng(seed + 1000 * n)
    obstacles = make_scene(n, rng)
    env = gym.make("RiskNav-v0", config=config)
    out = []
    # A slow walk through the scene: consecutive samples are consecutive scans (0.05 m and a few
    # degrees apart), as the recommended preset's scan fusion expects, in the env's protocol
    # (one row per ray, label -1 for no return).
    state = np.array([10.0, 10.0, rng.uniform(-math.pi, math.pi)])
    env.reset(seed=seed, options={"obstacles": obstacles, "start": state})
    for _ in range(samples):
        _, _, _, _, info = env.step(np.array([0.0, rng.uniform(-0.3, 0.3)], dtype=np.float32))
        state = info["robot_state"]
        if np.hypot(state[0] - 10.0, state[1] - 10.0) > 0.3:  # stay near the centre
            env.reset(seed=seed, options={"obstacles": obstacles, "start": (10.0, 10.0, state[2])})
        u_ref = np.array([rng.uniform(0.5, 1.0), rng.uniform(-0.5, 0.5)])
        out.append((state.copy(), info["point_cloud"], info["point_labels"], u_ref))
    env.close()
    return out


def time_filters(filters: dict[str, Any], inputs: list[tuple[np.ndarray, ...]], warmup: int = 3
                 ) -> dict[str, dict[str, Any]]:
    """Time ``filt.filter_point_cloud`` of every filter on each input, interleaved.

    The filters take turns on every input, so a change of machine load hits all of them alike
    (their ratio is what the table reports). Per-call ms and the stage means, per filter.
    """
    def scan_labels(filt: Any, labels: np.ndarray) -> np.ndarray | None:
        return None if filt.config.perception == "segments" else labels  # reads none

    for state, points, labels, u_ref in inputs[:warmup]:
        for filt in filters.values():
            filt.filter_point_cloud(state, points, scan_labels(filt, labels), u_ref)
    for filt in filters.values():
        filt.reset_timings()
    times: dict[str, list[float]] = {k: [] for k in filters}
    statuses: dict[str, dict[str, int]] = {k: {} for k in filters}
    fitted: dict[str, list[int]] = {k: [] for k in filters}
    for state, points, labels, u_ref in inputs[warmup:]:
        for name, filt in filters.items():
            t0 = time.perf_counter()
            res = filt.filter_point_cloud(state, points, scan_labels(filt, labels), u_ref)
            times[name].append(time.perf_counter() - t0)
            status = str(res.status)
            statuses[name][status] = statuses[name].get(status, 0) + 1
            fitted[name].append(res.h.shape[0])
    out = {}
    for name, filt in filters.items():
        ms = 1e3 * np.asarray(times[name])
        calls = max(filt.calls, 1)
        out[name] = {
            "median_ms": float(np.median(ms)),
            "p90_ms": float(np.percentile(ms, 90)),
            "mean_ms": float(ms.mean()),
            "stages_ms": {k: 1e3 * v / calls for k, v in filt.timings.items()},
            "statuses": statuses[name],
            "obstacles_fitted": float(np.mean(fitted[name])),
            "samples": len(times[name]),
        }
    return out


def time_filter(filt: Any, inputs: list[tuple[np.ndarray, ...]], warmup: int = 3
                ) -> dict[str, Any]:
    """Time one filter (see :func:`time_filters`)."""
    return time_filters({"filter": filt}, inputs, warmup)["filter"]


def is_preset_row(name: str) -> bool:
    """Whether a latency row names a filter preset (id or bare name), not a paper backend."""
    from safety_filter.config import FILTER_PRESETS

    return name in FILTER_PRESETS and name != "paper"


def _make_filter(backend: str, cal: Any) -> Any:
    from safety_filter import CPVolumeCBFFilter
    from safety_filter.config import FILTER_PRESETS

    if is_preset_row(backend):  # a preset, native solvers, its own calibration
        # The paper world's sensor (read by the label-free perception); the predictive
        # presets' calibrations are the dynamic world's, whose sensor is the same.
        sensor = {"range_noise": 2.0 / 3.0, "max_range": 8.0}
        preset = FILTER_PRESETS[backend]
        kwargs = ({} if preset.motion == "tracked" else cal.wrapper_kwargs(backend))
        filt = CPVolumeCBFFilter(config=backend, **kwargs, **sensor)
        filt.set_workspace((0.0, 0.0, 20.0, 20.0))  # the paper arena, as the wrapper does
        return filt
    return CPVolumeCBFFilter(config="paper", backend=backend, **cal.wrapper_kwargs())


def measure_latency(
    counts: tuple[int, ...] = DEFAULT_COUNTS,
    backends: tuple[str, ...] = ("native", "osqp", "recommended", "scs"),
    samples: int = 200,
    cvxpy_samples: int = 30,
    seed: int = 0,
    calibration: str = "paper",
    progress: bool = True,
) -> dict[str, Any]:
    """The latency table's data: ``{"rows": [{"obstacles", "backend", ...}], "settings": ...}``.

    Args:
        counts: obstacle counts.
        backends: filter backends of the paper preset (``native``, ``osqp``: native with the QP
            in OSQP, ``scs``, ``clarabel``), and
            ``recommended``: the recommended preset with the native solvers; ``predictive``:
            the moving-obstacle preset (tracks, predictions, time-varying rows), native.
        samples: timed calls per count for the native backend.
        cvxpy_samples: timed calls per count for the CVXPY backends (slow).
        seed: seeds the scenes, poses and sensor noise.
        calibration: calibration for Delta (the paper's stand-in if unavailable).
        progress: a tqdm bar.
    """
    from tqdm.auto import tqdm

    from agents.evaluation.episodes import resolve_calibration
    from safety_filter.filter import warm_up

    warm_up()  # every kernel compiled or loaded before anything is timed

    cal = resolve_calibration(calibration)
    rows = []
    fast = [b for b in backends if b in ("native", "osqp") or is_preset_row(b)]
    slow = [b for b in backends if b not in fast]
    bar = tqdm(total=len(counts) * (bool(fast) + len(slow)), desc="latency",
               disable=not progress)
    for n in counts:
        inputs_all = make_inputs(n, max(samples, cvxpy_samples) + 10, seed)
        stats = {}
        if fast:
            stats.update(time_filters({b: _make_filter(b, cal) for b in fast},
                                      inputs_all[: samples + 10], warmup=10))
            bar.update()
        for backend in slow:
            stats[backend] = time_filter(_make_filter(backend, cal),
                                         inputs_all[: cvxpy_samples + 10], warmup=10)
            bar.update()
        rows += [{"obstacles": n, "backend": b, **stats[b]} for b in backends]
    bar.close()
    return {
        "rows": rows,
        "settings": {
            "counts": list(counts), "backends": list(backends), "samples": samples,
            "cvxpy_samples": cvxpy_samples, "seed": seed, "delta": cal.delta,
            "delta_source": cal.source,
        },
        "machine": {"platform": platform.platform(), "python": platform.python_version()},
    }


def format_latency_table(data: dict[str, Any]) -> str:
    """Markdown: one row per obstacle count, median and p90 per backend, and the speed-up."""
    backends = data["settings"]["backends"]
    by = {(r["obstacles"], r["backend"]): r for r in data["rows"]}
    head = "| obstacles (fitted) | " + " | ".join(
        f"{b} median (ms) | {b} p90 (ms)" for b in backends
    )
    if "native" in backends and len(backends) > 1:
        head += " | " + " | ".join(f"{b} / native (median)" for b in backends if b != "native")
    lines = [head + " |", "|" + "---|" * (head.count("|"))]
    for n in data["settings"]["counts"]:
        fitted = by[(n, backends[0])]["obstacles_fitted"]
        cells = [f"{n} ({fitted:.1f})"]
        for b in backends:
            r = by[(n, b)]
            cells += [f"{r['median_ms']:.3f}", f"{r['p90_ms']:.3f}"]
        if "native" in backends and len(backends) > 1:
            base = by[(n, "native")]["median_ms"]
            cells += [f"{by[(n, b)]['median_ms'] / base:.{2 if is_preset_row(b) else 0}f}x"
                      for b in backends if b != "native"]
        lines.append("| " + " | ".join(cells) + " |")
    stage_lines = ["", "Mean per stage (ms): perception (of it: segmentation and association) / "
                   "SOCPs + derivatives / SDP + dV/dx / QP", ""]
    for r in data["rows"]:
        s = r["stages_ms"]
        stage_lines.append(
            f"- {r['obstacles']} obstacles, {r['backend']}: {s['fit']:.3f} "
            f"({s.get('segment', 0.0):.3f}) / {s['socp']:.3f} / {s['sdp']:.3f} / {s['qp']:.3f} "
            f"(total {s['total']:.3f}); statuses {r['statuses']}"
        )
    return "\n".join(lines + stage_lines)


__all__ = ["DEFAULT_COUNTS", "format_latency_table", "make_inputs", "make_scene",
           "measure_latency", "time_filter", "time_filters"]
