"""Stated limits (issue 16, findings 5–8): bounds that keep the dynamics finite, resource limits
checked before allocation, readable error messages and the files the loader accepts."""

from __future__ import annotations

from pathlib import Path

import pytest

from omniservo.errors import ScenarioError
from omniservo.runner import simulate
from omniservo.scenarios import limits
from omniservo.scenarios.loader import load_scenario, read_raw


def _refused(overrides: list[str], name: str = "ibvs-perspective") -> str:
    with pytest.raises(ScenarioError) as exc:
        load_scenario(name, overrides)
    msg = str(exc.value)
    assert "\n" not in msg and len(msg) < 300, msg
    lines = exc.value.lines()  # what the command prints: one line per problem (three bad points: three)
    assert lines == list(exc.value.problems) and all(len(line) < 300 for line in lines), lines
    return msg


@pytest.mark.parametrize(
    ("override", "key"),
    [
        ("simulation.dt=1e300", "simulation.dt"),
        ("control.gain=1e300", "control.gain"),
        ("initial.t=[1e300, 0, 0]", "initial.t[0]"),
        ("initial.t=[1e308, 0, 0]", "initial.t[0]"),
        ("camera.p2=-1e308", "camera.p2"),
        ("desired.t=[0, 0, -1e9]", "desired.t[2]"),
        ("target.points=[[1e308, 0, 0], [0, -1e308, 0], [0, 0, 1e308]]", "target.points[0][0]"),
    ],
)
def test_non_finite_dynamics_are_refused_at_load(override: str, key: str) -> None:
    assert f": {key}: expected |value| ≤" in _refused([override])


def test_adaptive_gain_bounds() -> None:
    msg = _refused(["homography.lambda_v=1e300"], "benhimane-parabolic")
    assert "homography.lambda_v: expected |value| ≤ 1e+06" in msg


def test_xi_beyond_the_observable_range_is_refused() -> None:
    # ξ = 1e9 collapsed every normalised point to ≈ 0: "converged at iteration 0" far from the goal
    msg = _refused(["camera.model='unified'", "camera.xi=1e9"])
    assert "camera.xi" in msg and "principal point" in msg
    sc = load_scenario("ibvs-perspective", ["camera.model='unified'", "camera.xi=1e3"])
    assert simulate(sc).iterations[0] > 1  # the largest admitted ξ still observes the pose


def test_five_thousand_digit_integer_is_one_line_naming_the_key(tmp_path: Path) -> None:
    msg = _refused(["camera.fx=" + "1" * 5000])
    assert "camera.fx" in msg
    text = load_scenario_text().replace("fx = 800.0", "fx = " + "7" * 5000)
    path = tmp_path / "huge.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ScenarioError) as exc:
        load_scenario(path)
    assert str(exc.value).startswith(str(path)) and len(str(exc.value)) < 300


def test_a_utf8_bom_is_accepted(tmp_path: Path) -> None:
    path = tmp_path / "bom.toml"
    path.write_bytes(b"\xef\xbb\xbf" + load_scenario_text().encode("utf-8"))
    assert load_scenario(path).name == "ibvs-perspective"


def test_echoed_inputs_are_capped() -> None:
    msg = _refused(["name=" + "[" + ", ".join(["1"] * 100_000) + "]"])
    assert msg.count("1") < 100 and "…" in msg and "name" in msg


def test_point_counts_are_bounded_before_allocation() -> None:
    msg = _refused(["target={random = {count = 20000, outer_radius = 1.0}}"], "tahri-rotation")
    assert msg.endswith(
        "target.random.count: the invariants scheme (weighted_inv_d: pairs grow as N²) handles at most "
        f"{limits.max_points('invariants')} points (working memory budget 1 GiB per iteration); got 20000"
    )
    area = ["target={random = {count = 400, outer_radius = 1.0}}", "invariants.translation_feature='area'"]
    assert "triangles grow as N³" in _refused(area, "tahri-rotation")
    assert "less than or equal to 100000" in _refused(
        ["target={random = {count = 1000000, outer_radius = 1.0}}"]
    )


def test_batch_size_is_bounded_before_allocation() -> None:
    import numpy as np

    sc = load_scenario(
        "tahri-rotation", ["target={random = {count = 1000, outer_radius = 1.0, inner_radius = 0.5}}"]
    )
    with pytest.raises(ScenarioError, match=r"^initial: 2000 trials of 1000 points need"):
        simulate(sc, np.broadcast_to(np.zeros(6), (2000, 6)))
    with pytest.raises(ScenarioError, match="at most 1000000 trials"):
        simulate("ibvs-perspective", np.broadcast_to(np.zeros(6), (1_000_001, 6)))


@pytest.mark.parametrize("bad", [None, 42, 1.5, b"ibvs-perspective"])
def test_simulate_says_what_it_expects(bad: object) -> None:
    with pytest.raises(TypeError, match="expected a Scenario"):
        simulate(bad)  # type: ignore[arg-type]


@pytest.mark.parametrize("ids", [[1.7], [True], ["a"], [-1], [float("nan")]])
def test_trial_ids_must_be_integers(ids: list[object]) -> None:
    with pytest.raises(ScenarioError, match="trial_ids"):
        simulate("ibvs-perspective", trial_ids=ids)


def test_integral_float_trial_ids_still_work() -> None:
    assert simulate("ibvs-perspective", trial_ids=[3.0]).converged[0]


def test_initial_translation_is_bounded_without_warning() -> None:
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ScenarioError, match=r"^initial: translations must lie within"):
            simulate("ibvs-perspective", [[1e308, 0, 0, 0, 0, 0]])


def test_every_builtin_is_within_the_limits() -> None:
    from omniservo.scenarios.loader import builtin_names

    for name in builtin_names():
        load_scenario(name)


def load_scenario_text() -> str:
    raw, _ = read_raw("ibvs-perspective")
    assert raw["camera"]["fx"] == 800.0
    from importlib import resources

    return resources.files("omniservo.scenarios.builtin").joinpath("ibvs-perspective.toml").read_text("utf-8")


def test_rendered_samples_are_bounded_before_allocation() -> None:
    """A closed loop from images whose frames would need billions of rays is refused at load."""
    with pytest.raises(ScenarioError, match=r"imaging\.supersample: .*above the limit"):
        load_scenario(
            "ibvs-perspective-images", ["camera.width=20000", "camera.height=20000", "imaging.supersample=4"]
        )
    assert limits.MAX_RENDER_SAMPLES >= 640 * 480 * 8**2  # every built-in and the usual sizes pass
