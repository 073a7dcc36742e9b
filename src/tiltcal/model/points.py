"""A point set: world points, their pixels and the view each belongs to; view labels to indices."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["PointSet", "MAX_LABEL_CHARS", "label_indices", "first_appearance"]


@dataclass(frozen=True)
class PointSet:
    """Points read from a CSV: ``view`` indexes ``view_ids`` (order of first appearance)."""

    view_ids: tuple[str, ...]
    view: np.ndarray
    points_w: np.ndarray
    pixels: np.ndarray


MAX_LABEL_CHARS = 256


def label_indices(labels) -> tuple[np.ndarray, tuple[str, ...]]:
    """View labels (any values, (N,)) to indices ``0..V-1`` in order of first appearance, and the labels.

    Integers already numbered ``0..V-1`` (every number used) keep their numbers.
    """
    v = np.asarray(labels)
    if v.ndim != 1:
        raise ValueError(f"view labels must be a 1-D array, got shape {v.shape}")
    if v.dtype.kind == "O":  # mixed kinds (numbers and text): compared as their text
        v = v.astype(str)
    if v.dtype.kind in "iu" and len(v) and v.min() >= 0 and np.all(np.bincount(v) > 0):
        return v.astype(int), tuple(str(i) for i in range(int(v.max()) + 1))
    codes, distinct = first_appearance(v)
    return codes, tuple(str(u) for u in distinct)


def first_appearance(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Codes (N,) of the values of a 1-D array, equal values equal codes, numbered in order of first appearance,
    and the distinct values in that order.

    By a stable sort (``numpy.unique`` would import ``numpy.ma``: 10-25 ms of every command's start).
    """
    order = np.argsort(values, kind="stable")
    ordered = values[order]
    new = np.r_[True, ordered[1:] != ordered[:-1]]
    first = order[new]  # the first row of each distinct value (the sort is stable)
    rank = np.empty(len(first), int)
    rank[np.argsort(first)] = np.arange(len(first))
    codes = np.empty(len(values), int)
    codes[order] = rank[np.cumsum(new) - 1]
    return codes, values[np.sort(first)]

