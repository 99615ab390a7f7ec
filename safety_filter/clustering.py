"""Grouping a point cloud per obstacle, before each group is fitted with an ellipse.

Two ways to get groups:

* :func:`group_points`: by labels, when the sensor says which obstacle each hit belongs to (the
  environment's ``info["point_labels"]``).
* :func:`euclidean_clusters`: for an unlabelled cloud, single-linkage Euclidean clustering: two
  points belong to the same cluster iff a chain of points joins them in which consecutive points
  are at most ``radius`` apart (the connected components of the ``radius``-neighbour graph, the
  "Euclidean cluster extraction" of PCL). The result depends only on the point set and the radius,
  not on the order of the points, except for the numbering of the clusters (by first appearance).

Negative labels mean "no obstacle" throughout (the DBSCAN convention); ``min_size`` in
:func:`euclidean_clusters` marks clusters smaller than it with ``-1``.
"""

from __future__ import annotations

import numba as nb
import numpy as np
from numpy.typing import ArrayLike, NDArray

from safety_filter.geometry import FloatArray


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
def _single_linkage(x: np.ndarray, radius: float, min_size: int) -> np.ndarray:
    n = x.shape[0]
    parent = np.arange(n)
    r2 = radius * radius
    for i in range(n):
        for j in range(i + 1, n):
            dx = x[i, 0] - x[j, 0]
            dy = x[i, 1] - x[j, 1]
            if dx * dx + dy * dy <= r2:
                ri = _find(parent, i)
                rj = _find(parent, j)
                if ri != rj:
                    if ri < rj:
                        parent[rj] = ri
                    else:
                        parent[ri] = rj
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
    return _single_linkage(x, float(radius), int(min_size))
