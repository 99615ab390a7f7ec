"""Grouping a point cloud per obstacle, before each group is fitted with an ellipse.

Two ways to get groups:

* :func:`group_points`: by labels, when the sensor says which obstacle each hit belongs to (the
  environment's ``info["point_labels"]``).
* :func:`euclidean_clusters`: for an unlabelled cloud, single-linkage Euclidean clustering: two
  points belong to the same cluster iff a chain of points joins them in which consecutive points
  are at most ``radius`` apart (the connected components of the ``radius``-neighbour graph, the
  "Euclidean cluster extraction" of PCL). The result depends only on the point set and the radius,
  not on the order of the points, except for the numbering of the clusters (by first appearance).
  "At most ``radius`` apart" is the float64 predicate ``dx * dx + dy * dy <= radius * radius``:
  every pair the algorithm tests is decided by it, and the pairs it does not test are decided by
  geometric margins far above its rounding, so the clusters are those of the all-pairs definition.

How the clustering scales (a filter may see 10^5 points): the points are binned in a grid of cells
of side ``radius / 1.5``. All points of one cell are within ``radius`` of each other, so a cell is
one component from the start, and only cells at most two apart on each axis can link. A pair of
neighbouring cells is tested only while the two are still in different components, and only with
the points within ``radius`` of the other cell's bounding box; the first linking pair ends the test.
Time is about ``O(n log n)`` (the sort into cells) on uniform and on dense clouds alike, with no
list of neighbour pairs, which would be quadratic for thousands of hits within one radius. The
slow case left is two dense cells that are close but do not link, with many points of each within
``radius`` of the other's box (two parallel walls just over ``radius`` apart): its cost is the
product of those counts. Clouds spanning more than ``2**40`` cells, where cell indices would round,
use candidate pairs from :class:`scipy.spatial.cKDTree` instead.

Negative labels mean "no obstacle" throughout (the DBSCAN convention); ``min_size`` in
:func:`euclidean_clusters` marks clusters smaller than it with ``-1``.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np
from numpy.typing import ArrayLike, NDArray

from safety_filter.geometry import FloatArray

# Grid cells of side radius / 1.5: a cell's diagonal (0.94 radius) links any two of its points
# with a margin far above the rounding of the cell indices, and cells three apart never link.
_CELLS_PER_RADIUS = 1.5
# Cell indices are exact to about 2**-12 cells while the cloud spans at most this many cells.
_MAX_CELLS = 2.0**40
# Below this radius**2 (near the subnormals) the predicate's rounding is not relative.
_MIN_R2 = 1e-290


def _check_cloud(points: ArrayLike) -> FloatArray:
    x = np.ascontiguousarray(points, dtype=np.float64)
    if x.size == 0:
        return x.reshape(0, 2)
    if x.ndim != 2 or x.shape[1] != 2:
        raise ValueError(f"points must have shape (K, 2), got {x.shape}")
    if not np.isfinite(x).all():
        raise ValueError("points must be finite (found NaN or inf)")
    return x


def sort_groups(
    points: FloatArray, labels: NDArray[np.int64]
) -> tuple[FloatArray, NDArray[np.int64], NDArray[np.int64]]:
    """Sort points by label, dropping negative labels.

    Args:
        points: ``(K, 2)`` float64 points (already validated).
        labels: ``(K,)`` int64 labels.

    Returns:
        ``(sorted_points, unique_labels, offsets)``: group ``g`` (label ``unique_labels[g]``) is
        ``sorted_points[offsets[g]:offsets[g + 1]]``, in the original order within the group.
    """
    keep = labels >= 0
    if not keep.all():
        points = points[keep]
        labels = labels[keep]
    order = np.argsort(labels, kind="stable")
    lab = labels[order]
    uniq, starts = np.unique(lab, return_index=True)
    offsets = np.append(starts, lab.shape[0]).astype(np.int64)
    return np.ascontiguousarray(points[order]), uniq.astype(np.int64), offsets


def group_points(points: ArrayLike, labels: ArrayLike) -> dict[int, FloatArray]:
    """Split a labelled cloud into one ``(k, 2)`` array per obstacle.

    Args:
        points: ``(K, 2)`` points (``K`` may be 0).
        labels: ``(K,)`` integer label of each point; negative labels are dropped.

    Returns:
        ``{label: points of that label}`` in ascending label order, points in their input order.

    Raises:
        ValueError: on bad shapes, non-finite points or non-integer labels.
    """
    x = _check_cloud(points)
    lab = np.asarray(labels)
    if lab.ndim != 1 or lab.shape[0] != x.shape[0]:
        raise ValueError(f"labels must have shape ({x.shape[0]},), got {lab.shape}")
    if lab.size and not np.issubdtype(lab.dtype, np.integer):
        raise ValueError(f"labels must be integers, got dtype {lab.dtype}")
    xs, uniq, offsets = sort_groups(x, lab.astype(np.int64, copy=False))
    return {int(u): xs[offsets[g] : offsets[g + 1]] for g, u in enumerate(uniq)}


@nb.njit(cache=True)
def _find(parent: np.ndarray, i: int) -> int:
    root = i
    while parent[root] != root:
        root = parent[root]
    while parent[i] != root:  # path compression
        nxt = parent[i]
        parent[i] = root
        i = nxt
    return root


@nb.njit(cache=True)
def _union(parent: np.ndarray, i: int, j: int) -> None:
    ri = _find(parent, i)
    rj = _find(parent, j)
    if ri < rj:
        parent[rj] = ri
    elif rj < ri:
        parent[ri] = rj


@nb.njit(cache=True)
def _number_components(parent: np.ndarray, min_size: int) -> np.ndarray:
    """Labels ``0, 1, ...`` by first appearance of each component, ``-1`` below ``min_size``."""
    n = parent.shape[0]
    size = np.zeros(n, dtype=np.int64)
    for i in range(n):
        size[_find(parent, i)] += 1
    remap = np.full(n, -1, dtype=np.int64)
    labels = np.full(n, -1, dtype=np.int64)
    nxt = 0
    for i in range(n):
        root = _find(parent, i)
        if size[root] < min_size:
            continue
        if remap[root] < 0:
            remap[root] = nxt
            nxt += 1
        labels[i] = remap[root]
    return labels


@nb.njit(cache=True)
def _grid_fits(x: np.ndarray, radius: float) -> bool:
    """Whether the cell indices of :func:`_grid_linkage` are exact enough for this cloud."""
    r2 = radius * radius
    if not (_MIN_R2 <= r2 < math.inf):
        return False
    side = radius / _CELLS_PER_RADIUS
    for k in range(2):
        lo = hi = x[0, k]
        for i in range(x.shape[0]):
            lo = min(lo, x[i, k])
            hi = max(hi, x[i, k])
        if not (hi - lo) / side <= _MAX_CELLS:
            return False
    return True


@nb.njit(cache=True)
def _near(x: np.ndarray, i: int, j: int, r2: float) -> bool:
    dx = x[i, 0] - x[j, 0]
    dy = x[i, 1] - x[j, 1]
    return dx * dx + dy * dy <= r2


@nb.njit(cache=True)
def _box_d2(x: np.ndarray, i: int, box: np.ndarray, c: int) -> float:
    """Squared distance from point ``i`` to the bounding box of cell ``c``.

    Rounding is monotone, so this is at most the computed squared distance to any point of the
    cell: a point pruned by it has no neighbour there.
    """
    dx = max(box[c, 0] - x[i, 0], 0.0, x[i, 0] - box[c, 1])
    dy = max(box[c, 2] - x[i, 1], 0.0, x[i, 1] - box[c, 3])
    return dx * dx + dy * dy


@nb.njit(cache=True)
def _link_cells(
    x: np.ndarray, pts: np.ndarray, start: np.ndarray, box: np.ndarray, a: int, b: int,
    r2: float, cand: np.ndarray,
) -> bool:
    """Whether some point of cell ``a`` is within the radius of some point of cell ``b``."""
    na = start[a + 1] - start[a]
    nb_ = start[b + 1] - start[b]
    if na * nb_ <= 64:
        for s in range(start[a], start[a + 1]):
            for t in range(start[b], start[b + 1]):
                if _near(x, pts[s], pts[t], r2):
                    return True
        return False
    # Only points near the other cell's bounding box can link (dense cells, few candidates).
    ka = 0
    for s in range(start[a], start[a + 1]):
        if _box_d2(x, pts[s], box, b) <= r2:
            cand[ka] = pts[s]
            ka += 1
    if ka == 0:
        return False
    kb = ka
    for t in range(start[b], start[b + 1]):
        if _box_d2(x, pts[t], box, a) <= r2:
            cand[kb] = pts[t]
            kb += 1
    for s in range(ka):
        for t in range(ka, kb):
            if _near(x, cand[s], cand[t], r2):
                return True
    return False


@nb.njit(cache=True)
def _grid_linkage(x: np.ndarray, radius: float, min_size: int) -> np.ndarray:
    """Single linkage on a grid of cells of side ``radius / _CELLS_PER_RADIUS`` (see below).

    Two points of one cell are always linked (the cell's diagonal is 0.94 radius, far above the
    rounding of the cell indices while :func:`_grid_fits` holds), and two points more than two
    cells apart on an axis never are, so only the 12 forward neighbours of each cell within
    two cells are searched, and a pair of cells is skipped once both are in one component. Every
    decision between points is the predicate ``dx * dx + dy * dy <= radius * radius``.
    """
    n = x.shape[0]
    r2 = radius * radius
    side = radius / _CELLS_PER_RADIUS
    x0 = x[0, 0]
    y0 = x[0, 1]
    for i in range(n):
        x0 = min(x0, x[i, 0])
        y0 = min(y0, x[i, 1])
    ci = np.empty(n, dtype=np.int64)
    cj = np.empty(n, dtype=np.int64)
    for i in range(n):
        ci[i] = int(math.floor((x[i, 0] - x0) / side))
        cj[i] = int(math.floor((x[i, 1] - y0) / side))
    # Points in lexicographic cell order (two stable sorts), cells as runs of that order.
    o1 = np.argsort(cj, kind="mergesort")
    o2 = np.argsort(ci[o1], kind="mergesort")
    pts = o1[o2]
    start = np.empty(n + 1, dtype=np.int64)
    cell_i = np.empty(n, dtype=np.int64)
    cell_j = np.empty(n, dtype=np.int64)
    nc = 0
    for t in range(n):
        p = pts[t]
        if nc == 0 or ci[p] != cell_i[nc - 1] or cj[p] != cell_j[nc - 1]:
            cell_i[nc] = ci[p]
            cell_j[nc] = cj[p]
            start[nc] = t
            nc += 1
    start[nc] = n
    box = np.empty((nc, 4))
    parent = np.arange(n)
    for c in range(nc):
        first = pts[start[c]]
        box[c, 0] = box[c, 1] = x[first, 0]
        box[c, 2] = box[c, 3] = x[first, 1]
        for t in range(start[c], start[c + 1]):
            p = pts[t]
            box[c, 0] = min(box[c, 0], x[p, 0])
            box[c, 1] = max(box[c, 1], x[p, 0])
            box[c, 2] = min(box[c, 2], x[p, 1])
            box[c, 3] = max(box[c, 3], x[p, 1])
            _union(parent, first, p)
    cand = np.empty(n, dtype=np.int64)
    # For each row offset di, a pointer to the first cell at or after (i + di, j - 2); it only
    # moves forward because the cells are visited in lexicographic order.
    ptr = np.zeros(3, dtype=np.int64)
    for a in range(nc):
        ia = cell_i[a]
        ja = cell_j[a]
        for di in range(3):
            ti = ia + di
            tj = ja - 2 if di > 0 else ja + 1
            q = max(ptr[di], a + 1 if di == 0 else 0)
            while q < nc and (cell_i[q] < ti or (cell_i[q] == ti and cell_j[q] < tj)):
                q += 1
            ptr[di] = q
            while q < nc and cell_i[q] == ti and cell_j[q] <= ja + 2:
                pa = pts[start[a]]
                pb = pts[start[q]]
                if _find(parent, pa) != _find(parent, pb) and _link_cells(
                    x, pts, start, box, a, q, r2, cand
                ):
                    _union(parent, pa, pb)
                q += 1
    return _number_components(parent, min_size)


@nb.njit(cache=True)
def _pair_linkage(
    x: np.ndarray, pairs: np.ndarray, radius: float, min_size: int
) -> np.ndarray:
    """Single linkage over candidate pairs, each kept only if it passes the radius predicate."""
    r2 = radius * radius
    parent = np.arange(x.shape[0])
    for k in range(pairs.shape[0]):
        i = pairs[k, 0]
        j = pairs[k, 1]
        if _near(x, i, j, r2):
            _union(parent, i, j)
    return _number_components(parent, min_size)


def euclidean_clusters(points: ArrayLike, radius: float, min_size: int = 1) -> NDArray[np.int64]:
    """Single-linkage Euclidean clustering of an unlabelled cloud.

    Args:
        points: ``(K, 2)`` points, metres.
        radius: linkage distance (metres): points at most this far apart join one cluster, and
            clusters chain through intermediate points. Choose it above the sensor's spacing of
            hits on one obstacle and below the gap between obstacles (e.g. for a lidar with angular
            step ``dphi`` and range ``r``, a bit more than ``r * dphi`` plus the noise spread).
        min_size: clusters with fewer points get the label ``-1``.

    Returns:
        ``(K,)`` int64 labels ``0, 1, ...`` numbered by first appearance, or ``-1``.

    Raises:
        ValueError: on bad shapes, non-finite points, or a non-positive radius.
    """
    x = _check_cloud(points)
    if not (np.isfinite(radius) and radius > 0.0):
        raise ValueError(f"radius must be finite and positive, got {radius!r}")
    if int(min_size) < 1:
        raise ValueError(f"min_size must be >= 1, got {min_size!r}")
    if x.shape[0] == 0:
        return np.zeros(0, dtype=np.int64)
    r, size = float(radius), int(min_size)
    if _grid_fits(x, r):
        return _grid_linkage(x, r, size)
    if not math.isfinite(r * r):  # every squared distance passes the predicate: one cluster
        return _number_components(np.zeros(x.shape[0], dtype=np.int64), size)
    # A cloud spanning more than 2**40 cells, or a radius whose square is not a normal float:
    # candidate pairs from a k-d tree, then the exact predicate. The query radius has a margin
    # over the rounding of both distance computations and over the underflow of radius**2, and
    # the tree sees the points scaled by a power of two (exact) so that its squares cannot overflow.
    from scipy.spatial import cKDTree

    shift = max(0, math.frexp(float(np.abs(x).max()))[1] - 500)
    query = math.ldexp(r * (1.0 + 1e-9) + 1e-150, -shift)
    pairs = cKDTree(np.ldexp(x, -shift)).query_pairs(query, output_type="ndarray")
    return _pair_linkage(x, pairs.astype(np.int64), r, size)
