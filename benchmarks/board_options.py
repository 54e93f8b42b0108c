"""Honest error bars for boards under every option a user can set (issue 8's rule, for issue 10's
board calibration): the hand-eye's NEES against the simulator's truth, per option.

Each scene is ``simulate_board.random_board_scene`` (either setup, checkerboard or ChArUco with
partial views, 8-30 free-motion stations, 0.2-1 px, a random plumb_bob lens).  Every option is a
row, on the same scenes (same seed, same geometry):

- ``sigma stated``: the dataset states the true pixel sigma (the simulator's default file);
- ``sigma estimated``: no ``pixel_sigma`` (fg_handeye estimates it from the residuals);
- ``sigma stated 0.5x``: a stated sigma half the truth (what a user who trusts a detector's
  datasheet may write): the error bars must still cover the errors, or the tool must say so;
- ``sigma stated 2x``: twice the truth (an over-cautious user): the error bars may be wide, the
  notes say so;
- ``robot noise stated``: the reported poses off by independent noise (0.02-0.1 deg, 0.1-0.5 mm
  per axis), ``robot_sigma`` stated at the truth;
- ``robot noise estimated``: the same captures, ``robot_sigma`` not given;
- ``robot stated 0.5x``: the same robot noise, ``robot_sigma`` stated at half the truth (a
  datasheet's repeatability taken for the pose error): the error bars must cover, or the notes say
  the noise is misstated;
- ``robot error smooth``: the reported poses off by a smooth error over poses plus a small
  independent one (robot_error.py's distribution: 0.1-0.4 deg / 0.5-2 mm smooth, correlation
  0.1-0.4 m and 30-90 deg), ``robot_sigma`` not given; the hand-eye's error is taken against the
  truth, which the result's sandwich covariance must cover;
- ``noise per image``: half the stations (at random) with 3x the pixel noise of the others,
  ``pixel_sigma`` not given (one sigma per station, Bartlett's test);
- ``camera prior``: a ``camera`` section with sigmas (fx fy 1 %, cx cy 5 px, k1 k2 0.02, p1 p2
  5e-4), its mean drawn from that prior around the truth (an honest prior);
- ``camera known``: the true camera and lens held fixed (a ``camera_info``);
- ``lens k3 prior``: a lens with k3 (drawn in [-0.1, 0.1] beside the usual k1 k2 p1 p2; a scene of
  its own, the lens drawn first) and a ``camera`` prior as above that estimates k3 too (sigma
  0.02): the plumb_bob-with-k3 path of the graph;
- ``no robust``: ``--no-robust`` (plain least squares).

Printed per row: scenes solved, mean NEES of the hand-eye (6 dof: 6 expected; the band is the
99.7 % range of a mean of that many chi-square(6) draws), the share of scenes with NEES above the
chi-square(6) 99.9 % point (0.1 % expected), RMS rotation / translation error, and whether a
note or warning said the stated sigma (pixel or robot) disagrees with the residuals.

    python benchmarks/board_options.py [--scenes 40] [--seed 0] [--rows NAME,...]
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fg_handeye.solve.board_calibrate import calibrate_board  # noqa: E402
from fg_handeye.core.camera import make_lens  # noqa: E402
from fg_handeye.io.dataset import CameraPrior, Intrinsics, RobotSigma  # noqa: E402
from fg_handeye.errors import HandEyeError  # noqa: E402
from fg_handeye.core.geometry import pose_error  # noqa: E402
from fg_handeye.core.robot_error import RobotErrorModel  # noqa: E402
from fg_handeye.sim.board import random_board_scene, random_lens, random_smooth_robot_error  # noqa: E402

ROWS = ("sigma stated", "sigma estimated", "sigma stated 0.5x", "sigma stated 2x", "robot noise stated",
        "robot noise estimated", "robot stated 0.5x", "robot error smooth", "noise per image", "camera prior",
        "camera known", "lens k3 prior", "no robust")
#: ``noise per image``: the noisier half's sigma over the others'
NOISY_FACTOR = 3.0
#: ``lens k3 prior``: the range of the true k3 and its prior's std-dev
K3_RANGE = 0.1
K3_PRIOR_SIGMA = 0.02
#: chi-square(6) 99.9 % point
CHI2_6_999 = 22.458
#: the camera prior's std-devs: fx fy skew cx cy [px as fractions / px], and the lens' k1 k2 p1 p2 k3
PRIOR_F_FRACTION = 0.01
PRIOR_C_PX = 5.0
PRIOR_LENS = np.array([0.02, 0.02, 5e-4, 5e-4, 0.0])


def _prior(truth, rng: np.random.Generator, known: bool, k3: bool = False) -> CameraPrior:  # noqa: ANN001
    K = truth.intrinsics.vector()
    lens = np.asarray(truth.distortion, float)
    if known:
        return CameraPrior(intrinsics=Intrinsics.from_vector(K), sigma=None, lens=make_lens("plumb_bob", lens))
    sig = np.array([PRIOR_F_FRACTION * K[0], PRIOR_F_FRACTION * K[1], 0.0, PRIOR_C_PX, PRIOR_C_PX])
    mean = K + sig * rng.normal(size=5)
    lsig = PRIOR_LENS.copy()
    if k3:
        lsig[4] = K3_PRIOR_SIGMA
    lmean = lens + lsig * rng.normal(size=5)
    return CameraPrior(intrinsics=Intrinsics.from_vector(mean), sigma=sig, lens=make_lens("plumb_bob", lmean, lsig))


def _noisier_half(ds, truth, rng: np.random.Generator):  # noqa: ANN001
    """``ds`` with a random half of its stations' corners given extra noise, so that their sigma is
    NOISY_FACTOR times the others'."""
    sd = truth.pixel_sigma * np.sqrt(NOISY_FACTOR ** 2 - 1.0)
    noisy = rng.permutation(len(ds.stations))[:len(ds.stations) // 2]
    st = list(ds.stations)
    for i in noisy:
        c = np.array(st[i].corners, float)
        if len(c):
            c[:, 1:3] += rng.normal(scale=sd, size=(len(c), 2))
        st[i] = replace(st[i], corners=c)
    return replace(ds, stations=tuple(st), pixel_sigma=None)


class _Notes(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.messages.append(record.getMessage())


def _said_sigma(cal, messages: list[str]) -> bool:  # noqa: ANN001
    text = " ".join(list(cal.notes) + messages).lower()
    return any(w in text for w in ("is smaller than the residuals show", "is larger than the residuals show",
                                   "outside its range for pixel_sigma", "is smaller than the stations' poses show"))


def run(n_scenes: int, seed: int, rows: tuple[str, ...]) -> int:
    t0 = time.perf_counter()
    out: dict[str, dict[str, list]] = {r: {"nees": [], "rot": [], "tra": [], "said": []} for r in rows}
    fails: dict[str, list[str]] = {r: [] for r in rows}
    handler = _Notes()
    logging.getLogger("fg_handeye").addHandler(handler)
    for k in range(n_scenes):
        for row in rows:
            rng = np.random.default_rng([seed, k])          # the same scene for every row
            robot = row.startswith("robot")
            model = None
            if robot:      # its own generator: the scene stays the one of the other rows
                mrng = np.random.default_rng([seed, k, 2])
                model = RobotErrorModel(white_rot=np.radians(mrng.uniform(0.02, 0.1)),
                                        white_tra=mrng.uniform(1e-4, 5e-4))
                if row == "robot error smooth":
                    model = random_smooth_robot_error(mrng)
            extra = {}
            if row == "lens k3 prior":
                lrng = np.random.default_rng([seed, k, 3])
                extra["lens"] = np.r_[random_lens(lrng)[:4], lrng.uniform(-K3_RANGE, K3_RANGE)]
            ds, truth = random_board_scene(rng, robot_error=model, **extra)
            prng = np.random.default_rng([seed, k, 1])
            robust = True
            if row == "sigma estimated":
                ds = replace(ds, pixel_sigma=None)
            elif row == "sigma stated 0.5x":
                ds = replace(ds, pixel_sigma=0.5 * truth.pixel_sigma)
            elif row == "sigma stated 2x":
                ds = replace(ds, pixel_sigma=2.0 * truth.pixel_sigma)
            elif row == "robot noise stated":
                ds = replace(ds, robot_sigma=RobotSigma(rotation_rad=model.white_rot, translation_m=model.white_tra))
            elif row == "robot stated 0.5x":
                ds = replace(ds, robot_sigma=RobotSigma(rotation_rad=0.5 * model.white_rot,
                                                        translation_m=0.5 * model.white_tra))
            elif row == "noise per image":
                ds = _noisier_half(ds, truth, prng)
            elif row == "lens k3 prior":
                ds = replace(ds, camera=_prior(truth, prng, known=False, k3=True))
            elif row == "camera prior":
                ds = replace(ds, camera=_prior(truth, prng, known=False))
            elif row == "camera known":
                ds = replace(ds, camera=_prior(truth, prng, known=True))
            elif row == "no robust":
                robust = False
            handler.messages = []
            try:
                cal = calibrate_board(ds, robust=robust)
            except HandEyeError as e:
                fails[row].append(f"scene {k}: {type(e).__name__}: {e}")
                continue
            xi = pose_error(cal.m_T_camera, truth.m_T_camera)
            o = out[row]
            o["nees"].append(float(xi @ np.linalg.solve(cal.cov_m_T_camera, xi)))
            o["rot"].append(float(xi[:3] @ xi[:3]))
            o["tra"].append(float(xi[3:] @ xi[3:]))
            o["said"].append(_said_sigma(cal, handler.messages))
        if (k + 1) % 10 == 0:
            print(f"  {k + 1} scenes, {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
    print(f"{n_scenes} simulated board scenes (seed {seed}); hand-eye NEES (6 dof) per option; "
          f"{time.perf_counter() - t0:.0f} s")
    print(f"{'option':<24} {'solved':>7} {'mean NEES':>10} {'band':>11} {'> 99.9 %':>9} {'rot deg':>9} "
          f"{'tra mm':>8} {'said':>6}  verdict")
    ok_all = True
    for row in rows:
        o = out[row]
        n = len(o["nees"])
        if n == 0:
            print(f"{row:<24} {0:>7}")
            ok_all = False
            continue
        nees = np.array(o["nees"])
        half = 3 * np.sqrt(12.0 / n)
        lo, hi = 6 - half, 6 + half
        over = float(np.mean(nees > CHI2_6_999))
        said = int(np.sum(o["said"]))
        honest = nees.mean() <= hi and over <= 0.05
        # an overstated sigma may give wide bars (NEES below the band): honest, if said
        verdict = "honest" if honest and nees.mean() >= lo else ("conservative" if honest else "OVERCONFIDENT")
        if row in ("sigma stated 0.5x", "robot stated 0.5x") and not honest and said == n:
            verdict = "overconfident, said in every scene"
        ok_all &= honest or said == n
        print(f"{row:<24} {n:>4}/{n_scenes:<3} {nees.mean():>9.2f} {lo:>5.2f}-{hi:<5.2f} {100 * over:>8.1f}% "
              f"{np.degrees(np.sqrt(np.mean(o['rot']))):>9.4f} {1e3 * np.sqrt(np.mean(o['tra'])):>8.3f} "
              f"{said:>3}/{n:<3} {verdict}")
    for row in rows:
        for f in fails[row][:3]:
            print(f"  {row}: {f}")
    print("every option honest (or the tool said why not)" if ok_all else "NOT every option honest")
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenes", type=int, default=40)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--rows", default=",".join(ROWS), help="comma-separated options (default: all)")
    a = p.parse_args(argv)
    rows = tuple(r.strip() for r in a.rows.split(",") if r.strip())
    bad = [r for r in rows if r not in ROWS]
    if bad:
        p.error(f"unknown rows {bad}; choose from {', '.join(ROWS)}")
    return run(a.scenes, a.seed, rows)


if __name__ == "__main__":
    sys.exit(main())
