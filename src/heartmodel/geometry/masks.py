"""Boolean voxel masks: their bounding box and largest connected component (numpy index order)."""

from __future__ import annotations

import numpy as np
from scipy import ndimage as ndi


def largest_component(mask: np.ndarray, anchor: np.ndarray | None = None) -> np.ndarray:
    """The largest face-connected component of a boolean array.

    With `anchor`, the component that touches the anchor most (face neighbours) wins instead, the
    largest one only if none touches: e.g. the ascending aorta (touching the LV) rather than a
    longer descending aorta when the field of view cuts the arch.
    """
    box = bounding_box(mask)
    out = np.zeros(mask.shape, dtype=bool)
    if box is None:
        return out
    labels, n = ndi.label(mask[box])  # labelling only the box is much faster on big images
    if n <= 1:
        out[box] = labels > 0
        return out
    score = np.bincount(labels.ravel(), minlength=n + 1).astype(float)
    if anchor is not None:
        near = ndi.binary_dilation(anchor[box]) & (labels > 0)
        contact = np.bincount(labels[near], minlength=n + 1).astype(float)
        if contact[1:].any():
            score = contact + score / (score.max() + 1.0)  # contact first, size breaks ties
    score[0] = -1
    out[box] = labels == score.argmax()
    return out


def bounding_box(mask: np.ndarray, margin: int | np.ndarray = 0) -> tuple[slice, ...] | None:
    """Index box (numpy order) of the True voxels, grown by `margin` voxels, clipped to the array."""
    margin = np.broadcast_to(np.asarray(margin, dtype=int), (mask.ndim,))
    box = []
    for axis in range(mask.ndim):
        other = tuple(a for a in range(mask.ndim) if a != axis)
        hits = np.flatnonzero(mask.any(axis=other))
        if hits.size == 0:
            return None
        box.append(slice(max(0, hits[0] - margin[axis]), min(mask.shape[axis], hits[-1] + 1 + margin[axis])))
    return tuple(box)
