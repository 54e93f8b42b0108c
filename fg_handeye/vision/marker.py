"""Sub-pixel detection of the fixed point (an ArUco marker's or a dot's centre) in images.

ArUco
    OpenCV's ``ArucoDetector`` finds and decodes the marker (a fast pass, then fuller ones if
    it is missed: see ``_find_aruco``).  The four outer edges of its black square are then
    fitted together to the pixels of a band around each edge, by Levenberg-Marquardt, with
    the model (``_step_residual``)

    .. math:: I(p) = A(p) + B(p) \\, F\\big(n(\\theta_k) \\cdot p - d_k\\big),

    a line :math:`(\\theta_k, d_k)` per edge; the black level ``A`` and the contrast ``B``
    planar across the marker (uneven lighting) and shared by the edges; ``F`` a logistic step
    of scale ``s`` (the blur) integrated over a pixel.  Weak priors on the photometry keep
    tiny, blurred markers well posed (``_edge_prior``).  Adjacent lines meet at the corners,
    and the fixed point is the intersection of the diagonals, which is exactly the image of
    the square's centre under perspective.  The fit's covariance gives the centre's 1-sigma.
Dot
    Otsu's threshold gives dark blobs (the image is inverted for ``polarity="bright"``); a
    candidate is a convex blob whose outline fits an ellipse and which is ringed by light
    pixels.  Its centre is the centroid of the dot's coverage, ``w = (L - I) / (L - D)``,
    over a window around the blob, with the light and dark levels ``L`` and ``D`` planes
    fitted to a ring around the dot and to its core.  That is the centre of the dot's image (an ellipse), which under perspective is
    *not* the projection of the disc's centre; see ``docs/detection.md`` for the size of
    that bias.

Pixel coordinates follow OpenCV: integer coordinates are pixel centres.
"""

from __future__ import annotations

import logging
import math
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..io.dataset import Marker
from ..errors import InvalidInputError
from ..io.files import read_bytes

_log = logging.getLogger(__name__)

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
    data = read_bytes(path, "image file")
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


def detect_marker(image: NDArray[np.uint8], marker: Marker, *, lens: Any = None,
                  K5: Any = None) -> Detection:
    """Find the fixed point of ``marker`` in an image.

    Parameters
    ----------
    image : array of uint8, shape (h, w) grey or (h, w, 3) BGR
    marker : Marker
        What to look for (the dataset's ``marker`` section).
    lens : camera.Lens, optional
        The camera's (known) lens, with its ``K5 = [fx, fy, skew, cx, cy]``: the marker is
        found in the image, then found again in the window of the undistorted image around it
        (straight edges again: the edge fit assumes them; in the distorted image it is biased
        by up to 0.35 px RMS, docs/lens.md), and its centre projected back through the lens.

    Returns
    -------
    Detection
        ``uv_px`` (observed pixels, through the lens where there is one) with status ``"ok"``,
        or None with the reason.

    Raises
    ------
    InvalidInputError
        ``image`` is not a uint8 image, or ``marker`` is malformed.
    """
    image = _grey(image)
    if lens is not None:
        if K5 is None:
            raise InvalidInputError("K5: needed with a lens ([fx, fy, skew, cx, cy])")
        return _detect_through_lens(image, marker, np.asarray(K5, dtype=np.float64), lens)
    if marker.type == "aruco":
        return _detect_aruco(image, marker)
    if marker.type == "dot":
        if marker.polarity not in ("dark", "bright"):
            raise InvalidInputError(f"marker.polarity: expected dark or bright, got {marker.polarity!r}")
        return _detect_dot(image if marker.polarity == "dark" else 255 - image)
    raise InvalidInputError(f"marker.type: expected aruco or dot, got {marker.type!r}")


def _detect_through_lens(image: NDArray[np.uint8], marker: Marker, K5: NDArray[np.float64],
                         lens: Any) -> Detection:
    """:func:`detect_marker` through a known lens (see there)."""
    from ..core.camera import Intrinsics, project, undistort_pixels
    from .render_marker import undistort_image

    first = detect_marker(image, marker)   # where it is: near enough, straight edges or not
    if not first.ok:
        return first
    ideal, J = undistort_pixels(first.uv_px[None], K5, lens)
    if not np.isfinite(ideal).all():
        return _fail("beyond the lens' monotonic radius", **first.quality)
    q = first.quality
    extent = q.get("side_px", 0.0) if marker.type == "aruco" else 2.0 * q.get("diameter_px", 0.0)
    stretch = float(np.linalg.svd(J[0], compute_uv=False)[0])   # the largest local magnification
    half = int(math.ceil(1.5 * extent * stretch)) + 10           # the quiet zone and a margin
    origin = (int(math.floor(ideal[0, 0])) - half, int(math.floor(ideal[0, 1])) - half)
    window = undistort_image(image, Intrinsics.from_vector(K5).K(), lens, fill=float(np.median(image)),
                             origin=origin, size=(2 * half + 1, 2 * half + 1))
    d = detect_marker(window, marker)
    if not d.ok:
        return _fail(f"{d.status} (in the undistorted image)", **d.quality)
    fx, fy, s, cx, cy = K5
    u, v = d.uv_px + origin                                        # the ideal pixel
    y = (v - cy) / fy
    uv = project([[(u - cx - s * y) / fx, y, 1.0]], K5, lens)[0]
    quality = dict(d.quality)
    if "uv_sigma_px" in quality:                                   # measured in the ideal window
        quality["uv_sigma_px"] = float(quality["uv_sigma_px"] / math.sqrt(abs(np.linalg.det(J[0]))))
    return Detection(uv_px=uv, status="ok", quality=quality)


def detect_images(paths: list, marker: Marker, image_size: tuple[int, int] | None = None,
                  workers: int = 2, progress: bool = False, *, lens: Any = None,
                  K5: Any = None) -> list[Detection]:
    """Detect the marker in many image files, on ``workers`` processes, in order.

    Parameters
    ----------
    paths : list of str or os.PathLike
    marker : Marker
    image_size : (int, int), optional
        The expected ``(width, height)``; an image of another size gets status
        ``"wrong image size WxH, expected W0xH0"``.
    workers : int
        Worker processes; 1 (or 0) detects in this process.  The workers are started by a
        fork server (POSIX) or spawned, never bare-forked from this process (a fork after
        OpenCV's thread pool has run deadlocks), so, as with any such pool, a script must
        call this under ``if __name__ == "__main__":``.  Should the workers die, the rest is
        detected in this process, with a logged warning.
    progress : bool
        Show a progress line on stderr.
    lens, K5 : camera.Lens and (5,), optional
        A known lens: as in :func:`detect_marker`.

    Returns
    -------
    list of Detection
        One per path, in order.  A problem with one image (missing, unreadable, empty, not an
        image, wrong size) is that image's Detection with ``uv_px`` None and a status naming
        it (``"unreadable image: <path>: ..."``), never an exception.
    """
    paths = [str(p) for p in paths]
    size = None if image_size is None else (int(image_size[0]), int(image_size[1]))
    if lens is not None and K5 is None:
        raise InvalidInputError("K5: needed with a lens ([fx, fy, skew, cx, cy])")
    camera = None if lens is None else (np.asarray(K5, dtype=np.float64), lens)
    n = len(paths)
    bar = _Progress(n) if progress else None
    # chunks amortise the inter-process traffic; several per worker balance the load
    chunk = max(1, min(8, n // (4 * max(workers, 1))))
    chunks = [paths[i:i + chunk] for i in range(0, n, chunk)]
    results: list[list[Detection] | None] = [None] * len(chunks)
    if workers > 1 and len(chunks) > 1:
        import concurrent.futures as cf
        from concurrent.futures.process import BrokenProcessPool

        try:
            with cf.ProcessPoolExecutor(max_workers=min(workers, len(chunks)), mp_context=_mp_context(),
                                        initializer=_worker_init) as pool:
                futures = {pool.submit(_detect_chunk, c, marker, size, None, camera): k
                           for k, c in enumerate(chunks)}
                for fut in cf.as_completed(futures):
                    k = futures[fut]
                    results[k] = fut.result()
                    if bar:
                        bar.step(len(chunks[k]))
        except BrokenProcessPool as e:
            # a worker died: typically a script that calls this at import time, without
            # ``if __name__ == "__main__":``, which a fork-server worker re-runs
            _log.warning("detection workers failed (%s); detecting the remaining %d images in "
                         "this process. A script that calls detect_images must do so under "
                         "'if __name__ == \"__main__\":'", e,
                         sum(len(c) for c, r in zip(chunks, results) if r is None))
    for k, c in enumerate(chunks):
        if results[k] is None:
            results[k] = _detect_chunk(c, marker, size, bar, camera)
    if bar:
        bar.close()
    return [d for r in results for d in r]  # type: ignore[union-attr]


def _mp_context():
    """The start method of the workers: never a bare fork.

    Forking a process whose OpenCV thread pool has run deadlocks the children (the pool's
    locks are copied held), so the workers come from a fork server that has imported cv2
    but run nothing (where there is one, i.e. POSIX), else they are spawned.
    """
    import multiprocessing as mp

    if "forkserver" in mp.get_all_start_methods():
        ctx = mp.get_context("forkserver")
        ctx.set_forkserver_preload(["cv2", "numpy", "fg_handeye.vision.marker"])
        return ctx
    return mp.get_context("spawn")


def _worker_init() -> None:
    import cv2

    cv2.setNumThreads(1)  # one process per core already


def _detect_chunk(paths: list[str], marker: Marker, size: tuple[int, int] | None,
                  bar: _Progress | None = None, camera: tuple | None = None) -> list[Detection]:
    out = []
    for p in paths:
        out.append(_detect_file(p, marker, size, camera))
        if bar:
            bar.step(1)
    return out


def _detect_file(path: str, marker: Marker, size: tuple[int, int] | None,
                 camera: tuple | None = None) -> Detection:
    try:
        image = read_image(path)
    except InvalidInputError as e:
        return _fail(f"unreadable image: {e}")
    if size is not None and (image.shape[1], image.shape[0]) != size:
        return _fail(f"wrong image size {image.shape[1]}x{image.shape[0]}, expected {size[0]}x{size[1]}")
    if camera is not None:
        return detect_marker(image, marker, K5=camera[0], lens=camera[1])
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

_DETECTORS: dict[tuple[str, bool], Any] = {}
_PAD_PX = 8  # white frame of the fallback pass [px]


def _aruco_detector(dictionary: str, fast: bool):
    """OpenCV's detector, cached per process.

    ``fast`` thresholds the image with one adaptive window (13 px) instead of OpenCV's three
    (3, 13, 23 px), which takes about half the time and finds the markers of clean images;
    the full detector is the fallback when it finds nothing.
    """
    import cv2

    key = (dictionary, fast)
    if key not in _DETECTORS:
        if not isinstance(dictionary, str) or not dictionary.startswith("DICT_") \
                or not hasattr(cv2.aruco, dictionary):
            raise InvalidInputError(f"marker.dictionary: not an OpenCV ArUco dictionary: {dictionary!r}")
        params = cv2.aruco.DetectorParameters()
        # the initial corners of the edge fit (which needs them within about a pixel)
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        params.cornerRefinementWinSize = 3
        params.minDistanceToBorder = 0  # we judge the border ourselves, to say "cut"
        params.minMarkerPerimeterRate = 0.01  # 4 x 20 px in a 1280 px image is 0.06
        if fast:
            params.adaptiveThreshWinSizeMin = params.adaptiveThreshWinSizeMax = 13
        _DETECTORS[key] = cv2.aruco.ArucoDetector(
            cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary)), params)
    return _DETECTORS[key]


def _find_aruco(image: NDArray[np.uint8], marker: Marker) -> tuple[list[NDArray[np.float64]], Any]:
    """OpenCV's markers (corners (1, 4, 2) in this image's pixels, ids) by up to three passes.

    1. the fast detector;
    2. if it misses ``marker.id``: the full detector on the image framed in white, so that a
       marker that runs off the image still has a closed outline and is reported as cut
       rather than missing;
    3. if that misses it too: the full detector on the framed image enlarged twice, which
       decodes small (about 20 px), blurred, tilted markers that the others miss.
    """
    import cv2

    corners, ids, _ = _aruco_detector(marker.dictionary, fast=True).detectMarkers(image)
    if ids is not None and marker.id in ids:
        return list(corners), ids
    detector = _aruco_detector(marker.dictionary, fast=False)
    pad = _PAD_PX
    framed = cv2.copyMakeBorder(image, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=255)
    corners, ids, _ = detector.detectMarkers(framed)
    if ids is not None and marker.id in ids:
        return [np.asarray(c, np.float64) - pad for c in corners], ids
    big = cv2.resize(framed, None, fx=2, fy=2, interpolation=cv2.INTER_LINEAR)
    corners_big, ids_big, _ = detector.detectMarkers(big)
    if ids_big is not None and marker.id in ids_big:
        # OpenCV's resize maps pixel x of the enlarged image to (x + 0.5) / 2 - 0.5
        return [(np.asarray(c, np.float64) + 0.5) / 2 - 0.5 - pad for c in corners_big], ids_big
    return [np.asarray(c, np.float64) - pad for c in corners], ids


def _detect_aruco(image: NDArray[np.uint8], marker: Marker) -> Detection:
    if isinstance(marker.id, bool) or not isinstance(marker.id, int) or marker.id < 0:
        raise InvalidInputError(f"marker.id: expected a non-negative integer, got {marker.id!r}")
    corners, ids = _find_aruco(image, marker)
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
    n_modules = _aruco_detector(marker.dictionary, fast=True).getDictionary().markerSize + 2
    fit = _refine_quad(image, quad, n_modules)
    if fit is None:  # the edge fit failed: keep OpenCV's corners
        refined, quality = quad, {"edge_fit": 0.0, "edge_rms": math.nan, "contrast": math.nan,
                                  "uv_sigma_px": math.nan}
    else:
        refined, quality = fit
        quality["edge_fit"] = 1.0
    uv = _diagonals(refined)
    quality["side_px"] = float(np.mean(np.linalg.norm(refined - np.roll(refined, -1, axis=0), axis=1)))
    quality["corner_residual_px"] = float(np.sqrt(np.mean(np.sum((refined - quad) ** 2, axis=1))))
    return Detection(uv_px=uv, status="ok", quality=quality)


def _diagonals(quad: NDArray[np.float64]) -> NDArray[np.float64]:
    """Intersection of the diagonals 0-2 and 1-3 of a quadrilateral."""
    (x0, y0), (x1, y1), (x2, y2), (x3, y3) = quad
    ax, ay, bx, by = x2 - x0, y2 - y0, x3 - x1, y3 - y1
    s = ((x1 - x0) * by - (y1 - y0) * bx) / (ax * by - ay * bx)
    return np.array([x0 + s * ax, y0 + s * ay])


def _corners(lines: NDArray[np.float64]) -> NDArray[np.float64]:
    """Corner k of the quadrilateral whose edge k is the line cos(t) u + sin(t) v = d, lines[k] = (t, d)."""
    out = np.empty((4, 2))
    for k in range(4):  # corner k is where edge k-1 meets edge k
        (t1, d1), (t2, d2) = lines[k - 1], lines[k]
        c1, s1, c2, s2 = math.cos(t1), math.sin(t1), math.cos(t2), math.sin(t2)
        det = c1 * s2 - s1 * c2
        out[k] = ((d1 * s2 - s1 * d2) / det, (c1 * d2 - d1 * c2) / det)
    return out


class _EdgeBand:
    """The pixels near one edge of the marker's black square, in coordinates about its middle."""

    def __init__(self, image: NDArray[np.uint8], quad: NDArray[np.float64], k: int,
                 n_modules: int) -> None:
        import cv2

        h, w = image.shape
        p0, p1 = quad[k], quad[(k + 1) % 4]
        self.length = float(np.linalg.norm(p1 - p0))
        e = (p1 - p0) / self.length
        nrm = np.array([e[1], -e[0]])
        if nrm @ (quad.mean(axis=0) - p0) > 0:  # the normal points out of the square, towards the light
            nrm = -nrm
        # a module's width across the edge (at its narrower end: perspective): the distance
        # to the opposite edge over the modules across
        across = -(quad[[(k + 2) % 4, (k + 3) % 4]] - p0) @ nrm
        module = float(across.min()) / n_modules
        # half width of the band of pixels fitted: half a module keeps the neighbouring edges
        # (the inner bits, the quiet zone's outer edge) out of it
        self.band = float(np.clip(0.5 * module, 1.0, 5.0))
        self.margin = min(self.band + 1.5, 0.3 * self.length)  # clear of the corners [px]
        self.half = 0.5 * self.length
        self.mid = 0.5 * (p0 + p1)
        self.theta = math.atan2(nrm[1], nrm[0])
        self.dm = 0.0  # the line is n(theta) . (p - mid) = dm
        # the pixels that any band can reach: within the coarse band of the line, once it
        # has moved as far as it may (a rotated rectangle, rasterised by OpenCV)
        reach = WIDE_BAND_PX + MAX_SHIFT_PX
        t_dir = np.array([-nrm[1], nrm[0]])
        rect = np.array([self.mid + a * self.half * t_dir + b * reach * nrm
                         for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1))])
        u0, v0 = np.maximum(np.floor(rect.min(axis=0)).astype(int), 0)
        u1, v1 = np.minimum(np.ceil(rect.max(axis=0)).astype(int), [w - 1, h - 1])
        mask = np.zeros((max(v1 - v0 + 1, 0), max(u1 - u0 + 1, 0)), np.uint8)
        if mask.size:
            cv2.fillConvexPoly(mask, np.round((rect - [u0, v0]) * 16).astype(np.int32), 1, shift=4)
        vs, us = np.nonzero(mask)
        self.P = np.column_stack([us + (u0 - self.mid[0]), vs + (v0 - self.mid[1])])
        self.I = image[vs + v0, us + u0].astype(np.float64)
        # coordinates about the square's centre, in units of its size, for the lighting model
        centre = quad.mean(axis=0)
        self.Q = (self.P + self.mid - centre) / max(float(np.ptp(quad, axis=0).max()), 1.0)

    def select(self, band: float, max_pixels: int) -> tuple[NDArray[np.float64], NDArray[np.float64],
                                                           NDArray[np.float64]]:
        """(P, Q, I) of the pixels within ``band`` px of the current line.

        At most about ``max_pixels``: a long edge keeps whole cross-sections, the pixels
        of every k-th 1 px slice along it (thinning in raster order would keep pixels at
        the same places across the edge, row after row, and bias its position).
        """
        c, s = math.cos(self.theta), math.sin(self.theta)
        dist = self.P[:, 0] * c + self.P[:, 1] * s - self.dm
        along = self.P[:, 1] * c - self.P[:, 0] * s
        sel = (np.abs(dist) <= band) & (np.abs(along) <= self.half - self.margin)
        n = int(sel.sum())
        if n > max_pixels:
            k = -(-n // max_pixels)
            sel &= np.floor(along).astype(np.int64) % k == 0
        return self.P[sel], self.Q[sel], self.I[sel]

    def line(self, theta: float, dm: float) -> tuple[float, float, NDArray[np.float64]]:
        """(theta, d) of ``cos(theta) u + sin(theta) v = d`` and the Jacobian of (theta, d) wrt (theta, dm)."""
        c, s = math.cos(theta), math.sin(theta)
        A = np.array([[1.0, 0.0], [-s * self.mid[0] + c * self.mid[1], 1.0]])
        return theta, dm + c * self.mid[0] + s * self.mid[1], A


def _refine_quad(image: NDArray[np.uint8], quad: NDArray[np.float64], n_modules: int):
    """Fit the four outer edges of the black square; return (corners (4, 2), quality) or None.

    One Levenberg-Marquardt problem: a line per edge, and shared photometry (the black and
    white levels, planar across the image to follow uneven lighting, and the blur), which
    keeps a thin, foreshortened edge well determined.  Each edge's band of pixels is selected
    around its current line, and reselected after a fit that moved the line.
    """
    if min(np.linalg.norm(quad - np.roll(quad, -1, axis=0), axis=1)) < 6:
        return None
    edges = [_EdgeBand(image, quad, k, n_modules) for k in range(4)]
    x = None
    for it in range(4):  # until no band moves by more than 0.25 px
        # a first, coarse fit on wider bands brings OpenCV's corners (up to ~3 px off for
        # small blurred markers) close enough for the narrow bands
        parts = [e.select(max(e.band, WIDE_BAND_PX), COARSE_EDGE_PIXELS) if it == 0
                 else e.select(e.band, MAX_EDGE_PIXELS) for e in edges]
        if any(p[2].size < 8 for p in parts):
            return None
        P, Q, I = (np.concatenate([p[j] for p in parts]) for j in range(3))
        idx = np.repeat(np.arange(4), [p[2].size for p in parts])
        if x is None:
            dark, light = np.percentile(I, [10, 90])
            if light - dark <= 5:
                return None  # no dark-to-light step here
            x = np.zeros(_N_STEP)
            x[:8] = [v for e in edges for v in (e.theta, e.dm)]
            x[8], x[11], x[14] = dark, light - dark, 0.3
            prior = _edge_prior(x, float(np.ptp(quad, axis=0).max()) / max(image.shape))
        fit = _fit_steps(x, P, Q, I, idx, np.array([e.half for e in edges]), prior,
                         iterations=3 if it == 0 else 12)  # the coarse fit need not converge
        if fit is None:
            return None
        x, r, J = fit
        moved = max(abs(x[2 * k + 1] - e.dm) + abs(x[2 * k] - e.theta) * e.half for k, e in enumerate(edges))
        for k, e in enumerate(edges):
            e.theta, e.dm = float(x[2 * k]), float(x[2 * k + 1])
        if moved > MAX_SHIFT_PX:  # the fit wandered off
            return None
        if moved < 0.25 and it > 0:
            break
    sigma2 = float(r @ r) / max(r.size - _N_STEP, 1)
    try:
        cov = np.linalg.inv(J.T @ J + prior[1])[:8, :8] * sigma2  # of the lines' (theta, dm)
    except np.linalg.LinAlgError:
        return None
    lines = np.empty((4, 2))
    A = np.zeros((8, 8))  # d (theta, d) / d (theta, dm), edge by edge
    for k, e in enumerate(edges):
        theta, d, A[2 * k:2 * k + 2, 2 * k:2 * k + 2] = e.line(x[2 * k], x[2 * k + 1])
        lines[k] = theta, d
    corners = _corners(lines)
    if np.max(np.linalg.norm(corners - quad, axis=1)) > MAX_SHIFT_PX:  # the fit wandered off
        return None
    # propagate the lines' covariance to the centre (numerical Jacobian, 8 parameters)
    uv = _diagonals(corners)
    Juv = np.zeros((2, 8))
    for j in range(8):
        dp = lines.copy()
        eps = 1e-6 if j % 2 == 0 else 1e-4
        dp[j // 2, j % 2] += eps
        Juv[:, j] = (_diagonals(_corners(dp)) - uv) / eps
    cov_uv = Juv @ A @ cov @ A.T @ Juv.T
    quality = {"edge_rms": math.sqrt(sigma2), "contrast": float(x[11]),
               "uv_sigma_px": float(math.sqrt(max(np.trace(cov_uv), 0.0) / 2))}
    return corners, quality


WIDE_BAND_PX = 3.0  # half width of the bands of the first, coarse edge fit [px]
# Pixels fitted per edge and pass, at most.  An edge's place is known to about
# noise / (contrast sqrt(n)) px; with n = 200, noise 3 and contrast 200 that is ~0.001 px,
# far below the other errors, while the fit's time grows with n.
MAX_EDGE_PIXELS = 200
COARSE_EDGE_PIXELS = 80  # the same for the coarse fit, which only has to come within a band
MAX_SHIFT_PX = 5.0  # farther than this from OpenCV's corners, the edge fit is deemed lost [px]
S_MIN = 0.02  # least blur scale of the edge model [px]; 0 would divide by zero
_N_STEP = 15  # [theta_k, dm_k] for 4 edges, then a0, a_u, a_v, b0, b_u, b_v, s
LIGHTING_VARIATION = 0.3  # relative change of the contrast across the image, 1 sigma
BLUR_PRIOR = (0.5, 0.5)  # the edge's logistic scale s [px]: mean, sigma (s = 0.55 for a 1 px Gaussian)
_RESIDUAL_GREY = 5.0  # a typical residual [grey levels]: the unit of the priors' weights


def _edge_prior(x0: NDArray[np.float64], share: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Mean and information of a weak prior on the edge model's parameters.

    The data of a large marker swamp it.  It matters for a tiny, blurred one, whose edges are
    a few dozen pixels of nearly linear ramp (the bands are half a module wide): there the
    fit could trade the edges' places for a change of the grey levels, the blur or a lighting
    gradient.  The prior holds
      - the lighting slopes a_u, a_v, b_u, b_v [grey levels per marker size] at 0 +- a
        ``LIGHTING_VARIATION`` change of the contrast across the image, scaled to the
        marker's ``share`` of the image (lighting varies smoothly across a scene, so over a
        small marker it is nearly flat);
      - the levels a0, b0 at their initial estimates (``x0``) +- half the contrast;
      - the blur s at ``BLUR_PRIOR``.
    """
    contrast = float(x0[11])
    sigma = np.full(_N_STEP, np.inf)
    sigma[[9, 10, 12, 13]] = max(LIGHTING_VARIATION * contrast * share, 0.5)
    sigma[[8, 11]] = 0.5 * contrast
    sigma[14] = BLUR_PRIOR[1]
    mu = x0.copy()
    mu[[9, 10, 12, 13]] = 0.0
    mu[14] = BLUR_PRIOR[0]
    return mu, np.diag((_RESIDUAL_GREY / sigma) ** 2)


def _step_residual(x: NDArray[np.float64], P: NDArray[np.float64], Q: NDArray[np.float64],
                   I: NDArray[np.float64], idx: NDArray[np.intp]):
    """Residual ``model - I`` of the edge model and its Jacobian, (n,) and (n, 15).

    Pixel j belongs to edge ``k = idx[j]``; ``P[j]`` is its position about the edge's middle,
    ``Q[j]`` about the square's centre in units of its size.  The model is

    .. math:: I = A(Q) + B(Q) \\, F\\big(n(\\theta_k) \\cdot P - d_k\\big), \\quad
              A = a_0 + a_u Q_u + a_v Q_v, \\quad B = b_0 + b_u Q_u + b_v Q_v,

    with the profile across the edge ``F`` a logistic step of scale ``s`` (the blur) averaged
    over a pixel, taken as a 1 px box along the normal (a square pixel projects onto any
    direction with the box's variance, 1/12 px^2):

    .. math:: F(\\delta) = \\int_{-1/2}^{1/2} \\sigma\\Big(\\frac{\\delta + x}{s}\\Big) dx
              = s \\big(\\operatorname{sp}(z_+) - \\operatorname{sp}(z_-)\\big),
              \\quad z_\\pm = (\\delta \\pm 1/2) / s,

    with the softplus ``sp(z) = log(1 + e^z)``.  For ``s -> 0`` it is the exact ramp of a sharp
    edge, whose position a bare step could not pin down between two pixel centres.  Like the
    error function of a Gaussian blur, F is odd about the edge, which is all the edge's
    position depends on.
    """
    cos4, sin4 = np.cos(x[0:8:2]), np.sin(x[0:8:2])
    c, sn, dm = cos4[idx], sin4[idx], x[1:8:2][idx]
    a0, au, av, b0, bu, bv, s = x[8:]
    delta = P[:, 0] * c + P[:, 1] * sn - dm
    zp = (delta + 0.5) / s
    zm = (delta - 0.5) / s
    sp_p, sg_p = _softplus_sigmoid(zp)
    sp_m, sg_m = _softplus_sigmoid(zm)
    F = s * (sp_p - sp_m)
    B = b0 + bu * Q[:, 0] + bv * Q[:, 1]
    r = a0 + au * Q[:, 0] + av * Q[:, 1] + B * F - I
    g = B * (sg_p - sg_m)  # d model / d delta
    J = np.zeros((I.size, _N_STEP))
    rows = np.arange(I.size)
    J[rows, 2 * idx] = g * (P[:, 1] * c - P[:, 0] * sn)
    J[rows, 2 * idx + 1] = -g
    J[:, 8] = 1.0
    J[:, 9] = Q[:, 0]
    J[:, 10] = Q[:, 1]
    J[:, 11] = F
    J[:, 12] = Q[:, 0] * F
    J[:, 13] = Q[:, 1] * F
    J[:, 14] = B * (sp_p - sp_m - zp * sg_p + zm * sg_m)
    return r, J


def _softplus_sigmoid(z: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``log(1 + e^z)`` and ``1 / (1 + e^-z)``, stable for any z, from one exponential."""
    e = np.exp(-np.abs(z))
    inv = 1.0 / (1.0 + e)
    return np.maximum(z, 0.0) + np.log1p(e), np.where(z >= 0, inv, e * inv)


def _fit_steps(x: NDArray[np.float64], P: NDArray[np.float64], Q: NDArray[np.float64],
               I: NDArray[np.float64], idx: NDArray[np.intp], half: NDArray[np.float64],
               prior: tuple[NDArray[np.float64], NDArray[np.float64]], iterations: int = 12):
    """Levenberg-Marquardt on the edge model; ``half[k]`` is half the length of edge k [px].

    ``prior = (mean, information)``, (15,) and (15, 15), of a Gaussian prior on x.
    Returns (x, residual, Jacobian), or None if it fails.
    """
    mu, info = prior
    lam = 1e-3
    r, J = _step_residual(x, P, Q, I, idx)
    cost = float(r @ r) + float((x - mu) @ info @ (x - mu))
    for _ in range(iterations):
        A = J.T @ J + info
        g = J.T @ r + info @ (x - mu)
        try:
            step = np.linalg.solve(A + lam * np.diag(np.diag(A) + 1e-12), -g)
        except np.linalg.LinAlgError:
            return None
        x_new = x + step
        x_new[14] = max(x_new[14], S_MIN)
        r_new, J_new = _step_residual(x_new, P, Q, I, idx)
        cost_new = float(r_new @ r_new) + float((x_new - mu) @ info @ (x_new - mu))
        if cost_new < cost:
            x, r, J, cost = x_new, r_new, J_new, cost_new
            lam *= 0.1
            # every line moved by well below 0.01 px anywhere along its edge
            if np.max(np.abs(step[1:8:2]) + np.abs(step[0:8:2]) * half) < 1e-3:
                break
        else:
            lam *= 10
            if lam > 1e8:
                break
    if not (x[14] < 10 and x[11] > 0):
        return None
    return x, r, J


# --------------------------------------------------------------------------- dot


def _detect_dot(image: NDArray[np.uint8]) -> Detection:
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
        return _fail("no marker")
    if len(candidates) > 1:
        return _fail(f"{len(candidates)} candidates")
    cand = candidates[0]
    x0, y0, x1, y1 = cand["bbox"]
    if x0 < BORDER_PX or y0 < BORDER_PX or x1 > w - 1 - BORDER_PX or y1 > h - 1 - BORDER_PX:
        return _fail("cut by the image border")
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
        return _fail("no marker", **cand["quality"])
    win = cand["grown"]
    wts = (light[win] - roi[win]) / np.maximum(light[win] - dark[win], 0.5 * contrast)
    total = wts.sum()
    if total <= 0:
        return _fail("no marker", **cand["quality"])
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


__all__ = ["Detection", "detect_marker", "detect_images", "read_image"]
