"""The library's laws (:mod:`omniservo.control`) against the reference laws, on random errors and
interaction matrices; and the reference laws against what they promise (the closed-loop rate)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from omniservo.control import AdaptiveGain, ConstantGain, DecoupledLaw, HomographyLaw, PseudoInverseLaw
from tests.reference import features as ref
from tests.reference import laws

B = 4


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    rows=st.integers(6, 14),
    interaction=st.sampled_from(["current", "desired", "mean"]),
    dof=st.lists(st.booleans(), min_size=6, max_size=6).filter(any),
    adaptive=st.booleans(),
    limits=st.sampled_from([(None, None), (0.05, None), (None, 0.1), (0.05, 0.1)]),
    with_bias=st.booleans(),
)
def test_pseudo_inverse_law(
    seed: int,
    rows: int,
    interaction: str,
    dof: list[bool],
    adaptive: bool,
    limits: tuple[float | None, float | None],
    with_bias: bool,
) -> None:
    rng = np.random.default_rng(seed)
    e = rng.normal(size=(B, rows))
    Lc, Ld = rng.normal(size=(2, B, rows, 6))
    bias = rng.normal(size=(B, rows)) if with_bias else None
    gain = AdaptiveGain(2.0, 0.3, 5.0) if adaptive else ConstantGain(0.7)
    ref_gain = laws.adaptive_gain(2.0, 0.3, 5.0) if adaptive else laws.constant_gain(0.7)
    law = PseudoInverseLaw(gain, interaction, tuple(dof), max_linear=limits[0], max_angular=limits[1])  # type: ignore[arg-type]
    twist, full_rank = law.twist(e, Lc, Ld, bias)
    expected = laws.pseudo_inverse_law(e, Lc, Ld, interaction, ref_gain, tuple(dof), bias)
    expected = laws.saturate(expected, *limits)
    assert full_rank.all()
    np.testing.assert_allclose(twist, expected, rtol=0, atol=1e-10)


def test_pseudo_inverse_law_solves_the_task() -> None:
    """With a square invertible ``L`` and no saturation, ``L v = −λ e``: the error decays at λ."""
    rng = np.random.default_rng(1)
    e, L = rng.normal(size=(B, 6)), rng.normal(size=(B, 6, 6))
    v = laws.pseudo_inverse_law(e, L, gain=laws.constant_gain(0.4))
    np.testing.assert_allclose(np.einsum("bij,bj->bi", L, v), -0.4 * e, atol=1e-12)


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), lv=st.floats(0.1, 3.0), lw=st.floats(0.1, 3.0))
def test_homography_law(seed: int, lv: float, lw: float) -> None:
    e = np.random.default_rng(seed).normal(size=(B, 6))
    np.testing.assert_allclose(HomographyLaw(lv, lw).twist(e), laws.homography_law(e, lv, lw), atol=1e-14)


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), adaptive=st.booleans())
def test_decoupled_law(seed: int, adaptive: bool) -> None:
    """Tahri's law from the reference features; the library receives ``ζ_nv = −L_θω⁻¹ L_θv``."""
    rng = np.random.default_rng(seed)
    Xd = rng.uniform([-0.5, -0.5, 0.8], [0.5, 0.5, 2.0], size=(6, 3))
    Sd = Xd / ref.norm(Xd)[:, None]
    R = Rotation.from_rotvec(rng.normal(size=(B, 3)) * 0.3).as_matrix()
    X = np.einsum("bij,nj->bni", R, Xd) + rng.normal(size=(B, 1, 3)) * 0.1
    s_t, L_t = ref.invariants("inv_d", X)
    e_t = s_t - ref.invariants("inv_d", Xd[None])[0]
    tu, L_tu = ref.rotation_vector(X, Sd)
    zeta = -np.linalg.solve(L_tu[:, :, 3:], L_tu[:, :, :3])
    gain = AdaptiveGain(1.0, 0.2, 3.0) if adaptive else ConstantGain(0.5)
    ref_gain = laws.adaptive_gain(1.0, 0.2, 3.0) if adaptive else laws.constant_gain(0.5)
    twist, ok = DecoupledLaw(gain).twist(e_t, L_t[:, :, :3], tu, zeta)
    expected = laws.decoupled_law(e_t, L_t, tu, L_tu, ref_gain)
    assert ok.all()
    np.testing.assert_allclose(twist, expected, rtol=0, atol=1e-10)
    # what the law promises: d(θu)/dt = −λ θu
    lam = ref_gain(np.concatenate([e_t, tu], -1))[:, None]
    np.testing.assert_allclose(np.einsum("bij,bj->bi", L_tu, expected), -lam * tu, atol=1e-10)


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), lv=st.floats(0.1, 3.0), lw=st.floats(0.1, 3.0))
def test_homography_closed_loop_at_the_goal(seed: int, lv: float, lw: float) -> None:
    """Benhimane–Malis' ``L₀`` (proof of Theorem 2, ``ė = −L₀ e``) is minus the reference ``L`` at
    the goal times the law's gains, and its closed-form spectrum is that of ``L₀``."""
    from omniservo.features.homography import linearised_eigenvalues, linearised_matrix

    rng = np.random.default_rng(seed)
    n_star = rng.normal(size=3) * 0.3 + [0.0, 0.0, 1.0]
    Xs = rng.normal(size=3) * 0.2 + [0.0, 0.0, 1.0]
    Xs /= np.linalg.norm(Xs)
    _, L = ref.homography_task(np.eye(3)[None], np.zeros((1, 3)), n_star[None], Xs[None])
    L0 = -L[0] @ np.diag([lv] * 3 + [lw] * 3)
    np.testing.assert_allclose(linearised_matrix(n_star, Xs, lv, lw), L0, atol=1e-12)
    if n_star @ Xs > 0:
        mu = np.sort(np.linalg.eigvals(L0).real)
        np.testing.assert_allclose(linearised_eigenvalues(1.0 / (n_star @ Xs), lv, lw), mu, atol=1e-8)
