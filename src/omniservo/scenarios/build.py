"""Turning a validated :class:`Scenario` into the objects of a run."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from omniservo.cameras.generalised import GeneralisedCamera
from omniservo.cameras.rig import CameraRig
from omniservo.cameras.sensor import Sensor
from omniservo.cameras.unified import UnifiedCamera
from omniservo.control import AdaptiveGain, ConstantGain, DecoupledLaw, HomographyLaw, PseudoInverseLaw
from omniservo.errors import ScenarioError
from omniservo.estimation.plane_homography import PlaneHomography
from omniservo.features.points import ImagePoints, RigPoints, SpherePoints
from omniservo.features.rays import PluckerRays
from omniservo.geometry import exp_so3, log_so3, pose_to_matrix
from omniservo.noise import Noise
from omniservo.pose_schemes import PBVSScheme, TwoHalfDScheme
from omniservo.scenarios.camera_schema import (
    CameraCfg,
    GeneralisedCameraCfg,
    MirrorCameraCfg,
    PerspectiveCameraCfg,
    RigCameraCfg,
    UnifiedCameraCfg,
    _MountCfg,
)
from omniservo.scenarios.schema import (
    HomographyCfg,
    InvariantsCfg,
    PatternCfg,
    PBVSCfg,
    PluckerCfg,
    PoseCfg,
    Scenario,
    TargetCfg,
)
from omniservo.schemes import FeatureScheme, HomographyScheme, InvariantsScheme, PluckerScheme, Scheme
from omniservo.sim.simulator import SimSettings

if TYPE_CHECKING:
    from omniservo.imaging.loop import ImagingSensor
    from omniservo.imaging.targets import PlanarTarget

Array = NDArray[np.float64]


def build_camera(cfg: CameraCfg) -> Sensor:
    """The sensor of a ``[camera]`` table: a central camera, a rig or a generalised camera."""
    if isinstance(cfg, RigCameraCfg):
        cameras, poses = [], []
        for k, member in enumerate(cfg.cameras):
            try:
                cameras.append(build_central_camera(member))
            except ValueError as exc:
                raise ValueError(f"cameras[{k}]: {exc}") from None
            poses.append(pose_vector(member))
        assigned = [member.points for member in cfg.cameras]
        return CameraRig.from_poses(cameras, poses, None if all(a is None for a in assigned) else assigned)
    if isinstance(cfg, GeneralisedCameraCfg):
        if cfg.centres is not None:
            return GeneralisedCamera(np.asarray(cfg.centres, dtype=float))
        sph = cfg.centres_on_sphere
        assert sph is not None
        return GeneralisedCamera.on_sphere(sph.count, sph.radius, sph.seed)
    return build_central_camera(cfg)


def build_single_camera(cfg: CameraCfg, what: str) -> UnifiedCamera:
    """The one central camera of a ``[camera]`` table, for ``what`` needs one (images, the step
    API); a rig or a generalised camera raises ``ValueError`` saying so."""
    if isinstance(cfg, (RigCameraCfg, GeneralisedCameraCfg)):
        raise ValueError(f"{what} drives a single central camera, not a {cfg.model}")
    return build_central_camera(cfg)


def build_central_camera(cfg: PerspectiveCameraCfg | UnifiedCameraCfg | MirrorCameraCfg) -> UnifiedCamera:
    """The central camera of a ``[camera]`` table (or of one camera of a rig)."""
    bounds = dict(width=cfg.width, height=cfg.height, max_angle_deg=cfg.max_angle_deg)
    if isinstance(cfg, MirrorCameraCfg):
        return UnifiedCamera.from_mirror(
            cfg.mirror, cfg.p, cfg.f, cfg.cx, cfg.cy, d=cfg.d, aspect=cfg.aspect, skew=cfg.skew, **bounds
        )
    xi = cfg.xi if isinstance(cfg, UnifiedCameraCfg) else 0.0
    return UnifiedCamera(
        cfg.fx, cfg.fy, cfg.cx, cfg.cy, xi=xi, skew=cfg.skew, width=cfg.width, height=cfg.height,
        max_angle_deg=cfg.max_angle_deg, k1=cfg.k1, k2=cfg.k2, p1=cfg.p1, p2=cfg.p2,
    )  # fmt: skip


def build_pattern(cfg: PatternCfg) -> PlanarTarget:
    """The printed pattern of a ``[target] pattern`` table, placed in the world."""
    from omniservo.imaging.targets import aruco_grid, checkerboard

    wMo = pose_to_matrix(pose_vector(cfg))
    try:
        if cfg.kind == "checkerboard":
            assert cfg.square is not None
            return checkerboard(cfg.rows, cfg.cols, cfg.square, wMo=wMo, px_per_square=4 * cfg.texels)
        assert cfg.tag_size is not None
        return aruco_grid(
            cfg.rows, cfg.cols, cfg.tag_size, cfg.spacing, cfg.dictionary, wMo=wMo, px_per_module=cfg.texels
        )
    except ValueError as exc:
        raise ScenarioError(f"target.pattern: {exc}") from None


def declared_points(cfg: TargetCfg) -> int:
    """The number of target points a ``[target]`` table declares, without building them."""
    if cfg.points is not None:
        return len(cfg.points)
    if cfg.pattern is not None:
        p = cfg.pattern
        return p.rows * p.cols * (4 if p.kind == "tag-grid" else 1)
    assert cfg.random is not None
    return cfg.random.count


def target_points(cfg: TargetCfg) -> Array:
    """The target points ``(N, 3)`` of a ``[target]`` table, in the world frame (metres): the
    listed points, the pattern's corners, or the seeded random cloud."""
    if cfg.points is not None:
        return np.asarray(cfg.points, dtype=float)
    if cfg.pattern is not None:
        return build_pattern(cfg.pattern).corners_w()  # OpenCV draws the pattern
    r = cfg.random
    assert r is not None
    rng = np.random.default_rng(r.seed)
    d = rng.normal(size=(r.count, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    radius = np.cbrt(rng.uniform(r.inner_radius**3, r.outer_radius**3, size=r.count))
    return np.asarray(r.centre) + radius[:, None] * d


def pose_vector(cfg: PoseCfg | _MountCfg) -> Array:
    """``[t, θu]`` (m, rad) of a pose table."""
    rxyz = getattr(cfg, "rxyz_deg", None)
    if rxyz is not None:
        a, b, c = np.radians(rxyz)
        tu = log_so3(exp_so3([a, 0.0, 0.0]) @ exp_so3([0.0, b, 0.0]) @ exp_so3([0.0, 0.0, c]))
    elif cfg.thetau_deg is not None:
        tu = np.radians(cfg.thetau_deg)
    else:
        tu = np.asarray(cfg.thetau if cfg.thetau is not None else [0.0, 0.0, 0.0], dtype=float)
    return np.concatenate([np.asarray(cfg.t, dtype=float), tu])


def desired_matrix(scenario: Scenario) -> Array:
    """``wMc*`` (4×4)."""
    return pose_to_matrix(pose_vector(scenario.desired))


def initial_matrix(scenario: Scenario) -> Array:
    """``wMc`` of the initial pose (4×4), whatever frame the file gives it in."""
    if scenario.initial is None:
        raise ScenarioError(f"{scenario.name}: the initial pose of a robot scenario comes from robot.q0")
    M = pose_to_matrix(pose_vector(scenario.initial))
    return desired_matrix(scenario) @ M if scenario.initial.frame == "desired" else M


def build_law(scenario: Scenario) -> PseudoInverseLaw:
    """The pseudo-inverse law of the ``[control]`` table."""
    c = scenario.control
    gain = (
        ConstantGain(c.gain)
        if isinstance(c.gain, float)
        else AdaptiveGain(c.gain.lambda0, c.gain.lambda_inf, c.gain.slope0)
    )
    max_angular = math.radians(c.max_angular_deg) if c.max_angular_deg is not None else c.max_angular
    return PseudoInverseLaw(
        gain=gain,
        interaction=c.interaction,
        dof=tuple(bool(v) for v in c.dof),  # type: ignore[arg-type]
        rcond=c.rcond,
        max_linear=c.max_linear,
        max_angular=max_angular,
    )


def build_scheme(scenario: Scenario, camera: Sensor) -> Scheme:
    """The scheme named by ``scheme``."""
    law = build_law(scenario)
    depth = scenario.control.depth
    if scenario.scheme == "plucker":
        p = scenario.plucker or PluckerCfg()
        return PluckerScheme(
            law, PluckerRays(p.parametrisation, p.components), depth, p.bias, range_floor=p.range_floor
        )
    if isinstance(camera, CameraRig):
        feature = RigPoints.of(camera, "image" if scenario.scheme == "ibvs-points" else "sphere")
        return FeatureScheme(scenario.scheme, feature, law, depth)
    assert isinstance(camera, UnifiedCamera)  # the schema admits no other combination
    if scenario.scheme == "ibvs-points":
        return FeatureScheme("ibvs-points", ImagePoints(camera), law, depth)
    if scenario.scheme == "ibvs-sphere":
        return FeatureScheme("ibvs-sphere", SpherePoints(), law, depth)
    if scenario.scheme == "homography":
        h = scenario.homography or HomographyCfg()
        gain = scenario.control.gain if isinstance(scenario.control.gain, float) else None
        hlaw = HomographyLaw(
            lambda_v=h.lambda_v if h.lambda_v is not None else gain,  # type: ignore[arg-type]
            lambda_w=h.lambda_w if h.lambda_w is not None else gain,  # type: ignore[arg-type]
            max_linear=law.max_linear,
            max_angular=law.max_angular,
        )
        return HomographyScheme(
            hlaw,
            h.control_point,
            h.ransac,
            math.radians(h.ransac_threshold_deg),
            h.ransac_confidence,
            h.refine,
            plane=h.plane,
            virtual_points=None if h.virtual_points is None else _triple(h.virtual_points),
        )
    if scenario.scheme in ("2.5d", "pbvs"):
        return build_pose_scheme(scenario, law)
    if scenario.scheme == "invariants":
        cfg = scenario.invariants or InvariantsCfg()
        law_d = DecoupledLaw(law.gain, law.dof, law.rcond, law.max_linear, law.max_angular)
        return InvariantsScheme(camera, law_d, cfg.translation_feature, cfg.rotation, depth)
    raise AssertionError(scenario.scheme)  # the schema admits no other


def build_settings(scenario: Scenario) -> SimSettings:
    """The loop settings of the ``[simulation]`` table."""
    s = scenario.simulation
    swaps = tuple((int(i), int(j)) for i, j in s.swapped_matches)
    noise = Noise(pixel=s.noise_px, direction=s.noise_direction, moment=s.noise_moment, seed=s.seed)
    return SimSettings(s.dt, s.iterations, s.stop_error, s.diverge_ratio, swaps, noise)


def build_imaging_sensor(scenario: Scenario, frame_sink: Any = None) -> ImagingSensor:
    """The render-and-measure sensor of a scenario's ``[imaging]`` table (a central camera and a
    ``[target] pattern``; the loader has checked both). ``frame_sink`` receives the frames."""
    from omniservo.imaging.loop import ImagingSensor, ImagingSettings

    im = scenario.imaging
    assert im is not None and scenario.target.pattern is not None
    camera = build_single_camera(scenario.camera, "a run from images")
    settings = ImagingSettings(
        im.supersample, im.noise_std, im.blur_sigma, im.redetect_every, im.hide_target_from,
        scenario.simulation.seed,
    )  # fmt: skip
    return ImagingSensor(camera, build_pattern(scenario.target.pattern), settings, frame_sink)


def _triple(v: list[int]) -> tuple[int, int, int]:
    return (int(v[0]), int(v[1]), int(v[2]))


def build_pose_scheme(scenario: Scenario, law: PseudoInverseLaw) -> Scheme:
    """The 2½D or PBVS scheme of a scenario (``scheme = "2.5d"`` or ``"pbvs"``)."""
    h = scenario.homography or HomographyCfg()
    vp = None if h.virtual_points is None else _triple(h.virtual_points)
    source = PlaneHomography(
        h.plane, vp, h.ransac, math.radians(h.ransac_threshold_deg), h.ransac_confidence, h.refine
    )
    if scenario.scheme == "2.5d":
        point = h.control_point if isinstance(h.control_point, int) else (0 if vp is None else vp[0])
        return TwoHalfDScheme(law, source, point, scenario.control.depth)
    p = scenario.pbvs or PBVSCfg()
    if p.pose == "pnp":
        model = target_points(scenario.target)
        return PBVSScheme(law, "pnp", model=model, max_residual=math.radians(p.max_residual_deg))
    return PBVSScheme(law, "homography", source)
