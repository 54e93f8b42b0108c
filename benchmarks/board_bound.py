"""What sets the board bound on the hand-eye rotation (issue 10's rotation target: 0.75x the best
OpenCV method, where fg_handeye sits at its bound and the bound is ~0.92x OpenCV's error).

On vs_opencv.py's simulated scenes (corners, 0.2-1 px, no robot noise): the Cramer-Rao bound of
the hand-eye rotation (board_yardstick.py, the independent yardstick: poses exact, the model
fg_handeye estimates: fx fy cx cy, k1 k2 p1 p2, hand-eye, board pose) beside the same bound with parts of
the camera known (tangential p1 p2; the whole lens; the intrinsics too), and the errors of
fg_handeye with the robot's noise estimated (its default) and with the poses stated exact
(``robot_sigma`` 1e-9), and of the best OpenCV method.  Everything RMS over scenes (deg).  As a
cross-check, the largest relative difference over scenes between the yardstick's model bound and
the board graph's own linearisation at the truth (``board_calibrate.bound_at``).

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

from pathlib import Path  # noqa: E402

from fg_handeye.solve import board_calibrate as bc  # noqa: E402
from fg_handeye.io.dataset import RobotSigma  # noqa: E402
from fg_handeye.errors import HandEyeError  # noqa: E402
from fg_handeye.core.geometry import pose_error  # noqa: E402
from fg_handeye.sim.board import random_board_scene  # noqa: E402
from fg_handeye.core.target import MIN_CORNERS  # noqa: E402
from fg_handeye.vision.opencv_handeye import opencv_methods  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
import board_yardstick  # noqa: E402  (the independent bound: numpy only, no estimator code)

#: which camera parameters each bound variant holds known (names of the camera vector)
VARIANTS = {"model (fg)": (), "p1 p2 known": ("p1", "p2"), "lens known": ("k1", "k2", "p1", "p2"),
            "camera known": ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2")}


def bounds(ds, truth) -> tuple[dict[str, float], float]:  # noqa: ANN001
    """Trace of the hand-eye rotation block of each variant's bound [rad^2] (board_yardstick), and
    the model bound's largest relative difference from the graph's own (bound_at: a cross-check)."""
    used = [s for s in ds.stations if s.corners is not None and len(s.corners) >= MIN_CORNERS]
    bTf = np.stack([s.base_T_flange for s in used])
    pts = [ds.target.points_target(s.corners[:, 0].astype(int)) for s in used]
    out, model = {}, None
    for name, known in VARIANTS.items():
        free = tuple(n for n in board_yardstick.BOARD_FREE if n not in known)
        crb = board_yardstick.bound(ds.setup.value, bTf, pts, truth.m_T_camera, truth.w_T_target,
                                    truth.intrinsics.vector(), truth.distortion, truth.pixel_sigma, camera_free=free)
        out[name] = float(np.trace(crb[:3, :3]))
        model = crb if model is None else model
    graph = bc.bound_at(ds, truth.m_T_camera, truth.intrinsics.vector(), truth.distortion, truth.w_T_target,
                        truth.pixel_sigma)
    keep = np.r_[0:8, 9:15, 16:22]                      # the yardstick's 22 without skew and k3
    g = np.delete(np.delete(graph, 8, 0), 8, 1)         # the graph's 21 without skew
    y = model[np.ix_(keep, keep)]
    d = np.sqrt(np.diag(g))
    return out, float(np.max(np.abs(g - y) / np.outer(d, d)))


def run(n_scenes: int, seed: int) -> int:
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    b2: dict[str, list[float]] = {k: [] for k in VARIANTS}
    err: dict[str, list[float]] = {"fg_handeye": [], "fg_handeye, poses exact": [], "best OpenCV": []}
    nees: dict[str, list[float]] = {"fg_handeye": [], "fg_handeye, poses exact": []}
    fails, cross = [], []
    for k in range(n_scenes):
        ds, truth = random_board_scene(rng)
        try:
            bd, diff = bounds(ds, truth)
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
        cross.append(diff)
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
    print(f"cross-check: the yardstick's model bound against the graph's own at the truth (bound_at), largest "
          f"relative difference of any entry (per sqrt of the diagonals): median {np.median(cross):.1e}, max "
          f"{np.max(cross):.1e} over {len(cross)} scenes (the graph's 1 um board-rigidity prior, BOARD_RIGID_SIGMA)")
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
