"""``[camera] file = "camera.toml"``: calibrated camera files used by scenarios as they are.

Independent truth: the same scenario with the file's values written inline. A run from the
file must end exactly as the inline run (stop reason, iterations, final pose bit for bit), for
a camera calibrated by ``omniservo calibrate`` from rendered views, for an OpenCV YAML written
by ``cv2.FileStorage`` (read directly and through ``omniservo import-camera``) and for a rig
whose cameras come from two files (against the built-in that inlines them). Every refusal is
one line naming the scenario file and the key, with exit code 2.
"""

from __future__ import annotations

import json
import os
import socket
import tempfile
import tomllib
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
import tomli_w
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from omniservo import ScenarioError, load_scenario
from omniservo.cameras.unified import UnifiedCamera
from omniservo.cli import app
from omniservo.imaging.calibrate import calibrate
from omniservo.imaging.camera_file import camera_table, camera_toml, write_camera_toml
from omniservo.imaging.render import render
from omniservo.imaging.targets import checkerboard
from omniservo.scenarios.build import build_camera
from omniservo.scenarios.loader import read_raw, to_toml, validate
from omniservo.sweeps.plan import make_plan
from tests.imaging.test_calibrate import COLS, ROWS, SQUARE, TRUE, board_poses

runner = CliRunner()

SCENARIO = {
    "name": "calibrated",
    "scheme": "ibvs-points",
    "target": {
        "points": [[-0.2, -0.2, 1.0], [0.2, -0.2, 1.0], [0.2, 0.2, 1.0], [-0.2, 0.2, 1.0], [0.05, 0.0, 1.2]]
    },
    "desired": {"t": [0.0, 0.0, 0.0]},
    "initial": {"t": [0.05, -0.04, -0.1], "thetau_deg": [3.0, -4.0, 10.0]},
    "control": {"gain": 1.0},
    "simulation": {"dt": 0.1, "iterations": 300, "stop_error": 1e-7},
}
K = np.array([[401.5, 0.25, 322.0], [0.0, 399.0, 241.5], [0.0, 0.0, 1.0]])
D = np.array([[-0.11, 0.021, 6e-4, -4e-4]])
XI = 0.87


def _scenario(path: Path, camera: dict[str, Any], **tables: Any) -> Path:
    """Write :data:`SCENARIO` with ``camera`` (and ``tables`` replacing its own) to ``path``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(tomli_w.dumps({**SCENARIO, "camera": camera, **tables}), encoding="utf-8")
    return path


def _run(scenario: Path | str, out: Path, *extra: str) -> dict[str, Any]:
    """``omniservo run SCENARIO --out OUT`` (no figures); its ``result.json``."""
    r = runner.invoke(app, ["run", str(scenario), "--out", str(out), "--no-plots", "-q", *extra])
    assert r.exit_code in (0, 3), r.output
    return json.loads((out / "result.json").read_text(encoding="utf-8"))


def _same_run(a: dict[str, Any], b: dict[str, Any]) -> None:
    assert (a["stop_reason"], a["iterations"]) == (b["stop_reason"], b["iterations"])
    assert a["final_pose"] == b["final_pose"]  # bit for bit: the same floats in the JSON


def _refusal(args: list[str], problems: int = 1) -> str:
    """The first line ``omniservo ARGS`` refuses with (exit code 2), one line per problem."""
    r = runner.invoke(app, args)
    assert r.exit_code == 2, r.output
    lines = r.stderr.strip().splitlines()
    assert len(lines) == problems and all(line.startswith("error: ") for line in lines), r.stderr
    return lines[0]


def _write_opencv(path: Path, **nodes: Any) -> Path:
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    for key, value in nodes.items():
        fs.write(key, value)
    fs.release()
    return path


def _opencv_yaml(path: Path) -> Path:
    return _write_opencv(path, K=K, D=D, xi=np.array([[XI]]), image_width=640, image_height=480)


def _opencv_inline() -> dict[str, Any]:
    """The ``[camera]`` table of :func:`_opencv_yaml`'s values, written from ``K``, ``D``, ξ."""
    k1, k2, p1, p2 = D.ravel().tolist()
    return {
        "model": "unified", "fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2], "skew": K[0, 1],
        "xi": XI, "k1": k1, "k2": k2, "p1": p1, "p2": p2, "width": 640, "height": 480,
    }  # fmt: skip


# ----------------------------------------------------------------------------- same run as inline
@pytest.fixture(scope="module")
def calibrated(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``camera.toml`` written by ``omniservo calibrate`` from rendered views of a checkerboard."""
    folder = tmp_path_factory.mktemp("calibration")
    board = checkerboard(ROWS, COLS, SQUARE, px_per_square=48)
    paths = []
    for k, cMo in enumerate(board_poses(TRUE, 10, seed=1)):
        image = render(
            TRUE, np.eye(4), board.with_pose(cMo), supersample=2, noise_std=2.0, blur_sigma=0.6, seed=k,
            background=100,
        )  # fmt: skip
        paths.append(folder / f"view{k}.png")
        assert cv2.imwrite(str(paths[-1]), image)
    out = folder / "camera.toml"
    args = ["calibrate", *map(str, paths), "--rows", str(ROWS), "--cols", str(COLS), "--square", str(SQUARE)]
    r = runner.invoke(app, [*args, "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert calibrate(paths, ROWS, COLS, SQUARE).camera == build_camera(
        load_scenario(_scenario(folder / "probe.toml", {"file": "camera.toml"})).camera
    )
    return out


def test_a_calibrated_file_runs_as_its_values_inline(tmp_path: Path, calibrated: Path) -> None:
    inline = tomllib.loads(calibrated.read_text(encoding="utf-8"))["camera"]
    assert inline["k1"] != 0.0 and inline["xi"] > 0.5  # a real calibration, with distortion
    (tmp_path / "cams").mkdir()
    (tmp_path / "cams" / "lab.toml").write_bytes(calibrated.read_bytes())
    from_file = _run(_scenario(tmp_path / "s" / "file.toml", {"file": "../cams/lab.toml"}), tmp_path / "a")
    written = _run(_scenario(tmp_path / "inline.toml", inline), tmp_path / "b")
    assert from_file["stop_reason"] == "converged"
    _same_run(from_file, written)
    recorded = from_file["settings"]["camera"]
    assert recorded.pop("file") == str((tmp_path / "cams" / "lab.toml").resolve())
    assert recorded == written["settings"]["camera"]  # result.json: the resolved values
    assert {k: recorded[k] for k in inline} == inline


def test_an_opencv_file_runs_as_its_values_inline(tmp_path: Path) -> None:
    yaml = _opencv_yaml(tmp_path / "calib.yaml")
    direct = _run(_scenario(tmp_path / "yaml.toml", {"file": "calib.yaml"}), tmp_path / "a")
    r = runner.invoke(app, ["import-camera", str(yaml), "--out", str(tmp_path / "imported.toml")])
    assert r.exit_code == 0, r.output
    imported = _run(_scenario(tmp_path / "imported-s.toml", {"file": "imported.toml"}), tmp_path / "b")
    written = _run(_scenario(tmp_path / "inline.toml", _opencv_inline()), tmp_path / "c")
    assert written["stop_reason"] == "converged"
    _same_run(direct, written)
    _same_run(imported, written)
    assert direct["settings"]["camera"]["file"] == str(yaml.resolve())
    assert {k: direct["settings"]["camera"][k] for k in _opencv_inline()} == _opencv_inline()


def test_a_rig_whose_cameras_come_from_files_runs_as_the_builtin(tmp_path: Path) -> None:
    raw, _ = read_raw("comport-nonoverlapping-stereo")
    mount = ("t", "thetau_deg")
    members = raw["camera"]["cameras"]
    first = {k: v for k, v in members[0].items() if k not in mount}
    (tmp_path / "left.toml").write_text(tomli_w.dumps({"camera": first}), encoding="utf-8")
    second = UnifiedCamera(600.0, 600.0, 320.0, 240.0, xi=0.0, width=640, height=480)
    assert {k: v for k, v in members[1].items() if k not in mount} == {
        "model": "perspective", "fx": 600.0, "fy": 600.0, "cx": 320.0, "cy": 240.0,
        "width": 640, "height": 480,
    }  # fmt: skip
    write_camera_toml(tmp_path / "right.toml", second)  # as model = "unified", ξ = 0
    rig = {
        "model": "rig",
        "cameras": [
            {"file": "left.toml", **{k: members[0][k] for k in mount}},
            {"file": str(tmp_path / "right.toml"), **{k: members[1][k] for k in mount}},
        ],
    }
    path = tmp_path / "rig.toml"
    path.write_text(tomli_w.dumps({**raw, "camera": rig}), encoding="utf-8")
    short = ["--set", "simulation.iterations=400"]
    from_files = _run(path, tmp_path / "a", *short)
    builtin = _run("comport-nonoverlapping-stereo", tmp_path / "b", *short)
    _same_run(from_files, builtin)
    cams = from_files["settings"]["camera"]["cameras"]
    assert [c["file"] for c in cams] == [str((tmp_path / n).resolve()) for n in ("left.toml", "right.toml")]
    assert (cams[1]["model"], cams[1]["xi"], cams[1]["thetau_deg"]) == ("unified", 0.0, [0.0, 180.0, 0.0])


# ----------------------------------------------------------------------------- overrides, paths
def test_keys_beside_file_and_set_override_the_file(tmp_path: Path) -> None:
    _opencv_yaml(tmp_path / "calib.yaml")
    path = _scenario(tmp_path / "s.toml", {"file": "calib.yaml", "width": 800, "model": "unified"})
    cam = load_scenario(path).camera
    assert (cam.width, cam.height, cam.fx) == (800, 480, K[0, 0])
    cam = load_scenario(path, ["camera.fx=500.0", "camera.k1=0.0"]).camera
    assert (cam.fx, cam.k1, cam.k2, cam.width) == (500.0, 0.0, D[0, 1], 800)
    assert load_scenario(path, ["camera.fx=500.0"]) == validate(
        {**SCENARIO, "camera": {**_opencv_inline(), "width": 800, "fx": 500.0, "file": cam.file}}, "x"
    )


def test_relative_paths_from_the_scenario_folder_and_set_from_the_current_directory(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    write_camera_toml(tmp_path / "lab" / "cams" / "a.toml", UnifiedCamera(300.0, 300.0, 320.0, 240.0, xi=0.5))
    write_camera_toml(tmp_path / "elsewhere" / "b.toml", UnifiedCamera(350.0, 350.0, 320.0, 240.0, xi=0.7))
    path = _scenario(tmp_path / "lab" / "s.toml", {"file": "cams/a.toml"})
    monkeypatch.chdir(tmp_path / "elsewhere")
    assert load_scenario("../lab/s.toml").camera.fx == 300.0
    assert load_scenario(path, ["camera.file='b.toml'"]).camera.fx == 350.0
    assert (
        load_scenario("ibvs-perspective", ["camera.file='b.toml'", "camera.model='unified'"]).camera.xi == 0.7
    )
    line = _refusal(["run", str(path), "--set", "camera.file=cams/a.toml", "--no-plots"])
    assert f"{path}, --set: camera.file: {tmp_path / 'elsewhere' / 'cams' / 'a.toml'}: no such file" in line
    assert "taken from the current directory" in line
    data = {**SCENARIO, "camera": {"file": "b.toml"}}
    assert validate(data, "a table").camera.fx == 350.0  # a table without a folder: the current directory


def test_a_loaded_scenario_validates_again_to_itself(tmp_path: Path) -> None:
    """What a sweep does with a Scenario and overrides (its dump validated again), and what
    ``omniservo show`` prints (``file`` the absolute path), read from another folder."""
    _opencv_yaml(tmp_path / "calib.yaml")
    sc = load_scenario(_scenario(tmp_path / "s.toml", {"file": "calib.yaml", "width": 700}))
    assert validate(sc.model_dump(mode="python", exclude_none=True), sc.name) == sc
    shown = tmp_path / "elsewhere" / "shown.toml"  # what `omniservo show` prints, read back
    shown.parent.mkdir()
    shown.write_text(to_toml(sc), encoding="utf-8")
    assert load_scenario(shown) == sc


def test_a_sweep_variant_of_the_file_takes_the_new_file_values(tmp_path: Path) -> None:
    """A variant starts from the loaded base (every value of its file): naming another file
    must not keep the first file's values, only the keys written beside ``file``."""
    _opencv_yaml(tmp_path / "calib.yaml")
    other = UnifiedCamera(350.0, 352.0, 318.0, 244.0, xi=0.6, k1=0.05, width=640, height=480)
    write_camera_toml(tmp_path / "other.toml", other)
    path = _scenario(tmp_path / "s.toml", {"file": "calib.yaml", "width": 800})
    sweep = ["sweep.trials=4", "sweep.rotation_deg=[0.0, 5.0]"]
    variants = ["", f"camera.file='{tmp_path / 'other.toml'}'"]
    base, variant = (v.scenario for v in make_plan(path, sweep, variants).variants)
    assert (base.camera.fx, base.camera.width) == (K[0, 0], 800)
    expected = UnifiedCamera(350.0, 352.0, 318.0, 244.0, xi=0.6, k1=0.05, width=800, height=480)
    assert build_camera(variant.camera) == expected and variant.camera.file == str(tmp_path / "other.toml")
    assert variant == load_scenario(path, [*sweep, variants[1]])  # as --set on the file itself


# ----------------------------------------------------------------------------- refusals
def _bad(tmp_path: Path, camera: dict[str, Any], problems: int = 1) -> tuple[Path, str]:
    path = _scenario(tmp_path / "bad.toml", camera)
    return path, _refusal(["run", str(path), "--no-plots", "--out", str(tmp_path / "out")], problems)


def test_a_missing_folder_fifo_or_loop_is_refused_without_blocking(tmp_path: Path) -> None:
    os.mkfifo(tmp_path / "pipe.toml")  # opening it for reading would wait for a writer
    sock = socket.socket(socket.AF_UNIX)
    sock.bind(str(tmp_path / "sock.toml"))
    (tmp_path / "loop1.toml").symlink_to(tmp_path / "loop2.toml")
    (tmp_path / "loop2.toml").symlink_to(tmp_path / "loop1.toml")
    (tmp_path / "dangling.toml").symlink_to(tmp_path / "gone.toml")
    (tmp_path / "folder.toml").mkdir()
    cases = {
        "nothing.toml": "nothing.toml: no such file (a relative path is taken from the scenario file's",
        "pipe.toml": "pipe.toml: is a FIFO (named pipe), not a regular file; expected a camera TOML",
        "loop1.toml": "loop1.toml: a loop of symbolic links",
        "dangling.toml": "dangling.toml: a symbolic link to a missing file",
        "folder.toml": "folder.toml: is a folder; expected a camera TOML",
        "sock.toml": "sock.toml: is a socket, not a regular file",
    }
    for name, expected in cases.items():
        path, line = _bad(tmp_path, {"file": name})
        assert line.startswith(f"error: {path}: camera.file: ") and expected in line, (name, line)
    sock.close()
    assert not (tmp_path / "out").exists()


def test_what_is_not_a_camera_file_is_refused_saying_what_was_expected(tmp_path: Path) -> None:
    (tmp_path / "notes.txt").write_text("fx = 1\n", encoding="utf-8")
    (tmp_path / "table.toml").write_text("[target]\npoints = []\n", encoding="utf-8")
    (tmp_path / "broken.toml").write_text("[camera\nfx = ", encoding="utf-8")
    (tmp_path / "rig.toml").write_text('[camera]\nmodel = "rig"\n', encoding="utf-8")
    (tmp_path / "half.toml").write_text('[camera]\nmodel = "unified"\nfx = 300.0\nxi = -1.0\n')
    (tmp_path / "binary.toml").write_bytes(b"\xff\xfe\x00")
    _write_opencv(tmp_path / "noK.yaml", D=D, xi=XI, image_width=640, image_height=480)
    (tmp_path / "garbage.yaml").write_text("%YAML:1.0\n[[[\n", encoding="utf-8")
    expected = "expected a camera TOML (a [camera] table, as `omniservo calibrate` writes) or an OpenCV"
    cases = {
        "notes.txt": "not a camera file (its name should end in .toml, .yaml, .yml, .xml or .json)",
        "table.toml": f"not a camera file (no [camera] table); {expected}",
        "broken.toml": "not a camera file (not valid TOML: ",
        "binary.toml": "not a camera file (not UTF-8 text",
        "rig.toml": "camera.model: expected a central camera ('perspective', 'unified' or 'mirror'), got",
        "half.toml": "half.toml: fy: field required",
        "noK.yaml": "noK.yaml: K: missing (expected one of K, camera_matrix, cameraMatrix)",
        "garbage.yaml": "garbage.yaml: not an OpenCV FileStorage file",
    }
    for name, text in cases.items():
        path, line = _bad(tmp_path, {"file": name}, 4 if name == "half.toml" else 1)
        assert line.startswith(f"error: {path}: camera.file: {tmp_path / name}: ") and text in line, line
    with pytest.raises(ScenarioError) as info:
        load_scenario(_scenario(tmp_path / "s.toml", {"file": "half.toml"}))
    assert len(info.value.problems) == 4 and "xi: input should be greater than or equal to 0" in str(
        info.value.problems[-1]
    )
    for value in (3, "", [1]):
        path, line = _bad(tmp_path, {"file": value})
        assert line.startswith(f"error: {path}: camera.file: expected the path of a camera file (a string)")


def test_keys_the_file_model_lacks_and_another_model_are_refused(tmp_path: Path) -> None:
    _opencv_yaml(tmp_path / "calib.yaml")
    path, line = _bad(tmp_path, {"file": "calib.yaml", "f": 300.0})
    assert line.startswith(f"error: {path}: camera.f: not a key of the unified camera in {tmp_path}")
    assert "(its keys: model, fx, fy, cx, cy, skew" in line
    path, line = _bad(tmp_path, {"file": "calib.yaml", "model": "perspective"})
    assert line == (
        f"error: {path}: camera.model: 'perspective', but {tmp_path / 'calib.yaml'} holds a unified camera "
        "(remove model, or give model = 'unified')"
    )
    path, line = _bad(tmp_path, {"model": "rig", "file": "calib.yaml", "cameras": []})
    assert line.startswith(f"error: {path}: camera.file: for a central camera; give file in each")
    rig = {"model": "rig", "cameras": [{"file": "calib.yaml", "t": [0.0, 0.0, 0.0], "mirror": "parabolic"}]}
    path, line = _bad(tmp_path, rig)
    assert line.startswith(f"error: {path}: camera.cameras[0].mirror: not a key of the unified camera")
    line = _refusal(["run", str(path), "--set", "camera.cameras[0].mirror=1"])  # the override's key
    assert line.startswith(f"error: {path}, --set: camera.cameras[0].mirror: not a key")


def test_a_mirror_file_its_parabolic_override_and_whose_problem_it_is(tmp_path: Path) -> None:
    mirror = {"model": "mirror", "mirror": "hyperbolic", "p": 0.05, "f": 3000.0, "cx": 320.0, "cy": 240.0}
    (tmp_path / "mirror.toml").write_text(tomli_w.dumps({"camera": {**mirror, "d": 0.2}}), encoding="utf-8")
    (tmp_path / "no-d.toml").write_text(tomli_w.dumps({"camera": mirror}), encoding="utf-8")
    path = _scenario(tmp_path / "s.toml", {"file": "mirror.toml", "width": 640, "height": 480})
    expected = UnifiedCamera.from_mirror(
        "hyperbolic", 0.05, 3000.0, 320.0, 240.0, d=0.2, width=640, height=480
    )
    assert build_camera(load_scenario(path).camera) == expected
    parabolic = load_scenario(path, ["camera.mirror='parabolic'"]).camera  # the file's d set aside
    assert build_camera(parabolic) == UnifiedCamera.from_mirror(
        "parabolic", 0.05, 3000.0, 320.0, 240.0, width=640, height=480
    )
    _, line = _bad(tmp_path, {"file": "no-d.toml"})
    assert f"camera.file: {tmp_path / 'no-d.toml'}: d is required for a hyperbolic mirror" in line
    write_camera_toml(tmp_path / "unified.toml", UnifiedCamera(300.0, 300.0, 320.0, 240.0, xi=0.5))
    both = {"file": "unified.toml", "thetau": [0.0, 0.0, 0.0], "thetau_deg": [0.0, 0.0, 0.0]}
    path, line = _bad(tmp_path, {"model": "rig", "cameras": [both]})  # the scenario's keys, not the file's
    assert line == f"error: {path}: camera.cameras[0]: give either thetau (rad) or thetau_deg, not both"


def test_an_unreadable_file_is_refused(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    write_camera_toml(tmp_path / "cam.toml", UnifiedCamera(300.0, 300.0, 320.0, 240.0, xi=0.5))
    path = _scenario(tmp_path / "s.toml", {"file": "cam.toml"})
    real_open = os.open

    def refuse(file: Any, *args: Any, **kw: Any) -> int:
        if str(file).endswith("cam.toml"):
            raise PermissionError(13, "Permission denied")
        return real_open(file, *args, **kw)

    monkeypatch.setattr(os, "open", refuse)
    line = _refusal(["run", str(path), "--no-plots"])
    assert (
        line
        == f"error: {path}: camera.file: {tmp_path / 'cam.toml'}: cannot read the file (Permission denied)"
    )
    monkeypatch.undo()
    path = _scenario(tmp_path / "long.toml", {"file": "x" * 300 + ".toml"})
    with pytest.raises(ScenarioError, match=r"cannot read the file \(File name too long\)") as info:
        load_scenario(path)
    assert str(info.value).startswith(f"{path}: camera.file: {tmp_path / 'xxx'}")


# ----------------------------------------------------------------------------- any camera table
@settings(max_examples=40, deadline=None)
@given(
    fx=st.floats(1.0, 5000.0), fy=st.floats(1.0, 5000.0), cx=st.floats(-1e4, 1e4), cy=st.floats(-1e4, 1e4),
    skew=st.floats(-50.0, 50.0), xi=st.floats(0.0, 5.0),
    k=st.lists(st.floats(-2.0, 2.0), min_size=4, max_size=4),
    size=st.none() | st.tuples(st.integers(1, 10_000), st.integers(1, 10_000)),
    cone=st.none() | st.floats(1.0, 180.0),
)  # fmt: skip
def test_any_camera_toml_read_through_file_equals_the_inline_table(
    fx: float, fy: float, cx: float, cy: float, skew: float, xi: float, k: list[float],
    size: tuple[int, int] | None, cone: float | None,
) -> None:  # fmt: skip
    width, height = size if size is not None else (None, None)
    camera = UnifiedCamera(
        fx, fy, cx, cy, xi=xi, skew=skew, width=width, height=height, max_angle_deg=cone,
        k1=k[0], k2=k[1], p1=k[2], p2=k[3],
    )  # fmt: skip
    scheme = {
        "scheme": "ibvs-sphere",
        "target": {"points": [[0.0, 0.0, 1.0], [0.1, 0.0, 1.0], [0.0, 0.1, 1.0]]},
    }
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        (folder / "camera.toml").write_text(camera_toml(camera, ["a comment"]), encoding="utf-8")
        inline = _scenario(folder / "inline.toml", camera_table(camera), **scheme)
        via_file = _scenario(folder / "file.toml", {"file": "camera.toml"}, **scheme)
        a, b = load_scenario(inline).camera, load_scenario(via_file).camera
    assert a.file is None and b.file == str((folder / "camera.toml").resolve())
    assert b.model_copy(update={"file": None}) == a
    assert build_camera(b) == build_camera(a) == camera


@pytest.mark.parametrize("name", ["ibvs-perspective", "comport-nonoverlapping-stereo"])
def test_a_dumped_scenario_reads_back_as_itself(name: str, tmp_path: Path, calibrated: Path) -> None:
    """``sweep.json`` and ``result.json`` record a scenario as JSON, with the unset ``file`` as
    null: reading the dump back gives the same scenario (the atlas reads its desired pose so),
    for a scenario without files and for one whose cameras came from files."""
    from omniservo.scenarios.loader import builtin_names

    assert name in builtin_names()
    scenario = load_scenario(name)
    dumped = json.loads(json.dumps(scenario.model_dump(mode="json")))
    assert validate(dumped, "dump") == scenario
    inline = _scenario(tmp_path / "from-file.toml", {"file": str(calibrated)})
    from_file = load_scenario(inline)
    dumped = json.loads(json.dumps(from_file.model_dump(mode="json")))
    assert validate(dumped, "dump") == from_file
