"""Simulated requests and truths: the scene distribution of the tests and the benchmark, and a
simulated capture of a plan (through the truth's lens)."""

from __future__ import annotations

import math

import numpy as np

from ..core.camera import Intrinsics, Lens
from ..core.camera import project as project_camera
from ..io.dataset import Dataset, RobotSigma, Setup, Station, moving_frame
from ..core.geometry import exp_se3, exp_so3, inv_T, make_T
from ..core.projection import camera_points
from .model import Guess, guess_point, radius_limit, ray_directions
from .request import GuessSigma, PlanRequest, Workspace
from .view import GUESS_SIGMA_DISTANCE, Roughness

#: issue 22's hidden-like scenes: eye-in-hand, a 0.6 x 0.6 x 0.45 m box about the start, 35 deg
#: of tilt, a 40 px margin, the guess off by about 10 deg, 2 cm and 8 % of the focal length
#: (RMS: drawn, per axis 1/sqrt(3) of the rotation's and translation's, stated as guess_sigma)
HIDDEN_BOX_M = (0.6, 0.6, 0.45)
HIDDEN_TILT_DEG = 35.0
HIDDEN_MARGIN_PX = 40.0
HIDDEN_GUESS_SIGMA = GuessSigma(rotation_rad=math.radians(10.0) / math.sqrt(3), translation_m=0.02 / math.sqrt(3),
                                focal=0.08)


def random_request(rng: np.random.Generator, *, setup: Setup | str | None = None, stations: int = 30,
                   image_size: tuple[int, int] | None = None, pixel_sigma: float | None = None,
                   robot_sigma: RobotSigma | None = None, lens: Lens | None = None) -> PlanRequest:
    """A plausible request (the tests' and the benchmark's scene distribution): random intrinsics
    (simulate.random_intrinsics), hand-eye guess and point; the start camera 0.4-1.0 m from the point,
    seeing it within 10 % of the image centre (through ``lens``, held fixed); a box 0.25-0.5 times
    that distance around the start flange, 25-40 deg of tilt, a 20-50 px margin, 0.3-1 px noise."""
    from ..sim.point import IMAGE_SIZES, random_intrinsics, random_rotation

    setup = Setup(setup) if setup is not None else (Setup.EYE_IN_HAND if rng.random() < 0.5 else Setup.EYE_TO_HAND)
    image_size = image_size or IMAGE_SIZES[int(rng.integers(len(IMAGE_SIZES)))]
    intr = random_intrinsics(rng, image_size)
    t = rng.normal(size=3)
    if setup is Setup.EYE_IN_HAND:
        m_T_c = make_T(random_rotation(rng), t / np.linalg.norm(t) * rng.uniform(0.04, 0.15))
        w_p = np.array([0.6, 0.0, 0.0]) + rng.uniform(-0.2, 0.2, size=3)
    else:
        m_T_c = make_T(random_rotation(rng), t / np.linalg.norm(t) * rng.uniform(0.6, 1.5))
        u = rng.normal(size=3)
        w_p = u / np.linalg.norm(u) * rng.uniform(0.03, 0.15)
    d0 = float(rng.uniform(0.4, 1.0))
    w, h = image_size
    uv0 = np.array([w / 2, h / 2]) + rng.uniform(-0.1, 0.1, 2) * [w, h]
    # the start camera: its z axis through the pixel uv0 towards the point, a random roll
    if lens is None:
        ray = np.linalg.solve(intr.K(), np.r_[uv0, 1.0])
        ray /= np.linalg.norm(ray)
    else:
        ray = ray_directions(intr.vector(), uv0[None], lens)[0]
    w_R_c = random_rotation(rng)
    C = w_p - w_R_c @ ray * d0
    w_T_m0 = make_T(w_R_c, C) @ inv_T(m_T_c)
    T0 = moving_frame(setup, w_T_m0[None])[0]
    half = d0 * rng.uniform(0.25, 0.5, 3)
    ws = Workspace(box_min=T0[:3, 3] - half, box_max=T0[:3, 3] + half,
                   max_tilt_rad=math.radians(float(rng.uniform(25, 40))))
    return PlanRequest(setup=setup, image_size=image_size, intrinsics=intr, camera_sigma=None, lens=lens,
                       m_T_camera_guess=m_T_c, base_T_flange_start=T0, point_pixel=uv0, point_distance_m=d0,
                       workspace=ws, margin_px=float(rng.uniform(20, 50)),
                       pixel_sigma=float(pixel_sigma if pixel_sigma is not None else rng.uniform(0.3, 1.0)),
                       robot_sigma=robot_sigma, stations=stations)


def perturbed_truth(request: PlanRequest, rng: np.random.Generator, rough: Roughness = Roughness()) -> Guess:
    """A truth as far from the request's guess as ``rough`` allows (the distance excepted): the
    hand-eye turned by ``rough.rotation_rad`` about a random axis and moved by
    ``rough.translation_m`` in a random direction, both focal lengths scaled by ``1 +- rough.focal``,
    the request's lens, and the point where the start observation then puts it."""
    a, t = rng.normal(size=3), rng.normal(size=3)
    dT = make_T(exp_so3(a / np.linalg.norm(a) * rough.rotation_rad), t / np.linalg.norm(t) * rough.translation_m)
    m_T_c = request.m_T_camera_guess @ dT
    K = request.intrinsics.vector()
    K[:2] *= 1.0 + rough.focal * rng.choice([-1.0, 1.0])
    intr = Intrinsics.from_vector(K)
    w_p = guess_point(request.setup, request.base_T_flange_start, m_T_c, intr, request.point_pixel,
                      request.point_distance_m, request.lens)
    return Guess(m_T_camera=m_T_c, intrinsics=intr, w_p_point=w_p, lens=request.lens)


def hidden_like_request(rng: np.random.Generator, stations: int, *,
                        guess_sigma: GuessSigma | None = HIDDEN_GUESS_SIGMA) -> PlanRequest:
    """A request like issue 22's hidden scenes: :func:`random_request`'s eye-in-hand scenes with
    the box :data:`HIDDEN_BOX_M` about the start flange (the start anywhere in its middle half),
    :data:`HIDDEN_TILT_DEG` of tilt, :data:`HIDDEN_MARGIN_PX` of margin and ``guess_sigma``."""
    from dataclasses import replace

    r = random_request(rng, setup=Setup.EYE_IN_HAND, stations=stations)
    size = np.array(HIDDEN_BOX_M)
    centre = r.base_T_flange_start[:3, 3] + rng.uniform(-0.25, 0.25, 3) * size
    ws = Workspace(box_min=centre - size / 2, box_max=centre + size / 2, max_tilt_rad=math.radians(HIDDEN_TILT_DEG))
    return replace(r, workspace=ws, margin_px=HIDDEN_MARGIN_PX, guess_sigma=guess_sigma)


def drawn_truth(request: PlanRequest, rng: np.random.Generator, sigma: GuessSigma | None = None, *,
                distance_sigma: float = GUESS_SIGMA_DISTANCE) -> Guess:
    """A truth drawn about the request's guess, as ``guess_sigma`` states the guess' error (by
    default the request's): the hand-eye ``guess @ Exp([dr, dt])`` with ``dr``, ``dt`` Gaussian
    per axis, both focal lengths scaled by ``1 + N(0, focal^2)``, the start distance by
    ``1 + N(0, distance_sigma^2)``, the request's lens, and the point where the start
    observation then puts it."""
    sg = sigma if sigma is not None else request.guess_sigma
    if sg is None:
        raise ValueError("drawn_truth: the request states no guess_sigma; give sigma")
    xi = np.r_[rng.normal(scale=sg.rotation_rad, size=3), rng.normal(scale=sg.translation_m, size=3)]
    m_T_c = request.m_T_camera_guess @ exp_se3(xi)
    K = request.intrinsics.vector()
    K[:2] *= 1.0 + sg.focal * rng.normal()
    intr = Intrinsics.from_vector(K)
    d = request.point_distance_m * (1.0 + distance_sigma * rng.normal())
    w_p = guess_point(request.setup, request.base_T_flange_start, m_T_c, intr, request.point_pixel, d, request.lens)
    return Guess(m_T_camera=m_T_c, intrinsics=intr, w_p_point=w_p, lens=request.lens)


def observe_plan(dataset: Dataset, truth: Guess, rng: np.random.Generator, *, pixel_sigma: float,
                 robot_sigma: RobotSigma | None = None) -> Dataset:
    """A simulated capture of a plan's stations at ``truth``, through its lens: the robot reaches
    ``base_T_flange[i] @ Exp(xi)`` (``xi ~ N(0, robot_sigma^2)`` per axis, if given), the point is
    projected through the true camera, plus Gaussian pixel noise; a point behind a camera, outside
    the image or beyond the lens' monotonic radius gets no pixel.  The dataset keeps the plan's
    commanded poses, ids, hints and ``camera``.  Without a lens this is ``simulate.observe``."""
    cmd = dataset.base_T_flange()
    if truth.lens is None:
        from ..sim.point import observe

        ds, _ = observe(setup=dataset.setup, base_T_flange=cmd, m_T_camera=truth.m_T_camera,
                        intrinsics=truth.intrinsics, w_p_point=truth.w_p_point, image_size=dataset.image_size,
                        sigma_px=pixel_sigma, robot_sigma=robot_sigma, rng=rng,
                        ids=[s.id for s in dataset.stations], motions=[s.motion for s in dataset.stations])
        return Dataset(setup=ds.setup, image_size=ds.image_size, stations=ds.stations, pixel_sigma=ds.pixel_sigma,
                       robot_sigma=ds.robot_sigma, camera=dataset.camera, length_unit=dataset.length_unit)
    reached = cmd.copy()
    if robot_sigma is not None:
        sig = np.r_[[robot_sigma.rotation_rad] * 3, [robot_sigma.translation_m] * 3]
        for i in range(len(cmd)):
            reached[i] = cmd[i] @ exp_se3(rng.normal(size=6) * sig)
    c_p = camera_points(moving_frame(dataset.setup, reached), truth.m_T_camera, truth.w_p_point)
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = project_camera(c_p, truth.intrinsics.vector(), truth.lens)
        r = np.hypot(c_p[:, 0], c_p[:, 1]) / c_p[:, 2]
    uv = uv + rng.normal(scale=pixel_sigma, size=uv.shape)
    w, h = dataset.image_size
    seen = ((c_p[:, 2] > 0) & (r < radius_limit(truth.lens)) & (uv[:, 0] >= -0.5) & (uv[:, 0] <= w - 0.5)
            & (uv[:, 1] >= -0.5) & (uv[:, 1] <= h - 0.5))
    stations = tuple(Station(id=s.id, base_T_flange=s.base_T_flange, uv_px=uv[i] if seen[i] else None, motion=s.motion)
                     for i, s in enumerate(dataset.stations))
    return Dataset(setup=dataset.setup, image_size=dataset.image_size, stations=stations, pixel_sigma=pixel_sigma,
                   robot_sigma=robot_sigma, camera=dataset.camera, length_unit=dataset.length_unit)


__all__ = ["HIDDEN_BOX_M", "HIDDEN_GUESS_SIGMA", "HIDDEN_MARGIN_PX", "HIDDEN_TILT_DEG", "drawn_truth",
           "hidden_like_request", "observe_plan", "perturbed_truth", "random_request"]
