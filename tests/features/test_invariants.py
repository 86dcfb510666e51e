"""Tahri's rotation vector and rotation invariants, checked against real motions.

The independent truth is the motion itself: a camera moving with the twist ξ for a time h has
moved by ``exp_se3(ξ h)`` (DESIGN §4), so a static point ``X`` (camera frame) is then seen at
``inverse(exp_se3(ξ h)) X``. Recomputing a feature there and taking ``(f(h) − f(−h))/2h`` must
give ``L ξ``. For pure rotations the truth is the rotation itself: ``X* = c*Rc X``.
"""

from __future__ import annotations

import math
from functools import partial

import hypothesis.extra.numpy as hnp
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from omniservo.cameras.unified import UnifiedCamera
from omniservo.features import invariants as inv
from omniservo.features import rotation_vector as rv
from omniservo.geometry import exp_se3, exp_so3, inverse, log_so3, skew, transform_points
from omniservo.status import Status, is_valid, status_message
from tests import helpers
from tests.helpers import central_difference_along_motion, moved

H = 1e-5  # finite-difference step (s): truncation ~h², round-off ~eps/h, both ≪ 1e-6
REL = 1e-6
PAIR_KINDS = ("cos_alpha", "d", "inv_d", "weighted_inv_d")

FAST = settings(max_examples=25, deadline=None)


# ----------------------------------------------------------------------------- strategies
def _floats(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


seeds = st.integers(0, 2**32 - 1)
twists = hnp.arrays(np.float64, 6, elements=_floats(-1.0, 1.0)).filter(lambda w: np.linalg.norm(w[:3]) > 0.1)


def _rotation_to(axis: np.ndarray) -> np.ndarray:
    """A rotation taking +z to the unit ``axis``."""
    z = np.array([0.0, 0.0, 1.0])
    c = float(axis @ z)
    w = np.cross(z, axis)
    sw = np.linalg.norm(w)
    if sw < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    return exp_so3(w / sw * math.atan2(sw, c))


def directions(rng: np.random.Generator, n: int, half_angle: float, axis: np.ndarray) -> np.ndarray:
    """``n`` unit rays uniform in the cap of ``half_angle`` (rad) around ``axis``, pairwise apart.

    The minimum chord keeps the invariants well conditioned (their round-off grows like 1/d).
    """
    sep = 0.05 if half_angle > 2.0 else 0.25 * half_angle / math.sqrt(n)
    Q = _rotation_to(axis / np.linalg.norm(axis))
    out: list[np.ndarray] = []
    while len(out) < n:
        z = rng.uniform(math.cos(half_angle), 1.0)
        phi = rng.uniform(0.0, 2.0 * math.pi)
        r = math.sqrt(max(0.0, 1.0 - z * z))
        d = Q @ np.array([r * math.cos(phi), r * math.sin(phi), z])
        if not out or np.min(np.linalg.norm(np.array(out) - d, axis=-1)) > sep:
            out.append(d)
    return np.array(out)


@st.composite
def point_sets(draw: st.DrawFn, n_min: int = 3, n_max: int = 50) -> np.ndarray:
    """Camera-frame points ``(N, 3)``: rays all over the sphere or in a narrow (5°–40°) cone."""
    n = draw(st.integers(n_min, n_max))
    rng = np.random.default_rng(draw(seeds))
    half = math.pi if draw(st.booleans()) else math.radians(draw(_floats(5.0, 40.0)))
    dirs = directions(rng, n, half, rng.normal(size=3))
    return rng.uniform(0.5, 5.0, (n, 1)) * dirs


cameras = partial(helpers.cameras, focal=(100.0, 1500.0), cx=(0.0, 800.0), cy=(0.0, 600.0), skew=5.0)


@st.composite
def visible_point_sets(draw: st.DrawFn, camera: UnifiedCamera, n_min: int = 3, n_max: int = 30) -> np.ndarray:
    """Points ``(N, 3)`` inside the camera's one-to-one region, in a cone around +z."""
    n = draw(st.integers(n_min, n_max))
    rng = np.random.default_rng(draw(seeds))
    limit = min(math.degrees(math.acos(camera.min_z_s)) - 10.0, 100.0)
    half = math.radians(draw(_floats(5.0, limit)))
    tilt = np.array([0.0, 0.0, 1.0]) + 0.05 * rng.normal(size=3)
    dirs = directions(rng, n, half, tilt)
    dirs = dirs[dirs[:, 2] > camera.min_z_s + 0.05]
    assume(len(dirs) >= 3)
    return rng.uniform(0.5, 5.0, (len(dirs), 1)) * dirs


@st.composite
def rotations(draw: st.DrawFn, max_deg: float) -> np.ndarray:
    """A rotation vector (rad) with a uniform axis and an angle up to ``max_deg``."""
    axis = draw(
        hnp.arrays(np.float64, 3, elements=_floats(-1.0, 1.0)).filter(lambda a: np.linalg.norm(a) > 0.1)
    )
    return axis / np.linalg.norm(axis) * math.radians(draw(_floats(0.0, max_deg)))


@st.composite
def general_poses(draw: st.DrawFn, max_deg: float = 120.0) -> np.ndarray:
    """``c*Mc`` (4×4): a rotation up to ``max_deg`` and a translation up to 0.3 m."""
    T = exp_se3(np.concatenate([np.zeros(3), draw(rotations(max_deg))]))
    T[:3, 3] = draw(hnp.arrays(np.float64, 3, elements=_floats(-0.17, 0.17)))
    return T


# ----------------------------------------------------------------------------- helpers
def rays(X: np.ndarray) -> np.ndarray:
    return X / np.linalg.norm(X, axis=-1, keepdims=True)


# The invariants are functions of the unit rays of the points.
central_difference = partial(central_difference_along_motion, through=rays)


def safe_step(X: np.ndarray, twist: np.ndarray) -> float:
    """A step whose truncation error stays ≪ 1e-6 even for the closest pair of rays.

    Parallax can bring two rays of the current view arbitrarily close, or three nearly onto one
    great circle (a flat triangle: small Δ with long edges). A chord d, or a triangle height,
    then changes by O(‖ξ‖/ρ) per second — relatively fast — so the central difference needs
    ``h ‖ξ‖/(ρ · scale) ≪ 1e-3`` with scale the smallest chord or height. Round-off stays
    ~eps/(h ‖ξ‖/(ρ scale)) relative, far below 1e-6 for any step this gives.
    """
    s = rays(X)
    i, j = inv.pair_indices(len(X))
    scale = np.min(np.linalg.norm(s[i] - s[j], axis=-1))
    a, b, c = inv.triangle_indices(len(X))
    twice_area = np.linalg.norm(np.cross(s[b] - s[a], s[c] - s[a]), axis=-1)
    longest = np.max(np.linalg.norm([s[b] - s[a], s[c] - s[b], s[a] - s[c]], axis=-1), axis=0)
    scale = min(scale, np.min(twice_area / longest))
    rate = np.linalg.norm(twist) * (1.0 + 1.0 / np.min(np.linalg.norm(X, axis=-1)))
    return min(H, 3e-4 * scale / rate)


def assert_matches_motion(fd: np.ndarray, L: np.ndarray, twist: np.ndarray) -> None:
    Lxi = L @ twist
    # A twist nearly in L's null space makes a relative error meaningless; generic twists
    # still expose any wrong entry of L.
    assume(np.linalg.norm(Lxi) > 1e-2 * np.linalg.norm(L) * np.linalg.norm(twist))
    rel = np.linalg.norm(fd - Lxi) / np.linalg.norm(Lxi)
    assert rel < REL, f"relative error {rel:.3e}"


def reference(variant: str, s_star: np.ndarray) -> rv.VirtualPointReference:
    if variant == "two-points":
        return rv.two_point_reference(s_star, 0, s_star.shape[-2] - 1)
    return rv.virtual_point_reference(s_star, variant)  # type: ignore[arg-type]


VARIANTS = ("tangent", "covariance", "two-points")


def weight_kwargs(kind: str, cam: UnifiedCamera, X_star: np.ndarray) -> dict:
    return {"camera": cam, "uv_star": cam.project(X_star)} if kind == "weighted_inv_d" else {}


# ----------------------------------------------------------------------------- translation invariants
@pytest.mark.parametrize("kind", inv.TRANSLATION_KINDS)
@FAST
@given(data=st.data())
def test_translation_interaction_matches_motion(kind: str, data: st.DataObject) -> None:
    cam = data.draw(cameras())
    X_star = data.draw(visible_point_sets(cam))
    cdMc = data.draw(general_poses())
    X = transform_points(inverse(cdMc), X_star)  # the current camera, somewhere near c*
    twist = data.draw(twists)
    kw = weight_kwargs(kind, cam, X_star)
    assert inv.translation_valid(kind, rays(X), np.linalg.norm(X, axis=-1), **kw).all()
    L = inv.translation_interaction(kind, rays(X), np.linalg.norm(X, axis=-1), **kw)
    assert L.shape == (inv.feature_count(kind, len(X)), 6)
    # cos α = 1 − d²/2 is smooth through d = 0 and sits near 1 (round-off ~eps/h): the plain step.
    h = H if kind == "cos_alpha" else safe_step(X, twist)
    fd = central_difference(lambda s: inv.translation_features(kind, s, **kw), X, twist, h)
    assert_matches_motion(fd, L, twist)


@pytest.mark.parametrize("kind", inv.TRANSLATION_KINDS)
@FAST
@given(X=point_sets(), thetau=rotations(180.0), seed=seeds)
def test_translation_invariants_ignore_pure_rotations(kind: str, X, thetau, seed) -> None:
    """Rotating the camera by Q (X ↦ Qᵀ X) leaves every feature unchanged; the ω columns are 0."""
    Q = exp_so3(thetau)
    rng = np.random.default_rng(seed)
    kw = (
        {"weights": rng.uniform(0.1, 10.0, inv.feature_count("d", len(X)))}
        if kind == "weighted_inv_d"
        else {}
    )
    Xr = X @ Q  # Qᵀ X, row by row
    rho = np.linalg.norm(X, axis=-1)
    f0 = inv.translation_features(kind, rays(X), **kw)
    f1 = inv.translation_features(kind, rays(Xr), **kw)
    np.testing.assert_allclose(f1, f0, rtol=1e-12, atol=1e-14)
    L0 = inv.translation_interaction(kind, rays(X), rho, **kw)
    L1 = inv.translation_interaction(kind, rays(Xr), rho, **kw)
    assert np.all(L0[:, 3:] == 0.0) and np.all(L1[:, 3:] == 0.0)
    # The translational columns co-rotate: a velocity v' in the rotated frame is Q v' before.
    np.testing.assert_allclose(L1[:, :3], L0[:, :3] @ Q, rtol=0, atol=1e-10 * np.abs(L0).max())


def test_translation_invariants_hand_worked() -> None:
    # The three axes: cos α = 0, d = √2, Δ = ½‖(−1, 1, 0) × (−1, 0, 1)‖ = √3/2.
    s = np.eye(3)
    np.testing.assert_allclose(inv.translation_features("cos_alpha", s), [0, 0, 0], atol=0)
    np.testing.assert_allclose(inv.translation_features("d", s), [math.sqrt(2)] * 3, rtol=1e-15)
    np.testing.assert_allclose(inv.translation_features("inv_d", s), [1 / math.sqrt(2)] * 3, rtol=1e-15)
    np.testing.assert_allclose(inv.translation_features("area", s), [(2 / math.sqrt(3)) ** 0.5], rtol=1e-15)
    np.testing.assert_allclose(
        inv.translation_features("weighted_inv_d", s, weights=[1.0, 2.0, 4.0]),
        np.array([1.0, 2.0, 4.0]) / math.sqrt(2),
        rtol=1e-15,
    )
    # Pairs (0,1), (0,2), (1,2); with ρ = 1, L_c(0,1) = (0 − 1) e_x + (0 − 1) e_y.
    L = inv.translation_interaction("cos_alpha", s, np.ones(3))
    np.testing.assert_allclose(L[0], [-1, -1, 0, 0, 0, 0], atol=0)
    assert inv.pair_indices(4)[0].tolist() == [0, 0, 0, 1, 1, 2]
    assert inv.triangle_indices(4)[2].tolist() == [2, 3, 3, 3]


@settings(max_examples=15, deadline=None)
@given(data=st.data())
def test_pair_weights_are_the_pixel_sensitivity_of_inv_d(data: st.DataObject) -> None:
    """1/w equals the norm of d(1/d*)/d(pixels), by finite differences through the camera's lift."""
    cam = data.draw(cameras())
    X_star = data.draw(visible_point_sets(cam, n_max=8))
    uv = cam.project(X_star)
    w = inv.pair_weights(cam, uv)
    assert np.all(w > 0)
    N = len(uv)
    i, j = inv.pair_indices(N)
    grad = np.zeros((len(i), N, 2))
    # A step (pixels) of 1e-4 of the closest chord keeps the truncation error ~1e-8.
    s_star = cam.lift(uv)
    step = 1e-4 * min(cam.fx, cam.fy) * np.min(np.linalg.norm(s_star[i] - s_star[j], axis=-1))

    def inv_d(pixels: np.ndarray) -> np.ndarray:
        return inv.translation_features("inv_d", cam.lift(pixels))

    for n in range(N):
        for c in range(2):
            up, dn = uv.copy(), uv.copy()
            up[n, c] += step
            dn[n, c] -= step
            grad[:, n, c] = (inv_d(up) - inv_d(dn)) / (2 * step)
    norm_fd = np.linalg.norm(grad.reshape(len(i), -1), axis=-1)
    np.testing.assert_allclose(1.0 / w, norm_fd, rtol=1e-6)
    # The weight is exactly the one the weighted feature uses.
    np.testing.assert_allclose(
        inv.translation_features("weighted_inv_d", cam.lift(uv), camera=cam, uv_star=uv),
        w * inv.translation_features("inv_d", cam.lift(uv)),
        rtol=1e-14,
    )


# ----------------------------------------------------------------------------- rotation vector
@pytest.mark.parametrize("variant", VARIANTS)
@settings(max_examples=40, deadline=None)
@given(X_star=point_sets(), thetau=rotations(170.0))
def test_rotation_vector_is_the_camera_rotation_under_pure_rotation(variant: str, X_star, thetau) -> None:
    """Lemma 1: for X* = c*Rc X the feature equals θu(c*Rc), for any layout and N = 3…50."""
    cdRc = exp_so3(thetau)
    X = X_star @ cdRc  # c*Rcᵀ X*
    ref = reference(variant, rays(X_star))
    tu, status = rv.rotation_vector(rays(X), ref)
    assert is_valid(status), status_message(status)
    np.testing.assert_allclose(tu, log_so3(cdRc), rtol=0, atol=1e-9)
    # The desired virtual points are the basis itself (eq. 20, 23): P*_v1 = v*_n1, P*_v2 = v*_n2.
    if variant != "two-points":
        np.testing.assert_allclose(ref.a1 @ rays(X_star), ref.basis[:, 0], rtol=0, atol=1e-12)
        np.testing.assert_allclose(ref.a2 @ rays(X_star), ref.basis[:, 1], rtol=0, atol=1e-9)
    # Same through the convenience entry points.
    if variant == "two-points":
        tu2 = rv.rotation_vector_two_points(rays(X), rays(X_star), 0, len(X) - 1).thetau
    else:
        tu2 = rv.rotation_vector(rays(X), rays(X_star), rule=variant).thetau  # type: ignore[arg-type]
    np.testing.assert_array_equal(tu2, tu)


@pytest.mark.parametrize("variant", VARIANTS)
@FAST
@given(X_star=point_sets(), cdMc=general_poses(), twist=twists)
def test_rotation_vector_interaction_matches_motion(variant: str, X_star, cdMc, twist) -> None:
    X = transform_points(inverse(cdMc), X_star)
    ref = reference(variant, rays(X_star))
    tu, status = rv.rotation_vector(rays(X), ref)
    assert is_valid(status), status_message(status)
    assume(np.linalg.norm(tu) < 2.8)  # the log jumps at π
    L = rv.rotation_vector_interaction(rays(X), np.linalg.norm(X, axis=-1), ref)
    assert L.shape == (3, 6)
    fd = central_difference(lambda s: rv.rotation_vector(s, ref).thetau, X, twist)
    assert_matches_motion(fd, L, twist)


@pytest.mark.parametrize("variant", VARIANTS)
@FAST
@given(X_star=point_sets(), cdMc=general_poses(), twist=twists)
def test_basis_angular_velocity_is_zeta(variant: str, X_star, cdMc, twist) -> None:
    """Ṙ_n = [ζ_n]× R_n with ζ_n = ζ_nv v − ω (ζ_nω = −I, eq. 31–33) along a real motion."""
    X = transform_points(inverse(cdMc), X_star)
    ref = reference(variant, rays(X_star))
    zeta_v = rv.rotation_vector_zeta_v(rays(X), np.linalg.norm(X, axis=-1), ref)
    zeta = zeta_v @ twist[:3] - twist[3:]
    assume(np.linalg.norm(zeta) > 1e-2 * np.linalg.norm(twist))
    # The basis turns by ‖ζ_n‖ h over a step: rays all around the sphere have a short centroid
    # (small n1), so ‖ζ_n‖ reaches hundreds of rad/s; a turn ≤ 1e-3 rad keeps the truncation
    # error ≪ 1e-6 relative, and round-off stays ~eps/1e-3.
    h = min(H, 1e-3 / np.linalg.norm(zeta))
    R_p = rv.rotation_basis(rays(moved(X, twist, h)), ref)[0]
    R_m = rv.rotation_basis(rays(moved(X, twist, -h)), ref)[0]
    omega_fd = log_so3(R_p @ R_m.T) / (2 * h)
    assert np.linalg.norm(omega_fd - zeta) / np.linalg.norm(zeta) < REL


@FAST
@given(X_star=point_sets(n_min=2, n_max=10), seed=seeds)
def test_two_point_zeta_v_is_eq_28(X_star, seed) -> None:
    """With one-hot coefficients ζ_nv reduces to the two-point closed form of eq. (28)."""
    rng = np.random.default_rng(seed)
    X = X_star @ exp_so3(rng.normal(size=3)) + rng.normal(size=3) * 0.05
    s, rho = rays(X), np.linalg.norm(X, axis=-1)
    i, j = 0, len(X) - 1
    ref = rv.two_point_reference(rays(X_star), i, j)
    v1 = s[i]
    c = s[i] @ s[j]
    w = s[j] - c * v1
    n2 = np.linalg.norm(w)
    v2 = w / n2
    v3 = np.cross(v1, v2)
    delta_p = (c * rho[j] - rho[i]) / (rho[j] * n2)
    expected = (delta_p * np.outer(v1, v3) + np.outer(v2, v3) - np.outer(v3, v2)) / rho[i]
    np.testing.assert_allclose(rv.rotation_vector_zeta_v(s, rho, ref), expected, rtol=1e-10, atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(thetau=rotations(179.0), w=hnp.arrays(np.float64, 3, elements=_floats(-1.0, 1.0)))
def test_thetau_jacobian_is_the_derivative_of_the_log(thetau, w) -> None:
    R = exp_so3(thetau)
    fd = (log_so3(R @ exp_so3(w * H)) - log_so3(R @ exp_so3(-w * H))) / (2 * H)
    J = rv.thetau_jacobian(thetau)
    np.testing.assert_allclose(fd, J @ w, rtol=0, atol=1e-8 * max(1.0, np.linalg.norm(J @ w)))
    np.testing.assert_allclose(J @ thetau, thetau, rtol=0, atol=1e-13)
    # ViSP's closed form for θu(c*Rc) (and minus Tahri eq. 26 with u → −u).
    theta = np.linalg.norm(thetau)
    assume(theta > 1e-3)
    U = skew(thetau / theta)
    k = 1.0 - np.sinc(theta / np.pi) / np.sinc(theta / (2 * np.pi)) ** 2
    np.testing.assert_allclose(J, np.eye(3) + theta / 2 * U + k * U @ U, rtol=0, atol=1e-12)


@FAST
@given(X_star=point_sets(), cdMc=general_poses())
def test_axis_sign_does_not_change_the_feature(X_star, cdMc) -> None:
    """Flipping the principal axis flips v_n2, v_n3 in both bases: θu and its interaction stay."""
    X = transform_points(inverse(cdMc), X_star)
    ref = rv.virtual_point_reference(rays(X_star))
    flipped = rv.VirtualPointReference(ref.a1, -ref.a2, ref.basis @ np.diag([1.0, -1.0, -1.0]), ref.status)
    s, rho = rays(X), np.linalg.norm(X, axis=-1)
    np.testing.assert_allclose(
        rv.rotation_vector(s, flipped).thetau, rv.rotation_vector(s, ref).thetau, rtol=0, atol=1e-12
    )
    np.testing.assert_allclose(
        rv.rotation_vector_interaction(s, rho, flipped),
        rv.rotation_vector_interaction(s, rho, ref),
        rtol=0,
        atol=1e-10,
    )


def test_two_point_rotation_vector_hand_worked() -> None:
    # s = (e_y, −e_x) and s* = (e_x, e_y): c*Rc e_y = e_x, c*Rc e_x = −e_y — a −90° turn about z.
    s = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    s_star = np.eye(3)[:2]
    tu, status = rv.rotation_vector_two_points(s, s_star)
    assert status == Status.OK
    np.testing.assert_allclose(tu, [0.0, 0.0, -math.pi / 2], atol=1e-15)


# ----------------------------------------------------------------------------- degenerate inputs
def _assert_finite_outputs(s: np.ndarray, ref) -> rv.RotationVector:
    rho = np.ones(s.shape[:-1])
    out = rv.rotation_vector(s, ref)
    zeta = rv.rotation_vector_zeta_v(s, rho, ref)
    L = rv.rotation_vector_interaction(s, rho, ref)
    for a in (out.thetau, zeta, L):
        assert np.isfinite(a).all()
    bad = ~is_valid(out.status)
    assert np.all(out.thetau[bad] == 0) and np.all(zeta[bad] == 0) and np.all(L[bad] == 0)
    return out


@pytest.mark.parametrize("n", [0, 1, 2])
def test_too_few_points(n: int) -> None:
    s = rays(np.array([[0.1, 0.2, 1.0], [-0.3, 0.1, 1.0]])[:n])
    for rule in ("tangent", "covariance"):
        out = _assert_finite_outputs(s, rv.virtual_point_reference(s, rule))
        assert out.status & Status.TOO_FEW_POINTS
    if n < 2:
        assert rv.rotation_vector_two_points(s, s).status == Status.TOO_FEW_POINTS
    else:
        assert rv.rotation_vector_two_points(s, s).status == Status.OK


SQUARE = rays(np.array([[-1.0, -1.0, 4.0], [1.0, -1.0, 4.0], [1.0, 1.0, 4.0], [-1.0, 1.0, 4.0]]))


@pytest.mark.parametrize(
    ("name", "s_star", "bit"),
    [
        ("coincident", rays(np.tile([[0.2, -0.1, 1.0]], (5, 1))), Status.COINCIDENT),
        ("balanced", np.concatenate([np.eye(3), -np.eye(3)]), Status.NO_CENTROID),
        ("nan", np.where(np.arange(4)[:, None] == 2, np.nan, SQUARE), Status.NON_FINITE),
    ],
)
@pytest.mark.parametrize("rule", ["tangent", "covariance"])
def test_degenerate_reference(name: str, s_star: np.ndarray, bit: int, rule: str) -> None:
    ref = rv.virtual_point_reference(s_star, rule)  # type: ignore[arg-type]
    assert ref.status == bit, status_message(ref.status)
    assert np.isfinite(ref.a1).all() and np.isfinite(ref.a2).all() and np.isfinite(ref.basis).all()
    out = _assert_finite_outputs(SQUARE[:1].repeat(len(s_star), 0), ref)
    assert out.status == bit


def test_current_collapse_and_non_finite_current() -> None:
    ref = rv.virtual_point_reference(SQUARE)
    collapsed = np.tile(SQUARE[:1], (4, 1))
    assert _assert_finite_outputs(collapsed, ref).status & Status.CURRENT_DEGENERATE
    nan = SQUARE.copy()
    nan[1, 0] = np.inf
    assert (
        _assert_finite_outputs(nan, ref).status == Status.NON_FINITE | Status.ISOTROPIC
    )  # the square's warning


def test_nearly_collapsed_current_view_keeps_an_orthonormal_basis() -> None:
    """Rays within ~3e-8 rad of each other: still valid, and R_n orthonormal to round-off
    (one Gram–Schmidt pass would leave v_n2ᵀ v_n1 ~ eps/3e-8)."""
    # An asymmetric "kite": Σ a2ᵢ ≠ 0, so P_v2 keeps a large part along P_v1 when the rays merge.
    kite = np.array([[0.0, 0.0, 1.0], [0.02, 0.0, 1.0], [0.04, 0.01, 1.0], [0.5, -0.1, 1.0]])
    ref = rv.virtual_point_reference(rays(kite))
    rng = np.random.default_rng(7)
    s = rays(rng.normal(size=(50, 1, 3)) + 3e-8 * rng.normal(size=(50, 4, 3)))
    R_n, status = rv.rotation_basis(s, ref)
    assert np.all(status == Status.OK)
    gram = np.swapaxes(R_n, -1, -2) @ R_n
    np.testing.assert_allclose(gram, np.broadcast_to(np.eye(3), gram.shape), rtol=0, atol=1e-14)
    assert np.all(np.linalg.det(R_n) > 0)


def test_two_point_parallel_or_antipodal() -> None:
    for other in ([0.0, 0.0, 1.0], [0.0, 0.0, -1.0]):
        s_star = np.array([[0.0, 0.0, 1.0], other])
        out = _assert_finite_outputs(SQUARE[:2], rv.two_point_reference(s_star))
        assert out.status == Status.COINCIDENT


@pytest.mark.parametrize("rule", ["tangent", "covariance"])
def test_isotropic_square_falls_back_and_stays_exact(rule: str) -> None:
    """A square seen head-on has no major axis: flagged, a deterministic fallback, Lemma 1 exact."""
    ref = rv.virtual_point_reference(SQUARE, rule)  # type: ignore[arg-type]
    assert ref.status == Status.ISOTROPIC and is_valid(ref.status)
    # The fallback does not jump under a perturbation far below ISOTROPY_TOL.
    bumped = rv.virtual_point_reference(rays(SQUARE + 1e-10 * np.sin(np.arange(12)).reshape(4, 3)), rule)
    np.testing.assert_allclose(bumped.basis, ref.basis, atol=1e-8)
    cdRc = exp_so3([0.3, -1.2, 2.0])
    tu, status = rv.rotation_vector(rays(SQUARE @ cdRc), ref)
    assert status == Status.ISOTROPIC
    np.testing.assert_allclose(tu, log_so3(cdRc), atol=1e-12)


def test_great_circle() -> None:
    """Rays on one great circle are not degenerate for the tangent rule; the covariance rule
    fails (axis along the centroid) when the arc is wide, and falls back."""
    ang = np.radians([0.0, 170.0, -170.0])
    s_star = np.stack([np.sin(ang), np.zeros(3), np.cos(ang)], -1)
    cdRc = exp_so3([1.0, 0.5, -0.7])
    for rule, expected in (("tangent", Status.OK), ("covariance", Status.AXIS_ALONG_CENTROID)):
        ref = rv.virtual_point_reference(s_star, rule)  # type: ignore[arg-type]
        assert ref.status == expected, status_message(ref.status)
        tu, status = rv.rotation_vector(s_star @ cdRc, ref)
        assert is_valid(status)
        np.testing.assert_allclose(tu, log_so3(cdRc), atol=1e-12)
    arc = np.radians([-30.0, 5.0, 12.0, 40.0])  # an asymmetric arc: both rules fine
    s_star = np.stack([np.sin(arc), np.zeros(4), np.cos(arc)], -1)
    for rule in ("tangent", "covariance"):
        ref = rv.virtual_point_reference(s_star, rule)  # type: ignore[arg-type]
        assert ref.status == Status.OK
        np.testing.assert_allclose(rv.rotation_vector(s_star @ cdRc, ref).thetau, log_so3(cdRc), atol=1e-12)


def test_degenerate_translation_invariants() -> None:
    s = rays(np.array([[0.1, 0.0, 1.0], [0.1, 0.0, 1.0], [-0.2, 0.1, 1.0], [0.0, 0.3, 1.0]]))
    rho = np.array([1.0, 2.0, 3.0, -1.0])  # the last range is not usable
    for kind in inv.TRANSLATION_KINDS:
        kw = {"weights": np.ones(6)} if kind == "weighted_inv_d" else {}
        f = inv.translation_features(kind, s, **kw)
        L = inv.translation_interaction(kind, s, rho, **kw)
        valid_f = inv.translation_valid(kind, s, **kw)
        valid_L = inv.translation_valid(kind, s, rho, **kw)
        assert np.isfinite(f).all() and np.isfinite(L).all()
        assert np.all(f[~valid_f] == 0) and np.all(L[~valid_L] == 0)
        if kind == "area":  # triangles (0,1,2), (0,1,3), (0,2,3), (1,2,3)
            assert valid_f.tolist() == [False, False, True, True]
            assert valid_L.tolist() == [False, False, False, False]
        else:  # pairs (0,1), (0,2), (0,3), (1,2), (1,3), (2,3)
            assert valid_f.tolist() == [kind == "cos_alpha", True, True, True, True, True]
            assert valid_L.tolist() == [kind == "cos_alpha", True, False, True, False, False]
    s_nan = s.copy()
    s_nan[2, 1] = np.nan
    assert inv.translation_valid("inv_d", s_nan).tolist() == [False, False, True, False, True, False]
    assert np.isfinite(inv.translation_interaction("area", s_nan, np.ones(4))).all()


def test_undefined_weights() -> None:
    """A fisheye pixel outside the image circle, or two antipodal rays, give weight 0, no NaN."""
    cam = UnifiedCamera(300.0, 300.0, 320.0, 240.0, xi=2.0)  # image circle radius 1/√3
    X = np.array([[0.2, 0.1, 1.0], [-0.3, 0.2, 1.0], [0.1, -0.2, 1.0]])
    uv = cam.project(X)
    uv_out = np.concatenate([uv, [[320.0 + 300.0, 240.0]]])  # m = (1, 0): outside
    w = inv.pair_weights(cam, uv_out)
    assert np.isfinite(w).all() and w.tolist().count(0.0) == 3 and np.all(w[[0, 1, 3]] > 0)
    s = cam.lift(uv_out)
    f = inv.translation_features("weighted_inv_d", s, weights=w)
    assert np.isfinite(f).all() and np.all(f[[2, 4, 5]] == 0)
    # ξ = 2 sees behind: the rays ±x (m = (±1/ξ, 0) on the sphere's equator) are antipodal.
    uv_anti = cam.to_pixels(np.array([[0.5, 0.0], [-0.5, 0.0], [0.0, 0.1]]))
    np.testing.assert_allclose(cam.lift(uv_anti)[:2], [[1, 0, 0], [-1, 0, 0]], atol=1e-12)
    w = inv.pair_weights(cam, uv_anti)
    assert w[0] == 0.0 and np.all(w[1:] > 0)


def test_bad_arguments_raise() -> None:
    with pytest.raises(ValueError, match="kind"):
        inv.translation_features("volume", SQUARE)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="weights"):
        inv.translation_features("weighted_inv_d", SQUARE)
    with pytest.raises(ValueError, match="points"):
        rv.rotation_vector(SQUARE[:3], SQUARE)
    with pytest.raises(ValueError, match="rule"):
        rv.virtual_point_reference(SQUARE, "median")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="indices"):
        rv.two_point_reference(SQUARE, 1, 1)
    with pytest.raises(ValueError, match="shape"):
        rv.rotation_vector(SQUARE[..., :2], SQUARE)


# ----------------------------------------------------------------------------- batches
@settings(max_examples=15, deadline=None)
@given(st.integers(1, 4), st.integers(3, 12), seeds)
def test_batch_equals_per_trial(B: int, N: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    X_star = np.stack(
        [rng.uniform(0.5, 5.0, (N, 1)) * directions(rng, N, 0.6, rng.normal(size=3)) for _ in range(B)]
    )
    poses = [exp_se3(np.concatenate([0.1 * rng.normal(size=3), rng.normal(size=3)])) for _ in range(B)]
    X = np.stack([transform_points(inverse(T), Xb) for T, Xb in zip(poses, X_star, strict=True)])
    s, s_star, rho = rays(X), rays(X_star), np.linalg.norm(X, axis=-1)
    weights = rng.uniform(0.5, 2.0, (B, N * (N - 1) // 2))
    close = {"rtol": 1e-12, "atol": 1e-14}
    for variant in VARIANTS:
        ref = reference(variant, s_star)
        tu, status = rv.rotation_vector(s, ref)
        zeta = rv.rotation_vector_zeta_v(s, rho, ref)
        L = rv.rotation_vector_interaction(s, rho, ref)
        assert (
            tu.shape == (B, 3) and status.shape == (B,) and zeta.shape == (B, 3, 3) and L.shape == (B, 3, 6)
        )
        for b in range(B):
            ref_b = reference(variant, s_star[b])
            one = rv.rotation_vector(s[b], ref_b)
            np.testing.assert_allclose(tu[b], one.thetau, **close)
            assert status[b] == one.status
            np.testing.assert_allclose(zeta[b], rv.rotation_vector_zeta_v(s[b], rho[b], ref_b), **close)
            np.testing.assert_allclose(L[b], rv.rotation_vector_interaction(s[b], rho[b], ref_b), **close)
    # One reference broadcast over a batch of current views.
    ref0 = rv.virtual_point_reference(s_star[0])
    tu0 = rv.rotation_vector(s, ref0).thetau
    for b in range(B):
        np.testing.assert_allclose(tu0[b], rv.rotation_vector(s[b], ref0).thetau, **close)
    for kind in inv.TRANSLATION_KINDS:
        kw = {"weights": weights} if kind == "weighted_inv_d" else {}
        f = inv.translation_features(kind, s, **kw)
        L = inv.translation_interaction(kind, s, rho, **kw)
        assert f.shape == (B, inv.feature_count(kind, N)) and L.shape == f.shape + (6,)
        for b in range(B):
            kb = {"weights": weights[b]} if kind == "weighted_inv_d" else {}
            np.testing.assert_allclose(f[b], inv.translation_features(kind, s[b], **kb), **close)
            np.testing.assert_allclose(L[b], inv.translation_interaction(kind, s[b], rho[b], **kb), **close)


def test_goal_gives_zero_rotation() -> None:
    rng = np.random.default_rng(3)
    s_star = rays(rng.normal(size=(2, 9, 3)) + [0, 0, 2])
    for variant in VARIANTS:
        np.testing.assert_allclose(
            rv.rotation_vector(s_star, reference(variant, s_star)).thetau, 0.0, atol=1e-15
        )


# ----------------------------------------------------------------------------- one pass
@settings(max_examples=15, deadline=None)
@given(st.integers(1, 4), st.integers(3, 10), seeds)
def test_one_pass_equals_the_per_operation_functions(B: int, N: int, seed: int) -> None:
    """translation_invariants and rotation_feature give, bit for bit, what the separate calls give."""
    rng = np.random.default_rng(seed)
    X_star = rng.uniform(0.5, 5.0, (N, 1)) * directions(rng, N, 0.6, rng.normal(size=3))
    X = np.stack([transform_points(inverse(exp_se3(0.3 * rng.normal(size=6))), X_star) for _ in range(B)])
    s, rho = rays(X), np.linalg.norm(X, axis=-1)
    rho[0, 0] = -1.0  # an unusable range: rows invalid, the features themselves unchanged
    weights = rng.uniform(0.5, 2.0, (B, N * (N - 1) // 2))
    for kind in inv.TRANSLATION_KINDS:
        w = weights if kind == "weighted_inv_d" else None
        kw = {"weights": w} if w is not None else {}
        one = inv.translation_invariants(kind, s, rho, w)
        np.testing.assert_array_equal(one.s, inv.translation_features(kind, s, **kw))
        np.testing.assert_array_equal(one.L, inv.translation_interaction(kind, s, rho, **kw))
        np.testing.assert_array_equal(one.valid, inv.translation_valid(kind, s, rho, **kw))
        assert not one.valid[0].all() and np.all(one.L[~one.valid] == 0.0)
    for variant in VARIANTS:
        ref = reference(variant, rays(X_star))
        f = rv.rotation_feature(s, ref, rho)
        tu, status = rv.rotation_vector(s, ref)
        np.testing.assert_array_equal(f.thetau, tu)
        np.testing.assert_array_equal(f.status, status)
        assert f.zeta_v is not None
        np.testing.assert_array_equal(f.zeta_v, rv.rotation_vector_zeta_v(s, rho, ref))
        np.testing.assert_array_equal(f.interaction(), rv.rotation_vector_interaction(s, rho, ref))
        without = rv.rotation_feature(s, ref)
        assert without.zeta_v is None
        np.testing.assert_array_equal(without.thetau, tu)
        with pytest.raises(ValueError, match="rho"):
            without.interaction()


def test_status_words_and_messages() -> None:
    """One Status enum: bits combine, warnings stay valid, one sentence per word."""
    words = np.array([Status.OK, Status.ISOTROPIC, Status.NON_FINITE | Status.ISOTROPIC, Status.COINCIDENT])
    assert is_valid(words).tolist() == [True, True, False, False]
    assert is_valid(int(Status.AXIS_ALONG_CENTROID)) and not is_valid(np.int16(Status.TOO_FEW_POINTS))
    assert status_message(Status.NON_FINITE | Status.ISOTROPIC) == (
        "A ray is NaN or infinite; warning: the two principal moments are equal; the fallback axis was used."
    )
    out = rv.rotation_vector(SQUARE, rv.virtual_point_reference(np.tile(SQUARE[:1], (4, 1))))
    assert out.message() == "The desired rays (nearly) coincide: no second axis can be attached to them."
    kite = rays(np.array([[0.0, 0.0, 1.0], [0.02, 0.0, 1.0], [0.04, 0.01, 1.0], [0.5, -0.1, 1.0]]))
    assert (
        rv.rotation_vector(kite @ exp_so3([0.1, 0.2, 0.3]), kite).message() == "The rotation vector is valid."
    )
