"""What the capture determines, and how well: weak directions from the covariance.

After solving, the joint covariance (tangent at the estimate; hand-eye in the camera frame)
is examined block by block in the units users think in.  A direction whose 1-sigma exceeds
:data:`WEAK` makes the calibration succeed with a warning naming it, its 1-sigma, what it is
coupled with and what to add to the capture; one beyond :data:`UNDETERMINED` means the capture
does not determine it (exit code 3).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .geometry import exp_se3, project_point
from .result import JOINT_ORDER, Calibration

Array = NDArray[np.float64]

#: 1-sigma above which a direction is reported as weak
WEAK = {"rotation_deg": 1.0, "translation_mm": 10.0, "focal_rel": 0.02, "principal_rel": 0.03,
        "point_mm": 10.0}
#: 1-sigma above which the capture does not determine the direction at all
UNDETERMINED = {"rotation_deg": 30.0, "translation_mm": 1000.0}

_AXES = ("x", "y", "z")
_PRETTY = {"rx": "hand-eye rotation about camera x", "ry": "hand-eye rotation about camera y",
           "rz": "hand-eye rotation about the optical axis (camera z)",
           "tx": "hand-eye translation along camera x", "ty": "hand-eye translation along camera y",
           "tz": "hand-eye translation along the viewing direction (camera z)",
           "fx": "fx", "fy": "fy", "skew": "skew", "cx": "cx", "cy": "cy",
           "px": "point x", "py": "point y", "pz": "point z"}


@dataclass(frozen=True, kw_only=True)
class Direction:
    """A least-determined direction of one block of the estimate."""

    block: str              # hand-eye rotation | hand-eye translation | intrinsics | point
    description: str        # e.g. "hand-eye rotation about the optical axis (camera z)"
    sigma: float            # 1-sigma along it, in ``unit``
    unit: str               # deg | mm | px
    vector: Array           # (14,) unit direction in JOINT_ORDER (zeros outside the block)
    coupled: tuple[tuple[str, float], ...]   # (parameter, correlation) strongest partners
    advice: str
    weak: bool
    undetermined: bool = False

    def message(self) -> str:
        coupled = ""
        if self.coupled:
            coupled = "; coupled with " + ", ".join(f"{_PRETTY[p]} (correlation {c:+.2f})" for p, c in self.coupled)
        return f"weak direction: {self.description}, 1 sigma {self.sigma:.3g} {self.unit}{coupled}. {self.advice}"


def _describe(v: Array, names: tuple[str, ...]) -> str:
    """Words for a unit vector over named axes: its dominant component(s)."""
    order = np.argsort(-np.abs(v))
    main = [names[order[0]]]
    if abs(v[order[1]]) > 0.45:
        main.append(names[order[1]])
    return " + ".join(main)


def _couplings(corr: Array, idx: list[int], v: Array, exclude: set[int], k: int = 2) -> tuple[tuple[str, float], ...]:
    """Parameters outside the block most correlated with the block's direction ``v``."""
    # correlation of the scalar v . x_block with each other parameter
    c = corr[np.ix_(idx, range(14))]
    s = v @ corr[np.ix_(idx, idx)] @ v
    rho = (v @ c) / np.sqrt(max(s, 1e-300))
    cand = [(JOINT_ORDER[j], float(rho[j])) for j in np.argsort(-np.abs(rho)) if j not in exclude and abs(rho[j]) > 0.7]
    return tuple(cand[:k])


def _advice(block: str, axis: str) -> str:
    if block == "hand-eye rotation":
        return ("Add translation stations with larger 3-D motions, including along the viewing direction, "
                "that move the point across the image, or more stations.")
    if block == "hand-eye translation":
        perp = {"x": "y and z", "y": "x and z", "z": "x and y"}[axis]
        return (f"Add rotations about the camera's {perp} axes, with larger angles (20-40 deg), "
                f"and view the point from more varied directions.")
    if block == "intrinsics":
        if axis in ("fx", "fy"):
            return "Add translations along the viewing direction (depth changes of 20 % or more)."
        return "Add stations that move the point across the whole image, and rotations about the optical axis."
    return "View the point from more varied directions and distances."


def weak_directions(cal: Calibration, image_size: tuple[int, int]) -> list[Direction]:
    """The least-determined direction of each block, weak or not (sorted: weakest first)."""
    if cal.covariance is None or not np.all(np.isfinite(cal.covariance)):
        return []
    C = cal.covariance
    sd = np.sqrt(np.maximum(np.diag(C), 1e-300))
    corr = C / np.outer(sd, sd)
    out: list[Direction] = []
    f = 0.5 * (cal.intrinsics.fx + cal.intrinsics.fy)
    blocks = [("hand-eye rotation", [0, 1, 2], np.degrees(1.0), "deg", WEAK["rotation_deg"], UNDETERMINED["rotation_deg"]),
              ("hand-eye translation", [3, 4, 5], 1e3, "mm", WEAK["translation_mm"], UNDETERMINED["translation_mm"]),
              ("point", [11, 12, 13], 1e3, "mm", WEAK["point_mm"], None)]
    for block, idx, scale, unit, weak, undetermined in blocks:
        w, V = np.linalg.eigh(C[np.ix_(idx, idx)])
        v = V[:, -1] * np.sign(V[np.argmax(np.abs(V[:, -1])), -1])
        sigma = float(np.sqrt(max(w[-1], 0.0)) * scale)
        names = tuple(JOINT_ORDER[i] for i in idx)
        axis = _describe(v, tuple(a[-1] for a in names))
        if block == "point":
            desc = f"the point along {cal.setup.point_frame} {axis}"
        else:
            desc = " + ".join(_PRETTY[JOINT_ORDER[idx[_AXES.index(a)]]] for a in axis.split(" + "))
        vec = np.zeros(14)
        vec[idx] = v
        out.append(Direction(block=block, description=desc, sigma=sigma, unit=unit, vector=vec,
                             coupled=_couplings(corr, idx, v, set(idx)),
                             advice=_advice(block, axis.split(" + ")[0]), weak=sigma > weak,
                             undetermined=undetermined is not None and sigma > undetermined))
    # intrinsics, per parameter (relative to the focal length / the image size)
    w_img, h_img = image_size
    for j, name in zip(range(6, 11), ("fx", "fy", "skew", "cx", "cy")):
        if name == "skew":
            continue
        rel = sd[j] / (f if name in ("fx", "fy") else (w_img if name == "cx" else h_img))
        lim = WEAK["focal_rel"] if name in ("fx", "fy") else WEAK["principal_rel"]
        vec = np.zeros(14)
        vec[j] = 1.0
        out.append(Direction(block="intrinsics", description=name, sigma=float(sd[j]), unit="px", vector=vec,
                             coupled=_couplings(corr, [j], np.ones(1), {j}),
                             advice=_advice("intrinsics", name), weak=bool(rel > lim)))
    out.sort(key=lambda d: (not d.undetermined, not d.weak, -d.sigma))
    return out


#: one "user unit" per parameter of JOINT_ORDER: 1 deg, 1 mm, 1 px, 1 mm
_USER_UNIT = np.r_[[np.radians(1.0)] * 3, [1e-3] * 3, [1.0] * 5, [1e-3] * 3]


def jacobian(w_T_m: Array, m_T_c: Array, K: Array, w_p: Array) -> Array:
    """(n, 2, 14) Jacobian of each station's pixel by [hand-eye (right tangent), intrinsics,
    point], station poses held fixed; central differences (numpy only, O(n))."""
    def residual(x: Array) -> Array:
        uv, _ = project_point(w_T_m, m_T_c @ exp_se3(x[:6]), K + x[6:11], w_p + x[11:14])
        return uv.ravel()

    x0 = np.zeros(14)
    J = np.empty((2 * len(w_T_m), 14))
    for j in range(14):
        h = 1e-6 * (_USER_UNIT[j] / 1e-3 if j < 6 or j >= 11 else 1.0)
        e = np.zeros(14)
        e[j] = h
        J[:, j] = (residual(x0 + e) - residual(x0 - e)) / (2 * h)
    return J.reshape(len(w_T_m), 2, 14)


def information(w_T_m: Array, m_T_c: Array, K: Array, w_p: Array, sigma_px: float) -> Array:
    """Information matrix (14, 14) of [hand-eye, intrinsics, point], station poses held fixed."""
    J = jacobian(w_T_m, m_T_c, K, w_p).reshape(-1, 14)
    return J.T @ J / sigma_px**2


def least_determined(H: Array) -> str:
    """Words for the least-determined direction of an information matrix, in user units."""
    D = np.diag(_USER_UNIT)
    w, V = np.linalg.eigh(D @ H @ D)
    v = V[:, 0]
    order = np.argsort(-np.abs(v))
    parts = [_PRETTY[JOINT_ORDER[j]] for j in order[:3] if abs(v[j]) > 0.3]
    return " coupled with ".join(parts) if parts else _PRETTY[JOINT_ORDER[order[0]]]
