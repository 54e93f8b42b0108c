"""The same capture gives the same calibration at 1 and at 2 BLAS threads.

Two defects showed only at 2 threads: the simulator drew a smooth robot error through an
eigen-decomposition (its eigenvectors, and the scene with them, differed with the threads), and
a positive joint covariance was called indefinite from its raw eigenvalues' rounding, which
dropped the smooth robot error model (robot_error.py's eye-to-hand scene 3: NEES 68 at 2
threads, 10 at 1).  This runs that scene in two fresh interpreters, one per thread count."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np

SCRIPT = r"""
import json, logging
import numpy as np
logging.disable(logging.WARNING)
from dataclasses import replace
from fg_handeye.solve.pipeline import calibrate
from fg_handeye.sim.board import random_smooth_robot_error, simulate_board
rng = np.random.default_rng(1003)            # benchmarks/robot_error.py's smooth scene 3
sigma = float(rng.uniform(0.2, 0.5))
model = random_smooth_robot_error(rng)
ds, truth = simulate_board(setup="eye_to_hand", seed=3, n_stations=20, sigma_px=sigma, robot_error=model)
cal = calibrate(replace(ds, pixel_sigma=None))
print(json.dumps({"smooth": cal.robot_error is not None, "m_T_camera": cal.m_T_camera.tolist(),
                  "delta": truth.robot_delta.tolist()}))
"""


def _run(threads: int) -> dict:
    env = dict(os.environ, OPENBLAS_NUM_THREADS=str(threads), OMP_NUM_THREADS=str(threads))
    out = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_one_and_two_threads_give_the_same_scene_and_calibration():
    one, two = _run(1), _run(2)
    np.testing.assert_allclose(one["delta"], two["delta"], rtol=0, atol=1e-12)   # the same simulated robot error
    assert one["smooth"] and two["smooth"]                              # the smooth model kept at both
    np.testing.assert_allclose(one["m_T_camera"], two["m_T_camera"], atol=1e-8)   # measured 2e-11
