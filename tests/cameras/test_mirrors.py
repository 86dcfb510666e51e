"""``UnifiedCamera.from_mirror`` against an independent physical ray trace.

The mirrors of Benhimane–Malis Table I, written in the mirror frame with the inner focus (the
single viewpoint) at the origin and the real camera looking up +Z:

- parabola  ``sqrt(X² + Y² + Z²) = Z + 2p``, seen by an orthographic camera along +Z
  (magnification f px/m);
- hyperbola ``(Z + d/2)²/a² − (X² + Y²)/b² = 1``, a = (√(d²+4p²) − 2p)/2, b = √(p(√(d²+4p²) − 2p)),
  the branch around the origin, seen by a pinhole (focal f px) at the second focus (0, 0, −d);
- ellipse   ``(Z + d/2)²/a² + (X² + Y²)/b² = 1``, a = (√(d²+4p²) + 2p)/2, b = √(p(√(d²+4p²) + 2p)),
  seen by a pinhole at (0, 0, −d). Its light passes through the origin before reflecting,
  so the mirror point lies on the ray from the origin through −P.

The real camera's intrinsics are eq. (4) without η: ``[[f, f s, cx], [0, f r, cy]]``. For each
world point P the trace finds the mirror point M by solving the quadric, checks the law of
reflection at M (incoming ray, normal from the quadric's gradient, outgoing ray to the camera's
centre) and projects M into the real camera. ``from_mirror``'s docstring claims: with
``P_model = Rx(π) P`` the model's pixels equal the real pixels with v reversed about cy.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from omniservo.cameras.mirrors import unified_from_mirror
from omniservo.cameras.unified import UnifiedCamera

SETTINGS = settings(max_examples=30, deadline=None)
KINDS = ("parabolic", "hyperbolic", "elliptic")

RX_PI = np.diag([1.0, -1.0, -1.0])  # rotation by π about x
RY_PI = np.diag([-1.0, 1.0, -1.0])  # rotation by π about y


# ----------------------------------------------------------------------------- the mirrors
def semi_axes(kind, p, d):
    """(a, b) of Table I."""
    R = math.sqrt(d * d + 4.0 * p * p)
    sgn = -1.0 if kind == "hyperbolic" else 1.0
    return 0.5 * (R + sgn * 2.0 * p), math.sqrt(p * (R + sgn * 2.0 * p))


def surface(kind, p, d, M):
    """Implicit function F(M) (zero on the mirror) and its gradient."""
    X, Y, Z = M
    if kind == "parabolic":
        rho = math.sqrt(X * X + Y * Y + Z * Z)
        return rho - Z - 2.0 * p, np.array([X / rho, Y / rho, Z / rho - 1.0])
    a, b = semi_axes(kind, p, d)
    s = -1.0 if kind == "hyperbolic" else 1.0
    F = (Z + d / 2) ** 2 / a**2 + s * (X * X + Y * Y) / b**2 - 1.0
    return F, np.array([2 * s * X / b**2, 2 * s * Y / b**2, 2 * (Z + d / 2) / a**2])


def mirror_point(kind, p, d, P):
    """The mirror point M that reflects the light of world point P into the real camera.

    None when the line of sight misses the mirror.
    """
    u = P / np.linalg.norm(P)
    if kind == "parabolic":
        if u[2] >= 1.0:
            return None
        return 2.0 * p / (1.0 - u[2]) * u  # ρ = Z + 2p with M = t u, t > 0
    # Light travels towards the focus O: it meets a hyperbolic mirror on the way (M = t u);
    # it crosses O and then meets an elliptic mirror (M = −t u), t > 0 in both cases.
    w = u if kind == "hyperbolic" else -u
    a, b = semi_axes(kind, p, d)
    s = -1.0 if kind == "hyperbolic" else 1.0
    A = w[2] ** 2 / a**2 + s * (w[0] ** 2 + w[1] ** 2) / b**2
    B = w[2] * d / a**2
    C = d * d / (4 * a * a) - 1.0
    disc = B * B - 4 * A * C
    if disc < 0:
        return None
    q = -0.5 * (B + math.copysign(math.sqrt(disc), B))
    roots = [C / q] + ([q / A] if A != 0.0 else [])
    ok = [t for t in roots if t > 0 and (kind == "elliptic" or t * w[2] + d / 2 > 0)]  # the branch around O
    if not ok:
        return None
    t = min(ok)
    for _ in range(2):  # Newton polish on F(t w) = 0
        F, g = surface(kind, p, d, t * w)
        t -= F / (g @ w)
    return t * w


def camera_centre(kind, d):
    return None if kind == "parabolic" else np.array([0.0, 0.0, -d])


def reflection_residual(kind, p, d, P, M):
    """‖reflected incoming ray − ray from M to the camera‖ (0 when the law of reflection holds)."""
    d_in = -P / np.linalg.norm(P)  # the light travels from P towards (and, for the ellipse, through) O
    _, g = surface(kind, p, d, M)
    n = g / np.linalg.norm(g)
    d_ref = d_in - 2.0 * (d_in @ n) * n
    C = camera_centre(kind, d)
    d_out = np.array([0.0, 0.0, -1.0]) if C is None else (C - M) / np.linalg.norm(C - M)
    return np.linalg.norm(d_ref - d_out)


def real_pixels(kind, d, M, f, cx, cy, aspect=1.0, s=0.0):
    """Pixels of mirror point M in the real camera (orthographic or pinhole at (0, 0, −d))."""
    if kind == "parabolic":
        x, y = M[0], M[1]
    else:
        depth = M[2] + d
        assert depth > 0, "the mirror point is behind the real camera"
        x, y = M[0] / depth, M[1] / depth
    return np.array([f * x + f * s * y + cx, f * aspect * y + cy])


# ----------------------------------------------------------------------------- strategies
@st.composite
def rigs(draw, kind):
    p = draw(st.floats(0.005, 0.1))
    d = draw(st.floats(0.01, 1.0))
    f = draw(st.floats(100.0, 2000.0))
    cx = draw(st.floats(0.0, 1000.0))
    cy = draw(st.floats(0.0, 1000.0))
    aspect = draw(st.floats(0.8, 1.25))
    return {"p": p, "d": d, "f": f, "cx": cx, "cy": cy, "aspect": aspect}


def physical_z_max(kind, p, d):
    """Largest u_z (mirror frame, direction of P from O) whose light reaches the real camera."""
    if kind == "parabolic":
        return 1.0
    a, _ = semi_axes(kind, p, d)
    R = math.sqrt(d * d + 4 * p * p)
    # hyperbola: inside the asymptotic cone the ray from O never meets the branch (cos = 2a/d);
    # ellipse: M must be in front of the camera, M_z + d > 0 ⇔ u_z < d/√(d² + 4p²).
    return 2.0 * a / d if kind == "hyperbolic" else d / R


def world_points(rig, kind, seed, n=16, margin=0.02):
    rng = np.random.default_rng(seed)
    z_max = physical_z_max(kind, rig["p"], rig["d"]) - margin
    z = rng.uniform(-1.0, z_max, n)
    phi = rng.uniform(0.0, 2 * math.pi, n)
    r = np.sqrt(1.0 - z * z)
    U = np.stack([r * np.cos(phi), r * np.sin(phi), z], -1)
    # beyond the mirror (the light meets the mirror between P and O): 1.25 … 1000 × |OM|
    reach = np.array([np.linalg.norm(mirror_point(kind, rig["p"], rig["d"], u)) for u in U])
    return U * (reach * 10.0 ** rng.uniform(0.1, 3.0, n))[:, None]


def trace_all(rig, kind, P, s=0.0):
    p, d = rig["p"], rig["d"]
    out = []
    for Pk in P:
        M = mirror_point(kind, p, d, Pk)
        assert M is not None
        F, g = surface(kind, p, d, M)
        assert abs(F) < 1e-12 * (1 + np.linalg.norm(g) * np.linalg.norm(M))
        assert reflection_residual(kind, p, d, Pk, M) < 1e-9
        if kind != "elliptic":
            assert np.linalg.norm(M) < np.linalg.norm(Pk)  # M lies between P and O
        out.append(real_pixels(kind, d, M, rig["f"], rig["cx"], rig["cy"], rig["aspect"], s))
    return np.array(out)


def assert_pixels_close(uv_model, uv_expected, rig):
    # ~1e-9 px, relaxed only by round-off proportional to the distance from the centre
    c = np.array([rig["cx"], rig["cy"]])
    tol = 1e-9 + 1e-13 * np.abs(uv_expected - c).max(axis=-1, keepdims=True)
    err = np.abs(uv_model - uv_expected)
    assert np.all(err <= tol), f"max error {err.max():.3e} px"


def _d(kind, d):
    """``d`` for a hyperbolic or elliptic mirror; a parabola takes none."""
    return None if kind == "parabolic" else d


def model(kind, rig, **kw):
    return UnifiedCamera.from_mirror(
        kind, rig["p"], rig["f"], rig["cx"], rig["cy"], d=_d(kind, rig["d"]), aspect=rig["aspect"], **kw
    )


def v_reversed(uv, cy):
    return np.stack([uv[:, 0], 2.0 * cy - uv[:, 1]], -1)


# ----------------------------------------------------------------------------- the trace itself
@pytest.mark.parametrize("kind", KINDS)
def test_quadrics_have_their_foci_at_origin_and_minus_d(kind):
    """Sanity of the transcription of Table I (independent of the library)."""
    p, d = 0.03, 0.2
    if kind == "parabolic":
        # ρ = Z + 2p: vertex at Z = −p, focal length p, semi-latus rectum 2p (at Z = 0, ρ = 2p)
        assert surface(kind, p, d, np.array([0.0, 0.0, -p]))[0] == pytest.approx(0.0, abs=1e-15)
        assert surface(kind, p, d, np.array([2 * p, 0.0, 0.0]))[0] == pytest.approx(0.0, abs=1e-15)
        return
    a, b = semi_axes(kind, p, d)
    focal_half = math.sqrt(a * a + b * b) if kind == "hyperbolic" else math.sqrt(a * a - b * b)
    assert focal_half == pytest.approx(d / 2, rel=1e-14)  # centre −d/2: foci 0 and −d
    assert b * b / a == pytest.approx(2 * p, rel=1e-14)  # semi-latus rectum 2p


@pytest.mark.parametrize("kind", KINDS)
@SETTINGS
@given(data=st.data())
def test_ray_trace_obeys_the_law_of_reflection(kind, data):
    rig = data.draw(rigs(kind))
    P = world_points(rig, kind, data.draw(st.integers(0, 2**32 - 1)))
    for Pk in P:
        M = mirror_point(kind, rig["p"], rig["d"], Pk)
        assert M is not None
        assert reflection_residual(kind, rig["p"], rig["d"], Pk, M) < 1e-9
        # the check is not vacuous: light arriving 1e-3 rad off that line breaks it
        tilt = np.cross(Pk, [0.3, -0.5, 0.8])
        P_off = Pk + 1e-3 * np.linalg.norm(Pk) * tilt / np.linalg.norm(tilt)
        assert reflection_residual(kind, rig["p"], rig["d"], P_off, M) > 1e-4


# ----------------------------------------------------------------------------- from_mirror
@pytest.mark.parametrize("kind", KINDS)
def test_from_mirror_intrinsics_follow_table_one(kind):
    p, d, f, r = 0.02, 0.15, 900.0, 1.1
    R = math.sqrt(d * d + 4 * p * p)
    xi, eta = {"parabolic": (1.0, -2 * p), "hyperbolic": (d / R, -2 * p / R), "elliptic": (d / R, 2 * p / R)}[
        kind
    ]
    cam = UnifiedCamera.from_mirror(kind, p, f, 320.0, 240.0, d=_d(kind, d), aspect=r)
    assert cam.xi == pytest.approx(xi, rel=1e-15)
    assert cam.fx == pytest.approx(f * abs(eta), rel=1e-15)
    assert cam.fy == pytest.approx(f * abs(eta) * r, rel=1e-15)
    assert (cam.cx, cam.cy, cam.skew) == (320.0, 240.0, 0.0)


def _model_vs_trace(kind, data, frame):
    rig = data.draw(rigs(kind))
    P = world_points(rig, kind, data.draw(st.integers(0, 2**32 - 1)))
    expected = v_reversed(trace_all(rig, kind, P), rig["cy"])
    cam = model(kind, rig)
    P_model = P @ frame.T
    assert cam.visible(P_model).all()
    assert_pixels_close(cam.project(P_model), expected, rig)


FRAMES = {"parabolic": RX_PI, "hyperbolic": RX_PI, "elliptic": RY_PI}


@pytest.mark.parametrize("kind", KINDS)
@SETTINGS
@given(data=st.data())
def test_from_mirror_matches_ray_trace_in_the_documented_frame(kind, data):
    _model_vs_trace(kind, data, FRAMES[kind])


@SETTINGS
@given(data=st.data())
def test_from_mirror_elliptic_about_x_reverses_u(data):
    """Equivalently, with Rx(π) (the other two mirrors' frame) the ellipse's image is reversed in u."""
    kind = "elliptic"
    rig = data.draw(rigs(kind))
    P = world_points(rig, kind, data.draw(st.integers(0, 2**32 - 1)))
    uv = trace_all(rig, kind, P)
    expected = np.stack([2.0 * rig["cx"] - uv[:, 0], uv[:, 1]], -1)
    cam = model(kind, rig)
    assert_pixels_close(cam.project(P @ RX_PI.T), expected, rig)


@pytest.mark.parametrize("kind", KINDS)
@settings(max_examples=5, deadline=None)
@given(data=st.data())
def test_from_mirror_skew_matches_ray_trace(kind, data):
    rig = data.draw(rigs(kind))
    s = data.draw(st.floats(0.01, 0.2) | st.floats(-0.2, -0.01))
    P = world_points(rig, kind, data.draw(st.integers(0, 2**32 - 1)))
    expected = v_reversed(trace_all(rig, kind, P, s=s), rig["cy"])
    cam = model(kind, rig, skew=s)
    assert_pixels_close(cam.project(P @ FRAMES[kind].T), expected, rig)


@pytest.mark.parametrize("kind", KINDS)
@SETTINGS
@given(data=st.data())
def test_mirror_model_with_negated_skew_matches_ray_trace(kind, data):
    """Pins the skew discrepancy down to its sign: with skew = −f|η|s everything agrees."""
    rig = data.draw(rigs(kind))
    s = data.draw(st.floats(-0.2, 0.2))
    P = world_points(rig, kind, data.draw(st.integers(0, 2**32 - 1)))
    expected = v_reversed(trace_all(rig, kind, P, s=s), rig["cy"])
    ref = model(kind, rig)
    cam = UnifiedCamera(ref.fx, ref.fy, ref.cx, ref.cy, xi=ref.xi, skew=-ref.fx * s)
    assert_pixels_close(cam.project(P @ FRAMES[kind].T), expected, rig)


# ----------------------------------------------------------------------------- visibility
def _visibility_vs_physics(kind, data):
    rig = data.draw(rigs(kind))
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    z = rng.uniform(-1.0, 1.0, 256)
    phi = rng.uniform(0.0, 2 * math.pi, 256)
    r = np.sqrt(1.0 - z * z)
    P = np.stack([r * np.cos(phi), r * np.sin(phi), z], -1) * 100.0
    z_max = physical_z_max(kind, rig["p"], rig["d"])
    clear = np.abs(z - z_max) > 1e-9
    physical = np.array([mirror_point(kind, rig["p"], rig["d"], Pk) is not None for Pk in P])
    if kind == "elliptic":  # the mirror point must also be in front of the real camera
        physical &= z < z_max
    cam = UnifiedCamera.from_mirror(kind, rig["p"], rig["f"], rig["cx"], rig["cy"], d=_d(kind, rig["d"]))
    vis = cam.visible(P @ FRAMES[kind].T)
    np.testing.assert_array_equal(vis[clear], physical[clear])


@pytest.mark.parametrize("kind", ["parabolic", "elliptic"])
@SETTINGS
@given(data=st.data())
def test_from_mirror_visibility_is_the_physically_imaged_region(kind, data):
    _visibility_vs_physics(kind, data)


@settings(max_examples=5, deadline=None)
@given(data=st.data())
def test_from_mirror_hyperbolic_visibility_is_the_physically_imaged_region(data):
    _visibility_vs_physics("hyperbolic", data)


# ----------------------------------------------------------------------------- errors
@pytest.mark.parametrize(
    ("args", "kwargs", "name"),
    [
        (("parabolic", 0.0, 500.0, 320.0, 240.0), {}, "p"),
        (("parabolic", -0.01, 500.0, 320.0, 240.0), {}, "p"),
        (("parabolic", math.nan, 500.0, 320.0, 240.0), {}, "p"),
        (("hyperbolic", 0.02, 500.0, 320.0, 240.0), {}, "d"),
        (("elliptic", 0.02, 500.0, 320.0, 240.0), {"d": 0.0}, "d"),
        (("hyperbolic", 0.02, 500.0, 320.0, 240.0), {"d": math.inf}, "d"),
        (("spherical", 0.02, 500.0, 320.0, 240.0), {"d": 0.1}, "mirror"),
    ],
)
def test_from_mirror_rejects_bad_parameters(args, kwargs, name):
    with pytest.raises(ValueError, match=rf"\b{name}\b"):
        UnifiedCamera.from_mirror(*args, **kwargs)


# ----------------------------------------------------------------------------- the conversion itself
@pytest.mark.parametrize("kind", KINDS)
def test_unified_from_mirror_is_table_one_and_eq_four(kind):
    p, d, f, r, s = 0.02, 0.15, 900.0, 1.1, 0.05
    R = math.sqrt(d * d + 4 * p * p)
    xi, eta = {"parabolic": (1.0, 2 * p), "hyperbolic": (d / R, 2 * p / R), "elliptic": (d / R, 2 * p / R)}[
        kind
    ]
    mm = unified_from_mirror(kind, p, f, d=_d(kind, d), aspect=r, skew=s)
    assert mm.xi == pytest.approx(xi, rel=1e-15)
    assert (mm.fx, mm.fy, mm.skew) == pytest.approx((f * eta, f * eta * r, -f * eta * s), rel=1e-15)
    if kind == "hyperbolic":  # the lines of sight that meet the sheet: within arccos(−2a/d) of the axis
        a = (R - 2 * p) / 2
        assert mm.max_angle_deg == pytest.approx(math.degrees(math.acos(-2 * a / d)), rel=1e-14)
    else:
        assert mm.max_angle_deg is None
    cam = UnifiedCamera.from_mirror(kind, p, f, 320.0, 240.0, d=_d(kind, d), aspect=r, skew=s)
    assert (cam.fx, cam.fy, cam.skew, cam.xi, cam.max_angle_deg) == tuple(mm)


@pytest.mark.parametrize("given", [None, 20.0, 179.0])
def test_from_mirror_keeps_the_narrower_of_the_mirror_cone_and_the_given_one(given):
    cone = unified_from_mirror("hyperbolic", 0.02, 900.0, d=0.15).max_angle_deg
    assert cone is not None and 90.0 < cone < 179.0
    cam = UnifiedCamera.from_mirror("hyperbolic", 0.02, 900.0, 320.0, 240.0, d=0.15, max_angle_deg=given)
    assert cam.max_angle_deg == (cone if given is None else min(given, cone))
    para = UnifiedCamera.from_mirror("parabolic", 0.02, 900.0, 320.0, 240.0, max_angle_deg=given)
    assert para.max_angle_deg == given
