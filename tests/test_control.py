"""Control: gains, saturation and the pseudo-inverse law against NumPy's SVD pseudo-inverse."""

from __future__ import annotations

import math

import hypothesis.extra.numpy as hnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from omniservo.cameras.unified import UnifiedCamera
from omniservo.control import AdaptiveGain, ConstantGain, PseudoInverseLaw, saturate, select_interaction
from omniservo.features.points import image_points_interaction

FAST = settings(max_examples=60, deadline=None)


def _floats(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


def pinv_twist(lam: np.ndarray, L: np.ndarray, e: np.ndarray, rcond: float = 1e-6) -> np.ndarray:
    """−λ L⁺ e per batch entry with NumPy's SVD pseudo-inverse."""
    return np.stack([-lam[b] * np.linalg.pinv(L[b], rcond=rcond) @ e[b] for b in range(len(e))])


def random_system(seed: int, B: int, M: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Two Gaussian ``(B, M, 6)`` interaction matrices (well-conditioned for M ≥ 8) and ``e``."""
    rng = np.random.default_rng(seed)
    return rng.standard_normal((B, M, 6)), rng.standard_normal((B, M, 6)), rng.standard_normal((B, M))


def viSP_adaptive(l0: float, linf: float, slope: float, x: np.ndarray) -> np.ndarray:
    return (l0 - linf) * np.exp(-slope * x / (l0 - linf)) + linf


# ----------------------------------------------------------------------------- gains
@given(_floats(1e-3, 1e3), hnp.arrays(np.float64, st.integers(0, 5), elements=_floats(0.0, 1e3)))
def test_constant_gain(value: float, x: np.ndarray) -> None:
    lam = ConstantGain(value)(x)
    assert lam.shape == x.shape
    assert np.all(lam == value)


@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf, -math.inf])
def test_constant_gain_rejects(bad: float) -> None:
    with pytest.raises(ValueError, match="gain"):
        ConstantGain(bad)


adaptive_params = st.tuples(_floats(1e-2, 5.0), _floats(1e-2, 10.0), _floats(1e-2, 100.0)).map(
    lambda t: (t[0] + t[1], t[0], t[2])  # λ0 = λ∞ + δ > λ∞
)


@FAST
@given(adaptive_params)
def test_adaptive_gain_limits_and_slope(params) -> None:
    l0, linf, slope = params
    g = AdaptiveGain(l0, linf, slope)
    span = l0 - linf
    assert g(np.array([0.0]))[0] == pytest.approx(l0, rel=1e-14)
    far = 60.0 * span / slope  # exp(−60) ≈ 1e-26: λ(far) is λ∞ to round-off
    assert g(np.array([far]))[0] == pytest.approx(linf, rel=1e-14)
    h = 1e-5 * span / slope
    d0 = (g(np.array([h]))[0] - g(np.array([-h]))[0]) / (2 * h)
    assert d0 == pytest.approx(-slope, rel=1e-6)
    x = np.linspace(0.0, 5.0 * span / slope, 50)
    lam = g(x)
    np.testing.assert_allclose(lam, viSP_adaptive(l0, linf, slope, x), rtol=1e-13)
    assert np.all(np.diff(lam) < 0) and np.all(lam > linf) and np.all(lam <= l0)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"lambda0": 0.0, "lambda_inf": 0.1, "slope0": 1.0}, "lambda0"),
        ({"lambda0": -2.0, "lambda_inf": 0.1, "slope0": 1.0}, "lambda0"),
        ({"lambda0": math.nan, "lambda_inf": 0.1, "slope0": 1.0}, "lambda0"),
        ({"lambda0": math.inf, "lambda_inf": 0.1, "slope0": 1.0}, "lambda0"),
        ({"lambda0": 4.0, "lambda_inf": 0.0, "slope0": 1.0}, "lambda_inf"),
        ({"lambda0": 4.0, "lambda_inf": -0.4, "slope0": 1.0}, "lambda_inf"),
        ({"lambda0": 4.0, "lambda_inf": math.nan, "slope0": 1.0}, "lambda_inf"),
        ({"lambda0": 4.0, "lambda_inf": 0.4, "slope0": 0.0}, "slope0"),
        ({"lambda0": 4.0, "lambda_inf": 0.4, "slope0": -3.0}, "slope0"),
        ({"lambda0": 4.0, "lambda_inf": 0.4, "slope0": math.inf}, "slope0"),
        ({"lambda0": 0.4, "lambda_inf": 4.0, "slope0": 1.0}, "lambda0"),  # λ0 must exceed λ∞
        ({"lambda0": 0.4, "lambda_inf": 0.4, "slope0": 1.0}, "lambda0"),
    ],
)
def test_adaptive_gain_rejects(kwargs: dict, name: str) -> None:
    with pytest.raises(ValueError, match=name):
        AdaptiveGain(**kwargs)


# ----------------------------------------------------------------------------- saturation
limits = st.one_of(st.none(), _floats(1e-2, 5.0))
twist_batches = hnp.arrays(
    np.float64, st.tuples(st.integers(1, 5), st.just(6)), elements=_floats(-10.0, 10.0)
)


@FAST
@given(twist_batches, limits, limits)
def test_saturate(tw: np.ndarray, max_lin, max_ang) -> None:
    out = saturate(tw, max_lin, max_ang)
    assert out.shape == tw.shape
    lim = np.array(
        [max_lin if max_lin is not None else np.inf] * 3 + [max_ang if max_ang is not None else np.inf] * 3
    )
    for b in range(len(tw)):
        # Independent expectation: one factor c = min(1, min_i limit_i/|v_i|) for the whole twist.
        with np.errstate(divide="ignore", over="ignore"):
            c = min(1.0, float(np.min(lim / np.abs(tw[b]))))
        np.testing.assert_allclose(out[b], c * tw[b], rtol=1e-14, atol=0)
        assert np.all(np.abs(out[b]) <= lim * (1 + 1e-12))
        if np.all(np.abs(tw[b]) <= lim):
            np.testing.assert_array_equal(out[b], tw[b])  # below the limits: untouched
        else:
            assert np.any(np.isclose(np.abs(out[b]), lim, rtol=1e-12))  # the binding one sits at it


def test_saturate_examples() -> None:
    tw = np.array([[0.4, -0.2, 0.1, 0.0, 0.3, -0.05]])
    # vx binds (0.4 > 0.2): everything halves.
    np.testing.assert_allclose(saturate(tw, 0.2, 1.0), tw / 2, rtol=1e-15)
    # ωy binds (0.3 > 0.1): everything by 1/3; the linear limit is not reached.
    np.testing.assert_allclose(saturate(tw, 1.0, 0.1), tw / 3, rtol=1e-15)
    # Both exceed; the stricter ratio (ωy: 3 > vx: 2) wins.
    np.testing.assert_allclose(saturate(tw, 0.2, 0.1), tw / 3, rtol=1e-15)
    # None is unlimited, per group.
    np.testing.assert_array_equal(saturate(tw, None, None), tw)
    np.testing.assert_allclose(saturate(tw, None, 0.1), tw / 3, rtol=1e-15)
    np.testing.assert_array_equal(saturate(tw, None, 0.3), tw)
    np.testing.assert_allclose(saturate(tw * 100, 0.2, None), tw / 2, rtol=1e-15)
    # The direction is kept exactly, including an unbatched twist.
    out = saturate(tw[0] * 7, 0.1, 0.1)
    assert out.shape == (6,)
    np.testing.assert_allclose(out / np.linalg.norm(out), tw[0] / np.linalg.norm(tw[0]), rtol=1e-14)


@pytest.mark.parametrize(("max_lin", "max_ang"), [(0.0, None), (None, 0.0), (-1.0, None), (None, -0.5)])
def test_saturate_zero_or_negative_limit_is_not_ignored(max_lin, max_ang) -> None:
    """A limit that is not None must either be honoured (|component| ≤ limit) or refused;
    it must never be silently treated as 'unlimited'."""
    tw = np.array([0.4, -0.2, 0.1, 0.2, 0.3, -0.05])
    try:
        out = saturate(tw, max_lin, max_ang)
    except ValueError:
        return
    lim = max_lin if max_lin is not None else max_ang
    part = out[:3] if max_lin is not None else out[3:]
    assert np.all(np.abs(part) <= max(lim, 0.0)), f"limit {lim} ignored: {out}"


# ----------------------------------------------------------------------------- the law
@FAST
@given(
    st.integers(0, 2**32 - 1),
    st.integers(1, 4),
    st.integers(8, 14),
    st.sampled_from(["current", "desired", "mean"]),
    _floats(0.05, 5.0),
)
def test_law_equals_numpy_pinv(seed, B, M, kind, lam) -> None:
    Lc, Ld, e = random_system(seed, B, M)
    law = PseudoInverseLaw(gain=ConstantGain(lam), interaction=kind)
    Lhat = {"current": Lc, "desired": Ld, "mean": 0.5 * (Lc + Ld)}[kind]
    v, full = law.twist(e, Lc if kind != "desired" else None, Ld if kind != "current" else None)
    assert v.shape == (B, 6) and full.shape == (B,)
    np.testing.assert_allclose(v, pinv_twist(np.full(B, lam), Lhat, e), rtol=1e-10, atol=1e-12)
    assert full.all()
    assert law.needs_current == (kind in ("current", "mean"))
    assert law.needs_desired == (kind in ("desired", "mean"))
    np.testing.assert_array_equal(select_interaction(kind, Lc, Ld), Lhat)


@FAST
@given(st.integers(0, 2**32 - 1), st.integers(1, 4), adaptive_params)
def test_law_adaptive_gain_uses_infinity_norm(seed, B, params) -> None:
    Lc, _, e = random_system(seed, B, 10)
    e = e * np.geomspace(1e-3, 10.0, B)[:, None]  # different error sizes per trial
    l0, linf, slope = params
    law = PseudoInverseLaw(gain=AdaptiveGain(l0, linf, slope))
    lam = viSP_adaptive(l0, linf, slope, np.abs(e).max(axis=1))
    v, _ = law.twist(e, Lc, None)
    np.testing.assert_allclose(v, pinv_twist(lam, Lc, e), rtol=1e-10, atol=1e-12)


@FAST
@given(st.integers(0, 2**32 - 1), st.integers(1, 4), _floats(1e-2, 1.0), _floats(1e-2, 1.0))
def test_law_saturates(seed, B, max_lin, max_ang) -> None:
    Lc, _, e = random_system(seed, B, 10)
    law = PseudoInverseLaw(gain=ConstantGain(2.0), max_linear=max_lin, max_angular=max_ang)
    v, _ = law.twist(e, Lc, None)
    raw = pinv_twist(np.full(B, 2.0), Lc, e)
    lim = np.array([max_lin] * 3 + [max_ang] * 3)
    c = np.minimum(1.0, np.min(lim / np.abs(raw), axis=1))
    np.testing.assert_allclose(v, c[:, None] * raw, rtol=1e-10, atol=1e-12)


@FAST
@given(
    st.integers(0, 2**32 - 1),
    st.integers(1, 3),
    st.lists(st.booleans(), min_size=6, max_size=6).filter(any),
)
def test_law_dof_selection(seed, B, dof) -> None:
    Lc, _, e = random_system(seed, B, 9)
    law = PseudoInverseLaw(gain=ConstantGain(0.7), dof=tuple(dof))
    sel = np.array(dof)
    v, full = law.twist(e, Lc, None)
    assert np.all(v[:, ~sel] == 0.0)
    np.testing.assert_allclose(
        v[:, sel], pinv_twist(np.full(B, 0.7), Lc[:, :, sel], e), rtol=1e-10, atol=1e-12
    )
    assert full.all()


def test_law_translation_only_with_integer_dof() -> None:
    Lc, _, e = random_system(3, 2, 8)
    law = PseudoInverseLaw(gain=ConstantGain(0.5), dof=(1, 1, 1, 0, 0, 0))
    v, full = law.twist(e, Lc, None)
    np.testing.assert_array_equal(v[:, 3:], 0.0)
    np.testing.assert_allclose(v[:, :3], pinv_twist(np.full(2, 0.5), Lc[:, :, :3], e), rtol=1e-10)
    assert full.all()


def _two_point_L() -> tuple[np.ndarray, np.ndarray]:
    cam = UnifiedCamera.perspective(800.0, 800.0, 320.0, 240.0)
    X = np.array([[[0.1, -0.1, 1.0], [-0.2, 0.05, 1.3]]])
    m = cam.project_normalized(X)
    L = image_points_interaction(cam, m, np.linalg.norm(X, axis=-1))
    return L, np.array([[0.01, -0.02, 0.03, 0.005]])


def test_law_two_points_is_rank_deficient() -> None:
    L, e = _two_point_L()
    assert L.shape == (1, 4, 6)
    v, full = PseudoInverseLaw(gain=ConstantGain(0.5)).twist(e, L, None)
    assert not full[0]
    np.testing.assert_allclose(v, pinv_twist(np.array([0.5]), L, e), rtol=1e-10, atol=1e-14)
    # The minimum-norm solution of the consistent 4×6 system: v = −λ Lᵀ (L Lᵀ)⁻¹ e.
    np.testing.assert_allclose(v[0], -0.5 * L[0].T @ np.linalg.solve(L[0] @ L[0].T, e[0]), rtol=1e-10)
    # Restricting to four DOF that the two points do see makes it full rank again.
    _, full4 = PseudoInverseLaw(gain=ConstantGain(0.5), dof=(1, 1, 1, 0, 0, 1)).twist(e, L, None)
    assert full4[0]


def test_law_duplicated_columns_are_rank_deficient() -> None:
    Lc, _, e = random_system(11, 3, 10)
    Lc[1, :, 5] = Lc[1, :, 4]  # ωy and ωz indistinguishable in trial 1 only
    Lc[2, :, 0] = 0.0  # vx unobservable in trial 2
    v, full = PseudoInverseLaw(gain=ConstantGain(0.5)).twist(e, Lc, None)
    np.testing.assert_array_equal(full, [True, False, False])
    np.testing.assert_allclose(v, pinv_twist(np.full(3, 0.5), Lc, e), rtol=1e-10, atol=1e-13)
    assert v[1, 4] == pytest.approx(v[1, 5], rel=1e-10)  # minimum norm splits them equally
    assert abs(v[2, 0]) < 1e-13


def test_law_near_singular_follows_rcond() -> None:
    rng = np.random.default_rng(5)
    U, _ = np.linalg.qr(rng.standard_normal((10, 10)))
    V, _ = np.linalg.qr(rng.standard_normal((6, 6)))
    s = np.array([3.0, 2.0, 1.5, 1.0, 0.5, 1e-9 * 3.0])  # σmin/σmax = 1e-9 < rcond
    L = (U[:, :6] * s) @ V.T
    e = rng.standard_normal(10)
    v, full = PseudoInverseLaw(gain=ConstantGain(1.0)).twist(e[None], L[None], None)
    assert not full[0]
    np.testing.assert_allclose(v[0], -np.linalg.pinv(L, rcond=1e-6) @ e, rtol=1e-9)
    # The nearly-null direction is dropped, not amplified by 1/σmin.
    assert np.linalg.norm(v[0]) < 10 * np.linalg.norm(e)


def test_law_judges_rank_on_the_equilibrated_matrix() -> None:
    """One feature's rows 10⁷ times the others' (a ray near its P⊥): the law reports full rank
    and returns the least-squares twist; with ``equilibrate=False`` the raw threshold calls the
    same matrix singular."""
    rng = np.random.default_rng(4)
    L = rng.normal(size=(1, 40, 6))
    L[0, :2] *= 1e7
    e = rng.normal(size=(1, 40))
    v, full = PseudoInverseLaw(ConstantGain(0.5)).twist(e, L, None)
    assert full.all()
    np.testing.assert_allclose(v[0], -0.5 * np.linalg.lstsq(L[0], e[0], rcond=None)[0], rtol=1e-7)
    _, raw = PseudoInverseLaw(ConstantGain(0.5), equilibrate=False).twist(e, L, None)
    assert not raw.any()
