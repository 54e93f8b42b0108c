"""Lens models (camera.py) and images through a lens (vision/render_marker.py): exactness, speed, detection.

Prints:
  1. project() against cv2.projectPoints (plumb_bob with 4 and 5 coefficients,
     rational_polynomial) and cv2.fisheye.projectPoints (equidistant, alpha = skew / fx):
     the largest difference over random coefficient sets (k1 in [-0.4, 0.1], k2 in
     [-0.1, 0.25], p1, p2 within 1e-3, k3 within 0.05; rational k4-k6, fisheye k1-k4 small)
     and random points within 0.95 of each lens' monotonic radius.
  2. undistort(distort(x)) - x: the largest error over the same sets, the points that failed
     (NaN), and the time per million points.
  3. make_lens_map (undistort_pixels of every pixel) for 640x480 and 1280x720.
  4. ArUco markers rendered through a lens (640x480, f = 600 px), detected with vision/marker.py
     directly in the distorted image, in render.undistort_image(...) (the detected ideal
     centre projected back through the lens), and by detect_marker(..., lens=, K5=): RMS /
     largest error against project() of the true centre, per marker size bin.

    python benchmarks/lens.py [--sets 200] [--poses 30] [--seed 0]
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np

from fg_handeye.core.camera import MODELS, make_lens, project
from fg_handeye.io.dataset import Marker
from fg_handeye.vision.marker import detect_marker
from fg_handeye.vision.render_marker import make_lens_map, random_camera_T_marker, render_marker, undistort_image
from fg_handeye.sim.point import random_lens


def _points(rng, lens, n):
    r_max = min(1.5 if lens.name != "equidistant" else 3.0, 0.95 * lens.monotonic_radius())
    rho = r_max * np.sqrt(rng.uniform(0, 1, n))
    phi = rng.uniform(0, 2 * np.pi, n)
    z = rng.uniform(0.2, 3.0, n)
    return np.c_[rho * np.cos(phi) * z, rho * np.sin(phi) * z, z]


def section_cv2(rng, sets: int) -> None:
    print("1. project() - cv2, largest |difference| [px] over", sets, "coefficient sets x 500 points")
    for label, model, n in (("plumb_bob (4)", "plumb_bob", 4), ("plumb_bob (5)", "plumb_bob", 5),
                            ("rational_polynomial", "rational_polynomial", 8), ("equidistant", "equidistant", 4)):
        worst = 0.0
        for _ in range(sets):
            lens = random_lens(rng, model, k3=True)
            c = lens.coefficients[:n]
            lens = make_lens(model, c)
            fx = rng.uniform(400, 1500)
            skew = rng.uniform(-3, 3) if model == "equidistant" else 0.0
            K5 = np.array([fx, fx * rng.uniform(0.95, 1.05), skew, rng.uniform(300, 700), rng.uniform(200, 500)])
            K = np.array([[K5[0], 0, K5[3]], [0, K5[1], K5[4]], [0, 0, 1.0]])
            p = _points(rng, lens, 500)
            if model == "equidistant":
                ref = cv2.fisheye.projectPoints(p[None], np.zeros(3), np.zeros(3), K, c, alpha=skew / fx)[0][0]
            else:
                ref = cv2.projectPoints(p, np.zeros(3), np.zeros(3), K, c)[0][:, 0]
            worst = max(worst, float(np.abs(project(p, K5, lens) - ref).max()))
        print(f"   {label:22s} {worst:.2e}")


def section_undistort(rng, sets: int) -> None:
    print("2. undistort(distort(x)) - x over", sets, "sets x 2000 points (within 0.95 of the monotonic radius)")
    for model in MODELS:
        worst, failed, total = 0.0, 0, 0
        for _ in range(sets):
            lens = random_lens(rng, model, k3=True)
            p = _points(rng, lens, 2000)
            xy = p[:, :2] / p[:, 2:]
            back = lens.undistort(lens.distort(xy))
            ok = np.isfinite(back).all(axis=1)
            failed += int((~ok).sum())
            total += len(xy)
            worst = max(worst, float(np.abs(back[ok] - xy[ok]).max()))
        lens = random_lens(rng, model, k3=True)
        xy = _points(rng, lens, 10 ** 6)
        xy = lens.distort(xy[:, :2] / xy[:, 2:])
        t = time.perf_counter()
        lens.undistort(xy)
        dt = time.perf_counter() - t
        print(f"   {model:22s} largest error {worst:.2e}  failed {failed} of {total}  {dt:.2f} s per 1e6 points")


def section_map() -> None:
    print("3. make_lens_map (every pixel undistorted), plumb_bob k1 -0.28 k2 0.19")
    lens = make_lens("plumb_bob", [-0.28, 0.19, 5e-4, -5e-4, 0.0])
    for w, h in ((640, 480), (1280, 720)):
        K = np.array([[0.9 * w, 0, w / 2 - 0.5], [0, 0.9 * w, h / 2 - 0.5], [0, 0, 1.0]])
        t = time.perf_counter()
        m = make_lens_map(K, lens, (w, h))
        print(f"   {w}x{h}: {time.perf_counter() - t:.2f} s, ideal canvas {m.canvas_size[0]}x{m.canvas_size[1]}")


def section_detect(rng, poses: int) -> None:
    print("4. ArUco through a lens (640x480, f 600 px, supersample 4, no blur or noise): error of the centre [px]")
    K = np.array([[600.0, 0.0, 319.5], [0.0, 600.0, 239.5], [0.0, 0.0, 1.0]])
    K5 = np.array([600.0, 600.0, 0.0, 319.5, 239.5])
    size = (640, 480)
    marker = Marker(type="aruco", dictionary="DICT_4X4_50", id=7)
    lenses = [("plumb_bob -0.28 0.19", make_lens("plumb_bob", [-0.28, 0.19, 5e-4, -5e-4, 0.0])),
              ("plumb_bob -0.06 0.07 k3 -0.02", make_lens("plumb_bob", [-0.06, 0.07, 2e-4, 1e-4, -0.02])),
              ("equidistant 0.05 -0.02 0.01 0", make_lens("equidistant", [0.05, -0.02, 0.01, 0.0]))]
    for label, lens in lenses:
        m = make_lens_map(K, lens, size)
        for lo, hi in ((20, 40), (40, 80), (80, 160)):
            direct, via, known = [], [], []
            for _ in range(poses):
                T = random_camera_T_marker(rng, K=K, image_size=size, marker=marker, marker_size_m=0.04,
                                           size_px=(lo, hi))
                image, uv = render_marker(camera_T_marker=T, K=K, image_size=size, marker=marker,
                                          marker_size_m=0.04, lens=lens, lens_map=m)
                d = detect_marker(image, marker)
                direct.append(np.linalg.norm(d.uv_px - uv) if d.ok else np.nan)
                d = detect_marker(undistort_image(image, K, lens), marker)
                if d.ok:
                    x = np.linalg.solve(K, [d.uv_px[0], d.uv_px[1], 1.0])
                    via.append(np.linalg.norm(project(x[None], K5, lens)[0] - uv))
                else:
                    via.append(np.nan)
                d = detect_marker(image, marker, lens=lens, K5=K5)
                known.append(np.linalg.norm(d.uv_px - uv) if d.ok else np.nan)
            print(f"   {label:30s} side {lo:3d}-{hi:3d} px: " + " | ".join(
                f"{name} RMS {np.sqrt(np.nanmean(np.square(e))):.4f} max {np.nanmax(e):.4f} "
                f"failed {int(np.isnan(e).sum())}" for name, e in
                (("direct", direct), ("undistort_image", via), ("detect(lens=)", known))) + f" (of {poses})")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sets", type=int, default=200)
    ap.add_argument("--poses", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    section_cv2(rng, args.sets)
    section_undistort(rng, args.sets)
    section_map()
    section_detect(rng, args.poses)


if __name__ == "__main__":
    main()
