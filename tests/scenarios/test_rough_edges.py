"""Rough edges of scenario input (issue 26): every validation problem shown, a parabola's ``d``,
the outcome-only hint of the memory refusal, and hints for mistyped names."""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

import omniservo
from omniservo import ScenarioError, load_scenario
from omniservo.cameras.unified import UnifiedCamera
from omniservo.cli import app
from omniservo.errors import MAX_PROBLEMS_SHOWN
from omniservo.runner import max_batch

runner = CliRunner()
ROOT = Path(__file__).resolve().parents[2]
BUILTIN = ROOT / "src" / "omniservo" / "scenarios" / "builtin"

BAD = {
    "camera.fx": "-1",
    "control.gain": "-2",
    "simulation.dt": "0",
    "control.depth": '"x"',
    "simulation.iterations": "0",
}
"""Overrides of ibvs-perspective, each invalid on its own."""


# ------------------------------------------------------------ 3. every problem is shown


def test_every_problem_is_kept_on_the_exception_one_line_each() -> None:
    with pytest.raises(ScenarioError) as info:
        load_scenario("ibvs-perspective", [f"{k}={v}" for k, v in BAD.items()])
    problems = info.value.problems
    assert len(problems) == len(BAD)
    for key, problem in zip(sorted(BAD), sorted(problems, key=lambda p: p.split(": ")[1]), strict=True):
        assert problem.startswith(f"ibvs-perspective (built-in), --set: {key}: "), problem
        assert "\n" not in problem
    # the message is one line (the first problem and how many more); the CLI prints them all
    assert str(info.value) == f"{problems[0]} (and {len(BAD) - 1} more problems)"
    assert info.value.lines() == list(problems)
    again = pickle.loads(pickle.dumps(info.value))  # as a sweep worker hands it back
    assert again.problems == problems and str(again) == str(info.value)
    assert again.lines() == info.value.lines()


def test_the_command_line_prints_every_problem(tmp_path: Path) -> None:
    args = [a for k, v in BAD.items() for a in ("--set", f"{k}={v}")]
    r = runner.invoke(app, ["run", "ibvs-perspective", *args, "--out", str(tmp_path / "o"), "--no-plots"])
    assert r.exit_code == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == len(BAD) and all(line.startswith("error: ") for line in lines), lines
    assert {line.split(": ")[2] for line in lines} == set(BAD)
    assert "more problem" not in r.stderr and "Traceback" not in r.output


def test_many_problems_are_capped_and_all_kept(tmp_path: Path) -> None:
    text = (BUILTIN / "ibvs-perspective.toml").read_text(encoding="utf-8")
    extra = [f"unknown_{i} = 1" for i in range(MAX_PROBLEMS_SHOWN + 3)]
    path = tmp_path / "many.toml"
    path.write_text("\n".join(extra) + "\n" + text, encoding="utf-8")
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert len(info.value.problems) == MAX_PROBLEMS_SHOWN + 3
    assert "\n" not in str(info.value)
    assert str(info.value).endswith(f"(and {MAX_PROBLEMS_SHOWN + 2} more problems)")
    lines = info.value.lines()
    assert len(lines) == MAX_PROBLEMS_SHOWN + 1
    assert lines[:-1] == list(info.value.problems[:MAX_PROBLEMS_SHOWN])
    assert lines[-1] == f"{path}: … and 3 more problems"
    r = runner.invoke(app, ["show", str(path)])
    assert r.exit_code == 2 and len(r.stderr.strip().splitlines()) == MAX_PROBLEMS_SHOWN + 1


def test_one_problem_is_still_one_line(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError) as info:
        load_scenario("ibvs-perspective", ["camera.fx=-1"])
    assert info.value.problems == (str(info.value),) and "\n" not in str(info.value)
    assert "more problem" not in str(info.value)


# ------------------------------------------------------------ 8. a parabola has no d


def test_a_parabolic_mirror_refuses_d_in_a_file(tmp_path: Path) -> None:
    text = (BUILTIN / "ibvs-sphere-parabolic.toml").read_text(encoding="utf-8")
    assert 'mirror = "parabolic"' in text
    path = tmp_path / "para.toml"
    path.write_text(
        text.replace('mirror = "parabolic"\n', 'mirror = "parabolic"\nd = 0.1\n'), encoding="utf-8"
    )
    r = runner.invoke(app, ["run", str(path), "--out", str(tmp_path / "o"), "--no-plots"])
    assert r.exit_code == 2
    assert r.stderr.strip().splitlines() == [
        f"error: {path}: camera.d: not for a parabolic mirror (its camera is orthographic: ξ = 1, η = −2p); "
        "remove d (got 0.1)"
    ]


def test_a_parabolic_rig_camera_refuses_d() -> None:
    member = '{model="mirror",mirror="parabolic",p=0.05,d=0.1,f=2000.0,cx=320.0,cy=240.0}'
    with pytest.raises(ScenarioError, match=r"camera\.cameras\[0\]\.d: not for a parabolic mirror"):
        load_scenario("comport-nonoverlapping-stereo", [f"camera.cameras[0]={member}"])


def test_switching_to_a_parabola_sets_the_files_d_aside() -> None:
    notes: list[str] = []
    sc = load_scenario("benhimane-hyperbolic", ['camera.mirror="parabolic"'], notify=notes.append)
    assert sc.camera.mirror == "parabolic" and sc.camera.d is None
    assert len(notes) == 1 and "d is set aside" in notes[0]
    with pytest.raises(ScenarioError, match=r"camera\.d: not for a parabolic mirror"):
        load_scenario("benhimane-hyperbolic", ['camera.mirror="parabolic"', "camera.d=0.2"], notes.append)


def test_the_mirror_constructor_refuses_d_for_a_parabola() -> None:
    with pytest.raises(ValueError, match="d: not for a parabolic mirror"):
        UnifiedCamera.from_mirror("parabolic", 0.05, 2000.0, 320.0, 240.0, d=0.1)
    cam = UnifiedCamera.from_mirror("parabolic", 0.05, 2000.0, 320.0, 240.0)
    assert cam.xi == 1.0 and cam.fx == pytest.approx(2 * 0.05 * 2000.0)  # Table I: fx = 2pf


# ---------------------------------------------- 9. the memory refusal's outcome-only hint


def test_the_memory_refusal_says_an_outcome_only_batch_runs_every_trial() -> None:
    sc = load_scenario("ibvs-perspective")
    initial = np.tile([0.02, 0.01, -0.8, 0.0, 0.0, 0.1], (100_000, 1))
    # 4 points: 8 rows of 1 KiB + 4 KiB per trial, 12 KiB; 1 GiB / 12 KiB = 87381
    with pytest.raises(ScenarioError) as info:
        omniservo.simulate(sc, initial)
    message = str(info.value)
    assert "run batches of at most 87381 trials" in message
    # outcome-only: 4 KiB + 8 rows × 128 B per trial, 100,000 trials ≈ 0.48 GiB ≤ 1 GiB
    assert "record = 'final'" in message and "runs all 100000 trials (~0.48 GiB)" in message


def test_the_outcome_only_hint_says_chunks_where_one_pass_would_not_fit() -> None:
    sc = load_scenario("tahri-rotation")  # the invariants have no fused loop: ~27 KiB per trial
    with pytest.raises(ScenarioError) as info:
        omniservo.simulate(sc, np.tile([0.02, 0.01, -0.8, 0.0, 0.0, 0.1], (100_000, 1)))
    most = max_batch(sc, "final")
    assert most < 100_000
    message = str(info.value)
    assert f"run batches of at most {most} trials" in message
    assert f"keep only the outcomes (record = 'final'), which runs them in chunks of {most} trials" in message


# --------------------------------------------------------------- 11. mistyped names


def test_a_mistyped_builtin_name_gets_did_you_mean() -> None:
    with pytest.raises(ScenarioError) as info:
        load_scenario("ibvs-sphere-parabolc")
    assert "did you mean 'ibvs-sphere-parabolic'?" in str(info.value)
    with pytest.raises(ScenarioError) as info:
        load_scenario("ibvs-perspective.toml")  # a built-in's name with .toml, not a file here
    assert "did you mean 'ibvs-perspective'?" in str(info.value)
    with pytest.raises(ScenarioError) as info:
        load_scenario("nothing-like-any-of-them")
    assert "did you mean" not in str(info.value)


@pytest.mark.parametrize(
    ("override", "key", "needle"),
    [
        (
            'camera.model="fisheye"',
            "camera.model",
            "use model = 'unified' with ξ > 1 (or the fisheye constructor",
        ),
        ('camera.model="Fisheye"', "camera.model", "use model = 'unified' with ξ > 1"),
        ('camera.model="pinhole"', "camera.model", "use model = 'perspective'"),
        ('camera.model="perspectve"', "camera.model", "did you mean 'perspective'?"),
        ('camera.cameras[0].model="fisheye"', "camera.cameras[0].model", "use model = 'unified' with ξ > 1"),
    ],
)
def test_a_camera_model_named_after_a_kind_of_camera_says_which_table(
    override: str, key: str, needle: str
) -> None:
    name = "comport-nonoverlapping-stereo" if "cameras" in override else "ibvs-perspective"
    with pytest.raises(ScenarioError) as info:
        load_scenario(name, [override])
    message = str(info.value)
    assert f", --set: {key}: " in message and needle in message, message
    assert "input tag" not in message.lower()


# ------------------------------------------------- 2. one plane tolerance, advice that fits

TILTED = [[-0.6, -1.2, 0.35], [0.6, -1.2, 0.35], [0.6, -0.8, 1.05], [-0.6, -0.8, 1.05], [0.15, -1.05, 0.61]]
"""The wall of pbvs-hyperbolic-homography tilted 30° about x, typed to two decimals."""


def _twisted(h: float) -> list[list[float]]:
    """A 1.2 m × 0.8 m rectangle on the wall y = −1 with its corners alternately ``h`` in front
    of and behind it: its least-squares plane is the wall (the offsets are orthogonal to x and
    z), so every corner is exactly ``h`` off it, and its extent is 1.2 m (along x)."""
    return [[-0.6, -1.0 + h, 0.3], [0.6, -1.0 - h, 0.3], [0.6, -1.0 + h, 1.1], [-0.6, -1.0 - h, 1.1]]


BASES = {
    "pbvs": "pbvs-hyperbolic-homography",
    "2.5d": "malis-2.5d-hyperbolic",
    "homography": "benhimane-hyperbolic",
}
"""Built-ins of the three plane-based schemes on one wall (y = −1), the desired camera at the origin."""


def _load(
    points: list[list[float]], scheme: str = "pbvs", extra: tuple[str, ...] = ()
) -> tuple[Any, list[str]]:
    """The scheme's built-in with these target points (and ``extra`` overrides), and its notes."""
    notes: list[str] = []
    overrides = [f"target.points={points}", *extra]
    if scheme == "2.5d":
        overrides.append('homography.control_point="mean"')  # the built-in's point 4 may not exist
    sc = load_scenario(BASES[scheme], overrides, notify=notes.append)
    return sc, notes


def test_flatness_is_the_largest_distance_from_the_plane_and_the_length_along_the_longest_axis() -> None:
    from omniservo.scenarios.planarity import flatness

    deviation, extent = flatness(np.array(_twisted(0.05)))
    assert deviation == pytest.approx(0.05, rel=1e-12) and extent == pytest.approx(1.2, rel=1e-12)


@pytest.mark.parametrize("scheme", ["pbvs", "2.5d", "homography"])
def test_a_tilted_plane_typed_to_two_decimals_is_accepted_with_a_note(scheme: str) -> None:
    sc, notes = _load(TILTED, scheme)
    assert sc.scheme == scheme
    assert len(notes) == 1, notes
    assert notes[0].startswith(f"{BASES[scheme]} (built-in): homography.plane: the target points are up to ")
    assert (
        "within the 1% taken as measurement precision" in notes[0] and f"{scheme} fits one plane" in notes[0]
    )


def test_a_target_on_one_plane_to_round_off_gets_no_note() -> None:
    for name in ("pbvs-hyperbolic-homography", "benhimane-hyperbolic", "malis-2.5d-hyperbolic"):
        notes: list[str] = []
        load_scenario(name, notify=notes.append)
        assert notes == [], (name, notes)


@pytest.mark.parametrize("scheme", ["pbvs", "2.5d", "homography"])
def test_one_tolerance_for_every_plane_based_scheme(scheme: str) -> None:
    _, notes = _load(_twisted(0.011), scheme)  # 0.92% of the extent: a note
    assert len(notes) == 1 and "0.011 m off one plane (0.92% of the target's 1.2 m extent" in notes[0], notes
    with pytest.raises(ScenarioError) as info:
        _load(_twisted(0.013), scheme)  # 1.08%: refused
    message = str(info.value)
    assert message.startswith(f"{BASES[scheme]} (built-in): homography.plane: the target points are up to ")
    assert (
        f"0.013 m off one plane (1.1% of the target's 1.2 m extent, more than the 1% a planar {scheme}"
        in message
    )


def test_the_homography_refuses_a_point_well_off_the_plane_with_advice_that_fits() -> None:
    five = [[-0.6, -1.0, 0.3], [0.6, -1.0, 0.3], [0.6, -1.0, 1.1], [-0.6, -1.0, 1.1], [0.15, -0.7, 0.6]]
    with pytest.raises(ScenarioError) as info:
        _load(five, "homography")
    message = str(info.value)
    assert "more than the 1% a planar homography accepts" in message
    assert (
        "move the points onto one plane (plane = 'virtual' needs at least 8 points; the target has 5)"
        in message
    )
    assert "set plane = 'virtual'" not in message  # the advice that cannot work is not given


def test_the_advice_for_eight_points_is_a_virtual_plane_that_loads() -> None:
    eight = [
        [-0.6, -1.0, 0.3], [0.6, -1.0, 0.3], [0.6, -1.0, 1.1], [-0.6, -1.0, 1.1],
        [0.15, -0.7, 0.6], [0.3, -1.0, 0.4], [-0.3, -1.0, 0.5], [0.0, -1.0, 0.9],
    ]  # fmt: skip
    with pytest.raises(ScenarioError) as info:
        _load(eight, "homography")
    message = str(info.value)
    assert "set plane = 'virtual' and virtual_points = [" in message
    triple = message.split("virtual_points = ")[1]
    sc, _ = _load(eight, "homography", ('homography.plane="virtual"', f"homography.virtual_points={triple}"))
    assert sc.homography.plane == "virtual"


def test_the_advice_for_pbvs_with_six_points_is_pnp_and_it_loads() -> None:
    six = [
        [-0.6, -1.0, 0.3],
        [0.6, -1.0, 0.3],
        [0.6, -1.0, 1.1],
        [-0.6, -1.0, 1.1],
        [0.15, -0.7, 0.6],
        [0.3, -1.0, 0.4],
    ]
    with pytest.raises(ScenarioError) as info:
        _load(six)
    message = str(info.value)
    assert message.endswith("set [pbvs] pose = 'pnp' (a pose from the known 3D points)")
    assert "virtual" not in message  # 6 points: too few for a virtual plane
    sc, _ = _load(six, "pbvs", ('pbvs.pose="pnp"',))
    assert sc.pbvs.pose == "pnp"


def test_the_note_is_a_warning_without_notify_and_a_line_on_the_command_line(tmp_path: Path) -> None:
    with pytest.warns(UserWarning, match="homography.plane: the target points are up to"):
        load_scenario("pbvs-hyperbolic-homography", [f"target.points={TILTED}"])
    r = runner.invoke(app, ["show", "pbvs-hyperbolic-homography", "--set", f"target.points={TILTED}"])
    assert r.exit_code == 0
    assert len(r.stderr.strip().splitlines()) == 1 and "fits one plane to them" in r.stderr
