"""Tests of ChArUco boards: the target against OpenCV's own board, detection through a
perspective, a fisheye (ξ > 1) and a paracatadioptric (ξ = 1) camera against the projected
true corners, partial views, and the errors of bad boards.

Independent truths: OpenCV's ``CharucoDetector`` run on the flat texture (ids and positions of
the corners in the printed image), the texels on either side of each corner, and
``camera.project(target.corners_in(wMc))`` of the rendered views.
"""

from __future__ import annotations

import re

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from omniservo.cameras.unified import UnifiedCamera
from omniservo.errors import OmniservoError
from omniservo.geometry import pose_to_matrix
from omniservo.imaging.charuco import charuco_board, charuco_geometry, detect_charuco
from omniservo.imaging.render import render
from omniservo.imaging.targets import TargetError

CAMERAS = {
    "perspective": UnifiedCamera.perspective(600.0, 600.0, 320.0, 240.0, width=640, height=480),
    "fisheye": UnifiedCamera.fisheye(600.0, 600.0, 320.0, 240.0, 1.2, width=640, height=480),
    "paracatadioptric": UnifiedCamera(500.0, 500.0, 320.0, 240.0, xi=1.0, width=640, height=480),
}
"""The cameras of the tests: a pinhole, a fisheye with ξ = 1.2 > 1, a parabolic mirror ξ = 1."""
ROTATIONS = ([0.0, 0.0, 0.05], [-0.3, 0.2, 0.3], [0.2, -0.3, 0.1], [0.4, 0.1, -0.2])
"""Camera rotations (θu, rad) relative to the board's frame: head-on to about 30° of tilt."""
DISTANCE = {"perspective": 0.5, "fisheye": 0.28, "paracatadioptric": 0.25}
"""Camera distances (m) at which the 5 × 7 board of 4 cm squares fills a good part of the image."""


def board():
    return charuco_board(5, 7, 0.04, 0.03)


def poses(camera: str) -> list[np.ndarray]:
    """``wMc`` of the views of ``camera``: the board at the world origin, seen from z < 0 by a
    camera rotated by each of :data:`ROTATIONS` whose optical axis passes 1 cm off its centre."""
    out = []
    for r in ROTATIONS:
        wMc = pose_to_matrix([0.0, 0.0, 0.0, *r])
        wMc[:3, 3] = [0.01, 0.0, 0.0] - DISTANCE[camera] * wMc[:3, 2]
        out.append(wMc)
    return out


def _in_camera(points_o: np.ndarray, wMc: np.ndarray) -> np.ndarray:
    """Points ``(..., 3)`` of the board's frame (at the world origin) in the camera frame."""
    cMw = np.linalg.inv(wMc)
    return points_o @ cMw[:3, :3].T + cMw[:3, 3]


def errors(camera: UnifiedCamera, target, wMc, pixels, found) -> np.ndarray:
    return np.linalg.norm(pixels[found] - camera.project(target.corners_in(wMc))[found], axis=-1)


# ----------------------------------------------------------------------------- the board
def test_the_corners_are_opencvs_on_the_flat_texture() -> None:
    tg = board()
    assert tg.kind == "charuco" and tg.n_points == 4 * 6 and tg.pattern == (5, 7)
    assert charuco_geometry(tg) == pytest.approx((5, 7, 0.04, 0.03))
    # OpenCV's detector on the printed texture gives each corner's id and texture position
    det = cv2.aruco.CharucoDetector(
        cv2.aruco.CharucoBoard((7, 5), 0.04, 0.03, cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_5X5_100))
    )
    # the corners are OpenCV's board corners, moved to the board's centre
    opencv_xy = det.getBoard().getChessboardCorners()[:, :2] - [0.14, 0.10]
    assert np.abs(tg.corners_o[:, :2] - opencv_xy).max() < 1e-7  # float32 there
    corners, ids, _, _ = det.detectBoard(tg.texture)
    assert ids is not None and sorted(ids.ravel()) == list(range(24))
    expected = tg.plane_to_texture(tg.corners_o[ids.ravel(), :2])
    assert np.abs(corners.reshape(-1, 2) - expected).max() < 0.25  # OpenCV's own sub-pixel step
    # corners on texel boundaries, row-major from (−x, −y), 4 cm apart, centred on the board
    colrow = tg.plane_to_texture(tg.corners_o[:, :2])
    assert np.allclose(colrow % 1.0, 0.5, atol=1e-9)
    assert np.allclose(tg.corners_o[1] - tg.corners_o[0], [0.04, 0.0, 0.0])
    assert np.allclose(tg.corners_o[6] - tg.corners_o[0], [0.0, 0.04, 0.0])
    assert np.allclose(tg.corners_o.mean(0), 0.0, atol=1e-12)
    # the saddle: diagonal neighbours of corner 0 have opposite colours ((−x, −y) square black)
    c, r = colrow[0]
    t = tg.texture
    assert t[int(r - 2), int(c - 2)] == 0 and t[int(r + 3), int(c + 3)] == 0
    assert t[int(r - 2), int(c + 3)] == 255 and t[int(r + 3), int(c - 2)] == 255
    assert tg.feature_size == pytest.approx(0.005)


@pytest.mark.parametrize(
    ("kwargs", "key"),
    [
        (dict(rows=1, cols=7, square=0.04, marker=0.03), "rows"),
        (dict(rows=2, cols=2, square=0.04, marker=0.03), "rows, cols"),
        (dict(rows=5, cols=7, square=0.04, marker=0.04), "marker"),
        (dict(rows=5, cols=7, square=-0.04, marker=0.03), "square"),
        (dict(rows=5, cols=7, square=0.04, marker=0.03, dictionary="aruco_9x9"), "dictionary"),
        (dict(rows=12, cols=12, square=0.04, marker=0.03, dictionary="aruco_4x4_50"), "dictionary"),
    ],
)
def test_bad_boards_are_named(kwargs: dict, key: str) -> None:
    with pytest.raises(TargetError, match=f"^{re.escape(key)}:") as info:
        charuco_board(**kwargs)
    assert "\n" not in str(info.value)


# ----------------------------------------------------------------------------- detection
@pytest.mark.parametrize("camera", list(CAMERAS))
def test_detected_corners_match_the_projection_to_hundredths_of_a_pixel(camera: str) -> None:
    cam, tg = CAMERAS[camera], board()
    all_errors = []
    for wMc in poses(camera):
        pixels, found, _, raw = detect_charuco(render(cam, wMc, tg, background=90), cam, tg)
        assert found.all() and raw
        assert np.isnan(pixels[~found]).all()
        e = errors(cam, tg, wMc, pixels, found)
        assert np.median(e) < 0.05 and e.max() < 0.2, (camera, np.median(e), e.max())
        all_errors.append(e)
    # measured: median 0.010 px (perspective), 0.016 (fisheye), 0.015 (paracatadioptric)
    assert np.median(np.concatenate(all_errors)) <= 0.03


@pytest.mark.parametrize("camera", ["fisheye", "paracatadioptric"])
def test_the_refinement_beats_opencvs_corners(camera: str) -> None:
    cam, tg = CAMERAS[camera], board()
    wMc = poses(camera)[1]
    img = render(cam, wMc, tg, background=90)
    px0, f0, _, _ = detect_charuco(img, cam, tg, refine=False)
    px1, f1, _, _ = detect_charuco(img, cam, tg)
    assert (f0 == f1).all()
    e0, e1 = errors(cam, tg, wMc, px0, f0), errors(cam, tg, wMc, px1, f1)
    assert np.median(e1) < 0.75 * np.median(e0) and e1.max() < e0.max(), (np.median(e1), np.median(e0))


@pytest.mark.parametrize("camera", list(CAMERAS))
def test_a_partial_view_gives_the_visible_corners_with_their_ids(camera: str) -> None:
    cam, tg = CAMERAS[camera], board()
    # the camera panned about its y axis: the board's −x part leaves the image on the left
    pan = {"perspective": 0.6, "fisheye": 1.2, "paracatadioptric": 1.2}[camera]
    wMc = pose_to_matrix([0.0, 0.0, -0.3, 0.0, 0.0, 0.0]) @ pose_to_matrix([0.0, 0.0, 0.0, 0.0, -pan, 0.0])
    truth, vis = cam.project_visible(tg.corners_in(wMc))
    inside = vis & (truth[:, 0] >= 0) & (truth[:, 0] <= cam.width - 1)
    assert 4 <= inside.sum() < tg.n_points - 4  # the set-up: a partial view
    pixels, found, _, _ = detect_charuco(render(cam, wMc, tg, background=90), cam, tg)
    assert found.sum() >= 4
    assert not (found & ~inside).any()  # nothing outside the image
    # every reported corner is the right one: far closer than the 20+ pixels between corners
    assert errors(cam, tg, wMc, pixels, found).max() < 0.3
    assert np.isnan(pixels[~found]).all()


@settings(max_examples=12, deadline=None, derandomize=True)
@given(
    camera=st.sampled_from(list(CAMERAS)),
    rotation=st.tuples(*[st.floats(-0.5, 0.5)] * 3),
    offset=st.tuples(st.floats(-0.15, 0.15), st.floats(-0.1, 0.1)),
    distance=st.floats(0.25, 0.6),
)
def test_any_view_reports_only_corners_in_the_image_with_their_ids(
    camera, rotation, offset, distance
) -> None:
    cam, tg = CAMERAS[camera], board()
    wMc = pose_to_matrix([offset[0], offset[1], -distance, *rotation])
    _, vis = cam.project_visible(tg.corners_in(wMc))
    pixels, found, _, _ = detect_charuco(render(cam, wMc, tg, background=90), cam, tg)
    assert not (found & ~vis).any()
    assert ((pixels[found] >= 0) & (pixels[found] <= [cam.width - 1, cam.height - 1])).all()
    assert np.isnan(pixels[~found]).all()
    # most corners whose four squares are whole in the image are found (OpenCV interpolates a
    # corner from the markers around it: near the image's edge they may be cut; on far views of
    # the omnidirectional cameras, squares of about 20 pixels, OpenCV misses a few)
    around = tg.corners_o[:, None, :] + 0.04 * np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]])
    uv, ok = cam.project_visible(_in_camera(around, wMc))
    whole = ok.all(-1) & ((uv >= 0) & (uv <= [cam.width - 1, cam.height - 1])).all((-1, -2))
    assert found[whole].sum() >= 0.75 * whole.sum(), (int(found[whole].sum()), int(whole.sum()))
    if found.any():  # a wrong id would be a square (20+ pixels) away
        assert errors(cam, tg, wMc, pixels, found).max() < 1.0


def test_a_rectified_view_towards_the_board_finds_it_without_scanning() -> None:
    cam, tg = CAMERAS["fisheye"], board()
    wMc = poses("fisheye")[2]
    img = render(cam, wMc, tg, background=90)
    pixels, found, n_views, raw = detect_charuco(img, cam, tg, expected=tg.corners_in(wMc), scan=False)
    assert found.all() and n_views >= 1 and not raw
    assert np.median(errors(cam, tg, wMc, pixels, found)) < 0.05


def test_an_image_without_the_board_finds_nothing() -> None:
    cam, tg = CAMERAS["paracatadioptric"], board()
    pixels, found, n_views, raw = detect_charuco(np.full((480, 640), 90, np.uint8), cam, tg)
    assert not found.any() and np.isnan(pixels).all() and raw and n_views >= 1


def test_other_targets_and_wrong_images_are_refused() -> None:
    from omniservo.imaging.targets import checkerboard

    cam = CAMERAS["perspective"]
    with pytest.raises(OmniservoError, match=r"^target: expected a ChArUco board"):
        detect_charuco(np.zeros((480, 640), np.uint8), cam, checkerboard(6, 9, 0.03))
    with pytest.raises(OmniservoError, match=r"^image: expected 480x640"):
        detect_charuco(np.zeros((48, 64), np.uint8), cam, board())


def test_detect_dispatches_charuco() -> None:
    """``detect`` sends a ChArUco target to :func:`detect_charuco` (the dispatch line of
    :func:`omniservo.imaging.detect.detect`)."""
    from omniservo.imaging.detect import detect

    cam, tg = CAMERAS["fisheye"], board()
    wMc = poses("fisheye")[1]
    det = detect(render(cam, wMc, tg, background=90), cam, tg)
    assert det.status == "ok" and det.found.all()
    assert np.median(errors(cam, tg, wMc, det.pixels, det.found)) < 0.05
