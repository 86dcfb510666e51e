"""The findings of Tahri et al. Sec. 4.0.1, measured on the built-in scenarios."""

import numpy as np
import pytest

from omniservo import load_scenario, simulate


def _first_v(name: str, feature: str) -> float:
    r = simulate(
        load_scenario(
            name,
            [
                f'invariants.translation_feature="{feature}"',
                "simulation.noise_px=0",
                "simulation.iterations=1",
            ],
        )
    )
    return float(np.linalg.norm(r.twists[0, 0, :3]))


def _velocity_noise(name: str, feature: str) -> float:
    r = simulate(load_scenario(name, [f'invariants.translation_feature="{feature}"']))
    k = int(r.iterations[0])
    return float(r.twists[0, k - 100 : k, :3].std(axis=0).mean())


@pytest.mark.parametrize(
    ("feature", "asymmetric"),
    [("cos_alpha", True), ("d", True), ("inv_d", False), ("weighted_inv_d", False), ("area", False)],
)
def test_first_velocity_symmetry(feature: str, asymmetric: bool) -> None:
    """Noise off: 1→2 and 2→1 start with very different speeds for cos α and d, nearly the
    same for 1/d, s_w and s_Δ."""
    ratio = _first_v("tahri-translation-21", feature) / _first_v("tahri-translation-12", feature)
    if asymmetric:
        assert ratio > 4.0
    else:
        assert 0.8 < ratio < 1.25


@pytest.mark.parametrize("name", ["tahri-translation-12", "tahri-translation-21"])
def test_weighted_feature_is_quieter_under_noise(name: str) -> None:
    assert _velocity_noise(name, "weighted_inv_d") < 0.8 * _velocity_noise(name, "inv_d")


def test_pure_rotation_invariants_versus_points() -> None:
    clean = ["simulation.noise_px=0"]
    inv = simulate(load_scenario("tahri-rotation", clean))
    pts = simulate(load_scenario("tahri-rotation-points", clean))
    v_inv = np.linalg.norm(inv.twists[0, :, :3], axis=1).max()
    v_pts = np.linalg.norm(pts.twists[0, :, :3], axis=1).max()
    assert v_inv < 1e-10 < 0.05 < v_pts
    assert inv.final_rotation_error_deg[0] < 1e-3 and inv.final_translation_error_m[0] < 1e-9


FLOORS = {  # (m, deg) under 1 px noise: the perspective ones, then the coarser fisheye
    "tahri-translation-12": (1e-2, 0.2),
    "tahri-translation-21": (1e-2, 0.2),
    "tahri-rotation": (1e-2, 0.2),
    "tahri-rotation-points": (1e-2, 0.2),
    "tahri-fisheye-translation-12": (3e-2, 0.5),
    "tahri-fisheye-translation-21": (3e-2, 0.5),
    "tahri-fisheye-rotation": (3e-2, 0.5),
    "tahri-fisheye-general": (3e-2, 0.5),
}


@pytest.mark.parametrize("name", sorted(FLOORS))
def test_noisy_builtins_reach_their_floor_and_converge_without_noise(name: str) -> None:
    r = simulate(name)
    assert r.stop_reason[0] == "max_iterations"  # stop_error = 0: every iteration runs
    meters, degrees = FLOORS[name]
    assert r.final_translation_error_m[0] < meters and r.final_rotation_error_deg[0] < degrees
    clean = simulate(load_scenario(name, ["simulation.noise_px=0"]))
    assert clean.final_translation_error_m[0] < 1e-9 and clean.final_rotation_error_deg[0] < 1e-6
