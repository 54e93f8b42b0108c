"""Perspective-correct synthetic images of a planar marker (OpenCV conventions).

The marker lies in the z = 0 plane of its own frame, centred at the origin, which is the
fixed point.  Like OpenCV's ArUco module, the marker frame has x to the right and y up in
the printed image and z out of the print, towards a camera that sees it: a camera sees the
marker's *front* when its centre has z > 0 in the marker frame.  For a marker facing the
camera squarely, ``camera_R_marker = diag(1, -1, -1)``.

Through a lens (``camera.py``), the image is a remap of an ideal (pinhole) render: the ideal
render covers a larger canvas (so that barrel distortion has content at the corners), and
every output pixel samples it, with bilinear interpolation, at its ideal pixel
``undistort_pixels(uv)``; lighting, blur and noise then apply to the output image.  Pixels
with no ideal pixel (beyond the lens' monotonic radius) show the background.

Rendering inverse-maps ``supersample**2`` jittered sample points per output pixel through
the plane-to-image homography

.. math:: H = K \\, [r_1 \\; r_2 \\; t], \\qquad \\lambda \\, [u, v, 1]^T = H \\, [X, Y, 1]^T

to the marker plane, looks up the (binary) marker pattern there exactly, and averages the
samples of each pixel (box-filter anti-aliasing).  Pixel coordinates follow OpenCV: integer
coordinates are pixel centres, pixel (u, v) covers [u - 0.5, u + 0.5] x [v - 0.5, v + 0.5].
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ..core.camera import Intrinsics, Lens, project, undistort_pixels
from ..io.dataset import Marker
from ..errors import InvalidInputError

# Grey levels of the rendered scene; they keep clear of 0 and 255 so that noise and
# uneven lighting are not clipped.
BLACK = 20.0
WHITE = 235.0
BACKGROUND = 128.0

_JITTER_SEED = 20240601  # seed of the sample positions within the pixels (any fixed number)
QUIET_ZONE_MODULES = 1  # white margin around an ArUco marker, in modules (bits)
DOT_SQUARE_RATIO = 2.0  # side of the contrasting square around a dot / the dot's diameter
#: the ideal canvas of a lens render reaches at most this many image sizes beyond the image on
#: each side (a wide lens maps its border to ideal pixels far out; beyond it: background)
MAX_CANVAS_OVERHANG = 1.0


@dataclass(frozen=True, kw_only=True)
class LensMap:
    """Where each output pixel of a lens render samples the ideal (pinhole) render.

    ``x``, ``y`` (height, width): the ideal pixel of every output pixel, in the coordinates of
    the ideal canvas (NaN: none); the canvas pixel (0, 0) is the ideal pixel ``origin``, and it
    is ``canvas_size = (width, height)`` large.  Build it once per camera with
    :func:`make_lens_map` and pass it to every :func:`render_marker` of that camera.
    """

    K5: NDArray[np.float64]
    lens: Lens
    image_size: tuple[int, int]
    x: NDArray[np.float64]
    y: NDArray[np.float64]
    origin: tuple[int, int]
    canvas_size: tuple[int, int]

    def sample(self, canvas: NDArray[np.float64], fill: float = BACKGROUND) -> NDArray[np.float64]:
        """The output image: ``canvas`` sampled bilinearly (float64 weights) at the map."""
        return _bilinear(canvas, self.x, self.y, fill)


def _bilinear(image: NDArray[np.float64], x: NDArray[np.float64], y: NDArray[np.float64],
              fill: float) -> NDArray[np.float64]:
    """``image`` sampled at the pixel coordinates ``(x, y)`` (any shape), bilinearly with float64
    weights (cv2.remap quantises them to 1/32 px); ``fill`` where NaN or off the image."""
    ok = np.isfinite(x) & np.isfinite(y)
    x = np.where(ok, x, 0.0)
    y = np.where(ok, y, 0.0)
    x0 = np.floor(x).astype(np.intp)
    y0 = np.floor(y).astype(np.intp)
    wx, wy = x - x0, y - y0
    h, w = image.shape
    ok &= (x0 >= 0) & (y0 >= 0) & (x0 + 1 < w) & (y0 + 1 < h)
    x0, y0 = np.where(ok, x0, 0), np.where(ok, y0, 0)
    x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
    out = ((1 - wy) * ((1 - wx) * image[y0, x0] + wx * image[y0, x1])
           + wy * ((1 - wx) * image[y1, x0] + wx * image[y1, x1]))
    return np.where(ok, out, fill)


def undistort_image(image: NDArray[np.uint8], K: NDArray[np.float64], lens: Lens,
                    fill: float = BACKGROUND, origin: tuple[int, int] = (0, 0),
                    size: tuple[int, int] | None = None) -> NDArray[np.uint8]:
    """The ideal (pinhole, same ``K``) image of an image taken through ``lens``.

    Every ideal pixel samples ``image`` bilinearly at its distorted pixel ``project(...)``;
    ideal pixels beyond the lens' monotonic radius, or whose distorted pixel is off the image,
    get ``fill``.  A marker detected in it lies at the ideal pixel of its centre (straight
    edges again: vision/marker.py's edge fit assumes them); ``project`` it through the lens for the
    observed pixel.

    Parameters
    ----------
    origin, size : (int, int)
        The ideal pixel of the output's pixel (0, 0), and the output's (width, height)
        (default: the image's).  Barrel distortion shows more than the ideal image of the same
        size: for the whole field of view pass ``origin=m.origin, size=m.canvas_size`` of
        ``m = make_lens_map(K, lens, image_size)``, and add ``origin`` to a detected pixel.
    """
    K = _intrinsics(K)
    img = np.asarray(image)
    if img.ndim != 2:
        raise InvalidInputError(f"image: expected a grey (height, width) image, got shape {img.shape}")
    width, height = (img.shape[1], img.shape[0]) if size is None else _size(size)
    K5 = Intrinsics.from_K(K).vector()
    V, U = np.mgrid[0:height, 0:width]
    y = (V.ravel() + origin[1] - K5[4]) / K5[1]
    x = (U.ravel() + origin[0] - K5[3] - K5[2] * y) / K5[0]
    uv = project(np.c_[x, y, np.ones_like(x)], K5, lens)
    uv[np.hypot(x, y) >= lens.monotonic_radius()] = np.nan
    out = _bilinear(img.astype(np.float64), uv[:, 0].reshape(height, width), uv[:, 1].reshape(height, width), fill)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def make_lens_map(K: NDArray[np.float64], lens: Lens, image_size: tuple[int, int]) -> LensMap:
    """The :class:`LensMap` of a camera: ``undistort_pixels`` of every output pixel centre.

    The canvas is the bounding box of the ideal pixels (with a 2-pixel border), at most
    :data:`MAX_CANVAS_OVERHANG` image sizes beyond the image on each side."""
    K = _intrinsics(K)
    width, height = _size(image_size)
    K5 = Intrinsics.from_K(K).vector()
    V, U = np.mgrid[0:height, 0:width]
    ideal, _ = undistort_pixels(np.c_[U.ravel(), V.ravel()].astype(np.float64), K5, lens)
    lo = np.array([-MAX_CANVAS_OVERHANG * width, -MAX_CANVAS_OVERHANG * height])
    hi = np.array([(1 + MAX_CANVAS_OVERHANG) * width, (1 + MAX_CANVAS_OVERHANG) * height])
    inside = np.isfinite(ideal).all(axis=1) & (ideal >= lo).all(axis=1) & (ideal <= hi).all(axis=1)
    ideal[~inside] = np.nan
    if not inside.any():
        raise InvalidInputError("lens: no pixel of the image is an image of the lens")
    ox, oy = (int(v) - 2 for v in np.floor(np.nanmin(ideal, axis=0)))
    ex, ey = (int(v) + 3 for v in np.ceil(np.nanmax(ideal, axis=0)))
    return LensMap(K5=K5, lens=lens, image_size=(width, height),
                   x=(ideal[:, 0] - ox).reshape(height, width), y=(ideal[:, 1] - oy).reshape(height, width),
                   origin=(ox, oy), canvas_size=(ex - ox, ey - oy))


def marker_extent(marker: Marker, marker_size_m: float) -> float:
    """Half side [m] of the square that the rendered marker covers (quiet zone included).

    Outside it the image shows the uniform background.
    """
    if marker.type == "aruco":
        n = _aruco_modules(marker)
        return 0.5 * marker_size_m * (n + 2 * QUIET_ZONE_MODULES) / n
    return 0.5 * marker_size_m * DOT_SQUARE_RATIO


def render_marker(*, camera_T_marker: NDArray[np.float64], K: NDArray[np.float64],
                  image_size: tuple[int, int], marker: Marker, marker_size_m: float,
                  blur_sigma_px: float = 0.0, noise_sigma: float = 0.0, lighting: float = 0.0,
                  rng: np.random.Generator | None = None,
                  supersample: int = 4, lens: Lens | None = None,
                  lens_map: LensMap | None = None) -> tuple[NDArray[np.uint8], NDArray[np.float64]]:
    """Render a grey image of a planar marker seen by a pinhole camera, or through a lens.

    Parameters
    ----------
    camera_T_marker : array, shape (4, 4)
        Pose of the marker frame in the camera's optical frame (x right, y down, z forward) [m].
    K : array, shape (3, 3)
        Intrinsics ``[[fx, skew, cx], [0, fy, cy], [0, 0, 1]]`` [px], OpenCV pixel convention.
    image_size : (int, int)
        ``(width, height)`` [px].
    marker : Marker
        ``aruco``: the bits of ``marker.id`` in the OpenCV dictionary ``marker.dictionary``
        (black border included), on a white quiet zone of ``QUIET_ZONE_MODULES`` modules.
        ``dot``: a filled disc, dark on a light square (``polarity="dark"``) or light on a
        dark square (``"bright"``); the square's side is ``DOT_SQUARE_RATIO`` diameters.
        Everything else is a uniform grey background.
    marker_size_m : float
        ArUco: outer side of the black square [m]; dot: the disc's diameter [m].
    blur_sigma_px : float
        Standard deviation of a Gaussian blur (defocus) [px], 0 for none.
    noise_sigma : float
        Standard deviation of additive Gaussian noise [grey levels], 0 for none.
    lighting : float
        Relative amplitude of a smooth uneven gain (a linear gradient in a random direction plus
        a radial vignette): the gain varies within ``[1 - lighting, 1 + lighting]``.
    rng : numpy.random.Generator, optional
        Source of the noise and of the lighting direction; a fresh unseeded one if omitted.
    supersample : int
        Samples per pixel along each axis (``supersample**2`` per pixel) of the ideal render.
    lens : Lens, optional
        The camera's lens: the image is the remap of the ideal render (module docstring).
    lens_map : LensMap, optional
        :func:`make_lens_map` of ``(K, lens, image_size)``, computed once for many images (built
        here if omitted).

    Returns
    -------
    image : array of uint8, shape (height, width)
        The grey image.
    uv_true : array, shape (2,)
        The exact projection of the marker's centre (the fixed point) [px], through the lens
        where there is one.

    Raises
    ------
    InvalidInputError
        A malformed argument, or the marker's centre is not in front of the camera.

    Notes
    -----
    Sample points whose ray meets the plane behind the camera, or meets its back side (the
    camera centre has z <= 0 in the marker frame), show the background.  The order of the
    degradations is lighting, blur, noise, rounding and clipping to uint8.
    """
    T = _pose(camera_T_marker)
    K = _intrinsics(K)
    width, height = _size(image_size)
    if not (isinstance(marker_size_m, (int, float)) and math.isfinite(marker_size_m)
            and marker_size_m > 0):
        raise InvalidInputError(f"marker_size_m: expected a positive number, got {marker_size_m!r}")
    for name, value in (("blur_sigma_px", blur_sigma_px), ("noise_sigma", noise_sigma),
                        ("lighting", lighting)):
        if not (math.isfinite(value) and value >= 0):
            raise InvalidInputError(f"{name}: expected a non-negative number, got {value!r}")
    if isinstance(supersample, bool) or not isinstance(supersample, int) or supersample < 1:
        raise InvalidInputError(f"supersample: expected a positive integer, got {supersample!r}")
    if T[2, 3] <= 0:
        raise InvalidInputError(f"camera_T_marker: the marker centre is not in front of the camera "
                                f"(z = {T[2, 3]:g} m)")
    if rng is None and (noise_sigma > 0 or lighting > 0):
        rng = np.random.default_rng()

    camera_in_marker_z = -T[:3, 2] @ T[:3, 3]  # z of the camera centre in the marker frame
    if lens is None:
        uv_true = (K @ T[:3, 3])[:2] / T[2, 3]
        image = np.full((height, width), BACKGROUND)
        if camera_in_marker_z > 0:
            _draw_marker(image, K @ np.column_stack([T[:3, 0], T[:3, 1], T[:3, 3]]), marker,
                         marker_size_m, supersample)
    else:
        m = lens_map if lens_map is not None else make_lens_map(K, lens, (width, height))
        K5 = Intrinsics.from_K(K).vector()
        if m.lens != lens or m.image_size != (width, height) or not np.array_equal(m.K5, K5):
            raise InvalidInputError("lens_map: made for another camera (K, lens or image size differ)")
        uv_true = project(T[:3, 3][None], K5, lens)[0]
        canvas = np.full(m.canvas_size[::-1], BACKGROUND)
        Kc = K.copy()                                   # the canvas' pixel (0, 0) is ideal pixel origin
        Kc[0, 2] -= m.origin[0]
        Kc[1, 2] -= m.origin[1]
        if camera_in_marker_z > 0:
            _draw_marker(canvas, Kc @ np.column_stack([T[:3, 0], T[:3, 1], T[:3, 3]]), marker,
                         marker_size_m, supersample)
        image = m.sample(canvas)

    if lighting > 0:
        image *= _gain(width, height, lighting, rng)
    if blur_sigma_px > 0:
        import cv2

        image = cv2.GaussianBlur(image, (0, 0), sigmaX=blur_sigma_px, sigmaY=blur_sigma_px,
                                 borderType=cv2.BORDER_REPLICATE)
    if noise_sigma > 0:
        image = image + rng.normal(0.0, noise_sigma, image.shape)
    return np.clip(np.rint(image), 0, 255).astype(np.uint8), uv_true


# --------------------------------------------------------------------------- pattern


def _aruco_modules(marker: Marker) -> int:
    """Modules across the black square: the dictionary's bits plus the one-bit black border."""
    return _aruco_dictionary(marker).markerSize + 2


def _aruco_dictionary(marker: Marker):
    import cv2

    name = marker.dictionary
    if not isinstance(name, str) or not name.startswith("DICT_") or not hasattr(cv2.aruco, name):
        raise InvalidInputError(f"marker.dictionary: not an OpenCV ArUco dictionary: {name!r}")
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))


def _pattern(marker: Marker) -> NDArray[np.float64]:
    """The ArUco marker plus quiet zone, one texel per module, rows top (marker +y) down."""
    import cv2

    dictionary = _aruco_dictionary(marker)
    n = dictionary.markerSize + 2
    mid = marker.id
    n_ids = dictionary.bytesList.shape[0]
    if isinstance(mid, bool) or not isinstance(mid, int) or not 0 <= mid < n_ids:
        raise InvalidInputError(f"marker.id: expected an integer in [0, {n_ids}) for "
                                f"{marker.dictionary}, got {mid!r}")
    bits = cv2.aruco.generateImageMarker(dictionary, mid, n, borderBits=1)
    q = QUIET_ZONE_MODULES
    pattern = np.full((n + 2 * q, n + 2 * q), WHITE)
    pattern[q:q + n, q:q + n] = np.where(bits > 127, WHITE, BLACK)
    return pattern


def _draw_marker(image: NDArray[np.float64], H: NDArray[np.float64], marker: Marker,
                 marker_size_m: float, f: int) -> None:
    """Overwrite, in place, the pixels of ``image`` that see the marker's square."""
    height, width = image.shape
    half = marker_extent(marker, marker_size_m)
    # Pixel box that can contain the square: its projection if it is wholly in front of the
    # camera, else the whole image (the horizon crosses it).
    corners = H @ np.array([[-half, -half, 1], [half, -half, 1], [half, half, 1], [-half, half, 1]]).T
    if np.all(corners[2] > 0):
        uv = corners[:2] / corners[2]
        u0, v0 = np.floor(uv.min(axis=1)).astype(int) - 1
        u1, v1 = np.ceil(uv.max(axis=1)).astype(int) + 1
        u0, v0, u1, v1 = max(u0, 0), max(v0, 0), min(u1, width - 1), min(v1, height - 1)
        if u0 > u1 or v0 > v1:
            return
    else:
        u0, v0, u1, v1 = 0, 0, width - 1, height - 1
    Hinv = np.linalg.inv(H)
    pattern = _pattern(marker) if marker.type == "aruco" else None
    module = marker_size_m / _aruco_modules(marker) if marker.type == "aruco" else 0.0
    U, V = np.meshgrid(np.arange(u0, u1 + 1, dtype=np.float64), np.arange(v0, v1 + 1, dtype=np.float64))
    total = np.zeros(U.shape)
    # jittered (stratified) sampling: one sample at a random place in each of the f x f cells
    # of every pixel.  A regular grid would quantise the coverage of a pixel into f + 1 levels
    # along an axis-aligned edge and shift the rendered edge by up to 1 / (2 f) px, the same
    # for every pixel along it; jitter turns that into independent noise, which an edge fit
    # averages away.  The jitter has its own fixed seed: the images are reproducible and
    # independent of the noise's ``rng``.
    jitter = np.random.default_rng(_JITTER_SEED)
    for i in range(f):
        for j in range(f):
            Us = U + (i + jitter.random(U.shape)) / f - 0.5
            Vs = V + (j + jitter.random(U.shape)) / f - 0.5
            w = Hinv[2, 0] * Us + Hinv[2, 1] * Vs + Hinv[2, 2]
            with np.errstate(divide="ignore", invalid="ignore"):
                X = (Hinv[0, 0] * Us + Hinv[0, 1] * Vs + Hinv[0, 2]) / w
                Y = (Hinv[1, 0] * Us + Hinv[1, 1] * Vs + Hinv[1, 2]) / w
            front = w > 0  # the ray meets the plane in front of the camera
            total += _shade(X, Y, front, marker, marker_size_m, half, pattern, module)
    image[v0:v1 + 1, u0:u1 + 1] = total / f ** 2


def _shade(X: NDArray[np.float64], Y: NDArray[np.float64], front: NDArray[np.bool_],
           marker: Marker, marker_size_m: float, half: float,
           pattern: NDArray[np.float64] | None, module: float) -> NDArray[np.float64]:
    """Grey level of the marker plane at the points (X, Y) [m] (background off the square).

    ``pattern`` is the ArUco marker of :func:`_pattern` and ``module`` its module's side [m]
    (None and 0 for a dot).
    """
    inside = front & (np.abs(X) < half) & (np.abs(Y) < half)
    out = np.full(X.shape, BACKGROUND)
    if marker.type == "aruco":
        cols = np.floor((X[inside] + half) / module).astype(int)
        rows = np.floor((half - Y[inside]) / module).astype(int)
        n = pattern.shape[0]
        out[inside] = pattern[np.clip(rows, 0, n - 1), np.clip(cols, 0, n - 1)]
    elif marker.type == "dot":
        dark = marker.polarity != "bright"
        disc = X[inside] ** 2 + Y[inside] ** 2 < (0.5 * marker_size_m) ** 2
        ink, paper = (BLACK, WHITE) if dark else (WHITE, BLACK)
        out[inside] = np.where(disc, ink, paper)
    else:
        raise InvalidInputError(f"marker.type: expected aruco or dot, got {marker.type!r}")
    return out


def _gain(width: int, height: int, lighting: float, rng: np.random.Generator) -> NDArray[np.float64]:
    """Smooth multiplicative gain ``1 + lighting * (0.5 + 0.5 gradient - vignette)``.

    Within [1 - lighting, 1 + lighting]: the gradient (random direction) and the radial
    vignette are in [-1, 1] and [0, 1] over the image.
    """
    angle = rng.uniform(0, 2 * np.pi)
    u = np.arange(width) - 0.5 * (width - 1)
    v = np.arange(height) - 0.5 * (height - 1)
    U, V = np.meshgrid(u, v)
    radius = 0.5 * math.hypot(width, height)
    gradient = (np.cos(angle) * U + np.sin(angle) * V) / radius  # in [-1, 1]
    vignette = (U ** 2 + V ** 2) / radius ** 2                    # in [0, 1]
    return 1.0 + lighting * (0.5 + 0.5 * gradient - vignette)


def dot_image_centre(*, camera_T_marker: NDArray[np.float64], K: NDArray[np.float64],
                     marker_size_m: float) -> NDArray[np.float64]:
    r"""Centre of the image of a dot (an ellipse), which is not the image of the dot's centre.

    The disc :math:`X^2 + Y^2 \le \rho^2` of the marker plane has the conic
    :math:`C = \mathrm{diag}(1, 1, -\rho^2)`; its image is the conic
    :math:`C' = H^{-T} C H^{-1}` with :math:`H = K [r_1 \; r_2 \; t]`, an ellipse whose centre
    :math:`c` solves :math:`C'_{2\times2} \, c = -C'_{1:2, 3}`.  Under perspective it differs
    from the projection of the disc's centre, :math:`H [0, 0, 1]^T`; the difference grows
    with the square of the dot's size and with its tilt.

    Parameters
    ----------
    camera_T_marker, K, marker_size_m
        As in :func:`render_marker` (``marker_size_m`` is the dot's diameter).

    Returns
    -------
    uv_px : array, shape (2,)
        The centre of the dot's image ellipse [px].
    """
    T = _pose(camera_T_marker)
    K = _intrinsics(K)
    Hinv = np.linalg.inv(K @ np.column_stack([T[:3, 0], T[:3, 1], T[:3, 3]]))
    C = Hinv.T @ np.diag([1.0, 1.0, -(0.5 * marker_size_m) ** 2]) @ Hinv
    return np.linalg.solve(C[:2, :2], -C[:2, 2])


# --------------------------------------------------------------------------- poses


def random_camera_T_marker(rng: np.random.Generator, *, K: NDArray[np.float64],
                           image_size: tuple[int, int], marker: Marker, marker_size_m: float,
                           size_px: tuple[float, float] = (20.0, 200.0),
                           max_tilt_deg: float = 60.0, margin_px: float = 5.0,
                           max_tries: int = 1000) -> NDArray[np.float64]:
    """A random pose of a marker that faces the camera and lies wholly inside the image.

    Parameters
    ----------
    rng : numpy.random.Generator
    K, image_size, marker, marker_size_m
        As in :func:`render_marker`.
    size_px : (float, float)
        Range of the marker's side in pixels, as it would appear facing the camera squarely at
        its distance (``fx * marker_size_m / z``), drawn log-uniformly.
    max_tilt_deg : float
        Largest angle between the marker's normal and the line of sight to its centre, drawn
        so that the normal is uniform on the spherical cap.
    margin_px : float
        Least distance from the square it covers (quiet zone included) to the image border.

    Returns
    -------
    camera_T_marker : array, shape (4, 4)

    Raises
    ------
    InvalidInputError
        No such pose was found in ``max_tries`` draws (the marker is too large for the image).
    """
    K = _intrinsics(K)
    width, height = _size(image_size)
    half = marker_extent(marker, marker_size_m)
    square = np.array([[-half, -half, 0, 1], [half, -half, 0, 1], [half, half, 0, 1], [-half, half, 0, 1]]).T
    cos_max = math.cos(math.radians(max_tilt_deg))
    for _ in range(max_tries):
        side_px = math.exp(rng.uniform(math.log(size_px[0]), math.log(size_px[1])))
        z = K[0, 0] * marker_size_m / side_px
        uv = rng.uniform([0, 0], [width - 1, height - 1])
        t = z * np.linalg.solve(K, np.array([uv[0], uv[1], 1.0]))
        # base orientation: marker z towards the camera centre, marker y roughly image-up
        z_axis = -t / np.linalg.norm(t)
        y_axis = np.cross(z_axis, [1.0, 0.0, 0.0])
        y_axis /= np.linalg.norm(y_axis)
        R0 = np.column_stack([np.cross(y_axis, z_axis), y_axis, z_axis])
        # tilt about a random in-plane axis, then a random spin about the normal
        cos_tilt = rng.uniform(cos_max, 1.0)
        tilt = math.acos(cos_tilt)
        phi = rng.uniform(0, 2 * np.pi)
        R = R0 @ _rot(np.array([math.cos(phi), math.sin(phi), 0.0]), tilt) \
            @ _rot(np.array([0.0, 0.0, 1.0]), rng.uniform(0, 2 * np.pi))
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, t
        p = K @ (T @ square)[:3]
        if np.any(p[2] <= 0):
            continue
        c = p[:2] / p[2]
        if (c[0].min() >= margin_px and c[1].min() >= margin_px
                and c[0].max() <= width - 1 - margin_px and c[1].max() <= height - 1 - margin_px):
            return T
    raise InvalidInputError(f"no pose found with the marker inside the {width}x{height} image "
                            f"after {max_tries} draws")


def _rot(axis: NDArray[np.float64], angle: float) -> NDArray[np.float64]:
    """Rodrigues' rotation about a unit axis."""
    x, y, z = axis
    S = np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])
    return np.eye(3) + math.sin(angle) * S + (1 - math.cos(angle)) * S @ S


# --------------------------------------------------------------------------- validation


def _pose(T) -> NDArray[np.float64]:
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise InvalidInputError(f"camera_T_marker: expected a finite (4, 4) matrix, got shape {T.shape}")
    R = T[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) <= 0:
        raise InvalidInputError("camera_T_marker: the rotation block is not a rotation matrix")
    return T


def _intrinsics(K) -> NDArray[np.float64]:
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or not np.allclose(K[2], [0, 0, 1]) \
            or K[1, 0] != 0 or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise InvalidInputError("K: expected [[fx, skew, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0")
    return K


def _size(image_size) -> tuple[int, int]:
    try:
        width, height = (int(v) for v in image_size)
        ok = all(int(v) == v for v in image_size)
    except (TypeError, ValueError):
        ok = False
    if not ok or width <= 0 or height <= 0:
        raise InvalidInputError(f"image_size: expected (width, height), two positive integers, "
                                f"got {image_size!r}")
    return width, height


__all__ = ["render_marker", "dot_image_centre", "random_camera_T_marker", "marker_extent", "make_lens_map", "LensMap",
           "undistort_image",
           "BLACK", "WHITE", "BACKGROUND"]


def write_image(path: str | os.PathLike, image: NDArray[np.uint8], *, png_compression: int = 9) -> None:
    """Write a grey image as PNG (compression ``png_compression``, 0-9) or JPEG (quality 92), by the
    path's suffix, atomically.  (Level 1 encodes a noisy 1280x720 image about 6x faster than 9, for
    files about 7 % larger.)"""
    import cv2

    path = Path(path)
    params = ([cv2.IMWRITE_JPEG_QUALITY, 92] if path.suffix.lower() in (".jpg", ".jpeg")
              else [cv2.IMWRITE_PNG_COMPRESSION, int(png_compression)])
    ok, buf = cv2.imencode(path.suffix, image, params)
    if not ok:
        raise InvalidInputError(f"{path}: cannot encode the image")
    tmp = path.with_name("." + path.name + ".tmp")
    tmp.write_bytes(buf.tobytes())
    os.replace(tmp, path)
