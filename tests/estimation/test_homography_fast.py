"""The compiled homography pass gives the reference estimator's H and status: exact on noise-free
scenes (against the true H and the reference), the reference's own result wherever it does not
certify a trial (noise, degeneracies, masks), identical statuses throughout."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from omniservo.estimation import Status, estimate_homography, normalize_homography
from omniservo.estimation.homography_fast import estimate_homography_fast
from tests.estimation.test_homography_estimation import (
    angular_noise,
    cap_directions,
    line_scene,
    plane_scene,
    random_unit,
)

seeds = st.integers(0, 2**32 - 1)


def batch_of(rng: np.random.Generator, n: int, trials: int, cross: bool = False) -> tuple:
    """``trials`` current views ``(B, n, 3)`` of one reference set ``(n, 3)``, and the true Hs."""
    for _ in range(50):  # reference rays that some camera poses see well-conditioned
        m = random_unit(rng)
        u = cap_directions(rng, m, n, np.radians(80.0))
        xs, Hs = [], []
        try:
            for _ in range(trials):  # same reference rays and plane normal, new distance and camera
                x, xr, H = plane_scene(rng, n, normal=m, directions=u, cross=cross)
                xs.append(x)
                Hs.append(H)
        except AssertionError:
            continue
        return np.array(xs), xr, np.array(Hs)
    raise AssertionError("could not draw a batch of well-conditioned scenes")


@settings(max_examples=30, deadline=None)
@given(seeds, st.integers(4, 12), st.booleans())
def test_noise_free_batch_is_exact_and_equals_the_reference(seed: int, n: int, cross: bool) -> None:
    rng = np.random.default_rng(seed)
    x, xr, H_true = batch_of(rng, n, 6, cross)
    H, status, fallback = estimate_homography_fast(x, xr)
    ref = estimate_homography(x, xr)
    np.testing.assert_array_equal(status, ref.status)
    expect = Status.NEGATIVE_DET if cross else Status.OK
    assert (status == expect).all()
    scale = np.abs(ref.H).max(axis=(1, 2), keepdims=True)
    np.testing.assert_allclose(H / scale, ref.H / scale, rtol=0, atol=1e-10)
    truth = normalize_homography(H_true, x, xr)
    np.testing.assert_allclose(H / scale, truth / scale, rtol=0, atol=1e-9)
    assert not fallback.any()  # a noise-free well-conditioned scene is certified


def test_noisy_rays_get_the_reference_result_exactly() -> None:
    rng = np.random.default_rng(3)
    x, xr, _ = batch_of(rng, 8, 20)
    x = angular_noise(rng, x, 1e-3)
    H, status, fallback = estimate_homography_fast(x, xr)
    ref = estimate_homography(x, xr)
    assert fallback.all()
    np.testing.assert_array_equal(H, ref.H)
    np.testing.assert_array_equal(status, ref.status)


def test_degenerate_trials_have_the_reference_status() -> None:
    rng = np.random.default_rng(11)
    x, xr, _ = batch_of(rng, 7, 5)
    mask = np.ones((5, 7), dtype=bool)
    mask[1, :4] = False  # 3 points left: too few
    x = x.copy()
    x[2, [0, 1, 2]] = x[2, [3, 3, 3]]  # repeated rays
    x[3, 5] = np.nan  # dropped, 6 left: fine
    lx, lxr = line_scene(rng, 7)
    cases = [
        (x, xr, mask),
        (lx[None], lxr, None),  # on one great circle
        (random_unit(rng, (40, 7)), xr, None),  # unrelated rays: some ill-conditioned
    ]
    seen = set()
    for xs, refs, m in cases:
        H, status, fallback = estimate_homography_fast(xs, refs, mask=m)
        ref = estimate_homography(xs, refs, mask=m)
        np.testing.assert_array_equal(status, ref.status)
        certified = ~fallback
        np.testing.assert_array_equal(H[fallback], ref.H[fallback])
        assert (ref.status[certified] & ~np.int8(Status.NEGATIVE_DET) == 0).all()
        seen |= set(ref.status[fallback].tolist())
    assert {Status.TOO_FEW_PAIRS, Status.COLLINEAR, Status.ILL_CONDITIONED} <= seen


def test_bad_shapes_are_reported() -> None:
    with pytest.raises(ValueError, match=r"\(B, N, 3\)"):
        estimate_homography_fast(np.zeros((2, 5, 3)), np.zeros((4, 3)))
