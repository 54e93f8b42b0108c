"""Accuracy at the physical limit: errors against the Cramer-Rao bound, and NEES.

Random simulated scenes (fg_handeye.simulate.random_scene: random intrinsics, image sizes from
640x480 to 1920x1080, hand-eye poses, point distances 0.3-1.5 m, 6-30 translations, 4-30
rotations, 0.2-1 px noise, both setups; a quarter shuffled without motion hints, a quarter in
millimetres, half without pixel_sigma). Each scene is written to a file and calibrated from it
as a user would. For each it computes the Cramer-Rao bound: gtsam.Marginals of the same graph at
the TRUE values with the true pixel sigma (METHOD.md, "Judging an estimator").

Prints, for the closed form and the refinement: RMS over scenes of (error / bound) for the
hand-eye rotation and translation, i.e. sqrt(mean(|e|^2 / trace(CRB block))), which is 1 for an
efficient estimator; and the mean NEES of the reported hand-eye (6 dof) and intrinsics (5 dof)
covariances.

    python benchmarks/accuracy.py [--scenes 200] [--seed 0]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from fg_handeye import calibrate, load_dataset
from fg_handeye.calibrate import moving_frame
from fg_handeye.dataset import save_dataset
from fg_handeye.geometry import pose_error
from fg_handeye.graph import Estimate, Problem, covariance_at
from fg_handeye.simulate import random_scene


def run(n_scenes: int, seed: int) -> int:
    rng = np.random.default_rng(seed)
    rows = []
    failures = []
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(n_scenes):
            ds, truth = random_scene(rng)
            path = Path(tmp) / f"scene{k}.{'json' if k % 2 else 'yaml'}"
            save_dataset(ds, path)
            try:
                cal = calibrate(load_dataset(path))
            except Exception as e:  # a failure is a result of the benchmark, not a crash
                failures.append(f"scene {k}: {type(e).__name__}: {e}")
                continue
            w_T_m = moving_frame(ds.setup, ds.base_T_flange())
            crb = covariance_at(Problem(w_T_m=w_T_m, uv_px=ds.uv_px(), pixel_sigma=truth.pixel_sigma),
                                Estimate(m_T_c=truth.m_T_camera, K=truth.intrinsics.vector(), w_p=truth.w_p_point))
            xi1 = pose_error(cal.m_T_camera, truth.m_T_camera)
            xi0 = pose_error(cal.initial.m_T_camera, truth.m_T_camera)
            dk = cal.intrinsics.vector() - truth.intrinsics.vector()
            rows.append(dict(
                rot_bound=np.trace(crb[:3, :3]), tra_bound=np.trace(crb[3:6, 3:6]),
                rot0=xi0[:3] @ xi0[:3], tra0=xi0[3:] @ xi0[3:], rot1=xi1[:3] @ xi1[:3], tra1=xi1[3:] @ xi1[3:],
                nees_he=xi1 @ np.linalg.solve(cal.cov_m_T_camera, xi1),
                nees_k=dk @ np.linalg.solve(cal.cov_intrinsics, dk),
                estimated=cal.pixel_sigma_estimated, shuffled=all(s.motion is None for s in ds.stations),
                mm=ds.length_unit == "mm", setup=ds.setup.value, n=len(ds.stations)))
    dt = time.perf_counter() - t0
    col = lambda key, sel=None: np.array([r[key] for r in rows if sel is None or sel(r)], dtype=float)

    def ratio(err, bound, sel=None):
        return float(np.sqrt(np.mean(col(err, sel) / col(bound, sel))))

    print(f"fg_handeye accuracy benchmark: {n_scenes} random scenes (seed {seed}), {dt:.1f} s")
    print(f"converged: {len(rows)}/{n_scenes}  (shuffled without hints: {int(col('shuffled').sum())}, "
          f"in mm: {int(col('mm').sum())}, pixel_sigma estimated: {int(col('estimated').sum())}, "
          f"eye_to_hand: {sum(r['setup'] == 'eye_to_hand' for r in rows)})")
    for f in failures:
        print("  FAILED", f)
    print(f"median CRB: rotation {np.degrees(np.median(np.sqrt(col('rot_bound')))):.3f} deg, "
          f"translation {1e3 * np.median(np.sqrt(col('tra_bound'))):.2f} mm")
    print(f"{'':28s}{'rotation':>10s}{'translation':>13s}   (RMS error / Cramer-Rao bound; target <= 1.1)")
    print(f"{'closed form':28s}{ratio('rot0', 'rot_bound'):10.3f}{ratio('tra0', 'tra_bound'):13.3f}")
    print(f"{'refinement':28s}{ratio('rot1', 'rot_bound'):10.3f}{ratio('tra1', 'tra_bound'):13.3f}")
    for name, sel in [("  pixel_sigma given", lambda r: not r["estimated"]),
                      ("  pixel_sigma estimated", lambda r: r["estimated"]),
                      ("  shuffled, no hints", lambda r: r["shuffled"]),
                      ("  eye_in_hand", lambda r: r["setup"] == "eye_in_hand"),
                      ("  eye_to_hand", lambda r: r["setup"] == "eye_to_hand")]:
        if len(col("rot1", sel)):
            print(f"{name:28s}{ratio('rot1', 'rot_bound', sel):10.3f}{ratio('tra1', 'tra_bound', sel):13.3f}")
    print(f"mean NEES hand-eye (6 dof, target 4.5-8): {np.mean(col('nees_he')):.2f}   "
          f"intrinsics (5 dof, target 3.5-7): {np.mean(col('nees_k')):.2f}")
    for name, sel in [("pixel_sigma given", lambda r: not r["estimated"]),
                      ("pixel_sigma estimated", lambda r: r["estimated"])]:
        print(f"  {name:24s} hand-eye {np.mean(col('nees_he', sel)):.2f}   intrinsics {np.mean(col('nees_k', sel)):.2f}"
              f"   (median {np.median(col('nees_he', sel)):.2f} / {np.median(col('nees_k', sel)):.2f})")
    ok = (not failures and ratio("rot1", "rot_bound") <= 1.1 and ratio("tra1", "tra_bound") <= 1.1
          and 4.5 <= np.mean(col("nees_he")) <= 8 and 3.5 <= np.mean(col("nees_k")) <= 7)
    print("targets met" if ok else "TARGETS MISSED")
    return 0 if ok else 1


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenes", type=int, default=200)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args()
    return run(a.scenes, a.seed)


if __name__ == "__main__":
    sys.exit(main())
