"""The fused loops (:mod:`omniservo.sim.fused`) against the per-operation loop they replace:
the same stop, iterations, messages and outcome columns trial by trial, and the same pose,
twist, ‖e‖ and error components at every iteration, to 1e-12, over a few hundred trials per
configuration — perspective and catadioptric cameras, a distorted fisheye, image and sphere
points, every gain, interaction choice and depth policy, DOF selection, saturation, pixel noise
and swapped matches, and the systems only the per-operation SVD decides."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import omniservo
import omniservo.runner as runner
from omniservo.geometry import matrix_to_pose
from omniservo.scenarios.build import build_camera, build_scheme, initial_matrix
from omniservo.scenarios.loader import load_scenario
from omniservo.sim import fused as fused_pkg
from omniservo.sim.outcomes import OUTCOME_COLUMNS
from omniservo.sim.plant import FreeFlyer

# (scenario, overrides): each configuration of the point-IBVS fused loop
CASES = {
    "image-perspective-visp": ("tests/data/visp_ibvs4.toml", ["simulation.iterations=150"]),
    "image-perspective-noise": ("ibvs-perspective", ["simulation.noise_px=0.5", "simulation.iterations=150"]),
    "image-adaptive-mean-saturated": (
        "ibvs-perspective",
        [
            "control.gain={lambda0=2.0, lambda_inf=0.3, slope0=30.0}",
            'control.interaction="mean"',
            "control.max_linear=0.05",
            "control.max_angular=0.2",
            "simulation.iterations=150",
        ],
    ),
    "image-desired-swapped": (
        "ibvs-perspective",
        ['control.interaction="desired"', "simulation.swapped_matches=[[1, 2]]", "simulation.iterations=120"],
    ),
    "image-fisheye-distorted": (
        "tahri-rotation-points",
        ["camera.k1=-0.05", "camera.p1=0.001", "simulation.iterations=120"],
    ),
    "sphere-parabolic": ("ibvs-sphere-parabolic", ["simulation.noise_px=0.3", "simulation.iterations=150"]),
    "sphere-constant-depth-dof": (  # ill-conditioned near the end: the per-operation SVD decides
        "ibvs-sphere-parabolic",
        ["control.depth=1.5", "control.dof=[1,1,1,1,1,0]", "simulation.iterations=260"],
    ),
    "sphere-desired-depth-swapped": (
        "ibvs-sphere-parabolic",
        ['control.depth="desired"', "simulation.swapped_matches=[[0, 3]]", "simulation.iterations=120"],
    ),
    "homography-parabolic": ("benhimane-parabolic", ["simulation.iterations=150"]),
    "homography-hyperbolic-saturated": (
        "benhimane-hyperbolic",
        ["control.max_linear=0.1", "control.max_angular=0.3", "simulation.iterations=150"],
    ),
    "homography-noise-swapped": (  # noisy rays: the reference estimator decides every estimate
        "benhimane-parabolic",
        ["simulation.noise_px=0.5", "simulation.swapped_matches=[[0, 2]]", "simulation.iterations=60"],
    ),
    "plucker-stereo-noise": (
        "comport-nonoverlapping-stereo",
        ["simulation.noise_px=0.3", "simulation.iterations=120"],
    ),
    "plucker-three-cameras-line-noise": (
        "comport-three-camera-rig",
        [
            "simulation.noise_direction=0.002",
            "simulation.noise_moment=0.001",
            'control.interaction="mean"',
            "simulation.iterations=100",
        ],
    ),
    "plucker-directions-desired-depth": (
        "comport-nonoverlapping-stereo",
        ['plucker.components="direction"', 'control.depth="desired"', "simulation.iterations=100"],
    ),
}
PAUSING = {"sphere-constant-depth-dof", "homography-noise-swapped"}  # cases that take the Python solve
TRIALS = {"homography-noise-swapped": 100}


def _starts(sc: object, n: int, seed: int) -> np.ndarray:
    """``n`` initial poses around the scenario's own: most converge, some lose the target."""
    rng = np.random.default_rng(seed)
    base = matrix_to_pose(initial_matrix(sc))
    out = base + rng.normal(size=(n, 6)) * np.array([0.08, 0.08, 0.08, 0.2, 0.2, 0.2])
    out[0] = base
    return out


def _simulate(monkeypatch: pytest.MonkeyPatch, fused: bool, *args: object, **kw: object) -> object:
    settings = runner.build_settings
    monkeypatch.setattr(runner, "build_settings", lambda s: dataclasses.replace(settings(s), fused=fused))
    try:
        return omniservo.simulate(*args, **kw)
    finally:
        monkeypatch.setattr(runner, "build_settings", settings)


@pytest.mark.parametrize("case", sorted(CASES))
def test_fused_equals_per_operation_every_iteration(case: str, monkeypatch: pytest.MonkeyPatch) -> None:
    name, overrides = CASES[case]
    sc = load_scenario(name, overrides)
    camera = build_camera(sc.camera)
    scheme = build_scheme(sc, camera)
    ref, features = _ref(sc, camera, scheme)
    bound = fused_pkg.bind_fused(
        camera, scheme, FreeFlyer(), ref, _points(sc), None, runner.build_settings(sc), features
    )
    assert bound is not None
    initial = _starts(sc, TRIALS.get(case, 200), seed=len(case))
    ids = np.arange(initial.shape[0]) + 5
    calls = []
    solve = type(bound).solve
    monkeypatch.setattr(
        type(bound), "solve", lambda self, work, rows: (calls.append(rows.size), solve(self, work, rows))
    )
    a = _simulate(monkeypatch, True, sc, initial, trial_ids=ids, record_errors=True)
    b = _simulate(monkeypatch, False, sc, initial, trial_ids=ids, record_errors=True)
    assert (sum(calls) > 0) == (case in PAUSING)  # the pause-and-solve path ran where expected
    assert a.stop_reason.tolist() == b.stop_reason.tolist()
    np.testing.assert_array_equal(a.iterations, b.iterations)
    assert a.messages == b.messages
    ca, cb = a.outcomes.columns(), b.outcomes.columns()
    for key in (*OUTCOME_COLUMNS, "final_tx", "final_ty", "final_tz", "final_tux", "final_tuy", "final_tuz"):
        if ca[key].dtype.kind == "f":
            np.testing.assert_allclose(ca[key], cb[key], rtol=0, atol=1e-12, err_msg=key)
        else:
            np.testing.assert_array_equal(ca[key], cb[key], err_msg=key)
    for field in ("poses", "twists", "error_norm", "errors"):
        x, y = getattr(a, field), getattr(b, field)
        assert x.shape == y.shape, field
        np.testing.assert_array_equal(np.isnan(x), np.isnan(y), err_msg=field)
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-12, err_msg=field)
    # the outcome-only fused run keeps the same outcomes
    f = _simulate(monkeypatch, True, sc, initial, trial_ids=ids, record="final")
    assert f.stop_reason.tolist() == b.stop_reason.tolist()
    np.testing.assert_allclose(f.final_pose, b.final_pose, rtol=0, atol=1e-12)
    assert f.messages == b.messages


def test_the_stops_cover_every_reason(monkeypatch: pytest.MonkeyPatch) -> None:
    """The comparisons are only as good as the stops they meet: trials converge, run out of
    iterations and lose the target, with the same messages and at the same iterations."""
    seen: set[str] = set()
    for name, overrides in (
        ("ibvs-perspective", []),
        ("ibvs-sphere-parabolic", ["simulation.iterations=40"]),
    ):
        sc = load_scenario(name, overrides)
        initial = _starts(sc, 150, seed=3)
        a = _simulate(monkeypatch, True, sc, initial, record="final")
        b = _simulate(monkeypatch, False, sc, initial, record="final")
        assert a.stop_reason.tolist() == b.stop_reason.tolist() and a.messages == b.messages
        np.testing.assert_array_equal(a.iterations, b.iterations)
        np.testing.assert_allclose(a.final_pose, b.final_pose, rtol=0, atol=1e-12)
        seen |= set(a.stop_reason.tolist())
    assert {"converged", "max_iterations", "features_lost"} <= seen


def test_progress_is_called_per_chunk(monkeypatch: pytest.MonkeyPatch) -> None:
    sc = load_scenario("ibvs-perspective", ["simulation.iterations=200", "simulation.stop_error=0"])
    calls: list[tuple[int, int]] = []
    omniservo.simulate(sc, progress=lambda k, n: calls.append((k, n)))
    assert calls == [(k, 1) for k in range(0, 200, fused_pkg.FUSED_CHUNK)]


def test_no_fused_loop_where_none_applies() -> None:
    """Other schemes, rigs and smooth starts keep the per-operation loop."""
    for name, overrides in (
        ("benhimane-parabolic-noisy", []),  # RANSAC
        ("benhimane-hyperbolic-nonplanar", []),  # the virtual plane
        ("tahri-rotation", []),
        ("comport-nonoverlapping-stereo", ['scheme="ibvs-points"']),
        ("comport-generalised-sphere", []),  # a ray camera, the generalised parametrisation
        ("ibvs-perspective", ["control.smooth_start=2.0"]),
    ):
        sc = load_scenario(name, overrides)
        camera = build_camera(sc.camera)
        scheme = build_scheme(sc, camera)
        if sc.control.smooth_start > 0:
            from omniservo.smoothing import SmoothStart

            scheme = SmoothStart(scheme, sc.control.smooth_start, sc.simulation.dt)
        assert fused_pkg.bind_fused(camera, scheme, FreeFlyer(), None, _points(sc), None, None) is None


def _points(sc: object) -> np.ndarray:
    from omniservo.scenarios.build import target_points

    return target_points(sc.target)  # type: ignore[attr-defined]


def _ref(sc: object, camera: object, scheme: object) -> tuple[object, object]:
    """The scheme's reference and the sensor's features at the desired pose."""
    from omniservo.scenarios.build import desired_matrix

    wMcd = desired_matrix(sc)
    features = camera.features(wMcd, _points(sc))  # type: ignore[attr-defined]
    obs = camera.observe(wMcd[None], _points(sc), features)  # type: ignore[attr-defined]
    return scheme.reference(obs), features  # type: ignore[attr-defined]


@pytest.mark.parametrize(
    "name, overrides",
    [
        ("tests/data/visp_ibvs4.toml", []),
        ("ibvs-sphere-parabolic", ['control.interaction="mean"']),
        (
            "tahri-rotation-points",
            ["camera.k1=-0.05", "control.gain={lambda0=2.0, lambda_inf=0.3, slope0=30.0}"],
        ),
        ("ibvs-sphere-parabolic", ["control.depth=1.5", "control.dof=[1,1,1,1,1,0]"]),
        ("benhimane-parabolic", []),
        ("benhimane-hyperbolic", ["control.max_linear=0.1"]),
    ],
)
def test_servo_step_compiled_equals_the_schemes_step(name: str, overrides: list[str]) -> None:
    """``Servo.step(pixels)`` in one compiled call gives the twist, ‖e‖, state and message of the
    scheme's own step, frame by frame along a closed loop, through a lost point, NaN pixels,
    systems only the SVD judges, and the stop."""
    from omniservo import Servo
    from omniservo.geometry import camera_points, integrate

    sc = load_scenario(name, overrides)
    fast, slow = Servo.from_scenario(sc), Servo.from_scenario(sc)
    assert fast._fused is not None
    slow._fused = None
    compiled = fast._fused_step
    fallbacks = []
    fast._fused_step = lambda px: (lambda out: (fallbacks.append(out is None), out)[1])(compiled(px))  # type: ignore[method-assign]
    wMc = initial_matrix(sc)[None]
    for k in range(400):
        px = fast.camera.project(camera_points(wMc, fast.points_w))[0]
        if k == 5:
            px[1] = np.nan  # a point not measured: the scheme's path reports it
        if k == 6:
            px[0] = [1e9, 1e9]  # outside the image
        a, b = fast.step(px), slow.step(px)
        assert (a.state, a.message) == (b.state, b.message), k
        np.testing.assert_allclose(a.twist, b.twist, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(a.visible, b.visible)
        if np.isfinite(b.error_norm):
            assert a.error_norm == pytest.approx(b.error_norm, rel=0, abs=1e-12)
        else:
            assert np.isnan(a.error_norm)
        if b.state != "running" and k > 6:
            break
        if b.state == "running":
            wMc = integrate(wMc, b.twist[None], sc.simulation.dt)
    assert fallbacks.count(False) > 100  # most steps took the compiled path
    if "control.depth=1.5" in overrides:  # ill-conditioned systems, then the target leaves the view
        assert any(fallbacks[7:]) and b.state == "features_lost"


def test_outcome_only_fused_batches_are_sized_for_their_own_memory() -> None:
    """The working-memory guard admits 100,000 outcome-only trials of 4-point IBVS in one call
    (a fused loop keeps ~2 KB per trial) and still refuses them with full records; an
    outcome-only batch beyond one pass's budget runs in chunks instead of being refused."""
    sc = load_scenario("tests/data/visp_ibvs4.toml", ["simulation.iterations=3"])
    initial = np.tile(matrix_to_pose(initial_matrix(sc)), (100_000, 1))
    assert runner.max_batch(sc, "final") >= 100_000
    out = omniservo.simulate(sc, initial, record="final")
    assert len(out) == 100_000 and (out.iterations == 3).all()
    with pytest.raises(omniservo.ScenarioError, match="initial: 100000 trials of 4 points need"):
        omniservo.simulate(sc, initial)
    sc = load_scenario("benhimane-parabolic", ["simulation.iterations=3"])
    B = 250_000
    assert runner.max_batch(sc, "final") < B  # two or more chunks
    out = omniservo.simulate(sc, np.tile(matrix_to_pose(initial_matrix(sc)), (B, 1)), record="final")
    assert len(out) == B and (out.iterations == 3).all() and len(out.messages) == B
    assert (out.final_pose == out.final_pose[0]).all()  # the same start: the same end in every chunk
