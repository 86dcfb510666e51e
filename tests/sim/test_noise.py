"""Counter-based Gaussian noise: reproducible per (seed, trial, k), and standard normal."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from omniservo.noise import gaussian

FAST = settings(max_examples=40, deadline=None)
seeds = st.integers(0, 2**63 - 1)
trial_ids = st.integers(0, 10**9)
iterations = st.integers(0, 10**6)
shapes = st.lists(st.integers(1, 5), min_size=0, max_size=3).map(tuple)


@FAST
@given(seeds, st.lists(trial_ids, min_size=1, max_size=20), iterations, shapes)
def test_deterministic_and_shaped(seed, trials, k, shape) -> None:
    t = np.array(trials, dtype=np.int64)
    a = gaussian(seed, t, k, shape)
    b = gaussian(seed, t.copy(), k, shape)
    assert a.shape == (len(trials), *shape) and a.dtype == np.float64
    np.testing.assert_array_equal(a, b)
    assert np.isfinite(a).all()


@settings(max_examples=15, deadline=None)
@given(seeds, iterations, st.permutations(list(range(1000))))
def test_independent_of_batch_composition(seed, k, order) -> None:
    shape = (4, 2)
    alone = gaussian(seed, np.array([7]), k, shape)[0]
    full = gaussian(seed, np.arange(1000), k, shape)
    shuffled = gaussian(seed, np.array(order), k, shape)
    np.testing.assert_array_equal(full[7], alone)
    np.testing.assert_array_equal(shuffled[order.index(7)], alone)
    np.testing.assert_array_equal(shuffled, full[order])  # every trial, not only 7
    # Trials that stopped (dropped from the batch) do not shift the others.
    survivors = np.array([3, 7, 500, 999])
    np.testing.assert_array_equal(gaussian(seed, survivors, k, shape), full[survivors])


@FAST
@given(seeds, trial_ids, iterations)
def test_different_seed_trial_iteration_differ(seed, trial, k) -> None:
    shape = (8, 2)
    base = gaussian(seed, np.array([trial]), k, shape)
    others = [
        gaussian(seed ^ 1, np.array([trial]), k, shape),
        gaussian(seed, np.array([trial + 1]), k, shape),
        gaussian(seed, np.array([trial]), k + 1, shape),
        gaussian((seed + 1) % 2**63, np.array([trial]), k, shape),
    ]
    for o in others:
        assert not np.any(o == base)  # 16 continuous samples: no coincidence at all


def test_standard_normal_statistics() -> None:
    """~1e6 samples across trials and iterations; tolerances are 5σ of each estimator."""
    B, K, shape = 500, 4, (250, 2)
    z = np.concatenate([gaussian(12345, np.arange(B), k, shape).reshape(-1) for k in range(K)])
    n = z.size
    assert n == 1_000_000
    assert np.isfinite(z).all()
    assert abs(z.mean()) < 5.0 / np.sqrt(n)  # sd(mean) = 1/√n
    assert abs(z.std() - 1.0) < 5.0 / np.sqrt(2.0 * n)  # sd(std) ≈ 1/√(2n)
    assert abs(stats.skew(z)) < 5.0 * np.sqrt(6.0 / n)
    assert abs(stats.kurtosis(z)) < 5.0 * np.sqrt(24.0 / n)
    tail = np.mean(np.abs(z) > 3.0)
    p3 = 2.0 * stats.norm.sf(3.0)
    assert abs(tail - p3) < 5.0 * np.sqrt(p3 * (1.0 - p3) / n)
    assert stats.kstest(z, "norm", method="asymp").pvalue > 1e-4  # fixed seed: deterministic


def test_no_correlation_between_streams() -> None:
    """Neighbouring trials, iterations, seeds and the two Box–Muller halves are uncorrelated."""
    shape = (1000, 2)
    tol = 5.0 / np.sqrt(200 * 2000)  # sd of a sample correlation ≈ 1/√n
    a = gaussian(0, np.arange(200), 0, shape).reshape(-1)
    pairs = {
        "next trial": gaussian(0, np.arange(1, 201), 0, shape).reshape(-1),
        "next iteration": gaussian(0, np.arange(200), 1, shape).reshape(-1),
        "next seed": gaussian(1, np.arange(200), 0, shape).reshape(-1),
    }
    for name, b in pairs.items():
        assert abs(np.corrcoef(a, b)[0, 1]) < tol, name
    z = gaussian(0, np.arange(200), 0, shape).reshape(200, -1)
    half = z.shape[1] // 2  # cos and sin of the same (u1, u2)
    assert abs(np.corrcoef(z[:, :half].ravel(), z[:, half:].ravel())[0, 1]) < tol
    # Squares too: r cos θ and r sin θ share r, so dependence would show here first.
    assert abs(np.corrcoef(z[:, :half].ravel() ** 2, z[:, half:].ravel() ** 2)[0, 1]) < tol * 1.5


@pytest.mark.parametrize("shape", [(), (1,), (3,), (5, 2), (2, 3, 3)])
def test_odd_and_empty_shapes(shape) -> None:
    z = gaussian(3, np.array([0, 1]), 2, shape)
    assert z.shape == (2, *shape)
    assert np.isfinite(z).all()
    assert gaussian(3, np.array([], dtype=np.int64), 2, shape).shape == (0, *shape)
