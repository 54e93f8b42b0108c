"""Where does the UR5 capture's robot error live?  Noise models compared on the real capture.

The capture's corners fit each station's camera pose to about 0.005 deg (0.12 px over 99
corners), far below the robot's error, so the question can be asked in pose space: each
station's flange pose as its corners say it (``base_T_target @ camera_T_target[i]^-1 @
flange_T_camera^-1``, camera_T_target from PnP through calibrateCamera's camera on all 20
stations) against the reported one, the pose residual ``d_i`` (flange tangent, right
perturbation).  Each model is a covariance of the stacked ``d`` (its hyperparameters by
restricted maximum likelihood, the hand-eye and board as fixed effects by generalised least
squares, alternated):

- ``flange iso``: independent per station, per-axis rotation / translation (fg_handeye's
  variance components before; ``robot_sigma``);
- ``flange axis``: independent, each of the six flange-tangent axes its own variance;
- ``base iso``: independent, a rotation / translation error in the base frame (a rotation at the
  base moves the flange by ``|t| x angle``);
- ``camera iso``: independent, in the camera frame (a rotation about the camera centre);
- ``smooth``: fg_handeye/core/robot_error.py, a Gaussian process over flange poses plus an
  independent part.

Per model: the restricted negative log-likelihood (lower is better; the number of
hyperparameters beside it), the hand-eye's difference from the author's result, and the
leave-one-out prediction error (px, RMS over all corners of all stations; the hand-eye and board
refitted without the station, the hyperparameters those of all stations), at the reported pose
and, for ``smooth``, at the pose the model expects (kriged from the other stations' errors).

    python benchmarks/robot_models.py [--data ../shared/datasets/ur5_checkerboard_chjohnkim]
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy.optimize import minimize

from fg_handeye.core import robot_error
from fg_handeye.io.folder_import import import_folder
from fg_handeye.core.geometry import adjoint, exp_se3, inv_T, log_se3, make_T, pose_error, quat_xyzw_to_matrix
from fg_handeye.core.target import Checkerboard
from fg_handeye.vision.board import detect_dataset_boards
from fg_handeye.vision.opencv_handeye import calibrate_camera, opencv_methods, predict_corners, solve_pnp

ROOT = Path(__file__).resolve().parents[1]
DEFAULT = ROOT / ".." / "shared" / "datasets" / "ur5_checkerboard_chjohnkim"
if not DEFAULT.is_dir():   # a git worktree: /work/wt/NAME
    DEFAULT = ROOT.parents[1] / "shared" / "datasets" / "ur5_checkerboard_chjohnkim"
AUTHOR = make_T(quat_xyzw_to_matrix([-0.513082, 0.495940, 0.497788, 0.492948]), [0.336266, -0.464124, 0.025891])


class Problem:
    def __init__(self, F: np.ndarray, CT: np.ndarray) -> None:
        self.F, self.CT = F, CT

    def residuals(self, X: np.ndarray, B: np.ndarray, idx: list[int]) -> tuple[np.ndarray, np.ndarray]:
        """d (n, 6) flange tangent and its design A (6n, 12) by X, B (right tangents)."""
        G = B @ inv_T(self.CT[idx]) @ inv_T(X)
        d = np.stack([log_se3(inv_T(self.F[i]) @ G[k]) for k, i in enumerate(idx)])
        A = np.zeros((6 * len(idx), 12))
        for k in range(len(idx)):
            A[6 * k:6 * k + 6, :6] = -adjoint(X)
            A[6 * k:6 * k + 6, 6:] = adjoint(inv_T(G[k]) @ B)
        return d, A

    def gls(self, S: np.ndarray, X: np.ndarray, B: np.ndarray, idx: list[int]) -> tuple[np.ndarray, np.ndarray]:
        W = np.linalg.inv(np.linalg.cholesky(S))
        for _ in range(30):
            d, A = self.residuals(X, B, idx)
            step = np.linalg.lstsq(W @ A, -(W @ d.ravel()), rcond=None)[0]
            X, B = X @ exp_se3(step[:6]), B @ exp_se3(step[6:])
            if np.abs(step).max() < 1e-12:
                break
        return X, B


def _frame_maps(F: np.ndarray, frame: str, X: np.ndarray) -> np.ndarray:
    """(n, 6, 6) M_i with d_flange = M_i e_i for an error e_i in ``frame``'s tangent."""
    if frame == "flange":
        return np.broadcast_to(np.eye(6), (len(F), 6, 6))
    if frame == "base":      # Exp(e) F = F Exp(Ad(F)^-1 e)
        return np.stack([np.linalg.inv(adjoint(T)) for T in F])
    return np.broadcast_to(adjoint(X), (len(F), 6, 6))       # camera: F X Exp(e) X^-1 = F Exp(Ad(X) e)


def independent_cov(F: np.ndarray, h: np.ndarray, frame: str, X: np.ndarray) -> np.ndarray:
    v = np.exp(2 * h)
    D = np.diag(np.r_[[v[0]] * 3, [v[1]] * 3] if len(v) == 2 else v)
    M = _frame_maps(F, frame, X)
    S = np.zeros((6 * len(F), 6 * len(F)))
    for i in range(len(F)):
        S[6 * i:6 * i + 6, 6 * i:6 * i + 6] = M[i] @ D @ M[i].T
    return S


def reml_dense(S: np.ndarray, d: np.ndarray, A: np.ndarray) -> float:
    try:
        L = np.linalg.cholesky(S)
    except np.linalg.LinAlgError:
        return math.inf
    Y = robot_error.block_forward(L, np.column_stack([d.ravel(), A]))
    y, Aw = Y[:, 0], Y[:, 1:]
    Lc = np.linalg.cholesky(Aw.T @ Aw)
    z = np.linalg.solve(Lc, Aw.T @ y)
    return 0.5 * (float(y @ y - z @ z) + 2 * float(np.sum(np.log(np.diag(L)))) + 2 * float(np.sum(np.log(np.diag(Lc))))
                  + (len(y) - A.shape[1]) * math.log(2 * math.pi))


def fit_model(p: Problem, name: str, X: np.ndarray, B: np.ndarray, idx: list[int]):  # noqa: ANN201
    F = p.F[idx]
    h = None
    model = None
    for _ in range(6):
        d, A = p.residuals(X, B, idx)
        if name == "smooth":
            model, nll = robot_error.fit(F, d, A, smooth=True, start=model)
            S = model.covariance(F)
        else:
            frame, kind = name.split()
            h0 = np.log([np.radians(0.2), 1e-3]) if kind == "iso" else np.log([np.radians(0.2)] * 3 + [1e-3] * 3)
            x0 = h0 if h is None else h
            res = minimize(lambda hh: reml_dense(independent_cov(F, hh, frame, X), d, A), x0, method="Nelder-Mead",
                           options={"initial_simplex": np.vstack([x0, x0 + 0.7 * np.eye(len(x0))]),
                                    "xatol": 1e-3, "fatol": 1e-6, "maxiter": 400})
            h, nll = res.x, float(res.fun)
            S = independent_cov(F, h, frame, X)
        X, B = p.gls(S, X, B, idx)
    d, A = p.residuals(X, B, idx)
    nll = (reml_dense(model.covariance(F), d, A) if name == "smooth"
           else reml_dense(independent_cov(F, h, name.split()[0], X), d, A))
    return X, B, (model if name == "smooth" else h), nll


def run(data: Path) -> int:
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        res = import_folder(data / "sample_data", setup="eye_in_hand", target=Checkerboard(11, 9, 0.0424),
                            output=Path(tmp) / "ur5.yaml", image_glob="*.jpg", pose_suffix="_robot_pose.txt",
                            pose_layout="xyz_qxyzw", pose_unit="m")
        ds, _, _ = detect_dataset_boards(res.dataset, workers=2)
    n = len(ds.stations)
    cam = calibrate_camera(ds)
    CT = np.stack([solve_pnp(s.corners, ds.target, cam) for s in ds.stations])
    p = Problem(np.stack([s.base_T_flange for s in ds.stations]), CT)
    park = opencv_methods(ds, cam, methods=("PARK",)).results["PARK"]
    every = list(range(n))

    def predict(i: int, X: np.ndarray, B: np.ndarray, F: np.ndarray) -> np.ndarray:
        st = ds.stations[i]
        return predict_corners(replace(st, base_T_flange=F), ds.target, ds.setup, X, B, cam) - st.corners[:, 1:]

    def rms(r: list[np.ndarray]) -> float:
        return float(np.sqrt(np.mean(np.sum(np.concatenate(r) ** 2, axis=1))))

    print(f"UR5 capture, {n} stations; pose residuals from PnP through calibrateCamera's camera (RMS {cam.rms_px:.3f} px)")
    print(f"{'model':<12} {'hyper':>5} {'REML nll':>9} {'vs author deg':>13} {'mm':>6} {'LOO px':>7} {'kriged px':>9}  hyperparameters")
    for name in ("flange iso", "flange axis", "base iso", "camera iso", "smooth"):
        X, B, h, nll = fit_model(p, name, park.m_T_camera, park.w_T_target, every)
        xi = pose_error(X, AUTHOR)
        loo, kriged = [], []
        for i in every:
            rest = [j for j in every if j != i]
            F = p.F[rest]
            if name == "smooth":
                S = h.covariance(F)
            else:
                S = independent_cov(F, h, name.split()[0], X)
            Xi, Bi = p.gls(S, X, B, rest)
            loo.append(predict(i, Xi, Bi, p.F[i]))
            if name == "smooth":
                d, _ = p.residuals(Xi, Bi, rest)
                # the posterior mean of the stations' errors given their measured d (d's own noise neglected)
                delta, _, _ = robot_error.RobotErrorFit(model=h, base_T_flange=F, delta=d).predict(p.F[i][None])
                kriged.append(predict(i, Xi, Bi, p.F[i] @ exp_se3(delta[0])))
        if name == "smooth":
            desc = h.describe()
            k = 6
        else:
            sd = np.exp(h)
            k = len(sd)
            desc = (f"{np.degrees(sd[0]):.3g} deg / {sd[1] * 1e3:.3g} mm per axis" if k == 2 else
                    f"rot {np.round(np.degrees(sd[:3]), 3)} deg, tra {np.round(sd[3:] * 1e3, 2)} mm")
        print(f"{name:<12} {k:>5} {nll:>9.1f} {np.degrees(np.linalg.norm(xi[:3])):>13.3f} "
              f"{1e3 * np.linalg.norm(X[:3, 3] - AUTHOR[:3, 3]):>6.2f} {rms(loo):>7.3f} "
              f"{(f'{rms(kriged):.3f}' if kriged else '-'):>9}  {desc}", flush=True)
    print(f"({time.perf_counter() - t0:.0f} s)")
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=DEFAULT)
    a = ap.parse_args(argv)
    if not (a.data / "sample_data").is_dir():
        print(f"the UR5 capture is not at {a.data}", file=sys.stderr)
        return 2
    return run(a.data)


if __name__ == "__main__":
    sys.exit(main())
