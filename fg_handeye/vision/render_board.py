"""Images of a board (checkerboard or ChArUco) seen through a lens: the test images of board detection.

Inverse mapping per output pixel: every pixel corner is undistorted to the normalised image
plane (``cv2.undistortPoints`` with tight criteria: 50 iterations, 1e-14; it re-projects within
1e-9 px; exact on every other corner, bilinear between, within 0.005 px), sub-samples inside each pixel are interpolated bilinearly from its corners (the
undistortion map is smooth: the interpolation error is far below 1e-3 px), and each sub-sample
goes to the board's plane through the homography ``H = [r1 r2 t]`` of ``camera_T_target``
(``x ~ H [X, Y, 1]``).  The board's pattern is evaluated there (the squares exactly; ChArUco's
markers from OpenCV's own board image), averaged over the sub-samples (anti-aliasing), then
blurred (Gaussian, ``blur_sigma_px``) and given Gaussian noise (``noise_sigma`` grey levels).

The target frame: corner 0 at the origin, x along the rows of corners, z into the board (away
from a camera that sees its front).  The printed sheet extends ``MARGIN_SQUARES`` beyond the
outer squares (white); everything else is the grey background.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..io.dataset import Intrinsics
from .render_marker import BACKGROUND, BLACK, WHITE
from ..core.target import Charuco, Checkerboard, Target

Array = NDArray[np.float64]

MARGIN_SQUARES = 0.75   # white paper round the outer squares, in squares
SUBSAMPLES = 4          # sub-samples per pixel and axis (16 per pixel)
TEXTURE_PX = 64         # ChArUco marker texture: pixels per square
_UNDISTORT = (50, 1e-14)  # iterations, epsilon of cv2.undistortPoints
#: the undistortion is exact on every GRID_STEP-th pixel corner, bilinear between: at most
#: 0.005 px off for k1 = -0.4, k2 = 0.25 at 1920x1080 (measured; 4 px would give 0.015 px)
GRID_STEP = 2


def render_board(target: Target, *, camera_T_target: Array, intrinsics: Intrinsics, distortion: Array,
                 image_size: tuple[int, int], blur_sigma_px: float = 0.7, noise_sigma: float = 2.0,
                 rng: np.random.Generator | None = None, subsamples: int = SUBSAMPLES) -> NDArray[np.uint8]:
    """A grey uint8 image (h, w) of the board at ``camera_T_target`` (4, 4) [m].

    ``intrinsics`` must have no skew (OpenCV's model); ``distortion`` is plumb_bob
    ``[k1, k2, p1, p2(, k3)]``.
    """
    import cv2

    if not isinstance(target, (Checkerboard, Charuco)):
        raise ValueError(f"render_board: a checkerboard or charuco target, got {target.type}")
    w, h = int(image_size[0]), int(image_size[1])
    K = intrinsics.K()
    # normalised coordinates of every pixel corner (pixel centres are integers): exact on every
    # GRID_STEP-th corner, bilinear in between
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, _UNDISTORT[0], _UNDISTORT[1])
    su, sv = np.arange(0, w + GRID_STEP, GRID_STEP), np.arange(0, h + GRID_STEP, GRID_STEP)
    gu, gv = np.meshgrid(su - 0.5, sv - 0.5)
    pts = np.stack([gu.ravel(), gv.ravel()], axis=1).reshape(-1, 1, 2)
    grid = cv2.undistortPoints(pts, K, np.asarray(distortion, float), criteria=crit).reshape(len(sv), len(su), 2)
    fu, fv = np.arange(w + 1) / GRID_STEP, np.arange(h + 1) / GRID_STEP
    j, i = np.minimum(fu.astype(np.intp), len(su) - 2), np.minimum(fv.astype(np.intp), len(sv) - 2)
    b, a = (fu - j)[None, :, None], (fv - i)[:, None, None]
    along_u = (1 - b) * grid[:, j] + b * grid[:, j + 1]          # separable bilinear: u, then v
    xy = (1 - a) * along_u[i] + a * along_u[i + 1]
    Hinv = np.linalg.inv(np.column_stack([camera_T_target[:3, 0], camera_T_target[:3, 1], camera_T_target[:3, 3]]))

    def shade(p: Array) -> Array:  # grey level at normalised image points (..., 2)
        q = Hinv[:, 0] * p[..., :1] + Hinv[:, 1] * p[..., 1:] + Hinv[:, 2]
        front = q[..., 2] > 0
        z = np.where(front, q[..., 2], 1.0)
        return _shade(target, q[..., 0] / z, q[..., 1] / z, front)

    # a pixel whose four corners have one grey level is taken as uniform; the others (edges)
    # are averaged over n x n sub-samples
    g = shade(xy)
    image = g[:-1, :-1].copy()
    edge = (g[:-1, :-1] != g[:-1, 1:]) | (g[:-1, :-1] != g[1:, :-1]) | (g[:-1, :-1] != g[1:, 1:])
    if isinstance(target, Charuco):  # marker modules can be small: look at the pixel centres too
        centre = shade(0.25 * (xy[:-1, :-1] + xy[:-1, 1:] + xy[1:, :-1] + xy[1:, 1:]))
        edge |= centre != image
    r, c = np.nonzero(edge)
    n = int(subsamples)
    x00, x10, x01, x11 = xy[r, c], xy[r, c + 1], xy[r + 1, c], xy[r + 1, c + 1]
    acc = np.zeros(len(r))
    for a in (np.arange(n) + 0.5) / n:        # along u
        for b in (np.arange(n) + 0.5) / n:    # along v
            acc += shade((1 - a) * (1 - b) * x00 + a * (1 - b) * x10 + (1 - a) * b * x01 + a * b * x11)
    image[r, c] = acc / (n * n)
    if blur_sigma_px > 0:
        image = cv2.GaussianBlur(image, (0, 0), blur_sigma_px)
    if noise_sigma > 0:
        rng = rng if rng is not None else np.random.default_rng(0)
        image = image + rng.normal(scale=noise_sigma, size=image.shape)
    return np.clip(np.round(image), 0, 255).astype(np.uint8)


def _shade(target: Target, X: Array, Y: Array, front: NDArray[np.bool_]) -> Array:
    """Grey level of the board at target-frame points (X, Y) [m]; background off the sheet."""
    s = target.square
    i = np.floor(X / s).astype(np.int64) + 1   # square column: 0 .. cols (the outer squares included)
    j = np.floor(Y / s).astype(np.int64) + 1
    on_squares = (i >= 0) & (i <= target.cols) & (j >= 0) & (j <= target.rows)
    m = MARGIN_SQUARES * s
    on_sheet = (X >= -s - m) & (X <= target.cols * s + m) & (Y >= -s - m) & (Y <= target.rows * s + m)
    out = np.full(X.shape, BACKGROUND)
    out[on_sheet & front] = WHITE
    sq = on_squares & front
    if isinstance(target, Checkerboard):
        black = sq & ((i + j) % 2 == 0)
        out[black] = BLACK
        return out
    tex, tex_black = _charuco_texture(target)
    ii, jj = np.clip(i, 0, target.cols), np.clip(j, 0, target.rows)
    black = sq & tex_black[jj, ii]
    out[black] = BLACK
    white = sq & ~tex_black[jj, ii]
    # markers in the white squares: OpenCV's board image, OpenCV's board frame = target + (s, s)
    col = np.clip(((X[white] + s) / s * TEXTURE_PX).astype(np.int64), 0, tex.shape[1] - 1)
    row = np.clip(((Y[white] + s) / s * TEXTURE_PX).astype(np.int64), 0, tex.shape[0] - 1)
    out[white] = np.where(tex[row, col] < 128, BLACK, WHITE)
    return out


_TEXTURES: dict[Any, tuple[NDArray[np.uint8], NDArray[np.bool_]]] = {}


def _charuco_texture(target: Charuco) -> tuple[NDArray[np.uint8], NDArray[np.bool_]]:
    """OpenCV's image of the board (``TEXTURE_PX`` per square) and which squares are black."""
    key = (target.cols, target.rows, target.square, target.marker, target.dictionary)
    if key not in _TEXTURES:
        from .board import charuco_board

        board = charuco_board(target)
        size = ((target.cols + 1) * TEXTURE_PX, (target.rows + 1) * TEXTURE_PX)
        tex = board.generateImage(size, marginSize=0, borderBits=1)
        centres = tex[TEXTURE_PX // 2::TEXTURE_PX, TEXTURE_PX // 2::TEXTURE_PX]
        # a black square's centre is black; a white square's centre is inside its marker, so look
        # at a point near the square's corner instead (within the white margin round the marker)
        edge = tex[2::TEXTURE_PX, 2::TEXTURE_PX]
        _TEXTURES[key] = (tex, (edge < 128) & (centres < 128))
    return _TEXTURES[key]


def write_image(path: str | os.PathLike, image: NDArray[np.uint8]) -> None:
    """Write an image (PNG or JPEG by extension): render.write_image."""
    from .render_marker import write_image as _write

    _write(path, image)


__all__ = ["render_board", "write_image", "MARGIN_SQUARES"]
