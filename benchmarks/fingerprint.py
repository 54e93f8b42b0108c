"""Behaviour fingerprint: fixed simulated scenes calibrated with the defaults, to check that a
change preserves behaviour (issue 21: "every benchmark prints what it printed before, to its last
digits where the maths did not change").

24 fixed-point scenes (random_scene: both setups, 6-30 translations and rotations, a lens in every
other, 15 % outliers in every third, a stated robot_sigma in every fourth, --distortion auto, none
or plumb_bob in turn) and 6 board scenes (random_board_scene: a smooth robot error in every
third).  Prints one line per scene: a digest of the hand-eye, the covariance, the intrinsics, the
point, the pixel sigma, the notes and the inliers (equal digests: bit-identical results), and the
wall time.  ``--save FILE`` keeps the numbers; ``--compare FILE`` prints, per scene, how far the
numbers moved against a saved run (in each estimate's own sigmas) and whether the notes and the
inliers are the same.

    python benchmarks/fingerprint.py [--only point|board] [--save FILE] [--compare FILE]
"""

from __future__ import annotations

import argparse
import hashlib
import logging
import pickle
import time

import numpy as np

from fg_handeye.errors import HandEyeError
from fg_handeye.io.dataset import RobotSigma
from fg_handeye.sim.board import random_board_scene, random_smooth_robot_error
from fg_handeye.sim.point import random_lens, random_scene
from fg_handeye.solve.pipeline import Options, calibrate


def scenes(only: str | None):
    if only in (None, "point"):
        for seed in range(24):
            rng = np.random.default_rng(1000 + seed)
            kw: dict = {}
            if seed % 3 == 1:
                kw["outlier_fraction"] = 0.15
            if seed % 4 == 2:
                kw["robot_sigma"] = RobotSigma(rotation_rad=np.radians(0.02), translation_m=2e-4)
            lens = random_lens(rng) if seed % 2 else None
            ds, _ = random_scene(rng, lens=lens, **kw)
            mode = ["auto", "auto", "none", "plumb_bob"][seed % 4] if lens is None or seed % 4 != 2 else "auto"
            yield f"point{seed}", ds, Options(distortion=mode)
    if only in (None, "board"):
        for seed in range(6):
            rng = np.random.default_rng(2000 + seed)
            kw = {"robot_error": random_smooth_robot_error(rng)} if seed % 3 == 1 else {}
            ds, _ = random_board_scene(rng, **kw)
            yield f"board{seed}", ds, Options()


def numbers(cal) -> dict:
    return dict(T=cal.m_T_camera, cov=cal.covariance, K=cal.intrinsics.vector(), p=cal.w_p_point,
                sigma=cal.pixel_sigma, notes=cal.notes, st=[(s.id, s.used, s.outlier) for s in cal.stations])


def digest(x: dict) -> str:
    h = hashlib.sha256()
    for k in ("T", "cov", "K", "p", "sigma"):
        if x[k] is not None:
            h.update(np.ascontiguousarray(np.asarray(x[k], float)).tobytes())
    h.update(repr(x["notes"]).encode())
    h.update(repr(x["st"]).encode())
    return h.hexdigest()[:16]


def compare(key: str, x: dict, y: dict) -> str:
    if "err" in x or "err" in y:
        return f"{key:8s} error before: {x.get('err', '-')[:60]} | after: {y.get('err', '-')[:60]}"
    d = np.sqrt(np.maximum(np.diag(x["cov"]), 1e-300))
    nk = len(x["K"])
    dK = float(np.max(np.abs(x["K"] - y["K"])[d[6:6 + nk] > 1e-12] / d[6:6 + nk][d[6:6 + nk] > 1e-12]))
    keep = d > 1e-12
    dc = float(np.max((np.abs(x["cov"] - y["cov"]) / np.outer(d, d))[np.ix_(keep, keep)]))
    same = x["notes"] == y["notes"] and x["st"] == y["st"]
    return (f"{key:8s} hand-eye {np.abs(x['T'] - y['T']).max():.1e}  intrinsics {dK:.1e} sigma  covariance "
            f"{dc:.1e} of a correlation  pixel sigma {abs(x['sigma'] - y['sigma']) / x['sigma']:.1e}  "
            f"notes and inliers {'the same' if same else 'DIFFER'}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", choices=("point", "board"))
    ap.add_argument("--save")
    ap.add_argument("--compare")
    a = ap.parse_args()
    logging.disable(logging.WARNING)
    before = pickle.load(open(a.compare, "rb")) if a.compare else None
    out = {}
    for key, ds, opts in scenes(a.only):
        t = time.perf_counter()
        try:
            out[key] = numbers(calibrate(ds, opts))
            line = digest(out[key])
        except HandEyeError as e:
            out[key] = {"err": str(e)}
            line = "ERROR " + str(e)[:80]
        print(f"{key:8s} {line}  {time.perf_counter() - t:.2f} s", flush=True)
        if before is not None and key in before:
            print("   ", compare(key, before[key], out[key]), flush=True)
    if a.save:
        with open(a.save, "wb") as f:
            pickle.dump(out, f)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
