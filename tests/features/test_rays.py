"""Plücker ray features: interaction matrices against finite differences of real motions.

The truth is the motion: a rig moving with the twist x for a time h has moved by
``exp_se3(x h)``, so a static point ``P`` (rig frame) is at ``inverse(exp_se3(x h)) P`` and the
line from a rig-fixed centre ``A`` to it has direction ``(P(h) − A)/‖P(h) − A‖`` and moment
``q̂ × A``. ``(𝓛(h) − 𝓛(−h)) / 2h`` must equal ``L x`` (known centre), or ``L x + B`` with the
actual rate of the nearest point ``P⊥`` (generalised parametrisation).
"""

from __future__ import annotations

import hypothesis.extra.numpy as hnp
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from omniservo.features.points import sphere_points_interaction
from omniservo.features.rays import (
    PluckerRays,
    closest_points,
    model_ranges,
    moments,
    ray_bias,
    ray_blocks,
    ray_interaction,
)
from omniservo.observation import Observation
from tests.helpers import moved as _moved

H = 1e-6
FAST = settings(max_examples=80, deadline=None)
vec3 = hnp.arrays(np.float64, 3, elements=st.floats(-2.0, 2.0))
twists = hnp.arrays(np.float64, 6, elements=st.floats(-1.0, 1.0))


def _line(P: np.ndarray, A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    q = (P - A) / np.linalg.norm(P - A)
    return q, np.cross(q, A)


@FAST
@given(A=vec3, P=vec3, x=twists)
def test_known_centre_interaction_matches_motion(A: np.ndarray, P: np.ndarray, x: np.ndarray) -> None:
    P = 2.0 * P
    assume(np.linalg.norm(P - A) > 0.3)

    def lines(h: float) -> np.ndarray:
        return np.concatenate(_line(_moved(P, x, h), A))

    fd = (lines(H) - lines(-H)) / (2 * H)
    q, _ = _line(P, A)
    L = ray_interaction(q[None], A[None], np.linalg.norm(P - A)[None])
    assert L.shape == (6, 6)
    np.testing.assert_allclose(L @ x, fd, atol=2e-6 * (1 + np.abs(fd).max()))


@FAST
@given(A=vec3, P=vec3, x=twists)
def test_generalised_interaction_with_bias_matches_motion(
    A: np.ndarray, P: np.ndarray, x: np.ndarray
) -> None:
    """Lines through a rig-fixed A, described by their nearest point P⊥ (unknown A): the
    kinematics are L(P⊥, ‖P − P⊥‖) x + B(Ṗ⊥) with the true Ṗ⊥."""
    P = 2.0 * P
    assume(np.linalg.norm(P - A) > 0.3)

    def state(h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        q, m = _line(_moved(P, x, h), A)
        return q, m, closest_points(q, m)

    (qp, mp, Pp), (qm, mm, Pm) = state(H), state(-H)
    fd = np.concatenate([qp - qm, mp - mm]) / (2 * H)
    rate = (Pp - Pm) / (2 * H)
    q, _, Pperp = state(0.0)
    depth = np.dot(P - Pperp, q)  # signed: P may lie behind P⊥ along q̂
    assume(abs(depth) > 0.1)
    L = ray_interaction(q[None], Pperp[None], depth[None])
    B = ray_bias(q[None], Pperp[None], depth[None], rate[None])
    np.testing.assert_allclose(L @ x + B, fd, atol=5e-6 * (1 + np.abs(fd).max()))


@FAST
@given(A=vec3, P=vec3)
def test_closest_point_is_on_the_line_and_nearest_the_origin(A: np.ndarray, P: np.ndarray) -> None:
    assume(np.linalg.norm(P - A) > 0.1)
    q, m = _line(P, A)
    Pp = closest_points(q, m)
    np.testing.assert_allclose(np.cross(q, Pp), m, atol=1e-12)  # on the line: same moment
    assert abs(Pp @ q) < 1e-12  # nearest the origin: P⊥ ⟂ q̂
    np.testing.assert_allclose(moments(q, P), m, atol=1e-12)  # any point of the line


def test_centre_at_origin_is_sphere_point_interaction() -> None:
    rng = np.random.default_rng(3)
    s = rng.normal(size=(5, 3))
    s /= np.linalg.norm(s, axis=1, keepdims=True)
    rho = rng.uniform(0.5, 3.0, 5)
    Lq, Lm = ray_blocks(s, np.zeros((5, 3)), rho)
    np.testing.assert_allclose(Lq.reshape(15, 6), sphere_points_interaction(s, rho), atol=1e-15)
    assert np.all(Lm == 0.0)


def test_rank_of_stacked_rays() -> None:
    """One line gives rank 2; three lines to non-collinear points through one centre rank 6;
    lines all along one axis (points on a stereo baseline) cannot reach rank 6."""
    one = ray_interaction(np.array([[0.0, 0.0, 1.0]]), np.zeros((1, 3)), np.ones(1))
    assert np.linalg.matrix_rank(one) == 2
    P = np.array([[0.3, 0.1, 1.0], [-0.2, 0.3, 1.2], [0.1, -0.3, 0.9]])
    A = np.array([0.1, 0.0, 0.0])
    q = (P - A) / np.linalg.norm(P - A, axis=1, keepdims=True)
    L = ray_interaction(q, np.broadcast_to(A, q.shape), np.linalg.norm(P - A, axis=1))
    assert np.linalg.matrix_rank(L) == 6
    z = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0], [0.0, 0.0, -1.0]])
    C = np.array([[0.0, 0.0, 0.1], [0.0, 0.0, 0.1], [0.0, 0.0, -0.1], [0.0, 0.0, -0.1]])
    assert np.linalg.matrix_rank(ray_interaction(z, C, np.array([1.0, 2.0, 1.0, 2.0]))) < 6


def test_components_and_layout() -> None:
    rng = np.random.default_rng(0)
    q = rng.normal(size=(2, 3, 3))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    A = rng.normal(size=(2, 3, 3))
    rho = rng.uniform(1, 2, (2, 3))
    both = ray_interaction(q, A, rho)
    assert both.shape == (2, 18, 6)
    np.testing.assert_array_equal(ray_interaction(q, A, rho, "direction"), both[:, :9])
    np.testing.assert_array_equal(ray_interaction(q, A, rho, "moment"), both[:, 9:])
    Lq, _ = ray_blocks(q, A, rho)
    np.testing.assert_array_equal(both[:, 3:6], Lq[:, 1])  # ray 1's direction rows
    rate = rng.normal(size=(2, 3, 3))
    B = ray_bias(q, A, rho, rate)
    assert B.shape == (2, 18)
    np.testing.assert_array_equal(ray_bias(q, A, rho, rate, "moment"), B[:, 9:])


def _obs(q: np.ndarray, C: np.ndarray, P: np.ndarray) -> Observation:
    B, F = q.shape[:2]
    nan2 = np.full((B, F, 2), np.nan)
    rho = np.linalg.norm(P - C, axis=-1)
    return Observation(
        nan2, nan2, q, rho, np.ones((B, F), bool), q, np.cross(q, C), C[0], P,
        np.zeros(F, np.int64), np.arange(F),
    )  # fmt: skip


def test_feature_values_anchors_and_depths() -> None:
    rng = np.random.default_rng(5)
    C = np.broadcast_to(rng.normal(size=(1, 4, 3)), (1, 4, 3))
    P = rng.normal(size=(1, 4, 3)) * 3
    q = (P - C) / np.linalg.norm(P - C, axis=-1, keepdims=True)
    obs = _obs(q, C, P)
    known, gen = PluckerRays("known-centre"), PluckerRays("generalised", "both")
    s = known.value(obs)
    np.testing.assert_array_equal(s[0, :12], q.reshape(-1))
    np.testing.assert_allclose(s[0, 12:], np.cross(q, C).reshape(-1))
    np.testing.assert_allclose(known.depth(obs), np.linalg.norm(P - C, axis=-1))
    Pp = gen.anchors(obs)
    np.testing.assert_allclose(np.abs(gen.depth(obs)), np.linalg.norm(P - Pp, axis=-1))
    # P⊥ and Pᶜ are on the same line: the ranges differ by their offset along q̂
    np.testing.assert_allclose(gen.depth(obs) - known.depth(obs), np.sum((C - Pp) * q, axis=-1), atol=1e-12)
    taken = obs.take(np.array([3, 2, 1, 0]))
    np.testing.assert_array_equal(taken.directions[0, 0], obs.directions[0, 3])
    np.testing.assert_array_equal(taken.point_index, [3, 2, 1, 0])


def test_measured_lines_give_the_same_features_as_the_simulated_sensor() -> None:
    """A real generalised sensor hands over (origin, direction) per line: the observation
    built from them equals the simulated one, features and interaction matrices alike."""
    from omniservo.cameras.generalised import GeneralisedCamera
    from omniservo.geometry import plucker_lines

    cam = GeneralisedCamera.on_sphere(7, 1.0, seed=3)
    P = np.random.default_rng(1).normal(size=(7, 3)) * 4.0
    feats = cam.features(np.eye(4), P)
    sim = cam.observe(np.eye(4)[None], P, feats)
    origins = cam.centres[feats.camera_index]
    lines = Observation.from_lines(origins, 3.0 * (P - origins), depth=sim.rho[0])
    for par in ("known-centre", "generalised"):
        f = PluckerRays(par)
        np.testing.assert_allclose(f.value(lines), f.value(sim), atol=1e-12)
        np.testing.assert_allclose(
            f.interaction(lines, f.depth(lines)), f.interaction(sim, f.depth(sim)), atol=1e-9
        )
    q, m = plucker_lines(origins, P - origins)
    np.testing.assert_allclose(q, sim.directions[0], atol=1e-12)
    np.testing.assert_allclose(m, sim.moments[0], atol=1e-12)
    with pytest.raises(ValueError, match="non-zero"):
        plucker_lines(origins, np.zeros_like(origins))


def test_model_ranges_floor_small_ranges_at_a_fraction_of_the_median() -> None:
    """Hand-worked: median |ρ| of (3, −2, 1e-8, −4, 5) is 3, so the floor is 0.3; the sign is
    kept, 0 goes to +floor, a trial is its own median, floor 0 is the identity."""
    rho = np.array([[3.0, -2.0, 1e-8, -4.0, 5.0], [1.0, 0.0, -0.05, 2.0, 1.0]])
    out = model_ranges(rho, 0.1)
    np.testing.assert_allclose(out[0], [3.0, -2.0, 0.3, -4.0, 5.0], rtol=1e-15)
    np.testing.assert_allclose(out[1], [1.0, 0.1, -0.1, 2.0, 1.0], rtol=1e-15)
    np.testing.assert_array_equal(model_ranges(rho, 0.0), rho)


def test_a_ray_at_its_p_perp_enters_the_law_with_bounded_rows() -> None:
    """The direction rows scale as 1/ρ: with the floor the ray's rows stay within 1/floor of
    a typical ray's instead of growing as 1/ρ⊥."""
    rng = np.random.default_rng(5)
    q = rng.normal(size=(20, 3))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    anchors = np.cross(rng.normal(size=(20, 3)), q) * 0.5  # ⟂ q̂, like P⊥
    rho = rng.uniform(2.0, 4.0, 20)
    rho[7] = 1e-8
    raw = np.abs(ray_interaction(q, anchors, rho)).max(axis=-1)
    floored = np.abs(ray_interaction(q, anchors, model_ranges(rho))).max(axis=-1)
    assert raw.max() > 1e7
    assert floored.max() < 15 * np.median(floored)
