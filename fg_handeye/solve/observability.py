"""What the capture determines, and how well: weak directions from the covariance.

After solving, the joint covariance (tangent at the estimate; hand-eye in the camera frame)
is examined block by block in the units users think in.  A direction whose 1-sigma exceeds
:data:`WEAK` makes the calibration succeed with a warning naming it, its 1-sigma, what it is
coupled with and what to add to the capture; one beyond :data:`UNDETERMINED` means the capture
does not determine it (exit code 3).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..io.dataset import Dataset, Setup, moving_frame
from ..errors import InvalidInputError
from ..core.projection import PINHOLE, CameraModel, camera_points, jacobians
from ..io.result import Calibration
from ..core.unknowns import Layout, block_indices, kind_of, user_units

Array = NDArray[np.float64]

#: 1-sigma above which a direction is reported as weak (lens: the 1-sigma displacement its
#: coefficient makes at the image corner, in px)
WEAK = {"rotation_deg": 1.0, "translation_mm": 10.0, "focal_rel": 0.02, "principal_rel": 0.03,
        "point_mm": 10.0, "lens_corner_px": 2.0}
#: 1-sigma above which the capture does not determine the direction at all.  (A lens coefficient
#: is never "undetermined" here: a poorly known one is named as weak, and its uncertainty is in
#: every other error bar; a singular one fails in the graph.)
UNDETERMINED = {"rotation_deg": 30.0, "translation_mm": 1000.0}
#: the words of a result's ``lens_choice`` where the lens is a nuisance carried with a prior
#: spanning real lenses (``lens_choice.auto_lens``): its coefficients are not named one by one as
#: weak; one note says where the capture cannot determine the lens and that matters
NUISANCE_LENS = "with a prior spanning real lenses"

_AXES = ("x", "y", "z")
_PRETTY = {"rx": "hand-eye rotation about camera x", "ry": "hand-eye rotation about camera y",
           "rz": "hand-eye rotation about the optical axis (camera z)",
           "tx": "hand-eye translation along camera x", "ty": "hand-eye translation along camera y",
           "tz": "hand-eye translation along the viewing direction (camera z)",
           "fx": "fx", "fy": "fy", "skew": "skew", "cx": "cx", "cy": "cy",
           "px": "point x", "py": "point y", "pz": "point z",
           "trx": "the board's rotation about its x axis", "try": "the board's rotation about its y axis",
           "trz": "the board's rotation about its normal (z)", "ttx": "the board's position along its x axis",
           "tty": "the board's position along its y axis", "ttz": "the board's position along its normal (z)"}


def pretty_name(name: str) -> str:
    return _PRETTY.get(name, f"lens coefficient {name}")


@dataclass(frozen=True, kw_only=True)
class Direction:
    """A least-determined direction of one block of the estimate."""

    block: str              # hand-eye rotation | hand-eye translation | intrinsics | point
    description: str        # e.g. "hand-eye rotation about the optical axis (camera z)"
    sigma: float            # 1-sigma along it, in ``unit``
    unit: str               # deg | mm | px
    vector: Array           # (L,) unit direction in the calibration's joint order (zeros outside the block)
    coupled: tuple[tuple[str, float], ...]   # (parameter, correlation) strongest partners
    advice: str
    weak: bool
    undetermined: bool = False

    def message(self) -> str:
        coupled = ""
        if self.coupled:
            coupled = "; coupled with " + ", ".join(f"{pretty_name(p)} (correlation {c:+.2f})" for p, c in self.coupled)
        return f"weak direction: {self.description}, 1 sigma {self.sigma:.3g} {self.unit}{coupled}. {self.advice}"


def _describe(v: Array, names: tuple[str, ...]) -> str:
    """Words for a unit vector over named axes: its dominant component(s)."""
    order = np.argsort(-np.abs(v))
    main = [names[order[0]]]
    if abs(v[order[1]]) > 0.45:
        main.append(names[order[1]])
    return " + ".join(main)


def _couplings(corr: Array, idx: list[int], v: Array, exclude: set[int], names: tuple[str, ...],
               k: int = 2) -> tuple[tuple[str, float], ...]:
    """Parameters outside the block most correlated with the block's direction ``v``."""
    # correlation of the scalar v . x_block with each other parameter
    c = np.nan_to_num(corr[np.ix_(idx, range(len(names)))])
    s = v @ np.nan_to_num(corr[np.ix_(idx, idx)]) @ v
    rho = (v @ c) / np.sqrt(max(s, 1e-300))
    cand = [(names[j], float(rho[j])) for j in np.argsort(-np.abs(rho)) if j not in exclude and abs(rho[j]) > 0.7]
    return tuple(cand[:k])


def _advice(main: list[tuple[str, float]], coupled: tuple[tuple[str, float], ...], setup: Setup, target: str) -> str:
    """The first piece of the report's advice (:func:`explain`) for a direction and its partners."""
    return explain(main + [(p, c) for p, c in coupled], Setup(setup), target)[1][0].capitalize() + "."


def target_noun(cal: Calibration) -> str:
    """What the calibration's camera saw, as the advice names it: "the board" or "the point"."""
    return "the board" if cal.w_T_target is not None else "the point"


def weak_blocks(cal: Calibration, image_size: tuple[int, int]) -> list[Direction]:
    """The least-determined direction of each block, weak or not (sorted: weakest first)."""
    target = target_noun(cal)
    if cal.covariance is None or not np.all(np.isfinite(cal.covariance)):
        return []
    C = cal.covariance
    order = tuple(cal.joint_order)
    L = len(order)
    sd = np.sqrt(np.maximum(np.diag(C), 1e-300))
    corr = C / np.outer(sd, sd)
    out: list[Direction] = []
    f = 0.5 * (cal.intrinsics.fx + cal.intrinsics.fy)
    blocks = [("hand-eye rotation", block_indices(order, "hand_eye_rotation"), np.degrees(1.0), "deg",
               WEAK["rotation_deg"], UNDETERMINED["rotation_deg"]),
              ("hand-eye translation", block_indices(order, "hand_eye_translation"), 1e3, "mm",
               WEAK["translation_mm"], UNDETERMINED["translation_mm"]),
              ("point", block_indices(order, "point"), 1e3, "mm", WEAK["point_mm"], None)]
    for block, idx, scale, unit, weak, undetermined in blocks:
        if not idx:    # a board calibration has no point
            continue
        w, V = np.linalg.eigh(C[np.ix_(idx, idx)])
        v = V[:, -1] * np.sign(V[np.argmax(np.abs(V[:, -1])), -1])
        sigma = float(np.sqrt(max(w[-1], 0.0)) * scale)
        names = tuple(order[i] for i in idx)
        axis = _describe(v, tuple(a[-1] for a in names))
        if block == "point":
            desc = f"the point along {cal.setup.point_frame} {axis}"
        else:
            desc = " + ".join(pretty_name(order[idx[_AXES.index(a)]]) for a in axis.split(" + "))
        vec = np.zeros(L)
        vec[idx] = v
        coupled = _couplings(corr, idx, v, set(idx), order)
        main = [(names[k], float(v[k])) for k in np.argsort(-np.abs(v)) if abs(v[k]) > 0.45]
        out.append(Direction(block=block, description=desc, sigma=sigma, unit=unit, vector=vec,
                             coupled=coupled, advice=_advice(main, coupled, cal.setup, target), weak=sigma > weak,
                             undetermined=undetermined is not None and sigma > undetermined))
    # intrinsics, per parameter (relative to the focal length / the image size)
    w_img, h_img = image_size
    for j in block_indices(order, "intrinsics"):
        name = order[j]
        if name == "skew":
            continue
        rel = sd[j] / (f if name in ("fx", "fy") else (w_img if name == "cx" else h_img))
        lim = WEAK["focal_rel"] if name in ("fx", "fy") else WEAK["principal_rel"]
        vec = np.zeros(L)
        vec[j] = 1.0
        coupled = _couplings(corr, [j], np.ones(1), {j}, order)
        out.append(Direction(block="intrinsics", description=name, sigma=float(sd[j]), unit="px", vector=vec,
                             coupled=coupled, advice=_advice([(name, 1.0)], coupled, cal.setup, target),
                             weak=bool(rel > lim)))
    # the lens, per estimated coefficient: its 1-sigma as a displacement at the image corner
    if cal.lens is not None and NUISANCE_LENS not in (cal.lens_choice or ""):
        est = cal.lens_estimated if cal.lens_estimated is not None else np.zeros(cal.lens.model.n, bool)
        corner = _corner_sensitivity(cal, image_size)
        for k, (name, e) in enumerate(zip(cal.lens.model.COEFFICIENTS, est)):
            if not e or name not in order:
                continue
            j = order.index(name)
            px = float(sd[j] * corner[k])
            vec = np.zeros(L)
            vec[j] = 1.0
            coupled = _couplings(corr, [j], np.ones(1), {j}, order)
            out.append(Direction(
                block="lens", description=f"the lens coefficient {name} (1 sigma {sd[j]:.3g}; at the image corner)",
                sigma=px, unit="px", vector=vec, coupled=coupled,
                advice=_advice([(name, 1.0)], coupled, cal.setup, target), weak=px > WEAK["lens_corner_px"]))
    out.sort(key=lambda d: (not d.undetermined, not d.weak, -d.sigma))
    return out


def _corner_sensitivity(cal: Calibration, image_size: tuple[int, int]) -> Array:
    """(m,) how far the image corner moves per unit of each lens coefficient [px]."""
    from ..core.camera import project_jacobians, undistort_pixels

    w, h = image_size
    K5 = cal.intrinsics.vector()
    corners = np.array([[0.0, 0.0], [w - 1.0, 0.0], [0.0, h - 1.0], [w - 1.0, h - 1.0]])
    ideal, _ = undistort_pixels(corners, K5, cal.lens)
    ok = np.all(np.isfinite(ideal), axis=1)
    if not ok.any():   # an estimated lens that folds before the corner: at the corner's ideal ray
        ideal, ok = corners, np.ones(len(corners), dtype=bool)
    fx, fy, s, cx, cy = K5
    y = (ideal[ok, 1] - cy) / fy
    x = (ideal[ok, 0] - cx - s * y) / fx
    p = np.stack([x, y, np.ones_like(x)], axis=1)
    _, _, J_c = project_jacobians(p, K5, cal.lens)
    return np.max(np.linalg.norm(J_c, axis=1), axis=0)


def jacobian(w_T_m: Array, m_T_c: Array, K: Array, w_p: Array, model: CameraModel = PINHOLE) -> Array:
    """(n, 2, L) Jacobian of each station's pixel by the joint unknowns in ``model``'s layout
    [hand-eye (right tangent), camera (intrinsics, lens), point], station poses held fixed
    (analytic: :func:`projection.jacobians`)."""
    return jacobians(w_T_m, m_T_c, K, w_p, model)[0]


def pose_jacobian(w_T_m: Array, m_T_c: Array, K: Array, w_p: Array, model: CameraModel = PINHOLE) -> Array:
    """(n, 2, 6) Jacobian of each station's pixel by its own pose's tangent ``delta_i``
    (``w_T_m[i] Exp(delta_i)``, right perturbation, [rot; trans] in rad and m)."""
    return jacobians(w_T_m, m_T_c, K, w_p, model)[1]


def information(w_T_m: Array, m_T_c: Array, K: Array, w_p: Array, sigma_px: float,
                model: CameraModel = PINHOLE) -> Array:
    """Information matrix (L, L) of the joint unknowns, station poses held fixed."""
    J = jacobian(w_T_m, m_T_c, K, w_p, model)
    J = J.reshape(-1, J.shape[2])
    return J.T @ J / sigma_px**2


def least_determined(H: Array, layout: Layout | None = None) -> str:
    """Words for the least-determined direction of an information matrix, in user units."""
    from ..core.unknowns import PINHOLE as _PINHOLE_LAYOUT

    names = (layout or _PINHOLE_LAYOUT).names
    D = np.diag(user_units(names))
    w, V = np.linalg.eigh(D @ H @ D)
    v = V[:, 0]
    order = np.argsort(-np.abs(v))
    parts = [pretty_name(names[j]) for j in order[:3] if abs(v[j]) > 0.3]
    return " coupled with ".join(parts) if parts else pretty_name(names[order[0]])


# ---------------------------------------------------------------------- joint analysis (the report)

def unit_scale(names: tuple[str, ...]) -> Array:
    """Unit-normalised parameterisation: 1 unit = 1 deg (rotations), 1 mm (translations), 1 px,
    0.001 of a lens coefficient (multiply a parameter by this)."""
    return 1.0 / user_units(names)


def joint_covariance(cal: Calibration) -> tuple[Array, bool]:
    """The joint covariance in ``cal.joint_order``, and whether it is the real joint one (else the
    blocks on the diagonal: a result file without ``joint_covariance``)."""
    if cal.covariance is not None:
        C = np.asarray(cal.covariance, dtype=np.float64)
        return 0.5 * (C + C.T), True
    order = tuple(cal.joint_order)
    C = np.zeros((len(order), len(order)))
    for block, M in (("hand_eye_rotation", None), ("intrinsics", cal.cov_intrinsics), ("point", cal.cov_w_p_point)):
        if M is not None:
            idx = block_indices(order, block)
            C[np.ix_(idx, idx)] = M
    idx = block_indices(order, "hand_eye_rotation") + block_indices(order, "hand_eye_translation")
    C[np.ix_(idx, idx)] = cal.cov_m_T_camera
    return C, False


#: a std-dev below this (rad, m or px) means "held fixed": graph.py holds a variable with a prior
#: of 1e-8, and no estimate of this problem is known to 1e-7 rad, 0.1 um or 1e-7 px
FIXED_STD = 1e-7


def free_parameters(C: Array) -> NDArray[np.bool_]:
    """Parameters that were estimated (intrinsics held fixed by a tight prior are not)."""
    return np.sqrt(np.clip(np.diag(C), 0, None)) > FIXED_STD


def correlation(C: Array) -> Array:
    """Correlation matrix; NaN rows/columns for parameters held fixed."""
    s = np.sqrt(np.clip(np.diag(C), 0, None))
    with np.errstate(divide="ignore", invalid="ignore"):
        R = C / np.outer(s, s)
    R[~np.isfinite(R)] = np.nan
    fixed = ~free_parameters(C)
    R[fixed, :] = np.nan
    R[:, fixed] = np.nan
    return R


def _phrases(setup: Setup) -> dict[str, str]:
    pf = setup.point_frame
    return {
        "rx": "the hand-eye tilt about the camera x axis, which moves the image up/down",
        "ry": "the hand-eye pan about the camera y axis, which moves the image sideways",
        "rz": "the hand-eye roll about the optical axis",
        "tx": "the hand-eye translation along the camera x axis",
        "ty": "the hand-eye translation along the camera y axis",
        "tz": "the hand-eye translation along the optical axis (depth)",
        "fx": "the focal length fx", "fy": "the focal length fy", "skew": "the skew",
        "cx": "the principal point cx", "cy": "the principal point cy",
        "px": f"the point's x in {pf}", "py": f"the point's y in {pf}", "pz": f"the point's z in {pf}",
    } | {name: f"the lens coefficient {name}" for name in ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")} | {
        name: _PRETTY[name] for name in ("trx", "try", "trz", "ttx", "tty", "ttz")}


@dataclass(frozen=True)
class WeakDirection:
    """One eigen-direction of the information matrix (unit-normalised parameters)."""

    sigma: float                       # 1-sigma along the direction [normalised units]
    vector: Array                      # (L,) unit eigenvector, NaN-free, zero for fixed parameters
    dominant: tuple[tuple[str, float], ...]  # (name, component) carrying most of the direction
    meaning: str                       # what it is physically, in words
    advice: tuple[str, ...]            # what to add to the capture
    moves: tuple[tuple[str, float], ...] = ()  # one sigma along it, per dominant parameter, in deg/mm/px
    units: str = "pixel"               # the normalisation (see weak_directions)


def _dominant(v: Array, names: tuple[str, ...], energy: float = 0.9, max_n: int = 4) -> list[tuple[str, float]]:
    order = np.argsort(-np.abs(v))
    out, acc = [], 0.0
    for k in order:
        if len(out) >= max_n or (acc >= energy and len(out) >= 1):
            break
        if v[k] ** 2 < 0.04 and out:
            break
        out.append((names[k], float(v[k])))
        acc += v[k] ** 2
    return out


_PERP = {"tx": "y (pan) and z (roll)", "ty": "x (tilt) and z (roll)", "tz": "x (tilt) and y (pan)"}


def explain(dominant: list[tuple[str, float]], setup: Setup, target: str = "the point") -> tuple[str, list[str]]:
    """Words for a weak direction from its dominant components, and rule-based capture advice
    (``target``: what the camera sees, "the point" or "the board")."""
    ph = _phrases(setup)
    names = [n for n, _ in dominant]
    sign = {n: c for n, c in dominant}
    s = set(names)
    if len(dominant) == 1:
        meaning = f"{ph[names[0]]} is poorly determined on its own"
    else:
        a, b = names[0], names[1]
        how = "moving together" if sign[a] * sign[b] > 0 else "moving in opposite directions"
        meaning = f"{ph[a]} is coupled with {ph[b]} ({how})"
        if len(names) > 2:
            meaning += ", and with " + ", ".join(ph[n] for n in names[2:])
    why, advice = [], []
    focal, depth = s & {"fx", "fy"}, s & {"tz", "px", "py", "pz"}
    if focal and depth:
        why.append(f"a longer focal length with the camera farther from {target} gives nearly the same "
                   "pixels: the capture has too little motion along the viewing direction")
        advice.append("add translation stations along the viewing direction (towards and away from the "
                      "point, by 20-30 % of the distance or more), and vary the distance of the rotation stations")
    elif focal:
        why.append(f"the focal length is fixed only by how far {target} moves in the image per millimetre of "
                   "motion")
        advice.append(f"add translation stations that move {target} across a large part of the image, "
                      "and along the viewing direction")
    if "rz" in s and s & {"cx", "cy"}:
        why.append("a roll about the optical axis moves the image like a shift of the principal point "
                   f"when {target} stays near one place in the image")
        advice.append(f"place {target} at many image positions, the corners included, and add rotations "
                      "about the optical axis (roll) of 30 deg or more")
    if ("rx" in s and "cy" in s) or ("ry" in s and "cx" in s):
        why.append("tilting the camera moves the image like a shift of the principal point: "
                   "the principal point and the hand-eye rotation are nearly confounded")
        advice.append(f"add rotation stations about axes perpendicular to the optical axis that view {target} "
                      f"from directions 30-40 deg apart, and spread {target} over the whole image")
    if s & {"rx", "ry"} and s & {"tx", "ty"}:
        why.append("a small tilt of the camera is confused with a small sideways shift")
        advice.append("use larger rotations and more depth variation")
    for t in ("tx", "ty", "tz"):
        if t in s:
            why.append(f"the hand-eye translation along the camera {t[1]} axis is seen only through "
                       f"rotations about the other two axes")
            advice.append(f"add rotation stations about the camera {_PERP[t]} axes, with larger angles "
                          f"(30 deg or more)")
    if s & {"px", "py", "pz"} and not (focal and depth):
        why.append(f"{target} is triangulated from a narrow spread of viewing directions")
        advice.append(f"view {target} from more widely spread directions")
    if s & {"k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6"}:
        why.append(f"the lens shows only where {target} lands far from the image centre: a point that stays "
                   "near the centre says nothing of the distortion")
        advice.append(f"spread {target} over the whole image, the corners and edges included")
    if "skew" in s:
        why.append("skew is weakly observable from a single point")
        advice.append("most cameras have zero skew: give a camera prior (camera: skew 0, sigma ~0.1 px)")
    advice.append("more stations: every standard deviation falls about as 1/sqrt(number of stations)")
    if why:
        meaning += ": " + "; ".join(why)
    # de-duplicate, keep order
    seen, uniq = set(), []
    for a in advice:
        if a not in seen:
            seen.add(a)
            uniq.append(a)
    return meaning, uniq


def median_depth(cal: Calibration, dataset: Dataset | None) -> float | None:
    """Median distance camera-point over the used stations [m], or None without a dataset."""
    if dataset is None:
        return None
    used = {s.id for s in cal.stations if s.used}
    b_T_f = np.stack([s.base_T_flange for s in dataset.stations if s.id in used] or
                     [s.base_T_flange for s in dataset.stations])
    w_T_m = moving_frame(dataset.setup, b_T_f)
    c_p = camera_points(w_T_m, cal.m_T_camera, cal.w_p_point)
    depth = c_p[:, 2]
    d = float(np.median(depth))
    return d if math.isfinite(d) and d > 0 else None


def pixel_scale(cal: Calibration, depth_m: float) -> Array:
    """Per-parameter scale to pixel-equivalent units: how many pixels the point moves in the image
    for a unit change, to first order: ``f`` px per rad of rotation, ``f / depth`` px per m of
    translation (hand-eye and point), 1 for the intrinsics, ``f`` for a lens coefficient (its
    effect at a normalised radius of 1; f = the mean focal length)."""
    f = 0.5 * (abs(cal.intrinsics.fx) + abs(cal.intrinsics.fy))
    per_kind = {"rotation": f, "translation": f / depth_m, "pixel": 1.0, "coefficient": f, "position": f / depth_m}
    return np.array([per_kind[kind_of(n)] for n in cal.joint_order])


def weak_directions(cal: Calibration, n: int = 3, *, depth_m: float | None = None,
                    units: str = "pixel") -> list[WeakDirection]:
    """The ``n`` least-determined directions of the estimate.

    The joint covariance is expressed in unit-normalised parameters ``C' = S C S`` and the
    information matrix ``C'^-1`` is decomposed; its smallest eigenvalues ``lambda`` are the
    directions the data constrains least, ``1 / sqrt(lambda)`` their standard deviation.

    ``units="pixel"`` (default): 1 unit of every parameter moves the point by about one pixel in the
    image (rotations scaled by the focal length ``f``, translations by ``f / depth_m``, intrinsics
    in px), so that a coupling between, say, a 0.3 deg rotation and a 5 px principal point shift
    shows as the balanced pair it is.  ``units="deg_mm_px"``: 1 unit = 1 deg, 1 mm or 1 px.
    ``depth_m`` is the typical camera-point distance (0.5 m if not given).  Fixed parameters (zero
    variance) are left out.  The hand-eye tangent is ``[rx, ry, rz, tx, ty, tz]`` (rotation about and
    translation along the camera's own axes; right perturbation).
    """
    C, _ = joint_covariance(cal)
    free = free_parameters(C)
    idx = np.flatnonzero(free)
    if units == "pixel":
        scale = pixel_scale(cal, depth_m if depth_m else 0.5)
    elif units == "deg_mm_px":
        scale = unit_scale(tuple(cal.joint_order))
    else:
        raise InvalidInputError(f"weak_directions: units must be 'pixel' or 'deg_mm_px', got {units!r}")
    S = scale[idx]
    Cn = C[np.ix_(idx, idx)] * np.outer(S, S)
    vals, vecs = np.linalg.eigh(0.5 * (Cn + Cn.T))
    vals = np.clip(vals, 1e-300, None)
    info_vals = 1.0 / vals              # eigenvalues of the information matrix, same eigenvectors
    order = np.argsort(info_vals)       # least information first
    pnames = tuple(cal.joint_order)
    names = tuple(pnames[k] for k in idx)
    ref_scale = unit_scale(pnames)
    out = []
    for j in order[:n]:
        v = vecs[:, j]
        if v[np.argmax(np.abs(v))] < 0:
            v = -v
        full = np.zeros(len(pnames))
        full[idx] = v
        sigma = float(1.0 / math.sqrt(info_vals[j]))
        dom = _dominant(v, names)
        meaning, advice = explain(dom, Setup(cal.setup), target_noun(cal))
        # one sigma along the direction, back in deg / mm / px
        moves = tuple((nm, float(c * sigma / scale[pnames.index(nm)] * ref_scale[pnames.index(nm)]))
                      for nm, c in dom)
        out.append(WeakDirection(sigma=sigma, vector=full, dominant=tuple(dom), meaning=meaning,
                                 advice=tuple(advice), moves=moves, units=units))
    return out


