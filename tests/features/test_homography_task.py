"""Benhimane–Malis task function: eq. (11) = eq. (12), interaction matrix (13–15) against finite
differences of a real motion, the linearised system of Theorem 2, and Theorem 1."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from omniservo.features.homography import (
    interaction_matrix,
    linearised_eigenvalues,
    linearised_matrix,
    task_from_pose,
    task_function,
)
from omniservo.geometry import exp_se3, exp_so3, inverse, pose_to_matrix

seeds = st.integers(0, 2**32 - 1)


def _geometry(rng: np.random.Generator, max_angle: float = 2.5):
    """Random cMc* = (R, t), plane n* (‖n*‖ = 1/d*) and a control point on the plane."""
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    R = exp_so3(axis * rng.uniform(0.0, max_angle))
    t = rng.normal(size=3) * rng.uniform(0.01, 1.0)
    normal = rng.normal(size=3)
    normal /= np.linalg.norm(normal)
    n_star = normal / rng.uniform(0.3, 3.0)
    Xs = rng.normal(size=3)
    Xs /= np.linalg.norm(Xs)
    if n_star @ Xs < 0.05 * np.linalg.norm(n_star):  # the control point must see the plane
        Xs = Xs - 2 * (Xs @ normal) * normal + 0.3 * normal
        Xs /= np.linalg.norm(Xs)
    return R, t, n_star, Xs


@settings(max_examples=200, deadline=None)
@given(seeds)
def test_eq11_equals_eq12(seed: int) -> None:
    R, t, n_star, Xs = _geometry(np.random.default_rng(seed))
    H = R + np.outer(t, n_star)
    np.testing.assert_allclose(task_function(H, Xs), task_from_pose(R, t, n_star, Xs), atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(seeds)
def test_interaction_matrix_matches_finite_differences(seed: int) -> None:
    """ė = L [v; ω] with the camera twist of DESIGN §4: c*Mc' = c*Mc · exp(ξ h)."""
    rng = np.random.default_rng(seed)
    R, t, n_star, Xs = _geometry(rng, max_angle=3.0)
    cMcd = np.eye(4)
    cMcd[:3, :3], cMcd[:3, 3] = R, t
    xi = rng.normal(size=6)
    h = 1e-6

    def e_at(s: float) -> np.ndarray:
        M = inverse(exp_se3(xi * s)) @ cMcd  # the camera moved by exp(ξ s) in its own frame
        H = M[:3, :3] + np.outer(M[:3, 3], n_star)
        return task_function(H, Xs)

    fd = (e_at(h) - e_at(-h)) / (2 * h)
    L = interaction_matrix(R, t, n_star, Xs)
    np.testing.assert_allclose(L @ xi, fd, rtol=1e-6, atol=1e-6 * max(1.0, np.abs(fd).max()))


@settings(max_examples=300, deadline=None)
@given(seeds, st.floats(0.05, 20.0), st.floats(0.05, 20.0))
def test_linearised_system_is_stable_and_the_closed_form_is_right(seed: int, lv: float, lw: float) -> None:
    _, _, n_star, Xs = _geometry(np.random.default_rng(seed))
    L0 = linearised_matrix(n_star, Xs, lv, lw)
    numeric = np.linalg.eigvals(L0)
    assert np.all(numeric.real > 0)
    np.testing.assert_allclose(
        np.sort(numeric.real), linearised_eigenvalues(1 / (n_star @ Xs), lv, lw), rtol=1e-7, atol=1e-9
    )
    np.testing.assert_allclose(numeric.imag, 0.0, atol=1e-6 * np.abs(numeric).max())


@settings(max_examples=100, deadline=None)
@given(seeds, st.floats(0.05, 20.0), st.floats(0.05, 20.0))
def test_L0_is_the_closed_loop_at_the_goal(seed: int, lv: float, lw: float) -> None:
    """−L(0) · diag(λν, λω) is −L₀: the law v = λ e closes ė = −L₀ e (our sign convention)."""
    _, _, n_star, Xs = _geometry(np.random.default_rng(seed))
    L = interaction_matrix(np.eye(3), np.zeros(3), n_star, Xs)
    gains = np.diag([lv] * 3 + [lw] * 3)
    np.testing.assert_allclose(L @ gains, -linearised_matrix(n_star, Xs, lv, lw), atol=1e-12)


def test_paper_eigenvalue_list_is_off_by_a_common_factor() -> None:
    """Theorem 2's list (2λ, 4ρ*, 2ρ* + λ ± √(λ² + 4ρ*²)) times λω/(2ρ*) is the spectrum."""
    n_star, Xs = np.array([0.0, 0.0, 1.0 / 1.5]), np.array([0.6, 0.0, 0.8])
    lv, lw = 1.7, 0.6
    rho, lam = 1.0 / (n_star @ Xs), lv / lw
    root = np.sqrt(lam**2 + 4 * rho**2)
    paper = np.array(
        [
            2 * lam,
            4 * rho,
            2 * rho + lam + root,
            2 * rho + lam + root,
            2 * rho + lam - root,
            2 * rho + lam - root,
        ]
    )
    numeric = np.sort(np.linalg.eigvals(linearised_matrix(n_star, Xs, lv, lw)).real)
    np.testing.assert_allclose(np.sort(paper * lw / (2 * rho)), numeric, rtol=1e-10)
    assert not np.allclose(np.sort(paper), numeric)


@settings(max_examples=500, deadline=None)
@given(seeds)
def test_theorem1_task_function_vanishes_only_at_the_goal(seed: int) -> None:
    """Over random poses with det(H) > 0, ‖e‖ > 0; and ‖e‖ is bounded below by a multiple of
    the displacement near the goal, so e = 0 pins the pose."""
    rng = np.random.default_rng(seed)
    R, t, n_star, Xs = _geometry(rng, max_angle=3.0)
    H = R + np.outer(t, n_star)
    if np.linalg.det(H) <= 0:
        return
    assert np.linalg.norm(task_function(H, Xs)) > 1e-9
    # near the goal: a displacement δ gives ‖e‖ ≈ ‖L(0) δ‖ ≥ σ_min(L(0)) ‖δ‖
    delta = rng.normal(size=6) * 1e-5
    M = pose_to_matrix(delta)
    Hs = M[:3, :3] + np.outer(M[:3, 3], n_star)
    sigma_min = np.linalg.svd(interaction_matrix(np.eye(3), np.zeros(3), n_star, Xs), compute_uv=False)[-1]
    assert sigma_min > 0
    assert np.linalg.norm(task_function(Hs, Xs)) >= 0.5 * sigma_min * np.linalg.norm(delta)


def test_batches_broadcast() -> None:
    rng = np.random.default_rng(3)
    geo = [_geometry(rng) for _ in range(5)]
    R = np.stack([g[0] for g in geo])
    t = np.stack([g[1] for g in geo])
    n = np.stack([g[2] for g in geo])
    Xs = np.stack([g[3] for g in geo])
    L = interaction_matrix(R, t, n, Xs)
    for b in range(5):
        np.testing.assert_allclose(L[b], interaction_matrix(*geo[b]), atol=1e-14)
    H = R + t[:, :, None] * n[:, None, :]
    np.testing.assert_allclose(task_function(H, Xs), task_from_pose(R, t, n, Xs), atol=1e-12)
