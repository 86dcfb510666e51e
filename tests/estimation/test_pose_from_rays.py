"""Pose from rays (PnP on the sphere): exact on noise-free rays anywhere on the sphere for
non-coplanar (≥ 6) and coplanar (≥ 4) targets, accurate under noise, and the refusals."""

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from omniservo.estimation.pose_from_rays import PoseStatus, pose_from_rays
from omniservo.geometry import inverse, pose_to_matrix

seeds = st.integers(0, 2**32 - 1)


def _unit(X: np.ndarray) -> np.ndarray:
    return X / np.linalg.norm(X, axis=-1, keepdims=True)


def _pose(rng: np.random.Generator) -> np.ndarray:
    return pose_to_matrix(np.r_[rng.normal(size=3) * 0.5, _unit(rng.normal(size=3)) * rng.uniform(0, 3.0)])


def _rays(cMo: np.ndarray, P: np.ndarray) -> np.ndarray:
    return _unit(P @ cMo[:3, :3].T + cMo[:3, 3])


@settings(max_examples=150, deadline=None)
@given(seeds, st.integers(6, 30))
def test_non_coplanar_target_all_around_the_camera(seed: int, n: int) -> None:
    """Points anywhere around the camera (rays over the whole sphere, many behind z = 0)."""
    rng = np.random.default_rng(seed)
    cMo = _pose(rng)
    X = _unit(rng.normal(size=(n, 3))) * rng.uniform(0.5, 3.0, size=(n, 1))  # camera frame
    P = (X - cMo[:3, 3]) @ cMo[:3, :3]  # object frame
    c = P - P.mean(0)
    assume(np.linalg.svd(c, compute_uv=False)[2] > 1e-2)
    est = pose_from_rays(_rays(cMo, P)[None], P)
    assert est.status[0] == PoseStatus.OK, est.message(0)
    assert np.abs(est.cMo[0] - cMo).max() < 1e-9
    assert est.residual[0] < 1e-12


@settings(max_examples=150, deadline=None)
@given(seeds, st.integers(4, 12))
def test_coplanar_target(seed: int, n: int) -> None:
    rng = np.random.default_rng(seed)
    P = np.c_[rng.uniform(-0.5, 0.5, size=(n, 2)), np.zeros(n)]
    assume(np.linalg.svd(P[:, :2] - P[:, :2].mean(0), compute_uv=False)[1] > 0.05)
    # the camera somewhere in front of or behind the plane, looking anywhere
    c = _unit(rng.normal(size=3)) * rng.uniform(0.5, 2.0)
    assume(abs(c[2]) > 0.2)
    oMc = pose_to_matrix(np.r_[c, _unit(rng.normal(size=3)) * rng.uniform(0, 3.0)])
    cMo = inverse(oMc)
    x = _rays(cMo, P)
    # the rays to 4 points must not lie on one great circle (e.g. 3 collinear points)
    assume(np.linalg.svd(x, compute_uv=False)[2] > 1e-3)
    est = pose_from_rays(x[None], P)
    assert est.status[0] == PoseStatus.OK, est.message(0)
    assert np.abs(est.cMo[0] - cMo).max() < 1e-9


def test_noise_gives_a_nearby_pose() -> None:
    rng = np.random.default_rng(4)
    P = rng.uniform(-0.3, 0.3, size=(12, 3)) + [0, 0, 1.5]
    cMo = pose_to_matrix([0.1, -0.05, 0.2, 0.1, 0.3, -0.2])
    x = _rays(cMo, P) + rng.normal(size=(12, 3)) * 1e-4
    est = pose_from_rays(x[None], P)
    assert est.status[0] == PoseStatus.OK
    assert 5e-5 < est.residual[0] < 3e-4
    assert np.abs(est.cMo[0, :3, 3] - cMo[:3, 3]).max() < 5e-3


def test_refusals_say_why() -> None:
    rng = np.random.default_rng(2)
    P = rng.uniform(-0.3, 0.3, size=(8, 3)) + [0, 0, 1.5]
    cMo = pose_to_matrix([0.1, 0.0, 0.1, 0.0, 0.2, 0.0])
    x = np.stack([_rays(cMo, P)] * 5)
    mask = np.ones((5, 8), dtype=bool)
    mask[0, 3:] = False  # 3 points
    mask[1, 5:] = False  # 5 non-coplanar points
    x[2, 4] = np.nan  # one NaN ray: 7 usable points, fine
    x[3] = _unit(rng.normal(size=(8, 3)))  # rays unrelated to the target
    line = np.c_[np.linspace(-0.5, 0.5, 8), np.zeros(8), np.full(8, 1.0)]
    est = pose_from_rays(x, P, mask)
    assert list(est.status[:4]) == [
        PoseStatus.TOO_FEW_POINTS, PoseStatus.TOO_FEW_POINTS, PoseStatus.OK, PoseStatus.NO_FIT
    ]  # fmt: skip
    assert "at least 4 coplanar or 6 non-coplanar" in est.message(0)
    assert "does not fit" in est.message(3)
    assert np.isfinite(est.cMo).all() and np.array_equal(est.cMo[0], np.eye(4))
    collinear = pose_from_rays(_rays(cMo, line)[None], line)
    assert collinear.status[0] == PoseStatus.DEGENERATE_TARGET
    assert "collinear" in collinear.message(0)
    with pytest.raises(ValueError, match=r"points: expected \(8, 3\)"):
        pose_from_rays(x, P[:7])


def test_a_rotation_of_pi_is_recovered() -> None:
    P = np.random.default_rng(9).uniform(-0.3, 0.3, size=(8, 3)) + [0, 0, 1.0]
    cMo = pose_to_matrix(np.r_[0.2, 0.1, -0.3, np.pi * _unit(np.array([1.0, 2.0, 0.5]))])
    est = pose_from_rays(_rays(cMo, P)[None], P)
    assert est.status[0] == PoseStatus.OK
    assert np.abs(est.cMo[0] - cMo).max() < 1e-9
