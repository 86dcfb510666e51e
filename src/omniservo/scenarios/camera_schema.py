"""The ``[camera]`` table of a scenario file: a perspective, unified (ξ) or mirror camera, a rig of
them (``[[camera.cameras]]`` with their mounts) or a generalised ray camera, told apart by
``model`` (:mod:`omniservo.scenarios.schema`, DESIGN §5)."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, ValidationInfo, field_validator, model_validator

from omniservo.scenarios import limits
from omniservo.scenarios.schema_types import (
    Angle3,
    Aspect,
    Coord3,
    Distortion,
    Focal,
    Length,
    Pixels,
    Strict,
    Xi,
)


class _Intrinsics(Strict):
    fx: Focal
    fy: Focal
    cx: Pixels
    cy: Pixels
    skew: Pixels = 0.0
    width: Annotated[int, Field(gt=0)] | None = None
    height: Annotated[int, Field(gt=0)] | None = None
    max_angle_deg: Annotated[float, Field(gt=0, le=180)] | None = None
    # cv2.omnidir (Mei) radial–tangential distortion, OpenCV's D = (k1, k2, p1, p2)
    k1: Distortion = 0.0
    k2: Distortion = 0.0
    p1: Distortion = 0.0
    p2: Distortion = 0.0
    file: str | None = None  # a camera TOML or OpenCV YAML/XML, completed by the keys beside it


class PerspectiveCameraCfg(_Intrinsics):
    """A pinhole camera: ξ = 0."""

    model: Literal["perspective"]


class UnifiedCameraCfg(_Intrinsics):
    """The unified model with ξ given directly (ξ > 1: fisheye)."""

    model: Literal["unified"]
    xi: Xi


class MirrorCameraCfg(Strict):
    """A catadioptric camera from the mirror's physical parameters (Benhimane–Malis Table I)."""

    model: Literal["mirror"]
    mirror: Literal["parabolic", "hyperbolic", "elliptic"]
    p: Length
    d: Length | None = None
    f: Focal
    cx: Pixels
    cy: Pixels
    aspect: Aspect = 1.0
    skew: Pixels = 0.0
    width: Annotated[int, Field(gt=0)] | None = None
    height: Annotated[int, Field(gt=0)] | None = None
    max_angle_deg: Annotated[float, Field(gt=0, le=180)] | None = None
    file: str | None = None  # a camera TOML, completed by the keys beside it

    @field_validator("d")
    @classmethod
    def _no_d_for_a_parabola(cls, v: float | None, info: ValidationInfo) -> float | None:
        if v is not None and info.data.get("mirror") == "parabolic":
            raise ValueError(
                "not for a parabolic mirror (its camera is orthographic: ξ = 1, η = −2p); remove d"
            )
        return v

    @model_validator(mode="after")
    def _needs_d(self) -> MirrorCameraCfg:
        if self.mirror != "parabolic" and self.d is None:
            raise ValueError(f"d is required for a {self.mirror} mirror (distance between its foci, m)")
        return self


CentralCameraCfg = Annotated[
    PerspectiveCameraCfg | UnifiedCameraCfg | MirrorCameraCfg, Field(discriminator="model")
]


class _MountCfg(Strict):
    """A rig camera's pose in the rig frame: translation (m) and θu (rad, or ``_deg``)."""

    t: Coord3 = [0.0, 0.0, 0.0]
    thetau: Angle3 | None = None
    thetau_deg: Angle3 | None = None

    @model_validator(mode="after")
    def _one_mount_rotation(self) -> _MountCfg:
        if self.thetau is not None and self.thetau_deg is not None:
            raise ValueError("give either thetau (rad) or thetau_deg, not both")
        return self


class _AssignedCfg(Strict):
    """The target points a rig camera measures: ``points`` (indices into the target), or by
    default every point it sees at the desired pose."""

    points: Annotated[list[Annotated[int, Field(ge=0)]], Field(min_length=1)] | None = None


class RigPerspectiveCfg(PerspectiveCameraCfg, _MountCfg, _AssignedCfg):
    """A pinhole camera of a rig, with its pose in the rig frame."""


class RigUnifiedCfg(UnifiedCameraCfg, _MountCfg, _AssignedCfg):
    """A unified-model camera of a rig, with its pose in the rig frame."""


class RigMirrorCfg(MirrorCameraCfg, _MountCfg, _AssignedCfg):
    """A catadioptric camera of a rig, with its pose in the rig frame."""


RigMemberCfg = Annotated[RigPerspectiveCfg | RigUnifiedCfg | RigMirrorCfg, Field(discriminator="model")]


class RigCameraCfg(Strict):
    """Several cameras rigidly mounted together (Comport et al. 2011, Sec. III-B.2); the
    controlled frame, and the frame of ``[desired]``/``[initial]``, is the rig's."""

    model: Literal["rig"]
    cameras: Annotated[list[RigMemberCfg], Field(min_length=1)]


class CentreSphereCfg(Strict):
    """Projection centres drawn uniformly on a sphere around the sensor origin (Fig. 3)."""

    count: Annotated[int, Field(gt=0, le=100_000)]
    radius: Length
    seed: Annotated[int, Field(ge=0)] = 0


class GeneralisedCameraCfg(Strict):
    """A non-central sensor measuring viewing lines directly (Comport et al. 2011, Sec.
    III-B.4): world point ``i`` is seen through centre ``i mod M``."""

    model: Literal["generalised"]
    centres: Annotated[list[Coord3], Field(min_length=1, max_length=limits.MAX_POINTS)] | None = None
    centres_on_sphere: CentreSphereCfg | None = None

    @model_validator(mode="after")
    def _one_source(self) -> GeneralisedCameraCfg:
        if (self.centres is None) == (self.centres_on_sphere is None):
            raise ValueError("give exactly one of centres (a list of [x, y, z]) or centres_on_sphere")
        return self


CameraCfg = Annotated[
    PerspectiveCameraCfg | UnifiedCameraCfg | MirrorCameraCfg | RigCameraCfg | GeneralisedCameraCfg,
    Field(discriminator="model"),
]
