"""Tests of the ray-casting renderer against independent truths.

- A plane seen head-on by a pinhole camera: its edges land at the columns and rows computed
  here by hand from ``u = cx + f X/Z``, with the exact pixel values a box filter over
  ``s × s`` samples gives (pixel centres at integers).
- Saddle points of checkerboards rendered through perspective, parabolic and fisheye models,
  located by OpenCV alone (``findChessboardCornersSB`` / ``cornerSubPix``), against
  ``camera.project`` of the true corners.
- The valid region of a mirror: black outside the rim radius ``f tan(θmax/2)`` (ξ = 1).
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from omniservo.cameras.unified import UnifiedCamera
from omniservo.errors import OmniservoError
from omniservo.geometry import pose_to_matrix
from omniservo.imaging.render import Renderer, ray_bundle, render
from omniservo.imaging.targets import PlanarTarget, checkerboard, plane_pose

PERSPECTIVE = UnifiedCamera.perspective(800.0, 800.0, 320.0, 240.0, width=640, height=480)
PARABOLIC = UnifiedCamera.from_mirror(
    "parabolic", 0.05, 3300.0, 400.0, 400.0, width=800, height=800, max_angle_deg=100.0
)
FISHEYE = UnifiedCamera.fisheye(300.0, 300.0, 320.0, 240.0, 1.5, width=640, height=480)


def flat_target(
    value: int, size: tuple[float, float], centre, shape=(400, 600), dark_quadrant=None
) -> PlanarTarget:
    """A uniform target (optionally with its (-x, -y) quadrant at ``dark_quadrant``), facing a
    camera at the world origin that looks along +z, centred at ``centre``."""
    tex = np.full(shape, value, dtype=np.uint8)
    if dark_quadrant is not None:
        tex[: shape[0] // 2, : shape[1] // 2] = dark_quadrant
    wMo = np.eye(4)
    wMo[:3, 3] = centre
    W, H = size
    corners = np.array([[-W / 2, -H / 2, 0], [W / 2, -H / 2, 0], [W / 2, H / 2, 0], [-W / 2, H / 2, 0]])
    return PlanarTarget(tex, wMo, size, corners, np.arange(4), "image")


def edges_target(left: float, right: float, top: float, bottom: float, **kw) -> PlanarTarget:
    """A target at Z = 1 m whose edges project to the given continuous pixel coordinates."""
    f, cx, cy = 800.0, 320.0, 240.0
    x0, x1 = (left - cx) / f, (right - cx) / f
    y0, y1 = (top - cy) / f, (bottom - cy) / f
    return flat_target(size=(x1 - x0, y1 - y0), centre=[(x0 + x1) / 2, (y0 + y1) / 2, 1.0], **kw)


def test_head_on_plane_edges_land_on_the_hand_computed_pixels():
    # Left and top edges on pixel boundaries (x.5), right and bottom edges on pixel centres.
    tg = edges_target(100.5, 400.0, 50.5, 300.0, value=200)
    img = render(PERSPECTIVE, np.eye(4), tg, supersample=2, background=40).astype(int)
    row = img[150]
    assert row[100] == 40 and row[101] == 200  # boundary at 100.5: both samples of each pixel agree
    assert row[399] == 200 and row[401] == 40
    assert abs(row[400] - 120) <= 1  # centre at 400: one sample inside, one outside
    col = img[:, 250]
    assert col[50] == 40 and col[51] == 200 and col[299] == 200 and col[301] == 40
    assert abs(col[300] - 120) <= 1
    assert abs(img[300, 400] - (200 + 3 * 40) / 4) <= 1  # the corner pixel: 1 of 4 samples inside
    # With 4 samples per axis the pixel on the centre edge is still half covered.
    img4 = render(PERSPECTIVE, np.eye(4), tg, supersample=4, background=40).astype(int)
    assert abs(img4[150, 400] - 120) <= 1 and img4[150, 100] == 40 and img4[150, 101] == 200


def test_texture_orientation_columns_along_x_rows_along_y():
    tg = edges_target(100.5, 500.5, 60.5, 400.5, value=220, dark_quadrant=30)
    img = render(PERSPECTIVE, np.eye(4), tg)
    # Texture row 0 / column 0 is the (-x, -y) corner: top-left in the image (u right, v down).
    assert img[100, 150] == 30
    assert img[100, 450] == 220 and img[350, 150] == 220 and img[350, 450] == 220


def test_fine_texture_is_prefiltered_not_aliased():
    # A 1-texel checker far finer than the pixels must render as its mean grey.
    tex = ((np.add.outer(np.arange(2000), np.arange(3000)) % 2) * 255).astype(np.uint8)
    wMo = np.eye(4)
    wMo[:3, 3] = [0.0, 0.0, 1.0]
    tg = PlanarTarget(tex, wMo, (0.6, 0.4), np.zeros((1, 3)), np.arange(1), "image")
    img = render(PERSPECTIVE, np.eye(4), tg)[200:280, 260:380].astype(float)
    assert abs(img.mean() - 127.5) < 6 and img.std() < 8


def test_nearest_target_occludes():
    far = flat_target(220, (0.8, 0.6), [0.0, 0.0, 2.0])
    near = flat_target(50, (0.1, 0.1), [0.0, 0.0, 1.0])
    img = render(PERSPECTIVE, np.eye(4), [far, near], background=0)
    assert img[240, 320] == 50  # both targets on this ray: the nearer one wins
    assert img[240, 320 + 60] == 220  # only the far one (near half-width: 40 px)
    assert img[10, 10] == 0  # far half-size 0.4 m at 2 m: |u - cx| < 160 px
    # The order of the list does not matter.
    np.testing.assert_array_equal(img, render(PERSPECTIVE, np.eye(4), [near, far], background=0))


def test_behind_the_camera_is_not_drawn():
    tg = flat_target(200, (1.0, 1.0), [0.0, 0.0, -1.0])
    assert render(PERSPECTIVE, np.eye(4), tg, background=7).max() == 7


def test_black_outside_the_mirror_rim():
    img = render(PARABOLIC, np.eye(4), [], background=128)
    rim = PARABOLIC.fx * math.tan(math.radians(100.0) / 2)  # ξ = 1: r = f tan(θ/2)
    v, u = np.mgrid[0:800, 0:800]
    r = np.hypot(u - 400.0, v - 400.0)
    assert (img[r > rim + 1.0] == 0).all()
    assert (img[r < rim - 1.0] == 128).all()
    assert img[0, 0] == 0 and img[400, 400] == 128
    border = PARABOLIC.border()
    assert np.allclose(np.hypot(*(border - 400.0).T), rim)


def test_black_outside_the_fisheye_circle():
    img = render(FISHEYE, np.eye(4), [], background=200)
    radius = FISHEYE.fx / math.sqrt(1.5**2 - 1.0)  # the fold of ξ > 1
    v, u = np.mgrid[0:480, 0:640]
    r = np.hypot(u - 320.0, v - 240.0)
    assert (img[r > radius + 1.0] == 0).all() and (img[r < radius - 1.0] == 200).all()


def nearest_distances(found: np.ndarray, truth: np.ndarray) -> np.ndarray:
    d = np.linalg.norm(found[:, None, :] - truth[None, :, :], axis=-1)
    return d.min(axis=1)


def test_checkerboard_saddles_found_by_opencv_match_the_projection_perspective():
    tg = checkerboard(5, 8, 0.03, wMo=pose_to_matrix([0.02, -0.01, 0.6, 0.35, -0.25, 0.4]))
    img = render(PERSPECTIVE, np.eye(4), tg, background=90)
    ok, corners = cv2.findChessboardCornersSB(img, (8, 5), flags=cv2.CALIB_CB_ACCURACY)
    assert ok
    found = corners.reshape(-1, 2).astype(float)
    d = nearest_distances(found, PERSPECTIVE.project(tg.corners_w()))
    assert np.median(d) < 0.1 and d.max() < 0.3


@pytest.mark.parametrize(
    ("camera", "wMo"),
    [
        (PARABOLIC, plane_pose([0.0, -1.0, 0.7], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0])),  # 55-80° off axis
        (FISHEYE, pose_to_matrix([0.15, 0.05, 0.5, 0.2, 0.5, 0.1])),
        (FISHEYE, plane_pose([0.45, 0.0, 0.1], [-1.0, 0.0, -0.2], [0.0, 0.0, 1.0])),  # ~80° off axis
    ],
)
def test_checkerboard_saddles_match_the_projection_omnidirectional(camera, wMo):
    tg = checkerboard(4, 5, 0.08 if camera is PARABOLIC else 0.04, wMo=wMo, px_per_square=48)
    img = render(camera, np.eye(4), tg, background=90)
    truth = camera.project(tg.corners_w())
    assert camera.visible(tg.corners_w()).all()
    start = truth + np.random.default_rng(1).uniform(-1.0, 1.0, truth.shape)
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 50, 1e-4)
    found = cv2.cornerSubPix(img, start.astype(np.float32).reshape(-1, 1, 2), (3, 3), (-1, -1), crit)
    d = np.linalg.norm(found.reshape(-1, 2) - truth, axis=-1)
    assert np.median(d) < 0.1 and d.max() < 0.3


@settings(max_examples=8, deadline=None)
@given(
    st.floats(-0.1, 0.1),
    st.floats(-0.1, 0.1),
    st.floats(0.6, 1.5),
    st.floats(-0.4, 0.4),
    st.floats(-0.4, 0.4),
    st.floats(-math.pi, math.pi),
)
def test_silhouette_matches_the_projected_outline(x, y, z, rx, ry, rz):
    wMo = pose_to_matrix([x, y, z, rx, ry, rz])
    tg = flat_target(255, (0.3, 0.2), [0.0, 0.0, 0.0]).with_pose(wMo)
    img = render(PERSPECTIVE, np.eye(4), tg, supersample=2, background=0)
    W, H = tg.size
    t = np.linspace(0.0, 1.0, 50)[:, None]
    outline_o = np.concatenate(
        [
            np.hstack([-W / 2 + W * t, np.full_like(t, -H / 2)]),
            np.hstack([np.full_like(t, W / 2), -H / 2 + H * t]),
            np.hstack([W / 2 - W * t, np.full_like(t, H / 2)]),
            np.hstack([np.full_like(t, -W / 2), H / 2 - H * t]),
        ]
    )
    X = np.hstack([outline_o, np.zeros((outline_o.shape[0], 1))]) @ wMo[:3, :3].T + wMo[:3, 3]
    uv = PERSPECTIVE.project(X)
    poly = uv.astype(np.float32).reshape(-1, 1, 2)
    v, u = np.mgrid[0:480:4, 0:640:4]
    # Pixels whose centre is more than 1 px inside the outline are white, more than 1 px outside black.
    dist = np.array(
        [
            cv2.pointPolygonTest(poly, (float(a), float(b)), True)
            for a, b in zip(u.ravel(), v.ravel(), strict=True)
        ]
    )
    vals = img[v.ravel(), u.ravel()]
    assert (vals[dist > 1.0] == 255).all() and (vals[dist < -1.0] == 0).all()


def test_noise_and_blur():
    tg = edges_target(100.5, 400.5, 50.5, 300.5, value=200)
    clean = render(PERSPECTIVE, np.eye(4), tg, background=40).astype(float)
    a = render(PERSPECTIVE, np.eye(4), tg, background=40, noise_std=3.0, seed=5)
    b = render(PERSPECTIVE, np.eye(4), tg, background=40, noise_std=3.0, seed=5)
    np.testing.assert_array_equal(a, b)
    diff = a.astype(float) - clean
    assert abs(diff[100:200, 150:350].std() - 3.0) < 0.2 and abs(diff.mean()) < 0.1
    blurred = render(PERSPECTIVE, np.eye(4), tg, background=40, blur_sigma=2.0).astype(float)
    assert blurred[150, 100] > 40 and blurred[150, 101] < 200  # the step is spread …
    assert abs(blurred[150, 100] + blurred[150, 101] - 240) <= 2  # … symmetrically about 100.5


def test_renderer_reuses_the_cached_ray_bundle_and_rejects_bad_input():
    assert ray_bundle(PERSPECTIVE, 2) is ray_bundle(PERSPECTIVE, 2)
    r = Renderer(PERSPECTIVE, supersample=1)
    assert r.bundle.rays.shape == (3, 480 * 640)
    assert render(PERSPECTIVE, np.eye(4), []).shape == (480, 640)
    with pytest.raises(OmniservoError, match="image size"):
        render(UnifiedCamera.perspective(800.0, 800.0, 320.0, 240.0), np.eye(4), [])
    with pytest.raises(OmniservoError, match="supersample"):
        render(PERSPECTIVE, np.eye(4), [], supersample=0)
    with pytest.raises(OmniservoError, match="wMc"):
        render(PERSPECTIVE, np.eye(3), [])
    with pytest.raises(OmniservoError, match="noise_std"):
        render(PERSPECTIVE, np.eye(4), [], noise_std=-1.0)


def test_render_rig_renders_each_camera_at_its_world_pose() -> None:
    from omniservo.cameras.rig import CameraRig
    from omniservo.geometry import pose_to_matrix
    from omniservo.imaging.render import render, render_rig
    from omniservo.imaging.targets import aruco_grid

    cam = UnifiedCamera.perspective(400.0, 400.0, 160.0, 120.0, width=320, height=240)
    rig = CameraRig.from_poses(
        [cam, cam], [[0.0, 0.0, 0.1, 0.0, 0.0, 0.0], [0.0, 0.0, -0.1, 0.0, np.pi, 0.0]]
    )
    front = aruco_grid(1, 1, 0.2, 0.0, wMo=pose_to_matrix([0.0, 0.0, 1.0, 0.0, 0.0, 0.0]))
    back = aruco_grid(1, 1, 0.2, 0.0, wMo=pose_to_matrix([0.0, 0.0, -1.0, 0.0, np.pi, 0.0]), first_id=1)
    wMr = pose_to_matrix([0.02, -0.01, 0.0, 0.0, 0.0, 0.1])
    images = render_rig(rig, wMr, [front, back])
    assert len(images) == 2
    for k, img in enumerate(images):
        np.testing.assert_array_equal(img, render(cam, wMr @ rig.rMc[k], [front, back]))
        assert img.max() == 255  # each camera sees its own tag's white border
