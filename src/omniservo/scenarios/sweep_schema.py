"""The ``[sweep]`` table of a scenario file: how many initial poses, drawn how, in which chunks.

The poses are drawn relative to the desired pose by :mod:`omniservo.sweeps.sampling`; this
module only validates the table (one line per problem, through the loader).
"""

from __future__ import annotations

import re
from typing import Annotated

from pydantic import AfterValidator, BaseModel, ConfigDict, Discriminator, Field, Tag, model_validator

from omniservo.scenarios import limits

MAX_TRIALS = 1_000_000_000
"""Most trials (initial poses) one sweep may hold."""
MAX_CHUNKS = 1_000_000
"""Most chunks (one results file each) one sweep may hold: ``trials / chunk``, rounded up."""


def _range(v: list[float]) -> list[float]:
    """``[min, max]``: two values, the first not above the second."""
    if len(v) != 2:
        raise ValueError(f"expected a range [min, max], got {len(v)} value{'s' if len(v) != 1 else ''}")
    if not v[0] <= v[1]:
        raise ValueError(f"inverted range: min {v[0]:g} is above max {v[1]:g}")
    return v


Distance = Annotated[float, Field(ge=0, le=limits.MAX_COORDINATE_M)]
"""A distance from the desired pose's centre (m)."""
Angle = Annotated[float, Field(ge=0, le=180)]
"""A rotation angle away from the desired orientation (degrees)."""


class _Table(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, frozen=True)


VARIANT_NAME = re.compile(r"[^\W\d_][\w-]*")
"""A variant's name: a letter, then letters, digits, ``_`` or ``-`` (no dot, no ``=``, no
space), so that ``--variant NAME=SET`` is told from a bare ``table.key=value`` set."""
MAX_NAME = 60
"""The longest variant name (characters)."""


def check_variant_name(name: str) -> str:
    """``name`` when it is a valid variant name (:data:`VARIANT_NAME`, at most :data:`MAX_NAME`
    characters), else :class:`ValueError` saying what is expected."""
    if len(name) > MAX_NAME or VARIANT_NAME.fullmatch(name) is None:
        raise ValueError(
            f"variant name {name!r}: expected a letter, then letters, digits, _ or - "
            f"(at most {MAX_NAME} characters, no dot)"
        )
    return name


class SweepVariantCfg(_Table):
    """A named variant of ``[sweep].variants``: ``{name = "homography", set = 'scheme="homography"'}``;
    ``set`` holds ``table.key=value[,…]`` overrides (empty: the scenario as it is)."""

    name: Annotated[str, AfterValidator(check_variant_name)]
    set: Annotated[str, Field(max_length=100_000)] = ""


def _variant_kind(value: object) -> str:
    """Which form a ``[sweep].variants`` item takes: ``text`` (a string) or ``named`` (a table)."""
    return "named" if isinstance(value, (dict, SweepVariantCfg)) else "text"


VariantItem = Annotated[
    Annotated[str, Tag("text")] | Annotated[SweepVariantCfg, Tag("named")], Discriminator(_variant_kind)
]
"""An item of ``[sweep].variants``: ``table.key=value[,…]`` text or a ``{name, set}`` table."""


class SweepGridCfg(_Table):
    """An atlas on a regular grid: ``per_cell`` trials at every (distance, angle) pair, each
    with its own random translation direction and rotation axis."""

    translation_m: Annotated[list[Distance], Field(min_length=1, max_length=10_000)]
    rotation_deg: Annotated[list[Angle], Field(min_length=1, max_length=10_000)]
    per_cell: Annotated[int, Field(gt=0, le=MAX_TRIALS)]


class SweepCfg(_Table):
    """The ``[sweep]`` table: ``trials`` initial poses (or a ``grid``), sampled from ``seed``,
    run ``chunk`` trials per task; ``translation_m = [min, max]`` (distance, m, uniform
    direction) and ``rotation_deg = [min, max]`` (angle about a uniformly random axis), a
    missing one meaning ``[0, 0]``; ``require_visible``: redraw (at most ``max_draws`` times
    per trial) until every target feature is visible; ``variants``: the default
    ``--variant`` sets: ``table.key=value[,…]`` text, or named ``{name = …, set = …}`` tables."""

    trials: Annotated[int, Field(gt=0, le=MAX_TRIALS)] | None = None
    seed: Annotated[int, Field(ge=0, lt=2**63)] = 0
    chunk: Annotated[int, Field(gt=0, le=1_000_000)] = 1000
    translation_m: Annotated[list[Distance], AfterValidator(_range)] | None = None
    rotation_deg: Annotated[list[Angle], AfterValidator(_range)] | None = None
    grid: SweepGridCfg | None = None
    require_visible: bool = False
    max_draws: Annotated[int, Field(gt=0, le=1_000_000)] = 1000
    variants: Annotated[list[VariantItem], Field(max_length=100)] = []

    @model_validator(mode="after")
    def _one_sampler(self) -> SweepCfg:
        named = [v.name for v in self.variants if isinstance(v, SweepVariantCfg)]
        twice = next((n for i, n in enumerate(named) if n in named[:i]), None)
        if twice is not None:
            raise ValueError(f"variants: the name {twice!r} is given to two variants")
        ranges = self.translation_m is not None or self.rotation_deg is not None
        if self.grid is not None and ranges:
            raise ValueError("give either a grid or translation_m/rotation_deg ranges, not both")
        if self.grid is None and not ranges:
            raise ValueError("give translation_m = [min, max] and/or rotation_deg = [min, max], or a grid")
        if self.grid is None and self.trials is None:
            raise ValueError("trials is required (the number of initial poses) unless a grid sets it")
        if self.grid is not None:
            g = self.grid
            cells = len(g.translation_m) * len(g.rotation_deg) * g.per_cell
            if self.trials is not None and self.trials != cells:
                raise ValueError(f"trials = {self.trials} but the grid holds {cells} trials; drop trials")
            if cells > MAX_TRIALS:
                raise ValueError(f"the grid holds {cells:.3g} trials, above the limit of {MAX_TRIALS:.0e}")
        return self

    @property
    def count(self) -> int:
        """The number of trials (initial poses)."""
        if self.grid is not None:
            g = self.grid
            return len(g.translation_m) * len(g.rotation_deg) * g.per_cell
        assert self.trials is not None  # checked at validation
        return self.trials
