# The label-free tracker as shipped before SETTINGS version 2 (git 2e9fb8d), kept only so that
# benchmarks/label_free_dynamic_study.py --v1 can measure before and after on the same seeds.
"""Label-free perception: a scan's rays grouped into segments, segments into persistent tracks.

A real lidar returns ranges in ray order, not the obstacle each ray hit. This module gives the
labelled pipeline (ray filter, scan fusion, depth points, fits, tracks) labels of its own:

1. **Ray minimum filter without labels** (:func:`segment_scan`): each hit's range becomes the
   least range among the hits within ``window`` rays (the one-sided exponential noise only
   lengthens ranges). Without labels the window also spans occlusion edges, where it moves a
   far obstacle's edge rays onto the near one's range: the near obstacle grows by up to
   ``window`` rays sideways (conservative), the far one loses those rays, which lie behind the
   near one from here.
2. **Adaptive breakpoints** (Borges and Aldon 2004): consecutive hits ``k, k + 1`` at filtered
   ranges ``r_k`` belong to one segment unless ``|p_{k+1} - p_k| > r_k sin(dphi) /
   sin(lambda - dphi) + q``, with ``lambda`` the most grazing incidence still accepted (10 deg)
   and ``q`` the ``quantile`` of the filtered range noise (exponential of mean
   ``noise / (2 window + 1)``: the least of ``2 window + 1`` draws). A ray with no return always
   breaks. In a 360-degree scan the first and last segments are joined across the seam when no
   break lies between them.
3. **Association** (:class:`SegmentTracker`): each segment's centre (the mean of its hits) is
   matched to the tracks' predicted centres by an optimal assignment
   (``scipy.optimize.linear_sum_assignment``) on the squared distance, gated at ``gate`` metres
   plus the distance a track can move (``max_speed`` times its age) plus both extents. A second
   segment within the gate of an assigned track joins it (one obstacle split by an occluder is
   one track, and its fit covers both parts). Unmatched segments start tracks; a track not seen
   for ``max_misses`` scans is deleted (it coasts until then). Track ids are never reused.

What each stage assumes: a ray-ordered scan from one origin with a constant angular step (the
env's); obstacles whose facing surfaces are closer than the breakpoint distance at an occlusion
edge are one segment (fitted as one, which covers both: conservative, but it may close a gap);
crossing obstacles may swap or merge tracks (the fusion then adds one's hits to the other's,
which only grows the fits).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from safety_filter.geometry import FloatArray
from safety_filter.perception.denoise import min_filter_ranges

#: Most grazing incidence (rad) at which one surface still gives consecutive hits.
INCIDENCE = math.radians(10.0)


def breakpoint_noise(noise: float, window: int, quantile: float = 0.99) -> float:
    """The ``quantile`` of a hit's filtered range noise: least of ``2 window + 1`` exponentials."""
    return -noise / (2 * window + 1) * math.log(1.0 - quantile)


def segment_scan(
    points: FloatArray, hit: NDArray[np.bool_], origin: FloatArray, cyclic: bool, window: int,
    noise: float, quantile: float = 0.99,
) -> tuple[FloatArray, NDArray[np.int64]]:
    """Segment ids of the rays of one scan (and the filtered points they were found on).

    Args:
        points: ``(K, 2)`` one row per ray in ray order (rows without a return are ignored).
        hit: ``(K,)`` whether each ray returned a hit.
        origin: ``(2,)`` the rays' common origin.
        cyclic: the rays wrap around (360 degrees).
        window: half-width of the label-free minimum filter, in rays.
        noise: mean of the exponential range noise (m).
        quantile: of the filtered noise, added to the breakpoint distance.

    Returns:
        ``(filtered points (K, 2), segment ids (K,))``: ids ``0 .. S-1`` in ray order, -1
        where there is no return.
    """
    k = points.shape[0]
    ids = np.full(k, -1, dtype=np.int64)
    if not hit.any():
        return points.copy(), ids
    lab = np.where(hit, 0, -1).astype(np.int64)
    filt = min_filter_ranges(points, lab, origin, window, cyclic) if window > 0 else points.copy()
    if k == 1:
        ids[hit] = 0
        return filt, ids
    rel = filt - origin
    r = np.hypot(rel[:, 0], rel[:, 1])
    dphi = _ray_spacing(points[hit], np.flatnonzero(hit), origin, k)
    reach = math.sin(dphi) / math.sin(max(INCIDENCE - dphi, 1e-3))
    q = breakpoint_noise(noise, window, quantile)
    nxt = np.roll(np.arange(k), -1)
    gap = np.hypot(*(filt[nxt] - filt).T)
    joined = hit & hit[nxt] & (gap <= r * reach + q)
    if not cyclic:
        joined[-1] = False
    # A new segment starts at every hit whose predecessor does not join it.
    starts = hit & ~np.roll(joined, 1)
    if cyclic and hit.all() and joined.all():
        ids[:] = 0  # one closed contour around the robot
        return filt, ids
    seg = np.cumsum(starts) - 1
    # Hits before the first start continue the last segment across the seam (cyclic scans:
    # the last ray joins the first, so ray 0 starts nothing).
    seg[seg < 0] = seg.max()
    ids[hit] = seg[hit]
    # Renumber 0 .. S-1 in ray order.
    used = np.unique(ids[ids >= 0])
    remap = np.full(int(used.max()) + 1, -1, dtype=np.int64)
    remap[used] = np.arange(used.size)
    ids[ids >= 0] = remap[ids[ids >= 0]]
    return filt, ids


def _ray_spacing(hits: FloatArray, index: NDArray[np.int64], origin: FloatArray,
                 k: int) -> float:
    """The angular step between consecutive rays, from the hits' directions and ray indices."""
    if index.size < 2:
        return 2 * math.pi / k
    d = hits - origin
    a = np.arctan2(d[:, 1], d[:, 0])
    step = np.abs(np.remainder(np.diff(a) + math.pi, 2 * math.pi) - math.pi) / np.diff(index)
    return float(np.median(step)) or 2 * math.pi / k


class SegmentTracker:
    """Persistent track ids for the segments of consecutive scans (see the module docstring).

    Args:
        dt: seconds between scans.
        gate: metres a segment's centre may lie off a track's prediction, beyond the motion and
            extents allowed for.
        max_speed: m/s, the fastest an obstacle may move (widens the gate with a track's age).
        max_misses: scans a track coasts unseen before it is deleted.
    """

    def __init__(self, dt: float, gate: float = 0.5, max_speed: float = 2.0,
                 max_misses: int = 10) -> None:
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be finite and > 0, got {dt!r}")
        for name, value in (("gate", gate), ("max_speed", max_speed)):
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
        if isinstance(max_misses, bool) or not isinstance(max_misses, int) or max_misses < 1:
            raise ValueError(f"max_misses must be an integer >= 1, got {max_misses!r}")
        self.dt, self.gate, self.max_speed, self.max_misses = dt, gate, max_speed, max_misses
        self.reset()

    def reset(self) -> None:
        """Forget every track (a new trajectory)."""
        self._ids: list[int] = []
        self._centers = np.zeros((0, 2))
        self._velocity = np.zeros((0, 2))
        self._extent = np.zeros(0)
        self._misses = np.zeros(0, dtype=np.int64)
        self._next = 0

    @property
    def num_tracks(self) -> int:
        """Live tracks (seen within the last ``max_misses`` scans)."""
        return len(self._ids)

    def update(self, points: FloatArray, segments: NDArray[np.int64]) -> NDArray[np.int64]:
        """Track ids of one scan's rays (-1 where ``segments`` is -1); updates the tracks."""
        from scipy.optimize import linear_sum_assignment

        out = np.full(segments.shape, -1, dtype=np.int64)
        n_seg = int(segments.max()) + 1 if segments.size and segments.max() >= 0 else 0
        centers = np.zeros((n_seg, 2))
        extent = np.zeros(n_seg)
        for s in range(n_seg):
            pts = points[segments == s]
            centers[s] = pts.mean(axis=0)
            extent[s] = float(np.hypot(*(pts - centers[s]).T).max())
        n_tr = len(self._ids)
        age = (self._misses + 1) * self.dt
        pred = self._centers + self._velocity * age[:, None]
        track_of = np.full(n_seg, -1, dtype=np.int64)
        if n_tr and n_seg:
            dist = np.hypot(*(centers[:, None, :] - pred[None, :, :]).transpose(2, 0, 1))
            allow = (self.gate + self.max_speed * age[None, :] + extent[:, None]
                     + self._extent[None, :])
            cost = np.where(dist <= allow, dist**2, 1e12)
            rows, cols = linear_sum_assignment(cost)
            for s, t in zip(rows, cols, strict=True):
                if cost[s, t] < 1e12:
                    track_of[s] = t
            # A segment left over within the gate of an assigned track is more of that obstacle.
            for s in np.flatnonzero(track_of < 0):
                near = np.flatnonzero(dist[s] <= allow[s])
                taken = [t for t in near if t in track_of]
                if taken:
                    track_of[s] = min(taken, key=lambda t: dist[s, t])
        # Update the matched tracks from all their segments; start tracks for the rest.
        seen = np.zeros(n_tr, dtype=bool)
        new_ids, new_c, new_v, new_e = [], [], [], []
        for t in np.unique(track_of[track_of >= 0]):
            mine = np.flatnonzero(track_of == t)
            pts = points[np.isin(segments, mine)]
            c = pts.mean(axis=0)
            v = (c - self._centers[t]) / age[t]
            # Speeds beyond max_speed are association errors, not motion: capped.
            speed = float(np.hypot(*v))
            if speed > self.max_speed:
                v *= self.max_speed / speed
            self._velocity[t] = 0.5 * self._velocity[t] + 0.5 * v
            self._centers[t] = c
            self._extent[t] = float(np.hypot(*(pts - c).T).max())
            self._misses[t] = 0
            seen[t] = True
            for s in mine:
                out[segments == s] = self._ids[t]
        self._misses[~seen] += 1
        for s in np.flatnonzero(track_of < 0):
            new_ids.append(self._next)
            new_c.append(centers[s])
            new_v.append(np.zeros(2))
            new_e.append(extent[s])
            out[segments == s] = self._next
            self._next += 1
        keep = self._misses <= self.max_misses
        self._ids = [i for i, k in zip(self._ids, keep, strict=True) if k] + new_ids
        self._centers = np.vstack([self._centers[keep], np.reshape(new_c, (-1, 2))])
        self._velocity = np.vstack([self._velocity[keep], np.reshape(new_v, (-1, 2))])
        self._extent = np.concatenate([self._extent[keep], np.asarray(new_e, dtype=float)])
        self._misses = np.concatenate([self._misses[keep],
                                       np.zeros(len(new_ids), dtype=np.int64)])
        return out


__all__ = ["INCIDENCE", "SegmentTracker", "breakpoint_noise", "segment_scan"]

#: The settings of version 1 as the filter recorded them (added for the before/after study).
SETTINGS = {"version": 1, "incidence_deg": 10.0, "quantile": 0.99, "gate": 0.5,
            "max_misses": 10}
