"""Bad scenario input: exit 2 and one line naming the file, the key and what was expected."""

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from omniservo import ScenarioError, load_scenario
from omniservo.cli import app
from omniservo.scenarios import builtin_names, to_toml

runner = CliRunner()

GOOD = """
name = "t"
scheme = "ibvs-points"
[camera]
model = "perspective"
fx = 800.0
fy = 800.0
cx = 320.0
cy = 240.0
[target]
points = [[-0.1, -0.1, 0.0], [0.1, -0.1, 0.0], [0.1, 0.1, 0.0], [-0.1, 0.1, 0.0]]
[desired]
t = [0.0, 0.0, -0.75]
[initial]
t = [0.02, 0.01, -0.8]
thetau_deg = [2.0, -3.0, 5.0]
[control]
gain = 0.5
[simulation]
iterations = 600
stop_error = 1e-4
"""


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "s.toml"
    p.write_text(text, encoding="utf-8")
    return p


def _replace(old: str, new: str) -> str:
    assert old in GOOD
    return GOOD.replace(old, new)


CASES = [
    ("unknown key", GOOD.replace("[control]\n", "[control]\ngian = 1.0\n"), ["control.gian", "unknown key"]),
    ("unknown table", GOOD + "\n[extra]\na = 1\n", ["extra", "unknown key"]),
    ("wrong type", _replace("fx = 800.0", 'fx = "big"'), ["camera.fx", "number"]),
    ("negative gain", _replace("gain = 0.5", "gain = -1.0"), ["control.gain", "greater than 0"]),
    (
        "negative dt",
        GOOD.replace("[simulation]\n", "[simulation]\ndt = -0.04\n"),
        ["simulation.dt", "greater than 0"],
    ),
    (
        "unknown camera model",
        _replace('model = "perspective"', 'model = "pinhole"'),
        ["camera", "perspective"],
    ),
    ("unknown scheme", _replace('scheme = "ibvs-points"', 'scheme = "magic"'), ["scheme", "ibvs-points"]),
    (
        "ragged points",
        _replace("[0.1, 0.1, 0.0], [-0.1", "[0.1, 0.1], [-0.1"),
        ["target.points[2]", "3 items"],
    ),
    ("too few points", _replace("[0.1, 0.1, 0.0], [-0.1, 0.1, 0.0]]", "]"), ["target.points", "at least 3"]),
    ("nan", _replace("cx = 320.0", "cx = nan"), ["camera.cx", "finite"]),
    ("inf", _replace("t = [0.02, 0.01, -0.8]", "t = [0.02, inf, -0.8]"), ["initial.t[1]", "finite"]),
    ("negative xi", _replace('model = "perspective"', 'model = "unified"\nxi = -0.5'), ["camera.xi", "0"]),
    ("missing key", _replace("fy = 800.0\n", ""), ["camera.fy", "missing"]),
    (
        "both rotations",
        _replace("thetau_deg = [2.0, -3.0, 5.0]", "thetau_deg = [2.0, -3.0, 5.0]\nthetau = [0.0, 0.0, 0.0]"),
        ["initial", "either"],
    ),
    ("bool as number", _replace("gain = 0.5", "gain = true"), ["control.gain", "positive number"]),
    (
        "bad dof",
        GOOD.replace("[control]\n", "[control]\ndof = [1, 1, 2, 0, 0, 0]\n"),
        ["control.dof[2]", "0 or 1"],
    ),
    (
        "mirror without d",
        _replace(
            'model = "perspective"\nfx = 800.0\nfy = 800.0',
            'model = "mirror"\nmirror = "hyperbolic"\np = 0.01\nf = 800.0',
        ),
        ["camera", "d is required"],
    ),
    ("not toml", "name = \n[[", ["not valid TOML"]),
]


@pytest.mark.parametrize(("label", "text", "needles"), CASES, ids=[c[0] for c in CASES])
def test_bad_input_exits_2_with_one_clear_line(
    tmp_path: Path, label: str, text: str, needles: list[str]
) -> None:
    path = _write(tmp_path, text)
    result = runner.invoke(app, ["run", str(path), "--out", str(tmp_path / "out"), "--no-plots"])
    assert result.exit_code == 2, result.output
    err = result.stderr.strip()
    assert len(err.splitlines()) == 1, err
    assert "Traceback" not in result.output + result.stderr
    assert str(path) in err
    for needle in needles:
        assert needle in err, err
    assert not (tmp_path / "out").exists()


def test_the_good_file_is_good(tmp_path: Path) -> None:
    result = runner.invoke(
        app, ["run", str(_write(tmp_path, GOOD)), "--out", str(tmp_path / "o"), "--no-plots"]
    )
    assert result.exit_code == 0, result.output


def test_a_run_that_does_not_converge_exits_3(tmp_path: Path) -> None:
    path = _write(tmp_path, GOOD)
    r = runner.invoke(
        app,
        ["run", str(path), "--set", "simulation.iterations=5", "--out", str(tmp_path / "o"), "--no-plots"],
    )
    assert r.exit_code == 3
    data = json.loads((tmp_path / "o" / "result.json").read_text())
    assert data["stop_reason"] == "max_iterations" and data["iterations"] == 5


def test_missing_and_unreadable_files(tmp_path: Path) -> None:
    r = runner.invoke(app, ["run", str(tmp_path / "nope.toml")])
    assert r.exit_code == 2 and "no such file" in r.stderr
    folder = tmp_path / "dir.toml"
    folder.mkdir()
    r = runner.invoke(app, ["run", str(folder)])
    assert r.exit_code == 2 and "cannot read" in r.stderr and str(folder) in r.stderr
    binary = tmp_path / "bin.toml"
    binary.write_bytes(b"\xff\xfe\x00garbage")
    r = runner.invoke(app, ["run", str(binary)])
    assert r.exit_code == 2 and str(binary) in r.stderr


def test_set_overrides_are_validated_too(tmp_path: Path) -> None:
    r = runner.invoke(app, ["run", "ibvs-perspective", "--set", "simulation.dt=-1", "--out", str(tmp_path)])
    assert r.exit_code == 2 and "simulation.dt" in r.stderr and "ibvs-perspective (built-in)" in r.stderr
    r = runner.invoke(app, ["run", "ibvs-perspective", "--set", "nonsense"])
    assert r.exit_code == 2 and "table.key=value" in r.stderr
    sc = load_scenario("ibvs-perspective", ["simulation.noise_px=0.5", "camera.fx=700"])
    assert sc.simulation.noise_px == 0.5 and sc.camera.fx == 700.0


@pytest.mark.parametrize("name", builtin_names())
def test_builtins_validate_and_show_round_trips(tmp_path: Path, name: str) -> None:
    sc = load_scenario(name)
    r = runner.invoke(app, ["show", name])
    assert r.exit_code == 0
    path = _write(tmp_path, r.stdout)
    assert load_scenario(path) == sc


def test_load_scenario_raises_scenario_error() -> None:
    with pytest.raises(ScenarioError, match="not a built-in"):
        load_scenario("no-such-scenario")


def test_to_toml_fills_defaults() -> None:
    text = to_toml(load_scenario("ibvs-perspective"))
    assert 'interaction = "current"' in text and "noise_px = 0.0" in text


def test_json_is_written_for_good_runs(tmp_path: Path) -> None:
    r = runner.invoke(
        app, ["run", str(_write(tmp_path, GOOD)), "--out", str(tmp_path / "o"), "--no-plots", "-q"]
    )
    assert r.exit_code == 0 and r.stdout == ""
    data = json.loads((tmp_path / "o" / "result.json").read_text())
    assert data["converged"] is True and data["scheme"] == "ibvs-points"


def test_adaptive_gain_and_dof_tables_run(tmp_path: Path) -> None:
    text = GOOD.replace("gain = 0.5", "gain = { lambda0 = 2.0, lambda_inf = 0.4, slope0 = 30.0 }")
    sc = load_scenario(_write(tmp_path, text))
    from omniservo import simulate

    r = simulate(sc)
    assert r.converged[0], r.messages[0]
    fixed = simulate(load_scenario(_write(tmp_path, GOOD)))
    assert r.iterations[0] < fixed.iterations[0]  # λ(0) = 2 > 0.5 near the goal
    text = GOOD.replace("[control]\n", "[control]\ndof = [1, 1, 1, 0, 0, 0]\n")
    r = simulate(load_scenario(_write(tmp_path, text)), record_errors=True)
    assert np.all(r.twists[0, : r.iterations[0], 3:] == 0.0)
