"""linalg.lstsq against NumPy's SVD pseudo-inverse, on systems built with known singular values."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from omniservo.linalg import equilibrated_rank, lstsq

RCOND = 1e-6
EPS = np.finfo(float).eps
FAST = settings(max_examples=60, deadline=None)


def _floats(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


def orthonormal(rng: np.random.Generator, k: int) -> np.ndarray:
    Q, R = np.linalg.qr(rng.standard_normal((k, k)))
    return Q * np.sign(np.diag(R))


def with_singular_values(rng: np.random.Generator, m: int, n: int, s: np.ndarray) -> tuple:
    """``A = U diag(s) Vᵀ`` (m × n, len(s) = min(m, n)) and its right singular vectors V (n × n)."""
    k = min(m, n)
    U, V = orthonormal(rng, m)[:, :k], orthonormal(rng, n)
    return (U * s) @ V[:, :k].T, V


def ref(A: np.ndarray, b: np.ndarray, rcond: float = RCOND) -> np.ndarray:
    return np.linalg.pinv(A, rcond=rcond) @ b


def assert_close_vec(x: np.ndarray, expected: np.ndarray, rel: float) -> None:
    err = np.linalg.norm(x - expected)
    assert err <= rel * max(np.linalg.norm(expected), 1e-300), (
        f"relative error {err / np.linalg.norm(expected):.2e}"
    )


dims = st.integers(1, 6).flatmap(lambda n: st.tuples(st.integers(n, n + 6), st.just(n)))
seeds = st.integers(0, 2**32 - 1)


# ----------------------------------------------------------------------------- well-conditioned
@FAST
@given(seeds, st.integers(1, 20), dims, _floats(-3.0, 3.0))
def test_well_conditioned_matches_pinv(seed, B, mn, log_scale) -> None:
    m, n = mn
    rng = np.random.default_rng(seed)
    scale = 10.0**log_scale
    As, svals = [], []
    for _ in range(B):
        s = np.sort(rng.uniform(1.0, 100.0, n))[::-1] * scale  # κ ≤ 100
        As.append(with_singular_values(rng, m, n, s)[0])
        svals.append(s)
    A, b = np.array(As), rng.standard_normal((B, m))
    x, rank, ratio = lstsq(A, b)
    assert x.shape == (B, n) and rank.shape == (B,) and ratio.shape == (B,)
    np.testing.assert_array_equal(rank, n)
    for i in range(B):
        # the least-squares perturbation bound: ‖Δx‖ ≲ ε (κ ‖x‖ + κ² ‖r‖/‖A‖); a b nearly
        # orthogonal to the range of A has a tiny x and an error set by the residual term
        expected = ref(A[i], b[i])
        kappa = svals[i][0] / svals[i][-1]
        residual = np.linalg.norm(b[i] - A[i] @ expected)
        err = np.linalg.norm(x[i] - expected)
        assert err <= 1e-10 * (np.linalg.norm(expected) + kappa * residual / svals[i][0]), err
        true = svals[i][-1] / svals[i][0]
        assert RCOND < ratio[i] <= true * (1 + 1e-10)  # a certified lower bound above rcond


@pytest.mark.parametrize("kappa", [1e2, 1e3, 1e4, 1e5, 5e5])
def test_ill_conditioned_above_rcond_is_accurate(kappa: float) -> None:
    """Full rank under rcond, κ = σmax/σmin up to ~1/rcond, consistent systems b = A x₀.

    The docstring promises the thresholded pseudo-inverse "to round-off". A backward-stable
    solver (NumPy's SVD pinv) reaches ‖x − x₀‖/‖x₀‖ ~ κ·ε on a consistent system; we allow
    1000·κ·ε. The normal equations lose κ²·ε instead.
    """
    rng = np.random.default_rng(int(kappa))
    worst, worst_ref = 0.0, 0.0
    for _ in range(20):
        s = np.geomspace(1.0, 1.0 / kappa, 6)
        A, _ = with_singular_values(rng, 8, 6, s)
        x0 = rng.standard_normal(6)
        x, rank, _ = lstsq(A, A @ x0)
        assert rank == 6
        worst = max(worst, np.linalg.norm(x - x0) / np.linalg.norm(x0))
        worst_ref = max(worst_ref, np.linalg.norm(ref(A, A @ x0) - x0) / np.linalg.norm(x0))
    assert worst_ref <= 1e3 * kappa * EPS  # the reference itself meets the bound
    assert worst <= 1e3 * kappa * EPS, f"κ={kappa:.0e}: error {worst:.1e} vs pinv's {worst_ref:.1e}"


# ----------------------------------------------------------------------------- rank-deficient
@st.composite
def deficient(draw: st.DrawFn) -> tuple:
    n = draw(st.integers(1, 6))
    m = draw(st.integers(1, 10))
    r = draw(st.integers(0, min(m, n) if m < n else n - 1))  # rank < n
    return m, n, r


@FAST
@given(seeds, deficient())
def test_rank_deficient_is_minimum_norm(seed, mnr) -> None:
    m, n, r = mnr
    rng = np.random.default_rng(seed)
    k = min(m, n)
    s = np.zeros(k)
    s[:r] = np.sort(rng.uniform(1.0, 50.0, r))[::-1]
    A, V = with_singular_values(rng, m, n, s)
    b = rng.standard_normal(m)
    x, rank, ratio = lstsq(A, b)
    assert rank == r
    assert ratio == pytest.approx(s[-1] / s[0] if r else 0.0, abs=1e-12)  # exact σmin/σmax (SVD)
    assert_close_vec(x, ref(A, b), 1e-10) if r else np.testing.assert_array_equal(x, 0.0)
    # Independent characterisation of A⁺b: least squares (Aᵀ(Ax − b) = 0) and no component in
    # the null space of A (spanned by the right singular vectors r…n).
    scale = np.linalg.norm(A) * np.linalg.norm(b) + 1e-300
    assert np.linalg.norm(A.T @ (A @ x - b)) <= 1e-12 * max(scale, 1.0)
    assert np.linalg.norm(V[:, r:].T @ x) <= 1e-12 * max(np.linalg.norm(x), 1e-300) + 1e-15


def test_underdetermined_is_minimum_norm() -> None:
    rng = np.random.default_rng(1)
    A, b = rng.standard_normal((4, 6)), rng.standard_normal(4)  # two image points, six DOF
    x, rank, _ = lstsq(A, b)
    assert rank == 4
    np.testing.assert_allclose(x, A.T @ np.linalg.solve(A @ A.T, b), rtol=1e-10)


def test_zero_matrix() -> None:
    x, rank, ratio = lstsq(np.zeros((3, 8, 6)), np.ones((3, 8)))
    np.testing.assert_array_equal(x, 0.0)
    np.testing.assert_array_equal(rank, 0)
    np.testing.assert_array_equal(ratio, 0.0)


# ----------------------------------------------------------------------------- near-singular
@FAST
@given(seeds, dims, st.data())
def test_near_singular_falls_back_to_svd(seed, mn, data) -> None:
    m, n = mn
    rng = np.random.default_rng(seed)
    n_small = data.draw(st.integers(1, n), label="singular values below rcond")
    big = np.sort(rng.uniform(1.0, 10.0, n - n_small))[::-1]
    tiny_rel = data.draw(st.lists(_floats(-13.0, -6.5), min_size=n_small, max_size=n_small))
    smax = big[0] if len(big) else 1.0
    s = np.concatenate([big, smax * 10.0 ** np.sort(tiny_rel)[::-1]])
    if not len(big):
        s[0] = smax  # the largest one defines the scale
    A, V = with_singular_values(rng, m, n, s)
    b = rng.standard_normal(m)
    x, rank, ratio = lstsq(A, b)
    expected_rank = int(np.sum(s > RCOND * s[0]))
    assert rank == expected_rank
    assert ratio == pytest.approx(s[-1] / s[0], rel=1e-3, abs=1e-15)  # exact (SVD) ratio
    assert_close_vec(x, ref(A, b), 1e-9)
    # The dropped directions carry nothing (not 1/σ amplification).
    assert np.linalg.norm(V[:, expected_rank:].T @ x) <= 1e-8 * np.linalg.norm(x)


# ----------------------------------------------------------------------------- non-finite
def _good_batch(rng: np.random.Generator, B: int, m: int = 8, n: int = 6) -> np.ndarray:
    return np.array([with_singular_values(rng, m, n, rng.uniform(1.0, 5.0, n))[0] for _ in range(B)])


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_nonfinite_matrix_entry_is_isolated(bad: float) -> None:
    rng = np.random.default_rng(2)
    A, b = _good_batch(rng, 6), rng.standard_normal((6, 8))
    A[1, 3, 2] = bad
    A[4, :, :] = bad  # a whole entry
    x, rank, ratio = lstsq(A, b)
    for i in (1, 4):
        assert rank[i] == 0 and ratio[i] == 0.0
        assert np.isnan(x[i]).all()
    good = [0, 2, 3, 5]
    assert np.isfinite(x[good]).all()
    np.testing.assert_array_equal(rank[good], 6)
    x_alone, _, _ = lstsq(A[good], b[good])
    np.testing.assert_array_equal(x[good], x_alone)
    for i in good:
        assert_close_vec(x[i], ref(A[i], b[i]), 1e-10)


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_nonfinite_right_hand_side_is_isolated(bad: float) -> None:
    """The docstring sends non-finite systems to the SVD branch, which reports rank 0 and NaN."""
    rng = np.random.default_rng(3)
    A, b = _good_batch(rng, 4), rng.standard_normal((4, 8))
    b[2, 5] = bad
    x, rank, _ = lstsq(A, b)
    assert np.isnan(x[2]).all()
    assert rank[2] == 0, f"rank {rank[2]} reported for a system with a non-finite right-hand side"
    good = [0, 1, 3]
    np.testing.assert_array_equal(rank[good], 6)
    for i in good:
        assert_close_vec(x[i], ref(A[i], b[i]), 1e-10)


# ----------------------------------------------------------------------------- shapes
@pytest.mark.parametrize("batch", [(), (1,), (5,), (2, 3), (2, 1, 4)])
@pytest.mark.parametrize(("m", "n"), [(8, 6), (3, 2), (4, 6)])
def test_leading_batch_shapes(batch, m, n) -> None:
    rng = np.random.default_rng(len(batch) * 100 + m)
    A = rng.standard_normal((*batch, m, n))
    b = rng.standard_normal((*batch, m))
    x, rank, ratio = lstsq(A, b)
    assert x.shape == (*batch, n) and rank.shape == batch and ratio.shape == batch
    for idx in np.ndindex(*batch):
        assert_close_vec(x[idx], ref(A[idx], b[idx]), 1e-9)
        assert rank[idx] == np.linalg.matrix_rank(A[idx])


def test_right_hand_side_broadcasts() -> None:
    rng = np.random.default_rng(4)
    A, b = rng.standard_normal((2, 3, 8, 6)), rng.standard_normal(8)
    x, _, _ = lstsq(A, b)
    assert x.shape == (2, 3, 6)
    for idx in np.ndindex(2, 3):
        assert_close_vec(x[idx], ref(A[idx], b), 1e-10)


# ----------------------------------------------------------------------------- mixed batch
def _mixed_entries(rng: np.random.Generator) -> list[tuple[str, np.ndarray, np.ndarray, int]]:
    m, n = 8, 6
    out = []
    for _ in range(3):
        A, _ = with_singular_values(rng, m, n, rng.uniform(1.0, 10.0, n))
        out.append(("well", A, rng.standard_normal(m), n))
    A, _ = with_singular_values(rng, m, n, np.array([5.0, 4.0, 3.0, 0.0, 0.0, 0.0]))
    out.append(("rank3", A, rng.standard_normal(m), 3))
    A = rng.standard_normal((m, n))
    A[:, 5] = A[:, 1]
    out.append(("duplicated column", A, rng.standard_normal(m), 5))
    A, _ = with_singular_values(rng, m, n, np.array([5.0, 4.0, 3.0, 2.0, 1.0, 5e-9]))
    out.append(("near-singular", A, rng.standard_normal(m), 5))
    out.append(("zero", np.zeros((m, n)), rng.standard_normal(m), 0))
    A = rng.standard_normal((m, n))
    A[0, 0] = np.nan
    out.append(("nan", A, rng.standard_normal(m), 0))
    A = rng.standard_normal((m, n))
    A[7, 3] = np.inf
    out.append(("inf", A, rng.standard_normal(m), 0))
    return out


@settings(max_examples=30, deadline=None)
@given(seeds, st.permutations(list(range(9))))
def test_mixed_batch(seed, order) -> None:
    entries = [_mixed_entries(np.random.default_rng(seed))[i] for i in order]
    A = np.array([e[1] for e in entries])
    b = np.array([e[2] for e in entries])
    x, rank, _ = lstsq(A, b)
    for i, (kind, Ai, bi, r) in enumerate(entries):
        assert rank[i] == r, kind
        xi, ri, _ = lstsq(Ai[None], bi[None])
        assert ri[0] == r, kind
        if kind in ("nan", "inf"):
            assert np.isnan(x[i]).all(), kind
            continue
        np.testing.assert_allclose(x[i], xi[0], rtol=1e-13, atol=1e-15, err_msg=kind)
        if kind == "zero":
            np.testing.assert_array_equal(x[i], 0.0)
        else:
            assert_close_vec(x[i], ref(Ai, bi), 1e-10)


# ----------------------------------------------------------------------------- equilibrated rank
@FAST
@given(seeds, st.integers(12, 40), st.integers(1, 6), _floats(7.0, 9.0))
def test_one_long_row_is_not_a_rank_loss_after_equilibration(seed, m, n, log_scale) -> None:
    """A well-conditioned system with one row of norm 10⁷–10⁹ (the others' are ~1): the raw threshold
    drops the directions the other rows fix, the equilibrated judgement keeps full rank and
    the solution is the plain least-squares one (NumPy's, no singular value dropped)."""
    rng = np.random.default_rng(seed)
    A = with_singular_values(rng, m, n, rng.uniform(1.0, 3.0, n))[0]
    A[0] *= 10.0**log_scale / np.linalg.norm(A[0])
    b = rng.standard_normal(m)
    _, raw_rank, _ = lstsq(A, b)
    x, rank, ratio = lstsq(A, b, equilibrate=True)
    if n > 1:
        assert raw_rank < n
    assert rank == n and ratio > 1e-4
    expected = np.linalg.lstsq(A, b, rcond=None)[0]
    assert_close_vec(x, expected, 1e-7)


@FAST
@given(seeds, st.integers(8, 40), st.integers(2, 6), _floats(0.0, 9.0))
def test_a_true_rank_loss_survives_equilibration(seed, m, n, log_scale) -> None:
    """Rank n − 1 (a column repeated) stays rank-deficient whatever the row scales."""
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((m, n))
    A[:, -1] = A[:, 0]
    A *= 10.0 ** rng.uniform(0.0, log_scale, (m, 1))
    b = rng.standard_normal(m)
    x_raw, rank_raw, _ = lstsq(A, b)
    x, rank, _ = lstsq(A, b, equilibrate=True)
    assert rank == rank_raw == n - 1
    np.testing.assert_array_equal(x, x_raw)


def test_equilibrated_rank_hand_worked() -> None:
    """diag(1e8, 1) stacked over (1, 1): raw σ ratio ~1e-8, equilibrated rows (1, 0), (0, 1),
    (1/√2, 1/√2) give σ = √2, 1, i.e. ratio 1/√2."""
    A = np.array([[[1e8, 0.0], [0.0, 1.0], [1.0, 1.0]]])
    rank, ratio = equilibrated_rank(A)
    assert rank[0] == 2
    assert ratio[0] == pytest.approx(1 / np.sqrt(2), rel=1e-12)
    _, raw, raw_ratio = lstsq(A, np.ones((1, 3)))
    assert raw[0] == 1 and raw_ratio[0] < 1e-7
