"""Exact data (no noise): the closed form alone and after refinement recover the truth.

Target: 1e-6 (rotation rad, translation m, intrinsics px, lens coefficients), both setups. Prints
the largest error over --seeds simulated captures per setup (random intrinsics and hand-eye poses,
10 + 10 stations, in random order without hints for half of them), and through lenses: each model
held fixed (plumb_bob with k3 and rational_polynomial through the custom factor, equidistant
through Cal3Fisheye) and plumb_bob estimated without a prior (k1 k2 p1 p2, Cal3DS2).

    python benchmarks/exact.py [--seeds 50]
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace

import numpy as np

from fg_handeye import calibrate
from fg_handeye.solve.pipeline import Options
from fg_handeye.io.dataset import CameraPrior
from fg_handeye.sim.point import random_lens
from fg_handeye.solve.closed_form import closed_form
from fg_handeye.io.dataset import Setup, moving_frame
from fg_handeye.core.geometry import pose_error
from fg_handeye.sim.point import random_intrinsics, simulate


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=50)
    a = p.parse_args()
    ok = True
    print(f"{'setup':12s} {'stage':12s} {'rotation [rad]':>15s} {'translation [m]':>16s} {'intrinsics [px]':>16s} {'point [m]':>10s}")
    for setup in Setup:
        worst = {"closed form": np.zeros(4), "refinement": np.zeros(4)}
        for seed in range(a.seeds):
            rng = np.random.default_rng(seed)
            size = [(640, 480), (1280, 720), (1920, 1080)][seed % 3]
            ds, truth = simulate(setup=setup, seed=seed, sigma_px=0.0, image_size=size,
                                 intrinsics=random_intrinsics(rng, size), shuffle=seed % 2 == 1, hints=seed % 2 == 0)
            ds = replace(ds, pixel_sigma=0.5)
            cf = closed_form(moving_frame(setup, ds.base_T_flange()), ds.uv_px(), hints=[s.motion for s in ds.stations])
            cal = calibrate(ds)
            for stage, (T, K, pt) in {"closed form": (cf.m_T_camera, cf.intrinsics, cf.w_p_point),
                                      "refinement": (cal.m_T_camera, cal.intrinsics, cal.w_p_point)}.items():
                xi = pose_error(T, truth.m_T_camera)
                e = np.array([np.linalg.norm(xi[:3]), np.linalg.norm(T[:3, 3] - truth.m_T_camera[:3, 3]),
                              np.abs(K.vector() - truth.intrinsics.vector()).max(),
                              np.linalg.norm(pt - truth.w_p_point)])
                worst[stage] = np.maximum(worst[stage], e)
        for stage, e in worst.items():
            print(f"{setup.value:12s} {stage:12s} {e[0]:15.2e} {e[1]:16.2e} {e[2]:16.2e} {e[3]:10.2e}")
            ok &= bool(np.all(e[:3] < 1e-6))
    print(f"\n{'lens':36s} {'rotation [rad]':>15s} {'translation [m]':>16s} {'intrinsics [px]':>16s} {'lens':>10s}")
    cases = [("plumb_bob k3, held fixed", "plumb_bob", True, "fixed"),
             ("rational_polynomial, held fixed", "rational_polynomial", True, "fixed"),
             ("equidistant, held fixed", "equidistant", False, "fixed"),
             ("plumb_bob k1 k2 p1 p2, estimated", "plumb_bob", False, "plumb_bob")]
    for name, model, k3, how in cases:
        worst = np.zeros(4)
        for seed in range(max(a.seeds // 5, 4)):
            rng = np.random.default_rng(1000 + seed)
            lens = random_lens(rng, model, k3=k3)
            ds, truth = simulate(setup=list(Setup)[seed % 2], seed=None, rng=rng, sigma_px=0.0, lens=lens,
                                 lens_in_file="fixed" if how == "fixed" else "none", view_spread=0.9)
            ds = replace(ds, pixel_sigma=0.5)
            cal = calibrate(ds, Options(distortion="auto" if how == "fixed" else how))
            xi = pose_error(cal.m_T_camera, truth.m_T_camera)
            e = np.array([np.linalg.norm(xi[:3]), np.linalg.norm(cal.m_T_camera[:3, 3] - truth.m_T_camera[:3, 3]),
                          np.abs(cal.intrinsics.vector() - truth.intrinsics.vector()).max(),
                          np.abs(cal.lens.coefficients - lens.coefficients).max()])
            worst = np.maximum(worst, e)
        print(f"{name:36s} {worst[0]:15.2e} {worst[1]:16.2e} {worst[2]:16.2e} {worst[3]:10.2e}")
        ok &= bool(np.all(worst < 1e-6))
    print("targets met (all < 1e-6)" if ok else "TARGETS MISSED")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
