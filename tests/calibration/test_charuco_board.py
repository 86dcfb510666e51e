"""ChArUco boards in hand-eye calibration: ``--board charuco:…`` parsing and its errors, and a
calibration on rendered ChArUco views of the simulated Panda through a fisheye and a
paracatadioptric camera against the true ``eMc`` / ``bMc``."""

from __future__ import annotations

import csv
from functools import cache
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from omniservo.calibration import calibrate_hand_eye
from omniservo.calibration.files import HandEyeInputError, parse_board
from omniservo.calibration.motions import simulate_hand_eye
from omniservo.calibration.views import poses_from_pixels
from omniservo.cli import app
from omniservo.imaging.camera_file import write_camera_toml
from omniservo.imaging.charuco import charuco_geometry, detect_charuco
from omniservo.imaging.render import render
from tests.calibration.conftest import CAMERAS, N_VIEWS, NOISE_PX, SEED
from tests.calibration.test_hand_eye import errors

SPEC = "charuco:5x7:0.04:0.03"
DISTANCE = 0.34
"""Distance (m) of the planned views: the white gap of 5 mm between a marker and its square's
side is then about 3 pixels or more in the images, which the saddle refinement needs."""


# ----------------------------------------------------------------------------- --board
def test_a_charuco_spec_gives_the_board() -> None:
    tg = parse_board(SPEC)
    assert tg.kind == "charuco" and tg.dictionary == "aruco_5x5_100" and tg.n_points == 24
    assert charuco_geometry(tg) == pytest.approx((5, 7, 0.04, 0.03))
    other = parse_board("ChArUco:6X8:0.025:0.018:aruco_4x4_50")
    assert other.dictionary == "aruco_4x4_50" and other.n_points == 5 * 7
    assert charuco_geometry(other) == pytest.approx((6, 8, 0.025, 0.018))


@pytest.mark.parametrize(
    ("spec", "expected"),
    [
        ("charuco:5x7:0.04", "--board: expected charuco:ROWSxCOLS:SQUARE:MARKER[:DICTIONARY]"),
        ("charuco:5x7:0.04:0.03:aruco_4x4_50:x", "--board: expected charuco:ROWSxCOLS:SQUARE:MARKER"),
        ("charuco:5by7:0.04:0.03", "or charuco:ROWSxCOLS:SQUARE:MARKER[:DICTIONARY]"),
        ("charucoboard:5x7:0.04:0.03", "or charuco:ROWSxCOLS:SQUARE:MARKER[:DICTIONARY]"),
        ("charuco:5x7:-0.04:0.03", "--board: square: expected a positive length in metres"),
        ("charuco:5x7:0.04:abc", "--board: marker: expected a positive length in metres"),
        ("charuco:5x7:0.03:0.04", "--board: marker: the marker side must be smaller than"),
        ("charuco:5x7:0.04:0.03:aruco_9x9", "--board: dictionary: unknown marker dictionary"),
        ("charuco:12x12:0.04:0.03:aruco_4x4_50", "--board: dictionary: 'aruco_4x4_50' has 50 markers"),
        ("charuco:1x7:0.04:0.03", "--board: rows: expected an integer >= 2"),
    ],
)
def test_a_bad_charuco_spec_is_one_line_naming_board_and_the_form(spec: str, expected: str) -> None:
    with pytest.raises(HandEyeInputError) as info:
        parse_board(spec)
    message = str(info.value)
    assert message.startswith("--board: ") and expected in message and "\n" not in message


def test_the_command_refuses_a_bad_charuco_board_with_exit_code_2(tmp_path: Path) -> None:
    table = tmp_path / "poses.csv"
    with table.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["image", "x", "y", "z", "qx", "qy", "qz", "qw"])
        w.writerow(["view.png", 0.1, 0.2, 0.3, 0.0, 0.0, 0.0, 1.0])
    cam = write_camera_toml(tmp_path / "camera.toml", CAMERAS["fisheye"], ["test camera"])
    result = CliRunner().invoke(
        app,
        ["calibrate-hand-eye", str(table), "--camera", str(cam), "--board", "charuco:5x7:0.04",
         "--out", str(tmp_path / "out")],
    )  # fmt: skip
    assert result.exit_code == 2
    assert "--board: expected charuco:ROWSxCOLS:SQUARE:MARKER[:DICTIONARY]" in result.output
    assert not (tmp_path / "out").exists()


# ----------------------------------------------------------------------------- calibration
@cache
def charuco_dataset(camera: str, mode: str):
    """The simulated Panda data set with the ChArUco board: the flange poses and true ``cMo``
    of the planned views, the rendered images, the corners detected by :func:`detect_charuco`
    with :data:`NOISE_PX` of Gaussian noise, and the poses estimated from their rays."""
    board = parse_board(SPEC)
    ds = simulate_hand_eye(
        CAMERAS[camera], board, mode=mode, n_views=N_VIEWS, distance=DISTANCE, images=False, noise_px=0.0,
        seed=SEED,
    )  # fmt: skip
    cam = ds.camera
    rng = np.random.default_rng(SEED + 1)
    pixels = np.full((N_VIEWS, board.n_points, 2), np.nan)
    for i in range(N_VIEWS):
        if mode == "eye_in_hand":
            image = render(cam, ds.bMe[i] @ ds.X_true, board.with_pose(ds.target_true), background=90)
        else:
            image = render(cam, ds.X_true, board.with_pose(ds.bMe[i] @ ds.target_true), background=90)
        pixels[i], found, _, _ = detect_charuco(image, cam, board)
        assert found.sum() >= 12
    clean = pixels.copy()
    pixels = pixels + rng.normal(0.0, NOISE_PX, pixels.shape)
    return ds, board, clean, poses_from_pixels(cam, board.corners_o, pixels)


@pytest.mark.parametrize("camera", ["fisheye", "paracatadioptric"])
@pytest.mark.parametrize("mode", ["eye_in_hand", "eye_to_hand"])
def test_rendered_charuco_views_give_X_to_a_tenth_of_a_degree_and_a_millimetre(
    camera: str, mode: str
) -> None:
    ds, board, clean, views = charuco_dataset(camera, mode)
    assert views.ok.all(), views.messages
    # the detections before the noise are the projected true corners to hundredths of a pixel
    truth = ds.camera.project(board.corners_o @ np.swapaxes(ds.cMo_true[:, :3, :3], -1, -2)
                              + ds.cMo_true[:, None, :3, 3])  # fmt: skip
    seen = np.isfinite(clean).all(-1)
    detection = np.linalg.norm(clean[seen] - truth[seen], axis=-1)
    assert np.median(detection) < 0.05, np.median(detection)
    r = calibrate_hand_eye(
        ds.bMe, views.cMo, mode=mode, rays=views.rays, points=board.corners_o, camera=ds.camera
    )
    rot, tr = errors(r.X, ds.X_true)
    assert rot <= 0.1 and tr <= 1e-3, (rot, tr)
    # the residuals are the added noise: RMS close to √2 · 0.5 px
    assert 0.6 < np.sqrt(np.mean(r.view_rms_px**2)) < 0.8


def test_a_wrong_board_size_gives_a_wrong_translation() -> None:
    """The calibration above depends on the board's metric size: the same pixels read as a
    board of 5 % larger squares move the solution by millimetres (the test can fail)."""
    ds, board, _, views = charuco_dataset("fisheye", "eye_in_hand")
    scaled = poses_from_pixels(ds.camera, 1.05 * board.corners_o, views.pixels)
    r = calibrate_hand_eye(ds.bMe, scaled.cMo, mode="eye_in_hand", rays=scaled.rays,
                           points=1.05 * board.corners_o, camera=ds.camera)  # fmt: skip
    assert errors(r.X, ds.X_true)[1] > 2e-3


def test_the_command_calibrates_from_rendered_charuco_images(tmp_path: Path) -> None:
    """``calibrate-hand-eye --board charuco:…`` end to end: images written as files, corners
    found by :func:`omniservo.imaging.detect.detect` (which hands ChArUco boards to
    :func:`detect_charuco`), ``eMc`` within 0.1° and 1 mm of the truth (noise-free images)."""
    import cv2

    from omniservo.calibration.files import matrix_quaternions

    board = parse_board(SPEC)
    ds = simulate_hand_eye(
        CAMERAS["fisheye"], board, mode="eye_in_hand", n_views=N_VIEWS, distance=DISTANCE, images=False,
        noise_px=0.0, seed=SEED,
    )  # fmt: skip
    table = tmp_path / "poses.csv"
    with table.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["image", "x", "y", "z", "qx", "qy", "qz", "qw"])
        for i, row in enumerate(matrix_quaternions(ds.bMe)):
            image = render(ds.camera, ds.bMe[i] @ ds.X_true, board.with_pose(ds.target_true), background=90)
            assert cv2.imwrite(str(tmp_path / f"view_{i:02d}.png"), image)
            w.writerow([f"view_{i:02d}.png", *(f"{v:.17g}" for v in row)])
    cam = write_camera_toml(tmp_path / "camera.toml", ds.camera, ["test camera"])
    out = tmp_path / "out"
    result = CliRunner().invoke(
        app, ["calibrate-hand-eye", str(table), "--camera", str(cam), "--board", SPEC, "--out", str(out)]
    )
    assert result.exit_code == 0, result.output
    rot, tr = errors(np.loadtxt(out / "eMc.txt"), ds.X_true)
    assert rot <= 0.1 and tr <= 1e-3, (rot, tr)
    with (out / "views.csv").open() as fh:
        assert all(v["used"] == "1" for v in csv.DictReader(fh))
