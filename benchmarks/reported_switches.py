"""Why the reported hand-eye lost to a plain joint fit (issue 19): the constant transform's
switches, on a few leave-one-out folds of a real capture, from one fg_handeye fit per fold.

board_calibrate's ``constant_transform`` is wrapped so that every variant is fitted from the same
joint (GLS) estimate: ``robot/gls`` (the robot error's metric, each pose a variable under the
model's per-station covariance, the camera held at the GLS one: the estimator before issue 19),
``pixels/gls`` (the poses held, every corner alike, the GLS camera: the result's),
``pixels/free`` (the same, the camera fitted too), ``pixels/free/equal`` (as the last, the
station sigmas dropped before the call), and ``gls`` (the joint estimate itself).  Beside them
Daniilidis and the plain joint fit of real_captures.py.  Each fold prints its held-out RMS [px]
at the reported pose (flushed), the last line the RMS over the folds.  The capture is imported
and detected into /tmp/r19 once and read back from there.

    python benchmarks/reported_switches.py CAPTURE FOLD,FOLD,...   (fold = station index)
"""
import sys, time
from pathlib import Path
from dataclasses import replace
import numpy as np
sys.path.insert(0, str(Path(__file__).resolve().parent))
import real_captures as rc
from fg_handeye.io.dataset import load_dataset
from fg_handeye.solve import board_noise, board_calibrate
from fg_handeye.solve.pipeline import calibrate

if __name__ != "__main__":
    raise SystemExit("a script: python benchmarks/reported_switches.py CAPTURE FOLDS")
name = sys.argv[1]; folds = [int(x) for x in sys.argv[2].split(",")]
tmp = Path("/tmp/r19"); tmp.mkdir(exist_ok=True); found = tmp / f"{name}_corners.yaml"
if found.exists():
    ds = load_dataset(found)
else:
    ds, _ = rc.import_capture(name, tmp)
stash = {}
orig = board_noise.constant_transform
def both(b, ref_gls, sigma, model, params):
    out = {}
    for m, c in (("robot", "gls"), ("pixels", "gls"), ("pixels", "free"), ("pixels", "free/equal")):
        board_noise.CONSTANT_METRIC = m; board_noise.CONSTANT_CAMERA = c.split("/")[0]
        out[m + "/" + c] = orig(b if "equal" not in c else replace(b, rel=None), ref_gls, sigma, model, params)
    stash["rel"] = b.rel; stash["nst"] = len(b.idx); stash["ncorner"] = b.n_obs // 2
    board_noise.CONSTANT_METRIC = "pixels"; board_noise.CONSTANT_CAMERA = "gls"
    stash.update({m: out[m][0].estimate for m in out}); stash["gls"] = ref_gls.estimate
    out["pixels"] = out["pixels/gls"]
    stash["model"] = model
    return out["pixels"]
board_calibrate.constant_transform = both
res = {}
n = len(ds.stations)
for i in folds:
    rest = [j for j in range(n) if j != i]
    t0 = time.perf_counter()
    out, cam = rc.solve_opencv(ds, rest)
    tsai = out["TSAI"][0]
    ans = {"DANIILIDIS": out["DANIILIDIS"][0], "plain free": rc.plain_fit(ds, rest, tsai, False)}
    stash.clear()
    sub = replace(ds, stations=tuple(ds.stations[j] for j in rest))
    cal = calibrate(sub)
    if stash:
        from fg_handeye.core.camera import make_lens
        for m in ("robot/gls", "pixels/gls", "pixels/free", "pixels/free/equal", "gls"):
            e = stash[m]
            ans["fg " + m] = rc.Answer(e.m_T_c, e.w_T_t, np.asarray(e.K[:5], float),
                                       make_lens("plumb_bob", [*np.asarray(e.K[5:9], float), 0.0]))
    ans["fg result"] = rc.Answer(cal.m_T_camera, cal.w_T_target, cal.intrinsics.vector(), cal.lens)
    for k, a in ans.items():
        res.setdefault(k, []).append(rc.residuals(ds, [i], a))
    print(f"fold {ds.stations[i].id}: " + "  ".join(f"{k} {rc.rms(r[-1]):.3f}" for k, r in res.items()),
          f"({time.perf_counter()-t0:.0f} s) model: {stash.get('model').describe() if stash else 'none'}; used {stash.get('nst')} st {stash.get('ncorner')} corners of {sum(len(ds.stations[j].corners) for j in rest)}; rel {None if stash.get('rel') is None else np.round(stash['rel'], 2)}", flush=True)
print("TOTAL " + name + " folds " + ",".join(ds.stations[i].id for i in folds) + ": " +
      "  ".join(f"{k} {rc.rms(np.concatenate(r)):.3f}" for k, r in res.items()))
