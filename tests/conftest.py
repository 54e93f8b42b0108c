"""Shared fixtures: problems generated forward through the projection (the simulator)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from fg_handeye.io.dataset import Setup
from fg_handeye.core.geometry import pose_error
from fg_handeye.sim.point import simulate


def make_problem(seed: int, n_trans: int = 8, n_rot: int = 8, sigma_px: float = 0.0,
                 setup: Setup | str = Setup.EYE_IN_HAND, **kw):
    """A simulated (Dataset, Truth); exact pixels when sigma_px = 0 (pixel_sigma then set to 0.5)."""
    ds, truth = simulate(setup=setup, seed=seed, n_translations=n_trans, n_rotations=n_rot,
                         sigma_px=sigma_px, **kw)
    if sigma_px == 0 and kw.get("write_pixel_sigma", True):
        ds = replace(ds, pixel_sigma=0.5)
    return ds, truth


def hand_eye_errors(m_T_camera, truth):
    """(rotation error [rad], translation error [m]) of a hand-eye estimate."""
    xi = pose_error(m_T_camera, truth.m_T_camera)
    return float(np.linalg.norm(xi[:3])), float(np.linalg.norm(m_T_camera[:3, 3] - truth.m_T_camera[:3, 3]))


@pytest.fixture(params=[Setup.EYE_IN_HAND, Setup.EYE_TO_HAND], ids=lambda s: s.value)
def setup(request):
    return request.param


#: floats written by two machines agree to this (relative; absolute near zero): numpy and OpenBLAS
#: pick their SIMD kernels by processor and round the last digits differently, so a file is never
#: compared byte for byte across machines; 1e-12 is far below any figure a file carries
FLOAT_REL = 1e-12
FLOAT_ABS = 1e-12


def assert_same_document(want, got, where: str = "") -> None:
    """Two parsed YAML/JSON documents: the same structure, every key, string, bool, null and
    integer exactly, every float to FLOAT_REL (FLOAT_ABS near zero). Names the first path that differs."""
    assert type(got) is type(want) or (isinstance(want, float) and isinstance(got, float)), \
        f"{where or '/'}: {type(want).__name__} {want!r} became {type(got).__name__} {got!r}"
    if isinstance(want, dict):
        assert list(got) == list(want), f"{where or '/'}: keys {list(want)} became {list(got)}"
        for k in want:
            assert_same_document(want[k], got[k], f"{where}/{k}")
    elif isinstance(want, list):
        assert len(got) == len(want), f"{where}: {len(want)} items became {len(got)}"
        for i, (a, b) in enumerate(zip(want, got)):
            assert_same_document(a, b, f"{where}/{i}")
    elif isinstance(want, float):
        assert abs(got - want) <= max(FLOAT_REL * abs(want), FLOAT_ABS), f"{where}: {want!r} became {got!r}"
    else:
        assert got == want, f"{where}: {want!r} became {got!r}"
