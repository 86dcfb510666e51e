"""The scenario file schema (DESIGN §5), strictly validated.

Unknown keys, wrong types, NaN/inf, out-of-range values and inconsistent tables are
rejected; :mod:`omniservo.scenarios.loader` turns the first violation into one line naming
the file, the key and what was expected. The ``[camera]`` table is in
:mod:`omniservo.scenarios.camera_schema`, ``[sweep]`` in :mod:`omniservo.scenarios.sweep_schema`,
the value types in :mod:`omniservo.scenarios.schema_types`.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import (
    Field,
    field_validator,
    model_validator,
)

from omniservo.scenarios import limits
from omniservo.scenarios.baselines_checks import check_baselines
from omniservo.scenarios.camera_schema import (
    CameraCfg,
    GeneralisedCameraCfg,
    RigCameraCfg,
    _MountCfg,
)
from omniservo.scenarios.schema_types import (
    Angle3,
    Coord3,
    Gain,
    Length,
    Noise,
    NonNegativeFloat,
    NonNegativeLength,
    Period,
    PositiveFloat,
    Speed,
    Strict,
    within,
)
from omniservo.scenarios.sweep_schema import SweepCfg, check_sampler


class RandomPointsCfg(Strict):
    """``count`` points drawn uniformly in the spherical shell ``inner_radius ≤ ‖P − centre‖ ≤
    outer_radius`` (world frame, metres) from ``seed``."""

    count: Annotated[int, Field(ge=3, le=limits.MAX_POINTS)]
    centre: Coord3 = [0.0, 0.0, 0.0]
    inner_radius: NonNegativeLength = 0.0
    outer_radius: Length
    seed: Annotated[int, Field(ge=0)] = 0

    @model_validator(mode="after")
    def _shell(self) -> RandomPointsCfg:
        if not self.inner_radius < self.outer_radius:
            raise ValueError("inner_radius must be smaller than outer_radius")
        return self


class PatternCfg(_MountCfg):
    """A printed planar pattern whose feature points are the target (and, with ``[imaging]``,
    what the images show): a grid of AprilTag/ArUco markers (their corners) or a checkerboard
    (its inner corners). ``t``/``thetau_deg`` place the pattern's frame o in the world; the
    pattern is the plane z = 0 of o, read as printed from its z < 0 side."""

    kind: Literal["tag-grid", "checkerboard"]
    rows: Annotated[int, Field(ge=1, le=100)]
    cols: Annotated[int, Field(ge=1, le=100)]
    tag_size: Length | None = None  # tag-grid: side of each marker's black square (m)
    spacing: NonNegativeLength = 0.0  # tag-grid: white gap between markers (m)
    dictionary: str = "apriltag_36h11"  # tag-grid: an OpenCV predefined dictionary
    square: Length | None = None  # checkerboard: square side (m); rows/cols count inner corners
    texels: Annotated[int, Field(ge=1, le=256)] = 24  # texels per marker module / checker square / 4

    @model_validator(mode="after")
    def _sizes(self) -> PatternCfg:
        given = self.model_fields_set
        if self.kind == "tag-grid":
            if self.tag_size is None:
                raise ValueError("tag_size is required for a tag-grid (m)")
            if "square" in given:
                raise ValueError("square is for a checkerboard; a tag-grid takes tag_size and spacing")
            texels = (self.rows + self.cols) * 12 * self.texels  # a side of the texture, roughly
        else:
            if self.square is None or min(self.rows, self.cols) < 2:
                raise ValueError("a checkerboard needs square (m) and at least 2 × 2 inner corners")
            wrong = sorted(given & {"tag_size", "spacing", "dictionary"})
            if wrong:
                raise ValueError(f"{', '.join(wrong)}: for a tag-grid; a checkerboard takes square")
            texels = (self.rows + self.cols + 4) * 4 * self.texels
        if (texels / 2) ** 2 > 64e6:
            raise ValueError("texels: the pattern's texture would exceed 64 megapixels; lower texels")
        return self


class TargetCfg(Strict):
    points: Annotated[list[Coord3], Field(min_length=3, max_length=limits.MAX_POINTS)] | None = None
    random: RandomPointsCfg | None = None
    pattern: PatternCfg | None = None

    @model_validator(mode="after")
    def _one_source(self) -> TargetCfg:
        if sum(x is not None for x in (self.points, self.random, self.pattern)) != 1:
            raise ValueError("give exactly one of points (a list of [x, y, z]), random or pattern")
        return self


class PoseCfg(Strict):
    """A camera pose in the world: translation (m) and θu (rad, or degrees with ``_deg``)."""

    t: Coord3 = [0.0, 0.0, 0.0]
    thetau: Angle3 | None = None
    thetau_deg: Angle3 | None = None
    rxyz_deg: Angle3 | None = None  # ViSP's vpRxyzVector: R = Rx(a) Ry(b) Rz(c)

    @model_validator(mode="after")
    def _one_rotation(self) -> PoseCfg:
        given = [k for k in ("thetau", "thetau_deg", "rxyz_deg") if getattr(self, k) is not None]
        if len(given) > 1:
            raise ValueError(f"give either thetau (rad), thetau_deg or rxyz_deg, not {' and '.join(given)}")
        return self


class InitialPoseCfg(PoseCfg):
    frame: Literal["world", "desired"] = "world"


class AdaptiveGainCfg(Strict):
    lambda0: Gain
    lambda_inf: Gain
    slope0: Gain

    @model_validator(mode="after")
    def _ordered(self) -> AdaptiveGainCfg:
        if not self.lambda0 > self.lambda_inf:
            raise ValueError("lambda0 must be greater than lambda_inf")
        return self


class ControlCfg(Strict):
    gain: Gain | AdaptiveGainCfg = 0.5
    interaction: Literal["current", "desired", "mean"] = "current"
    depth: Literal["true", "desired"] | Length = "true"
    dof: Annotated[list[Literal[0, 1]], Field(min_length=6, max_length=6)] = [1, 1, 1, 1, 1, 1]
    rcond: Annotated[float, Field(gt=0, lt=1)] = 1e-6
    max_linear: Speed | None = None
    max_angular: Speed | None = None
    max_angular_deg: Speed | None = None
    smooth_start: Annotated[float, Field(ge=0), within(limits.MAX_GAIN, " 1/s")] = 0.0  # μ; 0: off

    @field_validator("gain", mode="before")
    @classmethod
    def _gain_shape(cls, v: Any) -> Any:
        if isinstance(v, dict) or (isinstance(v, (int, float)) and not isinstance(v, bool)):
            return v
        raise ValueError("expected a positive number or a table {lambda0, lambda_inf, slope0}")

    @model_validator(mode="after")
    def _checks(self) -> ControlCfg:
        if self.max_angular is not None and self.max_angular_deg is not None:
            raise ValueError("give either max_angular (rad/s) or max_angular_deg, not both")
        if not any(self.dof):
            raise ValueError("dof: at least one degree of freedom must be controlled")
        return self


PointTriple = Annotated[list[Annotated[int, Field(ge=0)]], Field(min_length=3, max_length=3)]


class HomographyCfg(Strict):
    """Options of ``scheme = "homography"`` (Benhimane–Malis)."""

    lambda_v: Gain | None = None  # default: [control] gain
    lambda_w: Gain | None = None
    control_point: Literal["mean"] | Annotated[int, Field(ge=0)] = "mean"
    ransac: bool = False
    ransac_threshold_deg: PositiveFloat = 0.5
    ransac_confidence: Annotated[float, Field(gt=0, lt=1)] = 0.999
    refine: bool = True
    plane: Literal["planar", "virtual"] = "planar"  # virtual: the plane through virtual_points
    virtual_points: PointTriple | None = None

    @model_validator(mode="after")
    def _virtual_plane(self) -> HomographyCfg:
        if self.plane == "virtual":
            if self.virtual_points is None:
                raise ValueError("plane = 'virtual' needs virtual_points = [i, j, k] (target point indices)")
            if len(set(self.virtual_points)) != 3:
                raise ValueError(f"virtual_points: expected 3 distinct indices, got {self.virtual_points}")
            if self.ransac:
                raise ValueError("ransac: not available with plane = 'virtual' (it uses every point)")
        elif self.virtual_points is not None:
            raise ValueError("virtual_points is for plane = 'virtual'")
        return self


class PBVSCfg(Strict):
    """Options of ``scheme = "pbvs"``: where the pose comes from."""

    pose: Literal["homography", "pnp"] = "homography"  # H decomposed, or a pose from a known 3D target
    max_residual_deg: PositiveFloat = 0.5729577951308232  # PnP: largest RMS angle of a fit (0.01 rad)


class InvariantsCfg(Strict):
    """Options of ``scheme = "invariants"`` (Tahri et al. 2013)."""

    translation_feature: Literal["cos_alpha", "d", "inv_d", "weighted_inv_d", "area"] = "weighted_inv_d"
    rotation: Literal["n_points", "two_points"] = "n_points"


class PluckerCfg(Strict):
    """Options of ``scheme = "plucker"`` (Comport et al. 2011)."""

    parametrisation: Literal["known-centre", "generalised"] = "known-centre"
    components: Literal["both", "direction", "moment"] = "both"
    bias: Literal["none", "estimated"] = "none"
    range_floor: Annotated[float, Field(ge=0, lt=1)] = 0.1  # generalised: fraction of the median range

    @model_validator(mode="after")
    def _bias_needs_p_perp(self) -> PluckerCfg:
        if self.bias == "estimated" and self.parametrisation != "generalised":
            raise ValueError(
                "bias = 'estimated' is for parametrisation = 'generalised' (a known centre has no drift)"
            )
        return self


class ImagingCfg(Strict):
    """Close the loop through images: render every frame through the camera model, measure
    the pattern's points in it (detection, KLT tracking) and servo on the measurements."""

    enabled: bool = False
    supersample: Annotated[int, Field(ge=1, le=8)] = 2  # samples per pixel side (anti-aliasing)
    noise_std: NonNegativeFloat = 0.0  # sensor noise, grey levels (σ)
    blur_sigma: NonNegativeFloat = 0.0  # optical blur, pixels (σ)
    redetect_every: Annotated[int, Field(ge=0)] = 0  # frames; 0: only when tracks are lost
    video: bool = True  # write video.mp4: the camera view with current and desired points
    raw_video: bool = False  # also write frames.avi: the rendered frames, lossless (FFV1)
    fps: PositiveFloat = 25.0
    hide_target_from: Annotated[int, Field(ge=0)] | None = None  # occlude the target from this frame on


class SimulationCfg(Strict):
    dt: Period = 0.04
    iterations: Annotated[int, Field(gt=0, le=10_000_000)] = 500
    stop_error: NonNegativeFloat = 1e-6
    noise_px: Noise = 0.0
    seed: Annotated[int, Field(ge=0)] = 0
    diverge_ratio: Annotated[float, Field(gt=1)] = 1e3
    swapped_matches: list[
        Annotated[list[Annotated[int, Field(ge=0)]], Field(min_length=2, max_length=2)]
    ] = []
    noise_direction: Noise = 0.0  # rigs and ray cameras: σ on the unit directions q̂
    noise_moment: Noise = 0.0  # rigs and ray cameras: σ on the moments q′ (m)


class PostureCfg(Strict):
    """A rest posture reached in the null space of the task: joints in rad (or ``q_deg``)."""

    q: Annotated[list[float], Field(min_length=1, max_length=64)] | None = None
    q_deg: Annotated[list[float], Field(min_length=1, max_length=64)] | None = None
    gain: Gain = 0.5

    @model_validator(mode="after")
    def _one_q(self) -> PostureCfg:
        if (self.q is None) == (self.q_deg is None):
            raise ValueError("give exactly one of q (rad) or q_deg")
        return self


class RobotCfg(Strict):
    """The robot carrying the sensor (eye-in-hand) or the target (eye-to-hand): an arm of
    example-robot-data by ``model`` or a URDF by path, or ``model = "unicycle"``. The initial
    sensor pose comes from ``q0``; ``[desired]`` stays the sensor's goal (eye-to-hand: in the
    target's frame, like the target points)."""

    model: Annotated[str, Field(min_length=1)] | None = None
    urdf: Annotated[str, Field(min_length=1)] | None = None
    end_effector: Annotated[str, Field(min_length=1)] | None = None
    q0: Annotated[list[float], Field(min_length=1, max_length=64)] | None = None
    q0_deg: Annotated[list[float], Field(min_length=1, max_length=64)] | None = None
    base: PoseCfg = PoseCfg()
    mount: PoseCfg | None = None
    configuration: Literal["eye-in-hand", "eye-to-hand"] = "eye-in-hand"
    camera_pose: PoseCfg | None = None
    target_mount: PoseCfg | None = None
    joint_limits: Literal["stop", "avoid", "qp", "none"] = "stop"
    limit_margin: Annotated[float, Field(ge=0, le=0.5)] = 0.01
    posture: PostureCfg | None = None
    max_speed: Speed = 1.0
    max_turn: Speed = 1.0

    @model_validator(mode="after")
    def _consistent(self) -> RobotCfg:
        if (self.model is None) == (self.urdf is None):
            raise ValueError("give exactly one of model (a name) or urdf (a path)")
        if (self.q0 is None) == (self.q0_deg is None):
            raise ValueError("give exactly one of q0 (rad or m) or q0_deg")
        if self.configuration == "eye-to-hand":
            if self.camera_pose is None or self.target_mount is None:
                raise ValueError(
                    "eye-to-hand needs camera_pose (the fixed camera's world pose), target_mount"
                )
            if self.mount is not None:
                raise ValueError("mount: the camera's pose on the effector (eye-in-hand); use target_mount")
        elif self.camera_pose is not None or self.target_mount is not None:
            raise ValueError("camera_pose and target_mount are for configuration = 'eye-to-hand'")
        return self


class Scenario(Strict):
    """A complete, validated scenario."""

    name: Annotated[str, Field(min_length=1)]
    description: str = ""
    scheme: Literal["ibvs-points", "ibvs-sphere", "homography", "invariants", "plucker", "2.5d", "pbvs"]
    camera: CameraCfg
    target: TargetCfg
    desired: PoseCfg = PoseCfg()
    initial: InitialPoseCfg | None = None  # required without [robot]
    control: ControlCfg = ControlCfg()
    simulation: SimulationCfg = SimulationCfg()
    homography: HomographyCfg | None = None
    invariants: InvariantsCfg | None = None
    plucker: PluckerCfg | None = None
    imaging: ImagingCfg | None = None
    robot: RobotCfg | None = None
    pbvs: PBVSCfg | None = None
    sweep: SweepCfg | None = None

    @model_validator(mode="after")
    def _initial_or_robot(self) -> Scenario:
        if self.initial is None and self.robot is None:
            raise ValueError("initial: required (the initial pose), unless a [robot] gives q0")
        if self.initial is not None and self.robot is not None:
            raise ValueError("initial: with a [robot] the initial pose comes from robot.q0; remove [initial]")
        if self.sweep is not None:
            check_sampler(self.sweep, self.robot is not None)
        return self

    @model_validator(mode="after")
    def _scheme_tables(self) -> Scenario:
        n = len(self.target.points) if self.target.points is not None else 0
        if self.target.random is not None:
            n = self.target.random.count
        if self.target.pattern is not None:
            p = self.target.pattern
            n = p.rows * p.cols * (4 if p.kind == "tag-grid" else 1)
        if self.imaging is not None and self.imaging.enabled:
            if self.target.pattern is None:
                raise ValueError("imaging: the images need a [target] pattern (a tag-grid or a checkerboard)")
            cam = self.camera
            if isinstance(cam, (RigCameraCfg, GeneralisedCameraCfg)):
                raise ValueError("imaging: the closed loop from images needs a single central camera")
            if cam.width is None or cam.height is None:
                raise ValueError("imaging: the camera needs width and height (pixels) to render images")
            samples = cam.width * cam.height * self.imaging.supersample**2
            if samples > limits.MAX_RENDER_SAMPLES:
                raise ValueError(
                    f"imaging.supersample: width × height × supersample² = {samples:.3g} samples per frame, "
                    f"above the limit of {limits.MAX_RENDER_SAMPLES:.3g}; lower supersample or the image size"
                )
            if self.simulation.noise_px > 0 or self.simulation.swapped_matches:
                raise ValueError(
                    "imaging: measurements come from the images; use imaging.noise_std rather than "
                    "simulation.noise_px or swapped_matches"
                )
        generalised = self.camera.model in ("rig", "generalised")
        if self.plucker is not None and self.scheme != "plucker":
            raise ValueError(f"the [plucker] table is for scheme = 'plucker', not {self.scheme!r}")
        if self.scheme == "plucker" and not generalised:
            raise ValueError("scheme = 'plucker' needs camera.model = 'rig' or 'generalised'")
        if generalised and self.scheme in ("homography", "invariants", "2.5d", "pbvs"):
            raise ValueError(
                f"scheme = {self.scheme!r} needs a central camera; a {self.camera.model} camera supports "
                "'plucker', 'ibvs-points' and 'ibvs-sphere' (rig only)"
            )
        if self.camera.model == "generalised" and self.scheme != "plucker":
            raise ValueError("a generalised camera has no image: use scheme = 'plucker'")
        line_noise = self.simulation.noise_direction > 0 or self.simulation.noise_moment > 0
        if line_noise and not generalised:
            raise ValueError(
                "simulation.noise_direction/noise_moment apply to rig and generalised cameras; "
                "use noise_px for a single camera"
            )
        if line_noise and self.scheme != "plucker":
            raise ValueError(
                f"simulation.noise_direction/noise_moment perturb the Plücker lines, which {self.scheme!r} "
                "does not use: use noise_px for the image-point baseline"
            )
        if self.camera.model == "generalised" and self.simulation.noise_px > 0:
            raise ValueError(
                "simulation.noise_px: a generalised camera has no pixels; use noise_direction/noise_moment"
            )
        if generalised and self.simulation.swapped_matches:
            raise ValueError(
                "simulation.swapped_matches is for a single camera (its indices are point indices)"
            )
        for pair in self.simulation.swapped_matches:
            if max(pair) >= n or pair[0] == pair[1]:
                raise ValueError(
                    f"simulation.swapped_matches: {limits.quote(pair)} is not a pair of distinct point "
                    f"indices < {n}"
                )
        if self.invariants is not None and self.scheme != "invariants":
            raise ValueError(f"the [invariants] table is for scheme = 'invariants', not {self.scheme!r}")
        if self.homography is not None and self.scheme not in ("homography", "2.5d", "pbvs"):
            raise ValueError(
                f"the [homography] table is for scheme = 'homography', '2.5d' or 'pbvs', not {self.scheme!r}"
            )
        check_baselines(self.scheme, self.homography, self.pbvs, n)
        if self.scheme == "homography":
            cp = (self.homography or HomographyCfg()).control_point
            if isinstance(cp, int) and cp >= n:
                raise ValueError(f"homography.control_point: {limits.quote(cp)} is not a target point index")
            if not isinstance(self.control.gain, float) and (
                self.homography is None
                or self.homography.lambda_v is None
                or self.homography.lambda_w is None
            ):
                raise ValueError(
                    "homography: an adaptive [control] gain needs homography.lambda_v and lambda_w"
                )
        return self
