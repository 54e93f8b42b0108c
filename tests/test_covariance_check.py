"""graph.positive_definite: the check every joint covariance passes before it is reported."""

from __future__ import annotations

import numpy as np

from fg_handeye.solve.graph import positive_definite


def _mixed(rng: np.random.Generator, n: int = 40) -> np.ndarray:
    """A positive definite covariance whose standard deviations span 1e-8 to 3 (rad, m and px
    side by side, a tight prior's 1e-8 among them)."""
    A = rng.normal(size=(n, n))
    R = A @ A.T / n + 0.5 * np.eye(n)
    d = np.sqrt(np.diag(R))
    s = 10 ** rng.uniform(-8, 0.5, n)
    s[0] = 1e-8
    return R / np.outer(d, d) * np.outer(s, s)


def test_mixed_scales_are_positive_definite():
    """200 such matrices: all pass, where the raw eigenvalues call a share of them indefinite
    (measured 38 of 200; a joint covariance with the station poses failed so at 2 BLAS threads)."""
    rng = np.random.default_rng(0)
    mats = [_mixed(rng) for _ in range(200)]
    assert all(positive_definite(C) for C in mats)
    assert sum(np.linalg.eigvalsh(C)[0] <= 0 for C in mats) >= 10


def test_singular_and_broken_covariances_fail():
    rng = np.random.default_rng(1)
    C = _mixed(rng)
    v = rng.normal(size=(len(C), len(C) - 1)) * np.sqrt(np.diag(C))[:, None]
    assert not positive_definite(v @ v.T)                   # rank n - 1
    bad = C.copy()
    bad[3, 3] = 0.0
    assert not positive_definite(bad)                       # a variance of zero
    bad[3, 3] = np.nan
    assert not positive_definite(bad)
    R = np.array([[1.0, 1.0], [1.0, 1.0]]) * np.outer([1e-8, 3.0], [1e-8, 3.0])
    assert not positive_definite(R)                         # perfectly correlated
