"""Distortion in the unified camera: OpenCV's ``cv2.omnidir`` (Mei's) radial–tangential model.

Independent truths: ``cv2.omnidir.projectPoints`` (pixels, and its Jacobian with respect to
the translation, which at rvec = 0 is ``d(uv)/dX``), ``cv2.omnidir.undistortPoints`` (rays of
pixels), the unit sphere (``lift ∘ project = X/‖X‖``), central finite differences, and the
distortion-free formulas written out here, which zero coefficients must reproduce.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from omniservo.cameras.distortion import distort_points, distortion_jacobian, fold_radius, undistort_points
from omniservo.cameras.unified import UnifiedCamera
from tests.helpers import central_difference

SETTINGS = settings(max_examples=40, deadline=None)


# ----------------------------------------------------------------------------- strategies
@st.composite
def distorted_cameras(draw, xi_max=2.0, tangential=True):
    """Random K (with skew), ξ ∈ [0, xi_max] and moderate k1, k2, p1, p2."""
    fx = draw(st.floats(100.0, 1000.0))
    fy = draw(st.floats(100.0, 1000.0))
    cx = draw(st.floats(0.0, 800.0))
    cy = draw(st.floats(0.0, 600.0))
    skew = draw(st.floats(-5.0, 5.0))
    xi = draw(st.one_of(st.sampled_from([0.0, 1.0]), st.floats(0.0, xi_max)))
    k1 = draw(st.floats(-0.4, 0.4))
    k2 = draw(st.floats(-0.1, 0.1))
    p = st.floats(-0.01, 0.01) if tangential else st.just(0.0)
    return UnifiedCamera(fx, fy, cx, cy, xi=xi, skew=skew, k1=k1, k2=k2, p1=draw(p), p2=draw(p))


def opencv_pixels(cam: UnifiedCamera, X: np.ndarray) -> np.ndarray:
    uv, _ = cv2.omnidir.projectPoints(
        X[None].astype(np.float64), np.zeros(3), np.zeros(3), cam.K, cam.xi, np.array([cam.distortion])
    )
    return uv[0]


def opencv_translation_jacobian(cam: UnifiedCamera, X: np.ndarray) -> np.ndarray:
    """``d(uv)/dT`` of OpenCV at rvec = 0, T = 0: equal to ``d(uv)/dX``, shape (N, 2, 3)."""
    _, J = cv2.omnidir.projectPoints(
        X[None].astype(np.float64), np.zeros(3), np.zeros(3), cam.K, cam.xi, np.array([cam.distortion])
    )
    return J[:, 3:6].reshape(len(X), 2, 3)


def hand_normalized(xi: float, X: np.ndarray) -> np.ndarray:
    den = X[:, 2] + xi * np.linalg.norm(X, axis=1)
    return X[:, :2] / den[:, None]


def points_inside(cam: UnifiedCamera, seed: int, n: int = 64, frac: float = 0.9, r_cap: float = 2.0):
    """Camera-frame points (metres) whose normalised point lies well inside the valid region.

    Directions are drawn on the sphere, kept inside the model's one-to-one region and where
    ``‖m‖ < frac · min(valid radius, r_cap)`` (m computed here by hand), at ranges 0.1 … 10 m.
    """
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(40 * n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    lower = 0.0 if cam.xi == 0.0 else -min(cam.xi, 1.0 / cam.xi)  # the model's one-to-one region
    d = d[d[:, 2] > lower + 1e-3]
    r = np.hypot(*hand_normalized(cam.xi, d).T)
    d = d[r < frac * min(cam.valid_radius, r_cap)][:n]
    assert len(d) >= n // 2
    return d * 10.0 ** rng.uniform(-1.0, 1.0, (len(d), 1))


# ----------------------------------------------------------------------------- against OpenCV
@SETTINGS
@given(distorted_cameras(), st.integers(0, 2**32 - 1))
def test_project_matches_opencv_omnidir(cam, seed):
    X = points_inside(cam, seed, frac=0.95)
    uv, vis = cam.project_visible(X)
    assert vis.all()  # an unbounded camera sees the whole valid region
    np.testing.assert_allclose(uv, opencv_pixels(cam, X), rtol=0, atol=1e-9)
    np.testing.assert_allclose(cam.project_normalized(X), hand_normalized(cam.xi, X), rtol=1e-14, atol=1e-15)


def test_project_matches_opencv_for_a_calibrated_fisheye():
    """A typical ``cv2.omnidir.calibrate`` result (ξ ≈ 1.7, barrel k1), with poses (rvec, tvec)."""
    cam = UnifiedCamera(680.0, 676.0, 512.3, 384.9, xi=1.72, skew=0.4, k1=-0.19, k2=0.31, p1=6e-4, p2=-9e-4)
    rng = np.random.default_rng(1)
    obj = np.c_[rng.uniform(-0.5, 0.5, (50, 2)), np.zeros(50)]
    rvec, tvec = np.array([0.3, -0.2, 0.1]), np.array([0.05, -0.1, 0.4])
    ref, _ = cv2.omnidir.projectPoints(obj[None], rvec, tvec, cam.K, cam.xi, np.array([cam.distortion]))
    R, _ = cv2.Rodrigues(rvec)
    X = obj @ R.T + tvec
    uv, vis = cam.project_visible(X)
    assert vis.all()
    np.testing.assert_allclose(uv, ref[0], rtol=0, atol=1e-9)


@SETTINGS
@given(distorted_cameras(xi_max=1.0), st.integers(0, 2**32 - 1))
def test_lift_matches_opencv_undistort_points(cam, seed):
    """OpenCV's undistortPoints gives ``Xs[:2]/Xs[2]`` of the lifted ray (R = I); its own
    undistortion is a fixed 20-step fixed-point iteration, so the agreement is to 1e-6."""
    X = points_inside(cam, seed, frac=0.6, r_cap=0.8)
    X = X[X[:, 2] > 0.2 * np.linalg.norm(X, axis=1)]
    uv = cam.project(X)
    Xs = cam.lift(uv)
    ref = cv2.omnidir.undistortPoints(
        uv[None], cam.K, np.array([cam.distortion]), np.array([cam.xi]), np.eye(3)
    )[0]
    np.testing.assert_allclose(Xs[:, :2] / Xs[:, 2:], ref, rtol=0, atol=1e-6)


# ----------------------------------------------------------------------------- round trips
@SETTINGS
@given(distorted_cameras(), st.integers(0, 2**32 - 1))
def test_lift_inverts_project(cam, seed):
    X = points_inside(cam, seed)
    uv = cam.project(X)
    m, Xs, ok = cam.lift_measured(uv)
    assert ok.all()
    truth = X / np.linalg.norm(X, axis=1, keepdims=True)
    np.testing.assert_allclose(Xs, truth, rtol=0, atol=1e-10)
    np.testing.assert_allclose(m, hand_normalized(cam.xi, X), rtol=1e-10, atol=1e-12)
    # normalize / to_pixels cross the distortion and K both ways
    np.testing.assert_allclose(cam.to_pixels(m), uv, rtol=0, atol=1e-8)
    np.testing.assert_allclose(cam.normalize(uv), m, rtol=0, atol=1e-12)


@SETTINGS
@given(distorted_cameras(), st.integers(0, 2**32 - 1))
def test_undistort_inverts_distort(cam, seed):
    rng = np.random.default_rng(seed)
    R = 0.9 * min(cam.distortion_radius, 2.0)
    r = R * np.sqrt(rng.uniform(0.0, 1.0, 200))
    a = rng.uniform(0.0, 2.0 * math.pi, 200)
    m = np.stack([r * np.cos(a), r * np.sin(a)], -1)
    np.testing.assert_allclose(cam.undistort(cam.distort(m)), m, rtol=0, atol=1e-12)


def test_observation_measures_undistorted_points():
    """The compiled observation pass (project, then lift of the measured pixels) with distortion."""
    cam = UnifiedCamera(400.0, 390.0, 320.0, 240.0, xi=0.95, skew=1.0, k1=-0.2, k2=0.04, p1=2e-3, p2=-1e-3)
    pts = np.array([[-0.3, -0.2, 1.0], [0.4, -0.1, 0.8], [0.1, 0.3, 1.2], [-0.2, 0.25, 0.6]])
    obs = cam.observe(np.eye(4)[None], pts)
    assert obs.visible.all()
    np.testing.assert_allclose(obs.pixels[0], opencv_pixels(cam, pts), atol=1e-9)
    np.testing.assert_allclose(obs.m[0], hand_normalized(cam.xi, pts), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(obs.rays[0], pts / np.linalg.norm(pts, axis=1, keepdims=True), atol=1e-13)


# ----------------------------------------------------------------------------- Jacobians
def rel_err(A, B):
    return np.abs(A - B).max() / np.abs(B).max()


@SETTINGS
@given(distorted_cameras(), st.integers(0, 2**32 - 1))
def test_jacobian_project_matches_opencv_and_finite_differences(cam, seed):
    X = points_inside(cam, seed, n=8)
    J = cam.jacobian_project(X)
    assert J.shape == (len(X), 2, 3)
    J_cv = opencv_translation_jacobian(cam, X)
    for k, x in enumerate(X):
        assert rel_err(J[k], J_cv[k]) < 1e-9
        h = 1e-6 * np.linalg.norm(x)
        J_fd = central_difference(lambda y: opencv_pixels(cam, y[None])[0], x, h)
        assert rel_err(J[k], J_fd) < 1e-6


@SETTINGS
@given(distorted_cameras(), st.integers(0, 2**32 - 1))
def test_jacobian_lift_by_finite_differences(cam, seed):
    X = points_inside(cam, seed, n=8)
    uv = cam.project(X)
    J = cam.jacobian_lift(uv)
    assert J.shape == (len(X), 3, 2)
    for k in range(len(X)):
        J_fd = central_difference(lambda p: cam.lift(p[None])[0], uv[k], 1e-4)
        assert rel_err(J[k], J_fd) < 1e-6
        Xs = cam.lift(uv[k][None])[0]
        assert np.abs(Xs @ J[k]).max() < 1e-9 * np.abs(J[k]).max()
    # the two Jacobians compose to the tangent projection of the sphere: dXs/dX = (I − s sᵀ)/ρ
    rho = np.linalg.norm(X, axis=1)
    s = X / rho[:, None]
    expected = (np.eye(3) - s[:, :, None] * s[:, None, :]) / rho[:, None, None]
    np.testing.assert_allclose(J @ cam.jacobian_project(X), expected, rtol=0, atol=1e-8 / rho.min())


@SETTINGS
@given(distorted_cameras(), st.integers(0, 2**32 - 1))
def test_jacobian_distortion_by_finite_differences(cam, seed):
    rng = np.random.default_rng(seed)
    m = rng.uniform(-1.0, 1.0, (6, 2))
    J = cam.jacobian_distortion(m)
    for k in range(len(m)):
        J_fd = central_difference(lambda q: cam.distort(q), m[k], 1e-6)
        assert rel_err(J[k], J_fd) < 1e-7


# ----------------------------------------------------------------------------- zero coefficients
def old_project(cam, X):
    """The distortion-free projection, in the operation order of the compiled kernel."""
    rho = np.sqrt(X[:, 0] * X[:, 0] + X[:, 1] * X[:, 1] + X[:, 2] * X[:, 2])
    den = X[:, 2] + cam.xi * rho
    mx, my = X[:, 0] / den, X[:, 1] / den
    return np.stack([cam.fx * mx + cam.skew * my + cam.cx, cam.fy * my + cam.cy], -1)


def old_lift(cam, uv):
    y = (uv[:, 1] - cam.cy) / cam.fy
    x = (uv[:, 0] - cam.cx - cam.skew * y) / cam.fx
    r2 = x * x + y * y
    gamma = (cam.xi + np.sqrt(1.0 + (1.0 - cam.xi * cam.xi) * r2)) / (1.0 + r2)
    return np.stack([gamma * x, gamma * y, gamma - cam.xi], -1)


@SETTINGS
@given(distorted_cameras(), st.integers(0, 2**32 - 1))
def test_zero_coefficients_reproduce_the_distortion_free_model(cam, seed):
    plain = UnifiedCamera(cam.fx, cam.fy, cam.cx, cam.cy, xi=cam.xi, skew=cam.skew)
    zeros = UnifiedCamera(
        cam.fx, cam.fy, cam.cx, cam.cy, xi=cam.xi, skew=cam.skew, k1=0.0, k2=0.0, p1=0.0, p2=0.0
    )
    assert not zeros.has_distortion and zeros.distortion_radius == math.inf
    assert zeros.valid_radius == plain.max_image_radius
    X = points_inside(plain, seed)
    uv = zeros.project(X)
    np.testing.assert_allclose(uv, old_project(plain, X), rtol=1e-15, atol=0)
    np.testing.assert_allclose(zeros.lift(uv), old_lift(plain, uv), rtol=1e-15, atol=1e-15)
    np.testing.assert_array_equal(zeros.jacobian_project(X), plain.jacobian_project(X))
    np.testing.assert_array_equal(zeros.jacobian_lift(uv), plain.jacobian_lift(uv))
    np.testing.assert_array_equal(zeros.normalize(uv), plain.normalize(uv))
    np.testing.assert_array_equal(zeros.to_pixels(zeros.normalize(uv)), plain.to_pixels(plain.normalize(uv)))
    # a vanishing distortion goes through the distortion branch and changes nothing measurable
    tiny = UnifiedCamera(cam.fx, cam.fy, cam.cx, cam.cy, xi=cam.xi, skew=cam.skew, k1=1e-30)
    assert tiny.has_distortion
    np.testing.assert_allclose(tiny.project(X), uv, rtol=1e-15, atol=0)
    np.testing.assert_allclose(tiny.lift(uv), zeros.lift(uv), rtol=0, atol=1e-15)


# ----------------------------------------------------------------------------- the fold
def test_radial_fold_radius_is_the_root_of_the_radial_derivative():
    # d/dr [r (1 + k1 r² + k2 r⁴)] = 1 + 3 k1 r² + 5 k2 r⁴
    for k1, k2 in [(-0.4, 0.0), (-0.3, 0.02), (0.1, -0.05), (0.0, -0.2)]:
        cam = UnifiedCamera(400.0, 400.0, 320.0, 240.0, k1=k1, k2=k2)
        roots = np.roots([5.0 * k2, 0.0, 3.0 * k1, 0.0, 1.0])
        real = roots.real[(np.abs(roots.imag) < 1e-12) & (roots.real > 0)]
        assert cam.distortion_radius == pytest.approx(real.min(), rel=1e-12)
    # barrel distortion compensated by k2, or pincushion: no fold
    assert UnifiedCamera(400.0, 400.0, 320.0, 240.0, k1=-0.25, k2=0.05).distortion_radius == math.inf
    assert UnifiedCamera(400.0, 400.0, 320.0, 240.0, k1=0.2, k2=0.1).distortion_radius == math.inf


@pytest.mark.parametrize(("k1", "k2", "p1", "p2"), [(-0.4, 0.0, 0.01, -0.02), (0.0, 0.0, 0.05, 0.03)])
def test_fold_radius_with_tangential_terms_is_where_the_jacobian_first_vanishes(k1, k2, p1, p2):
    cam = UnifiedCamera(400.0, 400.0, 320.0, 240.0, k1=k1, k2=k2, p1=p1, p2=p2)
    R = cam.distortion_radius
    assert math.isfinite(R)
    phi = np.linspace(0.0, 2.0 * math.pi, 20001)
    ring = np.stack([np.cos(phi), np.sin(phi)], -1)
    inside = np.linalg.det(cam.jacobian_distortion(R * (1.0 - 1e-5) * ring))
    outside = np.linalg.det(cam.jacobian_distortion(R * (1.0 + 1e-5) * ring))
    assert inside.min() > 0.0 > outside.min()
    # and it is positive on the whole disc
    rr = np.linspace(0.0, R * (1.0 - 1e-5), 200)[:, None, None]
    assert np.linalg.det(cam.jacobian_distortion(rr * ring[::50])).min() > 0.0


def test_points_beyond_the_fold_are_masked_not_folded_back():
    cam = UnifiedCamera(400.0, 400.0, 320.0, 240.0, k1=-0.4, width=640, height=480)
    R = cam.distortion_radius  # 1/√1.2
    m_in, m_out = np.array([[0.9 * R, 0.0]]), np.array([[1.0 / 0.9 * R, 0.0]])
    X = np.c_[np.r_[m_in, m_out], np.ones(2)]  # ξ = 0: m = (X/Z, Y/Z)
    uv, vis = cam.project_visible(X)
    assert vis[0] and not vis[1]
    assert np.isnan(uv[1]).all()
    # Without the mask the outer point would land inside the image, on the pixel of another ray:
    folded = cam.to_pixels(m_out)
    assert cam.in_image(folded)[0]
    assert cam.liftable(folded)[0]
    ray = cam.lift(folded)[0]
    assert np.degrees(np.arccos(ray @ (X[1] / np.linalg.norm(X[1])))) > 1.0
    # the border is the image of the fold circle, and the valid region ends there
    border = cam.border(samples=73)
    assert border is not None
    radius = np.hypot(border[:, 0] - 320.0, border[:, 1] - 240.0)
    np.testing.assert_allclose(radius, 400.0 * R * (1.0 - 0.4 * R * R), rtol=1e-12)


def test_pixels_outside_the_image_of_the_fold_are_not_liftable():
    cam = UnifiedCamera(400.0, 400.0, 320.0, 240.0, k1=-0.4)
    R = cam.distortion_radius
    r_img = 400.0 * R * (1.0 - 0.4 * R * R)  # pixel radius of the fold circle
    a = np.linspace(0.0, 2.0 * math.pi, 16, endpoint=False)
    ring = np.stack([np.cos(a), np.sin(a)], -1)
    for scale, expected in ((0.99, True), (1.01, False), (3.0, False)):
        uv = np.array([320.0, 240.0]) + scale * r_img * ring
        _, Xs, ok = cam.lift_measured(uv)
        assert (ok == expected).all(), scale
        if not expected:
            assert np.isnan(Xs).all()
            assert np.isnan(cam.jacobian_lift(uv)).all()
    # non-finite pixels: not liftable, no warning
    _, Xs, ok = cam.lift_measured(np.array([[np.nan, 1.0], [np.inf, 0.0]]))
    assert not ok.any() and np.isnan(Xs).all()


def test_border_of_a_distorted_fisheye_is_the_image_of_its_fold():
    cam = UnifiedCamera(300.0, 310.0, 320.0, 240.0, xi=1.6, skew=0.5, k1=-0.1, k2=0.01, p1=1e-3, p2=2e-3)
    assert cam.distortion_radius > cam.max_image_radius  # the fisheye's circle limits the region
    n = 37
    border = cam.border(samples=n)
    assert border is not None
    # rays just inside the fold z_s = −1/ξ, at the border's angles
    a = np.linspace(0.0, 2.0 * math.pi, n)
    z = -1.0 / cam.xi + 1e-12
    X = np.stack([math.sqrt(1.0 - z * z) * np.cos(a), math.sqrt(1.0 - z * z) * np.sin(a), np.full(n, z)], -1)
    uv = cam.project(X)
    assert np.isfinite(uv).all()
    np.testing.assert_allclose(uv, border, rtol=0, atol=1e-3)
    np.testing.assert_allclose(uv, opencv_pixels(cam, X), rtol=0, atol=1e-8)


# ----------------------------------------------------------------------------- validation
@pytest.mark.parametrize("name", ["k1", "k2", "p1", "p2"])
@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf, "0.1"])
def test_bad_distortion_coefficients_raise_naming_them(name, value):
    with pytest.raises(ValueError, match=rf"\b{name}\b"):
        UnifiedCamera(400.0, 400.0, 320.0, 240.0, **{name: value})


def test_distortion_properties():
    cam = UnifiedCamera(400.0, 400.0, 320.0, 240.0, k1=-0.1, k2=0.02, p1=1e-3, p2=-2e-3)
    assert cam.distortion == (-0.1, 0.02, 1e-3, -2e-3)
    assert cam.has_distortion
    plain = UnifiedCamera(400.0, 400.0, 320.0, 240.0)
    assert plain.distortion == (0.0, 0.0, 0.0, 0.0) and not plain.has_distortion
    assert plain.border() is None  # unbounded without distortion or a fisheye circle


# ----------------------------------------------------------------------------- the distortion module
def written_out(m, k1, k2, p1, p2):
    """The polynomial of the module's docstring, in NumPy."""
    x, y = m[..., 0], m[..., 1]
    r2 = x * x + y * y
    radial = 1.0 + k1 * r2 + k2 * r2 * r2
    return np.stack(
        [
            x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
            y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y,
        ],
        -1,
    )


@pytest.mark.parametrize("shape", [(2,), (0, 2), (7, 2), (3, 4, 2)])
def test_distort_points_is_the_written_out_polynomial_for_any_batch_shape(shape):
    D = (-0.21, 0.034, 2e-3, -1.5e-3)
    m = np.random.default_rng(5).uniform(-0.8, 0.8, shape)
    md = distort_points(m, D)
    assert md.shape == shape
    np.testing.assert_allclose(md, written_out(m, *D), rtol=1e-14, atol=1e-16)
    assert distortion_jacobian(m, D).shape == shape[:-1] + (2, 2)
    np.testing.assert_allclose(undistort_points(md, D, fold_radius(D)), m, rtol=0, atol=1e-12)


def radial_fold(k1, k2):
    """The first positive root of 1 + 3 k1 r² + 5 k2 r⁴ (the radial derivative of r·f(r²)), by hand."""
    if k2 == 0.0:
        return 1.0 / math.sqrt(-3.0 * k1) if k1 < 0.0 else math.inf
    disc = 9.0 * k1 * k1 - 20.0 * k2
    if disc < 0.0:
        return math.inf
    squares = [(-3.0 * k1 + sgn * math.sqrt(disc)) / (10.0 * k2) for sgn in (-1.0, 1.0)]
    positive = [q for q in squares if q > 0.0]
    return math.sqrt(min(positive)) if positive else math.inf


@pytest.mark.parametrize(
    ("k1", "k2"),
    [
        *[(-(10.0**e), 0.0) for e in range(-6, 4)],  # barrel, from negligible to extreme
        *[(0.0, -(10.0**e)) for e in range(-8, 3, 2)],
        (28.4, -2.39),  # strong pincushion turned back by k2
        (0.3, -1e-3),
        (-0.3, 0.02),
    ],
)
def test_fold_radius_of_radial_distortion_at_every_scale(k1, k2):
    expected = radial_fold(k1, k2)
    assert math.isfinite(expected)
    assert fold_radius((k1, k2, 0.0, 0.0)) == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize(
    "D",
    [
        (0.0, 0.0, 0.0, 0.0),
        (0.2, 0.1, 0.0, 0.0),
        (-1.065e-4, 1.277e-8, 0.0, 0.0),  # weak barrel compensated by k2: the fold never comes
        (-0.25, 0.05, 0.0, 0.0),
    ],
)
def test_fold_radius_is_infinite_when_the_jacobian_never_vanishes(D):
    assert radial_fold(D[0], D[1]) == math.inf
    assert fold_radius(D) == math.inf


def test_a_fold_beyond_every_finite_ray_counts_as_none():
    """A negligible tangential term folds at r ≈ 1/p2 ≈ 1e251, past any ray a camera images
    (r² overflows there): no fold, as for the exact zero."""
    assert fold_radius((0.0, 0.0, 0.0, 3.6e-252)) == math.inf


@pytest.mark.parametrize(
    "D",
    [
        (-40.0, 0.0, 0.5, -0.3),
        (0.0, 0.0, 2e-5, 0.0),
        (-1e-4, 0.0, 2e-5, 1e-5),
        (0.05, -1e-4, 1e-3, 4e-3),
        (-2e-4, 1e-8, 1e-5, 1e-5),
    ],
)
def test_fold_radius_at_extreme_scales_is_where_the_jacobian_first_vanishes(D):
    R = fold_radius(D)
    assert math.isfinite(R)
    phi = np.linspace(0.0, 2.0 * math.pi, 20001)
    ring = np.stack([np.cos(phi), np.sin(phi)], -1)
    inside = np.linalg.det(distortion_jacobian(R * (1.0 - 1e-6) * ring, D))
    outside = np.linalg.det(distortion_jacobian(R * (1.0 + 1e-6) * ring, D))
    assert inside.min() > 0.0 > outside.min()
    rr = np.linspace(0.0, R * (1.0 - 1e-6), 400)[:, None, None]
    assert np.linalg.det(distortion_jacobian(rr * ring[::50], D)).min() > 0.0


@pytest.mark.parametrize("p2", [0.00390625, 0.0078125])
def test_fold_radius_when_some_directions_never_fold(p2: float) -> None:
    """k2 a hair below zero with a tangential term: some directions near the shortest fold have
    no fold at all (radius inf). The refinement stays finite (no inf − inf in the minimiser) and
    the radius is the smallest over a dense set of directions, to the sampling's resolution."""
    import warnings

    from omniservo.cameras.distortion import _fold_along

    D = (0.208984375, -2.220446049250313e-16, 0.0, p2)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        r = fold_radius(D)
    coarse = _fold_along(*D, np.linspace(0.0, 2.0 * math.pi, 360, endpoint=False))
    dense = _fold_along(*D, np.linspace(0.0, 2.0 * math.pi, 20_000, endpoint=False))
    assert np.isfinite(r) and 0.0 < r <= coarse.min()
    # the fold is a narrow notch between directions that never fold: within 1 % of a dense scan
    assert r == pytest.approx(dense.min(), rel=1e-2)
