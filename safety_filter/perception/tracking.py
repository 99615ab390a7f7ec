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
from typing import Any

import numba as nb
import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


@nb.njit(cache=True)
def _record_and_slopes(times, points, count, last, rows, centers, step, window, dt, max_speed,
                       min_sightings, shrinkage, out):  # pragma: no cover - compiled
    """Store each fit in its track's ring buffer, then each track's least-squares slope."""
    for j in range(rows.size):
        r = rows[j]
        slot = count[r] % window
        times[r, slot] = step
        points[r, slot, 0], points[r, slot, 1] = centers[j, 0], centers[j, 1]
        count[r] += 1
        last[r] = step
    _slopes(times, points, count, rows, window, dt, max_speed, min_sightings, shrinkage, out)


@nb.njit(cache=True)
def _slopes(times, points, count, rows, window, dt, max_speed, min_sightings, shrinkage,
            out):  # pragma: no cover
    for j in range(rows.size):
        r = rows[j]
        k = min(count[r], window)
        out[j, 0] = out[j, 1] = 0.0
        if k < max(2, min_sightings):
            continue
        t_bar = px = py = 0.0
        for i in range(k):
            t_bar += times[r, i] * dt
            px += points[r, i, 0]
            py += points[r, i, 1]
        t_bar /= k
        px /= k
        py /= k
        den = nx = ny = 0.0
        for i in range(k):
            tc = times[r, i] * dt - t_bar
            den += tc * tc
            nx += tc * (points[r, i, 0] - px)
            ny += tc * (points[r, i, 1] - py)
        # shrinkage = (centre noise / prior speed)^2, s^2: the posterior mean of the slope under
        # a zero-mean Gaussian prior on the velocity (ridge); 0 is the least-squares slope.
        wx, wy = nx / (den + shrinkage), ny / (den + shrinkage)
        speed = math.hypot(wx, wy)
        if speed > max_speed:
            wx, wy = wx * max_speed / speed, wy * max_speed / speed
        out[j, 0], out[j, 1] = wx, wy


#: Turn rates (rad/s) are estimated from at least this many sightings, kept within this bound,
#: and set to 0 for tracks slower than this (m/s; a slow track's heading is mostly noise).
TURN_MIN_SIGHTINGS = 8
MAX_TURN_RATE = 1.0
TURN_MIN_SPEED = 0.05


@nb.njit(cache=True)
def _turn_rates(times, points, count, rows, window, dt, out):  # pragma: no cover - compiled
    """Each track's turn rate, or 0 where constant velocity explains its centres as well.

    Per track, least squares of its stored centres against time, a line (constant velocity,
    4 parameters) and a parabola (6: a constant acceleration, which a constant turn rate is
    to first order); the model with the smaller BIC, ``n ln(RSS / n) + p ln n`` over the
    ``n = 2 k`` coordinates, is chosen (from the data: no assumption of the world's law). For
    the parabola, the turn rate is ``(v x a) / |v|^2`` at the latest sighting.
    """
    for j in range(rows.size):
        r = rows[j]
        k = min(count[r], window)
        out[j] = 0.0
        if k < TURN_MIN_SIGHTINGS:
            continue
        t_bar = 0.0
        t_last = -1e300
        for i in range(k):
            t_bar += times[r, i] * dt
            t_last = max(t_last, times[r, i] * dt)
        t_bar /= k
        # Normal equations of [1, t, t^2] (t centred), solved by Cramer's rule per axis.
        s0, s1, s2, s3, s4 = float(k), 0.0, 0.0, 0.0, 0.0
        for i in range(k):
            tc = times[r, i] * dt - t_bar
            s1 += tc
            s2 += tc * tc
            s3 += tc * tc * tc
            s4 += tc * tc * tc * tc
        det_l = s0 * s2 - s1 * s1
        det_q = s0 * (s2 * s4 - s3 * s3) - s1 * (s1 * s4 - s2 * s3) + s2 * (s1 * s3 - s2 * s2)
        if det_l <= 1e-12 or abs(det_q) <= 1e-12:
            continue
        rss_l = rss_q = 0.0
        vel = np.zeros(2)
        acc = np.zeros(2)
        for ax in range(2):
            y0 = y1 = y2 = 0.0
            for i in range(k):
                tc = times[r, i] * dt - t_bar
                y = points[r, i, ax]
                y0 += y
                y1 += tc * y
                y2 += tc * tc * y
            b_l = (s0 * y1 - s1 * y0) / det_l
            a_l = (y0 - b_l * s1) / s0
            a_q = (y0 * (s2 * s4 - s3 * s3) - s1 * (y1 * s4 - y2 * s3)
                   + s2 * (y1 * s3 - y2 * s2)) / det_q
            b_q = (s0 * (y1 * s4 - y2 * s3) - y0 * (s1 * s4 - s2 * s3)
                   + s2 * (s1 * y2 - y1 * s2)) / det_q
            c_q = (s0 * (s2 * y2 - s3 * y1) - s1 * (s1 * y2 - s2 * y1)
                   + y0 * (s1 * s3 - s2 * s2)) / det_q
            for i in range(k):
                tc = times[r, i] * dt - t_bar
                y = points[r, i, ax]
                rss_l += (y - a_l - b_l * tc) ** 2
                rss_q += (y - a_q - b_q * tc - c_q * tc * tc) ** 2
            vel[ax] = b_q + 2.0 * c_q * (t_last - t_bar)
            acc[ax] = 2.0 * c_q
        n = 2.0 * k
        floor = 1e-12 * n  # exact fits: no log of 0
        bic_l = n * math.log(max(rss_l, floor) / n) + 4.0 * math.log(n)
        bic_q = n * math.log(max(rss_q, floor) / n) + 6.0 * math.log(n)
        speed2 = vel[0] * vel[0] + vel[1] * vel[1]
        if bic_q >= bic_l or speed2 < TURN_MIN_SPEED * TURN_MIN_SPEED:
            continue
        w = (vel[0] * acc[1] - vel[1] * acc[0]) / speed2
        out[j] = min(max(w, -MAX_TURN_RATE), MAX_TURN_RATE)


class ObstacleTracker:
    """Tracks of fitted obstacle centres and a velocity per track.

    Args:
        dt: time between scans (s).
        window: samples in each track's velocity fit (>= 2): its last ``window`` sightings; a
            track unseen for ``window`` scans is dropped.
        gate: metres; an unlabelled fit joins the nearest track whose predicted centre is closer
            than this, else it starts a track.
        max_speed: m/s; estimates faster than this are scaled down to it (a bound on what the
            world's obstacles can do, so that one bad fit cannot produce an absurd drift term).
        min_sightings: a track's velocity is 0 (the obstacle treated as static) until it has been
            seen this often (>= 2): a slope over two or three jittering centres is mostly noise
            (0.1 m of jitter over one 0.1 s scan reads as 1 m/s).
        shrinkage: s^2, ``(sigma_c / sigma_v)^2`` for centres jittering by ``sigma_c`` (m) and a
            zero-mean Gaussian prior of ``sigma_v`` (m/s) on each velocity component: the slope
            becomes ``sum (t - t_bar)(c - c_bar) / (sum (t - t_bar)^2 + shrinkage)``, its
            posterior mean. It pulls young tracks' slopes toward 0 (5 sightings span only
            0.1 s^2) and leaves long ones nearly unchanged. 0: the least-squares slope.
        inherit: metres (0: off). A label seen for the first time whose centre lies this near
            the predicted centre of a label that was seen in the previous scan but not in this
            one takes over that label's sightings, moved by the offset between the two
            centres: its velocity continues instead of starting from 0. For the label-free
            segment tracker, which gives an obstacle a new id when its centre jumps off the
            prediction (a merge or split of segments, a swap): the new id is the same obstacle
            or part of it far more often than not, and a new id's velocity, 0 and then shrunk
            toward 0 for about 2 s, is wrong by the obstacle's whole speed exactly when it is
            near (traced: 7 of 16 collisions of the label-free predictive-v4 that the labelled
            predictive-v3 avoided, on tuning seeds, had a restart in the last second).

    The tracks live in fixed-width ring buffers (one row per track) so that one update of N
    fits is a few vectorised numpy calls, not N Python loops: the filter runs it every step.
    """

    @classmethod
    def from_section(cls, section: Any, dt: float) -> ObstacleTracker:
        """The tracker of a filter config's ``tracking`` section (``cfg.sections.tracking``).

        At the control period ``dt`` (s): ``track_window`` sightings per velocity fit, speeds
        capped at ``max_obstacle_speed``, ``track_min_sightings`` and ``track_shrinkage``.
        """
        return cls(dt, section.track_window, max_speed=section.max_obstacle_speed,
                   min_sightings=section.track_min_sightings, shrinkage=section.track_shrinkage,
                   turn_rates=getattr(section, "prediction", "reflect") != "reflect",
                   inherit=getattr(section, "restart_inherit", 0.0))

    def __init__(self, dt: float, window: int = 8, gate: float = 1.0,
                 max_speed: float = 2.0, min_sightings: int = 2, shrinkage: float = 0.0,
                 turn_rates: bool = False, inherit: float = 0.0) -> None:
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be finite and > 0, got {dt!r}")
        if isinstance(window, bool) or not isinstance(window, (int, np.integer)) or window < 2:
            raise ValueError(f"window must be an integer >= 2, got {window!r}")
        if not (math.isfinite(gate) and gate > 0):
            raise ValueError(f"gate must be finite and > 0, got {gate!r}")
        if not (math.isfinite(max_speed) and max_speed > 0):
            raise ValueError(f"max_speed must be finite and > 0, got {max_speed!r}")
        if (isinstance(min_sightings, bool) or not isinstance(min_sightings, (int, np.integer))
                or min_sightings < 2):
            raise ValueError(f"min_sightings must be an integer >= 2, got {min_sightings!r}")
        self.dt, self.window, self.gate, self.max_speed = float(dt), int(window), gate, max_speed
        if not (math.isfinite(shrinkage) and shrinkage >= 0):
            raise ValueError(f"shrinkage must be finite and >= 0, got {shrinkage!r}")
        self.min_sightings = int(min_sightings)
        self.shrinkage = float(shrinkage)
        if not (math.isfinite(inherit) and inherit >= 0):
            raise ValueError(f"inherit must be finite and >= 0, got {inherit!r}")
        self.inherit = float(inherit)
        #: Whether each update also estimates the fits' turn rates (:attr:`last_turn_rates`).
        self.turn_rates = bool(turn_rates)
        self.reset()

    def reset(self) -> None:
        """Forget every track (a new episode)."""
        self._step = 0
        self._labelled: dict[int, int] = {}  # sensor label -> row
        self._anonymous: dict[int, int] = {}  # track id -> row (fits without labels)
        self._next_id = 0
        cap = 16
        self._times = np.zeros((cap, self.window))  # scan index of each stored sighting
        self._points = np.zeros((cap, self.window, 2))
        self._count = np.zeros(cap, dtype=np.int64)  # sightings stored so far (ring position)
        self._last = np.zeros(cap, dtype=np.int64)  # scan index of the latest sighting
        self._free = list(range(cap - 1, -1, -1))
        self._oldest = 0  # the oldest latest-sighting of a live track (skips most _forget scans)
        #: ``(N,)`` turn rates (rad/s) of the last update's fits (``turn_rates``), else None.
        self.last_turn_rates: FloatArray | None = None

    @property
    def num_tracks(self) -> int:
        """Tracks alive (seen in the last ``window`` scans)."""
        return len(self._labelled) + len(self._anonymous)

    def update(self, centers: ArrayLike, labels: ArrayLike | None = None) -> FloatArray:
        """Add one scan's fitted centres; return each fit's velocity estimate ``(N, 2)`` (m/s).

        Args:
            centers: ``(N, 2)`` fitted centres, world frame.
            labels: ``(N,)`` sensor labels (``>= 0``: matched by label, each at most once), or
                None / ``-1`` entries for fits matched by position.

        A fit seen for the first time has velocity 0 (nothing to compare with yet).
        """
        c = np.asarray(centers, dtype=np.float64).reshape(-1, 2)
        n = c.shape[0]
        if not np.isfinite(c).all():
            raise ValueError("centers must be finite")
        lab = np.full(n, -1, dtype=np.int64) if labels is None else np.asarray(labels)
        if lab.shape != (n,):
            raise ValueError(f"labels must have shape ({n},), got {lab.shape}")
        known = lab[lab >= 0]
        if known.size > 1 and np.unique(known).size != known.size:
            raise ValueError("labels must not repeat (one fit per obstacle)")
        step = self._step
        self._step += 1
        rows = np.empty(n, dtype=np.int64)
        gone = self._just_gone(lab, step) if self.inherit > 0 else None
        for j, key in enumerate(lab.tolist()):
            if key >= 0:
                row = self._labelled.get(key)
                if row is None:
                    row = self._labelled[key] = self._new_row()
                    if gone is not None:
                        self._inherit(row, c[j], gone)
                rows[j] = row
        free = np.flatnonzero(lab < 0)
        if free.size:
            self._associate(c, free, rows, step)
        out = np.empty((n, 2))
        _record_and_slopes(self._times, self._points, self._count, self._last, rows, c, step,
                           self.window, self.dt, self.max_speed, self.min_sightings,
                           self.shrinkage, out)
        if self.turn_rates:
            self.last_turn_rates = np.empty(n)
            _turn_rates(self._times, self._points, self._count, rows, self.window, self.dt,
                        self.last_turn_rates)
        self._forget(step)
        return out

    def _new_row(self) -> int:
        if not self._free:  # grow the ring buffers
            cap = self._count.size
            self._times = np.concatenate([self._times, np.zeros_like(self._times)])
            self._points = np.concatenate([self._points, np.zeros_like(self._points)])
            self._count = np.concatenate([self._count, np.zeros_like(self._count)])
            self._last = np.concatenate([self._last, np.zeros_like(self._last)])
            self._free = list(range(2 * cap - 1, cap - 1, -1))
        row = self._free.pop()
        self._count[row] = 0
        return row

    def _just_gone(self, lab: NDArray[np.int64], step: int
                   ) -> tuple[NDArray[np.int64], FloatArray] | None:
        """Rows of labels seen in the previous scan and not in this one, and their predictions."""
        seen = set(lab[lab >= 0].tolist())
        rows = np.array([r for k, r in self._labelled.items()
                         if k not in seen and self._last[r] == step - 1], dtype=np.int64)
        if rows.size == 0:
            return None
        last = self._points[rows, (self._count[rows] - 1) % self.window]
        return rows, last + self._velocities(rows) * self.dt

    def _inherit(self, row: int, center: FloatArray,
                 gone: tuple[NDArray[np.int64], FloatArray]) -> None:
        """Give a new row the sightings of the nearest label just gone (within ``inherit``)."""
        rows, pred = gone
        d = np.hypot(pred[:, 0] - center[0], pred[:, 1] - center[1])
        k = int(np.argmin(d))
        if d[k] > self.inherit:
            return
        # Moved by the jump, the old centres keep their slope and end where the new id's first
        # sighting continues them: the jump itself is not read as motion.
        src = rows[k]
        self._times[row] = self._times[src]
        self._points[row] = self._points[src] + (center - pred[k])
        self._count[row] = self._count[src]
        self._last[row] = self._last[src]

    def label_velocities(self) -> FloatArray:
        """``(L, 2)`` current velocity estimate of each sensor label ``0 .. L - 1`` (m/s).

        Rows of labels without a live track, or whose track is younger than ``min_sightings``,
        are 0 (as :meth:`update` reports them). Used to move earlier scans' hits to where their
        obstacle is now (motion-compensated scan fusion, ``safety_filter.perception.denoise``).
        """
        if not self._labelled:
            return np.zeros((0, 2))
        keys = np.fromiter(self._labelled.keys(), dtype=np.int64)
        rows = np.fromiter(self._labelled.values(), dtype=np.int64)
        out = np.zeros((int(keys.max()) + 1, 2))
        out[keys] = self._velocities(rows)
        return out

    def _velocities(self, rows: NDArray[np.int64]) -> FloatArray:
        """Least-squares slope of each track's stored sightings against time."""
        out = np.empty((rows.size, 2))
        _slopes(self._times, self._points, self._count, rows, self.window, self.dt,
                self.max_speed, self.min_sightings, self.shrinkage, out)
        return out

    def _associate(self, c: FloatArray, free: NDArray[np.int64], rows: NDArray[np.int64],
                   step: int) -> None:
        # Greedy nearest-first matching of unlabelled fits to predicted track centres.
        ids = list(self._anonymous)
        used_fit: set[int] = set()
        if ids:
            t_rows = np.array([self._anonymous[i] for i in ids], dtype=np.int64)
            last = self._points[t_rows, (self._count[t_rows] - 1) % self.window]
            age = (step - self._last[t_rows]) * self.dt
            pred = last + self._velocities(t_rows) * age[:, None]
            d = np.hypot(*(c[free][:, None, :] - pred[None, :, :]).transpose(2, 0, 1))
            used_track: set[int] = set()
            for f, k in zip(*np.unravel_index(np.argsort(d, axis=None), d.shape), strict=True):
                if d[f, k] >= self.gate:
                    break
                if f in used_fit or k in used_track:
                    continue
                used_fit.add(int(f))
                used_track.add(int(k))
                rows[free[f]] = t_rows[k]
        for f, j in enumerate(free):
            if f not in used_fit:
                rows[j] = self._anonymous[self._next_id] = self._new_row()
                self._next_id += 1

    def _forget(self, step: int) -> None:
        if step - self._oldest < self.window:  # nothing can be stale yet
            return
        for book in (self._labelled, self._anonymous):
            for key in [k for k, r in book.items() if step - self._last[r] >= self.window]:
                self._free.append(book.pop(key))
        alive = [*self._labelled.values(), *self._anonymous.values()]
        self._oldest = int(self._last[alive].min()) if alive else step


__all__ = ["ObstacleTracker"]
