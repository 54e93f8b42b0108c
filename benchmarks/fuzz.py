"""Fuzz the dataset and result readers (and the whole calibrate CLI on a share of the files).

Generates hostile files from the bundled sample and a result of it (structural mutations,
damaged text, random bytes; YAML and JSON), feeds each to load_dataset / load_result, and
counts the outcomes: accepted, rejected with InvalidInputError (the expected "clear error"),
and anything else (a traceback: a bug). Every --cli-every-th dataset also goes through
`fg-handeye calibrate` (exit code must be 0, 2 or 3).

    python benchmarks/fuzz.py [--files 20000] [--seed 0] [--cli-every 50]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import random
import sys
import tempfile
import time
import traceback
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from fuzzing import dump, mutate_document, mutate_text  # noqa: E402

from fg_handeye import cli  # noqa: E402
from fg_handeye.io.dataset import load_dataset  # noqa: E402
from fg_handeye.errors import InvalidInputError  # noqa: E402
from fg_handeye.io.files import read_document  # noqa: E402
from fg_handeye.io.result import load_result  # noqa: E402


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--files", type=int, default=20000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--cli-every", type=int, default=50)
    a = p.parse_args()
    rng = random.Random(a.seed)
    sample = ROOT / "data/eye_in_hand/dataset.yaml"
    ds_doc, ds_text = read_document(sample), sample.read_text()
    counts = {"accepted": 0, "rejected": 0, "traceback": 0}
    cli_codes: dict[int, int] = {}
    bugs: list[str] = []
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        res_path = Path(tmp) / "result.yaml"
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            cli.main(["calibrate", str(sample), "-o", str(res_path)])
        res_doc, res_text = read_document(res_path), res_path.read_text()
        for k in range(a.files):
            kind = rng.randrange(3)
            is_result = rng.random() < 0.4
            json_format = rng.random() < 0.5
            f = Path(tmp) / f"f{k % 7}.{'json' if json_format else 'yaml'}"
            if kind == 0:
                f.write_text(dump(mutate_document(res_doc if is_result else ds_doc, rng, rng.randint(1, 6)), json_format))
            elif kind == 1:
                f.write_text(mutate_text(res_text if is_result else ds_text, rng))
            else:
                f.write_bytes(bytes(rng.randrange(256) for _ in range(rng.randrange(200))))
            try:
                (load_result if is_result else load_dataset)(f)
                counts["accepted"] += 1
            except InvalidInputError:
                counts["rejected"] += 1
            except Exception:
                counts["traceback"] += 1
                bugs.append(traceback.format_exc().splitlines()[-1])
            if not is_result and k % a.cli_every == 0:
                with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
                    try:
                        code = cli.main(["calibrate", str(f), "-o", str(Path(tmp) / "out.yaml")])
                    except Exception:
                        code = -1
                        bugs.append("cli: " + traceback.format_exc().splitlines()[-1])
                cli_codes[code] = cli_codes.get(code, 0) + 1
    dt = time.perf_counter() - t0
    print(f"fuzzed {a.files} generated files (seed {a.seed}) in {dt:.1f} s: {counts['accepted']} accepted, "
          f"{counts['rejected']} rejected with a clear error, {counts['traceback']} tracebacks")
    print(f"calibrate CLI on {sum(cli_codes.values())} of them: exit codes {dict(sorted(cli_codes.items()))}")
    for b in bugs[:10]:
        print("  BUG", b)
    ok = counts["traceback"] == 0 and all(c in (0, 2, 3) for c in cli_codes)
    print("zero tracebacks" if ok else "TRACEBACKS FOUND")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
