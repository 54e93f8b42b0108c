"""Suspicious input: other readings of the file that explain the pixels far better.

Run only where the fit is poor (most stations inconsistent with the best consensus): it
re-reads the poses as if the quaternions were written ``[w, x, y, z]`` (instead of the spec's
``[x, y, z, w]``), or as if the setup were the other one, and says so where one of those
readings makes the data consistent.  Cheap: one consensus start per reading.
"""

from __future__ import annotations


import numpy as np
from numpy.typing import NDArray

from .closed_form import check_motions, classify_motions
from ..io.dataset import Dataset, Setup, moving_frame
from ..errors import HandEyeError
from ..core.geometry import matrix_to_quat_xyzw, quat_xyzw_to_matrix
from .robust import consensus_start

Array = NDArray[np.float64]

#: a reading counts as the right one where the consensus explains this share of the stations
CONSISTENT = 0.9


def _swap_quaternion_order(base_T_flange: Array) -> Array:
    """Poses whose file quaternion ``[a, b, c, d]`` is re-read as ``[w, x, y, z] = [a, b, c, d]``."""
    out = base_T_flange.copy()
    for i, T in enumerate(base_T_flange):
        q_read = matrix_to_quat_xyzw(T[:3, :3])           # [x, y, z, w] as read (up to sign)
        out[i, :3, :3] = quat_xyzw_to_matrix(np.r_[q_read[1:4], q_read[0]])
    return out


def inlier_share(setup: Setup, base_T_flange: Array, uv: Array, threshold_px: float) -> float:
    """Share of the stations the consensus start explains under one reading of the poses."""
    w_T_m = moving_frame(setup, base_T_flange)
    try:
        motions = classify_motions(w_T_m[:, :3, :3])
        check_motions(w_T_m, motions)
        return float(np.mean(consensus_start(w_T_m, uv, motions, threshold_px=threshold_px,
                                             max_hypotheses=100).inliers))
    except (HandEyeError, np.linalg.LinAlgError):
        return 0.0


def explain_misfit(ds: Dataset, used: NDArray[np.bool_], share: float, threshold_px: float) -> str | None:
    """A message naming a better reading of the file, or None."""
    T = ds.base_T_flange()[used]
    uv = ds.uv_px()[used]
    other = Setup.EYE_TO_HAND if ds.setup is Setup.EYE_IN_HAND else Setup.EYE_IN_HAND
    readings = [
        ("the quaternions look like [w, x, y, z]: the spec's order is [x, y, z, w] (ROS); "
         "reorder base_T_flange.quaternion_xyzw", ds.setup, _swap_quaternion_order(T)),
        (f"the data fit setup {other.value}, not {ds.setup.value}: check the setup field", other, T),
    ]
    # the as-written reading through the same (unpolished) consensus: a like-for-like comparison
    share = min(share, inlier_share(ds.setup, T, uv, threshold_px))
    for message, setup, poses in readings:
        alt = inlier_share(setup, poses, uv, threshold_px)
        if alt >= CONSISTENT and alt > share + 0.3:
            return (f"{ds.name}: {message} (as written, only {100 * share:.0f} % of the stations are "
                    f"consistent; read that way, {100 * alt:.0f} %)")
    return None
