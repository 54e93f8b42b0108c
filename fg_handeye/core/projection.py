"""What the calibration estimates of the camera, and the projection through it (numpy only).

A :class:`CameraModel` is the pinhole intrinsics plus, optionally, a lens model of
``camera.py`` with the coefficients the factor graph carries (``lens_names``).  The camera's
parameter vector, everywhere (``graph.Estimate.K``, Jacobian columns, covariances), is
``[fx, fy, skew, cx, cy, *lens_names]``; the graph's calibration class is chosen from the model
(``graph_class``: GTSAM's ``Cal3_S2``, ``Cal3DS2`` (k1 k2 p1 p2), ``Cal3Fisheye`` (k1..k4), or a
custom factor for the models GTSAM has no class for: plumb_bob with k3, rational_polynomial).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from . import camera
from .camera import INTRINSICS_NAMES, Lens, LensModel, make_lens
from .geometry import skew
from .unknowns import Layout, joint_layout

Array = NDArray[np.float64]

#: GTSAM's Cal3DS2: OpenCV's plumb_bob without k3
_DS2 = ("k1", "k2", "p1", "p2")


@dataclass(frozen=True)
class CameraModel:
    """The camera's unknowns: intrinsics and the lens coefficients the graph carries."""

    lens_model: LensModel | None = None
    lens_names: tuple[str, ...] = ()
    graph_class: str = "Cal3_S2"      # Cal3_S2 | Cal3DS2 | Cal3Fisheye | custom

    @property
    def size(self) -> int:
        return len(INTRINSICS_NAMES) + len(self.lens_names)

    @property
    def layout(self) -> Layout:
        return joint_layout(self.lens_names)

    def lens(self, cal: Array) -> Lens | None:
        """The lens of a camera vector (coefficients the graph does not carry are zero)."""
        if self.lens_model is None:
            return None
        full = np.zeros(self.lens_model.n)
        for k, name in enumerate(self.lens_names):
            full[self.lens_model.COEFFICIENTS.index(name)] = cal[len(INTRINSICS_NAMES) + k]
        return _cached_lens(self.lens_model.name, tuple(float(c) for c in full))

    def vector(self, K5: Array, lens: Lens | None) -> Array:
        """The camera vector of intrinsics and a lens (zeros where ``lens`` is None)."""
        out = np.zeros(self.size)
        out[:5] = K5
        if lens is not None and self.lens_model is not None:
            for k, name in enumerate(self.lens_names):
                out[5 + k] = lens.coefficients[lens.model.COEFFICIENTS.index(name)]
        return out

    def describe(self) -> str:
        return "pinhole" if self.lens_model is None else f"{self.lens_model.name} ({' '.join(self.lens_names)})"


PINHOLE = CameraModel()


def camera_prior(model: CameraModel, cam, estimate_lens: tuple[str, ...] = (),
                 lens_prior: dict[str, float] | None = None, lens_hold: dict[str, float] | None = None
                 ) -> tuple[Array | None, Array | None]:
    """The camera vector's prior mean and std-devs for the graph, from a dataset's ``camera``
    (``dataset.CameraPrior`` or None): its intrinsics and lens, each held (std 0) or a prior (its
    ``sigma``); ``inf`` where an entry is estimated without a prior (the intrinsics where there is
    no camera, the lens coefficients named in ``estimate_lens``); a zero-mean prior of the std-dev
    ``lens_prior[name]`` for a coefficient the dataset does not give (the lens as a nuisance), or
    that coefficient held at ``lens_hold[name]``; ``0`` where the model carries a coefficient it does not estimate (held at 0).  ``(None,
    None)``: no camera and no lens."""
    if cam is None and not model.lens_names:
        return None, None
    mean = np.zeros(model.size)
    sig = np.zeros(model.size)
    if cam is None:
        sig[:5] = np.inf
    else:
        mean[:5] = cam.intrinsics.vector()
        sig[:5] = 0.0 if cam.sigma is None else cam.sigma
    lens = None if cam is None else cam.lens
    for k, name in enumerate(model.lens_names):
        j = 5 + k
        if lens is not None and name in lens.model.COEFFICIENTS:
            c = lens.model.COEFFICIENTS.index(name)
            mean[j] = lens.coefficients[c]
            sig[j] = 0.0 if lens.sigma is None else lens.sigma[c]
        elif name in estimate_lens:
            sig[j] = np.inf
        elif lens_hold is not None and name in lens_hold:
            mean[j] = lens_hold[name]
        elif lens_prior is not None and name in lens_prior:
            sig[j] = lens_prior[name]
    return mean, sig


@lru_cache(maxsize=256)
def _cached_lens(model: str, coefficients: tuple[float, ...]) -> Lens:
    """A :class:`Lens` is immutable and its validation (the monotonic radius) costs about 10 ms:
    the per-station loops of the board pipeline ask for the same lens hundreds of times."""
    return make_lens(model, np.array(coefficients))


def camera_model(lens_model: LensModel | str | None, *, k3: bool = False) -> CameraModel:
    """The model for a lens: ``plumb_bob`` without ``k3`` in GTSAM's Cal3DS2, with it in the custom
    factor; ``equidistant`` in Cal3Fisheye; ``rational_polynomial`` in the custom factor."""
    if lens_model is None:
        return PINHOLE
    lm = camera.MODELS[lens_model] if isinstance(lens_model, str) else lens_model
    if lm.name == "plumb_bob" and not k3:
        return CameraModel(lm, _DS2, "Cal3DS2")
    if lm.name == "equidistant":
        return CameraModel(lm, lm.COEFFICIENTS, "Cal3Fisheye")
    return CameraModel(lm, lm.COEFFICIENTS, "custom")


def lens_camera_model(lens: Lens, estimated: NDArray[np.bool_] | None = None) -> CameraModel:
    """The model that carries a given lens (``estimated``: which coefficients are estimated, the
    lens' own flags by default): plumb_bob carries k3 only where it is set or estimated."""
    est = lens.estimated if estimated is None else estimated
    k3 = lens.name == "plumb_bob" and bool(lens.coefficients[4] != 0 or est[4])
    return camera_model(lens.model, k3=k3)


def camera_points(w_T_m: Array, m_T_c: Array, w_p: Array) -> Array:
    """(n, 3) the point in each station's camera frame [m]."""
    w_T_c = np.asarray(w_T_m) @ m_T_c
    R, t = w_T_c[:, :3, :3], w_T_c[:, :3, 3]
    return np.einsum("nji,nj->ni", R, np.asarray(w_p) - t)


def project(w_T_m: Array, m_T_c: Array, cal: Array, w_p: Array, model: CameraModel = PINHOLE) -> tuple[Array, Array]:
    """Pixels (n, 2) of the point ``w_p`` seen by the cameras ``w_T_m[i] @ m_T_c`` through the
    camera vector ``cal`` of ``model``, and its depth (n,) [m]."""
    c_p = camera_points(w_T_m, m_T_c, w_p)
    cal = np.asarray(cal, dtype=np.float64)
    return camera.project(c_p, cal[:5], model.lens(cal)), c_p[:, 2]


def jacobians(w_T_m: Array, m_T_c: Array, cal: Array, w_p: Array,
              model: CameraModel = PINHOLE) -> tuple[Array, Array]:
    """Analytic Jacobians of every station's pixel: ``J (n, 2, L)`` by the joint unknowns in the
    model's layout (hand-eye right tangent ``[rot; trans]``, camera vector, point) and
    ``B (n, 2, 6)`` by its own pose's right tangent (``w_T_m[i] Exp(delta)``).

    With ``c_p = m_T_c^-1 w_T_m^-1 w_p`` and ``m_p = w_T_m^-1 w_p``: ``d c_p = [c_p]x db - db_t``
    for the hand-eye, ``R_c^T ([m_p]x da - da_t)`` for the pose, ``R_wc^T dP`` for the point."""
    cal = np.asarray(cal, dtype=np.float64)
    w_T_m = np.asarray(w_T_m, dtype=np.float64)
    R_c = m_T_c[:3, :3]
    m_p = np.einsum("nji,nj->ni", w_T_m[:, :3, :3], np.asarray(w_p) - w_T_m[:, :3, 3])
    c_p = (m_p - m_T_c[:3, 3]) @ R_c
    lens = model.lens(cal)
    J_p, J_K, J_c = camera.project_jacobians(c_p, cal[:5], lens)
    n = len(c_p)
    lay = model.layout
    J = np.zeros((n, 2, lay.size))
    eye = np.broadcast_to(np.eye(3), (n, 3, 3))
    d_he = np.concatenate([skew(c_p), -eye], axis=2)                        # (n, 3, 6)
    J[:, :, lay.slice("hand_eye")] = J_p @ d_he
    J[:, :, lay.slice("intrinsics")] = J_K
    if lens is not None:
        cols = [lens.model.COEFFICIENTS.index(name) for name in model.lens_names]
        J[:, :, lay.slice("lens")] = J_c[:, :, cols]
    R_wc = w_T_m[:, :3, :3] @ R_c
    J[:, :, lay.slice("point")] = J_p @ np.swapaxes(R_wc, 1, 2)
    d_pose = np.einsum("ji,njk->nik", R_c, np.concatenate([skew(m_p), -eye], axis=2))
    return J, J_p @ d_pose


def board_jacobians(w_T_m: Array, m_T_c: Array, cal: Array, w_T_t: Array, p_t: Array,
                    model: CameraModel = PINHOLE) -> tuple[Array, Array]:
    """:func:`jacobians` of one station's board corners ``p_t (k, 3)`` (target frame): ``J (k, 2,
    L)`` in the board layout (hand-eye, camera, the board's right tangent ``[rot; trans]``) and
    ``B (k, 2, 6)`` by the station's pose (``w_T_m`` (4, 4)).  The board ``w_T_t Exp(b)`` moves a
    corner's world point by ``R_t (-[p_t]x db + db_t)``."""
    p_t = np.asarray(p_t, dtype=np.float64)
    w_p = p_t @ w_T_t[:3, :3].T + w_T_t[:3, 3]
    J, B = jacobians(np.repeat(np.asarray(w_T_m)[None], len(p_t), axis=0), m_T_c, cal, w_p, model)
    pt = model.layout.slice("point")
    eye = np.broadcast_to(np.eye(3), (len(p_t), 3, 3))
    d_board = np.einsum("ij,njk->nik", w_T_t[:3, :3], np.concatenate([-skew(p_t), eye], axis=2))
    Jb = np.concatenate([J[:, :, :pt.start], np.einsum("nap,npk->nak", J[:, :, pt], d_board)], axis=2)
    return Jb, B
