"""The step API on a rig: one measurement per camera in, the rig's twist out — the simulator's
trajectory when the loop is closed through the simulated true rig, the robot's joint
velocities, images tracked per camera, and one-line errors for every misuse."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from omniservo.errors import OmniservoError, ScenarioError
from omniservo.geometry import (
    camera_points,
    integrate,
    inverse,
    matrix_to_pose,
    pose_to_matrix,
    rotation_angle,
    twist_transform,
)
from omniservo.runner import simulate
from omniservo.scenarios.build import build_pattern, desired_matrix, initial_matrix
from omniservo.scenarios.loader import load_scenario
from omniservo.servo import Servo

DESIRED_DEPTH = 'control.depth="desired"'  # a real rig measures no range: the desired pose's


def _views(servo: Servo, wMr: np.ndarray, full: bool = False) -> dict[int, np.ndarray]:
    """The true pixels of every camera of the servo's rig at the rig pose ``wMr (4, 4)``: the
    camera's own target points ``(K_k, 2)`` (or every target point ``(N, 2)`` with ``full``)."""
    rig = servo.camera
    wMc = rig.camera_poses(wMr)
    out = {}
    for k, cam in enumerate(rig.cameras):
        px = cam.project(camera_points(wMc[k][None], servo.points_w))[0]
        out[k] = px if full else px[servo.features.point_index[servo.features.camera_index == k]]
    return out


def _free_loop(servo: Servo, wMr: np.ndarray, dt: float, iterations: int):
    """Close the loop through the true rig: project, step, ``wMr ← wMr · exp(twist · dt)`` (the
    simulator's free flyer). Returns the poses, outputs and the last output."""
    poses, outs = [], []
    for k in range(iterations):
        poses.append(matrix_to_pose(wMr))
        out = servo.step(_views(servo, wMr, full=k % 2 == 1))  # both forms of a camera's pixels
        outs.append(out)
        if out.state != "running":
            break
        wMr = integrate(wMr[None], out.twist[None], dt)[0]
    return np.asarray(poses), outs


@pytest.mark.parametrize(
    ("name", "overrides"),
    [
        ("comport-nonoverlapping-stereo", []),
        ("comport-nonoverlapping-stereo", ["scheme=ibvs-points"]),  # the classical rig baseline
        ("comport-nonoverlapping-stereo", ["scheme=ibvs-sphere"]),
        ("comport-three-camera-rig", []),  # pinhole, ξ = 0.8 and fisheye ξ = 1.5
        # the lines referred to their nearest points P⊥ (no centres), with the drift's bias
        ("comport-three-camera-rig", ['plucker.parametrisation="generalised"', 'plucker.bias="estimated"']),
    ],
)
def test_rig_servo_closed_loop_reproduces_the_simulated_trajectory(name: str, overrides: list[str]) -> None:
    """Every pose, twist and ‖e‖ of the simulation to 1e-9, and the same stop at the same
    iteration with the same message. The simulator records the twist computed at the stop;
    the servo commands zero there."""
    sc = load_scenario(name, [DESIRED_DEPTH, *overrides])
    sim = simulate(sc)
    n = int(sim.iterations[0])
    poses, outs = _free_loop(Servo(sc), initial_matrix(sc), sc.simulation.dt, sc.simulation.iterations)
    assert len(outs) == n and n > 100
    last = outs[-1]
    assert last.state == sim.stop_reason[0] == "converged"
    assert last.message == sim.messages[0]
    assert np.all(last.twist == 0)
    np.testing.assert_allclose(poses, sim.poses[0], rtol=0, atol=1e-9)
    twists = np.array([o.twist for o in outs[:-1]])
    np.testing.assert_allclose(twists, sim.twists[0, : n - 1], rtol=0, atol=1e-9)
    errors = np.array([o.error_norm for o in outs])
    np.testing.assert_allclose(errors, sim.error_norm[0], rtol=0, atol=1e-9)
    assert np.linalg.norm(twists[0]) > 1e-2  # it did move


@settings(max_examples=40, deadline=None)
@given(
    t=st.lists(st.floats(-0.15, 0.15), min_size=3, max_size=3),
    tu=st.lists(st.floats(-0.3, 0.3), min_size=3, max_size=3),
    hide=st.integers(0, 8),
)
def test_the_lines_from_pixels_are_the_simulated_rigs(t: list[float], tu: list[float], hide: int) -> None:
    """From the pixels of any rig pose near the desired one, the servo's observation has the
    simulator's rays, normalised points, Plücker directions and moments and visibility for
    the three-camera rig (pinhole, ξ = 0.8, ξ = 1.5) to 1e-12, a point hidden from its camera
    excluded; the ranges are the desired pose's and the points lie on the lines at them."""
    servo = SERVO_3
    wMr = desired_matrix(servo.scenario) @ pose_to_matrix(np.array(t + tu))
    truth = servo.camera.observe(wMr[None], servo.points_w, servo.features)
    pixels = np.concatenate(list(_views(servo, wMr).values()))
    pixels[hide] = np.nan
    visible = truth.visible[0].copy()
    visible[hide] = False
    obs = servo._rig.observation(pixels, visible & np.isfinite(pixels).all(-1))
    np.testing.assert_array_equal(obs.visible[0], visible)
    v = visible
    for name in ("rays", "m", "directions", "moments"):
        np.testing.assert_allclose(getattr(obs, name)[0][v], getattr(truth, name)[0][v], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(obs.rho[0], servo.rho)
    on_line = obs.points[0] - obs.centres - servo.rho[:, None] * obs.directions[0]
    np.testing.assert_allclose(on_line, 0.0, atol=1e-12)
    assert np.isfinite(obs.rays).all() and np.isfinite(obs.directions).all()


SERVO_3 = Servo.from_scenario("comport-three-camera-rig")


def test_rig_servo_at_the_start_and_the_end_effector_twist() -> None:
    """The first twist equals the simulation's with the true ranges only where they are the
    desired ones; ``twist_ee`` is ``eVr · twist``; the reference pixels, stepped, converge."""
    sc = load_scenario("comport-nonoverlapping-stereo")  # depth "true" in the simulation
    eMr = pose_to_matrix([0.0, 0.02, 0.15, 0.0, 0.0, np.pi / 2])
    servo = Servo(sc, eMc=eMr)
    out = servo.step(_views(servo, initial_matrix(sc)))
    assert out.state == "running" and out.pixels.shape == (4, 2) and out.visible.all()
    np.testing.assert_allclose(out.twist_ee, twist_transform(eMr) @ out.twist, rtol=0, atol=1e-15)
    true_depth = simulate(load_scenario("comport-nonoverlapping-stereo", ["simulation.iterations=1"]))
    assert np.abs(out.twist - true_depth.twists[0, 0]).max() > 1e-4  # other ranges, other twist
    at_goal = Servo(sc).step(servo.reference_pixels)
    assert at_goal.state == "converged" and np.all(at_goal.twist == 0)
    np.testing.assert_allclose(
        np.concatenate(list(servo.reference_pixels.values())),
        np.concatenate(list(_views(servo, desired_matrix(sc)).values())),
        rtol=0,
        atol=1e-12,
    )


def test_a_lost_ray_stops_with_the_camera_and_point_named() -> None:
    sc = load_scenario("comport-nonoverlapping-stereo")
    servo = Servo(sc)
    views = _views(servo, initial_matrix(sc))
    views[1][0] = np.nan  # camera 1's first point (target point 2) not seen
    out = servo.step(views)
    assert out.state == "features_lost" and np.all(out.twist == 0) and np.isnan(out.error_norm)
    assert out.message == "rays of point 2 in camera 1 not measured at iteration 0"
    assert out.visible.tolist() == [True, True, False, True]
    views[1][0] = [1e4, 1e4]  # outside the image
    assert "rays of point 2 in camera 1" in servo.step(views).message


def test_rig_robot_servo_gives_the_simulated_joint_velocities() -> None:
    """The Panda carrying the two-camera rig: joints and joint velocities of the robot
    simulation to 1e-9 at every iteration, the stop at the same iteration, and the twist it
    reports is the rig's under those joint velocities."""
    pytest.importorskip("pinocchio")
    sc = load_scenario("robot-panda-rig-plucker", [DESIRED_DEPTH])
    sim = simulate(sc)
    n = int(sim.iterations[0])
    servo = Servo(sc, robot=True)
    plant, dt = servo.plant, sc.simulation.dt
    q = sim.start_joints[0]
    qs, dqs, outs = [], [], []
    for _ in range(sc.simulation.iterations):
        qs.append(q)
        out = servo.step(_views(servo, plant.sensor_pose(plant.start(q[None]))[0]), q)
        outs.append(out)
        if out.state != "running":
            break
        dqs.append(out.joint_velocities)
        q = plant.robot.integrate(q[None], out.joint_velocities[None], dt)[0]
    assert len(outs) == n and n > 100 and outs[-1].state == sim.stop_reason[0] == "converged"
    assert outs[-1].message == sim.messages[0] and np.all(outs[-1].joint_velocities == 0)
    np.testing.assert_allclose(np.asarray(qs), sim.joints[0], rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.asarray(dqs), sim.joint_velocities[0, : n - 1], rtol=0, atol=1e-9)
    _, J = plant.sensor_jacobian(qs[0][None])
    np.testing.assert_allclose(outs[0].twist, J[0] @ dqs[0], rtol=0, atol=1e-12)


ONE_CAMERA_RIG = """
name = "one-camera-rig"
scheme = "{scheme}"

[camera]
{camera}

[target]
points = [[-0.3, -0.2, 1.2], [0.25, -0.2, 1.0], [0.3, 0.25, 1.3], [-0.2, 0.3, 1.1], [0.0, 0.05, 1.6]]

[initial]
t = [0.08, -0.05, -0.12]
thetau_deg = [4.0, -6.0, 25.0]

[control]
gain = 0.5
depth = "desired"

[simulation]
dt = 0.1
iterations = 600
stop_error = 1e-9
"""
FISHEYE = (
    'model = "unified"\nxi = 1.2\nfx = 300.0\nfy = 300.0\ncx = 320.0\ncy = 320.0\nwidth = 640\nheight = 640'
)


def _one_camera(tmp_path: Path, rig: bool, scheme: str):
    camera = 'model = "rig"\n\n[[camera.cameras]]\n' + FISHEYE if rig else FISHEYE
    path = tmp_path / f"{scheme}-{rig}.toml"
    path.write_text(ONE_CAMERA_RIG.format(scheme=scheme, camera=camera))
    return load_scenario(path)


def test_plucker_with_one_central_camera_is_a_rig_of_one(tmp_path: Path) -> None:
    """The schema refuses ``scheme = "plucker"`` with a central camera; a rig of one camera at
    the rig's origin takes it. Through Servo it follows its simulation to 1e-9, and with the
    centre at the origin the moments vanish, so its twist is sphere-point IBVS's (Comport Sec.
    III-B, Tahri eq. 74) from the same pixels."""
    with pytest.raises(ScenarioError, match=r"needs camera\.model = 'rig' or 'generalised'"):
        _one_camera(tmp_path, rig=False, scheme="plucker")
    sc = _one_camera(tmp_path, rig=True, scheme="plucker")
    sim = simulate(sc)
    n = int(sim.iterations[0])
    poses, outs = _free_loop(Servo(sc), initial_matrix(sc), sc.simulation.dt, sc.simulation.iterations)
    assert len(outs) == n and outs[-1].state == sim.stop_reason[0] == "converged"
    np.testing.assert_allclose(poses, sim.poses[0], rtol=0, atol=1e-9)
    np.testing.assert_allclose([o.twist for o in outs[:-1]], sim.twists[0, : n - 1], rtol=0, atol=1e-9)
    sphere = Servo(_one_camera(tmp_path, rig=False, scheme="ibvs-sphere"))
    rig = Servo(sc)
    for pose in poses[:: max(1, n // 10)]:
        px = _views(rig, pose_to_matrix(pose))
        a, b = rig.step(px), sphere.step(px[0])
        assert a.state == b.state == "running"
        np.testing.assert_allclose(a.twist, b.twist, rtol=0, atol=1e-12)


RIG_IMAGES = """
name = "rig-images"
scheme = "plucker"

[camera]
model = "rig"
{cameras}

[target]
pattern = {{ kind = "tag-grid", rows = 2, cols = 2, tag_size = 0.1, spacing = 0.05 }}

[desired]
t = [0.0, 0.0, -0.7]

[initial]
t = [0.04, -0.03, -0.8]
thetau_deg = [3.0, -4.0, 10.0]

[control]
gain = 0.5
depth = "desired"

[simulation]
dt = 0.1
iterations = 300
stop_error = 1e-6
"""
PINHOLE = (
    '\n[[camera.cameras]]\nmodel = "perspective"\nfx = 500.0\nfy = 500.0\ncx = 320.0\ncy = 240.0\n'
    "width = 640\nheight = 480\nt = [{x}, 0.0, 0.0]\n"
)


def _image_rig(tmp_path: Path):
    path = tmp_path / "rig-images.toml"
    path.write_text(RIG_IMAGES.format(cameras=PINHOLE.format(x=-0.1) + PINHOLE.format(x=0.1)))
    return load_scenario(path)


def test_rig_servo_from_images_tracked_per_camera(tmp_path: Path) -> None:
    """No built-in rig scenario renders images (the schema keeps ``[imaging]`` to one camera),
    so this one is written here: two overlapping pinholes and an AprilTag grid. The reference
    measured in the rendered desired views is within 0.05 px of the true projections; the
    loop closed through rendered images, tracked by one tracker per camera, follows the
    simulated run within 1 mm and 0.1° over 150 iterations."""
    from omniservo.imaging.render import render_rig

    sc = _image_rig(tmp_path)
    ideal = Servo(sc)
    rig, target = ideal.camera, build_pattern(sc.target.pattern)  # type: ignore[arg-type]
    servo = Servo(sc, reference_image=dict(enumerate(render_rig(rig, desired_matrix(sc), target))))
    for k, px in servo.reference_pixels.items():
        assert np.abs(px - ideal.reference_pixels[k]).max() < 0.05
    sim = simulate(sc)
    wMr = initial_matrix(sc)
    for _ in range(150):
        out = servo.step(dict(enumerate(render_rig(rig, wMr, target))))
        assert out.state == "running", out.message
        wMr = integrate(wMr[None], out.twist[None], sc.simulation.dt)[0]
    assert "camera 0: tracked 16/16 points" in out.message and "camera 1:" in out.message
    D = inverse(pose_to_matrix(sim.poses[0, 150])) @ wMr
    assert np.linalg.norm(D[:3, 3]) < 1e-3 and np.degrees(rotation_angle(D[:3, :3])) < 0.1
    # mixed: camera 0 an image, camera 1 pixels; then a frame without the target in camera 1
    mixed = servo.step({0: render_rig(rig, wMr, target)[0], 1: _views(servo, wMr)[1]})
    assert mixed.state == "running"
    lost = servo.step({0: render_rig(rig, wMr, target)[0], 1: np.zeros((480, 640), np.uint8)})
    assert lost.state == "features_lost" and "in camera 1" in lost.message
    assert "in camera 0" not in lost.message and "not measured" in lost.message
    servo.reset()
    assert servo.step(dict(enumerate(render_rig(rig, wMr, target)))).state == "running"


def _error(call, *fragments: str) -> str:
    with pytest.raises(OmniservoError) as info:
        call()
    text = str(info.value)
    assert "\n" not in text and len(text) < 300, text
    for f in fragments:
        assert f in text, (f, text)
    return text


def test_rig_servo_misuse_is_one_clear_line(tmp_path: Path) -> None:
    sc = load_scenario("comport-nonoverlapping-stereo")
    servo = Servo(sc)
    good = _views(servo, initial_matrix(sc))
    _error(lambda: servo.step({0: good[0]}), "step: no measurement for camera 1", "keys 0, 1")
    _error(lambda: servo.step({**good, 2: good[0]}), "step: unknown camera key 2", "cameras are 0, 1")
    _error(lambda: servo.step({**good, "left": good[0]}), "unknown camera key 'left'")
    _error(lambda: servo.step({False: good[0], 1: good[1]}), "unknown camera key False")
    _error(
        lambda: servo.step({0: good[0], 1: np.zeros((3, 2))}),
        "step: camera 1: expected pixels (2, 2) of its target points [2, 3]",
        "(or (4, 2), one row per target point)",
        "got shape (3, 2)",
    )
    _error(lambda: servo.step({0: "abc", 1: good[1]}), "step: camera 0: expected pixels (2, 2)", "got str")
    _error(lambda: servo.step({0: None, 1: good[1]}), "step: camera 0: expected pixels (2, 2)")
    _error(lambda: servo.step(np.concatenate([good[0], good[1]])), "step: a rig servo takes one", "(4, 2)")
    _error(lambda: servo.step([good[0], good[1]]), "a dict {0, 1: pixels (K_k, 2)}", "got list")
    _error(
        lambda: servo.step({0: np.zeros((480, 640), np.uint8), 1: good[1]}),
        "step: camera 0: tracking images needs a [target] pattern",
    )
    _error(
        lambda: servo.step({0: np.zeros((480, 640)), 1: good[1]}),
        "camera 0",
        "looks like an image",
        "float64",
    )
    _error(lambda: Servo(sc, reference_pixels=good[0]), "reference_pixels: a rig servo takes one")
    _error(lambda: Servo(sc, reference_pixels={0: good[0]}), "reference_pixels: no measurement for camera 1")
    bad = {0: good[0], 1: np.full((2, 2), np.nan)}
    _error(lambda: Servo(sc, reference_pixels=bad), "reference: the rays of point 2 in camera 1, point 3")
    _error(
        lambda: Servo(sc, reference_image={0: good[0], 1: good[1]}),
        "reference_image: camera 0: expected an image",
    )
    _error(lambda: Servo(sc, tracker_options={"window": 9}), "tracker_options: this scenario has no tracker")
    # a rig Servo's reference pixels are a valid reference
    again = Servo(sc, reference_pixels=servo.reference_pixels)
    np.testing.assert_allclose(again.step(good).twist, servo.step(good).twist, rtol=0, atol=1e-12)
    # a dict given to a single-camera servo
    one = Servo.from_scenario("ibvs-perspective")
    px = one.reference_pixels
    _error(lambda: one.step({0: px}), "step: this servo drives one central camera", "not a dict of cameras")
    _error(
        lambda: Servo.from_scenario("ibvs-perspective", reference_pixels={0: px}),
        "reference_pixels: this servo",
    )
    with pytest.raises(ScenarioError, match="not a generalised camera"):
        Servo.from_scenario("comport-generalised-sphere")
    # a target point no camera sees from the desired pose, a camera not seeing its assigned point
    points = (
        "[[-0.15, 0.1, 1.3], [0.2, -0.12, 1.25], [0.18, 0.14, -1.3], [-0.16, -0.1, -1.2], [5.0, 0.0, 0.0]]"
    )
    unseen = load_scenario("comport-nonoverlapping-stereo", [f"target.points={points}"])
    _error(lambda: Servo(unseen), "desired pose: target points [4] are seen by no camera of the rig")
    assigned = load_scenario("comport-nonoverlapping-stereo", ["camera.cameras[0].points=[0, 2]"])
    _error(lambda: Servo(assigned), "desired pose: camera 0 does not see its assigned points [2]")
    # images per camera: wrong size, wrong channels, a camera without an image size
    img = _image_rig(tmp_path)
    tracked = Servo(img)
    view = _views(tracked, initial_matrix(img))
    _error(
        lambda: tracked.step({0: np.zeros((100, 200), np.uint8), 1: view[1]}),
        "step: camera 0: image: expected 480x640 pixels",
    )
    _error(lambda: tracked.step({0: np.zeros((480, 640, 2), np.uint8), 1: view[1]}), "camera 0", "channels")
    _error(lambda: Servo(img, tracker_options={"nope": 1}), "tracker_options:")


def test_named_cameras_are_keys_beside_their_indices() -> None:
    """A scenario whose rig cameras carry names (``name`` on a camera's table) takes them as
    keys, and the indices too; messages name the camera both ways."""
    sc = load_scenario("comport-nonoverlapping-stereo")
    cams = [
        c.model_copy(update={"name": n}) for c, n in zip(sc.camera.cameras, ["front", "back"], strict=True)
    ]
    named = sc.model_copy(update={"camera": sc.camera.model_copy(update={"cameras": cams})})
    servo, plain = Servo(named), Servo(sc)
    views = _views(plain, initial_matrix(sc))
    expected = plain.step(views).twist
    np.testing.assert_allclose(servo.step({"front": views[0], "back": views[1]}).twist, expected, atol=1e-15)
    np.testing.assert_allclose(servo.step({"front": views[0], 1: views[1]}).twist, expected, atol=1e-15)
    assert list(servo.reference_pixels) == ["front", "back"]
    _error(lambda: servo.step({"front": views[0]}), "no measurement for camera 'back' (1)")
    _error(lambda: servo.step({"front": views[0], 0: views[0]}), "camera 'front' (0) given twice")
    _error(
        lambda: servo.step({"side": views[0], 1: views[1]}),
        "unknown camera key 'side'",
        "'front' (0), 'back' (1)",
    )


@pytest.mark.parametrize(
    "value",
    [np.full((2, 2), 1e308), np.full((2, 2), np.inf), np.full((2, 2), -np.inf), np.full((2, 2), np.nan)],
    ids=["huge", "inf", "-inf", "nan"],
)
def test_rig_servo_extreme_pixels_are_lost_rays_not_warnings(value: np.ndarray) -> None:
    """Pixels no camera can lift stop the step as lost rays (zero twist, a message naming
    them), without a NumPy warning; integer pixels, as lists, are pixels."""
    sc = load_scenario("comport-nonoverlapping-stereo")
    servo = Servo(sc)
    views = _views(servo, initial_matrix(sc))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = servo.step({0: views[0], 1: value})
        as_int = Servo(sc).step({0: np.rint(views[0]).astype(int).tolist(), 1: np.rint(views[1]).astype(int)})
    assert out.state == "features_lost" and np.all(out.twist == 0)
    assert "rays of point 2 in camera 1, point 3 in camera 1 not measured" in out.message
    assert as_int.state == "running" and np.isfinite(as_int.twist).all()
