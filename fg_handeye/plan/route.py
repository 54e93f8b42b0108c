"""The order of the stations: a short robot path from the start (nearest neighbour, then 2-opt)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

#: pose distance for the path: metres per radian of flange rotation (about a forearm's length)
PATH_M_PER_RAD = 0.3


def pose_distance(a: Array, b: Array) -> Array:
    """``|t_a - t_b| + PATH_M_PER_RAD * angle(R_a, R_b)`` between stacks of poses (broadcast)."""
    dt = np.linalg.norm(a[..., :3, 3] - b[..., :3, 3], axis=-1)
    tr = np.einsum("...ji,...ji->...", a[..., :3, :3], b[..., :3, :3])
    return dt + PATH_M_PER_RAD * np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0))


def order_path(base_T_flange: Array) -> NDArray[np.intp]:
    """An order of the stations for a short robot path from station 0 (kept first): nearest
    neighbour, then 2-opt on the open path."""
    n = len(base_T_flange)
    D = pose_distance(base_T_flange[:, None], base_T_flange[None, :])
    order = [0]
    left = set(range(1, n))
    while left:
        last = order[-1]
        nxt = min(left, key=lambda j: D[last, j])
        order.append(nxt)
        left.remove(nxt)
    route = np.array(order)
    improved = True
    while improved:
        improved = False
        for i in range(1, n - 1):
            a, b = route[i - 1], route[i]
            for j in range(i + 1, n):
                c = route[j]
                d_next = D[c, route[j + 1]] if j + 1 < n else 0.0
                e_next = D[b, route[j + 1]] if j + 1 < n else 0.0
                if D[a, c] + e_next < D[a, b] + d_next - 1e-12:
                    route[i:j + 1] = route[i:j + 1][::-1].copy()
                    a, b = route[i - 1], route[i]
                    improved = True
    return route


def path_length(base_T_flange: Array) -> float:
    """Sum of :func:`pose_distance` along the stations in order."""
    return float(np.sum(pose_distance(base_T_flange[1:], base_T_flange[:-1]))) if len(base_T_flange) > 1 else 0.0


__all__ = ["PATH_M_PER_RAD", "order_path", "path_length", "pose_distance"]
