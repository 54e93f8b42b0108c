"""Does a calibration depend on the processor beyond rounding?  The same scenes calibrated under
several imitated processors, each in a fresh interpreter, their decisions compared.

numpy picks its SIMD kernels (trigonometry, reductions) and OpenBLAS its kernels by processor, so
the last digits of every float differ between machines.  That is harmless where it stays in the
last digits; it is a defect where a decision flips on it (a lens model chosen or not, a station
rejected or not, a smooth robot model kept or dropped, a start chosen), because then two machines
give two different answers to one capture.  Each processor is imitated on this one as issue 23
says: ``NPY_DISABLE_CPU_FEATURES`` (numpy's AVX2 / AVX-512 kernels off) and
``OPENBLAS_CORETYPE=Haswell`` (OpenBLAS's AVX2 kernels in place of AVX-512's), alone and together.

The scenes: fixed points (``simulate.random_scene``: either setup, 0.2-1 px, stated or estimated
sigma, hints or shuffled, half of them through a random plumb_bob lens, a tenth with two outlier
stations) calibrated with the defaults (``--distortion auto``, robust), and boards
(``simulate_board.random_board_scene``: either setup, checkerboard or ChArUco, 8-30 stations, a
random lens, a third with independent robot noise and a third with a smooth robot error, robot_sigma
not stated).  Per scene the decisions are fingerprinted (the lens model chosen, the stations
and corners rejected, the robot-noise model, the notes with their numbers removed) and the
estimate kept; the variants are compared with the native run.

Printed: per variant, the scenes whose decisions differ (with what differs), and the largest
difference of the hand-eye between the runs in units of its own 1-sigma, with its scene (the
optimiser stops at its tolerance, so rounding moves the answer by up to about 1e-3 sigma; a
flipped decision moves it by a sizeable fraction of one).

    python benchmarks/processors.py [--points 60] [--boards 20] [--seed 0]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: the imitated processors: environment settings added to the native one
VARIANTS = {
    "numpy without AVX2/AVX-512": {"NPY_DISABLE_CPU_FEATURES": "X86_V3 X86_V4 AVX512_ICL"},
    "OpenBLAS as Haswell": {"OPENBLAS_CORETYPE": "Haswell"},
    "both": {"NPY_DISABLE_CPU_FEATURES": "X86_V3 X86_V4 AVX512_ICL", "OPENBLAS_CORETYPE": "Haswell"},
}


def _strip_numbers(text: str) -> str:
    return re.sub(r"[-+]?\d[\d.eE+-]*", "#", text)


def run_scenes(points: int, boards: int, seed: int) -> list[dict]:
    """In this interpreter: calibrate every scene, return its fingerprint and estimate."""
    import logging

    import numpy as np

    from fg_handeye.core.robot_error import RobotErrorModel
    from fg_handeye.errors import HandEyeError
    from fg_handeye.sim.board import random_board_scene, random_smooth_robot_error
    from fg_handeye.sim.point import random_lens, random_scene
    from fg_handeye.solve.board_calibrate import calibrate_board
    from fg_handeye.solve.pipeline import calibrate

    logging.disable(logging.WARNING)
    out = []
    for k in range(points + boards):
        rng = np.random.default_rng([seed, k])
        board = k >= points
        try:
            if not board:
                lens = random_lens(rng) if rng.random() < 0.5 else None
                ds, _ = random_scene(rng, lens=lens, outlier_fraction=0.1 if rng.random() < 0.1 else 0.0)
                cal = calibrate(ds)
            else:
                kind, model = rng.integers(3), None
                if kind == 1:
                    model = RobotErrorModel(white_rot=np.radians(rng.uniform(0.02, 0.1)), white_tra=rng.uniform(1e-4, 5e-4))
                elif kind == 2:
                    model = random_smooth_robot_error(rng)
                ds, _ = random_board_scene(rng, robot_error=model)
                cal = calibrate_board(ds)
        except HandEyeError as e:
            out.append({"scene": k, "board": board, "error": _strip_numbers(str(e))})
            continue
        std = np.sqrt(np.diag(cal.cov_m_T_camera))
        xi = np.r_[cal.m_T_camera[:3, :3].ravel(), cal.m_T_camera[:3, 3]]
        out.append({
            "scene": k, "board": board,
            "lens": cal.lens_choice or "",
            "used": [s.id for s in cal.stations if s.used],
            "outliers": [s.id for s in cal.stations if s.outlier],
            "notes": sorted(_strip_numbers(n) for n in cal.notes),
            "robot_model": type(cal.robot_error).__name__ if cal.robot_error is not None else "",
            "R_t": xi.tolist(), "std": std.tolist(),
        })
    return out


def _child(env_extra: dict, args) -> tuple[list[dict], float]:
    env = {**os.environ, **env_extra, "PYTHONPATH": str(ROOT)}
    t0 = time.perf_counter()
    cp = subprocess.run([sys.executable, __file__, "--child", "--points", str(args.points), "--boards",
                         str(args.boards), "--seed", str(args.seed)], env=env, capture_output=True, text=True)
    if cp.returncode:
        raise SystemExit(f"processors.py: the child run with {env_extra} failed:\n{cp.stderr[-2000:]}")
    return json.loads(cp.stdout.strip().splitlines()[-1]), time.perf_counter() - t0


def _compare(a: dict, b: dict) -> tuple[list[str], float]:
    """What differs between two fingerprints, and the hand-eye difference in 1-sigma units."""
    keys = [k for k in ("error", "lens", "used", "outliers", "notes", "robot_model") if a.get(k) != b.get(k)]
    if "R_t" not in a or "R_t" not in b:
        return keys, 0.0
    import numpy as np

    ra, rb = np.array(a["R_t"]), np.array(b["R_t"])
    Ra, Rb = ra[:9].reshape(3, 3), rb[:9].reshape(3, 3)
    w = Ra.T @ Rb
    ang = np.arccos(np.clip((np.trace(w) - 1) / 2, -1, 1))
    std = np.array(a["std"])
    dt = np.abs(ra[9:] - rb[9:])
    # the rotation's angle against its smallest 1-sigma, the translation per axis (parent frame vs
    # the camera-frame sigma: an upper bound's order of magnitude, enough to tell 1e-9 from 1)
    return keys, float(max(ang / std[:3].min(), (dt / std[3:].min()).max()))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--points", type=int, default=60, help="fixed-point scenes")
    ap.add_argument("--boards", type=int, default=20, help="board scenes")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        print(json.dumps(run_scenes(args.points, args.boards, args.seed)))
        return 0
    native, t = _child({}, args)
    print(f"native: {len(native)} scenes ({args.points} fixed points, {args.boards} boards) in {t:.0f} s; "
          f"{sum('error' in s for s in native)} exit with an error")
    flips = 0
    for name, extra in VARIANTS.items():
        other, t = _child(extra, args)
        worst, where, differ = 0.0, None, []
        for a, b in zip(native, other):
            keys, d = _compare(a, b)
            if d >= worst:
                worst, where = d, a["scene"]
            if keys:
                differ.append((a["scene"], "board" if a["board"] else "point", keys))
        flips += len(differ)
        print(f"{name:28s} ({' '.join(f'{k}={v}' for k, v in extra.items())}): {t:.0f} s; "
              f"decisions differ in {len(differ)} of {len(native)} scenes; largest hand-eye difference "
              f"{worst:.1e} sigma (scene {where})")
        for scene, kind, keys in differ:
            print(f"    scene {scene} ({kind}): {', '.join(keys)}")
    print("verdict:", "no decision depends on the processor" if not flips else f"{flips} flipped decision(s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
