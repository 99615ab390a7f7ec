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

import numba as nb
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
        self.reset()

    def reset(self) -> None:
        """Forget every label (a new trajectory)."""
        self._table = np.zeros(0, dtype=np.int64)  # id -> label
        # The labels seen, sorted, and their ids: each ray's id is one compiled binary search.
        self._sorted = np.zeros(0, dtype=np.int64)
        self._sorted_ids = np.zeros(0, dtype=np.int64)

    def compact(self, labels: NDArray[np.int64]) -> NDArray[np.int64]:
        """The compact ids of checked ``labels`` (:func:`check_labels`), -1 for no return.

        Labels not seen before get the next ids, in increasing order of label.

        Raises:
            ValueError: the trajectory would hold more than :data:`MAX_LABELS` labels (nothing
                is assigned then).
        """
        labels = np.ascontiguousarray(labels, dtype=np.int64)
        out = np.empty(labels.shape, dtype=np.int64)
        if _lookup_kernel(labels, self._sorted, self._sorted_ids, out) == 0:
            return out  # every label known (most scans)
        new = np.unique(labels[out == _UNKNOWN])
        if self._table.size + new.size > MAX_LABELS:
            raise ValueError(f"labels: more than {MAX_LABELS} distinct labels in one trajectory; "
                             "call reset() when a new trajectory starts")
        self._table = np.concatenate([self._table, new])
        order = np.argsort(self._table, kind="stable")
        self._sorted, self._sorted_ids = self._table[order], order.astype(np.int64)
        _lookup_kernel(labels, self._sorted, self._sorted_ids, out)
        return out

    def original(self, ids: NDArray[np.int64]) -> NDArray[np.int64]:
        """The sensor labels of compact ``ids`` (-1 stays -1)."""
        ids = np.ascontiguousarray(ids, dtype=np.int64)
        out = np.empty(ids.shape, dtype=np.int64)
        if not _original_kernel(ids, self._table, out):
            raise ValueError(f"ids must be -1 or ids this map assigned (0 .. "
                             f"{self._table.size - 1}), got {ids.tolist()!r}")
        return out


#: :func:`_lookup_kernel`'s id of a label not seen before.
_UNKNOWN = -2


@nb.njit(cache=True)
def _lookup_kernel(labels: NDArray[np.int64], keys: NDArray[np.int64], ids: NDArray[np.int64],
                   out: NDArray[np.int64]) -> int:
    """Each label's id by binary search in the sorted ``keys`` (-1 for a negative label).

    A label >= 0 that is not among ``keys`` gets :data:`_UNKNOWN`; returns how many did.
    """
    n = keys.shape[0]
    unknown = 0
    for i in range(labels.shape[0]):
        v = labels[i]
        if v < 0:
            out[i] = -1
            continue
        lo, hi = 0, n
        while lo < hi:
            mid = (lo + hi) >> 1
            if keys[mid] < v:
                lo = mid + 1
            else:
                hi = mid
        if lo == n or keys[lo] != v:
            out[i] = _UNKNOWN
            unknown += 1
        else:
            out[i] = ids[lo]
    return unknown


@nb.njit(cache=True)
def _original_kernel(ids: NDArray[np.int64], table: NDArray[np.int64],
                     out: NDArray[np.int64]) -> bool:
    """Each id's label in ``table`` (-1 for a negative id); False for an id past the table."""
    for i in range(ids.shape[0]):
        j = ids[i]
        if j < 0:
            out[i] = -1
        elif j < table.shape[0]:
            out[i] = table[j]
        else:
            return False
    return True


@nb.njit(cache=True)
def non_decreasing(values: NDArray[np.int64]) -> bool:
    """Whether ``values`` never decrease (a stable argsort of them is then the identity)."""
    for i in range(1, values.shape[0]):
        if values[i] < values[i - 1]:
            return False
    return True


__all__ = ["MAX_LABELS", "LabelMap", "check_labels", "non_decreasing"]
