"""Essential matrix on rays and the virtual-plane homography: exactness against R + t n*ᵀ of the
plane through three points (hypothesis over random poses, rays anywhere on the sphere), the
degenerate cases and the scheme's scale and sign convention."""

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from omniservo.estimation.essential import (
    EssentialStatus,
    estimate_essential,
    rays_on_great_circle,
    virtual_plane_homography,
)
from omniservo.geometry import exp_so3, skew

seeds = st.integers(0, 2**32 - 1)


def _unit(X: np.ndarray) -> np.ndarray:
    return X / np.linalg.norm(X, axis=-1, keepdims=True)


def _scene(rng: np.random.Generator, n: int = 12, spread: str = "sphere"):
    """Random points around the reference camera (anywhere on its sphere, or in a 30° cap),
    a random cMc* = (R, t); returns X* (N, 3), R, t."""
    if spread == "sphere":
        Xs = _unit(rng.normal(size=(n, 3))) * rng.uniform(1.0, 4.0, size=(n, 1))
    else:
        Xs = np.c_[rng.uniform(-0.3, 0.3, size=(n, 2)), np.ones(n)] * rng.uniform(1.0, 3.0, size=(n, 1))
    R = exp_so3(_unit(rng.normal(size=3)) * rng.uniform(0.0, 3.0))
    t = _unit(rng.normal(size=3)) * rng.uniform(0.05, 0.8)
    return Xs, R, t


@settings(max_examples=150, deadline=None)
@given(seeds, st.sampled_from(["sphere", "cap"]))
def test_essential_matrix_satisfies_the_epipolar_constraint(seed: int, spread: str) -> None:
    rng = np.random.default_rng(seed)
    Xst, R, t = _scene(rng, spread=spread)
    X = Xst @ R.T + t
    est = estimate_essential(_unit(X)[None], _unit(Xst))
    assert est.status[0] == EssentialStatus.OK
    E = est.E[0]
    truth = skew(t / np.linalg.norm(t)) @ R
    assert min(np.abs(E - truth).max(), np.abs(E + truth).max()) < 1e-8
    assert np.linalg.svd(E, compute_uv=False) == pytest.approx([1.0, 1.0, 0.0], abs=1e-12)
    assert abs(abs(est.t_dir[0] @ t) / np.linalg.norm(t) - 1.0) < 1e-9


@settings(max_examples=200, deadline=None)
@given(seeds, st.sampled_from(["sphere", "cap"]), st.integers(8, 20))
def test_virtual_plane_homography_is_R_plus_t_n_of_that_plane(seed: int, spread: str, n: int) -> None:
    """Noise-free: H equals R + t n*ᵀ with n*ᵀ X* = 1 on the plane through the three points, to 1e-9
    (the scheme's convention: no other scale, positive depth ratios)."""
    rng = np.random.default_rng(seed)
    Xst, R, t = _scene(rng, n, spread)
    idx = tuple(int(i) for i in rng.choice(n, 3, replace=False))
    P = Xst[list(idx)]
    assume(abs(np.linalg.det(_unit(P))) > 1e-2)  # the plane keeps away from the reference centre
    n_star = np.linalg.solve(P, np.ones(3))
    assume(np.linalg.norm(n_star) < 10.0)
    H_true = R + np.outer(t, n_star)
    assume(np.linalg.det(H_true) > 0.05)  # both centres on the same side of the plane
    X = Xst @ R.T + t
    c = np.cross(_unit(X[list(idx)]), t / np.linalg.norm(t))
    assume(np.linalg.norm(c, axis=-1).min() > 1e-2)  # no plane point on the baseline
    est = virtual_plane_homography(_unit(X)[None], _unit(Xst), idx)
    assert est.status[0] == EssentialStatus.OK, est.message(0)
    assert np.abs(est.H[0] - H_true).max() < 1e-9 * max(1.0, np.abs(H_true).max())


def test_the_three_plane_points_transfer_exactly_and_the_others_do_not() -> None:
    rng = np.random.default_rng(3)
    Xst, R, t = _scene(rng, 10)
    X = Xst @ R.T + t
    H = virtual_plane_homography(_unit(X), _unit(Xst), (0, 1, 2)).H
    transfer = Xst @ H.T  # = (ρ/ρ*)-scaled rays for points on the plane
    for i in range(10):
        err = np.linalg.norm(np.cross(_unit(transfer[i]), _unit(X[i])))
        assert (err < 1e-10) == (i < 3)


def test_pure_rotation_gives_the_rotation() -> None:
    rng = np.random.default_rng(5)
    Xst, R, _ = _scene(rng, 10)
    est = virtual_plane_homography(_unit(Xst @ R.T), _unit(Xst), (0, 1, 2))
    assert est.status == EssentialStatus.OK and est.rotation
    assert np.abs(est.H - R).max() < 1e-12


def test_planar_target_is_refused_with_a_clear_reason() -> None:
    rng = np.random.default_rng(6)
    Xst = np.c_[rng.uniform(-1, 1, size=(10, 2)), np.full(10, 2.0)]
    R, t = exp_so3([0.1, -0.2, 0.3]), np.array([0.2, 0.1, -0.3])
    est = virtual_plane_homography(_unit(Xst @ R.T + t), _unit(Xst), (0, 1, 2))
    assert est.status == EssentialStatus.PLANAR_OR_DEGENERATE
    assert "coplanar" in est.message() and np.array_equal(est.H, np.eye(3))


def test_too_few_pairs_and_hidden_plane_points() -> None:
    rng = np.random.default_rng(7)
    Xst, R, t = _scene(rng, 9)
    X = _unit(Xst @ R.T + t)
    mask = np.ones((2, 9), dtype=bool)
    mask[0, 5:7] = False  # 7 usable pairs
    mask[1, 1] = False  # 8 usable, but plane point 1 is hidden
    est = virtual_plane_homography(np.stack([X, X]), _unit(Xst), (0, 1, 2), mask=mask)
    assert list(est.status) == [EssentialStatus.TOO_FEW_PAIRS] * 2
    assert "at least 8" in est.message(0)
    assert np.isfinite(est.H).all()


def test_camera_across_the_virtual_plane_is_negative_det() -> None:
    Xst = np.array(
        [[0, 0, 2], [1, 0, 2], [0, 1, 2], [0.3, 0.2, 1.0], [-0.5, 0.4, 3.0], [0.6, -0.7, 2.5],
         [-0.2, -0.3, 1.5], [0.8, 0.9, 3.5], [-0.9, 0.1, 2.2], [0.1, -0.8, 1.2]], dtype=float
    )  # fmt: skip
    R, t = np.eye(3), np.array([0.1, 0.2, -3.0])  # the current centre is at z = 3, beyond z = 2
    est = virtual_plane_homography(_unit(Xst @ R.T + t), _unit(Xst), (0, 1, 2))
    assert est.status == EssentialStatus.NEGATIVE_DET
    assert "crossed the virtual plane" in est.message()


def test_invalid_indices_and_great_circle_check() -> None:
    X = _unit(np.random.default_rng(0).normal(size=(9, 3)))
    with pytest.raises(ValueError, match="3 distinct point indices < 9"):
        virtual_plane_homography(X, X, (0, 0, 1))
    with pytest.raises(ValueError, match="3 distinct point indices < 9"):
        virtual_plane_homography(X, X, (0, 1, 9))
    assert rays_on_great_circle([[1, 0, 0], [0, 1, 0], [1, 1, 0]])
    assert not rays_on_great_circle([[1, 0, 0], [0, 1, 0], [0, 0, 1]])


def test_three_points_seen_edge_on_from_the_reference_are_reported() -> None:
    rng = np.random.default_rng(8)
    Xst, R, t = _scene(rng, 10)
    Xst[2] = 0.4 * Xst[0] + 0.9 * Xst[1]  # in the plane of the reference centre and points 0, 1
    est = virtual_plane_homography(_unit(Xst @ R.T + t), _unit(Xst), (0, 1, 2))
    assert est.status == EssentialStatus.PLANE_THROUGH_CENTRE
    assert "great circle" in est.message() and np.array_equal(est.H, np.eye(3))
