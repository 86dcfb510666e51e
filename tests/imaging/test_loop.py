"""The closed loop through images, the step API and ``omniservo track``."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from omniservo.cli import app
from omniservo.errors import OmniservoError, ScenarioError
from omniservo.geometry import inverse, pose_to_matrix, rotation_angle, twist_transform
from omniservo.imaging.video import VideoRecorder, iter_frames
from omniservo.runner import simulate
from omniservo.scenarios.build import (
    build_camera,
    build_pattern,
    desired_matrix,
    initial_matrix,
    target_points,
)
from omniservo.scenarios.loader import load_scenario
from omniservo.servo import Servo

runner = CliRunner()
TWIST = ["vx", "vy", "vz", "wx", "wy", "wz"]


def _pose_gap(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    D = inverse(pose_to_matrix(a)) @ pose_to_matrix(b)
    return float(np.linalg.norm(D[:3, 3])), float(np.degrees(rotation_angle(D[:3, :3])))


@pytest.mark.slow
@pytest.mark.parametrize("name", ["ibvs-perspective-images", "benhimane-parabolic-images"])
def test_image_scenarios_reach_the_ideal_point_result(name: str, tmp_path: Path) -> None:
    """The run from rendered, detected and tracked corners ends within 1 mm and 0.1° of the
    same scenario run on ideal projections; its video and reference image are written."""
    ideal = simulate(load_scenario(name, ["imaging.enabled=false"]))
    res = runner.invoke(app, ["run", name, "--out", str(tmp_path), "-q", "--no-plots"])
    assert res.exit_code in (0, 3), res.output
    summary = json.loads((tmp_path / "result.json").read_text())
    metres, degrees = _pose_gap(ideal.final_pose[0], np.array(summary["final_pose"]))
    assert metres < 1e-3 and degrees < 0.1
    assert summary["final_translation_error_m"] < 1e-3 and summary["final_rotation_error_deg"] < 0.1
    frames = list(iter_frames(tmp_path / "video.mp4"))
    assert len(frames) == summary["iterations"]
    assert cv2.imread(str(tmp_path / "reference.png")) is not None


def test_losing_the_target_stops_features_lost_and_keeps_the_outputs(tmp_path: Path) -> None:
    res = runner.invoke(
        app,
        [
            "run",
            "ibvs-perspective-images",
            "--out",
            str(tmp_path),
            "-q",
            "--set",
            "imaging.hide_target_from=12",
        ],
    )
    assert res.exit_code == 3, res.output
    summary = json.loads((tmp_path / "result.json").read_text())
    assert summary["stop_reason"] == "features_lost" and summary["iterations"] == 12
    assert "not measured in the image" in summary["message"] and "iteration 12" in summary["message"]
    # a robot at the stop pose, shown the occluded view, is commanded a zero twist
    from omniservo.imaging.render import render

    sc = load_scenario("ibvs-perspective-images")
    servo = Servo(sc)
    servo.step(
        render(
            build_camera(sc.camera), pose_to_matrix(summary["final_pose"]), build_pattern(sc.target.pattern)
        )
    )  # type: ignore[arg-type]
    stop = servo.step(render(build_camera(sc.camera), pose_to_matrix(summary["final_pose"]), []))
    assert stop.state == "features_lost" and np.all(stop.twist == 0.0)
    rows = list(csv.DictReader((tmp_path / "trajectory.csv").open()))
    assert len(rows) == 12 and all(np.isfinite(float(r["vx"])) for r in rows)
    # the video holds every rendered frame, the last one without the target
    assert len(list(iter_frames(tmp_path / "video.mp4"))) == 13
    assert (tmp_path / "error.png").exists()


def test_servo_step_from_pixels_matches_the_simulation_and_transforms_to_the_end_effector() -> None:
    sc = load_scenario("ibvs-perspective-images", ["imaging.enabled=false"])
    cam = build_camera(sc.camera)
    P = target_points(sc.target)
    wMc = initial_matrix(sc)
    eMc = pose_to_matrix([0.0, 0.05, 0.1, 0.0, 0.0, np.pi / 2])
    servo = Servo(sc, eMc=eMc)
    X = (P - wMc[:3, 3]) @ wMc[:3, :3]
    out = servo.step(cam.project(X))
    sim = simulate(
        load_scenario("ibvs-perspective-images", ["imaging.enabled=false", "simulation.iterations=1"])
    )
    assert out.state == "running"
    np.testing.assert_allclose(out.twist, sim.twists[0, 0], atol=1e-12)  # depth "desired" in both
    np.testing.assert_allclose(out.twist_ee, twist_transform(eMc) @ out.twist, atol=1e-15)
    lost = cam.project(X)
    lost[2] = np.nan
    gone = servo.step(lost)
    assert gone.state == "features_lost" and np.all(gone.twist == 0) and "[2]" in gone.message
    at_goal = servo.step(cam.project((P - desired_matrix(sc)[:3, 3]) @ desired_matrix(sc)[:3, :3]))
    assert at_goal.state == "converged" and np.all(at_goal.twist == 0)


def test_servo_from_images_and_a_frame_without_the_target(tmp_path: Path) -> None:
    from omniservo.imaging.render import render

    sc = load_scenario("ibvs-perspective-images")
    cam, target = build_camera(sc.camera), build_pattern(sc.target.pattern)  # type: ignore[arg-type]
    ref = render(cam, desired_matrix(sc), target)
    servo = Servo.from_scenario(sc, reference_image=ref)
    np.testing.assert_allclose(
        servo.reference_pixels, servo.camera.project(target.corners_in(desired_matrix(sc))), atol=0.3
    )
    out = servo.step(render(cam, initial_matrix(sc), target))
    assert out.state == "running" and np.linalg.norm(out.twist) > 0.1
    black = servo.step(np.zeros((480, 640), np.uint8))
    assert black.state == "features_lost" and np.all(black.twist == 0) and black.message
    with pytest.raises(OmniservoError, match="not found"):
        Servo(sc, reference_image=np.zeros((480, 640), np.uint8))
    with pytest.raises(ScenarioError, match="not a generalised camera"):  # a rig is tests/test_servo_rig.py
        Servo.from_scenario("comport-generalised-sphere")


def test_track_reproduces_the_simulated_twists(tmp_path: Path) -> None:
    sim_dir, trk_dir = tmp_path / "sim", tmp_path / "trk"
    args = ["--set", "simulation.iterations=40", "--set", "imaging.raw_video=true"]
    res = runner.invoke(
        app, ["run", "ibvs-perspective-images", "--out", str(sim_dir), "-q", "--no-plots", *args]
    )
    assert res.exit_code == 3, res.output
    res = runner.invoke(
        app,
        [
            "track",
            str(sim_dir / "frames.avi"),
            "--scenario",
            "ibvs-perspective-images",
            "--reference",
            str(sim_dir / "reference.png"),
            "--out",
            str(trk_dir),
        ],
    )
    assert res.exit_code == 0, res.output
    sim = list(csv.DictReader((sim_dir / "trajectory.csv").open()))
    trk = list(csv.DictReader((trk_dir / "twists.csv").open()))
    assert len(trk) == len(sim) == 40
    A = np.array([[float(r[k]) for k in TWIST] for r in sim])
    B = np.array([[float(r[k]) for k in TWIST] for r in trk])
    # lossless frames: the same measurements, the same twists (up to round-off)
    np.testing.assert_allclose(B, A, atol=1e-9)
    assert (trk_dir / "track.mp4").stat().st_size > 0


def test_track_reports_bad_frames_per_frame_and_bad_videos_clearly(tmp_path: Path) -> None:
    from omniservo.imaging.render import render

    sc = load_scenario("ibvs-perspective-images")
    cam, target = build_camera(sc.camera), build_pattern(sc.target.pattern)  # type: ignore[arg-type]
    frames = tmp_path / "frames"
    frames.mkdir()
    cv2.imwrite(str(frames / "f0.png"), render(cam, initial_matrix(sc), target))
    cv2.imwrite(str(frames / "f1.png"), np.zeros((480, 640), np.uint8))
    (frames / "f2.png").write_bytes(b"not an image")
    res = runner.invoke(
        app, ["track", str(frames), "--scenario", "ibvs-perspective-images", "--out", str(tmp_path / "o")]
    )
    assert res.exit_code == 0, res.output
    rows = list(csv.DictReader((tmp_path / "o" / "twists.csv").open()))
    assert [r["state"] for r in rows] == ["running", "features_lost", "unreadable"]
    assert "not found" in rows[1]["message"] and "f2.png" in rows[2]["message"]
    assert all(float(rows[i][k]) == 0.0 for i in (1, 2) for k in TWIST)
    for bad, expected in ((tmp_path / "missing.mp4", "no such file"), (frames / "f2.png", "not a video")):
        res = runner.invoke(app, ["track", str(bad), "--scenario", "ibvs-perspective-images"])
        assert res.exit_code == 2 and expected in res.output


def test_video_recorder_writes_atomically(tmp_path: Path) -> None:
    rec = VideoRecorder(tmp_path / "v.mp4", fps=10)
    for i in range(5):
        rec.write(np.full((48, 64), 40 * i, np.uint8))
    assert not (tmp_path / "v.mp4").exists()  # only under its name once complete
    assert rec.close() == tmp_path / "v.mp4"
    assert len(list(iter_frames(tmp_path / "v.mp4"))) == 5
    lossless = VideoRecorder(tmp_path / "v.avi", fps=10, codec="FFV1")
    img = np.random.default_rng(0).integers(0, 255, (48, 64), dtype=np.uint8)
    lossless.write(img)
    lossless.close()
    ((_, back, _),) = iter_frames(tmp_path / "v.avi")
    np.testing.assert_array_equal(back, img)


def test_imaging_table_is_validated() -> None:
    with pytest.raises(ScenarioError, match="pattern"):
        load_scenario("ibvs-perspective", ["imaging.enabled=true"])
    with pytest.raises(ScenarioError, match="noise_std"):
        load_scenario("ibvs-perspective-images", ["simulation.noise_px=0.5"])
    with pytest.raises(ScenarioError, match=r"target\.pattern"):
        load_scenario("ibvs-perspective-images", ['target.pattern.dictionary="nope"'])
    with pytest.raises(ScenarioError, match="one trial"):
        simulate("ibvs-perspective-images", np.zeros((2, 6)))


def test_servo_rejects_bad_arguments_with_clear_errors(tmp_path: Path) -> None:
    sc = load_scenario("ibvs-perspective-images")
    cam = build_camera(sc.camera)
    ref = cam.project((target_points(sc.target) - desired_matrix(sc)[:3, 3]) @ desired_matrix(sc)[:3, :3])
    bad = ref.copy()
    bad[0] = [5000.0, 5000.0]  # outside the image: cannot be lifted
    with pytest.raises(OmniservoError, match=r"reference: target points \[0\]"):
        Servo(sc, reference_pixels=bad)
    with pytest.raises(OmniservoError, match=r"reference_pixels: expected pixels of shape \(4, 2\)"):
        Servo(sc, reference_pixels=np.zeros((3, 2)))
    for eMc, expected in ((np.eye(3), "4×4"), (2 * np.eye(4), "rigid"), (np.full((4, 4), np.nan), "finite")):
        with pytest.raises(OmniservoError, match=expected):
            Servo(sc, eMc=eMc)
    with pytest.raises(OmniservoError, match="not both"):
        Servo(sc, reference_pixels=ref, reference_image=np.zeros((480, 640), np.uint8))
    with pytest.raises(OmniservoError, match="tracker_options"):
        Servo(sc, tracker_options={"bogus": 1})
    servo = Servo(sc)
    assert servo.tracker is not None and servo.tracker.redetect_every == sc.imaging.redetect_every  # type: ignore[union-attr]
    X = (target_points(sc.target) - initial_matrix(sc)[:3, 3]) @ initial_matrix(sc)[:3, :3]
    px = cam.project(X)
    as_float = servo.step(px)
    as_int = Servo(sc).step(np.rint(px).astype(int).tolist())  # integer pixels, as a list
    assert as_int.state == "running" and np.allclose(as_int.twist, as_float.twist, atol=0.05)
    with pytest.raises(OmniservoError, match=r"step: expected pixels of shape \(4, 2\), got shape \(3, 2\)"):
        servo.step(px[:3])
    with pytest.raises(OmniservoError, match="as numbers"):
        servo.step([[1.0, 2.0], [3.0]])
    path = tmp_path / "sc.toml"
    import tomli_w

    from omniservo.scenarios.loader import read_raw

    path.write_text(tomli_w.dumps(read_raw("ibvs-perspective-images")[0]))
    assert Servo.from_scenario(path).scenario.name == "ibvs-perspective-images"


def test_track_survives_frames_of_the_wrong_size_and_needs_a_pattern(tmp_path: Path) -> None:
    from omniservo.imaging.render import render

    sc = load_scenario("ibvs-perspective-images")
    cam, target = build_camera(sc.camera), build_pattern(sc.target.pattern)  # type: ignore[arg-type]
    frames = tmp_path / "frames"
    frames.mkdir()
    img = render(cam, initial_matrix(sc), target)
    cv2.imwrite(str(frames / "f1.png"), img)
    cv2.imwrite(str(frames / "f2.png"), cv2.resize(img, (320, 240)))
    cv2.imwrite(str(frames / "f10.png"), img)  # natural order: after f2
    res = runner.invoke(
        app, ["track", str(frames), "--scenario", "ibvs-perspective-images", "--out", str(tmp_path / "o")]
    )
    assert res.exit_code == 0, res.output
    rows = list(csv.DictReader((tmp_path / "o" / "twists.csv").open()))
    assert [r["state"] for r in rows] == ["running", "bad_frame", "running"]
    assert "got 240x320" in rows[1]["message"]
    assert rows[1]["error_norm"] == ""
    assert len(list(iter_frames(tmp_path / "o" / "track.mp4"))) == 3  # one video frame per row
    res = runner.invoke(app, ["track", str(frames), "--scenario", "ibvs-perspective"])
    assert res.exit_code == 2 and "pattern" in res.output
    res = runner.invoke(
        app,
        [
            "track",
            str(frames),
            "--scenario",
            "ibvs-perspective-images",
            "--reference",
            str(tmp_path / "none.png"),
        ],
    )
    assert res.exit_code == 2 and "none.png: no such file" in res.output


def test_run_outputs_are_fresh_and_bad_output_paths_are_one_line(tmp_path: Path) -> None:
    out = tmp_path / "run"
    out.mkdir()
    (out / "video.mp4").write_bytes(b"stale")
    args = [
        "--set",
        "simulation.iterations=3",
        "--set",
        "imaging.video=false",
        "--set",
        "imaging.raw_video=true",
    ]
    res = runner.invoke(app, ["run", "ibvs-perspective-images", "--out", str(out), "-q", "--no-plots", *args])
    assert res.exit_code == 3, res.output
    assert not (out / "video.mp4").exists()  # the older run's video does not sit next to this run
    assert (out / "frames.avi").exists() and (out / "reference.png").exists()
    afile = tmp_path / "afile"
    afile.write_text("x")
    res = runner.invoke(app, ["run", "ibvs-perspective", "--out", str(afile), "-q"])
    assert res.exit_code == 2 and "afile" in res.output and "Traceback" not in res.output
