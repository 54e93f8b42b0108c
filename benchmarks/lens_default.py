"""The default lens policy of a fixed point where the dataset gives no lens (issue 20): honest on
every lens, wherever the point falls.

Random scenes (fg_handeye.sim.point.random_scene: random intrinsics, 640x480 to 1920x1080, point
at 0.3-1.5 m, 6-30 translations, 4-30 rotations, 0.2-1 px noise, both setups, half with
pixel_sigma stated and half estimated, a quarter shuffled without hints, a quarter in mm), no
camera in the dataset, calibrated from a file with the default options (``--distortion auto``).
What issue 20 found hidden is varied:

- the point's farthest normalised radius, ``hypot(du / (W/2), dv / (H/2))`` from the image centre
  over the stations' true pixels (1 at the middle of an edge, 1.41 in a corner), aimed at a
  uniform draw in 0.3-1.3 (rotation stations up to that radius, translations shrunk with it; the
  simulator's border margin lowered from 0.06 to 0.03 of the image so that 1.3 is reachable) and
  measured after the fact; the rows are binned by the measured radius;
- lens scenes: plumb_bob, k1 uniform in [-0.45, 0], k2 in [-0.05, 0.3], p1, p2 within +-2e-3, no
  k3 (the published calibrations of real cameras listed at ``lens_choice.LENS_PRIOR_SIGMA``: k1
  -0.42 to +0.17, k2 of the barrel lenses +0.045 to +0.32, |p| up to 5e-3); pinhole scenes: no lens.

The bound is benchmarks/yardstick.py (numpy only, no estimator code) at the true values with the
true pixel sigma, of the model the result says it estimated (its estimated lens coefficients, and
the zero-mean prior the result's ``lens_model`` states, read from the result's text: a Bayesian
bound); for pinhole scenes also the pinhole bound (nothing about a lens estimated: what
estimating a lens that is not there costs). Printed per kind (lens / pinhole) and radius bin:
scenes, exits, RMS error / bound (rotation, translation), mean NEES of the hand-eye (6 dof) and of
the intrinsics (5 dof), the scenes beyond the chi-square 99.9 % point (hand-eye 22.46, intrinsics
20.52), scenes not converged, scenes with the lens advice note.

    python benchmarks/lens_default.py [--scenes 200] [--seed 0] [--distortion auto]
"""

from __future__ import annotations

import argparse
import math
import re
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import yardstick  # noqa: E402

from fg_handeye import calibrate, load_dataset  # noqa: E402
from fg_handeye.solve.options import Options  # noqa: E402
from fg_handeye.core.camera import make_lens  # noqa: E402
from fg_handeye.core.geometry import pose_error  # noqa: E402
from fg_handeye.io.dataset import save_dataset  # noqa: E402
from fg_handeye.errors import InvalidInputError  # noqa: E402
import fg_handeye.sim.point as sim  # noqa: E402

#: the simulator's border margin here (its default 0.06 caps the corner's radius at 1.24)
MARGIN = 0.03
RADIUS = (0.3, 1.3)
BINS = (0.3, 0.55, 0.8, 1.05, 1.45)
CHI2_999 = {6: 22.458, 5: 20.515}
NEES_HE, NEES_K, RATIO_LENS, RATIO_PINHOLE = (4.5, 8.0), (3.5, 7.0), 1.2, 1.5
ADVICE = "the capture cannot determine the lens"


def draw_lens(rng: np.random.Generator):
    return make_lens("plumb_bob", [rng.uniform(-0.45, 0.0), rng.uniform(-0.05, 0.3),
                                   *rng.uniform(-2e-3, 2e-3, 2), 0.0])


def farthest_radius(uv: np.ndarray, size: tuple[int, int]) -> float:
    w, h = size
    return float(np.max(np.hypot((uv[:, 0] - w / 2) / (w / 2), (uv[:, 1] - h / 2) / (h / 2))))


def make_scene(rng: np.random.Generator, with_lens: bool):
    """A scene aimed at a farthest radius in :data:`RADIUS` (redrawn where the simulator finds no
    station for the lens)."""
    for _ in range(50):
        target = rng.uniform(*RADIUS)
        lens = draw_lens(rng) if with_lens else None
        # rotation stations up to the target radius from the reference pixel (within 0.1 of the
        # image of the centre); translations of 0.25 x the distance reach about 0.5: shrunk below
        lateral = 0.25 * min(1.0, target / 0.9)
        try:
            return (*sim.random_scene(rng, lens=lens, view_spread=max(target / 2 - 0.1, 0.02),
                                      translation_extent=(lateral, lateral, 0.25)), target)
        except InvalidInputError:
            continue
    raise RuntimeError("no scene found")


def prior_of(lens_model_text: str | None, names: list[str]) -> np.ndarray | None:
    """The zero-mean prior std-devs the result's ``lens_model`` states (``1 sigma k1 0.25, ...``)."""
    if not lens_model_text or "1 sigma" not in lens_model_text:
        return None
    said = dict(re.findall(r"\b(k\d|p\d) ([0-9.eE+-]+)", lens_model_text.split("1 sigma", 1)[1]))
    return np.array([float(said[n]) for n in names])


def run(kind: str, n: int, seed: int, tmp: Path, options: Options) -> list[dict]:
    rng = np.random.default_rng([seed, 0 if kind == "lens" else 1])
    rows = []
    for k in range(n):
        ds, truth, target = make_scene(rng, kind == "lens")
        radius = farthest_radius(truth.uv_true_px, ds.image_size)
        path = tmp / f"{kind}{k}.{'json' if k % 2 else 'yaml'}"
        save_dataset(ds, path)
        row = dict(k=k, radius=radius, target=target, stated=ds.pixel_sigma is not None,
                   k1=0.0 if truth.lens is None else float(truth.lens.coefficients[0]))
        try:
            cal = calibrate(load_dataset(path), options)
        except Exception as e:  # an exit is a result of the benchmark
            rows.append(dict(row, failed=f"{type(e).__name__}: {e}"))
            continue
        true_lens = np.zeros(5) if truth.lens is None else truth.lens.coefficients
        est = cal.lens_estimated if cal.lens is not None else np.zeros(5, bool)
        names = [c for c, e in zip(("k1", "k2", "p1", "p2", "k3"), est) if e]
        sig = prior_of(cal.lens_choice, names) if names else None
        args = (ds.setup.value, ds.base_T_flange(), truth.m_T_camera, truth.intrinsics.vector(), truth.w_p_point,
                truth.pixel_sigma)
        crb = yardstick.bound(*args, lens=true_lens, lens_free=est, lens_sigma=sig)
        pin = yardstick.bound(*args) if truth.lens is None else None
        xi = pose_error(cal.m_T_camera, truth.m_T_camera)
        dk = cal.intrinsics.vector() - truth.intrinsics.vector()
        rows.append(dict(
            row, failed=None, bound_ratio=np.nan if pin is None else np.trace(crb[:3, :3]) / np.trace(pin[:3, :3]), rot=xi[:3] @ xi[:3], tra=xi[3:] @ xi[3:],
            rot_b=np.trace(crb[:3, :3]), tra_b=np.trace(crb[3:6, 3:6]),
            rot_p=np.nan if pin is None else np.trace(pin[:3, :3]), tra_p=np.nan if pin is None else np.trace(pin[3:6, 3:6]),
            nees_he=float(xi @ np.linalg.solve(cal.cov_m_T_camera, xi)),
            nees_k=float(dk @ np.linalg.solve(cal.cov_intrinsics, dk)),
            converged=cal.converged, advice=any(ADVICE in m for m in cal.notes), lens=bool(est.any())))
    return rows


def summarise(rows: list[dict]) -> dict:
    ok = [r for r in rows if r["failed"] is None]
    col = lambda key: np.array([r[key] for r in ok], dtype=float)  # noqa: E731
    out = dict(n=len(rows), ok=len(ok), exits=len(rows) - len(ok))
    if ok:
        out.update(rot=math.sqrt(np.mean(col("rot") / col("rot_b"))), tra=math.sqrt(np.mean(col("tra") / col("tra_b"))),
                   rot_p=math.sqrt(np.mean(col("rot") / col("rot_p"))), tra_p=math.sqrt(np.mean(col("tra") / col("tra_p"))),
                   nees_he=float(np.mean(col("nees_he"))), nees_k=float(np.mean(col("nees_k"))),
                   beyond_he=int(np.sum(col("nees_he") > CHI2_999[6])), beyond_k=int(np.sum(col("nees_k") > CHI2_999[5])),
                   beyond=int(np.sum((col("nees_he") > CHI2_999[6]) | (col("nees_k") > CHI2_999[5]))),
                   not_converged=int(np.sum(~col("converged").astype(bool))), advice=int(np.sum(col("advice"))),
                   lens=int(np.sum(col("lens"))))
    return out


def line(label: str, s: dict, pinhole: bool) -> str:
    if not s.get("ok"):
        return f"{label:28s}{s['n']:5d}{s['exits']:6d}   (no scene)"
    pin = f"{s['rot_p']:7.2f}/{s['tra_p']:<6.2f}" if pinhole else " " * 14
    return (f"{label:28s}{s['n']:5d}{s['exits']:6d}{s['rot']:8.2f}/{s['tra']:<6.2f}{pin}{s['nees_he']:9.2f}"
            f"{s['nees_k']:8.2f}{s['beyond_he']:5d}/{s['beyond_k']:<4d}{s['not_converged']:6d}{s['advice']:7d}{s['lens']:6d}")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenes", type=int, default=200, help="scenes per kind (lens, pinhole)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--distortion", default="auto", help="--distortion (default: the default, auto)")
    p.add_argument("--kinds", default="lens,pinhole", help="which scenes: lens, pinhole or both")
    a = p.parse_args()
    sim.MARGIN = MARGIN
    options = Options(distortion=a.distortion)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        rows = {kind: run(kind, a.scenes, a.seed, Path(tmp), options) for kind in a.kinds.split(",")}
    print(f"fg_handeye lens_default benchmark: {a.scenes} scenes of each of {a.kinds} (seed {a.seed}), "
          f"no camera in the dataset, --distortion {a.distortion}; {time.perf_counter() - t0:.0f} s")
    print(f"{'scenes':28s}{'n':>5s}{'exits':>6s}{'err/bound':>14s}{'err/pinhole b.':>15s}{'NEES he':>8s}"
          f"{'NEES K':>8s}{'>99.9%':>10s}{'LMcap':>6s}{'advice':>7s}{'lens':>6s}")
    verdict = []
    for kind, rs in rows.items():
        pinhole = kind == "pinhole"
        s = summarise(rs)
        print(line(f"{kind}: all", s, pinhole))
        for lo, hi in zip(BINS[:-1], BINS[1:]):
            print(line(f"  radius {lo:.2f}-{hi:.2f}", summarise([r for r in rs if lo <= r["radius"] < hi]), pinhole))
        for st in (True, False):
            print(line(f"  pixel_sigma {'stated' if st else 'estimated'}", summarise([r for r in rs if r["stated"] == st]),
                       pinhole))
        if kind == "lens":
            for lo, hi in ((-0.46, -0.3), (-0.3, -0.15), (-0.15, 0.01)):
                print(line(f"  k1 {lo:+.2f} to {hi:+.2f}", summarise([r for r in rs if lo <= r["k1"] < hi]), pinhole))
        if s.get("ok"):
            if s["exits"]:
                verdict.append(f"{kind}: {s['exits']} exits")
            if not NEES_HE[0] <= s["nees_he"] <= NEES_HE[1]:
                verdict.append(f"{kind}: NEES hand-eye")
            if not NEES_K[0] <= s["nees_k"] <= NEES_K[1]:
                verdict.append(f"{kind}: NEES intrinsics")
            if max(s["rot"], s["tra"]) > RATIO_LENS:
                verdict.append(f"{kind}: error/bound")
            if pinhole and max(s["rot_p"], s["tra_p"]) > RATIO_PINHOLE:
                verdict.append(f"{kind}: error/pinhole bound")
            if s["beyond"] > max(1, s["ok"] // 200):   # scenes beyond on the hand-eye or the intrinsics
                verdict.append(f"{kind}: beyond 99.9 %")
            if s["not_converged"]:
                verdict.append(f"{kind}: LM cap")
    ranges = [r["radius"] for rs in rows.values() for r in rs]
    print(f"measured farthest radius: {min(ranges):.2f} to {max(ranges):.2f}")
    for kind, rs in rows.items():
        if kind == "pinhole":
            b = [r["bound_ratio"] for r in rs if r["failed"] is None]
            if b:
                print(f"pinhole scenes: the bound of the model estimated over the pinhole bound (rotation, RMS of the "
                      f"1-sigma ratio): {math.sqrt(np.mean(b)):.2f}")
        for r in rs:
            if r["failed"] is None and (r["nees_he"] > CHI2_999[6] or r["nees_k"] > CHI2_999[5]):
                print(f"  beyond 99.9 %: {kind} scene {r['k']} (radius {r['radius']:.2f}, k1 {r['k1']:+.3f}, pixel_sigma "
                      f"{'stated' if r['stated'] else 'estimated'}): NEES hand-eye {r['nees_he']:.1f}, intrinsics "
                      f"{r['nees_k']:.1f}")
        for r in rs:
            if r["failed"]:
                print(f"  EXIT scene {r['k']} (radius {r['radius']:.2f}, k1 {r['k1']:+.3f}): {r['failed'][:300]}")
    print("targets (issue 20): NEES hand-eye 4.5-8, intrinsics 3.5-7; error/bound <= 1.2 (the model estimated); "
          "pinhole scenes error/pinhole bound <= 1.5; at most 1 in 200 beyond 99.9 %; no exits; every scene converged")
    print("targets met" if not verdict else "TARGETS MISSED: " + "; ".join(verdict))
    return 0 if not verdict else 1


if __name__ == "__main__":
    sys.exit(main())
