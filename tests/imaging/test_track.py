"""Tests of detection and tracking on rendered images.

The truth is the camera model's projection of the targets' known 3-D corners
(``camera.project(target.corners_in(wMc))``), independent of the images; the acceptance
bound is a median error below 0.3 px (the renderer's own exactness is tested in
``test_render.py`` with OpenCV's detectors alone). The parabolic camera and its geometry
come from the built-in scenario ``benhimane-parabolic.toml`` (a wall 1 m beside the camera,
seen 55–80° off the mirror axis); the perspective camera from ``ibvs-perspective.toml``.
"""

from __future__ import annotations

import importlib.resources
import tomllib

import numpy as np
import pytest

from omniservo.cameras.unified import UnifiedCamera
from omniservo.errors import OmniservoError
from omniservo.geometry import exp_se3, inverse, pose_to_matrix
from omniservo.imaging.detect import TrackError, detect
from omniservo.imaging.render import Renderer, render
from omniservo.imaging.targets import aruco_grid, checkerboard, image_target, plane_pose
from omniservo.imaging.track import Tracker
from omniservo.imaging.views import is_rectilinear, predict_rays, scan_directions, virtual_view


def scenario(name: str) -> dict:
    text = (importlib.resources.files("omniservo.scenarios") / "builtin" / f"{name}.toml").read_text()
    return tomllib.loads(text)


def scenario_pose(table: dict) -> np.ndarray:
    return pose_to_matrix([*table["t"], *table["thetau"]])


_PAR = scenario("benhimane-parabolic")
_PC = _PAR["camera"]
PARABOLIC = UnifiedCamera.from_mirror(
    _PC["mirror"],
    _PC["p"],
    _PC["f"],
    _PC["cx"],
    _PC["cy"],
    width=_PC["width"],
    height=_PC["height"],
    max_angle_deg=_PC["max_angle_deg"],
)
# The wall y = -1 m of the scenario (world = desired camera frame), printed side towards the camera.
WALL = plane_pose([0.0, -1.0, 0.7], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0])
PAR_DESIRED = scenario_pose(_PAR["desired"])
PAR_INITIAL = scenario_pose(_PAR["initial"])  # frame = "desired": c*Mc, and the world is c*

_IBVS = scenario("ibvs-perspective")
_C = _IBVS["camera"]
PERSPECTIVE = UnifiedCamera.perspective(
    _C["fx"], _C["fy"], _C["cx"], _C["cy"], width=_C["width"], height=_C["height"]
)
IBVS_DESIRED = scenario_pose(_IBVS["desired"])  # world = target frame
IBVS_INITIAL = scenario_pose(_IBVS["initial"])

FISHEYE = UnifiedCamera.fisheye(300.0, 300.0, 320.0, 240.0, 1.5, width=640, height=480)


def side_pose(angle_deg: float, dist: float) -> np.ndarray:
    """A target ``dist`` metres away, ``angle_deg`` off the optical axis (in the x-z plane),
    facing the camera at the origin."""
    a = np.radians(angle_deg)
    return plane_pose(
        [dist * np.sin(a), 0.0, dist * np.cos(a)], [-np.sin(a), 0.0, -np.cos(a)], [np.cos(a), 0.0, -np.sin(a)]
    )


def errors(camera, target, wMc, pixels, mask) -> np.ndarray:
    truth = camera.project(target.corners_in(wMc))
    return np.linalg.norm(pixels[mask] - truth[mask], axis=-1)


# ----------------------------------------------------------------------------- detection accuracy
CASES = {
    "perspective-tags-desired": (PERSPECTIVE, aruco_grid(3, 4, 0.04, 0.01), IBVS_DESIRED, 48),
    "perspective-tags-initial": (PERSPECTIVE, aruco_grid(3, 4, 0.04, 0.01), IBVS_INITIAL, 48),
    "perspective-board": (PERSPECTIVE, checkerboard(5, 8, 0.025), IBVS_INITIAL, 40),
    "parabolic-tags-desired": (PARABOLIC, aruco_grid(3, 4, 0.2, 0.1, wMo=WALL), PAR_DESIRED, 48),
    "parabolic-tags-initial": (PARABOLIC, aruco_grid(2, 3, 0.3, 0.1, wMo=WALL), PAR_INITIAL, 24),
    "parabolic-board": (PARABOLIC, checkerboard(4, 6, 0.15, wMo=WALL), PAR_INITIAL, 24),
    "fisheye-tags": (FISHEYE, aruco_grid(2, 3, 0.06, 0.02, wMo=side_pose(30.0, 0.4)), np.eye(4), 24),
    "fisheye-tags-85deg": (FISHEYE, aruco_grid(2, 3, 0.06, 0.02, wMo=side_pose(85.0, 0.45)), np.eye(4), 24),
    "fisheye-board": (FISHEYE, checkerboard(4, 5, 0.04, wMo=side_pose(60.0, 0.45)), np.eye(4), 20),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_detected_corners_match_the_projection(case):
    camera, target, wMc, expected_count = CASES[case]
    assert camera.visible(target.corners_in(wMc)).all()
    img = render(camera, wMc, target, background=90)
    det = detect(img, camera, target)
    assert det.status == "ok", det.message
    assert det.n_found == expected_count, det.message
    np.testing.assert_array_equal(det.ids, target.ids)
    assert np.isnan(det.pixels[~det.found]).all()
    e = errors(camera, target, wMc, det.pixels, det.found)
    assert np.median(e) < 0.3 and e.max() < 1.0, (np.median(e), e.max())


def test_detection_with_noise_and_blur_stays_accurate():
    target = aruco_grid(3, 4, 0.2, 0.1, wMo=WALL)
    img = render(PARABOLIC, PAR_DESIRED, target, background=90, noise_std=3.0, blur_sigma=0.7, seed=2)
    det = detect(img, PARABOLIC, target)
    assert det.n_found == 48, det.message
    assert np.median(errors(PARABOLIC, target, PAR_DESIRED, det.pixels, det.found)) < 0.3


def test_rectified_views_find_what_the_raw_image_hides():
    # A marker pair close to a fisheye, 60° off axis: the raw detector finds neither marker.
    target = aruco_grid(1, 2, 0.1, 0.03, wMo=side_pose(60.0, 0.12))
    img = render(FISHEYE, np.eye(4), target, background=90)
    assert not is_rectilinear(FISHEYE) and is_rectilinear(PERSPECTIVE)
    det = detect(img, FISHEYE, target, scan=False)
    assert det.status == "lost" and "not found" in det.message
    det = detect(img, FISHEYE, target)  # scans views covering the field of view
    assert det.n_found == 8 and det.views >= 1, det.message
    assert np.median(errors(FISHEYE, target, np.eye(4), det.pixels, det.found)) < 0.3
    # With the expected direction one view suffices.
    det = detect(img, FISHEYE, target, expected=target.corners_w(), scan=False)
    assert det.n_found == 8 and det.views == 1, det.message


def test_virtual_view_is_a_pinhole_looking_along_its_direction():
    d = np.array([0.8, -0.2, 0.3])
    view = virtual_view(PARABOLIC, d, 60.0)
    centre = np.array([view.pinhole.cx, view.pinhole.cy])
    raw, vis = view.to_source(centre)
    assert vis
    axis = view.cRv[:, 2]  # the direction, rounded to about 0.6° for caching
    assert np.degrees(np.arccos(axis @ d / np.linalg.norm(d))) < 1.0
    np.testing.assert_allclose(raw, PARABOLIC.project(axis), atol=1e-9)
    np.testing.assert_allclose(view.cRv @ view.cRv.T, np.eye(3), atol=1e-12)
    # Its maps sample the raw image where the model projects each virtual pixel's ray.
    uv = np.array([[10.0, 20.0], [view.pinhole.width - 5.0, 3.0]])
    raw, _ = view.to_source(uv)
    np.testing.assert_allclose(np.stack([view.map_x[20, 10], view.map_y[20, 10]]), raw[0], atol=1e-3)
    # Rectifying a rendered raw image gives the image the virtual pinhole itself would render.
    target = checkerboard(4, 6, 0.15, wMo=WALL)
    wall_dir = np.array([0.0, -1.0, 0.7])
    view = virtual_view(PARABOLIC, wall_dir, 70.0)
    rect = view.rectify(render(PARABOLIC, np.eye(4), target, background=90)).astype(float)
    wMv = np.eye(4)
    wMv[:3, :3] = view.cRv
    direct = render(view.pinhole, wMv, target, background=90).astype(float)
    assert np.mean(np.abs(rect - direct)) < 4.0


def test_scan_directions_cover_the_field_of_view():
    dirs = np.array(scan_directions(PARABOLIC))
    assert 2 <= len(dirs) <= 40
    v, u = np.mgrid[0:800:5, 0:800:5]
    _, rays, ok = PARABOLIC.lift_measured(np.stack([u.ravel(), v.ravel()], -1).astype(float))
    best = (rays[ok] @ dirs.T).max(axis=1)
    # Every ray the camera sees is well inside some 90° view (cones of 36° on a 16-pixel grid).
    assert (best >= np.cos(np.radians(40.0))).all()


def test_predicted_rays_from_one_marker():
    target = aruco_grid(2, 3, 0.3, 0.1, wMo=WALL)
    truth = PARABOLIC.project(target.corners_w())
    mask = np.zeros(target.n_points, dtype=bool)
    mask[:4] = True
    rays = predict_rays(PARABOLIC, target, truth, mask)
    true_rays = target.corners_w() / np.linalg.norm(target.corners_w(), axis=-1, keepdims=True)
    np.testing.assert_allclose(rays, true_rays, atol=1e-7)


def test_detect_reports_a_frame_without_the_target():
    target = aruco_grid(3, 4, 0.04, 0.01)
    black = np.zeros((480, 640), dtype=np.uint8)
    det = detect(black, PERSPECTIVE, target)
    assert det.status == "lost" and det.n_found == 0 and "not found" in det.message
    away = render(PERSPECTIVE, pose_to_matrix([0.0, 0.0, -0.75, 0.0, np.pi, 0.0]), target, background=120)
    assert detect(away, PERSPECTIVE, target).status == "lost"
    assert detect(np.zeros((800, 800), np.uint8), PARABOLIC, aruco_grid(3, 4, 0.2, 0.1)).status == "lost"


def test_noise_and_a_target_cut_by_the_image_border_are_handled():
    rng = np.random.default_rng(3)
    target = aruco_grid(3, 4, 0.2, 0.1, wMo=WALL)
    noise = rng.integers(0, 256, (800, 800), dtype=np.uint8)
    assert detect(noise, PARABOLIC, target).status == "lost"
    tracker = Tracker(PARABOLIC, target)
    assert tracker.update(noise).status == "lost"
    # Half the grid outside a perspective image: the visible markers are measured.
    grid = aruco_grid(3, 4, 0.04, 0.01)
    wMc = IBVS_DESIRED @ pose_to_matrix([0.3, 0.05, 0.0, 0.0, 0.0, 0.0])
    det = detect(render(PERSPECTIVE, wMc, grid, background=90), PERSPECTIVE, grid)
    assert 4 <= det.n_found < 48
    assert np.median(errors(PERSPECTIVE, grid, wMc, det.pixels, det.found)) < 0.3
    m = tracker.update(render(PARABOLIC, PAR_DESIRED, target, background=90))
    assert m.status == "ok"
    m = tracker.update(noise)  # every track is lost or rejected, without warnings
    assert m.n_visible < 48


def test_detect_rejects_bad_images_and_targets(tmp_path):
    target = aruco_grid(3, 4, 0.04, 0.01)
    with pytest.raises(TrackError, match="480x640"):
        detect(np.zeros((100, 100), np.uint8), PERSPECTIVE, target)
    with pytest.raises(OmniservoError, match="uint8"):
        detect(np.zeros((480, 640)), PERSPECTIVE, target)
    import cv2

    path = tmp_path / "pic.png"
    cv2.imwrite(str(path), np.full((20, 20), 128, np.uint8))
    with pytest.raises(OmniservoError, match="image target"):
        detect(np.zeros((480, 640), np.uint8), PERSPECTIVE, image_target(path, None, (0.1, 0.1)))
    colour = np.dstack([render(PERSPECTIVE, IBVS_DESIRED, target, background=90)] * 3)
    assert detect(colour, PERSPECTIVE, target).n_found == 48


# ----------------------------------------------------------------------------- tracking
def sequence(camera, target, wMc0, twist, n):
    """Frames and poses of a camera moving with a constant body twist (per frame)."""
    r = Renderer(camera)
    poses = [wMc0]
    for _ in range(n - 1):
        poses.append(poses[-1] @ exp_se3(np.asarray(twist, dtype=float)))
    return [r.render(T, target, background=90) for T in poses], poses


@pytest.mark.parametrize(
    ("camera", "target", "wMc0", "twist"),
    [
        (
            PERSPECTIVE,
            aruco_grid(3, 4, 0.04, 0.01),
            IBVS_DESIRED,
            [0.003, -0.002, 0.004, 0.004, -0.003, 0.012],
        ),
        (PERSPECTIVE, checkerboard(5, 8, 0.025), IBVS_DESIRED, [0.003, -0.002, 0.004, 0.004, -0.003, 0.012]),
        (
            PARABOLIC,
            aruco_grid(3, 4, 0.2, 0.1, wMo=WALL),
            PAR_DESIRED,
            [0.006, 0.004, 0.005, 0.004, 0.003, 0.01],
        ),
    ],
    ids=["perspective-tags", "perspective-board", "parabolic-tags"],
)
def test_klt_tracking_follows_the_true_projections(camera, target, wMc0, twist):
    frames, poses = sequence(camera, target, wMc0, twist, 20)
    tracker = Tracker(camera, target)
    for k, (img, wMc) in enumerate(zip(frames, poses, strict=True)):
        m = tracker.update(img)
        assert m.status == "ok" and m.frame == k, m.message
        assert m.redetected == (k == 0), m.message
        assert m.n_visible == target.n_points, m.message
        e = errors(camera, target, wMc, m.pixels, m.visible)
        assert np.median(e) < 0.3 and e.max() < 1.0, (k, np.median(e), e.max())
        np.testing.assert_allclose(m.rays[m.visible], camera.lift(m.pixels[m.visible]))
    assert "KLT" in m.message


def test_a_sudden_jump_after_slow_frames_is_still_tracked():
    # Half a pixel a frame lets the tracker drop its pyramid to the image alone; then the
    # camera jumps by ~15 px in one frame, farther than the image alone can follow: that frame
    # must be tracked again with every level, not lost nor re-detected.
    target = aruco_grid(3, 4, 0.04, 0.01)
    slow = [0.0005, 0.0, 0.0, 0.0, 0.0, 0.0]
    frames, poses = sequence(PERSPECTIVE, target, IBVS_DESIRED, slow, 5)
    jump = poses[-1] @ pose_to_matrix([0.014, -0.005, 0.0, 0.0, 0.0, 0.0])
    frames.append(Renderer(PERSPECTIVE).render(jump, target, background=90))
    poses.append(jump)
    tracker = Tracker(PERSPECTIVE, target)
    for img, wMc in zip(frames, poses, strict=True):
        shallow = tracker._pyramid_levels()
        m = tracker.update(img)
        assert m.status == "ok" and m.n_visible == 48, m.message
        e = errors(PERSPECTIVE, target, wMc, m.pixels, m.visible)
        assert np.median(e) < 0.3 and e.max() < 1.0, (m.frame, np.median(e), e.max())
    assert shallow == 0  # the jump's frame started with the image alone...
    assert not m.redetected and "KLT" in m.message  # ...and was tracked, with all levels


@pytest.mark.parametrize("after", ["stop", "reverse"])
def test_a_sudden_stop_or_reversal_after_steady_motion_is_still_tracked(after: str) -> None:
    # Each point starts its search at its position plus its last motion (constant image
    # velocity), and the pyramid follows the guess's error. After five frames of ~8 px a frame
    # the camera stops (the guess is off by one frame's motion) or turns back (off by two):
    # those frames must be tracked to the same accuracy, not lost nor re-detected.
    target = aruco_grid(3, 4, 0.04, 0.01)
    steady = [0.007, -0.003, 0.0, 0.0, 0.0, 0.0]
    frames, poses = sequence(PERSPECTIVE, target, IBVS_DESIRED, steady, 6)
    back = pose_to_matrix([-0.007, 0.003, 0.0, 0.0, 0.0, 0.0])
    more = [poses[-1], poses[-1]] if after == "stop" else [poses[-1] @ back, poses[-1] @ back @ back]
    r = Renderer(PERSPECTIVE)
    frames += [r.render(T, target, background=90) for T in more]
    poses += more
    tracker = Tracker(PERSPECTIVE, target)
    for img, wMc in zip(frames, poses, strict=True):
        m = tracker.update(img)
        assert m.status == "ok" and m.n_visible == 48, m.message
        e = errors(PERSPECTIVE, target, wMc, m.pixels, m.visible)
        assert np.median(e) < 0.3 and e.max() < 1.0, (m.frame, np.median(e), e.max())
        if m.frame > 0:
            assert not m.redetected and "KLT" in m.message, m.message


def test_redetection_after_the_target_leaves_and_returns():
    target = aruco_grid(3, 4, 0.04, 0.01)
    turn = pose_to_matrix([0.0, 0.0, 0.0, 0.0, 0.9, 0.0])  # 52° about y: the target leaves the view
    r = Renderer(PERSPECTIVE)
    poses = [IBVS_DESIRED, IBVS_DESIRED @ turn, IBVS_DESIRED @ turn, IBVS_DESIRED]
    tracker = Tracker(PERSPECTIVE, target)
    out = [tracker.update(r.render(T, target, background=90)) for T in poses]
    assert [m.status for m in out] == ["ok", "lost", "lost", "ok"], [m.message for m in out]
    assert out[1].n_visible == 0 and np.isnan(out[1].pixels).all() and out[1].message.startswith("target")
    assert out[3].redetected and out[3].n_visible == 48
    assert np.median(errors(PERSPECTIVE, target, poses[3], out[3].pixels, out[3].visible)) < 0.3


def test_black_frames_do_not_crash_the_tracker():
    target = aruco_grid(3, 4, 0.2, 0.1, wMo=WALL)
    tracker = Tracker(PARABOLIC, target)
    black = np.zeros((800, 800), np.uint8)
    m = tracker.update(black)
    assert m.status == "lost" and m.redetected and "not found" in m.message
    m = tracker.update(render(PARABOLIC, PAR_DESIRED, target, background=90))
    assert m.status == "ok" and m.n_visible == 48
    m = tracker.update(black)  # the tracks vanish: lost, then re-detection fails
    assert m.status == "lost" and m.n_visible == 0
    m = tracker.update(render(PARABOLIC, PAR_DESIRED, target, background=90))
    assert m.status == "ok" and m.redetected


def test_points_entering_the_view_are_picked_up():
    target = aruco_grid(3, 4, 0.04, 0.01)
    # The camera slides sideways: at first only part of the grid is in the image.
    start = IBVS_DESIRED @ pose_to_matrix([0.3, 0.0, 0.0, 0.0, 0.0, 0.0])
    frames, poses = sequence(PERSPECTIVE, target, start, [-0.0125, 0.0, 0.0, 0.0, 0.0, 0.0], 24)
    tracker = Tracker(PERSPECTIVE, target, recover_every=5)
    out = [tracker.update(f) for f in frames]
    assert 4 <= out[0].n_visible < 48 and out[0].status == "ok"
    assert out[-1].n_visible == 48, out[-1].message
    assert any(m.redetected for m in out[1:])
    e = errors(PERSPECTIVE, target, poses[-1], out[-1].pixels, out[-1].visible)
    assert np.median(e) < 0.3


def test_lens_distortion_is_handled_through_the_camera_model():
    try:
        cam = UnifiedCamera(
            800.0, 800.0, 320.0, 240.0, xi=0.0, width=640, height=480, k1=-0.3, k2=0.1, p1=1e-3, p2=-2e-3
        )
    except TypeError:
        pytest.skip("this UnifiedCamera has no distortion coefficients")
    assert not is_rectilinear(cam)
    for target in (aruco_grid(3, 4, 0.04, 0.01), checkerboard(5, 8, 0.025)):
        img = render(cam, IBVS_INITIAL, target, background=90)
        det = detect(img, cam, target)
        assert det.n_found == target.n_points, det.message
        assert np.median(errors(cam, target, IBVS_INITIAL, det.pixels, det.found)) < 0.3


def test_periodic_redetection():
    target = aruco_grid(3, 4, 0.04, 0.01)
    frames, _ = sequence(PERSPECTIVE, target, IBVS_DESIRED, [0.002, 0.0, 0.0, 0.0, 0.0, 0.005], 7)
    tracker = Tracker(PERSPECTIVE, target, redetect_every=3)
    flags = [tracker.update(f).redetected for f in frames]
    assert flags == [True, False, False, True, False, False, True]


def test_a_wrong_track_is_rejected():
    target = aruco_grid(3, 4, 0.04, 0.01)
    frames, poses = sequence(PERSPECTIVE, target, IBVS_DESIRED, [0.002, 0.0, 0.0, 0.0, 0.0, 0.005], 2)
    truth = PERSPECTIVE.project(target.corners_in(poses[0]))
    start = truth.copy()
    start[5] += [9.0, -7.0]  # one corner placed on another part of the image
    tracker = Tracker(PERSPECTIVE, target, min_fraction=0.0)
    m0 = tracker.initialize(frames[0], start)
    assert m0.n_visible == 48
    m = tracker.update(frames[1])
    e = errors(PERSPECTIVE, target, poses[1], m.pixels, m.visible)
    assert m.status == "ok" and e.max() < 1.0, m.message
    assert not m.visible[5] and "rejected" in m.message


def test_tracker_options_are_checked():
    target = aruco_grid(3, 4, 0.04, 0.01)
    with pytest.raises(TrackError, match="image size"):
        Tracker(UnifiedCamera.perspective(800.0, 800.0, 320.0, 240.0), target)
    with pytest.raises(TrackError, match="redetect_every"):
        Tracker(PERSPECTIVE, target, redetect_every=-1)
    with pytest.raises(TrackError, match="min_fraction"):
        Tracker(PERSPECTIVE, target, min_fraction=2.0)
    tracker = Tracker(PERSPECTIVE, target)
    with pytest.raises(TrackError, match="480x640"):
        tracker.update(np.zeros((10, 10), np.uint8))
    assert tracker.frame == -1
    tracker.update(np.zeros((480, 640), np.uint8))
    assert tracker.frame == 0
    tracker.reset()
    assert tracker.frame == -1


def test_world_frame_conventions_of_the_scenarios():
    # The parabolic scenario's target points lie on the wall the tests render.
    pts = np.asarray(_PAR["target"]["points"])
    o = (inverse(WALL) @ np.hstack([pts, np.ones((len(pts), 1))]).T).T
    np.testing.assert_allclose(o[:, 2], 0.0, atol=1e-12)
    assert (np.abs(o[:, 0]) <= 0.65).all() and (np.abs(o[:, 1]) <= 0.5).all()
