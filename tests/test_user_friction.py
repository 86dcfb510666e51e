"""The rough edges a new user met (issue 14), one test (or a few) per item."""

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import omniservo
from omniservo import ScenarioError, load_scenario
from omniservo.cli import app
from omniservo.scenarios import builtin_names, to_toml

runner = CliRunner()
ROOT = Path(__file__).resolve().parents[1]
BUILTIN = ROOT / "src" / "omniservo" / "scenarios" / "builtin"


def _rig_file(tmp_path: Path, extra: str = "") -> Path:
    """The stereo rig built-in with a ``[plucker]`` table (and ``extra`` lines appended)."""
    text = (BUILTIN / "comport-nonoverlapping-stereo.toml").read_text(encoding="utf-8")
    path = tmp_path / "my-rig.toml"
    path.write_text(text + '\n[plucker]\ncomponents = "both"\n' + extra, encoding="utf-8")
    return path


def _invoke(*args: str) -> object:
    return runner.invoke(app, list(args))


# ----------------------------------------------------------------------- 1. rich markup


def test_help_text_keeps_bracketed_names() -> None:
    r = runner.invoke(app, ["calibrate", "--help"])
    assert r.exit_code == 0
    assert "[camera] table" in " ".join(r.stdout.split())


def test_errors_keep_bracketed_names(tmp_path: Path) -> None:
    text = (BUILTIN / "ibvs-perspective.toml").read_text(encoding="utf-8") + "\n[imaging]\nenabled = true\n"
    path = tmp_path / "s.toml"
    path.write_text(text, encoding="utf-8")
    r = runner.invoke(app, ["run", str(path), "--out", str(tmp_path / "o"), "--no-plots"])
    assert r.exit_code == 2
    assert "the images need a [target] pattern" in r.stderr


# ----------------------------------------------- 2. overrides replace other forms


def test_an_override_replaces_the_other_forms_of_a_rotation() -> None:
    sc = load_scenario("ibvs-perspective", ["initial.thetau_deg=[5.0, -5.0, 30.0]"])
    assert sc.initial.thetau is None
    np.testing.assert_allclose(sc.initial.thetau_deg, [5.0, -5.0, 30.0])
    sc = load_scenario("comport-generalised-sphere", ["initial.thetau=[0.1, 0.0, 0.0]"])
    assert sc.initial.rxyz_deg is None
    sc = load_scenario("ibvs-perspective", ["control.max_angular=1.0"])
    assert sc.control.max_angular_deg is None and sc.control.max_angular == 1.0


def test_a_file_giving_two_forms_is_still_refused(tmp_path: Path) -> None:
    text = (BUILTIN / "ibvs-perspective.toml").read_text(encoding="utf-8")
    path = tmp_path / "two.toml"
    path.write_text(
        text.replace("[initial]\n", "[initial]\nthetau_deg = [1.0, 0.0, 0.0]\n"), encoding="utf-8"
    )
    with pytest.raises(ScenarioError, match="not thetau and thetau_deg"):
        load_scenario(path)


def test_switching_the_scheme_sets_other_schemes_tables_aside(tmp_path: Path) -> None:
    path = _rig_file(tmp_path)
    notes: list[str] = []
    sc = load_scenario(path, ['scheme="ibvs-points"'], notify=notes.append)
    assert sc.scheme == "ibvs-points" and sc.plucker is None
    assert len(notes) == 1 and "[plucker]" in notes[0] and "set aside" in notes[0]
    with pytest.warns(UserWarning, match="set aside"):
        load_scenario(path, ['scheme="ibvs-sphere"'])
    # a table the overrides themselves write into is not set aside: the mismatch is an error
    with pytest.raises(ScenarioError, match=r"\[plucker\] table is for scheme"):
        load_scenario(path, ['scheme="ibvs-points"', 'plucker.components="direction"'])


def test_the_readme_baseline_recipe_runs_on_a_file_with_a_plucker_table(tmp_path: Path) -> None:
    path = _rig_file(tmp_path)
    out = tmp_path / "cmp"
    r = runner.invoke(
        app,
        [
            "compare", str(path), "--set", "simulation.iterations=5",
            "--variant", 'scheme="plucker"', "--variant", 'scheme="ibvs-points"', "--out", str(out),
        ],
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    assert "set aside" in r.stderr
    with (out / "compare.csv").open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [row["scheme"] for row in rows] == ["plucker", "ibvs-points"]


# ------------------------------------------------------ 3. the right key and source


def test_a_mirror_key_error_names_the_key_not_the_mirror_kind() -> None:
    with pytest.raises(ScenarioError) as info:
        load_scenario("ibvs-sphere-parabolic", ["camera.p=-0.02"])
    assert ": camera.p: input should be greater than 0" in str(info.value)
    assert "camera.mirror" not in str(info.value)
    with pytest.raises(ScenarioError) as info:
        load_scenario("ibvs-sphere-parabolic", ["camera.xi=0.5"])
    message = str(info.value)
    assert ": camera.xi: unknown key" in message and "camera.mirror.xi" not in message
    assert "mirror camera" in message and " p, d, f," in message


def test_a_typo_in_an_override_is_blamed_on_the_override() -> None:
    with pytest.raises(ScenarioError) as info:
        load_scenario("ibvs-perspective", ["control.gian=0.3"])
    message = str(info.value)
    assert message.startswith("ibvs-perspective (built-in), --set: control.gian: unknown key")
    assert "did you mean 'gain'" in message
    # the same typo in the file is the file's
    with pytest.raises(ScenarioError) as info:
        load_scenario("comport-three-camera-rig", ["camera.cameras[1].fxx=3"])
    assert "did you mean 'fx'" in str(info.value) and "unified camera" in str(info.value)


def test_a_typo_in_the_file_is_blamed_on_the_file(tmp_path: Path) -> None:
    text = (BUILTIN / "ibvs-perspective.toml").read_text(encoding="utf-8")
    path = tmp_path / "typo.toml"
    path.write_text(text.replace("gain = 0.5", "gian = 0.5"), encoding="utf-8")
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert str(info.value).startswith(f"{path}: control.gian: unknown key")


# ------------------------------------------------------- 4. degrees typed as radians


def test_a_rotation_vector_longer_than_pi_is_refused_with_a_hint() -> None:
    with pytest.raises(ScenarioError) as info:
        load_scenario("ibvs-perspective", ["initial.thetau=[10, -15, 35]"])
    message = str(info.value)
    assert "initial.thetau" in message and "39.37 rad" in message and "thetau_deg" in message
    # π itself is a rotation vector; in degrees any value is accepted
    load_scenario("ibvs-perspective", [f"initial.thetau=[0.0, {math.pi}, 0.0]"])
    load_scenario("ibvs-perspective", ["initial.thetau_deg=[10, -15, 35]"])
    with pytest.raises(ScenarioError, match=r"camera.cameras\[0\].thetau"):
        load_scenario("comport-nonoverlapping-stereo", ["camera.cameras[0].thetau=[0, 0, 4]"])


def test_every_builtin_still_loads() -> None:
    for name in builtin_names():
        load_scenario(name)


# ------------------------------------------------------ 5. the start must see the target


def test_an_initial_pose_that_does_not_see_the_target_is_bad_input(tmp_path: Path) -> None:
    r = _invoke(
        "run", "ibvs-perspective", "--set", "initial.thetau_deg=[0, 180, 0]", "--out", str(tmp_path / "o")
    )
    assert r.exit_code == 2, r.output
    assert "initial pose: target points [0, 1, 2, 3] are not visible from it" in r.stderr
    assert not (tmp_path / "o").exists()
    with pytest.raises(ScenarioError, match=r"initial pose: rays of point 0 in camera 0"):
        omniservo.simulate(load_scenario("comport-nonoverlapping-stereo", ["initial.t=[0, 0, 5]"]))


def test_a_batch_of_starts_keeps_per_trial_outcomes() -> None:
    """Explicit initial poses (a sweep) are judged trial by trial, as before."""
    sc = load_scenario("ibvs-perspective", ["simulation.iterations=3"])
    unseen = [0.0, 0.0, -0.75, 0.0, math.pi, 0.0]
    r = omniservo.simulate(sc, np.array([[0.0, 0.0, -0.8, 0.0, 0.0, 0.1], unseen]))
    assert list(r.stop_reason) == ["max_iterations", "features_lost"]


# ------------------------------------------------------------ 6. settled built-ins


def test_noise_floor_of_image_points_is_the_chi_mean() -> None:
    """ibvs-points at the goal: e = m − m* with 2N components of σ/f each; E‖e‖ is the chi mean."""
    from omniservo.scenarios.build import (
        build_camera,
        build_scheme,
        build_settings,
        desired_matrix,
        target_points,
    )
    from omniservo.settle import noise_floor

    sc = load_scenario("ibvs-perspective", ["simulation.noise_px=0.8"])
    cam = build_camera(sc.camera)
    floor = noise_floor(
        cam,
        build_scheme(sc, cam),
        target_points(sc.target),
        desired_matrix(sc),
        build_settings(sc),
        draws=400,
    )
    n = 2 * 4
    chi_mean = math.sqrt(2) * math.gamma((n + 1) / 2) / math.gamma(n / 2)
    assert floor == pytest.approx(0.8 / 800.0 * chi_mean, rel=0.06)
    quiet = load_scenario("ibvs-perspective")
    assert noise_floor(
        cam, build_scheme(quiet, cam), target_points(sc.target), desired_matrix(sc), build_settings(quiet), 4
    ) == pytest.approx(0.0, abs=1e-15)


@pytest.mark.parametrize(
    ("name", "overrides"),
    [
        ("tahri-rotation", []),
        ("tahri-rotation", ["simulation.noise_px=0"]),
        ("benhimane-parabolic-noisy", []),
        ("comport-generalised-sphere", []),
    ],
)
def test_builtins_that_do_their_job_exit_0(tmp_path: Path, name: str, overrides: list[str]) -> None:
    sets = [a for o in overrides for a in ("--set", o)]
    out = tmp_path / "o"
    r = runner.invoke(app, ["run", name, *sets, "--no-plots", "--out", str(out)])
    assert r.exit_code == 0, r.output
    data = json.loads((out / "result.json").read_text())
    assert data["stop_reason"] == "max_iterations" and data["converged"] is False
    assert data["outcome"] == "settled" and data["settled"] is True
    assert "settled:" in data["message"] and data["window"] == 50
    assert data["final_translation_error_m"] < 0.01


@pytest.mark.slow
@pytest.mark.parametrize("name", ["benhimane-parabolic-images", "ibvs-perspective-images"])
def test_image_builtins_settle(tmp_path: Path, name: str) -> None:
    r = runner.invoke(app, ["run", name, "--no-plots", "--out", str(tmp_path / "o")])
    assert r.exit_code == 0, r.output
    assert json.loads((tmp_path / "o" / "result.json").read_text())["outcome"] == "settled"


def test_a_noisy_run_cut_short_is_not_settled(tmp_path: Path) -> None:
    out = tmp_path / "o"
    r = runner.invoke(
        app,
        ["run", "tahri-translation-12", "--set", "simulation.iterations=20", "--no-plots", "--out", str(out)],
    )
    assert r.exit_code == 3, r.output
    data = json.loads((out / "result.json").read_text())
    assert data["outcome"] == "not converged" and data["window_error_mean"] > 10 * data["noise_floor"]


def test_a_noise_free_run_short_of_stop_error_keeps_the_loop_verdict(tmp_path: Path) -> None:
    r = runner.invoke(
        app,
        [
            "run",
            "ibvs-perspective",
            "--set",
            "simulation.iterations=40",
            "--no-plots",
            "--out",
            str(tmp_path),
        ],
    )
    assert r.exit_code == 3
    data = json.loads((tmp_path / "result.json").read_text())
    assert data["outcome"] == "not converged" and data["settle_criterion"] == ""


# ------------------------------------------------------------------------ 7. compare


def test_compare_rows_show_the_variant_and_fit_any_width(tmp_path: Path) -> None:
    out = tmp_path / "cmp"
    r = runner.invoke(
        app,
        [
            "compare", "tahri-rotation", "--set", "simulation.iterations=240",
            "--variant", "simulation.seed=1", "--variant", "simulation.seed=2", "--out", str(out),
        ],
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    lines = r.stdout.splitlines()
    assert any(line.lstrip().startswith("simulation.seed=1 ") for line in lines), r.stdout
    assert any(line.lstrip().startswith("simulation.seed=2 ") for line in lines), r.stdout
    assert "…" not in r.stdout
    assert "last 100 iterations" in r.stdout
    with (out / "compare.csv").open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    sc = load_scenario("tahri-rotation", ["simulation.iterations=240", "simulation.seed=1"])
    twists = omniservo.simulate(sc).twists[0]
    v_std = twists[-100:, :3].std(axis=0).mean()
    assert float(rows[0]["v_noise"]) == pytest.approx(v_std, rel=1e-12)
    assert float(rows[0]["v_noise"]) > 1e-4  # the noise the old 1 % rule reported as 0


def test_the_noise_window_of_short_runs() -> None:
    from omniservo.compare import noise_window

    assert [noise_window(n) for n in (0, 1, 3, 150, 199, 200, 5000)] == [0, 1, 1, 75, 99, 100, 100]


# ---------------------------------------------------------------------------- 8. rigs


def test_rig_cameras_measure_their_assigned_points() -> None:
    from omniservo.runner import build_sensor
    from omniservo.scenarios.build import desired_matrix, target_points

    sc = load_scenario("comport-three-camera-rig")
    rig = build_sensor(sc)
    pts, wMrd = target_points(sc.target), desired_matrix(sc)
    every = rig.features(wMrd, pts)
    sc2 = load_scenario("comport-three-camera-rig", ["camera.cameras[1].points=[3, 4]"])
    feats = build_sensor(sc2).features(wMrd, pts)
    assert feats.point_index[feats.camera_index == 1].tolist() == [3, 4]
    for k in (0, 2):
        np.testing.assert_array_equal(
            feats.point_index[feats.camera_index == k], every.point_index[every.camera_index == k]
        )
    sc3 = load_scenario(
        "comport-three-camera-rig", ["camera.cameras[1].points=[3, 4, 5]", "simulation.iterations=600"]
    )
    r = omniservo.simulate(sc3)
    assert r.converged[0] and r.final_translation_error_m[0] < 1e-6


def test_bad_rig_assignments_are_named() -> None:
    with pytest.raises(ScenarioError, match=r"camera 1 does not see its assigned points \[0\]"):
        omniservo.simulate(load_scenario("comport-three-camera-rig", ["camera.cameras[1].points=[0, 3]"]))
    with pytest.raises(ScenarioError, match="assigned point 99 is not a target point"):
        omniservo.simulate(load_scenario("comport-three-camera-rig", ["camera.cameras[1].points=[99]"]))
    with pytest.raises(ScenarioError, match=r"camera.cameras\[1\].points\[0\]"):
        load_scenario("comport-three-camera-rig", ["camera.cameras[1].points=[-1]"])


# ------------------------------------------------------------------------ 9. calibrate


def test_a_board_found_only_with_opencvs_default_flags_is_found() -> None:
    cv2 = pytest.importorskip("cv2")
    from omniservo.imaging.calibrate import find_corners

    gray = cv2.imread(str(ROOT / "tests" / "data" / "checkerboard-default-flags.png"), cv2.IMREAD_GRAYSCALE)
    normalised = cv2.CALIB_CB_NORMALIZE_IMAGE
    assert not cv2.findChessboardCornersSB(gray, (9, 6), flags=normalised)[0]
    assert not cv2.findChessboardCornersSB(gray, (9, 6), flags=normalised | cv2.CALIB_CB_EXHAUSTIVE)[0]
    found, ref = cv2.findChessboardCornersSB(gray, (9, 6))
    assert found
    corners = find_corners(gray, 6, 9)
    assert corners is not None and corners.shape == (54, 2)
    np.testing.assert_allclose(corners, ref.reshape(54, 2), atol=1e-4)
    # a planar board seen through a pinhole: the corners lie on a homography of the grid
    grid = np.array([[j, i] for i in range(6) for j in range(9)], dtype=float)
    H, _ = cv2.findHomography(grid, corners, 0)
    fitted = cv2.perspectiveTransform(grid[None], H)[0]
    assert np.sqrt(((fitted - corners) ** 2).sum(axis=1).mean()) < 1.0


# -------------------------------------------------------------------------- 10. figures


def test_figures_in_vector_formats(tmp_path: Path) -> None:
    for fmt, magic in (("svg", b"<?xml"), ("pdf", b"%PDF")):
        out = tmp_path / fmt
        r = _invoke(
            "run", "ibvs-perspective", "--set", "simulation.iterations=30", "--format", fmt, "--out", str(out)
        )
        assert r.exit_code == 3, r.output
        for name in ("image", "error", "twist", "pose_error", "path3d"):
            assert (out / f"{name}.{fmt}").read_bytes().startswith(magic), name
        assert not list(out.glob("*.png"))
    r = _invoke("run", "ibvs-perspective", "--format", "jpeg", "--out", str(tmp_path / "bad"))
    assert r.exit_code == 2 and "--format" in r.stderr


def test_many_points_get_distinct_colours() -> None:
    from omniservo.plots import point_colours

    for n in (4, 10, 20, 24, 300):
        colours = point_colours(n)
        assert len(colours) == n and len(set(colours)) == n


def _one_run(name: str, overrides: list[str]) -> tuple[object, np.ndarray, omniservo.SimResult]:
    from omniservo.scenarios.build import target_points

    sc = load_scenario(name, overrides)
    return omniservo.build_sensor(sc), target_points(sc.target), omniservo.simulate(sc)


def test_valid_region_is_labelled_only_when_in_view() -> None:
    from omniservo.plots import image_trajectories

    sensor, pts, r = _one_run("tahri-fisheye-rotation", ["simulation.iterations=5"])
    cam = sensor.cameras[0]

    def labels(camera: object) -> list[str]:
        fig = image_trajectories(camera, pts, r)
        return [t.get_text() for t in fig.axes[0].get_legend().get_texts()]

    # the fisheye's rim (ξ = 1.5) lies beyond the 640 × 480 image: drawn nowhere, not in the legend
    border = cam.border()
    assert border is not None
    inside = (border >= 0).all(axis=1) & (border[:, 0] <= cam.width) & (border[:, 1] <= cam.height)
    assert not inside.any()
    assert "valid region" not in labels(cam)
    narrow = omniservo.UnifiedCamera(
        cam.fx / 4, cam.fy / 4, cam.cx, cam.cy, xi=cam.xi, width=cam.width, height=cam.height
    )
    assert "valid region" in labels(narrow)


def test_path3d_labels_its_frames_and_draws_rig_cameras() -> None:
    from omniservo.plots import camera_path

    sensor, pts, r = _one_run("comport-nonoverlapping-stereo", ["simulation.iterations=20"])
    fig = camera_path(pts, r, mounts=sensor.rMc)
    ax = fig.axes[0]
    assert {t.get_text() for t in ax.texts} == {"start", "desired", "final"}
    assert "cameras" in [t.get_text() for t in ax.get_legend().get_texts()]


def test_ray_error_draws_the_directions_over_the_stack() -> None:
    from omniservo.plots import ray_error_curves

    _, _, r = _one_run("comport-nonoverlapping-stereo", ["simulation.iterations=20"])
    lines = {line.get_label(): line for line in ray_error_curves(r).axes[0].get_lines()}
    stacked = lines["L = (q̂, q′) stacked"]
    assert lines["q̂ (directions)"].get_zorder() > stacked.get_zorder()


def test_noisy_error_curves_show_a_running_median() -> None:
    from omniservo.plots import error_curves, running_median

    x = np.array([5.0, 4.0, 3.0, 2.5, 1.0, 0.5, 0.1])
    np.testing.assert_array_equal(running_median(x, 3), x)  # monotone: unchanged
    np.testing.assert_array_equal(
        running_median(np.array([1.0, 9.0, 1.0, 1.0, 9.0]), 3), [1.0, 1.0, 1.0, 1.0, 9.0]
    )
    _, _, r = _one_run("tahri-rotation", [])
    labels = [line.get_label() for line in error_curves(r).axes[0].get_lines()]
    assert any(label.startswith("running median") for label in labels)
    _, _, quiet = _one_run("ibvs-perspective", [])
    assert not any(
        str(line.get_label()).startswith("running median") for line in error_curves(quiet).axes[0].get_lines()
    )


# --------------------------------------------------------------------- 11. small things


def test_version_and_python_m() -> None:
    r = runner.invoke(app, ["--version"])
    assert r.exit_code == 0 and r.stdout.strip() == f"omniservo {omniservo.__version__}"
    done = subprocess.run(
        [sys.executable, "-m", "omniservo", "--version"],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert done.returncode == 0 and done.stdout.strip() == f"omniservo {omniservo.__version__}"


def test_show_prints_arrays_on_one_line_and_round_trips(tmp_path: Path) -> None:
    r = runner.invoke(app, ["show", "ibvs-perspective"])
    assert r.exit_code == 0
    assert "points = [[-0.1, -0.1, 0.0], [0.1, -0.1, 0.0], [0.1, 0.1, 0.0], [-0.1, 0.1, 0.0]]" in r.stdout
    assert len(r.stdout.splitlines()) < 60
    for name in builtin_names():
        sc = load_scenario(name)
        path = tmp_path / f"{name}.toml"
        path.write_text(to_toml(sc), encoding="utf-8")
        assert load_scenario(path) == sc, name


def test_list_never_cuts_names_or_descriptions() -> None:
    r = runner.invoke(app, ["list"])  # CliRunner's terminal is 80 columns wide
    assert r.exit_code == 0
    for name in builtin_names():
        description = load_scenario(name).description
        assert any(
            line.startswith(name + " ") and line.endswith(description) for line in r.stdout.splitlines()
        )


def test_the_summary_counts_iterations_as_the_message_does(tmp_path: Path) -> None:
    r = runner.invoke(app, ["run", "ibvs-perspective", "--no-plots", "--out", str(tmp_path)])
    assert r.exit_code == 0
    data = json.loads((tmp_path / "result.json").read_text())
    n = data["iterations"]
    assert f"converged at iteration {n - 1} " in data["message"]
    assert f"{n} (k = 0 … {n - 1})" in r.stdout


# ------------------------------------------------------------------- 12. the camera object


def test_build_sensor_gives_the_scenarios_camera() -> None:
    cam = omniservo.build_sensor("ibvs-sphere-parabolic")
    sc = load_scenario("ibvs-sphere-parabolic")
    assert isinstance(cam, omniservo.UnifiedCamera)
    # the mirror preset's f is not fx: Benhimane–Malis Table I, parabolic: γ = 2 p f, ξ = 1
    assert cam.xi == pytest.approx(1.0)
    assert cam.fx == pytest.approx(2 * sc.camera.p * sc.camera.f)
    rig = omniservo.build_sensor(load_scenario("comport-three-camera-rig"))
    assert len(rig.cameras) == 3
    with pytest.raises(TypeError, match="scenario"):
        omniservo.build_sensor(3)  # type: ignore[arg-type]


@pytest.mark.slow
@pytest.mark.parametrize("name", builtin_names())
def test_every_builtin_exits_0(tmp_path: Path, name: str) -> None:
    """Every built-in does what its description says: converged, or settled at its noise floor."""
    r = runner.invoke(app, ["run", name, "--no-plots", "-q", "--out", str(tmp_path / "o")])
    assert r.exit_code == 0, r.output
