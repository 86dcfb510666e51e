"""Errata of the three papers that no other test covers, each against an independent truth.

Every test evaluates the printed form and the corrected one on the same random geometry: the
truth (finite differences of a real motion, or a hand-checkable identity) must reject the
printed form and match the corrected one. ``docs/errata.md`` lists every erratum with the
test that checks it.
"""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from omniservo.features.rays import closest_points, ray_interaction
from omniservo.geometry import exp_so3, log_so3, skew
from tests.helpers import moved

H = 1e-6
seeds = st.integers(0, 2**32 - 1)
FAST = settings(max_examples=60, deadline=None)


def _unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def _rays_geometry(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A rig-fixed centre A, a world point P (rig frame, ‖P − A‖ ≥ 1 m) and a twist."""
    A = rng.uniform(-1.0, 1.0, 3)
    P = A + _unit(rng) * rng.uniform(1.0, 4.0)
    return A, P, rng.uniform(-1.0, 1.0, 6)


def _direction(P: np.ndarray, A: np.ndarray) -> np.ndarray:
    return (P - A) / np.linalg.norm(P - A)


# ----------------------------------------------------------------------------- Comport et al. 2011
@FAST
@given(seeds)
def test_comport_eq20_flips_the_sign_of_eq19(seed: int) -> None:
    """dq̂/dt of a line from a rig-fixed centre Pᶜ to a static point: eq. 19,
    ``[q̂]× ω − π(v + [ω]× Pᶜ)/|q|``, is the motion; eq. 20 prints ``+ π(…)/|q|``."""
    Pc, P, x = _rays_geometry(np.random.default_rng(seed))
    v, w = x[:3], x[3:]
    fd = (_direction(moved(P, x, H), Pc) - _direction(moved(P, x, -H), Pc)) / (2 * H)
    q, rho = _direction(P, Pc), np.linalg.norm(P - Pc)
    pi = np.eye(3) - np.outer(q, q)
    eq19 = skew(q) @ w - pi @ (v + np.cross(w, Pc)) / rho
    eq20 = skew(q) @ w + pi @ (v + np.cross(w, Pc)) / rho
    tol = 1e-6 * (1 + np.abs(fd).max())
    np.testing.assert_allclose(eq19, fd, atol=tol)
    assert np.abs(eq20 - fd).max() > 1e3 * tol or np.abs(pi @ (v + np.cross(w, Pc))).max() < 1e-3


@FAST
@given(seeds)
def test_comport_eq25_has_the_wrong_sign_of_the_p_perp_rate(seed: int) -> None:
    """With ``q⊥ = Pʷ − P⊥`` (eq. 24) the direction moves as ``π(Ṗʷ − Ṗ⊥)/|q⊥|``; eq. 25 prints
    ``π(Ṗʷ + Ṗ⊥)/|q⊥|``. The rates are finite differences of the moving line."""
    A, P, x = _rays_geometry(np.random.default_rng(seed))

    def state(h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        Ph = moved(P, x, h)
        q = _direction(Ph, A)
        return q, Ph, closest_points(q, np.cross(q, A))

    (qp, Pp, Cp), (qm, Pm, Cm), (q, P0, C0) = state(H), state(-H), state(0.0)
    q_rate, P_rate, perp_rate = (qp - qm) / (2 * H), (Pp - Pm) / (2 * H), (Cp - Cm) / (2 * H)
    signed = np.dot(P0 - C0, q)  # eq. 24's |q⊥| with q̂ = q⊥/|q⊥|: P in front of P⊥
    if signed < 0.2 or np.linalg.norm(perp_rate) < 1e-3:
        return
    pi = np.eye(3) - np.outer(q, q)
    corrected = pi @ (P_rate - perp_rate) / signed
    printed = pi @ (P_rate + perp_rate) / signed
    tol = 1e-5 * (1 + np.abs(q_rate).max())
    np.testing.assert_allclose(corrected, q_rate, atol=tol)
    # printed − corrected = 2π Ṗ⊥/|q⊥|: wherever that exceeds 200 tol, the printed form misses the
    # measured rate by more than 100 tol (the corrected one is within tol of it)
    if 2 * np.abs(pi @ perp_rate).max() / signed > 200 * tol:
        assert np.abs(printed - q_rate).max() > 100 * tol


@FAST
@given(seeds, st.integers(1, 30), st.floats(0.0, 0.3))
def test_comport_eq32_as_printed_never_holds_for_any_number_of_rays(seed: int, F: int, error: float) -> None:
    """Eq. 32 asks ``L L̂⁺ > 0``: an M × M matrix (M = 6F) of rank at most min(6, 2F), one ray's
    6 × 6 block having rank 2, so at least 4 of its eigenvalues are 0 and it is never positive
    definite, even for ``L̂ = L``. The condition that can hold is on the 6 × 6 ``L̂⁺ L`` (here
    ``L̂`` from ranges off by up to ``error``), and only from three rays on."""
    rng = np.random.default_rng(seed)
    centres = rng.uniform(-1.0, 1.0, (F, 3))
    P = centres + rng.normal(size=(F, 3)) * 2.0
    q = (P - centres) / np.linalg.norm(P - centres, axis=1, keepdims=True)
    rho = np.linalg.norm(P - centres, axis=1)
    L = ray_interaction(q, centres, rho)
    L_hat = ray_interaction(q, centres, rho * (1.0 + rng.uniform(-error, error, F)))
    assert np.linalg.matrix_rank(ray_interaction(q[:1], centres[:1], rho[:1])) == 2
    printed = np.linalg.eigvals(L @ np.linalg.pinv(L_hat))
    zero = np.abs(printed) < 1e-8 * np.abs(printed).max()
    assert np.sum(zero) >= 6 * F - min(6, 2 * F) >= 4
    six = np.linalg.eigvals(np.linalg.pinv(L_hat) @ L)
    assert six.shape == (6,)
    if F < 3:  # rank 2F < 6: some eigenvalue of the 6 × 6 condition is 0 too
        assert np.min(np.abs(six)) < 1e-8 * np.abs(six).max()
    elif error == 0.0:
        np.testing.assert_allclose(six, 1.0, atol=1e-8)


@FAST
@given(seeds, st.integers(3, 30), st.floats(0.5, 3.0))
def test_comport_eq10_printed_product_is_not_the_pseudo_inverse(seed: int, F: int, scale: float) -> None:
    """The text after eq. 10 prints ``L⁺ = (LᵀL) Lᵀ``; the pseudo-inverse of a full-rank ``L``
    is ``(LᵀL)⁻¹ Lᵀ``. The printed product fails ``L⁺ L = I`` and scales as ``scale³`` when ``L``
    is scaled, where a pseudo-inverse scales as ``1/scale``."""
    rng = np.random.default_rng(seed)
    centres = rng.uniform(-1.0, 1.0, (F, 3))
    P = centres + rng.normal(size=(F, 3)) * 2.0
    q = (P - centres) / np.linalg.norm(P - centres, axis=1, keepdims=True)
    L = ray_interaction(q, centres, np.linalg.norm(P - centres, axis=1))
    corrected = np.linalg.solve(L.T @ L, L.T)
    np.testing.assert_allclose(corrected, np.linalg.pinv(L), atol=1e-7 * np.abs(corrected).max())
    np.testing.assert_allclose(corrected @ L, np.eye(6), atol=1e-7)
    printed = (L.T @ L) @ L.T
    assert np.abs(printed @ L - np.eye(6)).max() > 1e-3
    # element-wise relative error is meaningless on an entry that cancels to near zero: compare
    # against the matrix's scale (the rounding of a product of three matrices)
    expected = scale**3 * printed
    np.testing.assert_allclose(
        ((scale * L).T @ (scale * L)) @ (scale * L).T,
        expected,
        rtol=1e-12,
        atol=1e-12 * np.abs(expected).max(),
    )


# ----------------------------------------------------------------------------- Tahri et al. 2013
@settings(max_examples=200, deadline=None)
@given(seeds, st.floats(0.05, 3.1))
def test_tahri_eq6_misses_the_half_inside_the_arccos(seed: int, angle: float) -> None:
    """θ = arccos((trace R − 1)/2) is the rotation angle; eq. 6 prints arccos(trace R − 1) =
    arccos(2 cos θ), undefined outside 60°–120° and right inside only at θ = 90°."""
    rng = np.random.default_rng(seed)
    R = exp_so3(_unit(rng) * angle)
    tr = np.trace(R)
    assert np.isclose(np.arccos(np.clip((tr - 1) / 2, -1, 1)), np.linalg.norm(log_so3(R)), atol=1e-7)
    printed = tr - 1
    if abs(printed) <= 1:
        assert abs(np.arccos(printed) - angle) > 1e-3 or abs(angle - np.pi / 2) < 1e-3
    else:
        assert not np.pi / 3 - 1e-9 < angle < 2 * np.pi / 3 + 1e-9  # out of arccos's domain


# ----------------------------------------------------------------------------- Benhimane–Malis
def _bm_geometry(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A plane n* (‖n*‖ = 1/d*) and a control ray Xs* that sees it."""
    normal = _unit(rng)
    n_star = normal / rng.uniform(0.3, 3.0)
    Xs = _unit(rng)
    if Xs @ normal < 0.1:
        Xs = Xs - (Xs @ normal) * normal + 0.5 * normal
        Xs /= np.linalg.norm(Xs)
    return n_star, Xs


@FAST
@given(seeds)
def test_benhimane_malis_appendix_b_writes_the_control_ray_for_the_point(seed: int) -> None:
    """e_ν = (t + (R − I) X*)/ρ* (eq. 12) moves as (ṫ + Ṙ X*)/ρ*, with the point X* = ρ* Xs*;
    appendix B's first line writes (ṫ + Ṙ Xs*)/ρ*. Any smooth path (R(s), t(s)) checks it."""
    rng = np.random.default_rng(seed)
    n_star, Xs = _bm_geometry(rng)
    rho = 1.0 / (n_star @ Xs)
    X = rho * Xs
    a0, a1, t0, t1 = rng.normal(size=3), rng.normal(size=3), rng.normal(size=3), rng.normal(size=3)

    def path(s: float) -> tuple[np.ndarray, np.ndarray]:
        return exp_so3(a0 + s * a1), t0 + s * t1

    def e_nu(s: float) -> np.ndarray:
        R, t = path(s)
        return (t + (R - np.eye(3)) @ X) / rho

    fd = (e_nu(H) - e_nu(-H)) / (2 * H)
    R_rate = (path(H)[0] - path(-H)[0]) / (2 * H)
    corrected = (t1 + R_rate @ X) / rho
    printed = (t1 + R_rate @ Xs) / rho
    np.testing.assert_allclose(corrected, fd, atol=1e-6 * (1 + np.abs(fd).max()))
    if abs(rho - 1.0) > 0.05 and np.linalg.norm(R_rate @ Xs) > 1e-2:
        assert np.abs(printed - fd).max() > 1e-4


@FAST
@given(seeds)
def test_benhimane_malis_theorem1_proof_n_star_xs_star_is_the_inverse_range(seed: int) -> None:
    """The control point X* lies on the plane (n*ᵀ X* = 1) and Xs* = X*/ρ* (eq. 7), so
    n*ᵀ Xs* = 1/ρ*; the proof of Theorem 1 writes ρ*. Its argument still holds: 1/ρ* ≠ 0."""
    n_star, Xs = _bm_geometry(np.random.default_rng(seed))
    X = Xs / (n_star @ Xs)  # the ray meets the plane here
    rho = np.linalg.norm(X)
    assert np.isclose(n_star @ X, 1.0)
    assert np.isclose(n_star @ Xs, 1.0 / rho, rtol=1e-12)
    if abs(rho - 1.0) > 1e-3:
        assert not np.isclose(n_star @ Xs, rho, rtol=1e-6)


def test_every_test_the_errata_page_names_exists() -> None:
    """Each ``file.py::test`` (and ``::test``, in the file named before it) of the "Checked by"
    column of ``docs/errata.md`` is a test function of that file."""
    import re
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    text = (root / "docs" / "errata.md").read_text(encoding="utf-8")
    named = 0
    for row in text.splitlines():
        if not row.startswith("|"):
            continue
        current = None
        for path, name in re.findall(r"`([\w/]*\.py)?::(\w+)`", row):
            current = path or current
            assert current is not None, row
            source = (root / "tests" / current).read_text(encoding="utf-8")
            assert re.search(rf"^def {name}\(", source, re.M), f"{current}::{name} (docs/errata.md)"
            named += 1
    assert named >= 20
