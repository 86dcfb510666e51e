"""Comport et al. 2011: Plücker-ray servoing of rigs and generalised cameras, end to end."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from omniservo.cameras.rig import CameraRig
from omniservo.cameras.unified import UnifiedCamera
from omniservo.control import ConstantGain, PseudoInverseLaw
from omniservo.errors import ScenarioError
from omniservo.features.points import SpherePoints
from omniservo.geometry import inverse, pose_to_matrix, twist_transform
from omniservo.runner import simulate
from omniservo.scenarios.loader import load_scenario
from omniservo.schemes import FeatureScheme, PluckerScheme
from omniservo.sim.simulator import SimSettings, run

PARA = UnifiedCamera(300.0, 300.0, 320.0, 320.0, xi=1.0, width=640, height=640)
TARGET = np.array(
    [[-0.3, -0.2, 1.2], [0.3, -0.25, 1.0], [0.25, 0.3, 1.4], [-0.2, 0.25, 0.9], [0.0, 0.05, 1.6]]
)
LAW = PseudoInverseLaw(ConstantGain(0.5))


@pytest.mark.parametrize("mount", [[0.0] * 6, [0.0, 0.0, 0.0, 0.4, -0.3, 1.0]])
def test_one_camera_at_the_rig_origin_is_sphere_point_ibvs(mount: list[float]) -> None:
    """Same twist to round-off: the moments vanish, the directions are the camera's rays
    rotated into the rig frame, and the twist is carried by rVc."""
    rig = CameraRig.from_poses([PARA], [mount])
    rMc = rig.rMc[0]
    wMrd = pose_to_matrix([0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    wMr0 = pose_to_matrix([0.1, -0.05, 0.08, 0.1, -0.15, 0.3])[None]
    settings = SimSettings(dt=0.1, iterations=60, stop_error=0.0)
    rays = run(rig, PluckerScheme(LAW), TARGET, wMrd, wMr0, settings)
    sphere = run(
        PARA, FeatureScheme("ibvs-sphere", SpherePoints(), LAW), TARGET, wMrd @ rMc, wMr0 @ rMc, settings
    )
    rVc = twist_transform(rMc)
    carried = sphere.twists[0] @ rVc.T
    np.testing.assert_allclose(rays.twists[0], carried, atol=1e-12)
    np.testing.assert_allclose(rays.error_norm[0], sphere.error_norm[0], rtol=1e-10)


def _exponential(e: np.ndarray, step: float, rtol: float) -> None:
    """‖e‖ decreases monotonically, by the factor ``1 − λ dt`` per period past the start (the
    twist is held over a period, so ``e(k+1) = e(k) − λ dt e(k)`` to first order)."""
    assert np.all(np.diff(e) < 0)
    ratio = e[1:] / e[:-1]
    late = ratio[len(ratio) // 3 :]
    np.testing.assert_allclose(late, 1.0 - step, rtol=rtol)


def test_nonoverlapping_stereo_converges_exponentially() -> None:
    r = simulate("comport-nonoverlapping-stereo")
    assert r.stop_reason[0] == "converged"
    assert r.final_translation_error_m[0] < 1e-4 and r.final_rotation_error_deg[0] < 1e-2
    n = int(r.iterations[0])
    _exponential(r.error_norm[0, :n], 0.5 * 0.1, rtol=1e-5)


@pytest.mark.parametrize("scheme", ["ibvs-points", "ibvs-sphere"])
@pytest.mark.parametrize("name", ["comport-nonoverlapping-stereo", "comport-three-camera-rig"])
def test_classical_baseline_runs_on_the_rig_scenarios(name: str, scheme: str) -> None:
    r = simulate(load_scenario(name, [f'scheme="{scheme}"']))
    assert r.stop_reason[0] == "converged"
    assert r.final_translation_error_m[0] < 1e-4 and r.final_rotation_error_deg[0] < 1e-2


@pytest.mark.parametrize("parametrisation", ["known-centre", "generalised"])
def test_three_camera_rig_converges(parametrisation: str) -> None:
    r = simulate(load_scenario("comport-three-camera-rig", [f'plucker.parametrisation="{parametrisation}"']))
    assert r.stop_reason[0] == "converged"
    assert r.final_translation_error_m[0] < 1e-4 and r.final_rotation_error_deg[0] < 1e-2


def _floor(r: object, last: int = 100) -> tuple[float, float]:
    """Median translation (m) and rotation (deg) error to the desired pose over the last iterations."""
    from omniservo.geometry import compose, rotation_angle

    poses = pose_to_matrix(r.poses[0, -last:])  # type: ignore[attr-defined]
    cdM = compose(inverse(pose_to_matrix(r.desired_pose))[None], poses)  # type: ignore[attr-defined]
    return (
        float(np.median(np.linalg.norm(cdM[:, :3, 3], axis=1))),
        float(np.median(np.degrees(rotation_angle(cdM[:, :3, :3])))),
    )


def test_generalised_sphere_settles_at_its_noise_floor() -> None:
    """Fig. 4a: σ = 0.05 on q̂; the floor stated in the README (median of the last 100
    iterations: 2.4 mm, 0.024°)."""
    r = simulate("comport-generalised-sphere")
    assert r.stop_reason[0] == "max_iterations"
    t, deg = _floor(r)
    assert t < 3e-3 and deg < 0.03
    e = r.error_norm[0]
    assert e[-1] < 0.1 * e[0]


def test_moments_reduce_the_floor_under_direction_noise() -> None:
    """Sec. III-B.4: with more noise on q̂ than on q′, stacking the moments helps."""
    both = _floor(simulate("comport-generalised-sphere"))
    direction = _floor(
        simulate(load_scenario("comport-generalised-sphere", ['plucker.components="direction"']))
    )
    assert both[0] < 0.85 * direction[0] and both[1] < 0.85 * direction[1]


def test_generalised_sphere_moment_noise_variant() -> None:
    """Fig. 4b: the same noise on q′ instead (0.8 mm, 0.013°)."""
    r = simulate("comport-generalised-sphere-moment-noise")
    t, deg = _floor(r)
    assert t < 1.2e-3 and deg < 0.02


def test_generalised_sphere_without_noise_converges_exactly() -> None:
    r = simulate(load_scenario("comport-generalised-sphere", ["simulation.noise_direction=0.0"]))
    assert r.final_translation_error_m[0] < 1e-9 and r.final_rotation_error_deg[0] < 1e-8


def test_points_on_the_stereo_baseline_are_degenerate() -> None:
    pts = "[[0.0, 0.0, 1.3], [0.0, 0.0, 2.0], [0.0, 0.0, -1.3], [0.0, 0.0, -2.0]]"
    r = simulate(load_scenario("comport-nonoverlapping-stereo", [f"target.points={pts}"]))
    assert r.stop_reason[0] == "degenerate" and r.iterations[0] == 0
    assert "rank < 6" in r.messages[0] and "baseline" in r.messages[0]
    assert np.isfinite(r.final_pose).all()


def test_three_rays_suffice_for_six_dof() -> None:
    """Each line constrains 2 DOF (Comport eq. 28's rank-2 remark): three rays in general
    position, two in one camera and one in the other, control the rig."""
    pts = "[[-0.15, 0.1, 1.3], [0.2, -0.12, 1.25], [0.18, 0.14, -1.3]]"
    r = simulate(load_scenario("comport-nonoverlapping-stereo", [f"target.points={pts}"]))
    assert r.stop_reason[0] == "converged" and r.final_translation_error_m[0] < 1e-6


def test_a_ray_leaving_its_camera_stops_features_lost_and_names_it() -> None:
    sc = load_scenario("comport-nonoverlapping-stereo", ["initial.t=[0.15, -0.12, 0.9]"])
    # a scenario file's own start that misses a ray is bad input (issue 14, item 5); a batch
    # start is judged by the loop, which names the lost ray
    with pytest.raises(ScenarioError, match=r"initial pose: rays of point 0 in camera 0 are not visible"):
        simulate(sc)
    from omniservo.geometry import matrix_to_pose
    from omniservo.scenarios.build import initial_matrix

    r = simulate(sc, matrix_to_pose(initial_matrix(sc))[None])
    assert r.stop_reason[0] == "features_lost"
    assert "in camera" in r.messages[0] and "left the camera's view" in r.messages[0]


def test_a_point_no_rig_camera_sees_is_rejected() -> None:
    pts = "[[-0.15, 0.1, 1.3], [0.2, -0.12, 1.25], [0.18, 0.14, -1.3], [3.0, 0.0, 0.0]]"
    with pytest.raises(ScenarioError, match=r"target points \[3\] are seen by no camera"):
        simulate(load_scenario("comport-nonoverlapping-stereo", [f"target.points={pts}"]))


@pytest.mark.parametrize(
    ("override", "expected"),
    [
        ("camera.cameras[1].fx=-300.0", "camera.cameras[1].fx"),
        ("camera.cameras[0].xi=0.5", "camera.cameras[0].xi: unknown key"),
        ("camera.cameras[1].thetau_deg=[0.0, 1.0]", "camera.cameras[1].thetau_deg"),
        ('scheme="homography"', "needs a central camera"),
        ("simulation.noise_direction=-1.0", "simulation.noise_direction"),
        ('plucker.bias="estimated"', "parametrisation = 'generalised'"),
    ],
)
def test_bad_rig_cameras_are_rejected_naming_index_and_key(override: str, expected: str) -> None:
    with pytest.raises(ScenarioError, match=expected.replace("[", r"\[").replace("]", r"\]")):
        load_scenario("comport-nonoverlapping-stereo", [override])


def test_rig_camera_failing_a_cross_key_check_is_named(tmp_path: Path) -> None:
    """A check across keys of one rig camera (a hyperbolic mirror needs its d)."""
    builtin = Path(__file__).parents[2] / "src/omniservo/scenarios/builtin/comport-nonoverlapping-stereo.toml"
    pinhole = "\n".join(
        ['model = "perspective"', "fx = 600.0", "fy = 600.0", "cx = 320.0", "cy = 240.0", "width = 640"]
        + ["height = 480", "t = [0.0, 0.0, -0.1]"]
    )
    mirror = "\n".join(['model = "mirror"', 'mirror = "hyperbolic"', "p = 0.02", "f = 300.0", "cx = 320.0"])
    text = builtin.read_text()
    assert pinhole in text
    path = tmp_path / "rig.toml"
    path.write_text(text.replace(pinhole, mirror + "\ncy = 240.0\nt = [0.0, 0.0, -0.1]"))
    with pytest.raises(ScenarioError, match=r"camera\.cameras\[1\].*d is required"):
        load_scenario(str(path))


def test_rig_run_writes_its_figures(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from omniservo.cli import app

    res = CliRunner().invoke(app, ["run", "comport-nonoverlapping-stereo", "--out", str(tmp_path), "-q"])
    assert res.exit_code == 0, res.output
    for name in ("image.png", "error.png", "ray_error.png", "twist.png", "path3d.png", "trajectory.csv"):
        assert (tmp_path / name).stat().st_size > 0


def test_estimated_bias_restores_the_imposed_exponential_decrease() -> None:
    """Generalised parametrisation: the lines' nearest points P⊥ drift as the rig turns, the
    bias B of eq. 29. Without it ‖e‖ does not decrease at the imposed rate; with the estimate
    Ṗ⊥ ≈ −λ(P⊥ − P⊥*) it does, by 1 − λ dt per period."""
    late = {}
    for bias in ("none", "estimated"):
        sets = ['plucker.parametrisation="generalised"', f'plucker.bias="{bias}"']
        r = simulate(load_scenario("comport-nonoverlapping-stereo", sets))
        assert r.stop_reason[0] == "converged"
        e = r.error_norm[0, : int(r.iterations[0])]
        late[bias] = np.abs(e[-50:] / e[-51:-1] - (1 - 0.5 * 0.1)).max()
    assert late["estimated"] < 1e-6 < 1e-3 < late["none"]


@pytest.mark.parametrize(
    ("name", "overrides", "expected"),
    [
        (
            "comport-nonoverlapping-stereo",
            ['scheme="ibvs-points"', "simulation.noise_direction=0.05"],
            "noise_px",
        ),
        ("comport-generalised-sphere", ["simulation.noise_px=1.0"], "no pixels"),
        ("comport-nonoverlapping-stereo", ["simulation.swapped_matches=[[0, 1]]"], "single camera"),
    ],
)
def test_noise_and_outliers_that_would_be_ignored_are_rejected(
    name: str, overrides: list[str], expected: str
) -> None:
    with pytest.raises(ScenarioError, match=expected):
        load_scenario(name, overrides)


def test_half_turn_start_converges_with_its_own_settings() -> None:
    """Fig. 4's caption, 180° about x: the built-in reaches the 93° start's noise floor, and
    without noise converges within its 300 iterations."""
    t, deg = _floor(simulate("comport-generalised-sphere-180"))
    assert t < 3e-3 and deg < 0.03
    r = simulate(load_scenario("comport-generalised-sphere-180", ["simulation.noise_direction=0.0"]))
    assert r.stop_reason[0] == "max_iterations" and "degenerate" not in r.messages[0]
    assert r.final_translation_error_m[0] < 1e-8 and r.final_rotation_error_deg[0] < 1e-6


def test_without_the_range_floor_a_ray_near_its_p_perp_holds_the_half_turn() -> None:
    """The failure the floor removes: one ray's point drifts onto its line's P⊥ (range 1e-6 m
    at iteration 300), its rows outweigh the 1999 others by 10⁶ and ‖e‖ stays near 47."""
    sets = ["simulation.noise_direction=0.0", "plucker.range_floor=0.0"]
    r = simulate(load_scenario("comport-generalised-sphere-180", sets))
    assert r.error_norm[0, -1] > 40.0 and r.final_translation_error_m[0] > 1.0


class _LastMatrix:
    """Wraps a Plücker scheme; keeps the matrix the law inverted at the latest iteration."""

    def __init__(self, inner: PluckerScheme) -> None:
        self.inner, self.name, self.L = inner, inner.name, np.empty((0, 6))

    def reference(self, obs: object) -> object:
        return self.inner.reference(obs)  # type: ignore[arg-type]

    def step(self, obs, ref):  # type: ignore[no-untyped-def]
        out = self.inner.step(obs, ref)
        self.L = np.asarray(out.task.jacobian)[0]
        return out


def _floorless_half_turn(iterations: int, equilibrate: bool) -> tuple[object, _LastMatrix]:
    """The noise-free 180° start without the range floor, with or without the equilibrated
    rank test (``PseudoInverseLaw.equilibrate``, not a scenario key)."""
    from dataclasses import replace

    from omniservo.scenarios.build import (
        build_camera,
        build_scheme,
        build_settings,
        desired_matrix,
        initial_matrix,
        target_points,
    )

    sets = [
        "simulation.noise_direction=0.0",
        "plucker.range_floor=0.0",
        f"simulation.iterations={iterations}",
    ]
    sc = load_scenario("comport-generalised-sphere-180", sets)
    camera = build_camera(sc.camera)
    scheme = build_scheme(sc, camera)
    assert isinstance(scheme, PluckerScheme)
    probe = _LastMatrix(replace(scheme, law=replace(scheme.law, equilibrate=equilibrate)))
    r = run(
        camera,
        probe,
        target_points(sc.target),
        desired_matrix(sc),
        initial_matrix(sc)[None],
        build_settings(sc),
    )
    return r, probe


def test_without_floor_or_equilibration_the_half_turn_is_read_as_singular_at_606() -> None:
    """docs/papers/comport.md, the code before both changes: ‖e‖ between 47.43 and 47.48 from
    iteration 200 on, then a false "rank < 6" at iteration 606, where the singular values are
    [5.19e7, 2.83e7, 115, 94.2, 50.6, 43.2] (σ_min/σ_max = 8.32e-7 under rcond = 1e-6) and
    the equilibrated matrix has σ_min/σ_max = 0.49."""
    from omniservo.linalg import equilibrated_rank

    r, probe = _floorless_half_turn(700, equilibrate=False)
    assert r.stop_reason[0] == "degenerate" and r.iterations[0] == 606  # type: ignore[attr-defined]
    assert "rank < 6" in r.messages[0]  # type: ignore[attr-defined]
    e = r.error_norm[0, 200:606]  # type: ignore[attr-defined]
    assert e.min() > 47.42 and e.max() < 47.49
    assert abs(r.final_translation_error_m[0] - 4.21) < 0.01  # type: ignore[attr-defined]
    s = np.linalg.svd(probe.L, compute_uv=False)
    np.testing.assert_allclose(s, [5.19e7, 2.83e7, 115.0, 94.2, 50.6, 43.2], rtol=2e-3)
    assert 8.31e-7 < s[-1] / s[0] < 8.33e-7 < 1e-6
    rank, ratio = equilibrated_rank(probe.L[None])
    assert rank[0] == 6 and abs(ratio[0] - 0.49) < 0.005


@pytest.mark.slow
def test_without_the_floor_the_equilibrated_half_turn_stops_at_a_point_on_its_p_perp() -> None:
    """docs/papers/comport.md, equilibrated rank only: no stop at 606; ‖e‖ stays at 47.4 until
    iteration 963, where a range from P⊥ falls under MIN_DEPTH (a point at its line's P⊥)."""
    r, _ = _floorless_half_turn(1500, equilibrate=True)
    assert r.stop_reason[0] == "degenerate" and r.iterations[0] == 963  # type: ignore[attr-defined]
    assert "reference point" in r.messages[0] and "rank < 6" not in r.messages[0]  # type: ignore[attr-defined]
    e = r.error_norm[0, 200:963]  # type: ignore[attr-defined]
    assert e.min() > 47.42 and e.max() < 47.49
    assert abs(r.final_translation_error_m[0] - 4.21) < 0.01  # type: ignore[attr-defined]


def _random_starts(n: int, seed: int) -> np.ndarray:
    """``n`` initial poses ``(n, 6)``: a rotation of angle uniform in [0, 180°] about a uniform
    axis, the position uniform in a ball of 1.6 m around the desired one (0, 0, 1)."""
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    angle = rng.uniform(0.0, np.pi, (n, 1))
    offset = rng.normal(size=(n, 3))
    offset *= 1.6 * rng.uniform(0.0, 1.0, (n, 1)) ** (1 / 3) / np.linalg.norm(offset, axis=1, keepdims=True)
    return np.concatenate([offset + [0.0, 0.0, 1.0], axis * angle], axis=1)


@pytest.mark.slow
def test_no_false_rank_diagnosis_over_random_starts() -> None:
    """500 noise-free starts within 180° of comport-generalised-sphere (batches of 50, the
    memory limit's): none stops as degenerate, and every one converges in 300 iterations."""
    sc = load_scenario("comport-generalised-sphere", ["simulation.noise_direction=0.0"])
    starts = _random_starts(500, 2011)
    for k in range(0, 500, 50):
        r = simulate(sc, starts[k : k + 50])
        assert (r.stop_reason == "max_iterations").all(), [m for m in r.messages if "degenerate" in m][:1]
        assert r.final_translation_error_m.max() < 1e-8 and r.final_rotation_error_deg.max() < 1e-6


class _StabilityProbe:
    """Wraps a Plücker scheme; at every iteration records min Re λ(L̂⁺ L), with ``L̂`` the
    matrix the law inverts and ``L`` the true one (known centres, true ranges)."""

    def __init__(self, inner: PluckerScheme) -> None:
        self.inner, self.name, self.values = inner, inner.name, []  # type: ignore[var-annotated]

    def reference(self, obs: object) -> object:
        return self.inner.reference(obs)  # type: ignore[arg-type]

    def step(self, obs, ref):  # type: ignore[no-untyped-def]
        from omniservo.features.rays import model_ranges, ray_interaction

        geo = self.inner.feature.lines(obs)
        L_hat = ray_interaction(obs.directions, geo.anchors, model_ranges(geo.depth, self.inner.range_floor))
        P = obs.sensor_points()
        C = np.broadcast_to(obs.centres, P.shape)
        rho = np.linalg.norm(P - C, axis=-1)
        L = ray_interaction((P - C) / rho[..., None], C, rho)
        self.values.append(np.linalg.eigvals(np.linalg.pinv(L_hat[0]) @ L[0]).real.min())
        return self.inner.step(obs, ref)


@pytest.mark.parametrize(("floor", "holds"), [(0.1, True), (0.0, False)])
def test_stability_condition_along_the_half_turn(floor: float, holds: bool) -> None:
    """Eq. 31–32 as L̂⁺L > 0: with the range floor it holds at every iteration of the
    noise-free half turn (smallest eigenvalue ≈ 0.44); without it, it fails once a ray sits
    near its P⊥ — the iterations where that run stalls."""
    from omniservo.scenarios.build import (
        build_camera,
        build_scheme,
        build_settings,
        desired_matrix,
        initial_matrix,
        target_points,
    )

    sets = ["simulation.noise_direction=0.0", f"plucker.range_floor={floor}"]
    sc = load_scenario("comport-generalised-sphere-180", sets)
    camera = build_camera(sc.camera)
    scheme = build_scheme(sc, camera)
    assert isinstance(scheme, PluckerScheme)
    probe = _StabilityProbe(scheme)
    run(
        camera,
        probe,
        target_points(sc.target),
        desired_matrix(sc),
        initial_matrix(sc)[None],
        build_settings(sc),
    )
    values = np.array(probe.values)
    assert values.size == 300 and values[0] > 0.9
    if holds:
        assert values.min() > 0.3
    else:
        assert values.min() < 0.0 and (values < 0).mean() > 0.2
