"""The model a plan is made and predicted with: the guessed scene, and ``calibrate``'s camera model.

A plan is linearised at a :class:`Guess` (hand-eye, intrinsics, lens, point).  Every pixel of
the planning is the projection ``calibrate`` fits (``projection.py``, through the lens where
there is one), and the camera's unknowns and priors are those ``calibrate`` will use for the
plan's dataset (:func:`camera_setup`): a lens the dataset gives is held fixed, or estimated from
its prior where it gives ``sigma``; intrinsics without ``sigma`` are held fixed, with ``sigma``
estimated from that prior; without a ``camera`` they are estimated freely and the camera is the
pinhole (``calibrate``'s ``--distortion auto`` keeps it unless a score test asks for a lens:
the prediction cannot know that).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..core.camera import Intrinsics, Lens
from ..core.camera import project as project_camera
from ..io.dataset import Dataset, Setup, moving_frame
from ..core.noise import prior_information
from ..core.projection import PINHOLE, CameraModel, camera_points, camera_prior, lens_camera_model
from ..core.unknowns import Layout

Array = NDArray[np.float64]

#: keep the point within this fraction of the lens' monotonic radius (normalised), as the
#: simulator does: beyond it a pixel is not reliably an image of the lens
LENS_RADIUS_FRACTION = 0.98


@dataclass(frozen=True, kw_only=True)
class Guess:
    """The values the plan is linearised at (and checked around)."""

    m_T_camera: Array          # (4, 4) flange_T_camera or base_T_camera [m]
    intrinsics: Intrinsics
    w_p_point: Array           # (3,) base_p_point or flange_p_point [m]
    lens: Lens | None = None   # the lens (every coefficient of its model); None = ideal pinhole


@dataclass(frozen=True, kw_only=True)
class CameraSetup:
    """The camera's unknowns and priors as ``calibrate`` has them for a dataset: the camera model
    (``projection.CameraModel``) and the prior of its camera vector (``graph.Problem``'s
    ``camera_prior`` and ``camera_prior_sigma``: 0 holds an entry, ``inf`` estimates it without
    a prior; both None: no prior factor)."""

    model: CameraModel = PINHOLE
    prior_mean: Array | None = None
    prior_sigma: Array | None = None

    @property
    def layout(self) -> Layout:
        return self.model.layout

    @property
    def free(self) -> NDArray[np.bool_]:
        """(L,) the parameters of the layout the data estimate (not the camera entries held)."""
        return prior_information(self.layout, self.prior_sigma)[0]

    def prior_info(self) -> Array:
        """(p, p) information of the camera's prior on the free parameters (zeros where none)."""
        free, info = prior_information(self.layout, self.prior_sigma)
        p = int(free.sum())
        return np.zeros((p, p)) if info is None else info

    def vector(self, guess: Guess) -> Array:
        """The camera vector of the guess in this model (intrinsics, then the lens coefficients
        the model carries)."""
        return self.model.vector(guess.intrinsics.vector(), guess.lens)

    @property
    def estimated_lens(self) -> tuple[str, ...]:
        """The lens coefficients the data estimate."""
        lay = self.layout
        free = self.free
        return tuple(lay.names[i] for i in lay.indices("lens") if free[i])

    def describe(self) -> str:
        """``pinhole``, or the lens model and which of its coefficients are estimated."""
        if self.model.lens_model is None:
            return "pinhole"
        est = self.estimated_lens
        how = f"{' '.join(est)} estimated from the prior, the others held fixed" if est else "held fixed"
        return f"{self.model.lens_model.name} lens, {how}"


def camera_setup(dataset: Dataset, calibration: object | None = None) -> CameraSetup:
    """The camera model and priors ``calibrate`` (``--distortion auto``, its default) uses for
    ``dataset``: the dataset's ``camera`` (intrinsics and lens, each held or a prior), else, where
    a ``calibration`` of the capture chose a lens (``--distortion``, or auto's test), that lens
    with the coefficients it estimated estimated again without a prior; else the pinhole with
    free intrinsics.

    The model mirrors ``solve.lens_choice.requested_model`` (tests/test_plan.py checks that they agree);
    the priors are ``projection.camera_prior``, as calibrate's.
    """
    cam = dataset.camera
    lens = cam.lens if cam is not None else None
    estimate: tuple[str, ...] = ()
    if lens is not None:
        model = lens_camera_model(lens, lens.estimated)
    elif calibration is not None and getattr(calibration, "lens", None) is not None:
        cl: Lens = calibration.lens                             # type: ignore[attr-defined]
        est = getattr(calibration, "lens_estimated", None)
        est = np.zeros(cl.model.n, bool) if est is None else np.asarray(est, bool)
        model = lens_camera_model(cl, est)
        estimate = tuple(n for n, e in zip(cl.model.COEFFICIENTS, est) if e)
    else:
        model = PINHOLE
    mean, sig = camera_prior(model, cam, estimate)
    if mean is None:
        return CameraSetup(model=model)
    return CameraSetup(model=model, prior_mean=mean, prior_sigma=sig)


def guess_lens(dataset: Dataset, calibration: object | None = None) -> Lens | None:
    """The lens at the guess: the calibration's, else the dataset's."""
    if calibration is not None and getattr(calibration, "lens", None) is not None:
        return calibration.lens                                  # type: ignore[attr-defined]
    return dataset.camera.lens if dataset.camera is not None else None


def pixels(w_T_m: Array, m_T_c: Array, K5: Array, w_p: Array, lens: Lens | None) -> tuple[Array, Array, Array]:
    """The point's pixel (n, 2) through ``lens``, its depth (n,) [m] and its normalised radius
    ``|(x, y)| / z`` (n,) in each camera ``w_T_m[i] @ m_T_c``."""
    c_p = camera_points(w_T_m, m_T_c, w_p)
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = project_camera(c_p, K5, lens)
        r = np.hypot(c_p[:, 0], c_p[:, 1]) / c_p[:, 2]
    return uv, c_p[:, 2], r


def radius_limit(lens: Lens | None) -> float:
    """The largest normalised radius a station may put the point at (``inf`` without a lens)."""
    return np.inf if lens is None else LENS_RADIUS_FRACTION * lens.monotonic_radius()


def ray_directions(K5: Array, uv: Array, lens: Lens | None, *, normalise: bool = True) -> Array:
    """Unit rays (n, 3) in the camera frame through the pixels ``uv`` (n, 2) (undistorted
    through ``lens``; with ``normalise`` False, ``[x, y, 1]``); NaN where a pixel is no image of
    the lens."""
    K = Intrinsics.from_vector(K5).K()
    rays = np.linalg.solve(K, np.column_stack([uv, np.ones(len(uv))]).T).T
    if lens is not None:
        xy = lens.undistort(rays[:, :2])
        ok = np.all(np.isfinite(xy), axis=1) & (np.hypot(xy[:, 0], xy[:, 1]) < radius_limit(lens))
        rays = np.column_stack([np.where(ok[:, None], xy, np.nan), np.ones(len(uv))])
    return rays / np.linalg.norm(rays, axis=1, keepdims=True) if normalise else rays


def guess_point(setup: Setup, base_T_flange_start: Array, m_T_camera: Array, intrinsics: Intrinsics,
                point_pixel: Array, distance_m: float, lens: Lens | None = None) -> Array:
    """The point (base or flange frame) seen at ``point_pixel`` (through ``lens``) at
    ``distance_m`` from the camera at the start pose, through the guessed hand-eye and intrinsics."""
    ray = ray_directions(intrinsics.vector(), np.asarray(point_pixel, float)[None], lens, normalise=False)[0]
    c_p = distance_m * ray / np.linalg.norm(ray)
    w_T_c = moving_frame(setup, base_T_flange_start[None])[0] @ m_T_camera
    return w_T_c[:3, :3] @ c_p + w_T_c[:3, 3]


__all__ = ["CameraSetup", "Guess", "LENS_RADIUS_FRACTION", "camera_setup", "guess_lens", "guess_point", "pixels",
           "radius_limit", "ray_directions"]
