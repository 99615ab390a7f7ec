"""Sensor labels checked and made compact before any kernel sees them.

A labelled scan gives each ray the integer id of the obstacle it hit (negative: no return). The
kernels downstream (the ray filter, scan fusion, the depth points, the fits, the tracks) size
tables by the largest id, so a label of 1e9 once cost gigabytes, and ids that a cast turned
negative (NaN floats, uint64 values >= 2^63) made an obstacle vanish. Here every label is
checked (:func:`check_labels`: integers only, in int64's range) and replaced by a compact id
``0 .. M-1`` (:class:`LabelMap`): the first label seen in a trajectory gets 0, the next new one
1, and so on, the same id on every later scan, so identity across scans (what the fusion and the
tracks key on) is kept while the tables stay as small as the number of obstacles seen.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

#: Distinct labels one trajectory may hold (``reset`` starts again): far above any scene, and it
#: bounds the map's memory when a sensor numbers its segments without end.
MAX_LABELS = 1 << 16
_INT64_MAX = np.iinfo(np.int64).max


def check_labels(labels: ArrayLike, count: int, name: str = "labels") -> NDArray[np.int64]:
    """``labels`` as a ``(count,)`` int64 array; anything else refused by name.

    Raises:
        TypeError: labels that are not integers (bools, floats, complex, objects, strings).
        ValueError: a wrong shape, or an unsigned label beyond int64's range.
    """
    lab = np.asarray(labels)
    if lab.shape != (count,):
        raise ValueError(f"{name} must have shape ({count},), got {lab.shape}")
    if lab.dtype.kind not in "iu" or lab.dtype == np.bool_:
        if lab.size == 0:
            return np.zeros(0, dtype=np.int64)
        raise TypeError(f"{name} must be integers (negative: no return), got dtype {lab.dtype}")
    if lab.dtype.kind == "u" and lab.size and int(lab.max()) > _INT64_MAX:
        raise ValueError(f"{name} must be below 2**63, got {int(lab.max())}")
    return np.ascontiguousarray(lab, dtype=np.int64)


class LabelMap:
    """Compact ids for a trajectory's sensor labels, stable from scan to scan.

    :meth:`compact` maps each label ``>= 0`` to its id (assigning the next free id to a label
    never seen before) and keeps negative labels at -1; :meth:`original` maps ids back.
    """

    def __init__(self) -> None:
        self._ids: dict[int, int] = {}
        self._labels: list[int] = []
        self._table = np.zeros(0, dtype=np.int64)

    def reset(self) -> None:
        """Forget every label (a new trajectory)."""
        self._ids.clear()
        self._labels.clear()
        self._table = np.zeros(0, dtype=np.int64)

    def compact(self, labels: NDArray[np.int64]) -> NDArray[np.int64]:
        """The compact ids of checked ``labels`` (:func:`check_labels`), -1 for no return.

        Raises:
            ValueError: the trajectory would hold more than :data:`MAX_LABELS` labels (nothing
                is assigned then).
        """
        hit = labels >= 0
        if not hit.any():
            return np.full(labels.shape, -1, dtype=np.int64)
        uniq, inverse = np.unique(labels[hit], return_inverse=True)
        new = [int(v) for v in uniq.tolist() if int(v) not in self._ids]
        if len(self._labels) + len(new) > MAX_LABELS:
            raise ValueError(f"labels: more than {MAX_LABELS} distinct labels in one trajectory; "
                             "call reset() when a new trajectory starts")
        for value in new:
            self._ids[value] = len(self._labels)
            self._labels.append(value)
        if new:
            self._table = np.asarray(self._labels, dtype=np.int64)
        ids = np.fromiter((self._ids[int(v)] for v in uniq.tolist()), dtype=np.int64,
                          count=uniq.size)
        out = np.full(labels.shape, -1, dtype=np.int64)
        out[hit] = ids[inverse]
        return out

    def original(self, ids: NDArray[np.int64]) -> NDArray[np.int64]:
        """The sensor labels of compact ``ids`` (-1 stays -1)."""
        out = np.full(ids.shape, -1, dtype=np.int64)
        known = ids >= 0
        out[known] = self._table[ids[known]]
        return out


__all__ = ["MAX_LABELS", "LabelMap", "check_labels"]
