"""Tests of the planar targets: texture layout against the documented plane ↔ texture map.

Independent truths: the colours of the texels on either side of each feature point (read
from the texture array), OpenCV's own marker detector run on the flat texture, and rigid
transforms written out by hand.
"""

from __future__ import annotations

import itertools
import math
import os

import cv2
import numpy as np
import pytest

from omniservo.errors import OmniservoError
from omniservo.geometry import pose_to_matrix
from omniservo.imaging.targets import (
    DICTIONARIES,
    PlanarTarget,
    aruco_grid,
    checkerboard,
    image_target,
    plane_pose,
)


def texel(target: PlanarTarget, xy) -> int:
    """Value of the texel containing the plane point ``xy`` (metres, frame o)."""
    col, row = target.plane_to_texture(np.asarray(xy, dtype=float))
    return int(target.texture[round(row), round(col)])


def test_plane_texture_map_is_the_documented_one():
    tg = checkerboard(3, 4, 0.05, px_per_square=10)
    h, w = tg.texture.shape
    W, H = tg.size
    # Texture edges at col = -1/2 and w - 1/2; the first texel centre at -W/2 + half a texel.
    np.testing.assert_allclose(tg.plane_to_texture([-W / 2, -H / 2]), [-0.5, -0.5])
    np.testing.assert_allclose(tg.plane_to_texture([W / 2, H / 2]), [w - 0.5, h - 0.5])
    np.testing.assert_allclose(
        tg.plane_to_texture([-W / 2 + 0.5 * W / w, -H / 2 + 0.5 * H / h]), [0.0, 0.0], atol=1e-12
    )
    xy = np.random.default_rng(0).uniform(-0.1, 0.1, (20, 2))
    np.testing.assert_allclose(tg.texture_to_plane(tg.plane_to_texture(xy)), xy, atol=1e-12)


def test_checkerboard_corners_sit_between_squares_of_alternating_colour():
    rows, cols, sq = 4, 5, 0.03
    tg = checkerboard(rows, cols, sq, px_per_square=16)
    assert tg.corners_o.shape == (rows * cols, 3)
    np.testing.assert_array_equal(tg.ids, np.arange(rows * cols))
    np.testing.assert_allclose(tg.corners_o[:, 2], 0.0)
    eps = 0.25 * sq
    for k, (x, y, _) in enumerate(tg.corners_o):
        r, c = divmod(k, cols)
        # Square (r, c) of the board lies to the (-x, -y) side of inner corner (r, c); square
        # (i, j) is black where i + j is even.
        expect = 0 if (r + c) % 2 == 0 else 255
        assert texel(tg, [x - eps, y - eps]) == expect
        assert texel(tg, [x + eps, y + eps]) == expect
        assert texel(tg, [x + eps, y - eps]) == 255 - expect
        assert texel(tg, [x - eps, y + eps]) == 255 - expect
    # Corner (0, 0) is at the -x, -y end, ids row-major along x.
    assert tg.corners_o[0, 0] < tg.corners_o[1, 0] and tg.corners_o[0, 1] < tg.corners_o[cols, 1]
    # The white margin: one square by default.
    W, H = tg.size
    assert math.isclose(W, (cols + 1) * sq + 2 * sq) and math.isclose(H, (rows + 1) * sq + 2 * sq)
    assert texel(tg, [-W / 2 + 0.5 * sq, 0.0]) == 255


def test_tag_corners_bound_the_black_squares_in_opencv_order():
    tg = aruco_grid(2, 3, 0.06, 0.02, dictionary="apriltag_36h11", px_per_module=8, first_id=5)
    assert tg.kind == "tags" and tg.n_points == 24
    tags = np.arange(5, 11)
    np.testing.assert_array_equal(tg.ids, (tags[:, None] * 4 + np.arange(4)).ravel())
    q = tg.corners_o[:, :2].reshape(6, 4, 2)
    # TL, TR, BR, BL: (-,-), (+,-), (+,+), (-,+)
    np.testing.assert_allclose(q[:, 1, 0] - q[:, 0, 0], 0.06)
    np.testing.assert_allclose(q[:, 3, 1] - q[:, 0, 1], 0.06)
    np.testing.assert_allclose(q[:, 2], q[:, 0] + 0.06)
    eps = 0.25 * tg.feature_size
    inward = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]]) * eps
    for quad in q:
        for corner, d in zip(quad, inward, strict=True):
            assert texel(tg, corner + d) == 0  # the marker's black border
            assert texel(tg, corner - d) == 255  # the white surround


def test_tag_texture_decodes_with_opencv_at_the_stated_corners():
    tg = aruco_grid(2, 2, 0.05, 0.02, dictionary="aruco_4x4_50", px_per_module=10)
    dic = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    corners, ids, _ = cv2.aruco.ArucoDetector(dic, params).detectMarkers(tg.texture)
    assert sorted(ids.ravel().tolist()) == [0, 1, 2, 3]
    stated = tg.plane_to_texture(tg.corners_o[:, :2])
    for c, i in zip(corners, ids.ravel(), strict=True):
        np.testing.assert_allclose(c.reshape(4, 2), stated[4 * i : 4 * i + 4], atol=1.0)


def test_corners_in_world_and_camera_frames():
    wMo = pose_to_matrix([0.1, -0.2, 1.5, 0.3, -0.2, 0.5])
    tg = checkerboard(2, 3, 0.1, wMo=wMo)
    R, t = wMo[:3, :3], wMo[:3, 3]
    np.testing.assert_allclose(tg.corners_w(), tg.corners_o @ R.T + t)
    wMc = pose_to_matrix([0.5, 0.0, -1.0, 0.0, 0.2, 0.0])
    Xc = tg.corners_in(wMc)
    np.testing.assert_allclose(Xc @ wMc[:3, :3].T + wMc[:3, 3], tg.corners_w(), atol=1e-12)
    moved = tg.with_pose(np.eye(4))
    assert moved.texture is tg.texture
    np.testing.assert_allclose(moved.corners_w(), tg.corners_o)


def test_plane_pose_faces_the_normal():
    T = plane_pose([0.0, -1.0, 0.7], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0])
    R = T[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(R[:, 2], [0.0, -1.0, 0.0])  # z_o = -normal
    np.testing.assert_allclose(R[:, 0], [1.0, 0.0, 0.0])
    # The viewer at the world origin is on the printed (z < 0) side.
    assert (np.linalg.inv(T) @ [0.0, 0.0, 0.0, 1.0])[2] < 0
    with pytest.raises(OmniservoError, match="x_axis_w"):
        plane_pose([0, 0, 0], [0, 0, 1], [0, 0, 2])


def test_texture_pyramid_levels_halve():
    tg = aruco_grid(1, 1, 0.1, 0.0, px_per_module=16)
    sizes = [lv.shape for lv in tg.levels]
    assert sizes[0] == tg.texture.shape
    for a, b in itertools.pairwise(sizes):
        assert b == ((a[0] + 1) // 2, (a[1] + 1) // 2)
    assert min(sizes[-1]) < 16


def test_image_target_reads_a_file(tmp_path):
    img = np.zeros((40, 60, 3), dtype=np.uint8)
    img[:, 30:] = 255
    path = tmp_path / "half.png"
    cv2.imwrite(str(path), img)
    tg = image_target(path, None, (0.6, 0.4))
    assert tg.texture.shape == (40, 60) and tg.kind == "image"
    assert texel(tg, [-0.2, 0.0]) == 0 and texel(tg, [0.2, 0.0]) == 255
    np.testing.assert_allclose(tg.corners_o[:, :2], [[-0.3, -0.2], [0.3, -0.2], [0.3, 0.2], [-0.3, 0.2]])


def test_image_target_error_names_the_file(tmp_path):
    missing = tmp_path / "nope.png"
    with pytest.raises(OmniservoError, match=r"nope\.png"):
        image_target(missing, None, (1.0, 1.0))
    junk = tmp_path / "junk.png"
    junk.write_bytes(b"not an image")
    with pytest.raises(OmniservoError, match=r"junk\.png: cannot read"):
        image_target(junk, None, (1.0, 1.0))


def test_an_oversized_or_fifo_texture_is_refused_before_decoding(tmp_path):
    from PIL import Image

    huge = tmp_path / "huge.png"
    Image.new("1", (12000, 9000)).save(huge)  # 108 Mpx in a few kB
    with pytest.raises(OmniservoError, match=r"huge\.png: cannot read the image file \(image of 12000x9000"):
        image_target(huge, None, (1.0, 1.0))
    if hasattr(os, "mkfifo"):
        os.mkfifo(tmp_path / "pipe.png")  # opening it would block: refused from stat
        with pytest.raises(OmniservoError, match=r"pipe\.png: .*not a regular file \(a FIFO"):
            image_target(tmp_path / "pipe.png", None, (1.0, 1.0))


def test_bad_arguments_give_clear_errors():
    with pytest.raises(OmniservoError, match="dictionary: unknown marker dictionary 'nope'"):
        aruco_grid(1, 1, 0.1, 0.0, dictionary="nope")
    with pytest.raises(OmniservoError, match="spacing"):
        aruco_grid(2, 2, 0.1, 0.001)
    with pytest.raises(OmniservoError, match="rows"):
        checkerboard(1, 4, 0.1)
    with pytest.raises(OmniservoError, match="square"):
        checkerboard(3, 4, -0.1)
    with pytest.raises(OmniservoError, match="wMo"):
        checkerboard(3, 4, 0.1, wMo=np.ones((4, 4)))
    with pytest.raises(OmniservoError, match="needs ids"):
        aruco_grid(10, 10, 0.1, 0.05, dictionary="aruco_4x4_50")
    assert {"apriltag_36h11", "aruco_4x4_50", "aruco_original"} <= set(DICTIONARIES)
