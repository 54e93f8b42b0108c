"""What users run today on board captures: OpenCV's seven hand-eye methods, on simulated scenes.

Scenes: fg_handeye.sim.board.random_board_scene (random image size 640x480-1920x1080, random
intrinsics without skew and a plumb_bob lens with k1 in [-0.4, 0.1], k2 in [-0.1, 0.25], |p| <=
1e-3; 8-30 free-motion stations; 0.2-1 px noise; either setup; a checkerboard, or a ChArUco board
seen in partial views). Each scene is written to a file and read back, as a user would.

Each solver is one function ``solve(dataset) -> {name: (m_T_camera, w_T_target)}`` in SOLVERS.
OpenCV's is ``solve_opencv``: intrinsics and lens from cv2.calibrateCamera on the corners (k3
held at 0), per-station cv2.solvePnP, then calibrateHandEye (TSAI, PARK, HORAUD, ANDREFF,
DANIILIDIS; the board pose the mean over stations) and calibrateRobotWorldHandEye (SHAH, LI).
fg_handeye's column plugs in as one more entry of SOLVERS (``lambda ds: {"fg_handeye":
solve_fg(ds)}``) once the graph takes boards; every solver sees the same files.

Prints, per method, over all scenes: RMS of the hand-eye's rotation error (deg) and translation
error (mm), both from ``pose_error`` (the tangent at the estimate, split into rad and m), the
same for the board pose, the median translation error, and failures (an exception is a result,
not a crash).

With ``--images`` every station is rendered (vision/render_board.py: through the lens, blur 0.7 px,
noise 2 grey levels) and the corners found by vision/board.py (order made consistent), end to end;
the board pose is then compared up to the board's symmetries (the detected order defines the frame).
Each scene then has its own generator, ``default_rng([seed, k])``, so a scene is the same whether
rendered alone, in parallel (``--jobs N``: scenes rendered and detected in N processes) or read
back from ``--cache DIR`` (the detected dataset of each scene kept there; rendering dominates the
run).  The dataset's ``pixel_sigma`` is removed (the detector's noise, about 0.04 px with tails, is
not the scene's 0.2-1 px: fg_handeye estimates it), and the bound uses each scene's measured
corner noise (iid: per coordinate, RMS distance to the true projections / sqrt 2; or the fitted
model below) and the board frame the detected order defines.

The Cramer-Rao bound is board_yardstick.py's (numpy only, no estimator code), at the truth.  With
``--images`` the detector's error structure is measured from the ground truth (detected minus the
true projections): per scene an ML fit of iid noise plus a camera-frame pose perturbation shared
by one image's corners (board_yardstick.fit_station_noise), with one sigma for all images and
with one per image, the low-order structure per image each model leaves (structure_check), and
fg_handeye's ratios to the bound under each of the three models (MODELS); the targets are judged
against the last, the fullest.

With ``--true-camera`` the seven methods also run given the true intrinsics and lens (rows
marked ``*``): the share of their error that comes from calibrateCamera.  With
``--fg-poses-exact`` fg_handeye also runs told the robot's poses are exact (row ``fg_exact``).

    python benchmarks/vs_opencv.py [--scenes 120] [--seed 0] [--images [--cache DIR] [--jobs N] [--render-only]]
                                   [--true-camera] [--fg-poses-exact] [--dump FILE.json]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")   # small dense systems: on 2 shared cores threads only contend

import numpy as np  # noqa: E402

from dataclasses import replace

from fg_handeye.io.dataset import Dataset, load_dataset, save_dataset
from fg_handeye.core.geometry import pose_error
from fg_handeye.sim.board import random_board_scene, write_board_simulation
from fg_handeye.core.target import MIN_CORNERS
from fg_handeye.vision.board import detect_dataset_boards, symmetry_pose
from fg_handeye.vision.opencv_handeye import opencv_methods

sys.path.insert(0, str(Path(__file__).resolve().parent))
import board_yardstick  # noqa: E402  (the independent bound: numpy only, no estimator code)

Array = np.ndarray
Solver = Callable[[Dataset], dict[str, tuple[Array, Array]]]


def solve_opencv(ds: Dataset) -> dict[str, tuple[Array, Array]]:
    """The seven OpenCV methods, their inputs from calibrateCamera + PnP on the dataset's corners."""
    run = opencv_methods(ds)
    return {name: (r.m_T_camera, r.w_T_target) for name, r in run.results.items()}


#: the last fg_handeye calibration of a scene (its covariance, for NEES and the bound)
LAST: dict[str, object] = {}


def solve_fg(ds: Dataset) -> dict[str, tuple[Array, Array]]:
    """fg_handeye: the board in the factor graph, lens and robot noise estimated (the defaults)."""
    from fg_handeye.solve.pipeline import calibrate

    cal = calibrate(ds)
    LAST["fg_handeye"] = cal
    return {"fg_handeye": (cal.m_T_camera, cal.w_T_target)}


def solve_fg_exact(ds: Dataset) -> dict[str, tuple[Array, Array]]:
    """``--fg-poses-exact``: fg_handeye told the poses are exact (``robot_sigma`` 1e-9, as they are
    in these scenes) instead of estimating the robot's noise: a diagnostic of what that costs."""
    from fg_handeye.solve.pipeline import calibrate
    from fg_handeye.io.dataset import RobotSigma

    cal = calibrate(replace(ds, robot_sigma=RobotSigma(rotation_rad=1e-9, translation_m=1e-9)))
    LAST["fg_exact"] = cal
    return {"fg_exact": (cal.m_T_camera, cal.w_T_target)}


SOLVERS: list[Solver] = [solve_fg, solve_opencv]


def opencv_with_true_camera(truth) -> Solver:  # noqa: ANN001
    """The seven methods given the TRUE intrinsics and lens (``--true-camera``): how much of
    their error comes from calibrateCamera."""
    from fg_handeye.vision.opencv_handeye import CameraModel

    def solve_opencv_true_camera(ds: Dataset) -> dict[str, tuple[Array, Array]]:
        run = opencv_methods(ds, CameraModel(intrinsics=truth.intrinsics, distortion=truth.distortion))
        return {f"{name}*": (r.m_T_camera, r.w_T_target) for name, r in run.results.items()}

    return solve_opencv_true_camera


def board_frames(target) -> list[Array]:  # noqa: ANN001
    """The target frames a detector's corner order may define: one per symmetry of the board."""
    return [np.linalg.inv(symmetry_pose(target.all_points(), p)) for p in target.symmetries()]


def _corner_errors(ds: Dataset, truth) -> list[float]:  # noqa: ANN001
    """Distances [px] of the detected corners to the true projections (each matched to the nearest)."""
    out = []
    for s, t in zip(ds.stations, truth.corners_true):
        if s.corners is not None:
            out.extend(np.linalg.norm(s.corners[:, None, 1:] - t[None, :, 1:], axis=2).min(axis=1))
    return out


def _truth_errors(ds: Dataset, truth) -> tuple[list[Array], list[Array], list[Array]]:  # noqa: ANN001
    """Per station with corners: the detected corners' errors (M, 2) [px] from the TRUE projections
    (each matched to the nearest), those true projections (M, 2), and the pixels' Jacobian (2M, 6)
    by a camera-frame perturbation of the true camera pose (board_yardstick.camera_jacobian)."""
    camera = np.r_[truth.intrinsics.vector(), truth.distortion]
    points = truth.target.all_points()
    errs, uvs, Bs = [], [], []
    for i, (s, t) in enumerate(zip(ds.stations, truth.corners_true)):
        if s.corners is None or len(s.corners) < MIN_CORNERS:
            continue
        j = np.linalg.norm(s.corners[:, None, 1:] - t[None, :, 1:], axis=2).argmin(axis=1)
        errs.append(s.corners[:, 1:] - t[j, 1:])
        uvs.append(t[j, 1:])
        Bs.append(board_yardstick.camera_jacobian(truth.camera_T_target[i], points[t[j, 0].astype(int)], camera))
    return errs, uvs, Bs


def yardstick_bound(ds: Dataset, truth, w_T_target: Array, sigma_px: float,  # noqa: ANN001
                    camera_cov: Array | None = None) -> Array:
    """board_yardstick.bound at the truth on the stations with at least MIN_CORNERS corners (the
    ones a board calibration uses), their points in the board frame ``w_T_target`` defines."""
    used = [s for s in ds.stations if s.corners is not None and len(s.corners) >= MIN_CORNERS]
    pts = [ds.target.points_target(s.corners[:, 0].astype(int)) for s in used]
    bTf = np.stack([s.base_T_flange for s in used])
    return board_yardstick.bound(ds.setup.value, bTf, pts, truth.m_T_camera, w_T_target,
                                 truth.intrinsics.vector(), truth.distortion, sigma_px, camera_cov=camera_cov)


def _render_scene(seed: int, k: int, cache: str | None) -> tuple[Dataset, object, dict[str, str]]:
    """Scene ``k`` of ``--images``: simulated from ``default_rng([seed, k])``, rendered, the board
    found in every image (one process); read back from ``cache`` where it is there already."""
    rng = np.random.default_rng([seed, k])
    ds, truth = random_board_scene(rng)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(cache) / f"seed{seed}_scene{k:03d}" if cache else Path(tmp)
        done = folder / "detected.yaml"
        if cache and done.is_file():
            got = load_dataset(done)
            lost = {s.id: "board not found" for s in got.stations if s.corners is None}
            return got, truth, lost
        write_board_simulation(folder, ds, truth, images=True, rng=rng)
        got, lost, _ = detect_dataset_boards(load_dataset(folder / "dataset.yaml"), workers=1)
        if cache:
            save_dataset(got, done)
        return got, truth, lost


def render_scenes(n_scenes: int, seed: int, cache: str | None, jobs: int) -> list:
    """Every scene of ``--images`` (rendered and detected, in ``jobs`` processes)."""
    if cache:
        os.makedirs(cache, exist_ok=True)
    if jobs <= 1:
        return [_render_scene(seed, k, cache) for k in range(n_scenes)]
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(jobs) as pool:
        return list(pool.map(_render_scene, [seed] * n_scenes, range(n_scenes), [cache] * n_scenes))


def run(n_scenes: int, seed: int, images: bool = False, true_camera: bool = False, *,
        cache: str | None = None, jobs: int = 1, render_only: bool = False, fg_exact: bool = False,
        dump: str | None = None) -> int:
    rng = np.random.default_rng(seed)
    n_lost, det_err = 0, []
    errors: dict[str, list[tuple[float, float, float, float]]] = {}
    failures: dict[str, list[str]] = {}
    kinds = {"checkerboard": 0, "charuco": 0, "eye_in_hand": 0, "eye_to_hand": 0}
    n_stations = []
    # per fg_handeye variant: NEES, then rot^2/bound, tra^2/bound under each noise model (MODELS)
    fg_stats: dict[str, list[tuple[float, ...]]] = {}
    # per fg_handeye variant and scene: rot^2, tr(bound rot), tra^2, tr(bound tra) under the fullest model
    fg_raw: dict[str, list[tuple[float, ...]]] = {}
    scene_info: list[dict] = []              # --dump: each scene's kind, size and noise
    per_scene: list[tuple] = []              # --images: each scene's fitted noise, checks and ratios
    scenes: dict[str, list[int]] = {}        # the scenes each method solved
    t0 = time.perf_counter()
    detected = render_scenes(n_scenes, seed, cache, jobs) if images else []
    t_render = time.perf_counter() - t0
    if render_only:
        print(f"{n_scenes} scenes rendered and detected (or read from {cache}): {t_render:.1f} s")
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(n_scenes):
            if images:  # render, then find the corners as from a real capture
                ds, truth, lost = detected[k]
                n_lost += len(lost)
                e_scene = _corner_errors(ds, truth)
                det_err.extend(e_scene)
                bound_sigma = float(np.sqrt(np.mean(np.square(e_scene)) / 2))   # per coordinate
                ds = replace(ds, pixel_sigma=None)
                # the detector's error structure from the ground truth (not from any estimate)
                t_errs, t_uvs, t_B = _truth_errors(ds, truth)
                fits = (board_yardstick.fit_station_noise(t_errs, t_B),
                        board_yardstick.fit_station_noise(t_errs, t_B, per_image_sigma=True))
                models = [(bound_sigma, None)] + [(nz.sigma_px, nz.cov) for nz in fits]
                checks = [board_yardstick.structure_check(t_errs, t_uvs, t_B, sg, cv, ds.image_size)
                          for sg, cv in [(fits[0].sigma_iid_px, None)] + models[1:]]
            else:
                ds, truth = random_board_scene(rng)
                bound_sigma = truth.pixel_sigma
                models = [(bound_sigma, None)]
            kinds[truth.target.type] += 1
            scene_info.append({"scene": k, "board": truth.target.type, "setup": ds.setup.value,
                               "stations": len(ds.stations), "pixel_sigma": float(bound_sigma)})
            kinds[ds.setup.value] += 1
            n_stations.append(len(ds.stations))
            if not images:
                path = Path(tmp) / f"scene{k}.yaml"
                save_dataset(ds, path)
                ds = load_dataset(path)
            crbs: dict[tuple[int, int], Array] = {}    # this scene's bounds, by board frame and noise model
            solvers = SOLVERS + ([solve_fg_exact] if fg_exact else []) + ([opencv_with_true_camera(truth)]
                                                                            if true_camera else [])
            for solve in solvers:
                try:
                    out = solve(ds)
                except Exception as e:  # noqa: BLE001 - a failure is a result of the benchmark
                    failures.setdefault(solve.__name__, []).append(f"scene {k}: {type(e).__name__}: {e}")
                    continue
                for name, (m_T_camera, w_T_target) in out.items():
                    xi = pose_error(m_T_camera, truth.m_T_camera)
                    if name in LAST:
                        cal = LAST.pop(name)
                        try:
                            # the board frame the corner order defines (a symmetry of the truth's)
                            frames = [truth.w_T_target @ S for S in board_frames(truth.target)]
                            sym = int(np.argmin([np.linalg.norm(pose_error(w_T_target, T)[:3]) for T in frames]))
                            w_T_t = frames[sym]
                            row = [float(xi @ np.linalg.solve(cal.cov_m_T_camera, xi))]
                            for j, (sg, cv) in enumerate(models):
                                if (sym, j) not in crbs:
                                    crbs[sym, j] = yardstick_bound(ds, truth, w_T_t, sg, cv)
                                crb = crbs[sym, j]
                                row += [float(xi[:3] @ xi[:3] / np.trace(crb[:3, :3])),
                                        float(xi[3:] @ xi[3:] / np.trace(crb[3:6, 3:6]))]
                            if name == "fg_handeye" and images:
                                rs = cal.robot_sigma_estimated
                                per_scene.append((k, truth.target.type, ds.setup.value, len(ds.stations), fits,
                                                  checks, row, None if rs is None else tuple(rs)))
                            fg_stats.setdefault(name, []).append(tuple(row))
                            fg_raw.setdefault(name, []).append((k, float(xi[:3] @ xi[:3]), float(np.trace(crb[:3, :3])),
                                                                float(xi[3:] @ xi[3:]), float(np.trace(crb[3:6, 3:6]))))
                        except Exception as e:  # noqa: BLE001
                            failures.setdefault("bound", []).append(f"scene {k}: {type(e).__name__}: {e}")
                    xt = min((pose_error(w_T_target, truth.w_T_target @ S) for S in board_frames(truth.target)),
                             key=lambda x: float(np.linalg.norm(x[:3])))  # the board frame up to its symmetries
                    errors.setdefault(name, []).append((np.degrees(np.linalg.norm(xi[:3])), 1e3 * np.linalg.norm(xi[3:]),
                                                        np.degrees(np.linalg.norm(xt[:3])), 1e3 * np.linalg.norm(xt[3:])))
                    scenes.setdefault(name, []).append(k)
    dt = time.perf_counter() - t0
    print(f"{n_scenes} simulated board captures (seed {seed}): {kinds['checkerboard']} checkerboard, "
          f"{kinds['charuco']} ChArUco (partial views); {kinds['eye_in_hand']} eye-in-hand, {kinds['eye_to_hand']} "
          f"eye-to-hand; {min(n_stations)}-{max(n_stations)} stations; {dt:.1f} s")
    if images:
        e = np.array(det_err)
        print(f"from rendered images (blur 0.7 px, noise 2 grey levels): {len(e)} corners found, RMS "
              f"{np.sqrt(np.mean(e ** 2)):.3f} px from the true projections (max {e.max():.2f} px); {n_lost} "
              f"stations without the board")
    print("errors of the hand-eye (m_T_camera) and of the board pose (w_T_target), RMS over scenes")
    print(f"{'method':<12} {'scenes':>6} {'rot deg':>9} {'trans mm':>9} {'median mm':>10} "
          f"{'board deg':>10} {'board mm':>9}")
    for name, rows in errors.items():
        e = np.array(rows)
        rms = np.sqrt(np.mean(e ** 2, axis=0))
        print(f"{name:<12} {len(e):>6} {rms[0]:>9.4f} {rms[1]:>9.3f} {np.median(e[:, 1]):>10.3f} "
              f"{rms[2]:>10.4f} {rms[3]:>9.3f}")
    ok = True
    if "fg_handeye" in errors and fg_stats.get("fg_handeye"):
        f = np.array(fg_stats["fg_handeye"])
        # the ratios on the scenes both solved (a method's failures are not fg_handeye's wins)
        ratios_rot, ratios_tra = [], []
        fg_rows = dict(zip(scenes["fg_handeye"], errors["fg_handeye"]))
        for n, r in errors.items():
            if n.startswith("fg_") or n.endswith("*"):
                continue
            common = [(fg_rows[k], row) for k, row in zip(scenes[n], r) if k in fg_rows]
            a = np.sqrt(np.mean(np.array([c[0] for c in common]) ** 2, axis=0))
            o = np.sqrt(np.mean(np.array([c[1] for c in common]) ** 2, axis=0))
            ratios_rot.append((a[0] / o[0], n, len(common)))
            ratios_tra.append((a[1] / o[1], n, len(common)))
        best_rot, best_tra = max(ratios_rot), max(ratios_tra)    # against the best method: the largest ratio
        ratio_rot, ratio_tra = float(np.sqrt(np.mean(f[:, 1]))), float(np.sqrt(np.mean(f[:, 2])))
        print(f"fg_handeye: RMS error / Cramer-Rao bound (board_yardstick, iid corner noise): "
              f"rotation {ratio_rot:.3f}, translation {ratio_tra:.3f} (target <= 1.1); mean NEES of the hand-eye "
              f"{np.mean(f[:, 0]):.2f} (median {np.median(f[:, 0]):.2f}; target 4.5-8)")
        for name, x in fg_raw.items():
            # the other reading of "RMS / bound": the RMS error over the scenes against the RMS of their
            # bounds (the scale the ratios to OpenCV are taken on; a few scenes with large bounds carry it),
            # with the spread the bound itself predicts for it (Gaussian errors at the bound, 2000 draws)
            x = np.array(x)[:, 1:]
            pooled = np.sqrt(x[:, [0, 2]].sum(0) / x[:, [1, 3]].sum(0))
            g = np.random.default_rng(0).chisquare(3, size=(2000, len(x)))
            sim = [np.sqrt((g * x[:, c][None] / 3).sum(1) / x[:, c].sum()) for c in (1, 3)]
            band = [f"{np.percentile(v, 2.5):.2f}-{np.percentile(v, 97.5):.2f}" for v in sim]
            print(f"{name}: RMS error over scenes / RMS bound (fullest model): rotation {pooled[0]:.3f} (95 % at the "
                  f"bound {band[0]}), translation {pooled[1]:.3f} (95 % {band[1]}); the largest 5 scenes hold "
                  f"{np.sort(x[:, 1])[-5:].sum() / x[:, 1].sum():.0%} / {np.sort(x[:, 3])[-5:].sum() / x[:, 3].sum():.0%} "
                  f"of the bound's sum")
        if images and per_scene:
            _print_noise(per_scene)
        for name, x in fg_stats.items():
            x = np.array(x)
            r = np.sqrt(np.mean(x[:, 1:], axis=0))
            if name == "fg_handeye" and r.size == 2:
                continue                                      # corners: the iid line above says it
            print(f"{name}: RMS error / Cramer-Rao bound, rotation and translation, under each noise model: "
                  + "; ".join(f"{MODELS[j]} {r[2 * j]:.3f} {r[2 * j + 1]:.3f}" for j in range(len(r) // 2))
                  + f"; mean NEES {np.mean(x[:, 0]):.2f}")
            if name == "fg_handeye":
                ratio_rot, ratio_tra = float(r[-2]), float(r[-1])    # the bound: the last (fullest) model
        print(f"fg_handeye / best OpenCV method (on the scenes both solved): rotation {best_rot[0]:.3f} vs {best_rot[1]} "
              f"({best_rot[2]} scenes; target <= 0.75), translation {best_tra[0]:.3f} vs {best_tra[1]} "
              f"({best_tra[2]} scenes; target <= 0.5)")
        ok = (ratio_rot <= 1.1 and ratio_tra <= 1.1 and 4.5 <= np.mean(f[:, 0]) <= 8
              and best_rot[0] <= 0.75 and best_tra[0] <= 0.5)
        # an OpenCV method that fails on a scene is left out of its ratios (printed below); fg_handeye
        # failing, or the bound, is a miss
        ours = [k for k in failures if k.startswith("solve_fg") or k == "bound"]
        print("targets met" if ok and not ours else "TARGETS MISSED")
    for solver, msgs in failures.items():
        print(f"{solver}: {len(msgs)} failures")
        for m in msgs[:10]:
            print(f"  {m}")
    if dump:
        import json
        out = {"scenes": scene_info,
               "errors": {n: [dict(zip(("scene", "rot_deg", "tra_mm", "board_deg", "board_mm"), (k, *r)))
                              for k, r in zip(scenes[n], rows)] for n, rows in errors.items()},
               "fg_bound": {n: [dict(zip(("scene", "rot2_rad2", "bound_rot_rad2", "tra2_m2", "bound_tra_m2"), r))
                                for r in rows] for n, rows in fg_raw.items()}}
        Path(dump).write_text(json.dumps(out, indent=1))
        print(f"per-scene figures written to {dump}")
    return 0


#: the noise models of the bound (--images: all three; corners: the first, the scene's own)
MODELS = ("iid", "iid + station", "per-image sigma + station")


def _print_noise(per_scene: list[tuple]) -> None:
    """--images: per scene the detector's noise fitted to the true errors, how much low-order
    structure per image each model leaves, fg_handeye's ratios to each model's bound."""
    print("the detector's errors (detected - true projections), per scene. iid px: one sigma per coordinate; fit: ML "
          "of iid + a camera-frame station component (rotation deg, translation mm per axis), dLL its log-likelihood "
          "gain over iid; per-image: the same with one sigma per image (its range), dLL over the fit; left: the "
          "structure per image (q/dof, 1 = accounted for) of the per-image mean / affine / quadratic maps under iid, "
          "the fit and per-image; fg_handeye's error^2 / bound (rotation, translation) under the three; fg's robot noise")
    print(f"{'scene':>5} {'board':<12} {'setup':<11} {'st':>3} {'iid px':>7} {'rot deg':>8} {'tra mm':>8} {'dLL':>5} "
          f"{'per-image px':>13} {'dLL':>6} {'left iid':>14} {'left fit':>14} {'left per-im':>14} "
          f"{'iid r/t':>11} {'fit r/t':>11} {'p-i r/t':>11}  fg robot deg/mm")
    for k, kind, setup, n, (nz, nh), cs, row, rs in per_scene:
        left = [f"{c['mean']:.2f}/{c['affine']:.2f}/{c['quadratic']:.2f}" for c in cs]
        ratios = [f"{row[1 + 2 * j]:.2f}/{row[2 + 2 * j]:.2f}" for j in range(3)]
        fg = "-" if rs is None else f"{np.degrees(rs[0]):.1e}/{rs[1] * 1e3:.1e}"
        print(f"{k:>5} {kind:<12} {setup:<11} {n:>3} {nz.sigma_iid_px:>7.4f} {np.degrees(nz.rotation_rad):>8.1e} "
              f"{nz.translation_m * 1e3:>8.1e} {nz.loglik - nz.loglik_iid:>5.1f} "
              f"{f'{nh.sigma_px.min():.3f}-{nh.sigma_px.max():.3f}':>13} {nh.loglik - nz.loglik:>6.1f} "
              f"{left[0]:>14} {left[1]:>14} {left[2]:>14} {ratios[0]:>11} {ratios[1]:>11} {ratios[2]:>11}  {fg}")
    c = np.array([[[p[5][j][m] for m in ("mean", "affine", "quadratic")] for j in range(3)] for p in per_scene])
    print("structure left, mean over scenes (mean / affine / quadratic): "
          + "; ".join(f"{MODELS[j]} {' / '.join(f'{v:.2f}' for v in c[:, j].mean(0))}" for j in range(3))
          + f"; station component (fit), median over scenes: rotation "
          f"{np.degrees(np.median([p[4][0].rotation_rad for p in per_scene])):.1e} deg, translation "
          f"{1e3 * np.median([p[4][0].translation_m for p in per_scene]):.1e} mm; per-image sigma's gain, median "
          f"{np.median([p[4][1].loglik - p[4][0].loglik for p in per_scene]):.0f} nats")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenes", type=int, default=120)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--images", action="store_true", help="render every station and detect the corners in it")
    p.add_argument("--true-camera", action="store_true",
                   help="also the seven methods given the true camera (rows marked *)")
    p.add_argument("--cache", help="--images: keep each scene's detected dataset in this folder and reuse it")
    p.add_argument("--jobs", type=int, default=1, help="--images: render and detect the scenes in N processes")
    p.add_argument("--render-only", action="store_true", help="--images: render and detect (fill --cache), then stop")
    p.add_argument("--fg-poses-exact", action="store_true",
                   help="also fg_handeye told the poses are exact (row fg_exact): what estimating the "
                        "robot's noise costs")
    p.add_argument("--dump", help="write each scene's errors and bounds to this JSON file")
    args = p.parse_args(argv)
    return run(args.scenes, args.seed, args.images, args.true_camera, cache=args.cache, jobs=args.jobs,
               render_only=args.render_only, fg_exact=args.fg_poses_exact, dump=args.dump)


if __name__ == "__main__":
    sys.exit(main())
