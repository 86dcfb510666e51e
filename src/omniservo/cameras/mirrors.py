"""Catadioptric mirrors in the unified model: Benhimane–Malis Table I.

A central catadioptric camera — a real camera looking at a parabolic, hyperbolic or elliptic
mirror from the position that gives a single viewpoint — is a unified-model camera. Table I
gives its parameters from the mirror's: with ``p`` (metres) the mirror parameter and ``d``
(metres) the distance between the foci,

- parabola (seen by an orthographic camera): ``ξ = 1``, ``η = −2p``;
- hyperbola: ``ξ = d/√(d² + 4p²)``, ``η = −2p/√(d² + 4p²)``;
- ellipse: ``ξ = d/√(d² + 4p²)``, ``η = 2p/√(d² + 4p²)``;

and eq. (4) combines η with the real camera's focal length ``f`` (pixels; for a parabola its
magnification in pixels per metre), aspect ratio ``r`` and skew ``s`` into K.
"""

from __future__ import annotations

import math
from typing import Literal, NamedTuple

MirrorKind = Literal["parabolic", "hyperbolic", "elliptic"]


class MirrorModel(NamedTuple):
    """The unified-model parameters of a catadioptric camera: the focal lengths ``fx``, ``fy``
    and the skew (pixels), ``xi`` and the field-of-view cone ``max_angle_deg`` (degrees from
    the model's optical axis; ``None``: the mirror reflects every line of sight)."""

    fx: float
    fy: float
    skew: float
    xi: float
    max_angle_deg: float | None


def _positive_length(name: str, value: float, what: str) -> None:
    if not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{name}: expected a finite number, got {value!r}")
    if value <= 0:
        raise ValueError(f"{name}: expected a positive {what} in metres, got {value}")


def unified_from_mirror(
    mirror: MirrorKind, p: float, f: float, d: float | None = None, aspect: float = 1.0, skew: float = 0.0
) -> MirrorModel:
    """The unified-model parameters of a catadioptric camera (Benhimane–Malis Table I, eq. 4).

    ``p`` (metres) is the mirror parameter (semi-latus rectum / 2), ``d`` (metres) the
    distance between the foci (hyperbolic, elliptic; a parabola, whose camera is orthographic, has
    none: ``ValueError`` if given). ``f`` is the real camera's focal length in pixels (for a parabola its
    magnification in pixels per metre), ``aspect`` the ratio r of eq. (4) and ``skew`` the
    dimensionless s of eq. (4). The result has ``fx = f|η|``, ``fy = f|η| r`` and
    ``skew = −f|η| s``: the model's camera frame is Table I's mirror frame turned by π (see
    :meth:`~omniservo.cameras.unified.UnifiedCamera.from_mirror`), which reverses the image's
    v axis and so negates the skew term.

    A hyperbolic mirror reflects only the lines of sight that meet its sheet, those within
    ``arccos(−2a/d)`` of the model's z axis (Table I: ``a = (√(d² + 4p²) − 2p)/2``): that is
    its ``max_angle_deg``. A parabola and an ellipse reflect every line of sight (``None``).
    """
    _positive_length("p", p, "mirror parameter")
    cone: float | None = None
    if mirror == "parabolic":
        if d is not None:
            raise ValueError(
                "d: not for a parabolic mirror (its camera is orthographic: ξ = 1, η = −2p); omit d"
            )
        xi, eta = 1.0, 2.0 * p
    elif mirror in ("hyperbolic", "elliptic"):
        if d is None:
            raise ValueError(f"d: the {mirror} mirror needs d, the distance between its foci (m)")
        _positive_length("d", d, "distance")
        root = math.sqrt(d * d + 4.0 * p * p)
        xi, eta = d / root, 2.0 * p / root
        if mirror == "hyperbolic":
            two_a = root - 2.0 * p
            cone = math.degrees(math.acos(-two_a / d))
    else:
        raise ValueError(f"mirror: expected 'parabolic', 'hyperbolic' or 'elliptic', got {mirror!r}")
    focal = f * eta
    return MirrorModel(fx=focal, fy=focal * aspect, skew=-focal * skew, xi=xi, max_angle_deg=cone)
