"""Target poses from images through any camera, the planned motions and the inverse kinematics
of the simulated data sets, and the board specifications of the command."""

from __future__ import annotations

import re

import numpy as np
import pytest

from omniservo.calibration import HandEyeError, detect_views, poses_from_pixels, simulate_hand_eye
from omniservo.calibration.files import HandEyeInputError, parse_board
from omniservo.calibration.motions import PANDA_READY, inverse_kinematics, planned_views
from omniservo.geometry import inverse, rotation_angle
from omniservo.imaging.render import render
from omniservo.imaging.targets import aruco_grid
from omniservo.robots.models import load_arm
from tests.calibration.conftest import CAMERAS, board
from tests.calibration.test_hand_eye import errors


@pytest.mark.parametrize("camera", ["perspective", "fisheye"])
def test_an_aruco_grid_gives_each_views_pose(camera: str) -> None:
    grid = aruco_grid(3, 4, 0.05, 0.015)
    ds = simulate_hand_eye(CAMERAS[camera], grid, n_views=4, noise_px=0.0, seed=5)
    assert ds.views.ok.all(), ds.views.messages
    for cMo, truth in zip(ds.views.cMo, ds.cMo_true, strict=True):
        rot, tr = errors(cMo, truth)
        assert rot < 0.2 and tr < 1e-3
    # the same images through detect_views directly
    again = detect_views(list(ds.images), ds.camera, grid)
    np.testing.assert_allclose(again.cMo, ds.views.cMo, atol=1e-12)
    assert all("detected 48/48 points" in m for m in again.messages)


def test_a_view_without_the_board_has_no_pose() -> None:
    cam = CAMERAS["paracatadioptric"]
    image = render(
        cam, np.eye(4), board().with_pose(np.eye(4)), background=90
    )  # board behind the camera plane
    views = detect_views([image], cam, board())
    assert not views.ok[0] and "no pose" in views.messages[0]
    assert (views.cMo[0] == np.eye(4)).all() and np.isnan(views.rays[0]).all()


def test_poses_from_pixels_counts_only_liftable_points() -> None:
    cam = CAMERAS["fisheye"]
    P = board().corners_o
    cMo = np.eye(4)
    cMo[2, 3] = 0.4
    uv = cam.project(P @ cMo[:3, :3].T + cMo[:3, 3])[None].copy()
    uv[0, 5:] = np.nan  # five points left: fewer than six
    views = poses_from_pixels(cam, P, uv)
    assert not views.ok[0] and "fewer than 6 usable points" in views.messages[0]
    uv = cam.project(P @ cMo[:3, :3].T + cMo[:3, 3])[None]
    views = poses_from_pixels(cam, P, uv)
    assert views.ok[0] and np.abs(views.cMo[0] - cMo).max() < 1e-9


def test_planned_views_look_at_the_target_from_several_axes() -> None:
    oMc = planned_views(20, 0.42, seed=0)
    centre = inverse(oMc)[:, :3, 3] / np.linalg.norm(inverse(oMc)[:, :3, 3], axis=-1, keepdims=True)
    off_axis = np.degrees(np.arccos(centre[:, 2]))
    assert (off_axis <= 20.0 * np.sqrt(2) + 1e-9).all() and off_axis.max() > 5.0
    assert (oMc[:, 2, 3] < 0).all()  # on the printed side
    d = np.linalg.norm(oMc[:, :3, 3], axis=-1)
    assert d.min() >= 0.8 * 0.42 - 1e-12 and d.max() <= 1.3 * 0.42 + 1e-12
    rel = np.swapaxes(oMc[1:, :3, :3], -1, -2) @ oMc[:-1, :3, :3]
    assert np.degrees(rotation_angle(rel)).min() > 1.0


def test_inverse_kinematics_reaches_a_reachable_pose() -> None:
    arm = load_arm("panda")
    rng = np.random.default_rng(2)
    q_true = np.clip(PANDA_READY + rng.uniform(-0.4, 0.4, 7), arm.lower, arm.upper)
    goal = arm.forward(q_true)[0]
    q = inverse_kinematics(arm, goal, PANDA_READY)
    assert q is not None and (q >= arm.lower).all() and (q <= arm.upper).all()
    assert np.abs(arm.forward(q)[0] - goal).max() < 1e-10
    far = goal.copy()
    far[:3, 3] = [3.0, 0.0, 0.5]  # out of reach
    assert inverse_kinematics(arm, far, PANDA_READY, iterations=50) is None


def test_unreachable_views_are_reported() -> None:
    with pytest.raises(HandEyeError, match="planned views are reachable"):
        simulate_hand_eye(CAMERAS["perspective"], board(), n_views=3, distance=4.0, images=False)


@pytest.mark.parametrize(
    ("spec", "points"),
    [("checkerboard:6x9:0.03", 54), ("aruco:3x4:0.04:0.01", 48), ("ARUCO:2x2:0.1:0.02:aruco_4x4_50", 16)],
)
def test_board_specifications(spec: str, points: int) -> None:
    assert parse_board(spec).n_points == points


@pytest.mark.parametrize(
    ("spec", "expected"),
    [
        ("circles:4x11:0.02", "expected checkerboard:ROWSxCOLS:SQUARE"),
        ("checkerboard:6x9", "expected checkerboard:ROWSxCOLS:SQUARE"),
        ("aruco:3x4:0.04", "expected aruco:ROWSxCOLS:TAG:SPACING"),
        ("aruco:3x4:0.04:0.01:no_such_dict", "--board: dictionary"),
        ("checkerboard:1x9:0.03", "--board: rows"),
    ],
)
def test_bad_board_specifications(spec: str, expected: str) -> None:
    with pytest.raises(HandEyeInputError, match=re.escape(expected)):
        parse_board(spec)
