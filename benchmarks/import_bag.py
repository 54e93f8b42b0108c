"""import-bag speed and memory: images/s and peak memory on generated bags of two lengths.

Writes bags with rosbags' own writers (tests/bags.py: a 3-link tf chain at 50 Hz, still 1.2 s /
move 0.8 s per station, 1280x720 mono8 raw images at 10 Hz, i.e. 20 images per station and
one chosen per station), then imports each in a fresh process and reports that process's
wall time, images/s (every image of the bag is read; the chosen ones are decoded and written
as PNG) and peak resident memory (ru_maxrss), plus the peak of Python allocations
(tracemalloc, in a second run: it slows the import).  Streaming shows as a peak memory that
does not grow with the bag's length.  Station images are 25 rendered views reused in turn
(the import does not look at their content).

    python benchmarks/import_bag.py [--images 500 2000] [--kinds ros1 sqlite3 mcap]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

SIZE = (1280, 720)
PER_STATION = 20  # images per station at 10 Hz over 1.2 s still + 0.8 s move
N_VIEWS = 25


def _child(bag: str, out: str, trace: bool) -> None:
    import tracemalloc

    from fg_handeye.io.dataset import Marker
    from fg_handeye.ros.bag import ImportOptions, import_bag

    if trace:
        tracemalloc.start()
    t = time.perf_counter()
    res = import_bag(bag, out, ImportOptions(marker=Marker(type="aruco", dictionary="DICT_4X4_50", id=0)))
    wall = time.perf_counter() - t
    peak = tracemalloc.get_traced_memory()[1] if trace else None
    print(json.dumps({"wall_s": wall, "images": res.n_images, "stations": len(res.stations), "poses_and_stamps": res.timings_s["poses_and_stamps"], "images_s": res.timings_s["images"],
                      "maxrss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                      "traced_peak_mb": None if peak is None else peak / 2**20}))


def _write(path: Path, kind: str, n_images: int, views: list) -> float:
    from bags import BagSpec, camera_info_of, write_bag
    from fg_handeye.sim.point import simulate

    n = -(-(n_images + 8) // PER_STATION)  # 20 n - 8 images: at least n_images
    ds, truth = simulate(seed=1, n_translations=n // 2, n_rotations=n - 1 - n // 2, sigma_px=0.0, image_size=SIZE)
    spec = BagSpec(kind=kind, still_s=1.2, move_s=0.8, image_hz=10.0, tf_hz=50.0,
                   camera_info=camera_info_of(truth.intrinsics.K(), SIZE))
    t = time.perf_counter()
    write_bag(path, ds.base_T_flange(), spec, image_of=lambda i: views[i % len(views)], grey_shape=SIZE[::-1])
    return time.perf_counter() - t


def _size_mb(path: Path) -> float:
    return (sum(p.stat().st_size for p in path.rglob("*")) if path.is_dir() else path.stat().st_size) / 2**20


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--images", type=int, nargs="+", default=[500, 2000])
    p.add_argument("--kinds", nargs="+", default=["ros1", "sqlite3", "mcap"])
    p.add_argument("--child", nargs=3, metavar=("BAG", "OUT", "TRACE"), help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.child:
        _child(args.child[0], args.child[1], args.child[2] == "1")
        return 0

    from fg_handeye.vision.marker import read_image
    from fg_handeye.sim.point import ImageOptions, render_images, simulate

    with tempfile.TemporaryDirectory(prefix="fg_bench_bag_") as tmp:
        tmp = Path(tmp)
        ds, truth = simulate(seed=2, n_translations=12, n_rotations=N_VIEWS - 13, sigma_px=0.0, image_size=SIZE)
        rds = render_images(ds, truth, tmp / "views", ImageOptions(), rng=np.random.default_rng(2))
        views = [read_image(tmp / "views" / s.image) for s in rds.stations]
        print(f"load average {os.getloadavg()[0]:.2f}; import-bag on generated bags: {SIZE[0]}x{SIZE[1]} mono8 raw images at 10 Hz, tf 50 Hz, "
              f"{PER_STATION} images per station")
        for kind in args.kinds:
            for n_images in args.images:
                bag = tmp / (f"b{n_images}.bag" if kind == "ros1" else f"b{n_images}")
                wt = _write(bag, kind, n_images, views)
                runs = []
                for trace in ("0", "1"):
                    out = tmp / f"ds_{kind}_{n_images}_{trace}"
                    r = subprocess.run([sys.executable, __file__, "--child", str(bag), str(out), trace],
                                       capture_output=True, text=True, check=True)
                    runs.append(json.loads(r.stdout.strip().splitlines()[-1]))
                    shutil.rmtree(out)
                a, b = runs
                print(f"{kind:8s} {a['images']:5d} images ({_size_mb(bag):6.0f} MB, written in {wt:5.1f} s): "
                      f"import {a['wall_s']:5.2f} s = {a['images'] / a['wall_s']:6.0f} images/s, "
                      f"(pass 1 {a['poses_and_stamps']:.2f} s, {a['stations']} PNGs {a['images_s']:.2f} s); peak RSS {a['maxrss_mb']:5.0f} MB, "
                      f"Python allocations peak {b['traced_peak_mb']:5.1f} MB")
                if bag.is_dir():
                    shutil.rmtree(bag)
                else:
                    bag.unlink()
    return 0


if __name__ == "__main__":
    sys.exit(main())
