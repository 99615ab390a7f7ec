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
   ``noise / (2 window + 1)``: the least of ``2 window + 1`` draws). A ray with no return
   breaks, unless ``bridge`` allows it: a hit and the next one ``m + 1 <= bridge + 1`` rays on
   join when within the same distance for ``(m + 1) dphi`` (a dropped return inside a surface,
   which otherwise cuts it in two segments that may be tracked apart). In a 360-degree scan
   the first and last segments are joined across the seam when no break lies between them.
3. **Association** (:class:`SegmentTracker`, version 2): each track keeps the hits of its last
   sighting and a velocity (the mean of its scan-to-scan centre shifts, capped at
   ``max_speed``); its predicted hits are those moved by the velocity over its age. A segment's
   distance to a track is the median, over its hits, of the distance to the nearest predicted
   hit, and segments are matched to tracks by an optimal assignment (the shortest augmenting
   path of ``scipy.optimize.linear_sum_assignment``, compiled here line by line: the same
   assignment, ties included) on its square, gated at ``gate`` metres plus the
   distance a track can move (``max_speed`` times its age). Version 1 matched the segments'
   centres, gated by both extents too: two obstacles side by side were within each other's
   gate, and a swap gave a track the history of another obstacle, whose centre jump the
   velocity fit downstream turned into speeds of up to ``max_speed`` (traced on tuning
   episodes of the moving-obstacle world: most label-free-only collisions). A second segment
   at an assigned track's predicted hits joins it (one obstacle split by an occluder is one
   track, and its fit covers both parts). A segment that also covers at least
   ``merge_support`` (and a quarter) of the predicted hits of a track left unmatched is several
   obstacles seen as one (touching or crossing in view): its hits are split among those tracks,
   each hit to the nearest prediction, so each obstacle keeps its own hits, centre and velocity
   through the crossing. A track whose new centre lies more than ``restart_jump`` off its
   predicted centre (its hits are another composition now: a merge the split above could not
   undo, a swap, the end of a merge) gives its hits new tracks (one per segment they lie in;
   the hits of that segment no kept track holds, with them) and is deleted: the velocity
   fit downstream (a slope over the last centres of an id) then restarts from a young track,
   whose shrunk velocity errs by at most the obstacle's speed, instead of reading the jump as
   motion (open loop on 40 tuning episodes, obstacles within 3 m: RMS velocity error 0.40 ->
   0.19 m/s, labelled 0.13; errors above 0.5 m/s in 13% of samples -> 1.4%, labelled 1.1%).
   Unmatched segments start tracks; a track not seen for ``max_misses``
   scans is deleted (it coasts until then). Track ids are not reused below :data:`ID_CAP`
   (no episode of the shipped worlds comes near it: 69 ids in 600 paper-world steps); past it,
   a new track takes the lowest id deleted at least ``reuse_after`` scans before (longer than
   anything downstream keeps per id: the fusion's scans and the velocity fit's window), so a
   robot that never resets holds a bounded set of ids (they once grew without end, and the
   label map refused its 65,537th after about 18,000 scans of clutter).

Cost: each stage is one compiled pass per scan (numba, cached on disk like the filter's other
kernels): :func:`segment_scan` is :func:`_segment_kernel`, :meth:`SegmentTracker.update` is
:func:`_update_kernel` on tracks held in preallocated arrays. They replaced numpy code (a few
hundred small-array calls per scan) with the same arithmetic in the same order, so the segment
ids, the filtered points, the track ids and the tracks are the same bit for bit (checked against
a frozen copy of that code, ``tests/segmentation_v2_reference.py``), and ``SETTINGS`` and the
calibrations made with them still hold.

What each stage assumes: a ray-ordered scan from one origin with a constant angular step (the
env's); obstacles whose facing surfaces are closer than the breakpoint distance at an occlusion
edge are one segment (fitted as one, which covers both: conservative, but it may close a gap)
unless each already has a track of its own; obstacles move rigidly by less than ``gate`` plus
``max_speed`` times a scan's age off their predicted hits; two obstacles that were never seen
apart stay one track (its fit covers both, its velocity is that of their joint centre); an
obstacle whose visible centre jumps by more than ``restart_jump`` in one scan (it comes back
from an occlusion showing another side, or a merge ends) gets a new, young track.
"""

from __future__ import annotations

import math
from typing import Any

import numba as nb
import numpy as np
from numpy.typing import NDArray

from safety_filter.geometry import FloatArray
from safety_filter.perception.denoise import _spatial_min, _write_points

#: Every fixed setting of this front end, recorded in each calibration made with it (a
#: calibration holds only for the segments and tracks it was made with: the filter compares).
#: Bump ``version`` with any change of behaviour here.
SETTINGS = {"version": 2, "incidence_deg": 10.0, "quantile": 0.99, "gate": 0.5,
            "max_misses": 10, "association": "hits", "merge_support": 3,
            "restart_jump": 0.3}
#: Most grazing incidence (rad) at which one surface still gives consecutive hits.
INCIDENCE = math.radians(SETTINGS["incidence_deg"])


def segmentation_record(gap_widths: float, free_space_gate: float = 0.0,
                        restart_inherit: float = 0.0, split_covering: int = 0,
                        bridge: int = 0) -> dict[str, Any]:
    """The segmentation settings a calibration records (and a filter must match).

    ``SETTINGS``, with ``max_gap_widths`` when the filter's ``segment_gap_widths`` is on,
    ``free_space_gate`` when that is on and ``restart_inherit`` (the velocity a restarted track
    hands on, :class:`~safety_filter.perception.tracking.ObstacleTracker`) and
    ``split_covering`` (:mod:`~safety_filter.perception.cover_split`) and ``bridge`` (the rays
    without return a segment may span, :func:`segment_scan`) when each is on (records made
    before those keys hold none: off).
    """
    record = dict(SETTINGS)
    if gap_widths != 0.0:
        record["max_gap_widths"] = gap_widths
    if free_space_gate != 0.0:
        record["free_space_gate"] = free_space_gate
    if restart_inherit != 0.0:
        record["restart_inherit"] = restart_inherit
    if split_covering != 0:
        record["split_covering"] = split_covering
    if bridge != 0:
        record["bridge"] = bridge
    return record


def breakpoint_noise(noise: float, window: int, quantile: float = 0.99) -> float:
    """The ``quantile`` of a hit's filtered range noise: least of ``2 window + 1`` exponentials."""
    return -noise / (2 * window + 1) * math.log(1.0 - quantile)


def segment_scan(
    points: FloatArray, hit: NDArray[np.bool_], origin: FloatArray, cyclic: bool, window: int,
    noise: float, quantile: float = 0.99, max_gap: float = math.inf, bridge: int = 0,
) -> tuple[FloatArray, NDArray[np.int64]]:
    """Segment ids of the rays of one scan (and the filtered points they were found on).

    One compiled pass (:func:`_segment_kernel`): the label-free minimum filter, the ray spacing,
    the adaptive breakpoints (capped at ``max_gap``) and the seam join.

    Args:
        points: ``(K, 2)`` one row per ray in ray order (rows without a return are ignored).
        hit: ``(K,)`` whether each ray returned a hit.
        origin: ``(2,)`` the rays' common origin.
        cyclic: the rays wrap around (360 degrees).
        window: half-width of the label-free minimum filter, in rays.
        noise: mean of the exponential range noise (m).
        quantile: of the filtered noise, added to the breakpoint distance.
        max_gap: metres; consecutive hits farther apart than this (plus the noise allowance)
            always break, whatever the adaptive distance (inf: no cap).
        bridge: rays without return (at most this many in a row) that two hits of one segment
            may have between them: they join when their gap is within the breakpoint distance
            for that many more ray steps (a dropped return inside a surface no longer cuts it
            in two; 0: only neighbouring rays join).

    Returns:
        ``(filtered points (K, 2), segment ids (K,))``: ids ``0 .. S-1`` in ray order, -1
        where there is no return.

    Raises:
        ValueError: on bad shapes (naming ``points``, ``hit`` or ``origin``), a non-finite
            origin, a hit whose point is not finite, or a window that is not a non-negative
            integer.
    """
    x = np.ascontiguousarray(points, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 2:
        if x.size:
            raise ValueError(f"points must have shape (K, 2), got {x.shape}")
        x = x.reshape(0, 2)
    h = np.ascontiguousarray(hit, dtype=np.bool_)
    if h.shape != (x.shape[0],):
        raise ValueError(f"hit must have shape ({x.shape[0]},), got {h.shape}")
    o = np.asarray(origin, dtype=np.float64)
    if o.shape != (2,):
        raise ValueError(f"origin must have shape (2,), got {o.shape}")
    ox, oy = float(o[0]), float(o[1])
    if not (math.isfinite(ox) and math.isfinite(oy)):
        raise ValueError(f"origin must be finite, got {[ox, oy]}")
    if isinstance(window, bool) or not isinstance(window, (int, np.integer)) or window < 0:
        raise ValueError(f"window must be a non-negative integer, got {window!r}")
    if isinstance(bridge, bool) or not isinstance(bridge, (int, np.integer)) or bridge < 0:
        raise ValueError(f"bridge must be a non-negative integer, got {bridge!r}")
    q = breakpoint_noise(noise, window, quantile)
    ok, filt, ids = _segment_kernel(x, h, ox, oy, bool(cyclic), int(window), q, INCIDENCE,
                                    float(max_gap), int(bridge))
    if not ok:
        raise ValueError("points must be finite (found NaN or inf) where hit is True")
    return filt, ids


@nb.njit(cache=True)
def _segment_kernel(points: FloatArray, hit: NDArray[np.bool_], ox: float, oy: float,
                    cyclic: bool, window: int, q: float, incidence: float, max_gap: float,
                    bridge: int = 0) -> tuple[bool, FloatArray, NDArray[np.int64]]:
    """(finite hits, filtered points, segment ids) of :func:`segment_scan`.

    Steps: the minimum filter over neighbouring hits (:mod:`denoise`'s kernel, all hits one
    label), the ray spacing (the median angular step between consecutive hits per ray index),
    a break between consecutive hits farther apart than ``min(r sin(dphi) / sin(incidence -
    dphi), max_gap) + q``, and the hits before the first break joined to the last segment
    (cyclic scans). With ``bridge``, a hit and the next hit ``m + 1`` rays on (``m <= bridge``
    rays without return between them) join when they are within ``min(r sin((m + 1) dphi) /
    sin(incidence - (m + 1) dphi), max_gap) + q``.
    """
    k = points.shape[0]
    ids = np.full(k, -1, dtype=np.int64)
    n_hit = 0
    for j in range(k):
        if hit[j]:
            if not (math.isfinite(points[j, 0]) and math.isfinite(points[j, 1])):
                return False, points.copy(), ids
            n_hit += 1
    if n_hit == 0:
        return True, points.copy(), ids
    if window > 0:
        labels = np.empty(k, dtype=np.int64)
        for j in range(k):
            labels[j] = 0 if hit[j] else -1
        ranges = np.empty(k)
        new_ranges = np.empty(k)
        filt = np.empty((k, 2))
        _spatial_min(points, labels, ox, oy, window, cyclic, ranges, new_ranges)
        _write_points(points, labels, ox, oy, ranges, new_ranges, filt)
    else:
        filt = points.copy()
    if k == 1:
        ids[0] = 0
        return True, filt, ids
    # The angular step: the median over consecutive hits of |wrapped bearing change| / rays.
    dphi = 2.0 * math.pi / k
    if n_hit >= 2:
        step = np.empty(n_hit - 1)
        prev_j = -1
        prev_a = 0.0
        n = 0
        for j in range(k):
            if not hit[j]:
                continue
            a = math.atan2(points[j, 1] - oy, points[j, 0] - ox)
            if prev_j >= 0:
                # numpy's remainder: fmod, then the divisor's sign (a zero remainder is +0).
                m = np.fmod(a - prev_a + math.pi, 2.0 * math.pi)
                if m != 0.0:
                    if m < 0.0:
                        m += 2.0 * math.pi
                else:
                    m = 0.0
                step[n] = abs(m - math.pi) / (j - prev_j)
                n += 1
            prev_j = j
            prev_a = a
        step.sort()
        half = n // 2
        med = step[half] if n % 2 else (step[half - 1] + step[half]) / 2.0
        if med != 0.0:
            dphi = med
    reach = math.sin(dphi) / math.sin(max(incidence - dphi, 1e-3))
    # joined[j]: ray j and the next ray are hits of one segment.
    joined = np.zeros(k, dtype=np.bool_)
    all_joined = True
    for j in range(k):
        nj = j + 1 if j + 1 < k else 0
        if hit[j] and hit[nj]:
            gx = filt[nj, 0] - filt[j, 0]
            gy = filt[nj, 1] - filt[j, 1]
            r = math.hypot(filt[j, 0] - ox, filt[j, 1] - oy)
            joined[j] = math.hypot(gx, gy) <= min(r * reach, max_gap) + q
        all_joined = all_joined and joined[j]
    if not cyclic:
        joined[k - 1] = False
    elif all_joined:  # every ray a hit, each joined to the next: one closed contour
        ids[:] = 0
        return True, filt, ids
    # bridged[j]: hit j joins the next hit across the rays without return after it.
    bridged = np.zeros(k, dtype=np.bool_)
    for j in range(k if bridge > 0 else 0):
        if not hit[j] or hit[j + 1 if j + 1 < k else 0]:
            continue  # no hit, or the next ray's hit is its neighbour (joined[] decides)
        for m in range(1, bridge + 1):
            nj = j + m + 1
            if nj >= k:
                if not cyclic:
                    break
                nj -= k
            if not hit[nj]:
                continue
            steps = m + 1
            far = math.sin(steps * dphi) / math.sin(max(incidence - steps * dphi, 1e-3))
            gx = filt[nj, 0] - filt[j, 0]
            gy = filt[nj, 1] - filt[j, 1]
            r = math.hypot(filt[j, 0] - ox, filt[j, 1] - oy)
            bridged[j] = math.hypot(gx, gy) <= min(r * far, max_gap) + q
            break
    # A segment starts at every hit whose predecessor does not join it; hits before the first
    # start continue the last segment across the seam (cyclic scans only: ray 0 of a
    # non-cyclic scan starts one when it is a hit). Every id is some start's, so the ids are
    # 0 .. S-1 in ray order already.
    # (prev_hit: the hit before j, and whether it bridges to j.)
    seg = -1
    prev_hit = -1
    if cyclic and bridge > 0:
        for j in range(k - 1, -1, -1):
            if hit[j]:
                prev_hit = j
                break
    for j in range(k):
        if hit[j]:
            before = j - 1 if j > 0 else k - 1
            joins = joined[before] or (
                prev_hit >= 0 and prev_hit != before and bridged[prev_hit]
                and (cyclic or prev_hit < j))
            if not joins:
                seg += 1
            ids[j] = seg
            prev_hit = j
    if seg < 0:  # (bridged all the way round: one closed contour)
        for j in range(k):
            if hit[j]:
                ids[j] = 0
        return True, filt, ids
    for j in range(k):
        if not hit[j]:
            continue
        if ids[j] >= 0:
            break
        ids[j] = seg
    return True, filt, ids


#: Track ids below this are given once each; past it, ids deleted long enough ago are reused.
ID_CAP = 1 << 12

#: Status codes of :func:`_update_kernel`.
_OK, _GROW, _NOT_FINITE = 0, 1, 2


class SegmentTracker:
    """Persistent track ids for the segments of consecutive scans (see the module docstring).

    A thin wrapper: :meth:`update` checks its inputs and runs one compiled kernel
    (:func:`_update_kernel`: association, the leftover-segment join, the merge split, the
    restarts, the velocities, births and deletions) on the tracks it keeps in preallocated
    arrays (grown when a scan needs more room).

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
        reuse_after: scans a deleted track's id waits before a new track may take it (only
            once :data:`ID_CAP` ids have been given); at least anything downstream keeps per
            id.
    """

    @classmethod
    def from_section(cls, section: Any, dt: float, reuse_after: int = 1) -> SegmentTracker:
        """The label-free tracker of a filter config's ``tracking`` section.

        At the control period ``dt`` (s): tracks move at most ``max_obstacle_speed``; the fixed
        ``SETTINGS`` (gate, misses) are this front end's, recorded in each calibration.
        """
        return cls(dt, gate=SETTINGS["gate"], max_speed=section.max_obstacle_speed,
                   max_misses=SETTINGS["max_misses"], reuse_after=reuse_after)

    def __init__(self, dt: float, gate: float = 0.5, max_speed: float = 2.0,
                 max_misses: int = 10, merge_support: int | None = None,
                 restart_jump: float | None = None, reuse_after: int = 1) -> None:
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
        if isinstance(reuse_after, bool) or not isinstance(reuse_after, int) or reuse_after < 1:
            raise ValueError(f"reuse_after must be an integer >= 1, got {reuse_after!r}")
        self.reuse_after = reuse_after
        #: The scan at which each id below ID_CAP was deleted (-1: live, or not given yet).
        self._retired = np.full(ID_CAP, -1, dtype=np.int64)
        self._allocate(32, 2048)
        self.reset()

    def _allocate(self, tracks: int, hits: int) -> None:
        """Room for ``tracks`` tracks holding ``hits`` last-sighting hits in all (state kept)."""
        old = getattr(self, "_track_id", None)
        n = self._count if old is not None else 0
        used = int(self._first[n]) if old is not None else 0
        track_id = np.zeros(tracks, dtype=np.int64)
        misses = np.zeros(tracks, dtype=np.int64)
        center = np.zeros((tracks, 2))
        velocity = np.zeros((tracks, 2))
        first = np.zeros(tracks + 1, dtype=np.int64)
        hits_now = np.zeros((hits, 2))
        if old is not None:
            track_id[:n], misses[:n] = self._track_id[:n], self._misses[:n]
            center[:n], velocity[:n] = self._center[:n], self._velocity[:n]
            first[:n + 1] = self._first[:n + 1]
            hits_now[:used] = self._hits[:used]
        self._track_id, self._misses, self._center, self._velocity = (track_id, misses, center,
                                                                      velocity)
        # Each track's hits at its last sighting: self._hits[first[t]:first[t + 1]]; the
        # kernel writes the next scan's into the spare pair, then the two pairs swap.
        self._first, self._hits = first, hits_now
        self._spare_first = np.zeros(tracks + 1, dtype=np.int64)
        self._spare_hits = np.zeros((hits, 2))

    def reset(self) -> None:
        """Forget every track (a new trajectory)."""
        self._count = 0
        self._first[0] = 0
        self._next = 0
        self._scan = 0
        self._retired[:] = -1

    @property
    def num_tracks(self) -> int:
        """Live tracks (seen within the last ``max_misses`` scans)."""
        return self._count

    @property
    def track_ids(self) -> NDArray[np.int64]:
        """The live tracks' ids, oldest first (a copy)."""
        return self._track_id[:self._count].copy()

    @property
    def _ids(self) -> list[int]:
        """The live tracks' ids as a list (what study scripts read)."""
        return self.track_ids.tolist()

    def state(self) -> dict[str, Any]:
        """A copy of every track's state, oldest first.

        Returns:
            ``ids (T,)``, ``centers (T, 2)`` (at the last sighting), ``velocities (T, 2)``,
            ``hits`` (a list of ``(n_t, 2)`` arrays: each track's hits at its last sighting),
            ``misses (T,)`` (scans since then) and ``next_id`` (the next track's id).
        """
        n = self._count
        first = self._first
        return {"ids": self._track_id[:n].copy(), "centers": self._center[:n].copy(),
                "velocities": self._velocity[:n].copy(),
                "hits": [self._hits[first[t]:first[t + 1]].copy() for t in range(n)],
                "misses": self._misses[:n].copy(), "next_id": self._next}

    def update(self, points: FloatArray, segments: NDArray[np.int64]) -> NDArray[np.int64]:
        """Track ids of one scan's rays (-1 where ``segments`` is -1); updates the tracks.

        Args:
            points: ``(K, 2)`` the scan's (filtered) points in ray order.
            segments: ``(K,)`` integer segment id of each ray (:func:`segment_scan`), negative
                for no return.

        Raises:
            ValueError: on bad shapes, non-integer segment ids, or a ray with a segment whose
                point is not finite (the tracks are then unchanged).
        """
        pts = np.ascontiguousarray(points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 2:
            if pts.size:
                raise ValueError(f"points must have shape (K, 2), got {pts.shape}")
            pts = pts.reshape(0, 2)
        seg = np.asarray(segments)
        if seg.shape != (pts.shape[0],):
            raise ValueError(f"segments must have shape ({pts.shape[0]},), got {seg.shape}")
        if seg.dtype != np.int64:
            if seg.size and not np.issubdtype(seg.dtype, np.integer):
                raise ValueError(f"segments must be integers, got dtype {seg.dtype}")
            seg = seg.astype(np.int64)
        seg = np.ascontiguousarray(seg)
        out = np.empty(seg.shape[0], dtype=np.int64)
        while True:
            status, count, next_id = _update_kernel(
                pts, seg, float(self.dt), float(self.gate), float(self.max_speed),
                int(self.max_misses), int(self.merge_support), float(self.restart_jump),
                self._scan, int(self.reuse_after), self._retired,
                self._count, self._next, self._track_id,
                self._misses, self._center, self._velocity, self._first, self._hits,
                self._spare_first, self._spare_hits, out)
            if status != _GROW:
                break
            self._allocate(max(2 * self._track_id.shape[0], int(count)),
                           max(2 * self._hits.shape[0], int(next_id)))
        if status == _NOT_FINITE:
            raise ValueError("points must be finite (found NaN or inf) where segments >= 0")
        self._count, self._next = int(count), int(next_id)
        self._scan += 1
        self._first, self._spare_first = self._spare_first, self._first
        self._hits, self._spare_hits = self._spare_hits, self._hits
        return out


@nb.njit(cache=True)
def _update_kernel(points: FloatArray, segments: NDArray[np.int64], dt: float, gate: float,
                   max_speed: float, max_misses: int, merge_support: int, restart: float,
                   scan: int, reuse_after: int, retired: NDArray[np.int64],
                   n_tr: int, next_id: int, track_id: NDArray[np.int64],
                   misses: NDArray[np.int64], center: FloatArray, velocity: FloatArray,
                   first: NDArray[np.int64], hits: FloatArray, first_out: NDArray[np.int64],
                   hits_out: FloatArray, out: NDArray[np.int64]) -> tuple[int, int, int]:
    """One scan of :class:`SegmentTracker`: (status, live tracks, next id); ``out``: ray ids.

    The state (``track_id``, ``misses``, ``center``, ``velocity`` per track, and each track's
    last hits ``hits[first[t]:first[t + 1]]``) is updated in place, the hits into
    ``first_out``/``hits_out``. Nothing is changed on a status other than ``_OK``
    (``_GROW``: the arrays are too small for this scan, which needs room for the two counts
    returned: tracks and hits).
    """
    k = segments.shape[0]
    n_hit = 0
    n_seg = 0
    for j in range(k):
        s = segments[j]
        if s >= 0:
            if not (math.isfinite(points[j, 0]) and math.isfinite(points[j, 1])):
                return _NOT_FINITE, n_tr, next_id
            n_hit += 1
            n_seg = max(n_seg, s + 1)
    if n_tr + n_seg > track_id.shape[0] or first[n_tr] + n_hit > hits_out.shape[0]:
        return _GROW, n_tr + n_seg, first[n_tr] + n_hit
    rays = np.empty(n_hit, dtype=np.int64)
    seg = np.empty(n_hit, dtype=np.int64)
    pts = np.empty((n_hit, 2))
    i = 0
    for j in range(k):
        out[j] = -1
        if segments[j] >= 0:
            rays[i] = j
            seg[i] = segments[j]
            pts[i, 0] = points[j, 0]
            pts[i, 1] = points[j, 1]
            i += 1
    # The hits of segment s, in ray order: by_seg[seg_first[s]:seg_first[s + 1]].
    by_seg, seg_first = _group_order(seg, n_seg)
    age = np.empty(n_tr)
    for t in range(n_tr):
        age[t] = (misses[t] + 1) * dt
    # Each hit's track (row index into the tracks); -1: a new track (set per segment below).
    owner = np.full(n_hit, -1, dtype=np.int64)
    if n_tr > 0 and n_seg > 0:
        # Predicted hits: each track's last hits moved by its velocity over its age.
        pred = np.empty((first[n_tr], 2))
        allow = np.empty(n_tr)
        for t in range(n_tr):
            sx = velocity[t, 0] * age[t]
            sy = velocity[t, 1] * age[t]
            for j in range(first[t], first[t + 1]):
                pred[j, 0] = hits[j, 0] + sx
                pred[j, 1] = hits[j, 1] + sy
            allow[t] = gate + max_speed * age[t]
        # (hits, tracks): each hit's distance to the nearest predicted hit of each track;
        # (segments, tracks): the median of it over the segment's hits, and how many of them
        # lie within the track's gate.
        nn = _nearest_kernel(pts, pred, first, allow, n_tr)
        score, support = _segment_median_kernel(nn, by_seg, seg_first, allow)
        cost = np.empty((n_seg, n_tr))
        for s in range(n_seg):
            for t in range(n_tr):
                v = score[s, t]
                cost[s, t] = v * v if v <= allow[t] else 1e12
        track_of = _assignment_kernel(cost)
        n_assigned = 0
        for s in range(n_seg):
            if track_of[s] >= 0 and not cost[s, track_of[s]] < 1e12:
                track_of[s] = -1  # gated out: no match
            if track_of[s] >= 0:
                n_assigned += 1
        # A segment left over at an assigned track's predicted hits is more of that obstacle
        # (split by an occluder in front): one track, one fit over both parts. The nearest
        # assigned track by score (on a tie, the one of the lowest segment).
        if 0 < n_assigned < n_seg:
            assigned = np.empty(n_assigned, dtype=np.int64)
            n = 0
            for s in range(n_seg):
                if track_of[s] >= 0:
                    assigned[n] = track_of[s]
                    n += 1
            for s in range(n_seg):
                if track_of[s] >= 0:
                    continue
                best = np.inf
                best_t = -1
                for c in range(n_assigned):
                    t = assigned[c]
                    v = score[s, t] if score[s, t] <= allow[t] else np.inf
                    if v < best:
                        best = v
                        best_t = t
                if best_t >= 0:
                    track_of[s] = best_t
        for i in range(n_hit):
            owner[i] = track_of[seg[i]]
        # A segment that also covers enough predicted hits of a track matched to no segment is
        # several obstacles seen as one (touching, or crossing): each hit goes to the nearest of
        # their predictions, so that every track keeps its own hits (and its centre, so its
        # velocity) through the crossing. Segments in order; each such track joins the first.
        if merge_support > 0:
            free = np.ones(n_tr, dtype=np.bool_)
            n_free = n_tr
            for s in range(n_seg):
                t = track_of[s]
                if t >= 0 and free[t]:
                    free[t] = False
                    n_free -= 1
            group = np.empty(n_tr, dtype=np.int64)
            for s in range(n_seg):
                if track_of[s] < 0:
                    continue
                if n_free == 0:
                    break
                group[0] = track_of[s]
                size = 1
                for t in range(n_tr):
                    need = max(float(merge_support), 0.25 * (first[t + 1] - first[t]))
                    if free[t] and support[s, t] >= need:
                        group[size] = t
                        size += 1
                if size == 1:
                    continue
                for m in range(seg_first[s], seg_first[s + 1]):
                    i = by_seg[m]
                    best = np.inf
                    best_c = 0
                    for c in range(size):
                        t = group[c]
                        d = _nearest(pts[i, 0], pts[i, 1], pred, first[t], first[t + 1])
                        if d < best:
                            best = d
                            best_c = c
                    owner[i] = group[best_c]
                for c in range(1, size):
                    free[group[c]] = False
                    n_free -= 1
    # The matched tracks' new centres: the mean of their hits (summed in ray order).
    new_center = np.zeros((n_tr, 2))
    n_own = np.zeros(n_tr)
    for i in range(n_hit):
        t = owner[i]
        if t >= 0:
            new_center[t, 0] += pts[i, 0]
            new_center[t, 1] += pts[i, 1]
            n_own[t] += 1.0
    keep = np.zeros(n_tr, dtype=np.bool_)  # matched, and not restarted
    dead = np.zeros(n_tr, dtype=np.bool_)
    for t in range(n_tr):
        if n_own[t] == 0.0:
            continue
        cx = new_center[t, 0] / n_own[t]
        cy = new_center[t, 1] / n_own[t]
        new_center[t, 0] = cx
        new_center[t, 1] = cy
        jump = math.hypot(cx - (center[t, 0] + velocity[t, 0] * age[t]),
                          cy - (center[t, 1] + velocity[t, 1] * age[t]))
        # The track's hits are no longer the obstacle it followed (a merge, a swap, a split):
        # a new id, so no history of another composition enters its velocity; the old track
        # is deleted (coasting, it took back its obstacle's hits and spread one obstacle over
        # two ids).
        if restart > 0 and jump > restart:
            dead[t] = True
        elif restart <= 0 or jump <= restart:
            keep[t] = True
    for i in range(n_hit):
        if owner[i] >= 0 and dead[owner[i]]:
            owner[i] = -1  # the restarted track's hits start tracks (below, per segment)
    for t in range(n_tr):
        if not keep[t]:
            continue
        vx = (new_center[t, 0] - center[t, 0]) / age[t]
        vy = (new_center[t, 1] - center[t, 1]) / age[t]
        # Speeds beyond max_speed are association errors, not motion: capped.
        speed = math.hypot(vx, vy)
        if speed > max_speed:
            f = max_speed / speed
            vx *= f
            vy *= f
        velocity[t, 0] = 0.5 * velocity[t, 0] + 0.5 * vx
        velocity[t, 1] = 0.5 * velocity[t, 1] + 0.5 * vy
        center[t, 0] = new_center[t, 0]
        center[t, 1] = new_center[t, 1]
    # The surviving tracks in order, each with its hits (this scan's when seen, in ray order;
    # else its last ones), then a new track per segment with hits left (restarted tracks'
    # hits too), in segment order.
    by_owner, owner_first = _group_order(owner, n_tr)
    w = 0
    filled = 0
    for t in range(n_tr):
        if keep[t]:
            misses[t] = 0
        else:
            misses[t] += 1
            if misses[t] > max_misses or dead[t]:
                if track_id[t] < retired.shape[0]:
                    retired[track_id[t]] = scan
                continue
        first_out[w] = filled
        if keep[t]:
            for m in range(owner_first[t], owner_first[t + 1]):
                i = by_owner[m]
                hits_out[filled, 0] = pts[i, 0]
                hits_out[filled, 1] = pts[i, 1]
                out[rays[i]] = track_id[t]
                filled += 1
        else:
            for j in range(first[t], first[t + 1]):
                hits_out[filled, 0] = hits[j, 0]
                hits_out[filled, 1] = hits[j, 1]
                filled += 1
        track_id[w] = track_id[t]
        misses[w] = misses[t]
        center[w, 0] = center[t, 0]
        center[w, 1] = center[t, 1]
        velocity[w, 0] = velocity[t, 0]
        velocity[w, 1] = velocity[t, 1]
        w += 1
    for s in range(n_seg):
        cx = cy = 0.0
        n = 0
        for m in range(seg_first[s], seg_first[s + 1]):
            i = by_seg[m]
            if owner[i] >= 0:
                continue
            if n == 0:
                first_out[w] = filled
                new_id = _new_id(retired, next_id, scan, reuse_after)
            cx += pts[i, 0]
            cy += pts[i, 1]
            hits_out[filled, 0] = pts[i, 0]
            hits_out[filled, 1] = pts[i, 1]
            out[rays[i]] = new_id
            filled += 1
            n += 1
        if n == 0:
            continue
        track_id[w] = new_id
        if new_id < retired.shape[0]:
            retired[new_id] = -1
        misses[w] = 0
        center[w, 0] = cx / n
        center[w, 1] = cy / n
        velocity[w, 0] = 0.0
        velocity[w, 1] = 0.0
        if new_id == next_id:
            next_id += 1
        w += 1
    first_out[w] = filled
    return _OK, w, next_id


@nb.njit(cache=True)
def _new_id(retired: NDArray[np.int64], next_id: int, scan: int, reuse_after: int) -> int:
    """A new track's id (see :data:`ID_CAP`).

    The next id never given, below the cap; past it, the lowest id deleted ``reuse_after``
    scans ago or more, else the next never given (the cap then passed).
    """
    if next_id < retired.shape[0]:
        return next_id
    for i in range(retired.shape[0]):
        if retired[i] >= 0 and scan - retired[i] >= reuse_after:
            return i
    return next_id


@nb.njit(cache=True)
def _assignment_kernel(cost: FloatArray) -> NDArray[np.int64]:
    """The column of each row (-1: none) of a minimum-cost assignment, as scipy's.

    A line-by-line port of ``scipy.optimize.linear_sum_assignment`` (scipy 1.17,
    ``rectangular_lsap.cpp``: Crouse's shortest augmenting path, 2016), with its tie-breaking:
    the same operations in the same order give the same assignment on every matrix, ties
    included (the tests compare the two). The cost must be finite.
    """
    nr0, nc0 = cost.shape
    col_of_row = np.full(nr0, -1, dtype=np.int64)
    if nr0 == 0 or nc0 == 0:
        return col_of_row
    transpose = nc0 < nr0  # a tall matrix is solved transposed
    c = np.ascontiguousarray(cost.T) if transpose else cost
    nr, nc = c.shape
    u = np.zeros(nr)
    v = np.zeros(nc)
    spc = np.empty(nc)  # shortest path costs
    path = np.full(nc, -1, dtype=np.int64)
    col4row = np.full(nr, -1, dtype=np.int64)
    row4col = np.full(nc, -1, dtype=np.int64)
    sr = np.zeros(nr, dtype=np.bool_)
    sc = np.zeros(nc, dtype=np.bool_)
    remaining = np.empty(nc, dtype=np.int64)
    for cur in range(nr):
        # The shortest augmenting path from row cur.
        min_val = 0.0
        num_remaining = nc
        for it in range(nc):
            remaining[it] = nc - it - 1  # reversed: a constant matrix gives the identity
        sr[:] = False
        sc[:] = False
        spc[:] = np.inf
        i = cur
        sink = -1
        while sink == -1:
            index = -1
            lowest = np.inf
            sr[i] = True
            for it in range(num_remaining):
                j = remaining[it]
                r = min_val + c[i, j] - u[i] - v[j]
                if r < spc[j]:
                    path[j] = i
                    spc[j] = r
                # On a tie, a column that gives a new sink.
                if spc[j] < lowest or (spc[j] == lowest and row4col[j] == -1):
                    lowest = spc[j]
                    index = it
            min_val = lowest
            if min_val == np.inf:  # infeasible (an infinite cost): no row gets a column
                col_of_row[:] = -1
                return col_of_row
            j = remaining[index]
            if row4col[j] == -1:
                sink = j
            else:
                i = row4col[j]
            sc[j] = True
            num_remaining -= 1
            remaining[index] = remaining[num_remaining]
        # The dual variables.
        u[cur] += min_val
        for i in range(nr):
            if sr[i] and i != cur:
                u[i] += min_val - spc[col4row[i]]
        for j in range(nc):
            if sc[j]:
                v[j] -= min_val - spc[j]
        # Augment the previous solution along the path.
        j = sink
        while True:
            i = path[j]
            row4col[j] = i
            col4row[i], j = j, col4row[i]
            if i == cur:
                break
    if transpose:
        for i in range(nr):
            col_of_row[col4row[i]] = i
    else:
        col_of_row[:] = col4row
    return col_of_row


@nb.njit(cache=True)
def _group_order(key: NDArray[np.int64], n_keys: int
                 ) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Indices grouped by ``key`` (``0 .. n_keys-1``; negative keys left out), in order within.

    Returns ``(order, first)``: the indices with key ``g`` are ``order[first[g]:first[g + 1]]``.
    """
    first = np.zeros(n_keys + 1, dtype=np.int64)
    for i in range(key.shape[0]):
        if key[i] >= 0:
            first[key[i] + 1] += 1
    for g in range(n_keys):
        first[g + 1] += first[g]
    order = np.empty(first[n_keys], dtype=np.int64)
    fill = first[:n_keys].copy()
    for i in range(key.shape[0]):
        g = key[i]
        if g >= 0:
            order[fill[g]] = i
            fill[g] += 1
    return order, first


@nb.njit(cache=True)
def _nearest(x: float, y: float, pred: FloatArray, a: int, b: int) -> float:
    """``min_j hypot(x - pred[j, 0], y - pred[j, 1])`` over ``a <= j < b`` (inf if empty).

    ``hypot`` is evaluated only where the squared distance lies within a relative 1e-9 of the
    least one: ``hypot`` errs by an ulp at most, far below that margin, so the point it gives
    the least value is among those, and the value is the one the full minimum gives.
    """
    least = np.inf
    for j in range(a, b):
        dx = x - pred[j, 0]
        dy = y - pred[j, 1]
        q = dx * dx + dy * dy
        if q < least:
            least = q
    # Squares that may underflow or overflow: every hypot.
    bound = least * (1.0 + 1e-9) if 1e-280 < least < 1e280 else np.inf
    best = np.inf
    for j in range(a, b):
        dx = x - pred[j, 0]
        dy = y - pred[j, 1]
        if dx * dx + dy * dy <= bound:
            d = math.hypot(dx, dy)
            if d < best:
                best = d
    return best


@nb.njit(cache=True)
def _nearest_kernel(pts: FloatArray, pred: FloatArray, starts: NDArray[np.int64],
                    allow: FloatArray, n_tr: int) -> FloatArray:
    """``(hits, tracks)``: each hit's distance to the nearest predicted hit of each track.

    Track ``t`` owns ``pred[starts[t]:starts[t + 1]]``. A distance provably above
    ``2 allow[t]`` (by the track's bounding circle) is left at inf: it decides nothing (a
    median with half its values beyond ``allow`` is beyond it, and only values within
    ``allow`` are used).
    """
    n = pts.shape[0]
    out = np.full((n, n_tr), np.inf)
    for t in range(n_tr):
        a, b = starts[t], starts[t + 1]
        if b == a:
            continue
        cutoff = 2.0 * allow[t]
        cx = cy = 0.0
        for j in range(a, b):
            cx += pred[j, 0]
            cy += pred[j, 1]
        cx /= b - a
        cy /= b - a
        radius = 0.0
        for j in range(a, b):
            radius = max(radius, math.hypot(pred[j, 0] - cx, pred[j, 1] - cy))
        # The test below, ``hypot(x - cx, y - cy) - radius > cutoff``, is decided by the squared
        # distance when it lies a relative 1e-6 off (radius + cutoff)^2 (hypot and the
        # subtraction err by an ulp or two), and evaluated as written otherwise.
        reach2 = (radius + cutoff) ** 2
        clear = 1e-280 < reach2 < 1e280
        far, near = reach2 * (1.0 + 1e-6), reach2 * (1.0 - 1e-6)
        for i in range(n):
            x, y = pts[i, 0], pts[i, 1]
            dx, dy = x - cx, y - cy
            q = dx * dx + dy * dy
            if clear and q > far:
                continue  # every predicted hit is farther than the cutoff
            if not (clear and 1e-280 < q < near) and math.hypot(dx, dy) - radius > cutoff:
                continue
            out[i, t] = _nearest(x, y, pred, a, b)
    return out


@nb.njit(cache=True)
def _segment_median_kernel(nn: FloatArray, by_seg: NDArray[np.int64],
                           seg_first: NDArray[np.int64], allow: FloatArray
                           ) -> tuple[FloatArray, NDArray[np.int64]]:
    """``(segments, tracks)``: the median of ``nn``'s column over each segment's hits, and more.

    The second array counts each segment's hits within ``allow[t]`` of track ``t``. A median
    that is provably above ``allow[t]`` (too few values within it) is left at inf.
    """
    n_seg = seg_first.shape[0] - 1
    m = nn.shape[1]
    out = np.full((n_seg, m), np.inf)
    counts = np.zeros((n_seg, m), dtype=np.int64)
    vals = np.empty(nn.shape[0])
    for s in range(n_seg):
        a, b = seg_first[s], seg_first[s + 1]
        k = b - a
        if k == 0:
            continue
        need = (k + 1) // 2 if k % 2 else k // 2
        for t in range(m):
            within = 0
            for r in range(a, b):
                if nn[by_seg[r], t] <= allow[t]:
                    within += 1
            counts[s, t] = within
            if within < need:
                continue
            for r in range(a, b):
                vals[r - a] = nn[by_seg[r], t]
            v = vals[:k]
            v.sort()
            out[s, t] = v[k // 2] if k % 2 else 0.5 * (v[k // 2 - 1] + v[k // 2])
    return out, counts


__all__ = ["INCIDENCE", "SegmentTracker", "breakpoint_noise", "segment_scan"]
