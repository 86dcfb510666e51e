"""Camera rigs and the generalised ray camera: what they measure, checked against direct geometry."""

from __future__ import annotations

import hypothesis.extra.numpy as hnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from omniservo.cameras.generalised import GeneralisedCamera
from omniservo.cameras.rig import CameraRig
from omniservo.cameras.unified import UnifiedCamera
from omniservo.features.points import RigPoints, image_points_interaction, sphere_points_interaction
from omniservo.geometry import exp_se3, inverse, pose_to_matrix, transform_points, twist_transform
from omniservo.noise import Noise

PIN = UnifiedCamera.perspective(500.0, 500.0, 320.0, 240.0, width=640, height=480)
FISH = UnifiedCamera(300.0, 300.0, 320.0, 320.0, xi=1.5, width=640, height=640)


def _rig() -> CameraRig:
    return CameraRig.from_poses(
        [PIN, FISH, PIN],
        [[0.0, 0.0, 0.1, 0.0, 0.0, 0.0], [0.1, 0.0, -0.05, 0.0, 2.0, 0.0], [-0.1, 0.05, 0.0, 0.3, -1.5, 0.1]],
    )


def _points() -> np.ndarray:
    rng = np.random.default_rng(7)
    d = rng.normal(size=(60, 3))
    return 1.5 * d / np.linalg.norm(d, axis=1, keepdims=True)


def test_rig_measures_each_camera_and_the_lines_in_the_rig_frame() -> None:
    rig, P = _rig(), _points()
    wMr = pose_to_matrix([0.05, -0.02, 0.03, 0.1, 0.2, -0.1])
    feats = rig.features(wMr, P)
    assert feats.point_index.size > 10 and set(feats.camera_index.tolist()) == {0, 1, 2}
    obs = rig.observe(np.stack([wMr, wMr]), P, feats)
    P_r = transform_points(inverse(wMr), P)
    for j in range(feats.point_index.size):
        k, i = int(feats.camera_index[j]), int(feats.point_index[j])
        cam, rMc = rig.cameras[k], rig.rMc[k]
        single = cam.observe((wMr @ rMc)[None], P[i : i + 1])  # the camera on its own
        np.testing.assert_allclose(obs.pixels[0, j], single.pixels[0, 0], atol=1e-9)
        np.testing.assert_allclose(obs.rays[0, j], single.rays[0, 0], atol=1e-12)
        assert obs.visible[0, j]
        C = rMc[:3, 3]
        q = (P_r[i] - C) / np.linalg.norm(P_r[i] - C)
        np.testing.assert_allclose(obs.directions[1, j], q, atol=1e-12)
        np.testing.assert_allclose(obs.moments[1, j], np.cross(q, C), atol=1e-12)
        np.testing.assert_allclose(obs.points[0, j], P_r[i], atol=1e-12)
        assert obs.rho[0, j] == pytest.approx(np.linalg.norm(P_r[i] - C))
    # every pair not listed is invisible to its camera
    for k, cam in enumerate(rig.cameras):
        X = transform_points(inverse(wMr @ rig.rMc[k]), P)
        np.testing.assert_array_equal(
            np.flatnonzero(cam.visible(X)), feats.point_index[feats.camera_index == k]
        )


def test_rig_noise_is_applied_where_asked() -> None:
    rig, P = _rig(), _points()
    wMr = np.eye(4)[None]
    feats = rig.features(wMr[0], P)
    clean = rig.observe(wMr, P, feats)
    ids = np.array([4])
    z = Noise(seed=3).normals(ids, 2, (feats.point_index.size, 8))
    px = rig.observe(wMr, P, feats, Noise(pixel=0.5, seed=3), ids, 2)
    np.testing.assert_allclose(px.pixels - clean.pixels, 0.5 * z[..., :2], atol=1e-9)
    mom = rig.observe(wMr, P, feats, Noise(moment=0.01, seed=3), ids, 2)
    np.testing.assert_array_equal(mom.directions, clean.directions)
    np.testing.assert_allclose(mom.moments - clean.moments, 0.01 * z[..., 5:8], atol=1e-12)
    d = rig.observe(wMr, P, feats, Noise(direction=0.05, seed=3), ids, 2)
    np.testing.assert_allclose(np.linalg.norm(d.directions, axis=-1), 1.0, atol=1e-12)
    assert np.abs(d.directions - clean.directions).max() > 1e-3


def test_rig_rejects_bad_poses() -> None:
    with pytest.raises(ValueError, match="rMc"):
        CameraRig((PIN,), np.eye(4)[None] * 2.0)
    mirror = np.diag([1.0, 1.0, -1.0, 1.0])[None]  # orthonormal but a reflection
    with pytest.raises(ValueError, match="determinant"):
        CameraRig((PIN,), mirror)
    with pytest.raises(ValueError, match="at least one camera"):
        CameraRig((), np.zeros((0, 4, 4)))


def test_generalised_camera_lines() -> None:
    cam = GeneralisedCamera.on_sphere(50, 1.0, seed=1)
    np.testing.assert_allclose(np.linalg.norm(cam.centres, axis=1), 1.0)
    P = _points() * 3.0
    feats = cam.features(np.eye(4), P)
    np.testing.assert_array_equal(feats.camera_index, np.arange(60) % 50)
    wMr = pose_to_matrix([0.2, 0.1, -0.1, 0.3, 0.0, 0.2])[None]
    obs = cam.observe(wMr, P, feats)
    P_r = transform_points(inverse(wMr[0]), P)
    C = cam.centres[feats.camera_index]
    q = (P_r - C) / np.linalg.norm(P_r - C, axis=1, keepdims=True)
    np.testing.assert_allclose(obs.directions[0], q, atol=1e-12)
    np.testing.assert_allclose(obs.moments[0], np.cross(q, C), atol=1e-12)
    assert obs.visible.all() and np.isnan(obs.pixels).all()
    with pytest.raises(ValueError, match="centres"):
        GeneralisedCamera(np.zeros((0, 3)))


H = 1e-6


@settings(max_examples=25, deadline=None)
@given(x=hnp.arrays(np.float64, 6, elements=st.floats(-1.0, 1.0)))
def test_rig_point_interaction_carries_to_the_rig_frame(x: np.ndarray) -> None:
    """The classical multi-camera baseline: image points of every camera, L·cVr, against the
    finite difference of a real rig motion."""
    rig, P = _rig(), _points()
    feats = rig.features(np.eye(4), P)
    for feature, F in ((RigPoints.of(rig, "image"), 2), (RigPoints.of(rig, "sphere"), 3)):

        def s(h: float, feature: object = feature) -> np.ndarray:
            return feature.value(rig.observe(exp_se3(x * h)[None], P, feats))  # type: ignore[attr-defined]

        fd = (s(H) - s(-H)) / (2 * H)
        obs = rig.observe(np.eye(4)[None], P, feats)
        L = feature.interaction(obs, obs.rho)
        assert L.shape == (1, F * feats.point_index.size, 6)
        np.testing.assert_allclose(L[0] @ x, fd[0], atol=2e-5 * (1 + np.abs(fd).max()))


def test_rig_interaction_of_one_camera_is_its_own_matrix_transformed() -> None:
    rig, P = _rig(), _points()
    feats = rig.features(np.eye(4), P)
    obs = rig.observe(np.eye(4)[None], P, feats)
    sel = feats.camera_index == 1
    L = RigPoints.of(rig, "sphere").interaction(obs, obs.rho).reshape(1, -1, 3, 6)[:, sel]
    own = sphere_points_interaction(obs.rays[:, sel], obs.rho[:, sel]).reshape(1, -1, 3, 6)
    V = twist_transform(inverse(rig.rMc[1]))
    np.testing.assert_allclose(L, own @ V, atol=1e-14)
    Li = RigPoints.of(rig, "image").interaction(obs, obs.rho).reshape(1, -1, 2, 6)[:, sel]
    own_i = image_points_interaction(FISH, obs.m[:, sel], obs.rho[:, sel], obs.rays[:, sel])
    np.testing.assert_allclose(Li, own_i.reshape(1, -1, 2, 6) @ V, atol=1e-14)
