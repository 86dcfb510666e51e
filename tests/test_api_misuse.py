"""Misuse of the public API ends in one clear line: the camera's methods name the argument,
the expected and the given shape; the camera's parameters take NumPy scalars and refuse
fractional sizes; ``Servo.step`` tells an image of the wrong dtype or channel count from
pixels of the wrong shape."""

from __future__ import annotations

import re

import numpy as np
import pytest

from omniservo.cameras.unified import UnifiedCamera
from omniservo.errors import OmniservoError
from omniservo.servo import Servo

CAMERA = UnifiedCamera(300.0, 300.0, 320.0, 240.0, xi=0.8, k1=-0.05, width=640, height=480)

POINT_METHODS = ["project", "visible", "project_visible", "project_normalized"]
POINT_METHODS += ["jacobian_normalized", "jacobian_project"]
PIXEL_METHODS = ["lift", "lift_measured", "liftable", "in_image", "normalize", "jacobian_lift"]
PLANE_METHODS = ["lift_normalized", "to_pixels", "distort", "jacobian_lift_normalized"]
PLANE_METHODS += ["jacobian_distortion"]


@pytest.mark.parametrize(
    ("method", "arg", "dim"),
    [(m, "X", 3) for m in POINT_METHODS]
    + [(m, "uv", 2) for m in PIXEL_METHODS]
    + [(m, "m", 2) for m in PLANE_METHODS]
    + [("undistort", "m_d", 2)],
)
def test_camera_shape_errors_name_the_argument_and_the_shapes(method: str, arg: str, dim: int) -> None:
    call = getattr(CAMERA, method)
    wrong = 5 - dim  # 2 where 3 is expected, 3 where 2 is
    for value in (np.ones(8), np.ones((4, 5, wrong))):
        expected = f"{arg}: expected real numbers of shape (..., N, {dim}), got shape {value.shape}"
        with pytest.raises(ValueError, match=f"^{re.escape(expected)}$"):
            call(value)
    with pytest.raises(ValueError, match=rf"^{arg}: expected real numbers .* got an array of dtype <U1$"):
        call(np.array([["a"] * dim]))
    with pytest.raises(ValueError, match=rf"^{arg}: expected real numbers .* got a ragged list$"):
        call([[1.0] * dim, [1.0]])
    call(np.ones((2, 4, dim)))  # the right shape still works, a single point too
    call([1.0] * dim)


def test_observe_checks_the_poses_and_the_points() -> None:
    with pytest.raises(
        ValueError, match=r"^wMs: expected camera poses of shape \(B, 4, 4\), got shape \(4, 4\)$"
    ):
        CAMERA.observe(np.eye(4), np.ones((3, 3)))
    with pytest.raises(ValueError, match=r"^points_w: expected real numbers .*, got shape \(8,\)$"):
        CAMERA.observe(np.eye(4)[None], np.ones(8))
    with pytest.raises(
        ValueError, match=r"^points_w: expected target points of shape \(N, 3\), got shape \(2, 4, 3\)$"
    ):
        CAMERA.observe(np.eye(4)[None], np.ones((2, 4, 3)))
    P = np.array([[0.0, 0.0, 1.0], [0.1, 0.0, 1.0]])
    assert CAMERA.observe(np.eye(4)[None], P).visible.all()


def test_camera_takes_numpy_scalars_and_refuses_fractional_sizes() -> None:
    cam = UnifiedCamera(
        np.float32(300.0), np.float64(301.0), np.int64(320), np.int32(240), xi=np.float64(0.5),
        width=np.int64(640), height=np.uint16(480), max_angle_deg=np.float32(100.0), k1=np.float64(-0.01),
    )  # fmt: skip
    assert (cam.width, cam.height) == (640, 480) and type(cam.width) is int and type(cam.fx) is float
    ref = UnifiedCamera(
        300.0, 301.0, 320.0, 240.0, xi=0.5, width=640, height=480, max_angle_deg=100.0, k1=-0.01
    )
    np.testing.assert_array_equal(cam.params, ref.params)
    base = {"fx": 300.0, "fy": 300.0, "cx": 320.0, "cy": 240.0}
    for key, value, message in (
        (
            "width",
            640.5,
            r"^width: expected a positive integer number of pixels up to 1000000, got 640\.5 \(float\)$",
        ),
        ("height", np.float64(480.0), r"^height: expected a positive integer number of pixels"),
        ("width", True, r"^width: expected a positive integer"),
        ("width", 10**30, r"^width: expected a positive integer number of pixels up to 1000000, got 1000"),
        ("fx", np.nan, r"^fx: expected a finite number, got nan$"),
        ("xi", np.float64(np.inf), r"^xi: expected a finite number"),
        ("k1", True, r"^k1: expected a finite number, got True$"),
        ("max_angle_deg", np.float32(np.nan), r"^max_angle_deg: expected a finite number"),
    ):
        with pytest.raises(ValueError, match=message):
            UnifiedCamera(**{**base, key: value})  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def servo() -> Servo:
    return Servo.from_scenario("benhimane-parabolic-images")


def test_servo_misuse_names_the_argument() -> None:
    for call in (lambda: Servo(None), lambda: Servo("ibvs-perspective"), lambda: Servo.from_scenario(42)):
        with pytest.raises(OmniservoError, match=r"^scenario: expected a Scenario"):
            call()  # type: ignore[arg-type]
    with pytest.raises(OmniservoError, match=r"^tracker_options: this scenario has no tracker"):
        Servo.from_scenario("ibvs-perspective", tracker_options={"nope": 1})


def test_servo_step_refuses_float_images_as_images(servo: Servo) -> None:
    K = servo.points_w.shape[0]
    for image in (np.zeros((800, 800)), np.full((800, 800, 3), 0.5), np.zeros((800, 800), np.uint16)):
        with pytest.raises(
            OmniservoError, match=r"looks like an image but has dtype .*images must be uint8"
        ) as info:
            servo.step(image)
        assert "expected pixels" not in str(info.value) and f"({K}, 2)" in str(info.value)


def test_servo_step_misuse_is_one_clear_line(servo: Servo) -> None:
    K = servo.points_w.shape[0]
    cases = [
        (np.zeros(8), rf"^step: expected pixels of shape \({K}, 2\), got shape \(8,\)$"),
        (np.zeros((K, 3)), rf"^step: expected pixels of shape \({K}, 2\), got shape \({K}, 3\)$"),
        (
            np.zeros((800, 800, 2), np.uint8),
            r"^step: an image needs 1 \(gray\), 3 \(BGR\) or 4 \(BGRA\) channels",
        ),
        (np.array([]), rf"^step: got an empty array of shape \(0,\); give an image or pixels \({K}, 2\)$"),
        (np.zeros((0, 0), np.uint8), r"^step: got an empty array of shape \(0, 0\)"),
        ([["a", "b"]] * K, rf"^step: expected pixels \({K}, 2\) as numbers$"),
    ]
    for value, message in cases:
        with pytest.raises(OmniservoError, match=message) as info:
            servo.step(value)
        assert "\n" not in str(info.value)


def test_servo_step_nan_pixels_are_lost_points_with_a_short_message(servo: Servo) -> None:
    servo.reset()
    pixels = servo.reference_pixels.copy()
    pixels[:15] = np.nan
    out = servo.step(pixels)
    assert out.state == "features_lost" and np.isnan(out.error_norm) and not out.twist.any()
    assert "target points [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, ... (15 in all)] not measured" in out.message
    assert out.visible.sum() == pixels.shape[0] - 15
    servo.reset()
