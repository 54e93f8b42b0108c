"""Marker detection: sub-pixel accuracy against rendered ground truth, failure rate, throughput.

Renders images with fg_handeye.render (perspective-correct, supersampled) and detects them with
fg_handeye.detect. Poses are drawn by render.random_camera_T_marker: the marker's side (ArUco
black square, or dot diameter) 20-200 px across as seen squarely at its distance, drawn
log-uniformly; its normal within 60 deg of the line of sight (uniform on the spherical cap);
anywhere in the image with its quiet zone / square inside. Image sizes 640x480, 1280x720 and
1920x1080 with fx = fy = 0.8 width. ArUco DICT_4X4_50; dots dark and bright.

Prints:
  1. ArUco on clean renders (no blur, no noise) and with blur sigma 1 px + noise sigma 3 grey
     levels: RMS, median, 95th percentile and largest error of the fixed point against the
     exact projection of the marker's centre, overall and per size bin.
  2. Dots, the same, where the detector's error is taken against the centre of the dot's
     image ellipse, and the perspective bias (ellipse centre minus projected disc centre) is
     reported separately: what a user who takes the dot's centre as the fixed point gets.
  3. A varied set (every image its own random size, pose, blur 0-1 px, noise 0-3, lighting
     0-0.2, marker type): detection failure rate with the reasons, and RMS errors.
  4. Throughput of detect_images on 1280x720 PNG files (noisy renders, noise 0-3) on 2 worker
     processes, pool start-up included, next to one process, and the per-image cost of
     decoding and of detecting.

Ground truth renders use supersample=8 (64 jittered samples per pixel) so that the renderer's
own sampling noise stays well below the detector's error; section 1 also shows ArUco at the
default supersample=4.

    python benchmarks/detection.py [--n 100] [--varied 240] [--throughput 300] [--seed 0]
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from fg_handeye.io.dataset import Marker
from fg_handeye.vision.marker import detect_images, detect_marker, read_image
from fg_handeye.vision.render_marker import dot_image_centre, random_camera_T_marker, render_marker

SIZES = [(640, 480), (1280, 720), (1920, 1080)]
ARUCO = Marker(type="aruco", dictionary="DICT_4X4_50", id=7)
DARK = Marker(type="dot", polarity="dark")
BRIGHT = Marker(type="dot", polarity="bright")
MARKER_M = 0.04  # the marker's size [m]; only its size in pixels matters
SIZE_BINS = [(20, 40), (40, 80), (80, 200.001)]


def intrinsics(size: tuple[int, int]) -> np.ndarray:
    w, h = size
    return np.array([[0.8 * w, 0.0, (w - 1) / 2], [0.0, 0.8 * w, (h - 1) / 2], [0.0, 0.0, 1.0]])


def scene(rng: np.random.Generator, marker: Marker, size: tuple[int, int]) -> dict:
    """A random pose, and what it looks like: frontal size [px] and tilt [deg]."""
    K = intrinsics(size)
    T = random_camera_T_marker(rng, K=K, image_size=size, marker=marker, marker_size_m=MARKER_M,
                               size_px=(20.0, 200.0), max_tilt_deg=60.0, margin_px=4.0)
    view = -T[:3, 3] / np.linalg.norm(T[:3, 3])
    return dict(T=T, K=K, size=size, marker=marker, side_px=K[0, 0] * MARKER_M / T[2, 3],
                tilt_deg=math.degrees(math.acos(np.clip(T[:3, 2] @ view, -1, 1))))


def render(sc: dict, rng: np.random.Generator, **kw):
    return render_marker(camera_T_marker=sc["T"], K=sc["K"], image_size=sc["size"], marker=sc["marker"],
                         marker_size_m=MARKER_M, rng=rng, **kw)


def stats(err: np.ndarray) -> str:
    err = np.asarray(err, float)
    if err.size == 0:
        return "n=0"
    return (f"n={err.size:4d}  RMS {np.sqrt(np.mean(err ** 2)):.4f}  median {np.median(err):.4f}  "
            f"p95 {np.percentile(err, 95):.4f}  max {err.max():.4f} px")


def by_bin(err, key, bins, label) -> list[str]:
    err, key = np.asarray(err, float), np.asarray(key, float)
    out = []
    for lo, hi in bins:
        sel = (key >= lo) & (key < hi)
        out.append(f"      {label} {lo:g}-{min(hi, 200 if label == 'side' else 60):g}: {stats(err[sel])}")
    return out


def opencv_centre(img: np.ndarray, method: str) -> np.ndarray | None:
    """The centre from OpenCV's own corners (diagonals), with one of its corner refinements."""
    import cv2

    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = getattr(cv2.aruco, f"CORNER_REFINE_{method}")
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50), params)
    corners, ids, _ = det.detectMarkers(img)
    if ids is None or ARUCO.id not in ids.ravel():
        return None
    q = np.asarray(corners[list(ids.ravel()).index(ARUCO.id)], float).reshape(4, 2)
    h = np.hstack([q, np.ones((4, 1))])
    x = np.cross(np.cross(h[0], h[2]), np.cross(h[1], h[3]))
    return x[:2] / x[2]


def accuracy(rng: np.random.Generator, n: int) -> None:
    print("1. ArUco DICT_4X4_50: |detected - projected marker centre|")
    scenes = [scene(rng, ARUCO, SIZES[k % 3]) for k in range(n)]
    methods = ("NONE", "SUBPIX", "CONTOUR", "APRILTAG")
    for name, kw in [("clean, supersample 8", dict(supersample=8)),
                     ("clean, supersample 4 (render sampling noise included)", dict(supersample=4)),
                     ("blur 1 px + noise 3, supersample 8", dict(supersample=8, blur_sigma_px=1.0, noise_sigma=3.0))]:
        compare = "supersample 4" not in name
        err, side, fails = [], [], []
        err_cv: dict[str, list[float]] = {m: [] for m in methods}
        for sc in scenes:
            img, uv = render(sc, rng, **kw)
            d = detect_marker(img, ARUCO)
            if d.ok:
                err.append(np.linalg.norm(d.uv_px - uv))
                side.append(sc["side_px"])
            else:
                fails.append(d.status)
            for m in methods if compare else ():
                c = opencv_centre(img, m)
                if c is not None:
                    err_cv[m].append(np.linalg.norm(c - uv))
        print(f"   {name}: {stats(err)}  failed {len(fails)}/{n} {sorted(set(fails))}")
        for line in by_bin(err, side, SIZE_BINS, "side"):
            print(line)
        for m in methods if compare else ():
            print(f"      OpenCV's corners alone, CORNER_REFINE_{m:8s}: {stats(err_cv[m])}  found {len(err_cv[m])}/{n}")

    print("2. Dots (dark and bright alternately): detector error = |detected - ellipse centre|;")
    print("   perspective bias = |ellipse centre - projected disc centre| (what the detector cannot see)")
    scenes = [scene(rng, DARK if k % 2 == 0 else BRIGHT, SIZES[k % 3]) for k in range(n)]
    bias, k_bias, phi, side = [], [], [], []
    for sc in scenes:
        c = dot_image_centre(camera_T_marker=sc["T"], K=sc["K"], marker_size_m=MARKER_M)
        p = sc["K"] @ sc["T"][:3, 3]
        b = np.linalg.norm(c - p[:2] / p[2])
        f = sc["K"][0, 0]
        r_px = 0.5 * f * MARKER_M / np.linalg.norm(sc["T"][:3, 3])  # the dot's radius seen squarely
        bias.append(b)
        k_bias.append(b * f / r_px ** 2)
        # angle between the dot's plane and the image plane
        phi.append(math.degrees(math.acos(min(abs(sc["T"][2, 2]), 1.0))))
        side.append(sc["side_px"])
    for name, kw in [("clean, supersample 8", dict(supersample=8)),
                     ("blur 1 px + noise 3, supersample 8", dict(supersample=8, blur_sigma_px=1.0, noise_sigma=3.0))]:
        err, err_proj, fails = [], [], []
        for sc in scenes:
            img, uv = render(sc, rng, **kw)
            d = detect_marker(img, sc["marker"])
            if d.ok:
                c = dot_image_centre(camera_T_marker=sc["T"], K=sc["K"], marker_size_m=MARKER_M)
                err.append(np.linalg.norm(d.uv_px - c))
                err_proj.append(np.linalg.norm(d.uv_px - uv))
            else:
                fails.append(d.status)
        print(f"   {name}: detector error {stats(err)}  failed {len(fails)}/{n} {sorted(set(fails))}")
        print(f"      against the projected centre (detector error + bias): {stats(err_proj)}")
    bias = np.array(bias)
    print(f"   perspective bias: mean {bias.mean():.4f}  {stats(bias)}")
    for line in by_bin(bias, side, SIZE_BINS, "side"):
        print(line)
    print("      k = bias f / r^2 (r the dot's radius in px, f the focal length in px), by the angle")
    print("      phi between the dot's plane and the image plane:")
    k_bias, phi = np.array(k_bias), np.array(phi)
    for lo, hi in [(0, 15), (15, 30), (30, 45), (45, 60), (60, 90)]:
        sel = (phi >= lo) & (phi < hi)
        if sel.any():
            print(f"      phi {lo:2d}-{hi:2d} deg: n={sel.sum():3d}  k mean {k_bias[sel].mean():.3f}  "
                  f"max {k_bias[sel].max():.3f}  (sin phi at the bin's middle {math.sin(math.radians((lo + hi) / 2)):.3f})")


def varied(rng: np.random.Generator, n: int) -> None:
    print(f"3. Varied set: {n} images, sizes {', '.join(f'{w}x{h}' for w, h in SIZES)}, "
          "blur 0-1 px, noise 0-3, lighting 0-0.2")
    err = {"aruco": [], "dot": []}
    fails = []
    for k in range(n):
        marker = [ARUCO, ARUCO, DARK, BRIGHT][k % 4]  # half ArUco, half dots
        sc = scene(rng, marker, SIZES[rng.integers(3)])
        img, uv = render(sc, rng, supersample=8, blur_sigma_px=rng.uniform(0, 1), noise_sigma=rng.uniform(0, 3),
                         lighting=rng.uniform(0, 0.2))
        d = detect_marker(img, marker)
        if not d.ok:
            fails.append(f"{marker.type}: {d.status} (side {sc['side_px']:.0f} px, tilt {sc['tilt_deg']:.0f} deg)")
            continue
        if marker.type == "dot":
            uv = dot_image_centre(camera_T_marker=sc["T"], K=sc["K"], marker_size_m=MARKER_M)
        err[marker.type].append(np.linalg.norm(d.uv_px - uv))
    print(f"   failure rate {len(fails)}/{n} = {100 * len(fails) / n:.1f} %")
    for f in fails:
        print(f"      {f}")
    print(f"   ArUco (vs projected centre): {stats(err['aruco'])}")
    print(f"   dots (vs ellipse centre):    {stats(err['dot'])}")


def throughput(rng: np.random.Generator, n: int, workers: int, repeats: int) -> None:
    import cv2

    print(f"4. Throughput: detect_images on {n} 1280x720 PNG files (ArUco, noise 0-3, blur 0-1)")
    with tempfile.TemporaryDirectory() as tmp:
        paths = []
        for k in range(n):
            sc = scene(rng, ARUCO, (1280, 720))
            img, _ = render(sc, rng, blur_sigma_px=rng.uniform(0, 1), noise_sigma=rng.uniform(0, 3))
            p = Path(tmp) / f"img{k:04d}.png"
            cv2.imwrite(str(p), img)
            paths.append(p)
        size_mb = sum(p.stat().st_size for p in paths) / n / 1e6
        cv2.setNumThreads(1)
        t = time.perf_counter()
        images = [read_image(p) for p in paths[:50]]
        t_read = (time.perf_counter() - t) / 50
        t = time.perf_counter()
        for img in images:
            detect_marker(img, ARUCO)
        t_detect = (time.perf_counter() - t) / 50
        print(f"   per image, one process: PNG decode {1e3 * t_read:.1f} ms ({size_mb:.2f} MB files), "
              f"detection {1e3 * t_detect:.1f} ms")
        t, cpu = time.perf_counter(), time.process_time()
        out = detect_images(paths, ARUCO, image_size=(1280, 720), workers=1)
        rate1 = n / (time.perf_counter() - t)
        cpu_per_image = (time.process_time() - cpu) / n
        print(f"   workers=1: {rate1:.0f} images/s ({sum(not d.ok for d in out)} not detected), "
              f"{1e3 * cpu_per_image:.1f} ms CPU per image: {workers} idle cores could do at most "
              f"{workers / cpu_per_image:.0f} images/s")
        print(f"   load average before the parallel runs: {os.getloadavg()[0]:.2f} (other processes "
              "compete for the cores)")
        for r in range(repeats):
            t = time.perf_counter()
            out2 = detect_images(paths, ARUCO, image_size=(1280, 720), workers=workers)
            rate = n / (time.perf_counter() - t)
            same = all(a.status == b.status and (a.uv_px is None or np.array_equal(a.uv_px, b.uv_px))
                       for a, b in zip(out, out2))
            print(f"   workers={workers}, run {r + 1}: {rate:.0f} images/s (pool start-up included"
                  f"{', with the fork server' if r == 0 else ''}; results "
                  f"{'identical to' if same else 'DIFFERENT from'} workers=1)")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100, help="poses per accuracy set (section 1 and 2)")
    ap.add_argument("--varied", type=int, default=240, help="images of the varied set")
    ap.add_argument("--throughput", type=int, default=300, help="PNG files of the throughput run")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--sections", default="1234", help="which sections to run, e.g. 4")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    print(f"fg_handeye detection benchmark: {time.strftime('%Y-%m-%d %H:%M')}, {os.cpu_count()} CPUs, "
          f"{platform.machine()}, Python {platform.python_version()}, numpy {np.__version__}, "
          f"opencv {__import__('cv2').__version__}")
    print(f"command: python benchmarks/detection.py {' '.join(argv if argv is not None else sys.argv[1:])}")
    t0 = time.perf_counter()
    if "1" in args.sections or "2" in args.sections:
        accuracy(rng, args.n)
    if "3" in args.sections:
        varied(rng, args.varied)
    if "4" in args.sections:
        throughput(rng, args.throughput, args.workers, args.repeats)
    print(f"total {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
