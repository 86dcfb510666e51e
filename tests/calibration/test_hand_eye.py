"""Hand-eye calibration: accuracy on rendered views of a Panda through a fisheye and a
paracatadioptric camera, exactness on noise-free data, degenerate and weak motion sets."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from omniservo.calibration import METHODS, HandEyeError, HandEyeWarning, calibrate_hand_eye, check_motions
from omniservo.calibration.hand_eye import MIN_ROTATION_DEG, WEAK_ROTATION_DEG, ray_residuals
from omniservo.geometry import exp_so3, inverse, pose_to_matrix, rotation_angle
from tests.calibration.conftest import NOISE_PX, board, dataset

MODES = ("eye_in_hand", "eye_to_hand")


def errors(X: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    """Rotation (degrees) and translation (metres) of ``truth⁻¹ X``."""
    E = inverse(truth) @ X
    return float(np.degrees(rotation_angle(E[:3, :3]))), float(np.linalg.norm(E[:3, 3]))


# ----------------------------------------------------------------------------- rendered views
@pytest.mark.parametrize("camera", ["fisheye", "paracatadioptric"])
@pytest.mark.parametrize("mode", MODES)
def test_rendered_views_give_X_to_a_tenth_of_a_degree_and_a_millimetre(camera: str, mode: str) -> None:
    ds = dataset(camera, mode)
    assert ds.views.ok.all(), ds.views.messages
    assert len(ds.images) == ds.bMe.shape[0] >= 15
    # the detected corners carry the added noise: 0.5 px per coordinate, RMS about 0.71 px
    truth = ds.camera.project(board().corners_o @ np.swapaxes(ds.cMo_true[:, :3, :3], -1, -2)
                              + ds.cMo_true[:, None, :3, 3])  # fmt: skip
    rms = np.sqrt(np.mean(np.sum((ds.views.pixels - truth) ** 2, -1)))
    assert 0.6 < rms < 0.8
    r = calibrate_hand_eye(
        ds.bMe, ds.views.cMo, mode=mode, rays=ds.views.rays, points=board().corners_o, camera=ds.camera
    )
    rot, tr = errors(r.X, ds.X_true)
    assert rot <= 0.1 and tr <= 1e-3, (rot, tr)
    trot, ttr = errors(r.target, ds.target_true)
    assert trot <= 0.25 and ttr <= 2e-3, (trot, ttr)  # the target pose: not a criterion, but close
    assert r.method.endswith("+rays")
    # the residuals are the noise: RMS over the views close to √2 · 0.5 px
    assert 0.6 < np.sqrt(np.mean(r.view_rms_px**2)) < 0.8
    assert r.pair_rotation_deg.shape == (ds.bMe.shape[0] - 1,)
    # the refinement improves on OpenCV's closed form
    assert errors(r.initial, ds.X_true)[0] > rot


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("method", METHODS)
def test_noise_free_views_give_the_truth(mode: str, method: str) -> None:
    ds = dataset("fisheye", mode, images=False, noise_px=0.0)
    r = calibrate_hand_eye(
        ds.bMe, ds.views.cMo, mode=mode, method=method, rays=ds.views.rays, points=board().corners_o,
        camera=ds.camera,
    )  # fmt: skip
    assert np.abs(r.X - ds.X_true).max() < 1e-6
    assert np.abs(r.target - ds.target_true).max() < 1e-6
    assert np.abs(r.initial - ds.X_true).max() < 1e-6 or method == "ANDREFF"
    assert (
        r.view_rms_px.max() < 1e-6 and r.pair_rotation_deg.max() < 1e-6 and r.pair_translation_m.max() < 1e-9
    )
    assert r.warnings == ()


# ----------------------------------------------------------------------------- exact synthetic data
def random_rotations(rng: np.random.Generator, n: int, max_angle: float) -> np.ndarray:
    axes = rng.normal(size=(n, 3))
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    return exp_so3(axes * rng.uniform(0.2 * max_angle, max_angle, (n, 1)))


def synthetic(seed: int, mode: str, n: int = 8, max_angle: float = 0.8) -> tuple[np.ndarray, ...]:
    """Exact ``bMe, cMo`` of ``n`` random views and the truth ``X, T``."""
    rng = np.random.default_rng(seed)
    X = pose_to_matrix(np.concatenate([rng.uniform(-0.2, 0.2, 3), rng.uniform(-3, 3, 3)]))
    T = pose_to_matrix(np.concatenate([rng.uniform(-1, 1, 3), rng.uniform(-3, 3, 3)]))
    bMe = np.broadcast_to(np.eye(4), (n, 4, 4)).copy()
    bMe[:, :3, :3] = random_rotations(rng, n, max_angle)
    bMe[:, :3, 3] = rng.uniform(-0.5, 0.5, (n, 3))
    cMo = inverse(X)[None] @ inverse(bMe) @ T if mode == "eye_in_hand" else inverse(X)[None] @ bMe @ T
    return bMe, cMo, X, T


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31), mode=st.sampled_from(MODES), method=st.sampled_from(METHODS))
def test_exact_motions_give_X_and_the_target_pose(seed: int, mode: str, method: str) -> None:
    bMe, cMo, X, T = synthetic(seed, mode)
    r = calibrate_hand_eye(bMe, cMo, mode=mode, method=method)
    assert np.abs(r.X - X).max() < 1e-7
    assert np.abs(r.target - T).max() < 1e-7
    assert r.pair_rotation_deg.max() < 1e-6 and r.view_translation_m.max() < 1e-7
    assert np.isnan(r.view_rms_deg).all() and r.method == method


@settings(max_examples=50, deadline=None)
@given(seed=st.integers(0, 2**31))
def test_the_ray_residual_has_the_angle_between_the_rays_as_its_norm(seed: int) -> None:
    rng = np.random.default_rng(seed)
    P = rng.normal(size=(7, 3))
    cMo = pose_to_matrix(rng.normal(size=(1, 6)))
    x = rng.normal(size=(1, 7, 3))
    x /= np.linalg.norm(x, axis=-1, keepdims=True)
    x[0, 3] = np.nan  # unseen: no residual
    Y = P @ cMo[0, :3, :3].T + cMo[0, :3, 3]
    y = Y / np.linalg.norm(Y, axis=-1, keepdims=True)
    angle = np.arccos(np.clip(np.sum(x[0] * y, -1), -1, 1))
    r = ray_residuals(cMo, x, P)
    seen = np.arange(7) != 3
    np.testing.assert_allclose(np.linalg.norm(r[0], axis=-1)[seen], angle[seen], atol=1e-7)
    assert (r[0, 3] == 0).all()
    assert np.abs(np.sum(r[0] * x[0], -1)[seen]).max() < 1e-12  # tangent to the measured ray


# ----------------------------------------------------------------------------- degenerate motions
def translations_only(n: int = 10) -> np.ndarray:
    rng = np.random.default_rng(1)
    bMe = np.broadcast_to(pose_to_matrix([0.4, 0.0, 0.5, np.pi, 0.0, 0.0]), (n, 4, 4)).copy()
    bMe[:, :3, 3] += rng.uniform(-0.2, 0.2, (n, 3))
    return bMe


def test_pure_translations_are_refused() -> None:
    bMe = translations_only()
    cMo = inverse(bMe)  # any target poses: the check is on the motions
    with pytest.raises(HandEyeError, match="pure translations"):
        calibrate_hand_eye(bMe, cMo)
    with pytest.raises(HandEyeError, match="pure translations"):
        check_motions(bMe, "eye_to_hand")


@pytest.mark.parametrize("side", ["flange", "base"])
def test_rotations_about_one_axis_are_refused(side: str) -> None:
    n = 12
    bMe = translations_only(n)
    R = exp_so3(np.outer(np.linspace(-0.6, 0.6, n), [0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8]))
    if side == "flange":  # one wrist joint turning: one axis in the flange frame
        bMe[:, :3, :3] = bMe[:, :3, :3] @ R
        mode = "eye_in_hand"
    else:  # the first joint turning: one axis in the base frame
        bMe[:, :3, :3] = R @ bMe[:, :3, :3]
        mode = "eye_to_hand"
    X = pose_to_matrix([0.05, 0.0, 0.1, 0.1, 0.2, 0.3])
    cMo = inverse(X)[None] @ (inverse(bMe) if mode == "eye_in_hand" else bMe)
    with pytest.raises(HandEyeError, match="one rotation axis"):
        calibrate_hand_eye(bMe, cMo, mode=mode)


def test_tiny_rotations_are_refused_and_small_ones_warned() -> None:
    rng = np.random.default_rng(4)
    for largest, outcome in ((0.8 * MIN_ROTATION_DEG, "error"), (0.6 * WEAK_ROTATION_DEG, "warning")):
        bMe = translations_only(10)
        axes = rng.normal(size=(10, 3))
        axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
        bMe[:, :3, :3] = bMe[:, :3, :3] @ exp_so3(axes * np.radians(largest) / 2.0)
        X = pose_to_matrix([0.05, 0.0, 0.1, 0.1, 0.2, 0.3])
        cMo = inverse(X)[None] @ inverse(bMe)
        if outcome == "error":
            with pytest.raises(HandEyeError, match="rotations too small"):
                calibrate_hand_eye(bMe, cMo)
        else:
            with pytest.warns(HandEyeWarning, match="weak motions"):
                r = calibrate_hand_eye(bMe, cMo)
            assert any("weak motions" in w for w in r.warnings)
            assert np.abs(r.X - X).max() < 1e-6  # exact data: still solvable


def test_nearly_one_axis_is_warned() -> None:
    n = 12
    bMe = translations_only(n)
    tilt = exp_so3(np.array([[np.radians(0.5), 0.0, 0.0]]))[0]  # every other axis 0.5° off z
    R = exp_so3(np.outer(np.linspace(-0.6, 0.6, n), [0.0, 0.0, 1.0]))
    R[::2] = tilt @ R[::2] @ tilt.T
    bMe[:, :3, :3] = bMe[:, :3, :3] @ R
    notes = check_motions(bMe)
    assert len(notes) == 1 and "of one axis" in notes[0]
    X = pose_to_matrix([0.05, 0.0, 0.1, 0.1, 0.2, 0.3])
    with pytest.warns(HandEyeWarning, match="of one axis"):
        calibrate_hand_eye(bMe, inverse(X)[None] @ inverse(bMe))


def test_too_few_views_and_bad_inputs_are_refused() -> None:
    bMe, cMo, _, _ = synthetic(0, "eye_in_hand", n=2)
    with pytest.raises(HandEyeError, match="at least 3 views"):
        calibrate_hand_eye(bMe, cMo)
    bMe, cMo, _, _ = synthetic(0, "eye_in_hand", n=5)
    with pytest.raises(HandEyeError, match=r"cMo: expected 5 poses"):
        calibrate_hand_eye(bMe, cMo[:4])
    with pytest.raises(HandEyeError, match="method: expected one of"):
        calibrate_hand_eye(bMe, cMo, method="SHAH")
    with pytest.raises(HandEyeError, match="mode: expected one of"):
        calibrate_hand_eye(bMe, cMo, mode="eye_on_hand")  # type: ignore[arg-type]
    bad = bMe.copy()
    bad[2, 0, 0] = np.nan
    with pytest.raises(HandEyeError, match="bMe: view 2 is not a finite rigid transform"):
        calibrate_hand_eye(bad, cMo)
    with pytest.raises(HandEyeError, match="give both"):
        calibrate_hand_eye(bMe, cMo, rays=np.zeros((5, 4, 3)))


def test_views_in_the_wrong_order_are_warned() -> None:
    bMe, cMo, _, _ = synthetic(7, "eye_in_hand", n=10)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        r = calibrate_hand_eye(bMe, cMo[::-1])
    assert any("inconsistent poses" in str(w.message) for w in caught)
    assert r.pair_rotation_deg.max() > 1.0


def test_noise_level_is_what_the_data_set_adds() -> None:
    ds = dataset("paracatadioptric", "eye_in_hand", images=False)
    truth = ds.camera.project(board().corners_o @ np.swapaxes(ds.cMo_true[:, :3, :3], -1, -2)
                              + ds.cMo_true[:, None, :3, 3])  # fmt: skip
    d = ds.views.pixels - truth
    assert abs(d.std() - NOISE_PX) < 0.05 and abs(d.mean()) < 0.05
