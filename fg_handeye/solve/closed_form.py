r"""The seed method's closed form (METHOD.md, steps 1 and 2), linear in the number of stations.

Notation (METHOD.md): the moving frame ``w_T_m[i]`` is ``base_T_flange[i]`` (eye-in-hand) or
``flange_T_base[i]`` (eye-to-hand); the unknown hand-eye pose is ``m_T_c``; the fixed point is
``w_p`` and projects as

.. math:: z_i m_i = M\,c_p[i], \qquad c_p[i] = (w\_T\_m[i]\; m\_T\_c)^{-1} w_p .

Step 1 uses the stations that differ from a reference station by a pure translation of the
moving frame and gives ``M`` and the rotation of ``m_T_c``; step 2 uses every station and gives
the translation of ``m_T_c``, the point and the depths ``z_i``.

Usable alone: :func:`closed_form` takes numpy arrays only.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from ..io.dataset import Intrinsics
from ..errors import DegenerateMotionError, InvalidInputError
from ..core.geometry import make_T, project_to_so3

log = logging.getLogger(__name__)

Array = NDArray[np.float64]

#: a station whose orientation is within this angle of the reference's is a translation station
TRANSLATION_TOL_RAD = np.radians(0.05)
#: a translation station's orientation may differ from the reference's by this many sigmas of
#: the robot's rotation noise (the 99.9 % quantile of the chi distribution with 3 dof is 4.03;
#: both poses carry noise: sqrt(2))
TRANSLATION_TOL_SIGMAS = 4.03 * np.sqrt(2.0)
#: rotation stations need at least this angle from the reference orientation to count
MIN_ROTATION_RAD = np.radians(0.5)
#: smallest ratio of the translations' 3rd to 1st singular value (1e-6: planar to 1 um per m)
MIN_TRANSLATION_SPAN = 1e-6
#: smallest spread of the rotation axes, (1 - cos(angle between axes)) / 2 (1e-6: about 0.16 deg)
MIN_AXIS_SPREAD = 1e-6
MIN_TRANSLATIONS = 5
MIN_ROTATIONS = 2


@dataclass(frozen=True, kw_only=True)
class Motions:
    """How the stations move relative to the reference station."""

    reference: int                 # index of the reference station (step 1's station 0)
    is_translation: NDArray[np.bool_]   # (n,) same orientation as the reference (reference included)
    is_rotation: NDArray[np.bool_]      # (n,) orientation differs by >= MIN_ROTATION_RAD
    angle_rad: Array               # (n,) rotation angle from the reference orientation
    notes: tuple[str, ...] = ()    # disagreements with the files' motion hints, etc.


@dataclass(frozen=True, kw_only=True)
class ClosedForm:
    """The closed-form estimate (the start of the refinement)."""

    m_T_camera: Array              # (4, 4) flange_T_camera or base_T_camera [m]
    intrinsics: Intrinsics
    w_p_point: Array               # (3,) base_p_point or flange_p_point [m]
    depths_m: Array                # (n,) z_i, depth of the point in each camera [m]
    motions: Motions
    translation_span: float = 0.0  # sigma_3 / sigma_1 of the translation vectors
    axis_spread: float = 0.0       # (1 - cos) of the worst axis pair equivalent, see classify
    notes: tuple[str, ...] = field(default=())


def classify_motions(w_R_m: Array, hints: list[str | None] | None = None,
                     ids: list[str] | None = None, *, tol_rad: float = TRANSLATION_TOL_RAD) -> Motions:
    """Classify stations from their orientations alone; the hints never decide.

    The reference is the first station of the largest group of stations that share one
    orientation (within ``tol_rad``); where several groups tie, the one holding the first station
    hinted ``translation``.  Each group is found with one vectorised pass, so the cost is
    O(n * groups tried); it stops as soon as the largest group found cannot be beaten.  A hint
    that disagrees with the poses is reported in ``notes``.

    Parameters
    ----------
    w_R_m : array, shape (n, 3, 3)
        Orientations of the moving frame.
    hints : list of str or None
        The dataset's ``motion`` hints (may be absent or wrong).
    ids : list of str
        Station ids, for the notes.
    tol_rad : float
        Two orientations closer than this are the same (a translation); poses read back from a
        robot are never exactly equal (:func:`translation_tolerance`).
    """
    n = len(w_R_m)
    ids = ids if ids is not None else [f"#{i}" for i in range(n)]
    hints = hints if hints is not None else [None] * n
    # rotation angle between stations i and j from quaternion-free traces: tr(Ri^T Rj)
    def angles_to(k: int) -> Array:
        tr = np.einsum("ij,nij->n", w_R_m[k], w_R_m)
        return np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0))

    hinted = [i for i, h in enumerate(hints) if h == "translation"]
    notes: list[str] = []
    unassigned = np.ones(n, dtype=bool)
    best: tuple[int, bool, int, Array] | None = None   # (size, holds the first hint, k, angles)
    while unassigned.any():
        k = int(np.argmax(unassigned))
        a = angles_to(k)
        members = a < tol_rad
        unassigned &= ~members
        key = (int(members.sum()), bool(hinted) and bool(members[hinted[0]]))
        if best is None or key > best[:2]:
            best = (*key, k, a)
        if best[0] > unassigned.sum():
            break
    ref, ang = best[2], best[3]
    if hinted and not ang[hinted[0]] < tol_rad:
        notes.append(f"the first station hinted 'translation' ({ids[hinted[0]]}) is not in the largest group of "
                     f"stations sharing one orientation: the reference is {ids[ref]} (from the poses)")
    is_t = ang < tol_rad
    is_r = ang >= max(MIN_ROTATION_RAD, tol_rad)
    wrong_t = [ids[i] for i in range(n) if hints[i] == "translation" and not is_t[i]]
    wrong_r = [ids[i] for i in range(n) if hints[i] in ("rotation",) and is_t[i]]
    if wrong_t:
        notes.append(f"motion hint 'translation' disagrees with the poses at {name_list(wrong_t)}: "
                     f"their orientation differs from the reference {ids[ref]}; treated as rotations")
    if wrong_r:
        notes.append(f"motion hint 'rotation' disagrees with the poses at {name_list(wrong_r)}: "
                     f"same orientation as the reference {ids[ref]}; treated as translations")
    return Motions(reference=int(ref), is_translation=is_t, is_rotation=is_r, angle_rad=ang,
                   notes=tuple(notes))


def translation_tolerance(robot_rotation_sigma_rad: float | None = None, tol_rad: float | None = None) -> float:
    """The angle within which two reported orientations count as the same (a translation).

    ``tol_rad`` (the user's ``--translation-tol-deg``) wins; else the larger of
    :data:`TRANSLATION_TOL_RAD` and :data:`TRANSLATION_TOL_SIGMAS` times the robot's rotation
    noise per axis (``robot_sigma.rotation_deg``)."""
    if tol_rad is not None:
        return float(tol_rad)
    robot = 0.0 if robot_rotation_sigma_rad is None else TRANSLATION_TOL_SIGMAS * robot_rotation_sigma_rad
    return float(max(TRANSLATION_TOL_RAD, robot))


def name_list(names: list[str], k: int = 5) -> str:
    head = ", ".join(names[:k])
    return head + (f" and {len(names) - k} more" if len(names) > k else "")


def _normaliser(uv: Array) -> Array:
    """Hartley normalisation: centre the pixels, mean distance sqrt(2)."""
    c = uv.mean(axis=0)
    s = np.sqrt(np.mean(np.sum((uv - c) ** 2, axis=1)) / 2.0)
    s = s if s > 0 else 1.0
    return np.array([[1 / s, 0, -c[0] / s], [0, 1 / s, -c[1] / s], [0, 0, 1]])


def step1_intrinsics_rotation(w_T_m: Array, uv_px: Array, ref: int, trans: Array) -> tuple[Array, Array, float]:
    """METHOD.md step 1: from pure translations, the intrinsics ``M`` and ``m_R_c``.

    The motions are checked (with the message a user needs) by :func:`check_motions`.

    Returns ``(M (3, 3), m_R_c (3, 3), translation_span)``.
    """
    idx = np.flatnonzero(trans)
    idx = idx[idx != ref]
    R0, t0 = w_T_m[ref, :3, :3], w_T_m[ref, :3, 3]
    b = -(w_T_m[idx, :3, 3] - t0) @ R0          # rows b_j = -R0^T (t_j - t_0), moving frame [m]
    sv = np.linalg.svd(b, compute_uv=False)
    span = float(sv[2] / sv[0]) if len(sv) == 3 and sv[0] > 0 else 0.0
    if len(idx) < MIN_TRANSLATIONS or span < MIN_TRANSLATION_SPAN:  # check_motions names the problem
        raise DegenerateMotionError(f"step 1 needs {MIN_TRANSLATIONS} translations spanning 3-D besides the "
                                    f"reference; see check_motions")
    L = float(np.sqrt(np.mean(np.sum(b**2, axis=1))))
    bn = b / L
    uv_all = uv_px[np.concatenate([[ref], idx])]
    N = _normaliser(uv_all)
    m = uv_all @ N[:2, :2].T + N[:2, 2]       # normalised pixels, row 0 = reference
    u0, v0 = m[0]
    u, v = m[1:, 0], m[1:, 1]
    j = len(idx)
    A = np.zeros((2 * j, 9))
    A[0::2, 0:3] = bn
    A[0::2, 6:9] = -u[:, None] * bn
    A[1::2, 3:6] = bn
    A[1::2, 6:9] = -v[:, None] * bn
    rhs = np.empty(2 * j)
    rhs[0::2] = u - u0
    rhs[1::2] = v - v0
    X, *_ = np.linalg.lstsq(A, rhs, rcond=None)
    Xs = X.reshape(3, 3) / L                  # = A0' / z0 (A0' = N M R^T)
    z0 = 1.0 / np.linalg.norm(Xs[2])
    A0 = z0 * Xs
    r3 = A0[2] / np.linalg.norm(A0[2])
    cy = A0[1] @ r3
    c = np.cross(A0[1], r3)
    fy = np.linalg.norm(c)
    r1 = c / fy
    r2 = np.cross(r3, r1)
    fx, s, cx = A0[0] @ r1, A0[0] @ r2, A0[0] @ r3
    Mn = np.array([[fx, s, cx], [0, fy, cy], [0, 0, 1.0]])
    M = np.linalg.solve(N, Mn)
    M /= M[2, 2]
    m_R_c = project_to_so3(np.stack([r1, r2, r3]).T)
    return M, m_R_c, span


def axis_spread(w_R_m: Array, ref: int, rot: Array) -> float:
    r"""How far the rotation axes are from all being parallel (0 = one common axis).

    With ``Q_i = R_ref^T R_i``, :math:`S = \sum (I - Q_i)^T (I - Q_i) = \sum 2(1-\cos\theta_i)
    (I - a_i a_i^T)`; its smallest eigenvalue over its trace-weight is ``(1 - cos(phi)) / 2`` for
    two equal rotations whose axes are ``phi`` apart, and 0 when all axes are parallel (the
    hand-eye translation along that axis is then undetermined).
    """
    Q = np.einsum("ji,njk->nik", w_R_m[ref], w_R_m[rot])
    D = np.eye(3) - Q
    S = np.einsum("nji,njk->ik", D, D)
    weight = np.trace(S) / 2.0
    return float(np.linalg.eigvalsh(S)[0] / weight) if weight > 0 else 0.0


def step2_translation_point(w_T_m: Array, uv_px: Array, M: Array, m_R_c: Array) -> tuple[Array, Array, Array]:
    r"""METHOD.md step 2: ``m_t_c``, ``w_p`` and the depths, in O(n).

    Each station gives :math:`w_p - R_i t - z_i d_i = t_i` with :math:`d_i = R_i R M^{-1} m_i`.
    Projecting each block onto the plane orthogonal to ``d_i`` eliminates ``z_i`` and leaves a
    6 x 6 normal system in ``(w_p, t)``; then ``z_i = d_i . (w_p - R_i t - t_i) / |d_i|^2``.
    """
    R, t = w_T_m[:, :3, :3], w_T_m[:, :3, 3]
    n = len(w_T_m)
    rays = np.linalg.solve(M, np.column_stack([uv_px, np.ones(n)]).T).T    # M^-1 m_i, camera frame
    d = np.einsum("nij,jk,nk->ni", R, m_R_c, rays)                          # world frame
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    P = np.eye(3) - d[:, :, None] * d[:, None, :]                           # (n, 3, 3)
    G = np.concatenate([np.broadcast_to(np.eye(3), (n, 3, 3)), -R], axis=2)  # (n, 3, 6)
    PG = P @ G
    H = np.einsum("nji,njk->ik", G, PG)
    g = np.einsum("nji,nj->i", PG, t)
    ev = np.linalg.eigvalsh(H)
    if ev[0] <= 1e-12 * ev[-1]:
        raise DegenerateMotionError(
            "the rotations do not determine the hand-eye translation and the point (rank-deficient "
            "step 2): rotate about at least two non-parallel axes")
    x = np.linalg.solve(H, g)
    w_p, m_t_c = x[:3], x[3:]
    r = w_p - np.einsum("nij,j->ni", R, m_t_c) - t
    rays_w = np.einsum("nij,jk,nk->ni", R, m_R_c, rays)
    z = np.einsum("ni,ni->n", rays_w, r) / np.einsum("ni,ni->n", rays_w, rays_w)
    return m_t_c, w_p, z


def closed_form(w_T_m: Array, uv_px: Array, *, ids: list[str] | None = None,
                hints: list[str | None] | None = None,
                translation_tol_rad: float = TRANSLATION_TOL_RAD) -> ClosedForm:
    """The closed-form estimate from the moving-frame poses and the observed pixels.

    Parameters
    ----------
    w_T_m : array, shape (n, 4, 4)
        Moving-frame poses: ``base_T_flange`` (eye-in-hand) or ``flange_T_base`` (eye-to-hand) [m].
    uv_px : array, shape (n, 2)
        The fixed point's pixel at each station (all finite: pass only the used stations).
    ids, hints : list
        Station ids and the dataset's motion hints (optional).

    Returns
    -------
    ClosedForm

    Raises
    ------
    DegenerateMotionError
        Too few translations (< 5 besides the reference), translations in one plane, fewer than 2
        rotations, rotations about one axis, or a point behind the camera.
    """
    w_T_m = np.asarray(w_T_m, dtype=np.float64)
    uv_px = np.asarray(uv_px, dtype=np.float64)
    if w_T_m.ndim != 3 or w_T_m.shape[1:] != (4, 4) or uv_px.shape != (len(w_T_m), 2):
        raise InvalidInputError(f"closed_form: expected (n, 4, 4) poses and (n, 2) pixels, got "
                                f"{w_T_m.shape} and {uv_px.shape}")
    if not np.all(np.isfinite(uv_px)):
        raise InvalidInputError("closed_form: pixels must be finite (pass only the used stations)")
    ids = ids if ids is not None else [f"#{i}" for i in range(len(w_T_m))]
    motions = classify_motions(w_T_m[:, :3, :3], hints, ids, tol_rad=translation_tol_rad)
    return solve(w_T_m, uv_px, motions, ids)


def check_motions(w_T_m: Array, motions: Motions) -> float:
    """Check, from the poses alone, that the motions can determine every unknown.

    Returns the rotation axes' spread (see :func:`axis_spread`).

    Raises
    ------
    DegenerateMotionError
        Fewer than 5 translations besides the reference, translations in one plane, fewer than 2
        rotations, or rotations all about one axis; the message says which motion is missing.
    """
    n_t = int(motions.is_translation.sum()) - 1
    if n_t < MIN_TRANSLATIONS:
        raise DegenerateMotionError(
            f"only {n_t} translation stations besides the reference, at least "
            f"{MIN_TRANSLATIONS} are needed (stations with the reference's flange orientation): "
            f"add pure translations of the flange")
    ref = motions.reference
    idx = np.flatnonzero(motions.is_translation)
    b = w_T_m[idx, :3, 3] - w_T_m[ref, :3, 3]
    sv = np.linalg.svd(b, compute_uv=False)
    if sv[0] <= 0 or sv[2] / sv[0] < MIN_TRANSLATION_SPAN:
        raise DegenerateMotionError(
            f"the {n_t} translations lie in one plane (or a line): they must span 3-D, including "
            f"motion along the viewing direction (singular values {sv[0]:.3g}, {sv[1]:.3g}, "
            f"{sv[2]:.3g} m)")
    n_rot = int(motions.is_rotation.sum())
    if n_rot < MIN_ROTATIONS:
        n_tiny = int((~motions.is_translation & ~motions.is_rotation).sum())
        tiny = (f"; {n_tiny} station(s) rotate by less than that and do not count: rotate by 20-40 deg"
                if n_tiny else "")
        raise DegenerateMotionError(
            f"only {n_rot} rotation station(s), at least {MIN_ROTATIONS} are needed, about "
            f"non-parallel axes (rotations of at least {np.degrees(MIN_ROTATION_RAD):g} deg "
            f"from the reference orientation){tiny}")
    spread = axis_spread(w_T_m[:, :3, :3], ref, motions.is_rotation)
    if spread < MIN_AXIS_SPREAD:
        raise DegenerateMotionError(
            f"the {n_rot} rotations are all about one axis: rotate about at least two non-parallel "
            f"axes (the hand-eye translation along a single axis is undetermined)")
    return spread


def solve(w_T_m: Array, uv_px: Array, motions: Motions, ids: list[str] | None = None) -> ClosedForm:
    """Steps 1 and 2 for already classified stations (the consensus start calls it on subsets).

    Raises
    ------
    DegenerateMotionError
        As :func:`closed_form`.
    """
    ids = ids if ids is not None else [f"#{i}" for i in range(len(w_T_m))]
    spread = check_motions(w_T_m, motions)
    M, m_R_c, span = step1_intrinsics_rotation(w_T_m, uv_px, motions.reference, motions.is_translation)
    m_t_c, w_p, z = step2_translation_point(w_T_m, uv_px, M, m_R_c)
    behind = np.flatnonzero(z <= 0)
    if len(behind):
        raise DegenerateMotionError(
            f"the closed form puts the point behind the camera at {name_list([ids[i] for i in behind])} "
            f"(depth {z[behind[0]]:.3g} m): the data are inconsistent with the setup or too noisy")
    return ClosedForm(m_T_camera=make_T(m_R_c, m_t_c), intrinsics=Intrinsics.from_K(M), w_p_point=w_p,
                      depths_m=z, motions=motions, translation_span=span, axis_spread=spread,
                      notes=motions.notes)
