"""Scale: time calibrate (load, closed form, refinement, covariances) at 100, 1,000, 10,000 stations.

Targets: 10,000 stations in under 5 s on a 2-core machine, and time growing no faster than
linearly (10,000 costs at most 15x of 1,000). Each size is a simulated eye-in-hand capture (half
translations, half rotations, 0.5 px), written as YAML and as JSON and calibrated from the file;
the best of --repeat runs is reported.

With --lens, every pixel goes through a plumb_bob lens (k1 -0.28, k2 0.19, p1 5e-4, p2 -3e-4) and
the calibration estimates it (--distortion plumb_bob: Cal3DS2 in the graph).

    python benchmarks/scale.py [--sizes 100 1000 10000] [--repeat 3] [--lens]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

from fg_handeye import calibrate, load_dataset
from fg_handeye.solve.pipeline import Options
from fg_handeye.core.camera import make_lens
from fg_handeye.io.dataset import save_dataset
from fg_handeye.sim.point import simulate


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", type=int, nargs="+", default=[100, 1000, 10000])
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--lens", action="store_true", help="pixels through a lens, estimated")
    a = p.parse_args()
    lens = make_lens("plumb_bob", [-0.28, 0.19, 5e-4, -3e-4, 0.0]) if a.lens else None
    options = Options(distortion="plumb_bob") if a.lens else Options()
    totals: dict[tuple[str, int], float] = {}
    print(f"{'stations':>9s} {'format':>6s} {'load':>7s} {'closed':>7s} {'LM':>7s} {'cov':>7s} {'total':>7s}  [s]")
    with tempfile.TemporaryDirectory() as tmp:
        for n in a.sizes:
            half = max((n - 1) // 2, 5)
            ds, _ = simulate(seed=n, n_translations=half, n_rotations=n - 1 - half, sigma_px=0.5, lens=lens)
            for fmt in ("yaml", "json"):
                path = Path(tmp) / f"d{n}.{fmt}"
                save_dataset(ds, path)
                best = None
                for _ in range(a.repeat):
                    t0 = time.perf_counter()
                    loaded = load_dataset(path)
                    t1 = time.perf_counter()
                    cal = calibrate(loaded, options)
                    t2 = time.perf_counter()
                    row = (t1 - t0, cal.timings_s["closed_form"], cal.timings_s["lm"],
                           cal.timings_s["covariance"], t2 - t0)
                    best = row if best is None or row[-1] < best[-1] else best
                totals[(fmt, n)] = best[-1]
                print(f"{len(ds.stations):9d} {fmt:>6s} " + " ".join(f"{v:7.3f}" for v in best))
    ok = True
    for fmt in ("yaml", "json"):
        if (fmt, 10000) in totals and (fmt, 1000) in totals:
            growth = totals[(fmt, 10000)] / totals[(fmt, 1000)]
            print(f"{fmt}: 10,000 stations {totals[(fmt, 10000)]:.2f} s (target < 5 s), "
                  f"10,000 / 1,000 = {growth:.1f}x (target <= 15x)")
            ok &= totals[(fmt, 10000)] < 5 and growth <= 15
    print("targets met" if ok else "TARGETS MISSED")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
