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
@pytest.mark.parametrize("camera", ["tahri-", "tahri-fisheye-"])
def test_first_velocity_symmetry(feature: str, asymmetric: bool, camera: str) -> None:
    """Noise off: 1→2 and 2→1 start with very different speeds for cos α and d, nearly the
    same for 1/d, s_w and s_Δ — with the perspective camera (Fig. 6) and with the fisheye and
    Sec. 4.0.2's translation (Fig. 11: cos α 4.3×, d 2.7×)."""
    ratio = _first_v(camera + "translation-21", feature) / _first_v(camera + "translation-12", feature)
    if asymmetric:
        assert ratio > (4.0 if camera == "tahri-" else 2.5)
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


FISHEYE_STREAMS = {  # over noise streams 0–7: (mean, sd, max) of the final error, mm and deg
    "tahri-fisheye-translation-12": ((15.4, 10.5, 36.9), None),
    "tahri-fisheye-translation-21": ((4.9, 3.5, 11.3), None),
    "tahri-fisheye-rotation": ((4.9, 3.5, 11.3), (0.26, 0.16, 0.55)),
    "tahri-fisheye-general": ((4.9, 3.5, 11.3), (0.26, 0.16, 0.55)),
}


@pytest.mark.parametrize("name", sorted(FISHEYE_STREAMS))
def test_fisheye_noise_floors_over_eight_streams(name: str) -> None:
    """The figures docs/papers/tahri.md states for the fisheye built-ins under 1 px noise:
    mean, sample sd and max over noise streams 0–7, to the digits printed there."""
    from omniservo.geometry import matrix_to_pose
    from omniservo.scenarios.build import initial_matrix

    sc = load_scenario(name)
    start = np.repeat(matrix_to_pose(initial_matrix(sc))[None], 8, axis=0)
    r = simulate(sc, start, trial_ids=np.arange(8), record="final")
    (t_stats, r_stats) = FISHEYE_STREAMS[name]
    for values, stats, digits in (
        (r.final_translation_error_m * 1e3, t_stats, 1),
        (r.final_rotation_error_deg, r_stats, 2),
    ):
        if stats is None:  # the rotation is not controlled: it stays at the start's (zero)
            assert values.max() < 1e-9
            continue
        got = (values.mean(), values.std(ddof=1), values.max())
        np.testing.assert_allclose(got, stats, rtol=0, atol=0.51 * 10.0**-digits)


def _noise_over_seeds(name: str, feature: str, seeds: int = 8) -> tuple[float, float]:
    """Over ``seeds`` noise streams from the built-in's start: the mean RMS std of the
    translational velocity components, and the mean ratio of the largest to the smallest std
    of the translation error's entries, both over the last 100 of 300 iterations
    (``benchmarks/fidelity_tahri.py`` measures the same with 20 seeds)."""
    from omniservo.geometry import matrix_to_pose
    from omniservo.scenarios.build import initial_matrix

    sc = load_scenario(name, [f'invariants.translation_feature="{feature}"'])
    start = np.repeat(matrix_to_pose(initial_matrix(sc))[None], seeds, axis=0)
    r = simulate(sc, start, record_errors=True, trial_ids=np.arange(seeds))
    assert r.errors is not None
    v = r.twists[:, -100:, :3]
    e_std = r.errors[:, -100:, :-3].std(axis=1)  # θu is last and not controlled here
    return float(np.sqrt((v.std(axis=1) ** 2).mean(axis=1)).mean()), float(
        (e_std.max(axis=1) / e_std.min(axis=1)).mean()
    )


@pytest.mark.parametrize("name", ["tahri-translation-12", "tahri-translation-21"])
def test_s_w_is_quieter_than_inv_d_and_area_but_not_than_cos_alpha_and_d(name: str) -> None:
    """ "s_w is by far the least sensitive to noise" holds against 1/d (×1.5) and s_Δ (×2–2.3)
    but fails against cos α and d, whose velocities are as quiet as s_w's (within 2 %)."""
    noise = {f: _noise_over_seeds(name, f)[0] for f in ("cos_alpha", "d", "inv_d", "weighted_inv_d", "area")}
    s_w = noise["weighted_inv_d"]
    assert s_w < 0.75 * noise["inv_d"] and s_w < 0.6 * noise["area"]
    for f in ("cos_alpha", "d"):
        assert abs(noise[f] / s_w - 1.0) < 0.05, (f, noise[f] / s_w)


@pytest.mark.parametrize("name", ["tahri-translation-12", "tahri-fisheye-translation-21"])
def test_fig6_error_noise_is_non_uniform_for_inv_d_and_area(name: str) -> None:
    """Fig. 6 (and Fig. 11 for the fisheye): the entries of the 1/d and s_Δ errors carry noise
    of very different sizes (largest/smallest std ≥ 5), those of d and s_w nearly the same
    (≈ 1.25, the spread of 10 std estimates from 100 samples each)."""
    features = ["inv_d", "weighted_inv_d", "d"] + (["area"] if "fisheye" not in name else [])
    spread = {f: _noise_over_seeds(name, f)[1] for f in features}
    assert spread["inv_d"] > 5.0
    if "area" in spread:
        assert spread["area"] > 5.0
    assert spread["weighted_inv_d"] < 1.5 and spread["d"] < 1.5
