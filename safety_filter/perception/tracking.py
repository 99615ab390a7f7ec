"""Obstacle tracks across scans and their velocity estimates (moving obstacles).

Each scan's fits are matched to tracks: by label when the sensor labels its points (the env's
protocol: a label is the obstacle's index and stays the same from scan to scan), otherwise by the
nearest predicted centre within a gate (the clustering path, whose labels are new every scan).
A track's velocity is the least-squares slope of its fitted centres against time over the last
``window`` scans. A slope, not the difference of two scans: a fitted centre jitters by centimetres
from scan to scan (the hits are noisy and the visible face changes with the viewpoint), which a
difference over one 0.1 s period turns into tens of cm/s; the slope over ``K`` scans divides that
noise by ``dt * sqrt(sum (t - t_bar)^2)`` (about ``dt * K^1.5 / sqrt(12)``), at the price of a lag
of about ``K dt / 2`` after a change of velocity (a reflection off the arena border). What error
remains is covered by the conformal prediction region (``agents.calibration``), not assumed away.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


class ObstacleTracker:
    """Tracks of fitted obstacle centres and a velocity per track.

    Args:
        dt: time between scans (s).
        window: scans in the velocity fit (>= 2); a track unseen for this many scans is dropped.
        gate: metres; an unlabelled fit joins the nearest track whose predicted centre is closer
            than this, else it starts a track.
        max_speed: m/s; estimates faster than this are scaled down to it (a bound on what the
            world's obstacles can do, so that one bad fit cannot produce an absurd drift term).
    """

    def __init__(self, dt: float, window: int = 8, gate: float = 1.0,
                 max_speed: float = 2.0) -> None:
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be finite and > 0, got {dt!r}")
        if isinstance(window, bool) or not isinstance(window, (int, np.integer)) or window < 2:
            raise ValueError(f"window must be an integer >= 2, got {window!r}")
        if not (math.isfinite(gate) and gate > 0):
            raise ValueError(f"gate must be finite and > 0, got {gate!r}")
        if not (math.isfinite(max_speed) and max_speed > 0):
            raise ValueError(f"max_speed must be finite and > 0, got {max_speed!r}")
        self.dt, self.window, self.gate, self.max_speed = float(dt), int(window), gate, max_speed
        self.reset()

    def reset(self) -> None:
        """Forget every track (a new episode)."""
        self._step = 0
        self._labelled: dict[int, deque[tuple[int, FloatArray]]] = {}
        self._anonymous: dict[int, deque[tuple[int, FloatArray]]] = {}
        self._next_id = 0

    @property
    def num_tracks(self) -> int:
        """Tracks alive (seen in the last ``window`` scans)."""
        return len(self._labelled) + len(self._anonymous)

    def update(self, centers: ArrayLike, labels: ArrayLike | None = None) -> FloatArray:
        """Add one scan's fitted centres; return each fit's velocity estimate ``(N, 2)`` (m/s).

        Args:
            centers: ``(N, 2)`` fitted centres, world frame.
            labels: ``(N,)`` sensor labels (``>= 0``: matched by label), or None / ``-1`` entries
                for fits matched by position.

        A fit seen for the first time has velocity 0 (nothing to compare with yet).
        """
        c = np.asarray(centers, dtype=np.float64).reshape(-1, 2)
        n = c.shape[0]
        if not np.isfinite(c).all():
            raise ValueError("centers must be finite")
        lab = np.full(n, -1, dtype=np.int64) if labels is None else np.asarray(labels)
        if lab.shape != (n,):
            raise ValueError(f"labels must have shape ({n},), got {lab.shape}")
        step = self._step
        self._step += 1
        ids: list[deque[tuple[int, FloatArray]]] = [None] * n  # type: ignore[list-item]
        for j in np.flatnonzero(lab >= 0):
            ids[j] = self._labelled.setdefault(int(lab[j]), deque(maxlen=self.window))
        free = [j for j in range(n) if lab[j] < 0]
        if free:
            self._associate(c, free, ids, step)
        out = np.zeros((n, 2))
        for j in range(n):
            ids[j].append((step, c[j].copy()))
            out[j] = self._velocity(ids[j])
        self._forget(step)
        return out

    def _associate(self, c: FloatArray, free: list[int], ids: list, step: int) -> None:
        # Greedy nearest-first matching of unlabelled fits to predicted track centres.
        tracks = list(self._anonymous.items())
        pairs = []
        for k, (_, track) in enumerate(tracks):
            last_step, last = track[-1]
            pred = last + self._velocity(track) * self.dt * (step - last_step)
            for j in free:
                d = float(np.hypot(*(c[j] - pred)))
                if d < self.gate:
                    pairs.append((d, j, k))
        pairs.sort()
        used_fit, used_track = set(), set()
        for _, j, k in pairs:
            if j in used_fit or k in used_track:
                continue
            used_fit.add(j)
            used_track.add(k)
            ids[j] = tracks[k][1]
        for j in free:
            if j not in used_fit:
                ids[j] = self._anonymous[self._next_id] = deque(maxlen=self.window)
                self._next_id += 1

    def _velocity(self, track: deque[tuple[int, FloatArray]]) -> FloatArray:
        if len(track) < 2:
            return np.zeros(2)
        t = np.array([s for s, _ in track], dtype=np.float64) * self.dt
        p = np.array([q for _, q in track])
        tc = t - t.mean()
        w = tc @ (p - p.mean(axis=0)) / (tc @ tc)
        speed = float(np.hypot(w[0], w[1]))
        return w * (self.max_speed / speed) if speed > self.max_speed else w

    def _forget(self, step: int) -> None:
        for book in (self._labelled, self._anonymous):
            for key in [k for k, tr in book.items() if step - tr[-1][0] >= self.window]:
                del book[key]


__all__ = ["ObstacleTracker"]
