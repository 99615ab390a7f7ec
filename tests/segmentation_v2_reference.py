"""Frozen copy of the label-free front end as it was in Python and numpy (before the kernels).

``safety_filter/perception/segmentation.py`` at commit 40f0d89 (segmentation settings
version 2), code unchanged: the reference that ``test_segmentation_compiled.py`` compares the
compiled front end with, bit for bit. Not imported by the package; do not edit it (a change of
behaviour of the front end is a new settings version, with its own reference).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np
from numpy.typing import NDArray

from safety_filter.geometry import FloatArray
from safety_filter.perception.denoise import min_filter_ranges

#: Every fixed setting of this front end, recorded in each calibration made with it (a
#: calibration holds only for the segments and tracks it was made with: the filter compares).
#: Bump ``version`` with any change of behaviour here.
SETTINGS = {"version": 2, "incidence_deg": 10.0, "quantile": 0.99, "gate": 0.5,
            "max_misses": 10, "association": "hits", "merge_support": 3,
            "restart_jump": 0.3}
#: Most grazing incidence (rad) at which one surface still gives consecutive hits.
INCIDENCE = math.radians(SETTINGS["incidence_deg"])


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
        gate: metres a segment's hits may lie off a track's predicted hits (their median
            distance to the nearest of them), beyond the motion allowed for.
        max_speed: m/s, the fastest an obstacle may move (widens the gate with a track's age).
        max_misses: scans a track coasts unseen before it is deleted.
        merge_support: hits of a segment within a coasting track's gate (at least this many, and
            at least a quarter of that track's last hits) that make the segment a merge of
            several tracks, its hits then split among them (0: off); None: ``SETTINGS``.
        restart_jump: metres a track's new centre may lie off its predicted centre before its
            hits start a new track instead (0: off); None: ``SETTINGS``.
    """

    def __init__(self, dt: float, gate: float = 0.5, max_speed: float = 2.0,
                 max_misses: int = 10, merge_support: int | None = None,
                 restart_jump: float | None = None) -> None:
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be finite and > 0, got {dt!r}")
        for name, value in (("gate", gate), ("max_speed", max_speed)):
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
        if isinstance(max_misses, bool) or not isinstance(max_misses, int) or max_misses < 1:
            raise ValueError(f"max_misses must be an integer >= 1, got {max_misses!r}")
        if merge_support is None:
            merge_support = SETTINGS["merge_support"]
        if (isinstance(merge_support, bool) or not isinstance(merge_support, int)
                or merge_support < 0):
            raise ValueError(f"merge_support must be an integer >= 0, got {merge_support!r}")
        self.dt, self.gate, self.max_speed, self.max_misses = dt, gate, max_speed, max_misses
        if restart_jump is None:
            restart_jump = SETTINGS["restart_jump"]
        if not (math.isfinite(restart_jump) and restart_jump >= 0):
            raise ValueError(f"restart_jump must be finite and >= 0, got {restart_jump!r}")
        self.merge_support, self.restart_jump = merge_support, float(restart_jump)
        self.reset()

    def reset(self) -> None:
        """Forget every track (a new trajectory)."""
        self._ids: list[int] = []
        self._centers = np.zeros((0, 2))
        self._velocity = np.zeros((0, 2))
        self._points: list[FloatArray] = []  # each track's hits at its last sighting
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
        rays = np.flatnonzero(segments >= 0)
        seg = np.ascontiguousarray(segments[rays])
        pts = np.ascontiguousarray(points[rays], dtype=np.float64)
        n_seg = int(seg.max()) + 1 if seg.size else 0
        n_tr = len(self._ids)
        age = (self._misses + 1) * self.dt
        # Each hit's track (row index into the tracks); -1: a new track (set per segment below).
        owner = np.full(rays.size, -1, dtype=np.int64)
        track_of = np.full(n_seg, -1, dtype=np.int64)
        if n_tr and n_seg:
            sizes = np.array([q.shape[0] for q in self._points], dtype=np.int64)
            starts = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
            pred = np.concatenate(self._points) + np.repeat(self._velocity * age[:, None],
                                                             sizes, axis=0)
            # (hits, tracks): each hit's distance to the nearest predicted hit of each track;
            # (segments, tracks): the median of it over the segment's hits.
            allow = self.gate + self.max_speed * age
            pred = np.ascontiguousarray(pred)
            # Distances beyond 2 allow are left at inf (they decide nothing: a median with
            # half its values beyond allow is beyond it, and only values within allow are
            # used); the merge split below recomputes the few it compares exactly.
            nn = _nearest_kernel(pts, pred, starts, 2.0 * allow, np.arange(n_tr))
            score = _segment_median_kernel(nn, seg, n_seg, allow)
            within = score <= allow[None, :]
            cost = np.where(within, score**2, 1e12)
            rows, cols = linear_sum_assignment(cost)
            ok = cost[rows, cols] < 1e12
            track_of[rows[ok]] = cols[ok]
            # A segment left over at an assigned track's predicted hits is more of that
            # obstacle (split by an occluder in front): one track, one fit over both parts.
            assigned = track_of[track_of >= 0]
            left = np.flatnonzero(track_of < 0)
            if assigned.size and left.size:
                sub = np.where(within[np.ix_(left, assigned)], score[np.ix_(left, assigned)],
                               np.inf)
                best = np.argmin(sub, axis=1)
                hit = np.isfinite(sub[np.arange(left.size), best])
                track_of[left[hit]] = assigned[best[hit]]
            owner = track_of[seg]
            # A segment that also covers enough predicted hits of a track matched to no segment
            # is several obstacles seen as one (touching, or crossing): each hit goes to the
            # nearest of their predictions, so that every track keeps its own hits (and its
            # centre, so its velocity) through the crossing.
            if self.merge_support > 0:
                free = np.setdiff1d(np.arange(n_tr), track_of[track_of >= 0])
                need_all = np.maximum(self.merge_support, 0.25 * sizes)
                # Per segment and track: its hits within the track's gate.
                support = _segment_counts(nn, seg, n_seg, allow)
                enough = support >= need_all[None, :]
                for s in np.flatnonzero(track_of >= 0):
                    if free.size == 0:
                        break
                    if not enough[s, free].any():
                        continue
                    mine = seg == s
                    joined = free[enough[s, free]]
                    if joined.size == 0:
                        continue
                    group = np.concatenate([[track_of[s]], joined])
                    exact = _nearest_kernel(pts[mine], pred, starts, np.full(n_tr, np.inf),
                                            group)
                    owner[mine] = group[np.argmin(exact, axis=1)]
                    free = np.setdiff1d(free, joined)
        # Update the matched tracks from all their hits; start tracks for the rest.
        # The matched tracks' new centres in one pass (new tracks' below, after the restarts).
        matched_hits = owner >= 0
        centers = _group_means(pts[matched_hits], owner[matched_hits], n_tr)
        seen = np.zeros(n_tr, dtype=bool)
        dead = np.zeros(n_tr, dtype=bool)
        restart = self.restart_jump
        matched = np.unique(owner[owner >= 0])
        if matched.size:
            pred_c = self._centers[matched] + self._velocity[matched] * age[matched, None]
            c = centers[matched]
            jump = np.hypot(*(c - pred_c).T)
            # The track's hits are no longer the obstacle it followed (a merge, a swap, a
            # split): a new id, so no history of another composition enters its velocity; the
            # old track is deleted (coasting, it took back its obstacle's hits and spread one
            # obstacle over two ids).
            gone = matched[jump > restart] if restart > 0 else matched[:0]
            keep_m = matched if restart <= 0 else matched[jump <= restart]
            dead[gone] = True
            for t in gone:  # its hits start a track (one, whatever their segments)
                owner[owner == t] = -1
            v = (centers[keep_m] - self._centers[keep_m]) / age[keep_m, None]
            # Speeds beyond max_speed are association errors, not motion: capped.
            speed = np.hypot(*v.T)
            fast = speed > self.max_speed
            v[fast] *= (self.max_speed / speed[fast])[:, None]
            self._velocity[keep_m] = 0.5 * self._velocity[keep_m] + 0.5 * v
            self._centers[keep_m] = centers[keep_m]
            kept = np.isin(owner, keep_m)
            order = np.flatnonzero(kept)[np.argsort(owner[kept], kind="stable")]
            ids = np.asarray(self._ids, dtype=np.int64)
            out[rays[order]] = ids[owner[order]]
            if keep_m.size:
                parts = np.split(order, np.flatnonzero(np.diff(owner[order])) + 1)
                for t, part in zip(keep_m, parts, strict=True):
                    self._points[t] = pts[part]
            self._misses[keep_m] = 0
            seen[keep_m] = True
        self._misses[~seen] += 1
        keep = (self._misses <= self.max_misses) & ~dead
        new_seg = np.unique(seg[owner < 0])
        if new_seg.size:  # restarted tracks' hits too: their centres anew
            index = np.searchsorted(new_seg, seg[owner < 0])
            new_c = _group_means(pts[owner < 0], index, new_seg.size)
        else:
            new_c = np.zeros((0, 2))
        new_ids = list(range(self._next, self._next + new_seg.size))
        new_p: list[FloatArray] = []
        if new_seg.size:
            free = np.flatnonzero(owner < 0)
            order = free[np.argsort(seg[free], kind="stable")]
            out[rays[order]] = self._next + np.searchsorted(new_seg, seg[order])
            new_p = np.split(pts[order], np.flatnonzero(np.diff(seg[order])) + 1)
        self._next += new_seg.size
        self._ids = [i for i, k in zip(self._ids, keep, strict=True) if k] + new_ids
        self._centers = np.vstack([self._centers[keep], new_c])
        self._velocity = np.vstack([self._velocity[keep], np.zeros((len(new_ids), 2))])
        self._points = [q for q, k in zip(self._points, keep, strict=True) if k] + new_p
        self._misses = np.concatenate([self._misses[keep],
                                       np.zeros(len(new_ids), dtype=np.int64)])
        return out


@nb.njit(cache=True)
def _nearest_kernel(pts: FloatArray, pred: FloatArray, starts: NDArray[np.int64],
                    cutoff: FloatArray, tracks: NDArray[np.int64]) -> FloatArray:
    """``(hits, len(tracks))``: each hit's distance to the nearest predicted hit of each track.

    Track ``t`` owns ``pred[starts[t]:starts[t + 1]]``; a distance provably above
    ``cutoff[t]`` (by the track's bounding circle) is left at inf.
    """
    n, m = pts.shape[0], tracks.shape[0]
    out = np.full((n, m), np.inf)
    for col in range(m):
        t = tracks[col]
        a, b = starts[t], starts[t + 1]
        if b == a:
            continue
        cx = cy = 0.0
        for j in range(a, b):
            cx += pred[j, 0]
            cy += pred[j, 1]
        cx /= b - a
        cy /= b - a
        radius = 0.0
        for j in range(a, b):
            radius = max(radius, math.hypot(pred[j, 0] - cx, pred[j, 1] - cy))
        for i in range(n):
            x, y = pts[i, 0], pts[i, 1]
            if math.hypot(x - cx, y - cy) - radius > cutoff[t]:
                continue  # every predicted hit is farther than the cutoff
            best = np.inf
            for j in range(a, b):
                d = math.hypot(x - pred[j, 0], y - pred[j, 1])
                if d < best:
                    best = d
            out[i, col] = best
    return out


@nb.njit(cache=True)
def _segment_median_kernel(nn: FloatArray, seg: NDArray[np.int64], n_seg: int,
                           allow: FloatArray) -> FloatArray:
    """``(segments, tracks)``: the median of ``nn``'s column over each segment's hits.

    A median that is provably above ``allow[t]`` (too few values within it) is left at inf.
    """
    m = nn.shape[1]
    out = np.full((n_seg, m), np.inf)
    order = np.argsort(seg, kind="mergesort")
    first = np.searchsorted(seg[order], np.arange(n_seg + 1))
    for s in range(n_seg):
        rows = order[first[s]:first[s + 1]]
        k = rows.size
        if k == 0:
            continue
        need = (k + 1) // 2 if k % 2 else k // 2
        for t in range(m):
            within = 0
            for r in rows:
                if nn[r, t] <= allow[t]:
                    within += 1
            if within < need:
                continue
            vals = np.sort(nn[rows, t])
            out[s, t] = vals[k // 2] if k % 2 else 0.5 * (vals[k // 2 - 1] + vals[k // 2])
    return out


@nb.njit(cache=True)
def _segment_counts(nn: FloatArray, seg: NDArray[np.int64], n_seg: int,
                    allow: FloatArray) -> NDArray[np.int64]:
    """``(segments, tracks)``: each segment's hits within ``allow[t]`` of track ``t``."""
    out = np.zeros((n_seg, nn.shape[1]), dtype=np.int64)
    for i in range(nn.shape[0]):
        s = seg[i]
        for t in range(nn.shape[1]):
            if nn[i, t] <= allow[t]:
                out[s, t] += 1
    return out


@nb.njit(cache=True)
def _group_means(pts: FloatArray, group: NDArray[np.int64], n_groups: int) -> FloatArray:
    """``(n_groups, 2)``: the mean of each group's points (zeros for an empty group)."""
    total = np.zeros((n_groups, 2))
    count = np.zeros(n_groups)
    for i in range(pts.shape[0]):
        g = group[i]
        total[g, 0] += pts[i, 0]
        total[g, 1] += pts[i, 1]
        count[g] += 1.0
    for g in range(n_groups):
        if count[g] > 0:
            total[g, 0] /= count[g]
            total[g, 1] /= count[g]
    return total


__all__ = ["INCIDENCE", "SegmentTracker", "breakpoint_noise", "segment_scan"]
