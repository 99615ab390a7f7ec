"""Label-free fits that overlap the robot, cut apart until none does (``split_covering``).

The robot stands in free space: every ray from the sensor to a hit crossed free space, so no
obstacle's surface wraps around the sensor, and the robot's own body holds no obstacle (until
contact). A fit whose ellipse reaches into the robot's body (its centre or a point of its
outline, :func:`robot_body`) has therefore failed as a cover: a segment that joined several
obstacles (their facing surfaces within the breakpoint distance of each other), or one concave
surface (a U-shaped pocket) seen as one segment. Its collision CBF sits far below 0 at every
step and says nothing about where the surface is. Traced on tuning seeds of the dense world
(7,730,106 and 7,730,134, ``recommended-v5``): one segment held the hits of three to five
obstacles for the last 30 steps before contact, fitted as one 1.8-2.9 m x 0.3-0.6 m ellipse over
the robot, h between -0.7 and -1.2, the QP relaxed at nearly every step; the labelled stack,
whose fits never reach into the robot, does not collide there. (A first version cut only fits
that contained the robot's centre; with a calibration of its own, one of those collisions
stayed, with the robot's centre just outside the merged fit and its body inside.)

The cut (:func:`split_covering`): the points of such a fit (this scan's hits, the fused earlier
hits and the depth points) are ordered by bearing around the robot; the circle of bearings is
opened at its widest gap (the side the surface does not wrap) and cut at the widest bearing gap
of the middle half of the points, weighted toward the middle (balanced parts: a concave wall
has no gap to find, and a cut near one end would leave the rest still around the robot). Each
part is fitted again and cut again while its fit still reaches into the robot and it holds at
least ``2 MIN_PART`` points, at most ``depth`` levels deep (at most ``2^depth`` parts). A
part that cannot be cut further keeps its fit (the swallowed returns still give its hits rows).

Each part keeps its parent's track (the tracker and the prediction see the parent only: its
velocity is every part's) and gets a label of its own, the parent's plus ``(k + 1)
CHILD_STRIDE`` with ``k`` the part's rank in bearing order, and the scan's rays are relabelled
so: a calibration scores each part against the surface its own rays saw, and the swallowed
returns take a part's hits. Cost: one vectorised test per step; the cut and the fits of the
parts only on the steps that need one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np
from numpy.typing import NDArray

from safety_filter import libm
from safety_filter.geometry import FloatArray
from safety_filter.perception.fitting import FittedEllipses, fit_ellipses

#: Least points on each side of a cut.
MIN_PART = 3
#: A part's label is its parent's plus (rank + 1) times this (track ids stay far below it).
CHILD_STRIDE = 1 << 40
#: Most parts' ranks a parent may have (2^depth for the largest depth allowed).
MAX_DEPTH = 6
_TWO_PI = 2.0 * math.pi


def is_part(labels: NDArray[np.int64]) -> NDArray[np.bool_]:
    """Which fit labels are cut parts' (:meth:`CoverSplit.labels`: a track id plus a stride)."""
    return np.asarray(labels) >= CHILD_STRIDE


@dataclass(frozen=True)
class CoverSplit:
    """The fits after the cut, and how they map to the fits before it.

    Attributes:
        fits: the fits after the cut (``labels``: the parent's compact id, repeated per part).
        parent: ``(M,)`` index, into the fits before the cut, of each fit's parent.
        rank: ``(M,)`` each part's rank in bearing order, -1 for a fit that was not cut.
        cuts: per cut parent index, ``(opening bearing, cut offsets)``: a point at bearing
            ``t`` lies in part ``searchsorted(offsets, (t - opening) mod 2 pi, "right")``.
    """

    fits: FittedEllipses
    parent: NDArray[np.int64]
    rank: NDArray[np.int64]
    cuts: dict[int, tuple[float, FloatArray]]

    def labels(self, originals: NDArray[np.int64]) -> NDArray[np.int64]:
        """Each fit's label, from its parent's original label (``originals``, per parent)."""
        base = originals[self.parent]
        return np.where(self.rank >= 0, base + (self.rank + 1) * CHILD_STRIDE, base)

    def relabel_rays(self, hits: FloatArray, ray_labels: NDArray[np.int64], origin: FloatArray,
                     originals: NDArray[np.int64]) -> NDArray[np.int64]:
        """The scan's ray labels with each cut parent's rays given the label of their part."""
        out = ray_labels.copy()
        for i, (opening, offsets) in self.cuts.items():
            mine = ray_labels == originals[i]
            if not mine.any():
                continue
            d = hits[mine] - origin
            rel = np.mod(libm.arctan2(d[:, 1], d[:, 0]) - opening, _TWO_PI)
            out[mine] = originals[i] + (np.searchsorted(offsets, rel, side="right") + 1
                                        ) * CHILD_STRIDE
        return out


#: Points on the robot's outline that are tested besides its centre.
BODY_POINTS = 16
#: The unit outline of :func:`robot_body` (numpy's cos and sin, computed once).
_UNIT_COS = np.cos(np.arange(BODY_POINTS) * (2.0 * math.pi / BODY_POINTS))
_UNIT_SIN = np.sin(np.arange(BODY_POINTS) * (2.0 * math.pi / BODY_POINTS))
#: Relative band around an ellipse's boundary in which :func:`may_reach_body` says maybe.
_BOUNDARY_BAND = 1e-9


def robot_body(state: FloatArray, semi_axes: tuple[float, float]) -> FloatArray:
    """``(1 + BODY_POINTS, 2)``: the robot's centre and points of its elliptic outline."""
    a, b = semi_axes
    c, s = math.cos(float(state[2])), math.sin(float(state[2]))
    x, y = a * _UNIT_COS, b * _UNIT_SIN
    outline = np.stack([c * x - s * y, s * x + c * y], axis=1) + state[:2]
    return np.concatenate([np.asarray(state[:2], dtype=float)[None, :], outline])


def may_reach_body(centers: FloatArray, shapes: FloatArray, state: FloatArray,
                   semi_axes: tuple[float, float]) -> bool:
    """Whether a fit may contain a point of :func:`robot_body` (False: certainly none does).

    One compiled pass over the body's points (most steps: no fit reaches into the robot);
    a point within ``_BOUNDARY_BAND`` of a boundary counts as a maybe, so that :func:`contains`
    (numpy, another summation order) alone decides near a boundary.
    """
    if centers.shape[0] == 0:
        return False
    return _reach_kernel(np.ascontiguousarray(centers, dtype=np.float64),
                         np.ascontiguousarray(shapes, dtype=np.float64), float(state[0]),
                         float(state[1]), math.cos(float(state[2])), math.sin(float(state[2])),
                         float(semi_axes[0]), float(semi_axes[1]), _UNIT_COS, _UNIT_SIN)


@nb.njit(cache=True)
def _reach_kernel(centers: FloatArray, shapes: FloatArray, px: float, py: float, c: float,
                  s: float, a: float, b: float, ucos: FloatArray, usin: FloatArray) -> bool:
    """:func:`may_reach_body`: the body's points as :func:`robot_body` places them."""
    for k in range(ucos.shape[0] + 1):
        if k == 0:
            x, y = px, py
        else:
            xo, yo = a * ucos[k - 1], b * usin[k - 1]
            x, y = (c * xo - s * yo) + px, (s * xo + c * yo) + py
        for i in range(centers.shape[0]):
            dx, dy = x - centers[i, 0], y - centers[i, 1]
            q = (dx * (shapes[i, 0, 0] * dx + shapes[i, 0, 1] * dy)
                 + dy * (shapes[i, 1, 0] * dx + shapes[i, 1, 1] * dy))
            if q <= 1.0 + _BOUNDARY_BAND:
                return True
    return False


def contains(centers: FloatArray, shapes: FloatArray, points: FloatArray) -> NDArray[np.bool_]:
    """Whether each ellipse ``(x - c)' Q (x - c) <= 1`` contains a point of ``points``.

    ``points``: one ``(2,)`` point or ``(M, 2)`` (any row counts).
    """
    pts = np.atleast_2d(points)
    d = pts[None, :, :] - centers[:, None, :]
    return (np.einsum("nmi,nij,nmj->nm", d, shapes, d) <= 1.0).any(axis=1)


def _opening(theta: FloatArray) -> float:
    """The bearing just after the widest gap of the sorted bearings ``theta`` on the circle."""
    gaps = np.diff(np.concatenate([theta, theta[:1] + _TWO_PI]))
    k = int(np.argmax(gaps))
    return float(theta[(k + 1) % theta.size])


def _cut(rel: FloatArray) -> float | None:
    """The cut offset of sorted offsets ``rel`` (None: too few points to cut).

    The middle of the gap of the middle half widest when weighted by the smaller side's share
    of points (at most 2x between the quarter and the middle: a wide gap between two obstacles
    wins, and an even wall is cut near its middle), each side keeping ``MIN_PART`` points.
    """
    n = rel.size
    lo = max(MIN_PART, n // 4)
    hi = n - lo  # gaps k-1 -> k for k in [lo, hi]
    if hi < lo:
        return None
    ks = np.arange(lo, hi + 1)
    gaps = (rel[lo:hi + 1] - rel[lo - 1:hi]) * np.minimum(ks, n - ks)
    k = lo + int(np.argmax(gaps))
    return 0.5 * float(rel[k - 1] + rel[k])


def _fit_contains(pts: FloatArray, body: FloatArray, min_semi_axis: float) -> bool:
    one = fit_ellipses(pts, np.zeros(pts.shape[0], dtype=np.int64), min_semi_axis=min_semi_axis)
    return bool(contains(one.centers, one.shapes, body)[0])


def split_covering(points: FloatArray, ids: NDArray[np.int64], fits: FittedEllipses,
                   origin: FloatArray, depth: int, min_semi_axis: float,
                   body: FloatArray | None = None) -> CoverSplit | None:
    """Cut every fit that contains a point of ``body`` (None: no fit does).

    ``body``: the robot's centre and outline (:func:`robot_body`; default: the sensor's
    ``origin`` alone); bearings are taken around ``origin`` (see the module docstring).
    ``points`` and ``ids`` are what the fits were made of (compact ids, -1: no point);
    ``fits`` one fit per id present. The fits not cut are returned bit for bit.
    """
    if depth <= 0 or len(fits) == 0:
        return None
    body = np.atleast_2d(origin) if body is None else body
    inside = contains(fits.centers, fits.shapes, body)
    if not inside.any():
        return None
    d_all = points - origin
    theta_all = libm.arctan2(d_all[:, 1], d_all[:, 0])
    cuts: dict[int, tuple[float, FloatArray]] = {}
    for i in np.flatnonzero(inside).tolist():
        mine = ids == fits.labels[i]
        if int(mine.sum()) < 2 * MIN_PART:
            continue
        opening = _opening(np.sort(theta_all[mine]))
        rel = np.mod(theta_all[mine] - opening, _TWO_PI)
        order = np.argsort(rel, kind="stable")
        rel, pts = rel[order], points[mine][order]
        offsets: list[float] = []
        todo = [(0, rel.size, 1)]  # parts [a, b) of the sorted points, and their level
        while todo:
            a, b, level = todo.pop()
            c = _cut(rel[a:b])
            if c is None:
                continue
            offsets.append(c)
            k = a + int(np.searchsorted(rel[a:b], c, side="right"))
            if level < depth:
                todo.extend((s, e, level + 1) for s, e in ((a, k), (k, b))
                            if e - s >= 2 * MIN_PART
                            and _fit_contains(pts[s:e], body, min_semi_axis))
        if offsets:
            cuts[i] = (opening, np.sort(np.asarray(offsets)))
    if not cuts:
        return None
    # One fit per part: each cut parent's points get part ids past every id in use.
    part_ids = ids.copy()
    next_id = int(ids.max()) + 1
    first_part: dict[int, int] = {}
    for i, (opening, offsets) in cuts.items():
        mine = ids == fits.labels[i]
        rel = np.mod(theta_all[mine] - opening, _TWO_PI)
        part_ids[mine] = next_id + np.searchsorted(offsets, rel, side="right")
        first_part[i] = next_id
        next_id += offsets.size + 1
    keep = part_ids >= 0
    new = fit_ellipses(points[keep], part_ids[keep], min_semi_axis=min_semi_axis)
    index = {int(lab): j for j, lab in enumerate(new.labels.tolist())}
    parent, rank, centers, shapes, counts = [], [], [], [], []
    for i in range(len(fits)):
        if i not in cuts:  # as it was
            parent.append(i)
            rank.append(-1)
            centers.append(fits.centers[i])
            shapes.append(fits.shapes[i])
            counts.append(fits.counts[i])
            continue
        for r in range(cuts[i][1].size + 1):
            j = index.get(first_part[i] + r)
            if j is None:  # (no point at all bearings alike: cannot happen with a real scan)
                continue
            parent.append(i)
            rank.append(r)
            centers.append(new.centers[j])
            shapes.append(new.shapes[j])
            counts.append(new.counts[j])
    par = np.asarray(parent, dtype=np.int64)
    out = FittedEllipses(fits.labels[par], np.asarray(centers), np.asarray(shapes),
                         np.asarray(counts, dtype=np.int64))
    return CoverSplit(out, par, np.asarray(rank, dtype=np.int64), cuts)


__all__ = ["BODY_POINTS", "CHILD_STRIDE", "MAX_DEPTH", "MIN_PART", "CoverSplit", "contains",
           "is_part", "may_reach_body", "robot_body", "split_covering"]
