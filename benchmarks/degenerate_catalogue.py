"""A catalogue of degenerate and weak captures: what `fg-handeye calibrate` says about each.

Each capture is simulated (true geometry, 0.5 px noise), written as a dataset, and calibrated
with the CLI; the script prints a markdown table of the exit code and the message (the error
line, or the weak-direction warnings), for docs/degeneracy.md.

    python benchmarks/degenerate_catalogue.py > /tmp/table.md
"""

from __future__ import annotations

import contextlib
import io
import sys
import tempfile
from pathlib import Path

import numpy as np

from fg_handeye import cli
from fg_handeye.io.dataset import save_dataset
from fg_handeye.sim.point import simulate

BASE = dict(setup="eye_in_hand", seed=11, n_translations=10, n_rotations=10, sigma_px=0.5, distance_m=0.6)

CASES = [
    ("a good capture (reference)", {}),
    ("coplanar translations (no depth change)", dict(translation_extent=(0.25, 0.25, 0.0))),
    ("translations nearly without depth change (1 %); rotations vary the distance", dict(translation_extent=(0.25, 0.25, 0.01))),
    ("translations along one line", dict(translation_extent=(0.25, 0.0, 0.0))),
    ("too few translations (4)", dict(n_translations=4)),
    ("too few rotations (1)", dict(n_rotations=1)),
    ("no rotations", dict(n_rotations=0)),
    ("rotations all about one axis", dict(rotation_axis=(0.0, 1.0, 0.0), rotation_deg=(5, 20))),
    ("tiny rotations (0.1-0.4 deg)", dict(rotation_deg=(0.1, 0.3), roll_deg=0.2, view_spread=0.0, distance_range=(1, 1))),
    ("small rotations (1-2 deg)", dict(rotation_deg=(1, 1.5), roll_deg=0.5, view_spread=0.0, distance_range=(1, 1))),
    ("few stations, large noise (6 + 3, 2 px)", dict(n_translations=6, n_rotations=3, sigma_px=2.0)),
    ("small translations (1 % of the distance)", dict(translation_extent=(0.01, 0.01, 0.01))),
]


def run_case(kw: dict) -> tuple[int, str]:
    ds, _ = simulate(**{**BASE, **kw})
    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / "d.yaml"
        save_dataset(ds, p)
        err, out = io.StringIO(), io.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
            code = cli.main(["calibrate", str(p)])
    lines = [ln.replace(str(p), "d.yaml") for ln in err.getvalue().splitlines() if ln.strip()]
    return code, " / ".join(lines) if lines else "(no warning)"


def main() -> int:
    print("| capture | exit | message |")
    print("|---|---|---|")
    for name, kw in CASES:
        code, msg = run_case(kw)
        print(f"| {name} | {code} | {msg.replace('|', '/')} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
