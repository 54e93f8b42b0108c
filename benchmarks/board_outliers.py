"""Boards with outliers: is what disagrees flagged, is what agrees kept, and do the error bars hold?

Scenes: fg_handeye.sim.board.random_board_scene (the vs_opencv.py distribution: 8-30 free
stations, 0.2-1 px, both setups, checkerboard and ChArUco), the pixel sigma not given, and:

- ``clean``: as simulated (no robot noise): every flagged corner or station is a false alarm;
- ``robot``: the reported poses off the reached ones by 0.1 deg / 0.5 mm per axis (estimated);
- ``dirty``: as ``robot``, plus 5 corners (in 5 stations) moved 5-30 px, and one station's pose
  wrong by 1 deg about a random axis and 10 mm along another (about 10 and 20 of its sigmas).

Prints, per kind: the false-alarm rate per good corner and per good station (design: 1e-4 and
1e-3), the share of moved corners and wrong stations flagged, the mean NEES of the hand-eye
(6 is honest) and its RMS errors, and beside them (``dirty``) fg_handeye without the robust rounds.

    python benchmarks/board_outliers.py [--scenes 30] [--seed 0]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import replace

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")   # small dense systems: threads only contend

import numpy as np  # noqa: E402

from fg_handeye.solve.board_calibrate import calibrate_board  # noqa: E402
from fg_handeye.errors import HandEyeError  # noqa: E402
from fg_handeye.core.geometry import exp_se3, pose_error  # noqa: E402
from fg_handeye.sim.board import move_corners, random_board_scene  # noqa: E402


def spoil(ds, rng: np.random.Generator, kind: str):  # noqa: ANN001, ANN201
    """The scene's dataset for ``kind``, the wrong station's id and the moved corners."""
    st = list(ds.stations)
    wrong, moved = None, set()
    if kind in ("robot", "dirty"):
        sig = np.r_[[np.radians(0.1)] * 3, [0.5e-3] * 3]
        st = [replace(s, base_T_flange=s.base_T_flange @ exp_se3(rng.normal(0, sig))) for s in st]
    if kind == "dirty":
        k = int(rng.integers(len(st)))
        a, b = rng.normal(size=3), rng.normal(size=3)
        xi = np.r_[np.radians(1.0) * a / np.linalg.norm(a), 0.010 * b / np.linalg.norm(b)]
        st[k] = replace(st[k], base_T_flange=st[k].base_T_flange @ exp_se3(xi))
        wrong = st[k].id
        others = [i for i in range(len(st)) if i != k]
        moved = move_corners(st, rng, rng.choice(others, min(5, len(others)), replace=False))
    return replace(ds, stations=tuple(st), pixel_sigma=None), wrong, moved


def run(n_scenes: int, seed: int) -> int:
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    rows: dict[str, dict[str, list]] = {}
    for k in range(n_scenes):
        ds0, truth = random_board_scene(rng)
        for kind in ("clean", "robot", "dirty"):
            ds, wrong, moved = spoil(ds0, np.random.default_rng([seed, k]), kind)
            for robust in ((True, False) if kind == "dirty" else (True,)):
                key = kind if robust else "dirty, --no-robust"
                r = rows.setdefault(key, {"nees": [], "rot": [], "tra": [], "good_c": [0, 0], "good_s": [0, 0],
                                          "moved": [0, 0], "wrong": [0, 0], "fail": []})
                try:
                    cal = calibrate_board(ds, robust=robust)
                except HandEyeError as e:
                    r["fail"].append(f"scene {k}: {e}")
                    continue
                xi = pose_error(cal.m_T_camera, truth.m_T_camera)
                r["nees"].append(float(xi @ np.linalg.solve(cal.cov_m_T_camera, xi)))
                r["rot"].append(np.degrees(np.linalg.norm(xi[:3])))
                r["tra"].append(1e3 * np.linalg.norm(xi[3:]))
                flagged_c = {(s.id, i) for s in cal.stations for i in s.rejected_corners}
                flagged_s = {s.id for s in cal.stations if s.outlier}
                n_c = sum(len(s.corners) for s in ds.stations if s.id not in flagged_s | {wrong})
                r["good_c"][0] += len(flagged_c - moved)
                r["good_c"][1] += n_c - len(moved)
                r["good_s"][0] += len(flagged_s - {wrong})
                r["good_s"][1] += len(ds.stations) - (wrong is not None)
                r["moved"][0] += len(moved & flagged_c) + sum(1 for sid, _ in moved if sid in flagged_s)
                r["moved"][1] += len(moved)
                if wrong is not None:
                    r["wrong"][0] += wrong in flagged_s
                    r["wrong"][1] += 1
    print(f"{n_scenes} simulated board scenes (seed {seed}), pixel sigma estimated; {time.perf_counter() - t0:.1f} s")
    print(f"{'kind':<20} {'scenes':>6} {'false corners':>16} {'false stations':>15} {'moved found':>12} "
          f"{'wrong found':>12} {'mean NEES':>10} {'rot deg':>8} {'trans mm':>9}")
    for key, r in rows.items():
        fc = r["good_c"][0] / max(r["good_c"][1], 1)
        fs = r["good_s"][0] / max(r["good_s"][1], 1)
        mv = f"{r['moved'][0]}/{r['moved'][1]}" if r["moved"][1] else "-"
        wr = f"{r['wrong'][0]}/{r['wrong'][1]}" if r["wrong"][1] else "-"
        print(f"{key:<20} {len(r['nees']):>6} {fc:>9.2e} ({r['good_c'][0]:>3}) {fs:>8.2e} ({r['good_s'][0]:>2}) "
              f"{mv:>12} {wr:>12} {np.mean(r['nees']):>10.2f} {np.sqrt(np.mean(np.square(r['rot']))):>8.4f} "
              f"{np.sqrt(np.mean(np.square(r['tra']))):>9.3f}")
        for m in r["fail"][:5]:
            print(f"  failed: {m}")
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenes", type=int, default=30)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    return run(a.scenes, a.seed)


if __name__ == "__main__":
    sys.exit(main())
