"""Detection throughput: images per second of detect_images at 1280x720, PNG and JPEG.

Renders --images random ArUco views (noise 0-3 grey levels, blur 0-1 px), writes each as PNG
and JPEG, starts the worker pool once, then times `detect_images(paths, workers=W)` per format
and worker count. Target (issue 3): >= 100 images/s on 2 workers. The figure needs a free
machine: anything else running takes a core.

    python benchmarks/throughput.py [--images 300] [--runs 3]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from fg_handeye.io.dataset import Marker
from fg_handeye.vision.marker import detect_images
from fg_handeye.vision.render_marker import random_camera_T_marker, render_marker, write_image
from fg_handeye.sim.point import random_intrinsics


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--images", type=int, default=300)
    p.add_argument("--runs", type=int, default=3)
    a = p.parse_args()
    rng = np.random.default_rng(0)
    marker = Marker(type="aruco", dictionary="DICT_4X4_50", id=0)
    size = (1280, 720)
    K = random_intrinsics(rng, size).K()
    best = {}
    with tempfile.TemporaryDirectory() as d:
        paths: dict[str, list[Path]] = {"png": [], "jpg": []}
        for k in range(a.images):
            T = random_camera_T_marker(rng, K=K, image_size=size, marker=marker, marker_size_m=0.05)
            img, _ = render_marker(camera_T_marker=T, K=K, image_size=size, marker=marker, marker_size_m=0.05,
                                   blur_sigma_px=rng.uniform(0, 1), noise_sigma=rng.uniform(0, 3), rng=rng)
            for ext in paths:
                f = Path(d) / f"{k}.{ext}"
                write_image(f, img)
                paths[ext].append(f)
        detect_images(paths["png"][:8], marker, size, workers=2)  # start the pool's fork server
        for ext in ("png", "jpg"):
            for workers in (1, 2):
                rates = []
                for _ in range(a.runs):
                    t = time.perf_counter()
                    det = detect_images(paths[ext], marker, size, workers=workers)
                    rates.append(len(det) / (time.perf_counter() - t))
                found = sum(x.ok for x in det)
                best[(ext, workers)] = max(rates)
                print(f"{ext} 1280x720, workers={workers}: " + ", ".join(f"{r:.0f}" for r in rates)
                      + f" images/s ({found}/{len(det)} found)")
    ok = min(best[("png", 2)], best[("jpg", 2)]) >= 100
    print("target >= 100 images/s on 2 workers: " + ("met" if ok else "MISSED"))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
