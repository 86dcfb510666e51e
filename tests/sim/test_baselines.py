"""The baselines end to end: virtual-plane homography servoing, 2½D and PBVS on their built-ins
(hyperbolic mirror, fisheye), batches, the CLI, finite differences of each scheme's whole
pipeline (rays → estimate → feature), ViSP's PBVS twist, degeneracy reports and config errors."""

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from omniservo import load_scenario, simulate
from omniservo.cameras.unified import UnifiedCamera
from omniservo.cli import app
from omniservo.control import ConstantGain, PseudoInverseLaw
from omniservo.errors import ScenarioError
from omniservo.estimation.decompose import homography_candidates
from omniservo.estimation.plane_homography import PlaneHomography
from omniservo.features.homography import interaction_matrix, task_function
from omniservo.features.pose import pose_feature
from omniservo.geometry import exp_se3, inverse, pose_to_matrix
from omniservo.observation import Observation
from omniservo.pose_schemes import PBVSScheme, TwoHalfDScheme
from omniservo.scenarios.build import (
    build_camera,
    build_scheme,
    desired_matrix,
    initial_matrix,
    target_points,
)

DATA = Path(__file__).resolve().parents[1] / "data" / "visp_pbvs"
BUILTINS = [
    "benhimane-hyperbolic-nonplanar",
    "benhimane-fisheye-nonplanar",
    "malis-2.5d-hyperbolic",
    "malis-2.5d-fisheye-nonplanar",
    "pbvs-hyperbolic-homography",
    "pbvs-hyperbolic-pnp",
    "pbvs-fisheye-pnp",
    "pbvs-fisheye-nonplanar",
]


@pytest.mark.parametrize("name", BUILTINS)
def test_builtins_converge(name: str) -> None:
    r = simulate(name)
    assert r.converged[0], r.messages[0]
    assert r.final_translation_error_m[0] < 1e-6
    assert r.final_rotation_error_deg[0] < 1e-4


def test_pbvs_drives_the_camera_centre_straight_to_the_goal() -> None:
    """PBVS with c*tc: v = −λ c*Rcᵀ c*tc, so the centre's velocity in the desired frame,
    c*Rc v = −λ c*tc, points at the desired centre at every iteration (a straight line in
    continuous time)."""
    r = simulate("pbvs-fisheye-pnp")
    k = r.iterations[0]
    pose, twist = r.poses[0, :k], r.twists[0, :k]  # world = desired frame in this scenario
    R = exp_se3(np.c_[np.zeros((k, 3)), pose[:, 3:]])[:, :3, :3]
    velocity = np.einsum("kij,kj->ki", R, twist[:, :3])
    assert np.abs(velocity + 1.0 * pose[:, :3]).max() < 1e-9 * np.abs(pose[:, :3]).max()


@pytest.mark.parametrize("name", ["benhimane-fisheye-nonplanar", "malis-2.5d-hyperbolic", "pbvs-fisheye-pnp"])
def test_batches_of_initial_poses_converge(name: str) -> None:
    sc = load_scenario(name)
    rng = np.random.default_rng(1)
    from omniservo.geometry import matrix_to_pose

    start = matrix_to_pose(initial_matrix(sc))
    init = start + np.c_[rng.normal(size=(6, 3)) * 0.05, rng.normal(size=(6, 3)) * 0.05]
    r = simulate(sc, init)
    assert r.converged.all(), r.messages
    one = simulate(sc, init[2:3])
    assert one.iterations[0] == r.iterations[2]
    assert np.abs(one.final_pose[0] - r.final_pose[2]).max() < 1e-12


def test_run_and_compare_from_the_cli(tmp_path: Path) -> None:
    runner = CliRunner()
    r = runner.invoke(
        app, ["run", "malis-2.5d-fisheye-nonplanar", "--no-plots", "--out", str(tmp_path / "a")]
    )
    assert r.exit_code == 0, r.output
    data = json.loads((tmp_path / "a" / "result.json").read_text())
    assert data["converged"] and data["scheme"] == "2.5d"
    r = runner.invoke(
        app,
        ["compare", "benhimane-fisheye-nonplanar", "malis-2.5d-fisheye-nonplanar", "pbvs-fisheye-nonplanar",
         "--out", str(tmp_path / "c")],
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    rows = (tmp_path / "c" / "compare.csv").read_text().splitlines()[1:]
    assert [row.split(",")[2] for row in rows] == ["homography", "2.5d", "pbvs"]
    assert all(row.split(",")[3] == "converged" for row in rows)


# ----------------------------------------------------------------------------- finite differences
def _setup(name: str):
    sc = load_scenario(name)
    cam = build_camera(sc.camera)
    scheme = build_scheme(sc, cam)
    P = target_points(sc.target)
    ref = scheme.reference(cam.observe(desired_matrix(sc)[None], P))
    return sc, cam, scheme, P, ref


@pytest.mark.parametrize(
    "name", ["malis-2.5d-hyperbolic", "malis-2.5d-fisheye-nonplanar", "pbvs-hyperbolic-homography",
             "pbvs-hyperbolic-pnp", "pbvs-fisheye-pnp", "pbvs-fisheye-nonplanar"]
)  # fmt: skip
def test_scheme_error_rate_is_its_interaction_matrix(name: str) -> None:
    """de/dt along random twists, through the rays, the estimate and the feature, equals L v."""
    sc, cam, scheme, P, ref = _setup(name)
    rng = np.random.default_rng(0)
    wMc = initial_matrix(sc) @ exp_se3(rng.normal(size=6) * 0.1)
    step = scheme.step(cam.observe(wMc[None], P), ref)
    assert not step.degenerate.any() and step.task is not None
    L = step.task.jacobian[0]
    h = 1e-6
    for _ in range(3):
        twist = rng.normal(size=6)
        e = [scheme.step(cam.observe((wMc @ exp_se3(twist * s))[None], P), ref).error[0] for s in (h, -h)]
        rate = (e[0] - e[1]) / (2 * h)
        assert np.abs(rate - L @ twist).max() < 1e-5 * (1 + np.abs(L @ twist).max())


@pytest.mark.parametrize("name", ["benhimane-hyperbolic-nonplanar", "benhimane-fisheye-nonplanar"])
def test_virtual_plane_task_rate_is_the_benhimane_malis_interaction(name: str) -> None:
    """The task function of the virtual plane's H moves as eq. (14) (sign per DESIGN §4) with the
    virtual plane's n*; its H is R + t n*ᵀ of that plane."""
    sc, cam, scheme, P, ref = _setup(name)
    vp = list(sc.homography.virtual_points)
    cdMw = inverse(desired_matrix(sc))
    Xd = P @ cdMw[:3, :3].T + cdMw[:3, 3]
    n_star = np.linalg.solve(Xd[vp], np.ones(3))
    rng = np.random.default_rng(2)
    wMc = initial_matrix(sc) @ exp_se3(rng.normal(size=6) * 0.1)
    cMcd = inverse(wMc) @ desired_matrix(sc)
    R, t = cMcd[:3, :3], cMcd[:3, 3]
    step = scheme.step(cam.observe(wMc[None], P), ref)
    assert np.abs(step.error[0] - task_function(R + np.outer(t, n_star), ref.control)).max() < 1e-9
    L = interaction_matrix(R, t, n_star, ref.control)
    h = 1e-6
    twist = rng.normal(size=6)
    e = [scheme.step(cam.observe((wMc @ exp_se3(twist * s))[None], P), ref).error[0] for s in (h, -h)]
    assert np.abs((e[0] - e[1]) / (2 * h) - L @ twist).max() < 1e-5 * (1 + np.abs(L @ twist).max())


# ----------------------------------------------------------------------------- ViSP
def _visp_cases():
    data = json.loads((DATA / "pbvs_twist.json").read_text())
    return data["lambda"], data["cases"]


def test_pose_feature_and_law_equal_visp() -> None:
    lam, cases = _visp_cases()
    law = PseudoInverseLaw(ConstantGain(lam))
    for case in cases:
        s, L = pose_feature(pose_to_matrix(case["cdMc"])[None])
        assert np.abs(s[0] - np.array(case["s"])).max() < 1e-12
        assert np.abs(L[0] - np.array(case["L"])).max() < 1e-12
        twist = law.solve(s, L, None).twist[0]
        assert np.abs(twist - np.array(case["twist"])).max() < 1e-9


def _points_seen_by_both(cdMc: np.ndarray, rng: np.random.Generator, planar: bool) -> np.ndarray | None:
    """Target points (desired frame = world) in front of the desired and the current perspective cameras."""
    cand = rng.uniform(-3, 3, size=(4000, 3))
    if planar:
        n = np.array([0.2, -0.1, 1.0]) / np.linalg.norm([0.2, -0.1, 1.0])
        cand -= np.outer(cand @ n - 2.0, n)
    cMcd = inverse(cdMc)
    Xc = cand @ cMcd[:3, :3].T + cMcd[:3, 3]
    ok = (cand[:, 2] > 0.5) & (Xc[:, 2] > 0.5)
    pts = cand[ok][:10]
    return pts if len(pts) == 10 else None


@pytest.mark.parametrize("pose", ["pnp", "homography"])
def test_pbvs_scheme_twist_on_a_perspective_camera_equals_visp(pose: str) -> None:
    """The whole scheme — perspective rays, pose from rays or decomposed homography, features, law —
    gives ViSP's twist for the same c*Mc, to 1e-9."""
    lam, cases = _visp_cases()
    cam = UnifiedCamera(800.0, 800.0, 320.0, 240.0, xi=0.0)
    rng = np.random.default_rng(7)
    law = PseudoInverseLaw(ConstantGain(lam))
    checked = 0
    for case in cases:
        cdMc = pose_to_matrix(case["cdMc"])
        P = _points_seen_by_both(cdMc, rng, planar=pose == "homography")
        if P is None:
            continue
        scheme = (
            PBVSScheme(law, "pnp", model=P)
            if pose == "pnp"
            else PBVSScheme(law, "homography", PlaneHomography())
        )
        ref = scheme.reference(cam.observe(np.eye(4)[None], P))
        step = scheme.step(cam.observe(cdMc[None], P), ref)
        assert not step.degenerate[0], step.why
        assert np.abs(step.twist[0] - np.array(case["twist"])).max() < 1e-9
        checked += 1
    assert checked >= 4


# ----------------------------------------------------------------------------- degeneracy
def test_camera_behind_the_plane_is_degenerate_with_a_reason() -> None:
    _, cam, scheme, P, ref = _setup("malis-2.5d-hyperbolic")
    wMc = pose_to_matrix([0.1, -1.6, 0.7, 0.0, 0.0, 0.0])  # beyond the wall y = −1
    step = scheme.step(cam.observe(wMc[None], P), ref)
    assert step.degenerate[0] and "det(H) ≤ 0" in step.why[0]
    assert np.isfinite(step.twist).all() and np.isfinite(step.error).all()


def test_decomposition_ambiguity_is_reported() -> None:
    """A desired-normal hint halfway between the two visible candidates cannot choose."""
    sc, cam, scheme, P, ref = _setup("malis-2.5d-hyperbolic")
    wMc = initial_matrix(sc)
    obs = cam.observe(wMc[None], P)
    H, _, _ = scheme.source.estimate(obs.rays, ref.plane.rays, obs.visible)
    R4, _, n4, _ = homography_candidates(H)
    x, xr = obs.rays[0], ref.plane.rays
    vis = [k for k in range(4) if (n4[0, k] @ xr.T > 0).all() and ((R4[0, k] @ n4[0, k]) @ x.T > 0).all()]
    assert len(vis) == 2
    hint = n4[0, vis[0]] + n4[0, vis[1]]
    hint = tuple(hint / np.linalg.norm(hint))
    amb = TwoHalfDScheme(scheme.law, scheme.source, scheme.point, scheme.depth, hint)
    step = amb.step(obs, amb.reference(cam.observe(desired_matrix(sc)[None], P)))
    assert step.degenerate[0] and "ambiguous" in step.why[0]
    assert np.isfinite(step.twist).all()


def test_pose_failure_is_degenerate_with_a_reason() -> None:
    sc, cam, scheme, P, ref = _setup("pbvs-fisheye-pnp")
    obs = cam.observe(initial_matrix(sc)[None].repeat(2, 0), P)
    visible = obs.visible.copy()
    visible[1, 5:] = False  # five non-coplanar points left
    step = scheme.step(obs._replace(visible=visible), ref)
    assert list(step.degenerate) == [False, True]
    assert "at least 4 coplanar or 6 non-coplanar" in step.why[1]
    assert np.isfinite(step.twist).all()


def test_nonplanar_virtual_scheme_reports_a_planar_view_clearly() -> None:
    """Virtual-plane homography servoing fed a planar target: the essential matrix is undefined."""
    sc, cam, scheme, P, _ = _setup("benhimane-hyperbolic-nonplanar")
    flat = P.copy()
    flat[:, 1] = -1.0
    ref_flat = scheme.reference(cam.observe(desired_matrix(sc)[None], flat))
    step = scheme.step(cam.observe(initial_matrix(sc)[None], flat), ref_flat)
    assert step.degenerate[0] and "coplanar" in step.why[0]
    r = simulate(load_scenario("benhimane-hyperbolic-nonplanar", ["target.points[4]=[0.15, -1.0, 0.6]"]))
    assert r.converged[0]


# ----------------------------------------------------------------------------- configuration errors
@pytest.mark.parametrize(
    ("name", "overrides", "message"),
    [
        ("benhimane-hyperbolic-nonplanar", ["homography.virtual_points=[0, 0, 1]"], "3 distinct indices"),
        ("benhimane-hyperbolic-nonplanar", ["homography.virtual_points=[0, 1, 10]"], "indices < 10"),
        ("benhimane-hyperbolic-nonplanar", ["homography.virtual_points=[0, 1]"], "virtual_points"),
        ("benhimane-hyperbolic-nonplanar", ["homography.ransac=true"], "ransac"),
        ("benhimane-hyperbolic", ["homography.plane=\"virtual\"", "homography.virtual_points=[0, 1, 2]"],
         "at least 8 target points"),
        ("malis-2.5d-hyperbolic", ["homography.virtual_points=[0, 1, 2]"], "is for plane = 'virtual'"),
        ("malis-2.5d-fisheye-nonplanar", ["homography.control_point=5"], "must be one of virtual_points"),
        ("pbvs-fisheye-pnp", ["homography.plane=\"planar\""], "unused with pbvs.pose = 'pnp'"),
        ("malis-2.5d-hyperbolic", ["homography.lambda_v=1.0"], "uses the [control] gain"),
        ("benhimane-hyperbolic", ["pbvs.pose=\"pnp\""], "[pbvs] table is for scheme = 'pbvs'"),
    ],
)  # fmt: skip
def test_config_errors_name_the_key(name: str, overrides: list[str], message: str) -> None:
    with pytest.raises(ScenarioError, match=None) as info:
        load_scenario(name, overrides)
    assert message in str(info.value), str(info.value)


def test_geometry_errors_at_load() -> None:
    # three virtual points on one great circle of the desired sphere (coplanar with its centre)
    with pytest.raises(ScenarioError, match="collinear on the desired sphere"):
        load_scenario(
            "benhimane-hyperbolic-nonplanar",
            ["target.points[5]=[0.2, -2.0, 0.6]", "homography.virtual_points=[0, 1, 5]"],
        )
    # the control point's ray must meet the virtual plane y = −1 in front of the desired camera:
    # point 7 (off the plane, y = −0.7) does; a point at y = +0.5 looks away from the plane
    load_scenario("benhimane-hyperbolic-nonplanar", ["homography.control_point=7"])
    with pytest.raises(ScenarioError, match="does not meet the virtual plane"):
        load_scenario(
            "benhimane-hyperbolic-nonplanar",
            ["target.points[9]=[0.3, 0.5, 0.2]", "homography.control_point=9"],
        )
    with pytest.raises(ScenarioError, match=r"off one plane .*more than the 1% a planar 2.5d accepts"):
        load_scenario("malis-2.5d-hyperbolic", ["target.points[4]=[0.15, -1.3, 0.6]"])


@pytest.mark.parametrize(
    "name", ["malis-2.5d-hyperbolic", "pbvs-hyperbolic-pnp", "benhimane-hyperbolic-nonplanar"]
)
def test_step_api_gives_the_simulated_first_twist(name: str) -> None:
    """From pixels, the Servo step API (ranges of the desired pose only) commands the twist of the
    simulation's first iteration: these schemes need no current range."""
    from omniservo.geometry import camera_points
    from omniservo.servo import Servo

    sc = load_scenario(name)
    cam = build_camera(sc.camera)
    pixels = cam.project(camera_points(initial_matrix(sc)[None], target_points(sc.target)))[0]
    out = Servo.from_scenario(name).step(pixels)
    assert out.state == "running"
    assert np.abs(out.twist - simulate(name).twists[0, 0]).max() < 1e-12


# ----------------------------------------------------------------------------- true features
def _observation(X: np.ndarray) -> Observation:
    """A noise-free central observation of the camera-frame points ``X: (B, N, 3)``."""
    rho = np.linalg.norm(X, axis=-1)
    nan = np.full(X.shape[:-1] + (2,), np.nan)
    return Observation.central(nan, nan, X / rho[..., None], rho, np.ones(rho.shape, dtype=bool))


def _random_case(seed: int, planar: bool):
    """Target points around the desired camera (rays anywhere on its sphere) and a current pose."""
    rng = np.random.default_rng(seed)
    n = 10
    if planar:
        N = rng.normal(size=3)
        N /= np.linalg.norm(N)
        u = np.cross(N, rng.normal(size=3))
        u /= np.linalg.norm(u)
        Xd = 1.5 * N + rng.uniform(-2, 2, size=(n, 1)) * u + rng.uniform(-2, 2, size=(n, 1)) * np.cross(N, u)
    else:
        d = rng.normal(size=(n, 3))
        Xd = d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(1.0, 3.0, size=(n, 1))
    cdMc = pose_to_matrix(np.r_[rng.normal(size=3) * 0.3, rng.normal(size=3) * 0.4])
    cMcd = inverse(cdMc)
    Xc = Xd @ cMcd[:3, :3].T + cMcd[:3, 3]
    return Xd, Xc, cdMc


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from(["pnp", "homography", "virtual"]))
def test_pbvs_error_is_the_true_pose_feature(seed: int, source: str) -> None:
    Xd, Xc, cdMc = _random_case(seed, planar=source == "homography")
    if source == "homography":
        N = np.linalg.svd(Xd - Xd.mean(0))[2][2]
        assume(np.all(np.abs(Xc @ (cdMc[:3, :3].T @ N)) > 0.05 * np.linalg.norm(Xc, axis=1)))
    if source == "virtual":
        H = inverse(cdMc)[:3, :3] + np.outer(inverse(cdMc)[:3, 3], np.linalg.solve(Xd[:3], np.ones(3)))
        assume(
            np.linalg.det(H) > 0.05
            and abs(np.linalg.det(Xd[:3] / np.linalg.norm(Xd[:3], axis=1)[:, None])) > 0.05
        )
    law = PseudoInverseLaw(ConstantGain(0.5))
    if source == "pnp":
        scheme = PBVSScheme(law, "pnp", model=Xd)
    else:
        plane = PlaneHomography() if source == "homography" else PlaneHomography("virtual", (0, 1, 2))
        scheme = PBVSScheme(law, "homography", plane)
    ref = scheme.reference(_observation(Xd[None]))
    step = scheme.step(_observation(Xc[None]), ref)
    if step.degenerate[0]:  # only an honest refusal: a decomposition the visibility cannot settle
        assert "ambiguous" in step.why[0] or "in front of both" in step.why[0], step.why
        return
    truth = pose_feature(cdMc)[0]
    assert np.abs(step.error[0] - truth).max() < 1e-8


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_two_half_d_error_is_the_true_feature(seed: int) -> None:
    from omniservo.geometry import log_so3

    Xd, Xc, cdMc = _random_case(seed, planar=False)
    H = inverse(cdMc)[:3, :3] + np.outer(inverse(cdMc)[:3, 3], np.linalg.solve(Xd[:3], np.ones(3)))
    assume(
        np.linalg.det(H) > 0.05
        and abs(np.linalg.det(Xd[:3] / np.linalg.norm(Xd[:3], axis=1)[:, None])) > 0.05
    )
    scheme = TwoHalfDScheme(
        PseudoInverseLaw(ConstantGain(0.5)), PlaneHomography("virtual", (0, 1, 2)), 1, "desired"
    )
    ref = scheme.reference(_observation(Xd[None]))
    step = scheme.step(_observation(Xc[None]), ref)
    if step.degenerate[0]:
        assert "ambiguous" in step.why[0] or "in front of both" in step.why[0], step.why
        return
    x, xd = Xc[1] / np.linalg.norm(Xc[1]), Xd[1] / np.linalg.norm(Xd[1])
    truth = np.r_[x - xd, np.log(np.linalg.norm(Xc[1]) / np.linalg.norm(Xd[1])), log_so3(cdMc[:3, :3])]
    assert np.abs(step.error[0] - truth).max() < 1e-8


def test_scheme_objects_refuse_a_bad_virtual_plane() -> None:
    from omniservo.control import HomographyLaw
    from omniservo.schemes import HomographyScheme

    with pytest.raises(ValueError, match="3 distinct point indices"):
        HomographyScheme(HomographyLaw(), plane="virtual", virtual_points=(0, 0, 1))
    with pytest.raises(ValueError, match="ransac"):
        HomographyScheme(HomographyLaw(), ransac=True, plane="virtual", virtual_points=(0, 1, 2))
    with pytest.raises(ValueError, match="3 distinct point indices"):
        PlaneHomography("virtual", None)
