"""The invariants scheme (Tahri et al. 2013) in closed loop: every translation feature,
both rotation vectors, a fisheye, translation-only control, and the decoupling findings."""

from pathlib import Path

import numpy as np
import pytest

from omniservo import load_scenario, simulate

SCENARIO = """
name = "invariants-test"
scheme = "invariants"
[camera]
model = "perspective"
fx = 800.0
fy = 800.0
cx = 400.0
cy = 400.0
width = 800
height = 800
[target]
points = [[-0.2, -0.15, 0.0], [0.25, -0.2, 0.05], [0.2, 0.2, -0.05], [-0.15, 0.25, 0.0],
          [0.05, 0.0, 0.1], [-0.05, 0.1, -0.08]]
[desired]
t = [0.0, 0.0, -0.8]
[initial]
t = [0.08, -0.05, -0.25]
thetau_deg = [5.0, -4.0, 25.0]
frame = "desired"
[control]
gain = 0.5
[simulation]
iterations = 1500
stop_error = 1e-7
"""


@pytest.fixture
def path(tmp_path: Path) -> Path:
    p = tmp_path / "inv.toml"
    p.write_text(SCENARIO, encoding="utf-8")
    return p


@pytest.mark.parametrize("feature", ["cos_alpha", "d", "inv_d", "weighted_inv_d", "area"])
def test_every_translation_feature_converges(path: Path, feature: str) -> None:
    r = simulate(load_scenario(path, [f'invariants.translation_feature="{feature}"']))
    assert r.converged[0], r.messages[0]
    assert r.final_translation_error_m[0] < 1e-6 and r.final_rotation_error_deg[0] < 1e-4


def test_two_point_rotation_vector_converges(path: Path) -> None:
    r = simulate(load_scenario(path, ['invariants.rotation="two_points"']))
    assert r.converged[0], r.messages[0]


def test_fisheye_converges(path: Path) -> None:
    r = simulate(
        load_scenario(path, ['camera.model="unified"', "camera.xi=1.5", "camera.fx=650.0", "camera.fy=650.0"])
    )
    assert r.converged[0], r.messages[0]
    assert r.final_translation_error_m[0] < 1e-6


def test_rotation_vector_decays_at_the_gain(path: Path) -> None:
    """ω = ζ_nv v − λθu makes d(θu)/dt = −λθu: θu shrinks by exp(−λ dt) per period."""
    r = simulate(load_scenario(path, ["simulation.iterations=200", "simulation.stop_error=0"]))
    thetau = r.errors[0, :, -3:]
    ratio = np.linalg.norm(thetau[1:], axis=1) / np.linalg.norm(thetau[:-1], axis=1)
    np.testing.assert_allclose(ratio[5:], np.exp(-0.5 * 0.04), rtol=2e-3)


def test_translation_only_leaves_the_rotation(path: Path) -> None:
    """With dof = [1, 1, 1, 0, 0, 0] the invariants still bring the camera to the desired
    position, whatever its orientation: they do not see rotations."""
    r = simulate(
        load_scenario(
            path,
            ["control.dof=[1, 1, 1, 0, 0, 0]", "simulation.stop_error=1e-9", "simulation.iterations=3000"],
        )
    )
    assert np.all(r.twists[0, : r.iterations[0], 3:] == 0.0)
    start = np.linalg.norm(r.poses[0, 0, 3:])
    assert np.linalg.norm(r.final_pose[0, 3:]) == pytest.approx(start, rel=1e-9)
    assert np.linalg.norm(r.final_pose[0, :3] - r.desired_pose[:3]) < 1e-5


def test_pure_rotation_gives_no_translational_velocity(path: Path) -> None:
    """The paper's finding (Figs. 7–8): from a pure rotation the invariants command no
    translation, whereas image-point IBVS does."""
    pure = ["initial.t=[0.0, 0.0, 0.0]", "initial.thetau_deg=[2.0, -2.0, 40.0]", "simulation.iterations=1"]
    inv = simulate(load_scenario(path, pure))
    assert np.linalg.norm(inv.twists[0, 0, :3]) < 1e-12
    pts = simulate(load_scenario(path, [*pure, 'scheme="ibvs-points"']))
    assert np.linalg.norm(pts.twists[0, 0, :3]) > 1e-2


def test_coincident_points_are_degenerate(path: Path) -> None:
    pts = "[[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.1, 0.0, 0.0]]"
    r = simulate(load_scenario(path, [f"target.points={pts}"]))
    assert r.stop_reason[0] == "degenerate"
    assert r.iterations[0] == 0


def test_points_on_one_great_circle_are_degenerate() -> None:
    """Rays in one plane through the centre (the camera in the target's plane): the
    invariants cannot sense the translation across that plane — a degenerate stop."""
    pts = "[[-0.3, 0.0, 1.0], [-0.1, 0.0, 1.2], [0.1, 0.0, 0.9], [0.3, 0.0, 1.1], [0.0, 0.0, 1.5]]"
    r = simulate(
        load_scenario(
            "tahri-rotation",
            [
                f"target.points={pts}",
                "desired.t=[0.0, 0.0, 0.0]",
                "initial.thetau_deg=[0.0, 0.0, 5.0]",
                "simulation.noise_px=0",
            ],
        )
    )
    assert r.stop_reason[0] == "degenerate" and r.iterations[0] == 0
    assert "rank-deficient" in r.messages[0]
    assert np.isfinite(r.final_pose).all()
