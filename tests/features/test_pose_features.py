"""PBVS and 2½D features: their interaction matrices against finite differences of a real camera
motion, over random poses (hypothesis), and the properties the laws rely on."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from omniservo.features.pose import pose_feature, two_half_d_feature
from omniservo.geometry import exp_se3, inverse, log_so3, pose_to_matrix
from tests.helpers import central_difference_along_motion

seeds = st.integers(0, 2**32 - 1)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _twist(rng: np.random.Generator) -> np.ndarray:
    return rng.normal(size=6)


@settings(max_examples=200, deadline=None)
@given(seeds)
def test_pose_feature_interaction_matches_finite_differences(seed: int) -> None:
    rng = np.random.default_rng(seed)
    cdMc = pose_to_matrix(np.r_[rng.normal(size=3), _unit(rng.normal(size=3)) * rng.uniform(0.0, 3.0)])
    twist = _twist(rng)
    s, L = pose_feature(cdMc)
    h = 1e-6

    def s_after(tau: float) -> np.ndarray:
        return pose_feature(cdMc @ exp_se3(twist * tau))[0]

    rate = (s_after(h) - s_after(-h)) / (2 * h)
    assert np.abs(rate - L @ twist).max() < 1e-6 * (1 + np.abs(L @ twist).max())
    assert np.abs(s[:3] - cdMc[:3, 3]).max() == 0.0
    assert np.abs(L[3:, 3:] @ s[3:] - s[3:]).max() < 1e-12  # L_ω θu = θu


@settings(max_examples=200, deadline=None)
@given(seeds)
def test_two_half_d_interaction_matches_finite_differences(seed: int) -> None:
    """The point anywhere on the sphere (behind the camera too), any rotation of c*Rc."""
    rng = np.random.default_rng(seed)
    X = _unit(rng.normal(size=3)) * rng.uniform(0.3, 5.0)  # the point, current camera frame
    rho_star = rng.uniform(0.3, 5.0)
    cdRc = pose_to_matrix(np.r_[0, 0, 0, _unit(rng.normal(size=3)) * rng.uniform(0.0, 3.0)])[:3, :3]
    twist = _twist(rng)

    def feature(Y: np.ndarray) -> np.ndarray:
        return np.concatenate([_unit(Y[0]), [np.log(np.linalg.norm(Y[0]) / rho_star)]])

    rate_point = central_difference_along_motion(feature, X[None], twist)
    h = 1e-6
    rot = [log_so3(cdRc @ exp_se3(twist * tau)[:3, :3]) for tau in (h, -h)]
    rate_rot = (rot[0] - rot[1]) / (2 * h)
    rho = np.linalg.norm(X)
    s, L = two_half_d_feature(_unit(X), np.log(rho / rho_star), rho, log_so3(cdRc))
    expected = L @ twist
    assert np.abs(np.r_[rate_point, rate_rot] - expected).max() < 1e-6 * (1 + np.abs(expected).max())
    assert np.linalg.matrix_rank(L) == 6
    assert s.shape == (7,) and L.shape == (7, 6)


def test_batched_shapes() -> None:
    rng = np.random.default_rng(0)
    M = pose_to_matrix(rng.normal(size=(4, 5, 6)))
    s, L = pose_feature(M)
    assert s.shape == (4, 5, 6) and L.shape == (4, 5, 6, 6)
    assert np.abs(pose_feature(inverse(inverse(M[1, 2])))[1] - L[1, 2]).max() < 1e-12
    x = _unit(rng.normal(size=(3, 3)))
    s, L = two_half_d_feature(x, np.zeros(3), np.ones(3), np.zeros((3, 3)))
    assert s.shape == (3, 7) and L.shape == (3, 7, 6)
