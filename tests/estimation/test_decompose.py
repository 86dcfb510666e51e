"""Homography decomposition: the chosen solution is the true (R, t/d*, N) over random poses and
planes, the four candidates, the pure rotation, and the refusals (not visible, ambiguous)."""

import numpy as np
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from omniservo.estimation.decompose import DecompositionStatus, decompose_homography, homography_candidates
from omniservo.geometry import exp_so3

seeds = st.integers(0, 2**32 - 1)


def _unit(X: np.ndarray) -> np.ndarray:
    return X / np.linalg.norm(X, axis=-1, keepdims=True)


def _plane_scene(rng: np.random.Generator, n: int = 6, rays: str = "cap"):
    """A plane N·X* = d* seen from the reference camera, points on it, and a random cMc*."""
    N = _unit(rng.normal(size=3))
    d = rng.uniform(0.5, 3.0)
    if rays == "cap":  # the plane faces the reference camera along its axis
        N = _unit(np.array([0.0, 0.0, 1.0]) + 0.4 * rng.normal(size=3))
    u = _unit(np.cross(N, rng.normal(size=3)))
    w = np.cross(N, u)
    a = rng.uniform(-1.5, 1.5, size=(n, 2)) * d
    P = d * N + a[:, :1] * u + a[:, 1:] * w
    R = exp_so3(_unit(rng.normal(size=3)) * rng.uniform(0.0, 1.5))
    t = rng.normal(size=3) * rng.uniform(0.05, 0.6)
    return P, N, d, R, t


@settings(max_examples=200, deadline=None)
@given(seeds, st.sampled_from(["cap", "sphere"]))
def test_the_chosen_solution_is_the_true_one(seed: int, rays: str) -> None:
    rng = np.random.default_rng(seed)
    P, N, d, R, t = _plane_scene(rng, rays=rays)
    X = P @ R.T + t
    H = R + np.outer(t, N) / d
    assume(np.linalg.det(H) > 0.05)
    assume((X @ (R @ N) > 0).all())
    dec = decompose_homography(3.7 * H[None], _unit(X)[None], _unit(P), np.ones(len(P), bool), N)
    assert dec.status[0] == DecompositionStatus.OK, dec.message(0)
    assert np.abs(dec.R[0] - R).max() < 1e-9
    assert np.abs(dec.t_scaled[0] - t / d).max() < 1e-9
    assert np.abs(dec.normal[0] - N).max() < 1e-8 or np.linalg.norm(t) < 1e-6


@settings(max_examples=100, deadline=None)
@given(seeds)
def test_every_candidate_reproduces_H(seed: int) -> None:
    rng = np.random.default_rng(seed)
    _, N, d, R, t = _plane_scene(rng)
    H = R + np.outer(t, N) / d
    assume(np.linalg.det(H) > 0.05)
    R4, t4, n4, rot = homography_candidates(H[None])
    assert not rot[0]
    for k in range(4):
        assert np.abs(R4[0, k] + np.outer(t4[0, k], n4[0, k]) - H).max() < 1e-9
        assert np.abs(R4[0, k].T @ R4[0, k] - np.eye(3)).max() < 1e-9
        assert np.linalg.det(R4[0, k]) > 0
    hits = [np.abs(R4[0, k] - R).max() < 1e-9 and np.abs(n4[0, k] - N).max() < 1e-8 for k in range(4)]
    assert sum(hits) == 1


def test_pure_rotation_has_zero_translation_and_the_hint_as_normal() -> None:
    R = exp_so3([0.3, -0.5, 0.8])
    P = np.array([[0.0, 0.0, 2.0], [1.0, 0.0, 2.0], [0.0, 1.0, 2.0], [1.0, 1.0, 2.0]])
    dec = decompose_homography(R[None], _unit(P @ R.T)[None], _unit(P), np.ones(4, bool), [0.0, 0.0, 1.0])
    assert dec.status[0] == DecompositionStatus.OK
    assert np.abs(dec.R[0] - R).max() < 1e-12 and np.abs(dec.t_scaled[0]).max() == 0.0
    assert np.array_equal(dec.normal[0], [0.0, 0.0, 1.0])


def test_without_a_hint_two_visible_solutions_are_ambiguous() -> None:
    rng = np.random.default_rng(11)
    P, N, d, R, t = _plane_scene(rng)
    R, t = exp_so3([0.05, 0.02, 0.0]), np.array([0.1, 0.0, 0.02])
    P = P[np.abs(P @ N - d) < 1e-9]
    X = P @ R.T + t
    H = R + np.outer(t, N) / d
    dec = decompose_homography(H[None], _unit(X)[None], _unit(P), np.ones(len(P), bool), None)
    if dec.candidates[0] >= 2:
        assert dec.status[0] == DecompositionStatus.AMBIGUOUS
        assert "ambiguous" in dec.message(0)
        assert np.array_equal(dec.R[0], np.eye(3)) and np.isfinite(dec.t_scaled).all()
    with_hint = decompose_homography(H[None], _unit(X)[None], _unit(P), np.ones(len(P), bool), N)
    assert with_hint.status[0] == DecompositionStatus.OK
    assert np.abs(with_hint.R[0] - R).max() < 1e-9


def test_rays_that_no_solution_explains_are_not_visible() -> None:
    g = np.array([-1.0, 0.0, 1.0])
    P = np.stack(np.meshgrid(g, g, [2.0]), axis=-1).reshape(-1, 3)
    H = np.eye(3) + np.outer([0.1, 0.0, 0.0], [0.0, 0.0, 0.5])
    wrong = -_unit(P)  # the current rays point away: every candidate hides most of the points
    dec = decompose_homography(H[None], wrong[None], _unit(P), np.ones(9, bool), [0.0, 0.0, 1.0])
    assert dec.status[0] == DecompositionStatus.NOT_VISIBLE
    assert "in front of both cameras" in dec.message(0)
