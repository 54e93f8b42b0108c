"""Sub-pixel detection of the fixed point (an ArUco marker's or a dot's centre) in images.

ArUco
    OpenCV's ``ArucoDetector`` finds and decodes the marker (a fast pass, then fuller ones if
    it is missed: see ``_find_aruco``).  The four outer edges of its black square are then
    fitted together to the pixels of a band around each edge, by Levenberg-Marquardt, with
    the model (``edges._step_residual``)

    .. math:: I(p) = A(p) + B(p) \\, F\\big(n(\\theta_k) \\cdot p - d_k\\big),

    a line :math:`(\\theta_k, d_k)` per edge; the black level ``A`` and the contrast ``B``
    planar across the marker (uneven lighting) and shared by the edges; ``F`` a logistic step
    of scale ``s`` (the blur) integrated over a pixel.  Weak priors on the photometry keep
    tiny, blurred markers well posed (``edges._edge_prior``).  Adjacent lines meet at the corners,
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

Pixel coordinates follow OpenCV: integer coordinates are pixel centres.  The edge fit lives in
``edges``, the dot in ``dot``, the :class:`Detection` both return in ``detection``.
"""

from __future__ import annotations

import logging
import math
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..io.dataset import Marker
from ..errors import InvalidInputError
from ..io.files import read_bytes
from .edges import diagonals, refine_quad
from .dot import detect_dot
from .detection import BORDER_PX, Detection, failed_detection

_log = logging.getLogger(__name__)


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
        return detect_dot(image if marker.polarity == "dark" else 255 - image)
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
        return failed_detection("beyond the lens' monotonic radius", **first.quality)
    q = first.quality
    extent = q.get("side_px", 0.0) if marker.type == "aruco" else 2.0 * q.get("diameter_px", 0.0)
    stretch = float(np.linalg.svd(J[0], compute_uv=False)[0])   # the largest local magnification
    half = int(math.ceil(1.5 * extent * stretch)) + 10           # the quiet zone and a margin
    origin = (int(math.floor(ideal[0, 0])) - half, int(math.floor(ideal[0, 1])) - half)
    window = undistort_image(image, Intrinsics.from_vector(K5).K(), lens, fill=float(np.median(image)),
                             origin=origin, size=(2 * half + 1, 2 * half + 1))
    d = detect_marker(window, marker)
    if not d.ok:
        return failed_detection(f"{d.status} (in the undistorted image)", **d.quality)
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
        return failed_detection(f"unreadable image: {e}")
    if size is not None and (image.shape[1], image.shape[0]) != size:
        return failed_detection(f"wrong image size {image.shape[1]}x{image.shape[0]}, expected {size[0]}x{size[1]}")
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
        return failed_detection("no marker")
    ids = ids.ravel()
    mine = [np.asarray(c, np.float64).reshape(4, 2) for c, i in zip(corners, ids) if i == marker.id]
    if not mine:
        others = ", ".join(str(i) for i in sorted(set(ids.tolist())))
        return failed_detection(f"no marker with id {marker.id} (found id {others})")
    if len(mine) > 1:
        return failed_detection(f"{len(mine)} candidates")
    quad = mine[0]
    h, w = image.shape
    if (quad.min() + 0.5 < BORDER_PX or np.any(quad[:, 0] > w - 0.5 - BORDER_PX)
            or np.any(quad[:, 1] > h - 0.5 - BORDER_PX)):
        return failed_detection("cut by the image border")
    n_modules = _aruco_detector(marker.dictionary, fast=True).getDictionary().markerSize + 2
    fit = refine_quad(image, quad, n_modules)
    if fit is None:  # the edge fit failed: keep OpenCV's corners
        refined, quality = quad, {"edge_fit": 0.0, "edge_rms": math.nan, "contrast": math.nan,
                                  "uv_sigma_px": math.nan}
    else:
        refined, quality = fit
        quality["edge_fit"] = 1.0
    uv = diagonals(refined)
    quality["side_px"] = float(np.mean(np.linalg.norm(refined - np.roll(refined, -1, axis=0), axis=1)))
    quality["corner_residual_px"] = float(np.sqrt(np.mean(np.sum((refined - quad) ** 2, axis=1))))
    return Detection(uv_px=uv, status="ok", quality=quality)


# --------------------------------------------------------------------------- dot


__all__ = ["Detection", "detect_marker", "detect_images", "read_image"]
