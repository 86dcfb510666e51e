"""``omniservo import-camera``: existing cv2.omnidir values (K, D, xi) to a scenario camera."""

from __future__ import annotations

import re
import tempfile
import tomllib
from pathlib import Path

import cv2
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from omniservo.cli import app
from omniservo.scenarios.build import build_camera
from omniservo.scenarios.camera_schema import UnifiedCameraCfg
from omniservo.scenarios.schema import Scenario

runner = CliRunner()
K = np.array([[400.0, 0.5, 320.0], [0.0, 405.0, 240.0], [0.0, 0.0, 1.0]])
D = np.array([[-0.1, 0.02, 1e-3, -2e-3]])


def _write(path: Path, **nodes: object) -> Path:
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    for key, value in nodes.items():
        fs.write(key, value)
    fs.release()
    return path


def test_imported_camera_is_usable_in_a_scenario(tmp_path: Path) -> None:
    src = _write(tmp_path / "cam.yaml", K=K, D=D, xi=np.array([[0.9]]), image_width=640, image_height=480)
    res = runner.invoke(app, ["import-camera", str(src), "--out", str(tmp_path / "cam.toml")])
    assert res.exit_code == 0, res.output
    table = tomllib.loads((tmp_path / "cam.toml").read_text())["camera"]
    sc = Scenario.model_validate(
        {
            "name": "x",
            "scheme": "ibvs-sphere",
            "camera": table,
            "target": {"points": [[0, 0, 1]] * 3},
            "initial": {},
        }
    )
    cam = build_camera(sc.camera)
    X = np.array([[0.3, -0.2, 1.0], [-0.5, 0.1, 0.4]])
    uv, *_ = cv2.omnidir.projectPoints(X.reshape(1, -1, 3), np.zeros(3), np.zeros(3), K, 0.9, D)
    np.testing.assert_allclose(cam.project(X), uv.reshape(-1, 2), atol=1e-9)
    assert (cam.width, cam.height, cam.skew) == (640, 480, 0.5)


def test_other_node_names_and_json(tmp_path: Path) -> None:
    src = _write(
        tmp_path / "cam.json",
        camera_matrix=K,
        distortion_coefficients=D,
        xi=1.2,
        image_size=np.array([800, 600]),
    )
    res = runner.invoke(app, ["import-camera", str(src), "--out", str(tmp_path / "c.toml")])
    assert res.exit_code == 0, res.output
    table = tomllib.loads((tmp_path / "c.toml").read_text())["camera"]
    assert table["xi"] == 1.2 and table["width"] == 800 and table["height"] == 600


def test_bad_files_are_named(tmp_path: Path) -> None:
    no_d = _write(tmp_path / "no_d.yaml", K=K, xi=0.9, image_width=640, image_height=480)
    bad = tmp_path / "bad.yaml"
    bad.write_text("x: [1\n")
    for path, expected in (
        (no_d, "D: missing"),
        (bad, "not an OpenCV FileStorage"),
        (tmp_path / "none.yaml", "no such file"),
    ):
        res = runner.invoke(app, ["import-camera", str(path), "--out", str(tmp_path / "o.toml")])
        assert res.exit_code == 2 and expected in res.output and path.name in res.output


def test_nodes_of_the_wrong_type_are_named(tmp_path: Path) -> None:
    text = tmp_path / "t.yaml"
    text.write_text("%YAML:1.0\n---\nK: hello\nD: [1, 2]\nxi: abc\nimage_width: 640\nimage_height: 480\n")
    frac = _write(tmp_path / "f.yaml", K=K, D=D, xi=0.9, image_width=640.7, image_height=480)
    for path, expected in ((text, "K: expected a matrix"), (frac, "image_width: expected a positive whole")):
        res = runner.invoke(app, ["import-camera", str(path), "--out", str(tmp_path / "o.toml")])
        assert res.exit_code == 2 and expected in res.output, res.output


def _import(path: Path, tmp_path: Path) -> tuple[int, str]:
    res = runner.invoke(app, ["import-camera", str(path), "--out", str(tmp_path / "o.toml")])
    return res.exit_code, " ".join(res.output.split())


def test_values_the_scenario_loader_refuses_are_refused_on_import(tmp_path: Path) -> None:
    big_fx = K.copy()
    big_fx[0, 0] = 1e308
    cases = [
        (dict(K=big_fx, D=D, xi=0.9), r"K\[0\]\[0\] \(fx\): expected \|value\| ≤ 1e\+08 px .*, got 1e\+308"),
        (
            dict(K=K, D=np.array([[1e300, 0, 0, 0]]), xi=0.9),
            r"D\[0\] \(k1\): expected \|value\| ≤ 1000 .*, got 1e\+300",
        ),
        (dict(K=K, D=D, xi=1e9), r"xi: expected \|value\| ≤ 1000 .*, got 1e\+09"),
        (dict(K=K, D=D, xi=-0.5), r"xi: .*greater than or equal to 0.*, got -0\.5"),
    ]
    for i, (nodes, expected) in enumerate(cases):
        src = _write(tmp_path / f"c{i}.yaml", **nodes, image_width=640, image_height=480)
        code, line = _import(src, tmp_path)
        assert code == 2 and re.fullmatch(rf"error: {re.escape(str(src))}: {expected}", line), line
        assert not (tmp_path / "o.toml").exists()


@settings(max_examples=40, deadline=None, derandomize=True)
@given(
    entry=st.sampled_from([(0, 0), (1, 1), (0, 2), (1, 2), (0, 1), "k1", "k2", "p1", "p2", "xi"]),
    value=st.floats(allow_nan=False, allow_infinity=False, width=64) | st.sampled_from([1e8, 1e3, -1e3]),
)
def test_an_imported_table_always_loads(entry: object, value: float) -> None:
    """Any single value in K, D or xi: import-camera refuses it (exit 2) or writes a table the
    scenario schema accepts, with the value as given."""
    with tempfile.TemporaryDirectory() as tmp:
        k, d, xi = K.copy(), D.copy(), 0.9
        if isinstance(entry, tuple):
            k[entry] = value
        elif entry == "xi":
            xi = value
        else:
            d[0, ["k1", "k2", "p1", "p2"].index(str(entry))] = value
        src = _write(Path(tmp) / "c.yaml", K=k, D=d, xi=xi, image_width=640, image_height=480)
        code, line = _import(src, Path(tmp))
        if code == 2:
            assert line.startswith(f"error: {src}: ") and len(line) < 300, line
            return
        assert code == 0, line
        table = tomllib.loads((Path(tmp) / "o.toml").read_text())["camera"]
        UnifiedCameraCfg.model_validate(table)
        assert value in table.values()


def test_folders_devices_and_nan_are_named(tmp_path: Path) -> None:
    folder = tmp_path / "calib.yaml"
    folder.mkdir()
    nan_k = K.copy()
    nan_k[0, 2] = np.nan
    nan_src = _write(tmp_path / "nan.yaml", K=nan_k, D=D, xi=0.9, image_width=640, image_height=480)
    for path, expected in (
        (folder, r"calib\.yaml: is a folder; expected an OpenCV FileStorage file \(YAML, XML or JSON\)"),
        (Path("/dev/zero"), r"/dev/zero: not a regular file; expected an OpenCV FileStorage file .*"),
        (nan_src, r"nan\.yaml: K: expected a finite 3x3 camera matrix, got non-finite K\[0\]\[2\]"),
    ):
        code, line = _import(path, tmp_path)
        assert code == 2 and re.fullmatch(rf"error: .*{expected}", line), line
