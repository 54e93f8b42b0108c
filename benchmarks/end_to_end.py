"""End to end from images: rendered captures -> detection -> calibration, against ground truth.

Random scenes (fg_handeye.sim.point.random_scene, no pixel noise: the noise is the detector's on
rendered images with blur, noise and uneven lighting), each station's image rendered (ArUco,
or dots with --marker dot), written as a dataset that gives images, and calibrated from the
file with `calibrate` as a user would. Prints the detection error against the renderer's truth,
the stations skipped, and the mean NEES of the reported hand-eye (6 dof) and intrinsics (5 dof)
covariances; target: the core issue's bands [4.5, 8] and [3.5, 7].

    python benchmarks/end_to_end.py [--scenes 60] [--marker aruco|dot]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from fg_handeye import calibrate, load_dataset
from fg_handeye.solve.pipeline import Options, detect_dataset
from fg_handeye.io.dataset import Marker
from fg_handeye.core.geometry import pose_error
from fg_handeye.sim.point import ImageOptions, random_scene, write_simulation


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenes", type=int, default=60)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--marker", choices=["aruco", "dot"], default="aruco")
    a = p.parse_args()
    marker = Marker(type="aruco", dictionary="DICT_4X4_50", id=0) if a.marker == "aruco" else Marker(type="dot")
    rng = np.random.default_rng(a.seed)
    nees_he, nees_k, det_err, skipped, total, failures = [], [], [], 0, 0, []
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(a.scenes):
            ds, truth = random_scene(rng, sigma_px=0.0, write_pixel_sigma=False)
            opts = ImageOptions(marker=marker, marker_px=float(rng.uniform(30, 90)),
                                blur_sigma_px=float(rng.uniform(0.3, 1.0)), noise_sigma=float(rng.uniform(1, 3)),
                                lighting=float(rng.uniform(0, 0.3)), image_format="png")
            out = Path(tmp) / f"s{k}"
            write_simulation(out, ds, truth, images=opts, rng=rng)
            # what `fg-handeye calibrate` does: detect, then calibrate (kept apart to see the pixels)
            det, _ = detect_dataset(load_dataset(out / "dataset.yaml"), workers=2)
            try:
                cal = calibrate(det, Options(workers=2))
            except Exception as e:
                failures.append(f"scene {k}: {type(e).__name__}: {e}")
                continue
            uv = det.uv_px()
            ok = np.all(np.isfinite(uv), axis=1)
            det_err.append(uv[ok] - truth.uv_true_px[ok])
            skipped += int((~ok).sum())
            total += len(ok)
            xi = pose_error(cal.m_T_camera, truth.m_T_camera)
            nees_he.append(xi @ np.linalg.solve(cal.cov_m_T_camera, xi))
            dk = cal.intrinsics.vector() - truth.intrinsics.vector()
            nees_k.append(dk @ np.linalg.solve(cal.cov_intrinsics, dk))
    e = np.concatenate(det_err) if det_err else np.zeros((0, 2))
    print(f"fg_handeye end to end ({a.marker}): {a.scenes} rendered scenes, {total} images, "
          f"{time.perf_counter() - t0:.1f} s")
    print(f"calibrated: {len(nees_he)}/{a.scenes}; images skipped (marker not found / cut): {skipped}")
    for f in failures[:5]:
        print("  FAILED", f)
    print(f"detection error vs the renderer's truth: RMS {np.sqrt(np.mean(e**2)):.3f} px per coordinate, "
          f"mean [{e[:, 0].mean():+.3f}, {e[:, 1].mean():+.3f}] px, max {np.abs(e).max():.3f} px")
    print(f"mean NEES hand-eye (6 dof, target 4.5-8): {np.mean(nees_he):.2f} (median {np.median(nees_he):.2f});"
          f" intrinsics (5 dof, target 3.5-7): {np.mean(nees_k):.2f} (median {np.median(nees_k):.2f})")
    ok = not failures and 4.5 <= np.mean(nees_he) <= 8 and 3.5 <= np.mean(nees_k) <= 7
    print("targets met" if ok else "TARGETS MISSED")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
