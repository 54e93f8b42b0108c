"""Sub-pixel detection of the fixed point (an ArUco marker's or a dot's centre) in images.

ArUco
    OpenCV's ``ArucoDetector`` finds and decodes the marker.  Each of the four outer edges of
    its black square is then refined by fitting a blurred step,

    .. math:: I(p) = a(t) + b(t) \\, \\sigma\\big((n_\\theta \\cdot p - d) / s\\big),

    with the logistic step :math:`\\sigma`, to the pixels of a band around the edge (Levenberg-Marquardt; ``a``, ``b`` linear along the edge
    ``t`` to follow uneven lighting), and adjacent edge lines are intersected.  The fixed point
    is the intersection of the diagonals of the four corners, which is exactly the image of
    the square's centre under perspective.
Dot
    Otsu's threshold gives dark blobs (the image is inverted for ``polarity="bright"``); a
    candidate is a convex blob whose outline fits an ellipse and which is ringed by light
    pixels.  Its centre is the centroid of the dot's coverage, ``w = (L - I) / (L - D)``,
    over a window around the blob, with the light level ``L`` a plane fitted to a ring around
    the dot.  That is the centre of the dot's image (an ellipse), which under perspective is
    *not* the projection of the disc's centre; see ``docs/detection.md`` for the size of
    that bias.

Pixel coordinates follow OpenCV: integer coordinates are pixel centres.
"""

from __future__ import annotations

import math
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .dataset import Marker
from .errors import InvalidInputError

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
        residual of the edge fits [grey levels]), ``contrast`` [grey levels] and
        ``uv_sigma_px`` (1-sigma of the centre per axis, propagated from the edge fits).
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


def _fail(status: str, **quality: float) -> Detection:
    return Detection(uv_px=None, status=status, quality=dict(quality))


# --------------------------------------------------------------------------- images


def read_image(path: str | os.PathLike) -> NDArray[np.uint8]:
    """Read a PNG or JPEG file (colour or grey) as a grey uint8 image.

    Raises
    ------
    InvalidInputError
        The file is missing, unreadable, empty or not an image; the message names it.
    """
    import cv2

    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise InvalidInputError(f"{path}: no such image file") from None
    except IsADirectoryError:
        raise InvalidInputError(f"{path}: is a directory, expected an image file") from None
    except OSError as e:
        raise InvalidInputError(f"{path}: cannot read: {e.strerror}") from None
    if not data:
        raise InvalidInputError(f"{path}: empty file, expected an image")
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE)
    if image is None or image.size == 0:
        raise InvalidInputError(f"{path}: not an image (or a damaged one)")
    return image


def _grey(image: Any) -> NDArray[np.uint8]:
    import cv2

    image = np.asarray(image)
    if image.dtype != np.uint8:
        raise InvalidInputError(f"image: expected uint8 pixels, got {image.dtype}")
    if image.ndim == 3 and image.shape[2] in (3, 4):
        image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY if image.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    elif image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim != 2 or image.size == 0:
        raise InvalidInputError(f"image: expected a (h, w) grey or (h, w, 3) BGR image, got shape {image.shape}")
    return np.ascontiguousarray(image)


# --------------------------------------------------------------------------- entry points


def detect_marker(image: NDArray[np.uint8], marker: Marker) -> Detection:
    """Find the fixed point of ``marker`` in an image.

    Parameters
    ----------
    image : array of uint8, shape (h, w) grey or (h, w, 3) BGR
    marker : Marker
        What to look for (the dataset's ``marker`` section).

    Returns
    -------
    Detection
        ``uv_px`` with status ``"ok"``, or None with the reason.

    Raises
    ------
    InvalidInputError
        ``image`` is not a uint8 image, or ``marker`` is malformed.
    """
    image = _grey(image)
    if marker.type == "aruco":
        return _detect_aruco(image, marker)
    if marker.type == "dot":
        if marker.polarity not in ("dark", "bright"):
            raise InvalidInputError(f"marker.polarity: expected dark or bright, got {marker.polarity!r}")
        return _detect_dot(image if marker.polarity == "dark" else 255 - image)
    raise InvalidInputError(f"marker.type: expected aruco or dot, got {marker.type!r}")


def detect_images(paths: list, marker: Marker, image_size: tuple[int, int] | None = None,
                  workers: int = 2, progress: bool = False) -> list[Detection]:
    """Detect the marker in many image files, on ``workers`` processes, in order.

    Parameters
    ----------
    paths : list of str or os.PathLike
    marker : Marker
    image_size : (int, int), optional
        The expected ``(width, height)``; an image of another size gets status
        ``"wrong image size WxH, expected W0xH0"``.
    workers : int
        Worker processes; 1 (or 0) detects in this process.
    progress : bool
        Show a progress line on stderr.

    Returns
    -------
    list of Detection
        One per path, in order.  A problem with one image (missing, unreadable, empty, not an
        image, wrong size) is that image's Detection with ``uv_px`` None and a status naming
        it (``"unreadable image: <path>: ..."``), never an exception.
    """
    paths = [str(p) for p in paths]
    size = None if image_size is None else (int(image_size[0]), int(image_size[1]))
    n = len(paths)
    bar = _Progress(n) if progress else None
    if workers <= 1 or n <= 1:
        out = []
        for p in paths:
            out.append(_detect_file(p, marker, size))
            if bar:
                bar.step(1)
    else:
        import concurrent.futures as cf
        import multiprocessing as mp

        # chunks amortise the inter-process traffic; several per worker balance the load
        chunk = max(1, min(32, n // (4 * workers)))
        chunks = [paths[i:i + chunk] for i in range(0, n, chunk)]
        results: list[list[Detection] | None] = [None] * len(chunks)
        method = "fork" if "fork" in mp.get_all_start_methods() else None
        with cf.ProcessPoolExecutor(max_workers=min(workers, len(chunks)),
                                    mp_context=mp.get_context(method),
                                    initializer=_worker_init) as pool:
            futures = {pool.submit(_detect_chunk, c, marker, size): k for k, c in enumerate(chunks)}
            for fut in cf.as_completed(futures):
                k = futures[fut]
                results[k] = fut.result()
                if bar:
                    bar.step(len(chunks[k]))
        out = [d for r in results for d in r]  # type: ignore[union-attr]
    if bar:
        bar.close()
    return out


def _worker_init() -> None:
    import cv2

    cv2.setNumThreads(1)  # one process per core already


def _detect_chunk(paths: list[str], marker: Marker, size: tuple[int, int] | None) -> list[Detection]:
    return [_detect_file(p, marker, size) for p in paths]


def _detect_file(path: str, marker: Marker, size: tuple[int, int] | None) -> Detection:
    try:
        image = read_image(path)
    except InvalidInputError as e:
        return _fail(f"unreadable image: {e}")
    if size is not None and (image.shape[1], image.shape[0]) != size:
        return _fail(f"wrong image size {image.shape[1]}x{image.shape[0]}, expected {size[0]}x{size[1]}")
    return detect_marker(image, marker)


class _Progress:
    """A one-line progress bar on stderr (no dependency)."""

    def __init__(self, total: int) -> None:
        self.total, self.done = total, 0
        self.step(0)

    def step(self, k: int) -> None:
        self.done += k
        frac = self.done / self.total if self.total else 1.0
        bar = "#" * int(30 * frac)
        sys.stderr.write(f"\rdetecting [{bar:<30}] {self.done}/{self.total}")
        sys.stderr.flush()

    def close(self) -> None:
        sys.stderr.write("\n")
        sys.stderr.flush()


# --------------------------------------------------------------------------- aruco

_DETECTORS: dict[str, Any] = {}


def _aruco_detector(dictionary: str):
    import cv2

    if dictionary not in _DETECTORS:
        if not isinstance(dictionary, str) or not dictionary.startswith("DICT_") \
                or not hasattr(cv2.aruco, dictionary):
            raise InvalidInputError(f"marker.dictionary: not an OpenCV ArUco dictionary: {dictionary!r}")
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        params.cornerRefinementWinSize = 3
        params.minDistanceToBorder = 0  # we judge the border ourselves, to say "cut"
        params.minMarkerPerimeterRate = 0.01  # a 20 px marker in a 1920 px image
        _DETECTORS[dictionary] = cv2.aruco.ArucoDetector(
            cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary)), params)
    return _DETECTORS[dictionary]


def _detect_aruco(image: NDArray[np.uint8], marker: Marker) -> Detection:
    if isinstance(marker.id, bool) or not isinstance(marker.id, int) or marker.id < 0:
        raise InvalidInputError(f"marker.id: expected a non-negative integer, got {marker.id!r}")
    detector = _aruco_detector(marker.dictionary)
    corners, ids, _ = detector.detectMarkers(image)
    if ids is None or len(ids) == 0:
        return _fail("no marker")
    ids = ids.ravel()
    mine = [np.asarray(c, np.float64).reshape(4, 2) for c, i in zip(corners, ids) if i == marker.id]
    if not mine:
        others = ", ".join(str(i) for i in sorted(set(ids.tolist())))
        return _fail(f"no marker with id {marker.id} (found id {others})")
    if len(mine) > 1:
        return _fail(f"{len(mine)} candidates")
    quad = mine[0]
    h, w = image.shape
    if (quad.min() + 0.5 < BORDER_PX or np.any(quad[:, 0] > w - 0.5 - BORDER_PX)
            or np.any(quad[:, 1] > h - 0.5 - BORDER_PX)):
        return _fail("cut by the image border")
    n_modules = detector.getDictionary().markerSize + 2
    fit = _refine_quad(image.astype(np.float64), quad, n_modules)
    if fit is None:  # the edge fit failed: keep OpenCV's corners
        refined, quality = quad, {"edge_rms": math.nan, "contrast": math.nan, "uv_sigma_px": math.nan}
    else:
        refined, quality = fit
    uv = _diagonals(refined)
    quality["side_px"] = float(np.mean(np.linalg.norm(refined - np.roll(refined, -1, axis=0), axis=1)))
    quality["corner_residual_px"] = float(np.sqrt(np.mean(np.sum((refined - quad) ** 2, axis=1))))
    return Detection(uv_px=uv, status="ok", quality=quality)


def _diagonals(quad: NDArray[np.float64]) -> NDArray[np.float64]:
    """Intersection of the diagonals 0-2 and 1-3 of a quadrilateral."""
    h = np.hstack([quad, np.ones((4, 1))])
    x = np.cross(np.cross(h[0], h[2]), np.cross(h[1], h[3]))
    return x[:2] / x[2]


def _refine_quad(image: NDArray[np.float64], quad: NDArray[np.float64], n_modules: int):
    """Fit the four outer edges of the black square; return (corners (4, 2), quality) or None."""
    lines, covs, rms, contrast = [], [], [], []
    centre = quad.mean(axis=0)
    for k in range(4):
        p0, p1 = quad[k], quad[(k + 1) % 4]
        fit = _fit_edge(image, p0, p1, centre, n_modules)
        if fit is None:
            return None
        line, cov, r, b = fit
        lines.append(line)
        covs.append(cov)
        rms.append(r)
        contrast.append(b)

    def corners_of(params: NDArray[np.float64]) -> NDArray[np.float64]:
        out = np.empty((4, 2))
        for k in range(4):  # corner k is where edge k-1 meets edge k
            (t1, d1), (t2, d2) = params[(k - 1) % 4], params[k]
            A = np.array([[math.cos(t1), math.sin(t1)], [math.cos(t2), math.sin(t2)]])
            out[k] = np.linalg.solve(A, [d1, d2])
        return out

    params = np.array(lines)
    corners = corners_of(params)
    if np.max(np.linalg.norm(corners - quad, axis=1)) > 3.0:  # the fit wandered off
        return None
    # propagate the line covariances to the centre (numerical Jacobian, 8 parameters)
    uv = _diagonals(corners)
    J = np.zeros((2, 8))
    flat = params.ravel()
    for j in range(8):
        dp = flat.copy()
        eps = 1e-6 if j % 2 == 0 else 1e-4
        dp[j] += eps
        J[:, j] = (_diagonals(corners_of(dp.reshape(4, 2))) - uv) / eps
    C = np.zeros((8, 8))
    for k in range(4):
        C[2 * k:2 * k + 2, 2 * k:2 * k + 2] = covs[k]
    cov_uv = J @ C @ J.T
    quality = {"edge_rms": float(np.sqrt(np.mean(np.square(rms)))),
               "contrast": float(np.mean(contrast)),
               "uv_sigma_px": float(math.sqrt(max(np.trace(cov_uv), 0.0) / 2))}
    return corners, quality


def _fit_edge(image: NDArray[np.float64], p0: NDArray[np.float64], p1: NDArray[np.float64],
              centre: NDArray[np.float64], n_modules: int):
    """Fit a blurred step to the pixels around the edge p0-p1 of the marker's black square.

    Returns ``((theta, d), cov of (theta, d), rms residual, contrast)`` for the line
    ``cos(theta) u + sin(theta) v = d`` (normal pointing out of the square), or None.
    """
    h, w = image.shape
    length = float(np.linalg.norm(p1 - p0))
    if length < 6:
        return None
    e = (p1 - p0) / length
    nrm = np.array([e[1], -e[0]])
    if nrm @ (centre - p0) > 0:
        nrm = -nrm
    module = length / n_modules
    band = float(np.clip(0.5 * module, 1.5, 5.0))       # half width across the edge [px]
    margin = min(band + 1.5, 0.3 * length)               # keep clear of the corners [px]
    mid = 0.5 * (p0 + p1)
    theta = math.atan2(nrm[1], nrm[0])
    d = float(nrm @ mid)
    # pixels in the bounding box of the band
    lo = np.floor(np.minimum(p0, p1) - band - 1).astype(int)
    hi = np.ceil(np.maximum(p0, p1) + band + 1).astype(int)
    u0, v0 = max(lo[0], 0), max(lo[1], 0)
    u1, v1 = min(hi[0], w - 1), min(hi[1], h - 1)
    U, V = np.meshgrid(np.arange(u0, u1 + 1, dtype=np.float64), np.arange(v0, v1 + 1, dtype=np.float64))
    P = np.column_stack([U.ravel() - mid[0], V.ravel() - mid[1]])
    I_all = image[v0:v1 + 1, u0:u1 + 1].ravel()
    half = 0.5 * length
    x = None
    for _ in range(2):  # select the band around the current line, fit, reselect, refit
        n = np.array([math.cos(theta), math.sin(theta)])
        t_dir = np.array([-n[1], n[0]])
        dist = P @ n - (d - n @ mid)
        along = P @ t_dir
        sel = (np.abs(dist) <= band) & (np.abs(along) <= half - margin)
        if sel.sum() < 12:
            return None
        Ps, I = P[sel], I_all[sel]
        ts = along[sel] / half
        if x is None:
            inner = I[dist[sel] < -0.5 * band]
            outer = I[dist[sel] > 0.5 * band]
            if inner.size == 0 or outer.size == 0:
                return None
            a0 = float(np.median(inner))
            b0 = float(np.median(outer)) - a0
            if b0 <= 5:  # no dark-to-light step here
                return None
            x = np.array([theta, d - n @ mid, a0, 0.0, b0, 0.0, 0.7])
        else:
            x[0], x[1] = theta, d - n @ mid
        x = _gauss_newton_edge(x, Ps, ts, I)
        if x is None:
            return None
        theta, d = float(x[0]), float(x[1] + np.array([math.cos(x[0]), math.sin(x[0])]) @ mid)
    r, J = _edge_residual(x, Ps, ts, I, jacobian=True)
    dof = max(r.size - x.size, 1)
    sigma2 = float(r @ r) / dof
    try:
        cov = np.linalg.inv(J.T @ J) * sigma2
    except np.linalg.LinAlgError:
        return None
    # (theta, d_mid) -> (theta, d): d = d_mid + n(theta) . mid
    n = np.array([math.cos(theta), math.sin(theta)])
    A = np.array([[1.0, 0.0], [np.array([-n[1], n[0]]) @ mid, 1.0]])
    cov_line = A @ cov[:2, :2] @ A.T
    return (theta, d), cov_line, math.sqrt(sigma2), float(x[4])


def _edge_residual(x: NDArray[np.float64], P: NDArray[np.float64], t: NDArray[np.float64],
                   I: NDArray[np.float64], jacobian: bool = False):
    """Residual ``model - I`` of the step model; x = [theta, d, a0, a1, b0, b1, s].

    The step's profile is the logistic function: like the error function of a Gaussian blur it
    is odd about the edge, which is all the edge's position depends on, and it needs no scipy.
    """
    theta, d, a0, a1, b0, b1, s = x
    c, sn = math.cos(theta), math.sin(theta)
    dist = P[:, 0] * c + P[:, 1] * sn - d
    z = np.clip(dist / s, -50.0, 50.0)
    S = 1.0 / (1.0 + np.exp(-z))
    a = a0 + a1 * t
    b = b0 + b1 * t
    r = a + b * S - I
    if not jacobian:
        return r
    dS = S * (1.0 - S)
    J = np.empty((I.size, 7))
    J[:, 0] = b * dS / s * (-P[:, 0] * sn + P[:, 1] * c)
    J[:, 1] = -b * dS / s
    J[:, 2] = 1.0
    J[:, 3] = t
    J[:, 4] = S
    J[:, 5] = t * S
    J[:, 6] = -b * dS * z / s
    return r, J


def _gauss_newton_edge(x: NDArray[np.float64], P: NDArray[np.float64], t: NDArray[np.float64],
                       I: NDArray[np.float64], iterations: int = 15):
    """Levenberg-Marquardt on the step model; None if it does not converge to a sane edge."""
    lam = 1e-3
    r, J = _edge_residual(x, P, t, I, jacobian=True)
    cost = float(r @ r)
    for _ in range(iterations):
        A = J.T @ J
        g = J.T @ r
        try:
            step = np.linalg.solve(A + lam * np.diag(np.diag(A) + 1e-12), -g)
        except np.linalg.LinAlgError:
            return None
        x_new = x + step
        if x_new[6] <= 0.05:
            x_new[6] = 0.05
        r_new, J_new = _edge_residual(x_new, P, t, I, jacobian=True)
        cost_new = float(r_new @ r_new)
        if cost_new < cost:
            x, r, J, cost = x_new, r_new, J_new, cost_new
            lam *= 0.3
            if np.abs(step[1]) < 1e-5 and np.abs(step[0]) < 1e-7:
                break
        else:
            lam *= 10
    if not (0.05 <= x[6] < 10 and x[4] > 0):
        return None
    return x


# --------------------------------------------------------------------------- dot


def _detect_dot(image: NDArray[np.uint8]) -> Detection:
    """Find one dark, filled, roughly elliptical blob on a light surround (see module doc)."""
    import cv2

    h, w = image.shape
    thresh, dark = cv2.threshold(image, 0, 255, cv2.THRESH_BINARY_INV + cv2.THRESH_OTSU)
    contours, hierarchy = cv2.findContours(dark, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
    if hierarchy is None:
        return _fail("no marker")
    candidates = []
    for contour, (_, _, _, parent) in zip(contours, hierarchy[0]):
        if parent != -1:  # a hole in a dark region
            continue
        cand = _dot_candidate(image, contour.reshape(-1, 2), thresh)
        if cand is not None:
            candidates.append(cand)
    if not candidates:
        return _fail("no marker")
    if len(candidates) > 1:
        return _fail(f"{len(candidates)} candidates")
    cand = candidates[0]
    x0, y0, x1, y1 = cand["bbox"]
    if x0 < BORDER_PX or y0 < BORDER_PX or x1 > w - 1 - BORDER_PX or y1 > h - 1 - BORDER_PX:
        return _fail("cut by the image border")
    return _dot_centre(image, cand)


def _dot_candidate(image: NDArray[np.uint8], pts: NDArray[np.int32], thresh: float):
    """The blob outlined by ``pts`` if it is a plausible dot, else None."""
    import cv2

    h, w = image.shape
    if len(pts) < 8:
        return None
    area = cv2.contourArea(pts)
    if area < 12:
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
            "grown": grown > 0, "ring": ring, "roi": roi, "pad": pad,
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
    # light level: a plane through the ring (uneven lighting); dark level: the blob's core
    A = np.column_stack([np.ones(ring.sum()), U[ring], V[ring]])
    coef, *_ = np.linalg.lstsq(A, roi[ring], rcond=None)
    light = coef[0] + coef[1] * U + coef[2] * V
    core = cv2.erode(cand["mask"], cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))) > 0
    if core.sum() < 3:
        core = cand["mask"] > 0
    ratio = float(np.median(roi[core] / light[core]))  # dark / light under a multiplicative gain
    if not ratio < 0.9:
        return _fail("no marker", **cand["quality"])
    win = cand["grown"]
    wts = (light[win] - roi[win]) / (light[win] * (1.0 - ratio))
    total = wts.sum()
    if total <= 0:
        return _fail("no marker", **cand["quality"])
    uv = np.array([(wts * U[win]).sum() / total + rx0, (wts * V[win]).sum() / total + ry0])
    quality = dict(cand["quality"])
    quality["contrast"] = float(np.median(light[core]) * (1.0 - ratio))
    return Detection(uv_px=uv, status="ok", quality=quality)


__all__ = ["Detection", "detect_marker", "detect_images", "read_image"]
