"""The value types and the strict base table of the scenario file's schema
(:mod:`omniservo.scenarios.schema`): numbers with the stated ranges of
:mod:`omniservo.scenarios.limits`, and the table that refuses unknown keys, other types, NaN and
infinities."""

from __future__ import annotations

from typing import Annotated

from pydantic import AfterValidator, BaseModel, ConfigDict, Field

from omniservo.scenarios import limits


def within(limit: float, unit: str, why: str = "the stated range of scenario files") -> AfterValidator:
    """A check that ``|value| ≤ limit`` (a stated range of :mod:`omniservo.scenarios.limits`)."""

    def check(v: float) -> float:
        if not abs(v) <= limit:
            raise ValueError(f"expected |value| ≤ {limit:g}{unit} ({why})")
        return v

    return AfterValidator(check)


PositiveFloat = Annotated[float, Field(gt=0)]
NonNegativeFloat = Annotated[float, Field(ge=0)]
Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]
Coordinate = Annotated[float, within(limits.MAX_COORDINATE_M, " m")]
Coord3 = Annotated[list[Coordinate], Field(min_length=3, max_length=3)]
Angle3 = Annotated[list[Annotated[float, within(limits.MAX_ROTATION, "")]], Field(min_length=3, max_length=3)]
Length = Annotated[float, Field(gt=0), within(limits.MAX_COORDINATE_M, " m")]
NonNegativeLength = Annotated[float, Field(ge=0), within(limits.MAX_COORDINATE_M, " m")]
Pixels = Annotated[float, within(limits.MAX_FOCAL_PX, " px")]
Focal = Annotated[float, Field(gt=0), within(limits.MAX_FOCAL_PX, " px")]
Distortion = Annotated[float, within(limits.MAX_DISTORTION, "")]
Xi = Annotated[
    float,
    Field(ge=0),
    within(
        limits.MAX_XI, "", "beyond it every ray maps within f/ξ of the principal point: no pose is observable"
    ),
]
Aspect = Annotated[float, Field(gt=0), within(1e3, "")]
Gain = Annotated[float, Field(gt=0), within(limits.MAX_GAIN, " 1/s")]
Speed = Annotated[float, Field(gt=0), within(limits.MAX_SPEED, "")]
Period = Annotated[float, Field(gt=0), within(limits.MAX_DT_S, " s")]
Noise = Annotated[float, Field(ge=0), within(limits.MAX_NOISE, "")]


class Strict(BaseModel):
    """A table of a scenario file: unknown keys, other types, NaN and infinities refused."""

    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, frozen=True)
