"""What a detector found of the fixed point in one image (:class:`Detection`), shared by the ArUco
and the dot detectors."""

from __future__ import annotations


from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray




BORDER_PX = 2.0  # a marker with a corner (or a dot with a pixel) this close to the image edge is "cut"


@dataclass(frozen=True, kw_only=True)
class Detection:
    """The result of looking for the marker in one image.

    Attributes
    ----------
    uv_px : array, shape (2,), or None
        The fixed point [px], None when it was not found.
    status : str
        ``"ok"``, or a short reason why ``uv_px`` is None: ``"no marker"``,
        ``"2 candidates"``, ``"cut by the image border"``, ``"unreadable image: ..."``,
        ``"wrong image size 640x480, expected 1280x720"``, ...
    quality : dict of str to float
        Diagnostics.  ArUco: ``side_px`` (mean side), ``corner_residual_px`` (RMS distance
        between OpenCV's sub-pixel corners and the edge-fit corners), ``edge_rms`` (RMS
        residual of the edge fit [grey levels]), ``contrast`` [grey levels], ``uv_sigma_px``
        (1-sigma of the centre per axis, propagated from the edge fit) and ``edge_fit`` (1,
        or 0 where the edge fit failed and OpenCV's corners were kept; the others are then NaN).
        Dot: ``contrast``, ``circularity`` (``4 pi area / perimeter**2`` of the outline),
        ``diameter_px`` (geometric mean of the ellipse's axes), ``axis_ratio`` and
        ``ellipse_fit_px`` (largest distance of the outline from the fitted ellipse).
    """

    uv_px: NDArray[np.float64] | None
    status: str
    quality: dict[str, float] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.uv_px is not None


def failed_detection(status: str, **quality: float) -> Detection:
    return Detection(uv_px=None, status=status, quality=dict(quality))
