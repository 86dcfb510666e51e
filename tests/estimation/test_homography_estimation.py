"""Homography estimation from rays on the sphere: exactness, noise, RANSAC, degeneracies, batching.

Scenes are built from the definitions (DESIGN §4): a plane ``n*ᵀX* = 1`` seen from the reference
camera, points on it in directions up to 80° from its normal (so the rays of a scene span a
hemisphere in any orientation, often with z < 0), a current camera ``X = R X* + t``, and the
true ``H = R + t n*ᵀ``.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from omniservo.estimation import (
    Status,
    estimate_homography,
    normalize_homography,
    ransac_homography,
    ransac_homography_batch,
)
from omniservo.geometry import exp_so3, tangent_basis

FAST = settings(max_examples=40, deadline=None)
seeds = st.integers(0, 2**32 - 1)


# ----------------------------------------------------------------------------- scenes
def unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def random_unit(rng: np.random.Generator, n: int | tuple[int, ...] | None = None) -> np.ndarray:
    return unit(rng.standard_normal(3 if n is None else np.atleast_1d(n).tolist() + [3]))


def random_rotation(rng: np.random.Generator, max_angle: float) -> np.ndarray:
    return exp_so3(random_unit(rng) * rng.uniform(0.0, max_angle))


def cap_directions(rng: np.random.Generator, axis: np.ndarray, n: int, max_angle: float) -> np.ndarray:
    """``n`` directions uniform (in area) within ``max_angle`` of the unit ``axis``."""
    ct = rng.uniform(np.cos(max_angle), 1.0, n)
    ph = rng.uniform(0.0, 2.0 * np.pi, n)
    e1 = unit(np.cross(axis, random_unit(rng)))
    e2 = np.cross(axis, e1)
    st_ = np.sqrt(1.0 - ct**2)
    return ct[:, None] * axis + st_[:, None] * (np.cos(ph)[:, None] * e1 + np.sin(ph)[:, None] * e2)


def cross_product_system(x: np.ndarray, xr: np.ndarray) -> np.ndarray:
    """The 3N × 9 system ``[xᵢ]× (I ⊗ xr_iᵀ) vec(H) = 0`` (independent of the module's rows)."""
    rows = []
    for a, b in zip(x, xr, strict=True):
        S = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
        rows.append(S @ np.kron(np.eye(3), b[None, :]))
    return np.concatenate(rows)


def well_conditioned(x: np.ndarray, xr: np.ndarray, tol: float = 1e-3) -> bool:
    s = np.linalg.svd(cross_product_system(x, xr), compute_uv=False)
    return s[7] > tol * s[0]


def plane_scene(
    rng: np.random.Generator,
    n: int,
    max_rotation: float = np.radians(150.0),
    cross: bool = False,
    normal: np.ndarray | None = None,
    directions: np.ndarray | None = None,
    require_conditioned: bool = True,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Current rays ``(n, 3)``, reference rays ``(n, 3)`` and the true ``H`` of a random plane.

    ``cross`` puts the current camera on the other side of the plane (det H < 0).
    """
    for _ in range(200):
        m = random_unit(rng) if normal is None else unit(np.asarray(normal, dtype=float))
        d = rng.uniform(0.3, 5.0)
        nstar = m / d
        u = cap_directions(rng, m, n, np.radians(80.0)) if directions is None else unit(directions)
        Xr = u / (u @ nstar)[:, None]
        R = random_rotation(rng, max_rotation)
        # current centre C (reference frame): same side as the reference centre, or across
        while True:
            C = rng.uniform(-2.0, 2.0, 3) * d
            side = (m @ C) / d  # plane at 1
            if (not cross and side < 0.8) or (cross and side > 1.2):
                break
        t = -R @ C
        X = Xr @ R.T + t
        x, xr = unit(X), u
        if not require_conditioned or well_conditioned(x, xr):
            return x, xr, R + np.outer(t, nstar)
    raise AssertionError("could not draw a well-conditioned scene")


def angular_noise(rng: np.random.Generator, x: np.ndarray, sigma: float) -> np.ndarray:
    """Rays moved by a tangent Gaussian of std ``sigma`` (rad) per tangent axis."""
    a = unit(np.cross(x, rng.standard_normal(x.shape)))
    b = np.cross(x, a)
    k = rng.standard_normal(x.shape[:-1] + (2,)) * sigma
    return unit(x + k[..., :1] * a + k[..., 1:] * b)


def max_abs(A: np.ndarray, B: np.ndarray) -> float:
    return float(np.max(np.abs(A - B)))


# ----------------------------------------------------------------------------- normalisation
@FAST
@given(seeds, st.floats(0.0, np.pi), st.floats(0.0, 10.0), st.floats(0.05, 10.0))
def test_middle_singular_value_of_plane_homography_is_one(
    seed: int, angle: float, tn: float, nn: float
) -> None:
    rng = np.random.default_rng(seed)
    R = exp_so3(random_unit(rng) * angle)
    H = R + np.outer(random_unit(rng) * tn, random_unit(rng) * nn)  # any t, n*: either side
    s = np.linalg.svd(H, compute_uv=False)
    assert abs(s[1] - 1.0) <= 1e-12 * (1.0 + s[0])
    assert s[0] >= 1.0 - 1e-12 >= s[2] - 2e-12


@FAST
@given(seeds, st.integers(4, 20), st.floats(1e-3, 1e3), st.booleans(), st.booleans())
def test_normalize_recovers_scale_and_sign(
    seed: int, n: int, scale: float, negative: bool, cross: bool
) -> None:
    rng = np.random.default_rng(seed)
    x, xr, H = plane_scene(rng, n, cross=cross)
    c = -scale if negative else scale
    np.testing.assert_allclose(normalize_homography(c * H, x, xr), H, rtol=0, atol=1e-12 * np.abs(H).max())
    # without points the determinant decides the sign
    Hd = normalize_homography(c * H)
    assert np.linalg.det(Hd) > 0
    np.testing.assert_allclose(Hd, H if not cross else -H, rtol=0, atol=1e-12 * np.abs(H).max())
    # batch form
    Hb = normalize_homography(np.stack([c * H, -c * H]), np.stack([x, x]), xr)
    np.testing.assert_allclose(Hb, np.stack([H, H]), rtol=0, atol=1e-12 * np.abs(H).max())


def test_normalize_degenerate_matrices_stay_finite() -> None:
    Z = normalize_homography(np.zeros((3, 3)))
    assert np.array_equal(Z, np.zeros((3, 3)))
    r1 = normalize_homography(np.outer([1.0, 2.0, 3.0], [0.0, 1.0, 0.0]))
    assert np.isfinite(r1).all()
    assert np.linalg.svd(r1, compute_uv=False)[0] == pytest.approx(1.0)


# ----------------------------------------------------------------------------- noise-free exactness
@FAST
@given(seeds, st.integers(4, 50), st.floats(0.0, np.radians(150.0)), st.booleans())
def test_noise_free_estimate_is_exact(seed: int, n: int, max_rotation: float, refine: bool) -> None:
    rng = np.random.default_rng(seed)
    x, xr, H = plane_scene(rng, n, max_rotation=max_rotation)
    est = estimate_homography(x[None], xr[None], refine=refine)
    assert est.status[0] == Status.OK, est.message(0)
    assert max_abs(est.H[0], H) <= 1e-9
    assert np.linalg.det(est.H[0]) > 0
    assert est.residual[0] <= 1e-9
    assert 0.0 <= est.condition[0] <= 1e-6
    assert est.n_used[0] == n


@pytest.mark.parametrize("normal", [[0, 0, -1], [1, 0, 0], [0, -1, 0], [1, 1, -1], [0, 0, 1]])
def test_rays_all_around_the_sphere(normal: list[float]) -> None:
    """Planes behind, beside and in front of the camera; rays far from the optical axis."""
    rng = np.random.default_rng(7)
    x, xr, H = plane_scene(rng, 30, normal=np.array(normal, dtype=float))
    m = unit(np.array(normal, dtype=float))
    assert np.degrees(np.arccos(np.clip(xr @ m, -1, 1))).max() > 60.0  # large angles to the normal
    assert np.degrees(np.arccos(np.clip(xr @ xr.T, -1, 1))).max() > 120.0  # a wide field of rays
    if m[2] < -0.9:
        assert (xr[:, 2] < 0).all()  # everything behind the z = 0 plane
    est = estimate_homography(x, xr)  # unbatched call
    assert est.status == Status.OK
    assert max_abs(est.H, H) <= 1e-9
    assert est.message() == "The homography was estimated."


def test_reference_rays_broadcast() -> None:
    rng = np.random.default_rng(3)
    x0, xr, H0 = plane_scene(rng, 8)
    # a second current view of the same reference rays: rotate the first (H ↦ Q H)
    Q = random_rotation(rng, 1.0)
    x = np.stack([x0, x0 @ Q.T])
    a = estimate_homography(x, xr)
    b = estimate_homography(x, np.stack([xr, xr]))
    assert np.array_equal(a.H, b.H)
    assert max_abs(a.H[1], Q @ H0) <= 1e-9


def test_four_on_a_circle_plus_two_is_not_degenerate() -> None:
    """Four collinear points are fine when two more points are off the line."""
    rng = np.random.default_rng(11)
    m = unit(np.array([0.2, -0.3, 1.0]))
    p, q = cap_directions(rng, m, 2, np.radians(50.0))
    line = unit(np.outer(np.linspace(0.0, 1.0, 4), p) + np.outer(np.linspace(1.0, 0.0, 4), q))
    others = cap_directions(rng, m, 2, np.radians(70.0))
    x, xr, H = plane_scene(rng, 6, normal=m, directions=np.concatenate([line, others]))
    est = estimate_homography(x, xr)
    assert est.status == Status.OK
    assert max_abs(est.H, H) <= 1e-9


# ----------------------------------------------------------------------------- noise and refinement
def test_residual_matches_noise_and_refinement_helps() -> None:
    rng = np.random.default_rng(2024)
    n, trials, sigma = 40, 200, 1e-3
    scenes = [plane_scene(rng, n) for _ in range(trials)]
    x = np.stack([angular_noise(rng, s[0], sigma) for s in scenes])
    xr = np.stack([s[1] for s in scenes])
    H = np.stack([s[2] for s in scenes])
    ref = estimate_homography(x, xr)
    dlt = estimate_homography(x, xr, refine=False)
    assert (ref.status == Status.OK).all() and (dlt.status == Status.OK).all()
    # E Σθ² = (2N − 8)σ² for the ML fit of 8 parameters to 2N tangent components
    ratio = np.mean(ref.residual**2 * n / (2 * n - 8)) / sigma**2
    assert 0.9 < ratio < 1.1, ratio
    assert (ref.residual <= dlt.residual * (1 + 1e-6)).all()
    assert ref.residual.mean() < dlt.residual.mean() * (1 - 1e-3)
    assert np.median(np.abs(ref.H - H).max(axis=(1, 2))) < 20 * sigma
    assert (ref.condition < 0.1).all()


@FAST
@given(seeds, st.integers(5, 30), st.floats(1e-5, 1e-2))
def test_refinement_never_increases_the_residual(seed: int, n: int, sigma: float) -> None:
    rng = np.random.default_rng(seed)
    x, xr, _ = plane_scene(rng, n)
    xn = angular_noise(rng, x, sigma)
    r = estimate_homography(xn, xr)
    d = estimate_homography(xn, xr, refine=False)
    if r.status == Status.OK and d.status == Status.OK:
        assert r.residual <= d.residual * (1 + 1e-6) + 1e-15


# ----------------------------------------------------------------------------- RANSAC
def with_outliers(rng: np.random.Generator, x: np.ndarray, fraction: float) -> tuple[np.ndarray, np.ndarray]:
    n = x.shape[0]
    bad = np.zeros(n, dtype=bool)
    bad[rng.choice(n, round(fraction * n), replace=False)] = True
    xo = x.copy()
    xo[bad] = random_unit(rng, int(bad.sum()))
    return xo, bad


@settings(max_examples=25, deadline=None)
@given(seeds, st.integers(12, 60), st.booleans())
def test_ransac_rejects_gross_outliers(seed: int, n: int, cross: bool) -> None:
    rng = np.random.default_rng(seed)
    x, xr, H = plane_scene(rng, n, cross=cross)
    xo, bad = with_outliers(rng, x, 0.3)
    res = ransac_homography(xo, xr, seed=seed)
    assert res.status == (Status.NEGATIVE_DET if cross else Status.OK), res.message()
    assert np.array_equal(res.inliers, ~bad)
    assert max_abs(res.H, H) <= 1e-6
    assert res.residual <= 1e-9
    assert 0 < res.trials_run <= 2000
    again = ransac_homography(xo, xr, seed=seed)
    assert np.array_equal(again.H, res.H) and again.trials_run == res.trials_run


def test_ransac_refits_on_the_inliers_with_noise() -> None:
    """The result is the least-squares fit to the inliers, not a minimal sample; adaptive stop."""
    rng = np.random.default_rng(99)
    x, xr, _ = plane_scene(rng, 50)
    xn = angular_noise(rng, x, 2e-4)
    xo, bad = with_outliers(rng, xn, 0.3)
    res = ransac_homography(xo, xr, threshold=2e-3)
    assert res.status == Status.OK and np.array_equal(res.inliers, ~bad)
    fit = estimate_homography(xo, xr, mask=~bad)
    assert max_abs(res.H, fit.H) <= 1e-9
    assert res.residual == pytest.approx(float(fit.residual), rel=1e-9)
    assert res.trials_run < 200  # 70 % inliers: ~25 samples are enough at 0.999


def test_ransac_mask_and_nan() -> None:
    rng = np.random.default_rng(5)
    x, xr, H = plane_scene(rng, 30)
    xo, bad = with_outliers(rng, x, 0.3)
    mask = np.ones(30, dtype=bool)
    mask[[0, 1]] = False
    xo[0] = np.nan
    res = ransac_homography(xo, xr, mask=mask)
    assert res.status == Status.OK
    assert not res.inliers[:2].any()
    assert np.array_equal(res.inliers[2:], ~bad[2:])
    assert max_abs(res.H, H) <= 1e-6


def test_ransac_failure_statuses() -> None:
    rng = np.random.default_rng(9)
    x, xr, _ = plane_scene(rng, 4)
    few = ransac_homography(x[:3], xr[:3])
    assert few.status == Status.TOO_FEW_PAIRS and few.trials_run == 0
    # two rays flipped to their antipodes: the only sample fits with ρ/ρ* of both signs
    flipped = x * np.array([1, 1, -1, -1])[:, None]
    nc = ransac_homography(flipped, xr)
    assert nc.status == Status.NO_CONSENSUS and not nc.inliers.any()
    assert "consensus" in nc.message()
    m = unit(np.array([0.0, 0.3, 1.0]))
    p, q = cap_directions(rng, m, 2, np.radians(60.0))
    line = unit(np.outer(np.linspace(0.0, 1.0, 8), p) + np.outer(np.linspace(1.0, 0.0, 8), q))
    xl, xrl, _ = plane_scene(rng, 8, normal=m, directions=line, require_conditioned=False)
    col = ransac_homography(xl, xrl, max_trials=50)
    assert col.status == Status.COLLINEAR and col.trials_run == 50
    for r in (few, nc, col):
        assert np.array_equal(r.H, np.eye(3))


def test_ransac_batch_equals_single_calls() -> None:
    rng = np.random.default_rng(13)
    scenes = [plane_scene(rng, 20) for _ in range(3)]
    xo = np.stack([with_outliers(rng, s[0], 0.25)[0] for s in scenes])
    xr = np.stack([s[1] for s in scenes])
    batch = ransac_homography_batch(xo, xr, seed=4)
    for b in range(3):
        one = ransac_homography(xo[b], xr[b], seed=4 + b)
        assert np.array_equal(batch.H[b], one.H)
        assert np.array_equal(batch.inliers[b], one.inliers)
        assert batch.status[b] == one.status and batch.trials_run[b] == one.trials_run
        assert batch.message(b) == one.message()


# ----------------------------------------------------------------------------- degenerate inputs
def line_scene(rng: np.random.Generator, n: int, off: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``n`` plane points of which all but ``off`` lie on one line of the plane."""
    m = unit(np.array([0.3, 0.1, -1.0]))  # plane behind the camera
    p, q = cap_directions(rng, m, 2, np.radians(70.0))
    s = rng.uniform(0.0, 1.0, n - off)
    line = unit(np.outer(s, p) + np.outer(1.0 - s, q))
    dirs = np.concatenate([line, cap_directions(rng, m, off, np.radians(70.0))])
    x, xr, _ = plane_scene(rng, n, normal=m, directions=dirs, require_conditioned=False)
    return x, xr


def test_too_few_points() -> None:
    rng = np.random.default_rng(1)
    x, xr, _ = plane_scene(rng, 6)
    for n in range(4):
        est = estimate_homography(x[None, :n], xr[None, :n])
        assert est.status[0] == Status.TOO_FEW_PAIRS
        assert np.array_equal(est.H[0], np.eye(3)) and np.isfinite(est.residual).all()
        assert "at least 4" in est.message(0)
    mask = np.array([1, 0, 1, 0, 1, 0], dtype=bool)
    assert estimate_homography(x, xr, mask=mask).status == Status.TOO_FEW_PAIRS
    assert estimate_homography(x, xr, mask=mask | np.eye(6, dtype=bool)[1]).status == Status.OK


@pytest.mark.parametrize("off", [0, 1])
def test_points_on_one_great_circle_are_collinear(off: int) -> None:
    rng = np.random.default_rng(21 + off)
    x, xr = line_scene(rng, 7, off=off)
    # the reference rays really are coplanar through the centre (all but `off`)
    assert np.linalg.svd(xr[: 7 - off], compute_uv=False)[-1] < 1e-12
    est = estimate_homography(x, xr)
    assert est.status == Status.COLLINEAR, est.message()
    assert np.array_equal(est.H, np.eye(3))
    assert "great circle" in est.message()
    # degenerate reference rays alone (current rays in general position) are detected too
    est2 = estimate_homography(random_unit(rng, 7), xr)
    assert est2.status == Status.COLLINEAR


def test_two_points_off_the_circle_is_not_collinear() -> None:
    rng = np.random.default_rng(4)
    x, xr = line_scene(rng, 8, off=2)
    assert estimate_homography(x, xr).status == Status.OK


def test_repeated_points_are_ill_conditioned() -> None:
    rng = np.random.default_rng(8)
    x, xr, _ = plane_scene(rng, 3, require_conditioned=False)
    idx = [0, 0, 1, 1, 2, 2]  # three distinct rays: the DLT null space is 3-D
    est = estimate_homography(x[idx], xr[idx])
    assert est.status == Status.ILL_CONDITIONED, est.message()
    assert est.condition == 1.0 and np.array_equal(est.H, np.eye(3))
    assert "ill-conditioned" in est.message()


def test_unrelated_rays_are_flagged_where_sigma9_is_close_to_sigma8() -> None:
    """Unrelated ray sets: where no homography stands out (σ₉/σ₈ > 0.5) the trial is flagged."""
    rng = np.random.default_rng(17)
    est = estimate_homography(random_unit(rng, (300, 6)), random_unit(rng, (300, 6)), refine=False)
    flagged = est.condition > 0.5
    assert 0 < flagged.sum() < 300
    assert (est.status[flagged] == Status.ILL_CONDITIONED).all()
    assert np.isin(est.status[~flagged], [Status.OK, Status.NEGATIVE_DET]).all()
    assert (est.H[flagged] == np.eye(3)).all() and np.isfinite(est.H).all()


def test_camera_across_the_plane_gives_negative_det() -> None:
    rng = np.random.default_rng(31)
    x, xr, H = plane_scene(rng, 10, cross=True)
    assert np.linalg.det(H) < 0  # the true geometry
    assert (np.einsum("ni,ij,nj->n", x, H, xr) > 0).all()  # ρ/ρ* > 0 with this sign
    est = estimate_homography(x, xr)
    assert est.status == Status.NEGATIVE_DET, est.message()
    assert max_abs(est.H, H) <= 1e-9
    assert "crossed" in est.message()


@pytest.mark.parametrize("bad", [np.nan, np.inf, 0.0])
def test_unusable_points_do_not_affect_the_result(bad: float) -> None:
    rng = np.random.default_rng(41)
    x, xr, _ = plane_scene(rng, 9)
    x = angular_noise(rng, x, 1e-3)
    keep = np.ones(9, dtype=bool)
    keep[[2, 6]] = False
    ref = estimate_homography(x[keep], xr[keep])
    xb, xrb = x.copy(), xr.copy()
    xb[2] = bad
    xrb[6] = [0.0, bad, 0.0] if bad != 0.0 else 0.0
    for mask in (keep, None):  # masked out, or dropped because not finite / zero
        est = estimate_homography(xb, xrb, mask=mask)
        assert est.status == ref.status == Status.OK
        # same fit; the zero rows only change round-off, which the LM stop test (a cost decrease)
        # resolves to ~√eps of the cost's flat minimum
        np.testing.assert_allclose(est.H, ref.H, rtol=0, atol=1e-9)
        assert est.residual == pytest.approx(ref.residual, rel=1e-9)
        assert est.n_used == 7


def test_mixed_batch() -> None:
    rng = np.random.default_rng(51)
    n = 7
    good1 = plane_scene(rng, n)[:2]
    few = plane_scene(rng, n)[:2]
    line = line_scene(rng, n)
    across = plane_scene(rng, n, cross=True)[:2]
    y, yr, _ = plane_scene(rng, 3, require_conditioned=False)
    dup = (y[[0, 0, 1, 1, 2, 2, 2]], yr[[0, 0, 1, 1, 2, 2, 2]])  # three distinct rays
    good2 = plane_scene(rng, n)[:2]
    allnan = (np.full((n, 3), np.nan), np.full((n, 3), np.nan))
    trials = [good1, few, line, across, dup, good2, allnan]
    x = np.stack([t[0] for t in trials])
    xr = np.stack([t[1] for t in trials])
    mask = np.ones((len(trials), n), dtype=bool)
    mask[1, 3:] = False
    est = estimate_homography(x, xr, mask=mask)
    expected = [
        Status.OK,
        Status.TOO_FEW_PAIRS,
        Status.COLLINEAR,
        Status.NEGATIVE_DET,
        Status.ILL_CONDITIONED,
        Status.OK,
        Status.TOO_FEW_PAIRS,
    ]
    assert est.status.tolist() == expected
    assert est.status.dtype == np.int8
    assert np.isfinite(est.H).all() and np.isfinite(est.residual).all() and np.isfinite(est.condition).all()
    for b in (0, 3, 5):
        one = estimate_homography(x[b], xr[b])
        np.testing.assert_allclose(est.H[b], one.H, rtol=0, atol=1e-14)
    messages = {est.message(b) for b in range(len(trials))}
    assert len(messages) == 5 and all(m.endswith(".") for m in messages)


# ----------------------------------------------------------------------------- signed zeros
@pytest.mark.parametrize("z", [0.0, -0.0])
def test_tangent_basis_is_direct_and_orthonormal_at_both_signed_zeros(z: float) -> None:
    """The DLT's tangent rows come from this basis: rays on the equator (z = ±0.0, which a ray
    normalised from a point with z = −0.0 keeps) get a valid direct orthonormal basis either way."""
    phi = np.linspace(0.0, 2.0 * np.pi, 13)
    n = np.stack([np.cos(phi), np.sin(phi), np.full_like(phi, z)], axis=-1)
    assert np.all(np.signbit(n[:, 2]) == np.signbit(z))
    e1, e2 = tangent_basis(n)
    R = np.stack([e1, e2, n], axis=-1)  # columns (e₁, e₂, n)
    np.testing.assert_allclose(
        np.swapaxes(R, -1, -2) @ R, np.broadcast_to(np.eye(3), R.shape), rtol=0, atol=1e-15
    )
    np.testing.assert_allclose(np.linalg.det(R), 1.0, rtol=0, atol=1e-15)


def test_sign_of_a_zero_coordinate_does_not_change_the_estimate() -> None:
    """Current rays with z = +0.0 or −0.0 give the same rows, hence bit-identical estimates."""
    rng = np.random.default_rng(61)
    scenes = [plane_scene(rng, 10) for _ in range(20)]
    x, xr = np.stack([sc[0] for sc in scenes]), np.stack([sc[1] for sc in scenes])
    x[:, :4, 2] = 0.0  # four current rays per trial on the equator (no longer on the plane's image)
    x = unit(x)
    negative = x.copy()
    negative[:, :4, 2] = -0.0
    assert np.signbit(negative[:, :4, 2]).all() and not np.signbit(x[:, :4, 2]).any()
    a, b = estimate_homography(x, xr), estimate_homography(negative, xr)
    np.testing.assert_array_equal(a.status, b.status)
    np.testing.assert_array_equal(a.H, b.H)


# ----------------------------------------------------------------------------- batching
@FAST
@given(seeds, st.integers(1, 6), st.integers(4, 12), st.floats(0.0, 3e-3), st.booleans())
def test_batch_equals_single_calls(seed: int, nb: int, n: int, sigma: float, refine: bool) -> None:
    rng = np.random.default_rng(seed)
    scenes = [plane_scene(rng, n, cross=bool(rng.random() < 0.2)) for _ in range(nb)]
    x = np.stack([angular_noise(rng, s[0], sigma) if sigma > 0 else s[0] for s in scenes])
    xr = np.stack([s[1] for s in scenes])
    mask = rng.random((nb, n)) < 0.85
    est = estimate_homography(x, xr, mask=mask, refine=refine)
    assert est.H.shape == (nb, 3, 3) and est.status.shape == (nb,)
    for b in range(nb):
        one = estimate_homography(x[b], xr[b], mask=mask[b], refine=refine)
        assert one.status == est.status[b]
        np.testing.assert_allclose(est.H[b], one.H, rtol=0, atol=1e-12)
        assert est.residual[b] == pytest.approx(float(one.residual), rel=1e-9, abs=1e-15)
        assert est.condition[b] == pytest.approx(float(one.condition), rel=1e-9, abs=1e-15)
    # leading batch dimensions of any rank
    est2 = estimate_homography(x[:, None], xr[:, None], mask=mask[:, None], refine=refine)
    assert est2.H.shape == (nb, 1, 3, 3)
    np.testing.assert_array_equal(est2.status[:, 0], est.status)
