"""A dot's centre in an image: Otsu's dark blobs, the convex one ringed by light pixels, its centre the
centroid of its coverage between light and dark level planes (see marker's docstring and
docs/detection.md for the perspective bias)."""

from __future__ import annotations


import math

import numpy as np
from numpy.typing import NDArray


from .detection import BORDER_PX, Detection, failed_detection


def detect_dot(image: NDArray[np.uint8]) -> Detection:
    """Find one dark, filled, roughly elliptical blob on a light surround (see module doc)."""
    import cv2

    h, w = image.shape
    # Otsu on a lightly smoothed copy: noise near the threshold would leave thousands of
    # specks; the centre itself is measured on the raw image
    smooth = cv2.GaussianBlur(image, (5, 5), 1.0)
    thresh, dark = cv2.threshold(smooth, 0, 255, cv2.THRESH_BINARY_INV + cv2.THRESH_OTSU)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(dark, connectivity=8)
    candidates = []
    for lab in range(1, n):
        x, y, bw, bh, area = stats[lab]
        if area < 12 or bw > 0.9 * w or bh > 0.9 * h:
            continue
        blob = (labels[y:y + bh, x:x + bw] == lab).astype(np.uint8)
        contours, _ = cv2.findContours(blob, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        pts = max(contours, key=len).reshape(-1, 2) + [x, y]
        cand = _dot_candidate(image, pts, thresh, int(area))
        if cand is not None:
            candidates.append(cand)
    if not candidates:
        return failed_detection("no marker")
    if len(candidates) > 1:
        return failed_detection(f"{len(candidates)} candidates")
    cand = candidates[0]
    x0, y0, x1, y1 = cand["bbox"]
    if x0 < BORDER_PX or y0 < BORDER_PX or x1 > w - 1 - BORDER_PX or y1 > h - 1 - BORDER_PX:
        return failed_detection("cut by the image border")
    return _dot_centre(image, cand)


def _dot_candidate(image: NDArray[np.uint8], pts: NDArray[np.int32], thresh: float, n_pixels: int):
    """The blob of ``n_pixels`` outlined by ``pts`` if it is a plausible dot, else None."""
    import cv2

    h, w = image.shape
    if len(pts) < 8:
        return None
    area = cv2.contourArea(pts)
    if area < 12 or n_pixels < 0.9 * area:  # too small, or with holes (a ring)
        return None
    hull_area = cv2.contourArea(cv2.convexHull(pts))
    if hull_area <= 0 or area / hull_area < 0.9:
        return None
    # fit the ellipse to the outline off the image border (a cut dot still looks elliptical)
    inner = pts[(pts[:, 0] > 0) & (pts[:, 1] > 0) & (pts[:, 0] < w - 1) & (pts[:, 1] < h - 1)]
    if len(inner) < max(8, 0.5 * len(pts)):
        return None
    (cx, cy), (da, db), angle = cv2.fitEllipse(inner.astype(np.float32))
    if not (np.isfinite(cx) and da > 1 and db > 1):
        return None
    a, b = 0.5 * max(da, db), 0.5 * min(da, db)
    if b / a < 0.2:
        return None
    # radial distance of the outline from the ellipse, in pixels
    phi = math.radians(angle)
    R = np.array([[math.cos(phi), math.sin(phi)], [-math.sin(phi), math.cos(phi)]])
    q = (inner - [cx, cy]) @ R.T
    rho = np.sqrt((q[:, 0] / (0.5 * da)) ** 2 + (q[:, 1] / (0.5 * db)) ** 2)
    dev = float(np.max(np.abs(rho - 1.0)) * math.sqrt(a * b))
    if dev > 1.0 + 0.08 * math.sqrt(a * b):
        return None
    # a light ring around it: the contrasting surround
    x0, y0 = pts.min(axis=0)
    x1, y1 = pts.max(axis=0)
    pad = int(np.clip(0.35 * 2 * b, 2, 12))
    rx0, ry0 = max(x0 - pad - 1, 0), max(y0 - pad - 1, 0)
    rx1, ry1 = min(x1 + pad + 1, w - 1), min(y1 + pad + 1, h - 1)
    mask = np.zeros((ry1 - ry0 + 1, rx1 - rx0 + 1), np.uint8)
    cv2.drawContours(mask, [pts - [rx0, ry0]], 0, 255, thickness=cv2.FILLED)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * pad + 1, 2 * pad + 1))
    grown = cv2.dilate(mask, kernel)
    near = cv2.dilate(mask, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * max(pad // 2, 1) + 1,) * 2))
    ring = (grown > 0) & (near == 0)
    roi = image[ry0:ry1 + 1, rx0:rx1 + 1]
    if ring.sum() < 8 or np.mean(roi[ring] > thresh) < 0.9:
        return None
    perimeter = cv2.arcLength(pts.reshape(-1, 1, 2), closed=True)
    return {"bbox": (int(x0), int(y0), int(x1), int(y1)), "offset": (rx0, ry0), "mask": mask,
            "grown": grown > 0, "ring": ring, "roi": roi,
            "quality": {"circularity": float(4 * math.pi * area / perimeter ** 2) if perimeter > 0 else 0.0,
                        "diameter_px": float(2 * math.sqrt(a * b)), "axis_ratio": float(b / a),
                        "ellipse_fit_px": dev}}


def _dot_centre(image: NDArray[np.uint8], cand: dict) -> Detection:
    """Centroid of the dot's coverage ``(L - I) / (L - D)`` over the grown blob."""
    import cv2

    roi = cand["roi"].astype(np.float64)
    rx0, ry0 = cand["offset"]
    hh, ww = roi.shape
    V, U = np.mgrid[0:hh, 0:ww].astype(np.float64)
    ring = cand["ring"]
    # light and dark levels: planes through the ring and through the blob's core, which
    # follow uneven lighting whether it scales the image or offsets it
    core = cv2.erode(cand["mask"], cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))) > 0
    if core.sum() < 6:
        core = cand["mask"] > 0
    light, dark = _plane(U, V, roi, ring), _plane(U, V, roi, core)
    contrast = float(np.median(light[core] - dark[core]))
    if not contrast > 10:
        return failed_detection("no marker", **cand["quality"])
    win = cand["grown"]
    wts = (light[win] - roi[win]) / np.maximum(light[win] - dark[win], 0.5 * contrast)
    total = wts.sum()
    if total <= 0:
        return failed_detection("no marker", **cand["quality"])
    uv = np.array([(wts * U[win]).sum() / total + rx0, (wts * V[win]).sum() / total + ry0])
    quality = dict(cand["quality"])
    quality["contrast"] = contrast
    return Detection(uv_px=uv, status="ok", quality=quality)


def _plane(U: NDArray[np.float64], V: NDArray[np.float64], values: NDArray[np.float64],
           mask: NDArray[np.bool_]) -> NDArray[np.float64]:
    """Least-squares plane ``c0 + c1 u + c2 v`` through ``values[mask]``, evaluated everywhere."""
    A = np.column_stack([np.ones(int(mask.sum())), U[mask], V[mask]])
    coef, *_ = np.linalg.lstsq(A, values[mask], rcond=None)
    return coef[0] + coef[1] * U + coef[2] * V
