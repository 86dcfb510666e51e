"""Calibration of a unified camera (``cv2.omnidir``) from views of a checkerboard.

Independent truth: a known camera with ξ ≈ 1 and distortion. Its views of a checkerboard are
either the board's corners projected through the model plus Gaussian noise, or rendered
images (``omniservo.imaging.render``) whose corners the detector has to find. The calibrated
camera must reproduce the true viewing rays: over a pixel grid covering the image area the
views cover, the angle between the rays lifted by both cameras, after the best common
rotation (orthogonal Procrustes), is below 0.1° (median); the RMS reprojection error is below
0.5 px.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import cv2
import numpy as np
import pytest
from matplotlib.path import Path as Polygon
from typer.testing import CliRunner

from omniservo import load_scenario
from omniservo.cameras.unified import UnifiedCamera
from omniservo.cli import app
from omniservo.geometry import exp_so3
from omniservo.imaging.calibrate import (
    CalibrationError,
    CalibrationResult,
    board_points,
    calibrate,
    calibrate_from_corners,
    find_corners,
)
from omniservo.imaging.camera_file import camera_from_opencv, camera_table, camera_toml, write_camera_toml
from omniservo.imaging.render import render
from omniservo.imaging.targets import checkerboard
from omniservo.scenarios.build import build_camera

TRUE = UnifiedCamera(
    260.0, 262.0, 322.0, 238.0, xi=0.95, k1=-0.12, k2=0.03, p1=8e-4, p2=-5e-4, width=640, height=480
)
ROWS, COLS, SQUARE = 6, 9, 0.04
N_VIEWS = 15
runner = CliRunner()


# ----------------------------------------------------------------------------- the views
def _facing(d: np.ndarray) -> np.ndarray:
    """A rotation whose z axis is the unit vector ``d`` (the board's frame, looking away)."""
    z = d / np.linalg.norm(d)
    x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], -1)


def board_poses(camera: UnifiedCamera, n: int, seed: int) -> list[np.ndarray]:
    """``cMo (4, 4)`` of ``n`` views of the checkerboard (camera frame = world frame).

    The board's centre is on the ray of a random pixel, 0.2–0.4 m away, the board roughly
    facing the camera (tilts up to ±0.6 rad); only views whose whole board, white margin
    included, lies inside the image are kept.
    """
    board = checkerboard(ROWS, COLS, SQUARE, px_per_square=48)
    W, H = board.size
    outline = np.array([[-W / 2, -H / 2, 0], [W / 2, -H / 2, 0], [W / 2, H / 2, 0], [-W / 2, H / 2, 0]])
    s = np.linspace(0.0, 1.0, 20)[:, None]
    edge = np.concatenate([outline[i] + s * (outline[(i + 1) % 4] - outline[i]) for i in range(4)])
    rng = np.random.default_rng(seed)
    poses: list[np.ndarray] = []
    while len(poses) < n:
        d = camera.lift(rng.uniform([40.0, 40.0], [600.0, 440.0])[None])[0]
        R = _facing(d) @ exp_so3(rng.uniform(-0.6, 0.6, 3) * np.array([1.0, 1.0, 0.5]))
        M = np.eye(4)
        M[:3, :3], M[:3, 3] = R, rng.uniform(0.2, 0.4) * d
        uv, vis = camera.project_visible(edge @ R.T + M[:3, 3])
        if vis.all() and (uv.min(0) >= 3).all() and uv[:, 0].max() <= 637 and uv[:, 1].max() <= 477:
            poses.append(M)
    return poses


@pytest.fixture(scope="module")
def rendered_views() -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Rendered images of the checkerboard and the true pixels of its inner corners."""
    board = checkerboard(ROWS, COLS, SQUARE, px_per_square=48)
    images, truth = [], []
    for k, cMo in enumerate(board_poses(TRUE, N_VIEWS, seed=1)):
        target = board.with_pose(cMo)
        images.append(
            render(
                TRUE, np.eye(4), target, supersample=2, noise_std=2.0, blur_sigma=0.6, seed=k, background=100
            )
        )
        truth.append(TRUE.project(target.corners_in(np.eye(4))))
    return images, truth


def projected_corners(seed: int, noise_px: float) -> list[np.ndarray]:
    """The board's corners (in :func:`board_points`' order) projected through the true camera."""
    obj = board_points(ROWS, COLS, SQUARE)
    obj = obj - obj.mean(0)
    rng = np.random.default_rng(seed)
    views = []
    for cMo in board_poses(TRUE, N_VIEWS, seed):
        uv = TRUE.project(obj @ cMo[:3, :3].T + cMo[:3, 3])
        views.append(uv + rng.normal(0.0, noise_px, uv.shape))
    return views


# ----------------------------------------------------------------------------- the measure
def ray_deviation_deg(true: UnifiedCamera, est: UnifiedCamera, corner_sets, step: float = 4.0) -> np.ndarray:
    """Angles (degrees) between the rays of ``true`` and ``est`` over the pixels of a grid
    (``step`` px) inside the union of the views' corner hulls, after the best rotation."""
    us, vs = np.meshgrid(np.arange(0.0, true.width, step), np.arange(0.0, true.height, step))
    grid = np.stack([us.ravel(), vs.ravel()], -1)
    inside = np.zeros(len(grid), dtype=bool)
    for c in corner_sets:
        hull = cv2.convexHull(np.asarray(c, dtype=np.float32)).reshape(-1, 2)
        inside |= Polygon(hull).contains_points(grid)
    assert inside.mean() > 0.25  # the views cover a good part of the image
    a, b = true.lift(grid[inside]), est.lift(grid[inside])
    assert np.isfinite(a).all() and np.isfinite(b).all()
    # orthogonal Procrustes: the rotation Q maximising Σ aᵢ · Q bᵢ
    U, _, Vt = np.linalg.svd(a.T @ b)
    Q = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    cos = np.clip(np.einsum("ij,ij->i", a, b @ Q.T), -1.0, 1.0)
    return np.degrees(np.arccos(cos))


# ----------------------------------------------------------------------------- from corners
def test_calibration_from_projected_corners_recovers_the_camera() -> None:
    noise = 0.15
    views = projected_corners(seed=3, noise_px=noise)
    res = calibrate_from_corners(views, ROWS, COLS, SQUARE, (640, 480))
    assert res.n_views == N_VIEWS and res.skipped == ()
    np.testing.assert_array_equal(res.used, np.arange(N_VIEWS))
    assert (res.camera.width, res.camera.height) == (640, 480)
    # the residual of a good fit is the noise: √2 σ per point, a little less for the fitted dof
    assert 0.8 * math.sqrt(2) * noise < res.rms < 1.05 * math.sqrt(2) * noise < 0.5
    assert res.rms == pytest.approx(math.sqrt(np.mean(res.per_view_rms**2)), rel=1e-12)
    ang = ray_deviation_deg(TRUE, res.camera, res.corners)
    assert np.median(ang) < 0.1, (np.median(ang), ang.max())
    assert ang.max() < 0.2
    # the library's model reprojects the views exactly as OpenCV's optimiser did
    obj = res.object_points
    for j in range(res.n_views):
        R, _ = cv2.Rodrigues(res.rvecs[j])
        uv = res.camera.project(obj @ R.T + res.tvecs[j])
        err = math.sqrt(((uv - res.corners[j]) ** 2).sum(-1).mean())
        assert err == pytest.approx(res.per_view_rms[j], rel=1e-9)


def test_views_without_corners_are_reported_as_skipped() -> None:
    views: list[np.ndarray | None] = list(projected_corners(seed=4, noise_px=0.1))
    views[2] = None
    views[7] = None
    names = [f"img{i}.png" for i in range(len(views))]
    res = calibrate_from_corners(views, ROWS, COLS, SQUARE, (640, 480), names=names)
    assert [(s.index, s.name) for s in res.skipped] == [(2, "img2.png"), (7, "img7.png")]
    assert all(s.reason == "checkerboard not found" for s in res.skipped)
    assert res.n_views == N_VIEWS - 2 and 2 not in res.used and 7 not in res.used


def test_too_few_views_and_bad_corner_sets_raise() -> None:
    views = projected_corners(seed=5, noise_px=0.1)
    with pytest.raises(CalibrationError, match="too few usable views: 2 of 4"):
        calibrate_from_corners([views[0], None, views[1], None], ROWS, COLS, SQUARE, (640, 480))
    with pytest.raises(CalibrationError, match=r"view 1: expected 6 x 9 = 54 corners"):
        calibrate_from_corners([views[0], views[1][:50]], ROWS, COLS, SQUARE, (640, 480))
    bad = views[2].copy()
    bad[3, 0] = np.nan
    with pytest.raises(CalibrationError, match="view 0: the corners are not all finite"):
        calibrate_from_corners([bad, *views[3:6]], ROWS, COLS, SQUARE, (640, 480))
    for kw, key in (({"rows": 1}, "rows"), ({"square": -0.1}, "square"), ({"square": math.nan}, "square")):
        args = {"rows": ROWS, "cols": COLS, "square": SQUARE, **kw}
        with pytest.raises(CalibrationError, match=rf"^{key}:"):
            calibrate_from_corners(views, args["rows"], args["cols"], args["square"], (640, 480))


# ----------------------------------------------------------------------------- rendered images
def test_detected_corners_match_the_true_projection(rendered_views) -> None:
    images, truth = rendered_views
    errors = []
    for img, uv in zip(images, truth, strict=True):
        found = find_corners(img, ROWS, COLS)
        assert found is not None
        # the detector may start from either end of the board
        errors.append(min((np.linalg.norm(f - uv, axis=1) for f in (found, found[::-1])), key=np.max))
    errors = np.concatenate(errors)
    assert np.median(errors) < 0.15 and errors.max() < 0.5, (np.median(errors), errors.max())


@pytest.fixture(scope="module")
def rendered_calibration(rendered_views) -> CalibrationResult:
    return calibrate(rendered_views[0], ROWS, COLS, SQUARE)


def test_calibration_from_rendered_images_recovers_the_camera(rendered_calibration) -> None:
    res = rendered_calibration
    assert res.n_views == N_VIEWS, res.skipped
    assert res.rms < 0.5
    ang = ray_deviation_deg(TRUE, res.camera, res.corners)
    assert np.median(ang) < 0.1, (np.median(ang), ang.max())
    assert ang.max() < 0.1


def test_an_image_without_a_board_is_skipped_and_named(rendered_views) -> None:
    images, _ = rendered_views
    blank = np.full((480, 640), 100, dtype=np.uint8)
    res = calibrate(
        [blank, *images[:5]], ROWS, COLS, SQUARE, names=["blank.png"] + [f"v{i}" for i in range(5)]
    )
    assert [(s.index, s.name, s.reason) for s in res.skipped] == [(0, "blank.png", "checkerboard not found")]
    np.testing.assert_array_equal(res.used, np.arange(1, 6))


def test_image_input_errors(tmp_path: Path, rendered_views) -> None:
    images, _ = rendered_views
    missing = tmp_path / "missing.png"
    with pytest.raises(CalibrationError, match=rf"{missing}: cannot read the image \(no such file\)"):
        calibrate([images[0], missing], ROWS, COLS, SQUARE)
    garbage = tmp_path / "garbage.png"
    garbage.write_bytes(b"not an image")
    with pytest.raises(CalibrationError, match=rf"{garbage}: cannot read the image \(not a readable image\)"):
        calibrate([garbage], ROWS, COLS, SQUARE)
    with pytest.raises(CalibrationError, match=r"image 1: image size 320x240 differs"):
        calibrate([images[0], cv2.resize(images[1], (320, 240))], ROWS, COLS, SQUARE)
    with pytest.raises(CalibrationError, match="images: no image given"):
        calibrate([], ROWS, COLS, SQUARE)


# ----------------------------------------------------------------------------- OpenCV values, TOML
def test_camera_from_opencv_reproduces_opencv_projection() -> None:
    K = np.array([[512.0, 0.7, 330.5], [0.0, 508.0, 241.25], [0.0, 0.0, 1.0]])
    D = np.array([[-0.21, 0.05, 1e-3, -2e-3]])
    xi = np.array([[1.3]])
    cam = camera_from_opencv(K, D, xi, 640, 480)
    np.testing.assert_array_equal(cam.K, K)
    assert cam.distortion == tuple(D.ravel()) and cam.xi == 1.3 and (cam.width, cam.height) == (640, 480)
    X = np.array([[0.2, -0.1, 1.0], [-0.4, 0.3, 0.5], [0.6, 0.5, 0.2]])
    ref, _ = cv2.omnidir.projectPoints(X[None], np.zeros(3), np.zeros(3), K, 1.3, D)
    np.testing.assert_allclose(cam.project(X), ref[0], rtol=0, atol=1e-9)
    for args, key in (
        ((np.eye(2), D, xi), "K"),
        ((np.array([[1.0, 0, 0], [1.0, 1, 0], [0, 0, 1]]), D, xi), "K"),
        ((K, D[:, :3], xi), "D"),
        ((K, D, [1.0, 2.0]), "xi"),
        ((K, D, -0.5), "xi"),
        ((K, np.array([math.nan, 0, 0, 0]), xi), "k1"),
    ):
        with pytest.raises(CalibrationError, match=rf"\b{key}\b"):
            camera_from_opencv(*args, 640, 480)


SCENARIO_HEAD = 'name = "calibrated"\nscheme = "ibvs-sphere"\n'
SCENARIO_TAIL = """
[target]
points = [[-0.1, -0.1, 0.0], [0.1, -0.1, 0.0], [0.1, 0.1, 0.0], [-0.1, 0.1, 0.0]]
[desired]
t = [0.0, 0.0, -0.75]
[initial]
t = [0.02, 0.01, -0.8]
"""


def _scenario_camera(tmp_path: Path, camera_text: str) -> UnifiedCamera:
    path = tmp_path / "scenario.toml"
    path.write_text(SCENARIO_HEAD + camera_text + SCENARIO_TAIL, encoding="utf-8")
    return build_camera(load_scenario(path).camera)


def test_camera_table_round_trips_through_a_scenario(tmp_path: Path) -> None:
    cam = UnifiedCamera(
        401.123456789, 399.5, 320.25, 239.75, xi=0.97, skew=0.01, k1=-0.2, k2=0.03, p1=1e-4, p2=-3e-4,
        width=640, height=480,
    )  # fmt: skip
    table = camera_table(cam)
    expected_keys = {"model", "fx", "fy", "cx", "cy", "skew", "xi", "k1", "k2", "p1", "p2", "width", "height"}
    assert set(table) == expected_keys and table["model"] == "unified"
    out = write_camera_toml(tmp_path / "sub" / "camera.toml", cam, ["a comment"])
    text = out.read_text(encoding="utf-8")
    assert text.startswith("# a comment\n") and text == camera_toml(cam, ["a comment"])
    assert tomllib.loads(text)["camera"] == table
    assert not [p for p in out.parent.iterdir() if p.name != "camera.toml"]  # no temporary left
    assert _scenario_camera(tmp_path, text) == cam


# ----------------------------------------------------------------------------- command line
def test_cli_calibrate_writes_a_usable_camera_table(
    tmp_path: Path, rendered_views, rendered_calibration
) -> None:
    images, _ = rendered_views
    paths = []
    for k, img in enumerate(images):
        p = tmp_path / f"view{k:02d}.png"
        assert cv2.imwrite(str(p), img)
        paths.append(str(p))
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((480, 640), 100, dtype=np.uint8))
    out = tmp_path / "camera.toml"
    args = ["calibrate", *paths, str(blank), "--pattern", "checkerboard"]
    args += ["--rows", str(ROWS), "--cols", str(COLS), "--square", str(SQUARE), "--out", str(out)]
    r = runner.invoke(app, args)
    assert r.exit_code == 0, r.output
    assert "RMS reprojection" in r.stdout and f"{N_VIEWS} of {N_VIEWS + 1}" in r.stdout
    assert "blank.png" in r.stdout and "checkerboard not found" in r.stdout
    text = out.read_text(encoding="utf-8")
    assert "skipped" in text and "RMS reprojection error" in text
    cam = _scenario_camera(tmp_path, text)
    assert (cam.width, cam.height) == (640, 480) and cam.has_distortion
    # PNG is lossless: the file holds the calibration of the images, at full precision
    assert cam == rendered_calibration.camera


def test_cli_calibrate_bad_input_exits_2(tmp_path: Path, rendered_views) -> None:
    images, _ = rendered_views
    paths = []
    for k, img in enumerate(images[:2]):
        p = tmp_path / f"v{k}.png"
        cv2.imwrite(str(p), img)
        paths.append(str(p))
    base = ["--rows", str(ROWS), "--cols", str(COLS), "--square", str(SQUARE)]
    missing = tmp_path / "nope.png"
    r = runner.invoke(app, ["calibrate", *paths, str(missing), *base])
    assert r.exit_code == 2 and str(missing) in r.stderr and "cannot read the image" in r.stderr
    r = runner.invoke(app, ["calibrate", *paths, *base])
    assert r.exit_code == 2 and "too few usable views: 2 of 2" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    r = runner.invoke(app, ["calibrate", *paths, *base, "--pattern", "circles"])
    assert r.exit_code == 2 and "--pattern" in r.stderr
    r = runner.invoke(app, ["calibrate", *paths, "--rows", "6", "--cols", "9", "--square", "-1"])
    assert r.exit_code == 2 and "square" in r.stderr
    r = runner.invoke(app, ["calibrate", *paths, "--rows", "6", "--cols", "9"])
    assert r.exit_code == 2  # --square is required
