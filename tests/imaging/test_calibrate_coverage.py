"""The coverage of the image by the views of a calibration, and its warning.

Independent truth: the known camera of ``test_calibrate`` (ξ = 0.95 with distortion). Views
of the board near the image centre calibrate the centre well and the outer image badly (its
rays, compared with the true camera's, are off by far more); the covered area is checked
against a full-resolution point-in-polygon test of the views' corner hulls.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from matplotlib.path import Path as Polygon
from typer.testing import CliRunner

from omniservo.cli import app
from omniservo.geometry import exp_so3
from omniservo.imaging.calibrate import board_points, calibrate_from_corners
from omniservo.imaging.coverage import SIDES, image_coverage
from omniservo.imaging.render import render
from omniservo.imaging.targets import checkerboard
from tests.imaging.test_calibrate import COLS, ROWS, SQUARE, TRUE, _facing, board_poses

CENTRE = np.array([TRUE.cx, TRUE.cy])


def central_poses(n: int, seed: int, radius: float) -> list[np.ndarray]:
    """``cMo`` of ``n`` views whose board centre lies within ``radius`` px of the image centre."""
    rng = np.random.default_rng(seed)
    poses = []
    for _ in range(n):
        a, r = rng.uniform(0, 2 * np.pi), radius * np.sqrt(rng.uniform())
        d = TRUE.lift((CENTRE + r * np.array([np.cos(a), np.sin(a)]))[None])[0]
        M = np.eye(4)
        M[:3, :3] = _facing(d) @ exp_so3(rng.uniform(-0.6, 0.6, 3) * np.array([1.0, 1.0, 0.5]))
        M[:3, 3] = rng.uniform(0.35, 0.5) * d
        poses.append(M)
    return poses


def corners_of(poses: list[np.ndarray], seed: int) -> list[np.ndarray]:
    obj = board_points(ROWS, COLS, SQUARE)
    obj = obj - obj.mean(0)
    rng = np.random.default_rng(seed)
    return [TRUE.project(obj @ M[:3, :3].T + M[:3, 3]) + rng.normal(0, 0.07, (ROWS * COLS, 2)) for M in poses]


def ray_error_deg(est, pixels: np.ndarray) -> np.ndarray:
    """Angles between the true and the calibrated rays of ``pixels`` after the best rotation."""
    a, b = TRUE.lift(pixels), est.lift(pixels)
    U, _, Vt = np.linalg.svd(a.T @ b)
    Q = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    return np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", a, b @ Q.T), -1.0, 1.0)))


def test_views_near_the_centre_are_warned_about_and_calibrate_the_outer_image_badly() -> None:
    corners = corners_of(central_poses(15, seed=0, radius=100.0), seed=0)
    res = calibrate_from_corners(corners, ROWS, COLS, SQUARE, (640, 480))
    us, vs = np.meshgrid(np.arange(0.0, 640.0, 4.0), np.arange(0.0, 480.0, 4.0))
    grid = np.stack([us.ravel(), vs.ravel()], -1)
    r = np.linalg.norm(grid - CENTRE, axis=-1)
    inner, outer = ray_error_deg(res.camera, grid[r < 100]), ray_error_deg(res.camera, grid[r > 300])
    assert res.rms < 0.15 and np.median(inner) < 0.1  # nothing in the RMS or the centre shows it
    assert np.median(outer) > 0.5  # but the outer image is off (about 1.5 degrees here)

    cov = image_coverage(res.camera, res.corners)
    inside = np.zeros(len(grid), dtype=bool)
    for c in res.corners:
        inside |= Polygon(cv2.convexHull(c.astype(np.float32)).reshape(-1, 2)).contains_points(grid)
    assert abs(cov.fraction - inside.mean()) < 0.02
    band = (np.abs(grid[:, 0] - 320) > 160) | (np.abs(grid[:, 1] - 240) > 120)
    assert abs(cov.outer - inside[band].mean()) < 0.02 and cov.outer < 0.01
    assert cov.bare == list(SIDES)
    assert cov.warning is not None and cov.warning.startswith(
        "the views cover under 10% of the image's outer top (0%), bottom (0%), left (0%) and right"
    )


def test_views_spread_over_the_image_cover_every_side_without_a_warning() -> None:
    corners = corners_of(board_poses(TRUE, 40, seed=5), seed=1)
    res = calibrate_from_corners(corners, ROWS, COLS, SQUARE, (640, 480))
    cov = image_coverage(res.camera, res.corners)
    assert cov.warning is None and min(cov.sides.values()) >= 0.1, cov.sides
    assert cov.fraction > 0.3


def test_cli_calibrate_warns_and_draws_the_coverage(tmp_path: Path) -> None:
    board = checkerboard(ROWS, COLS, SQUARE, px_per_square=48)
    paths = []
    for k, M in enumerate(central_poses(6, seed=2, radius=80.0)):
        image = render(TRUE, np.eye(4), board.with_pose(M), supersample=1, seed=k, background=100)
        paths.append(tmp_path / f"c{k}.png")
        assert cv2.imwrite(str(paths[-1]), image)
    out = tmp_path / "camera.toml"
    args = ["calibrate", *map(str, paths), "--rows", str(ROWS), "--cols", str(COLS), "--square", str(SQUARE)]
    r = CliRunner().invoke(app, [*args, "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "image covered" in r.stdout and "outer quarters: top 0%" in r.stdout
    (line,) = r.stderr.strip().splitlines()
    assert line.startswith("warning: the views cover under 10% of the image's outer top (0%)")
    figure = cv2.imread(str(tmp_path / "camera-coverage.png"))
    assert figure is not None and figure.shape[0] > 300
    text = out.read_text(encoding="utf-8")
    assert "# The views cover" in text and "# warning: the views cover under 10%" in text
