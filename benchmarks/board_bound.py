"""What sets the board bound on the hand-eye rotation (issue 10's rotation target: 0.75x the best
OpenCV method, where fg_handeye sits at its bound and the bound is ~0.92x OpenCV's error).

On vs_opencv.py's simulated scenes (corners, 0.2-1 px, no robot noise): the Cramer-Rao bound of
the hand-eye rotation (the board graph at the truth, poses exact, the model fg_handeye
estimates: fx fy cx cy, k1 k2 p1 p2, hand-eye, board pose) beside the same bound with parts of
the camera known (tangential p1 p2; the whole lens; the intrinsics too), and the errors of
fg_handeye with the robot's noise estimated (its default) and with the poses stated exact
(``robot_sigma`` 1e-9), and of the best OpenCV method.  Everything RMS over scenes (deg).

    python benchmarks/board_bound.py [--scenes 40] [--seed 0]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import replace

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from fg_handeye import board_calibrate as bc  # noqa: E402
from fg_handeye.camera import make_lens  # noqa: E402
from fg_handeye.dataset import RobotSigma  # noqa: E402
from fg_handeye.errors import HandEyeError  # noqa: E402
from fg_handeye.geometry import pose_error  # noqa: E402
from fg_handeye.graph import BoardEstimate, board_covariance_at  # noqa: E402
from fg_handeye.simulate_board import random_board_scene  # noqa: E402
from fg_handeye.vision.opencv_handeye import opencv_methods  # noqa: E402

#: which camera parameters each bound variant holds known (names of the camera vector)
VARIANTS = {"model (fg)": (), "p1 p2 known": ("p1", "p2"), "lens known": ("k1", "k2", "p1", "p2"),
            "camera known": ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2")}


def bounds(ds, truth) -> dict[str, float]:  # noqa: ANN001
    """Trace of the hand-eye rotation block of each variant's bound [rad^2]."""
    b = bc._board(ds)
    K = b.model.vector(truth.intrinsics.vector(), make_lens("plumb_bob", truth.distortion))
    est = BoardEstimate(m_T_c=truth.m_T_camera, K=K, w_T_t=truth.w_T_target)
    names = ("fx", "fy", "skew", "cx", "cy") + b.model.lens_names
    out = {}
    for name, known in VARIANTS.items():
        sig = b.prior_sigma.copy()
        for n in known:
            sig[names.index(n)] = 0.0
        prob = replace(b.problem(truth.pixel_sigma, None), camera_prior_sigma=sig)
        out[name] = float(np.trace(board_covariance_at(prob, est)[:3, :3]))
    return out


def run(n_scenes: int, seed: int) -> int:
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    b2: dict[str, list[float]] = {k: [] for k in VARIANTS}
    err: dict[str, list[float]] = {"fg_handeye": [], "fg_handeye, poses exact": [], "best OpenCV": []}
    nees: dict[str, list[float]] = {"fg_handeye": [], "fg_handeye, poses exact": []}
    fails = []
    for k in range(n_scenes):
        ds, truth = random_board_scene(rng)
        try:
            bd = bounds(ds, truth)
            got = {}
            for name, d in (("fg_handeye", ds),
                            ("fg_handeye, poses exact", replace(ds, robot_sigma=RobotSigma(rotation_rad=1e-9,
                                                                                           translation_m=1e-9)))):
                cal = bc.calibrate_board(d)
                xi = pose_error(cal.m_T_camera, truth.m_T_camera)
                got[name] = (float(xi[:3] @ xi[:3]), float(xi @ np.linalg.solve(cal.cov_m_T_camera, xi)))
            run_cv = opencv_methods(ds)
        except HandEyeError as e:
            fails.append(f"scene {k}: {e}")
            continue
        for name, v in bd.items():
            b2[name].append(v)
        for name, (e2, ne) in got.items():
            err[name].append(e2)
            nees[name].append(ne)
        err["best OpenCV"].append({m: float(np.sum(pose_error(r.m_T_camera, truth.m_T_camera)[:3] ** 2))  # type: ignore[arg-type]
                                   for m, r in run_cv.results.items()})
    n = len(err["fg_handeye"])
    cv = err["best OpenCV"][:n]
    best = min(cv[0], key=lambda m: np.mean([c[m] for c in cv]))
    cv_rms = float(np.degrees(np.sqrt(np.mean([c[best] for c in cv]))))
    print(f"{n} simulated board scenes (seed {seed}, corners, no robot noise); {time.perf_counter() - t0:.1f} s")
    print(f"{'hand-eye rotation, RMS deg':<34} {'value':>8} {'/ best OpenCV':>14}")
    for name, v in b2.items():
        r = float(np.degrees(np.sqrt(np.mean(v[:n]))))
        print(f"{'bound, ' + name:<34} {r:>8.4f} {r / cv_rms:>14.3f}")
    for name in ("fg_handeye", "fg_handeye, poses exact"):
        r = float(np.degrees(np.sqrt(np.mean(err[name][:n]))))
        print(f"{name:<34} {r:>8.4f} {r / cv_rms:>14.3f}   mean NEES {np.mean(nees[name][:n]):.2f}")
    print(f"{'best OpenCV (' + best + ')':<34} {cv_rms:>8.4f} {1.0:>14.3f}")
    for f in fails[:5]:
        print(f"failed: {f}")
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenes", type=int, default=40)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    return run(a.scenes, a.seed)


if __name__ == "__main__":
    sys.exit(main())
