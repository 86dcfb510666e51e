"""Calibration from degenerate inputs: tiny, empty and non-image files are skipped views, not
crashes; the same view given several times is one view, not several.

Truth: five rendered views of a checkerboard through a known camera, each found by the
detector; the faults are added around them.
"""

from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from omniservo.cameras.unified import UnifiedCamera
from omniservo.cli import app
from omniservo.geometry import exp_so3
from omniservo.imaging.calibrate import (
    MIN_IMAGE_SIDE,
    CalibrationError,
    board_points,
    calibrate,
    calibrate_from_corners,
    find_corners,
    read_gray,
)
from omniservo.imaging.image_files import MAX_IMAGE_PIXELS
from omniservo.imaging.render import render
from omniservo.imaging.targets import checkerboard

CAMERA = UnifiedCamera(260.0, 262.0, 322.0, 238.0, xi=0.95, k1=-0.12, k2=0.03, width=640, height=480)
ROWS, COLS, SQUARE = 6, 9, 0.04


def _pose(rotation_vector: list[float], t: list[float]) -> np.ndarray:
    M = np.eye(4)
    M[:3, :3], M[:3, 3] = exp_so3(np.array(rotation_vector)), t
    return M


@pytest.fixture(scope="module")
def views() -> list[np.ndarray]:
    """Five distinct rendered views, each showing the whole board."""
    board = checkerboard(ROWS, COLS, SQUARE, px_per_square=48)
    poses = [
        _pose([0.3, 0.0, 0.0], [0.0, 0.0, 0.35]),
        _pose([0.0, 0.4, 0.0], [0.05, 0.0, 0.3]),
        _pose([-0.3, 0.2, 0.0], [-0.05, 0.03, 0.33]),
        _pose([0.2, -0.4, 0.1], [0.0, -0.04, 0.3]),
        _pose([0.0, 0.0, 0.3], [0.02, 0.02, 0.25]),
    ]
    return [
        render(CAMERA, np.eye(4), board.with_pose(M), supersample=1, seed=k, background=100)
        for k, M in enumerate(poses)
    ]


def _write(tmp_path: Path, name: str, image: np.ndarray) -> Path:
    path = tmp_path / name
    assert cv2.imwrite(str(path), image)
    return path


def test_find_corners_on_tiny_images_finds_no_board() -> None:
    for side in (1, 2, 12, 13, MIN_IMAGE_SIDE - 1):
        assert find_corners(np.full((side, side), 100, np.uint8), ROWS, COLS) is None
        assert find_corners(np.full((side, 640), 100, np.uint8), ROWS, COLS) is None


def test_degenerate_files_are_skipped_and_the_calibration_goes_on(tmp_path: Path, views) -> None:
    good = [_write(tmp_path, f"v{k}.png", img) for k, img in enumerate(views[:4])]
    tiny = _write(tmp_path, "tiny.png", np.full((12, 12), 100, np.uint8))
    dot = _write(tmp_path, "dot.png", np.full((1, 1), 100, np.uint8))
    empty = tmp_path / "empty.png"
    empty.write_bytes(b"")
    text = tmp_path / "notes.png"
    text.write_text("not an image")
    images = [good[0], tiny, good[1], dot, empty, good[2], text, good[3], np.full((1, 1), 7, np.uint8)]
    res = calibrate(images, ROWS, COLS, SQUARE)
    np.testing.assert_array_equal(res.used, [0, 2, 5, 7])
    reasons = {s.index: s.reason for s in res.skipped}
    assert sorted(reasons) == [1, 3, 4, 6, 8]
    assert reasons[1] == f"image 12x12 too small (need at least {MIN_IMAGE_SIDE} px on each side)"
    assert reasons[3].startswith("image 1x1 too small") and reasons[8].startswith("image 1x1 too small")
    assert reasons[4] == reasons[6] == "cannot read the image (not a readable image)"
    assert (res.camera.width, res.camera.height) == (640, 480) and res.rms < 0.5


def test_too_few_views_left_after_skipping_is_a_calibration_error(tmp_path: Path, views) -> None:
    tiny = _write(tmp_path, "tiny.png", np.full((8, 8), 100, np.uint8))
    with pytest.raises(
        CalibrationError, match=r"too few usable views: 2 of 4 .*skipped .*tiny\.png: image 8x8"
    ):
        calibrate([tiny, views[0], tiny, views[1]], ROWS, COLS, SQUARE)


def test_one_view_given_five_times_is_one_view(tmp_path: Path, views) -> None:
    with pytest.raises(CalibrationError, match=r"too few usable views: 1 of 5 .*the same pixels as image 0"):
        calibrate([views[0]] * 5, ROWS, COLS, SQUARE)
    files = [_write(tmp_path, f"copy{k}.png", views[0]) for k in range(5)]  # byte-identical files
    with pytest.raises(
        CalibrationError, match=r"too few usable views: 1 of 5 .*copy1\.png: the same pixels as"
    ):
        calibrate(files, ROWS, COLS, SQUARE)


def test_repeated_views_are_skipped_among_distinct_ones(views) -> None:
    res = calibrate([views[0], views[1], views[0], views[2], views[3], views[1].copy()], ROWS, COLS, SQUARE)
    np.testing.assert_array_equal(res.used, [0, 1, 3, 4])
    assert [(s.index, s.reason) for s in res.skipped] == [
        (2, "the same pixels as image 0 (a repeated view)"),
        (5, "the same pixels as image 1 (a repeated view)"),
    ]


def test_identical_corner_sets_are_one_view(views) -> None:
    corners = [find_corners(img, ROWS, COLS) for img in views[:4]]
    assert all(c is not None for c in corners)
    with pytest.raises(CalibrationError, match=r"too few usable views: 1 of 5 .*the same corners as view 0"):
        calibrate_from_corners([corners[0]] * 5, ROWS, COLS, SQUARE, (640, 480))
    nudged = corners[1] + 1e-12  # identical to 1e-9 px
    res = calibrate_from_corners([*corners, nudged], ROWS, COLS, SQUARE, (640, 480))
    np.testing.assert_array_equal(res.used, [0, 1, 2, 3])
    assert [(s.index, s.reason) for s in res.skipped] == [(4, "the same corners as view 1 (a repeated view)")]


def test_an_oversized_image_is_skipped_from_its_header_before_decoding(tmp_path: Path, views) -> None:
    from PIL import Image

    good = [_write(tmp_path, f"v{k}.png", img) for k, img in enumerate(views[:3])]
    side = int(MAX_IMAGE_PIXELS**0.5) + 1  # 10001 x 10001: a 1-bit PNG of a few kB
    huge = tmp_path / "huge.png"
    Image.new("1", (side, side)).save(huge)
    bomb = tmp_path / "bomb.png"  # 30000 x 30000, the size Pillow itself refuses to open
    Image.new("1", (30000, 30000)).save(bomb)
    start = time.perf_counter()
    res = calibrate([huge, *good, bomb], ROWS, COLS, SQUARE)
    assert time.perf_counter() - start < 30.0  # decoding the two would take minutes
    reasons = {s.index: s.reason for s in res.skipped}
    assert reasons == {
        0: f"cannot read the image (image of {side}x{side} pixels, over the limit of 100,000,000 pixels)",
        4: "cannot read the image (image larger than the limit of 100,000,000 pixels)",
    }
    np.testing.assert_array_equal(res.used, [1, 2, 3])
    assert (res.camera.width, res.camera.height) == (640, 480)
    with pytest.raises(CalibrationError, match=rf"{huge}: cannot read the image \(image of {side}x{side}"):
        read_gray(huge)


def test_a_board_too_large_for_the_images_is_refused_before_any_allocation(tmp_path: Path, views) -> None:
    good = [_write(tmp_path, f"v{k}.png", img) for k, img in enumerate(views[:3])]
    for call in (
        lambda: board_points(100_000, 100_000, SQUARE),
        lambda: calibrate(good, 100_000, 100_000, SQUARE),
        lambda: calibrate_from_corners([None] * 3, 100_000, 100_000, SQUARE, (640, 480)),
    ):
        with pytest.raises(CalibrationError, match=r"100000 x 100000 checkerboard"):
            call()
    # 201 x 101 squares of at least 4 px need 324,816 px, more than a 640 x 480 image has
    with pytest.raises(CalibrationError, match=rf"^{good[0]}: a 200 x 100 checkerboard .* 640x480 image"):
        calibrate(good, 200, 100, SQUARE)
    with pytest.raises(CalibrationError, match=r"^image_size: a 200 x 100 checkerboard"):
        calibrate_from_corners([None] * 3, 200, 100, SQUARE, (640, 480))
    assert board_points(119, 159, SQUARE).shape == (119 * 159, 3)  # 120 x 160 squares of 4 px fit
    args = ["calibrate", *map(str, good), "--rows", "100000", "--cols", "100000", "--square", "0.04"]
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 2, r.output
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: rows x cols: a 100000 x 100000 checkerboard")
