"""Whether a scenario's target fits the plane its scheme assumes, checked at load time.

The planar homography (``scheme = "homography"``), the 2½D scheme and PBVS from the decomposed
homography (``pbvs.pose = "homography"``) model the target as one plane, ``H = R + t n*ᵀ``. A
target measured with a ruler or typed to two decimals is never exactly on one plane, while a
target well off one plane makes H inconsistent with the rays from the start. One tolerance
serves the three schemes, relative to the target's size so that it holds at any scale:

- points within round-off of one plane (:data:`ROUND_OFF`) pass silently;
- points within :data:`PLANE_TOLERANCE` of the target's extent pass with a one-line note;
- beyond it the scenario is refused, with the alternatives this target admits: a virtual
  plane (at least 8 points), a PnP pose for PBVS (at least 6 non-coplanar points).

With a virtual plane (``plane = "virtual"``) the three chosen points must not be collinear with
the desired camera centre, and a control point's ray must meet their plane in front of it.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from omniservo.errors import ScenarioError
from omniservo.estimation.essential import rays_on_great_circle
from omniservo.estimation.pose_from_rays import MIN_DLT_POINTS
from omniservo.scenarios.build import desired_matrix, target_points
from omniservo.scenarios.schema import Scenario

Array = NDArray[np.float64]

PLANE_TOLERANCE = 1e-2
"""Largest distance of a target point from the target's best-fit plane, as a fraction of the
target's extent, that the plane-based schemes accept (1 cm on a 1 m target): the precision of
a measured or typed target. Beyond it the target is refused as not planar."""
ROUND_OFF = 1e-9
"""Below this fraction of the extent the target is one plane to round-off (no note)."""
VIRTUAL_PLANE_POINTS = 8
"""The fewest target points of a virtual plane (the essential matrix's eight-point algorithm)."""


def flatness(points: Array) -> tuple[float, float]:
    """``(deviation, extent)`` of target points ``(N, 3)`` (metres): the largest distance of a
    point from their least-squares plane, and their length along their longest axis."""
    c = points - points.mean(axis=0)
    _, _, vt = np.linalg.svd(c, full_matrices=False)
    along = c @ vt[0]
    return float(np.abs(c @ vt[-1]).max()), float(along.max() - along.min())


def check_plane(scenario: Scenario, notify: Callable[[str], None]) -> None:
    """Refuse (:class:`ScenarioError`, naming the key) a target the homography-based schemes
    cannot use at the desired pose, and pass ``notify`` one line for a target within
    :data:`PLANE_TOLERANCE` of a plane but not on it (see the module docstring)."""
    h = scenario.homography
    pnp = scenario.pbvs is not None and scenario.pbvs.pose == "pnp"
    if scenario.scheme not in ("homography", "2.5d", "pbvs") or pnp:
        return
    P = np.asarray(target_points(scenario.target), dtype=float)
    cMw = np.linalg.inv(desired_matrix(scenario))
    X = P @ cMw[:3, :3].T + cMw[:3, 3]
    if h is not None and h.virtual_points is not None:
        _check_virtual_plane(X, h.virtual_points, h.control_point)
        return
    deviation, extent = flatness(P)
    if not deviation > ROUND_OFF * extent:
        return
    off = (
        f"the target points are up to {deviation:.3g} m off one plane ({100 * deviation / extent:.2g}% of "
        f"the target's {extent:.3g} m extent"
    )
    if deviation <= PLANE_TOLERANCE * extent:
        notify(
            f"homography.plane: {off}, within the {100 * PLANE_TOLERANCE:g}% taken as measurement "
            f"precision): {scenario.scheme} fits one plane to them"
        )
        return
    raise ScenarioError(
        f"homography.plane: {off}, more than the {100 * PLANE_TOLERANCE:g}% a planar {scenario.scheme} "
        f"accepts): {_advice(scenario.scheme, X, h is not None)}"
    )


def _advice(scheme: str, X: Array, homography_table: bool) -> str:
    """What a non-planar target of the points ``X (N, 3)`` (desired camera frame) admits."""
    n = len(X)
    options = []
    if n >= VIRTUAL_PLANE_POINTS:
        options.append(f"set plane = 'virtual' and virtual_points = {_virtual_triple(X)}")
    if scheme == "pbvs" and n >= MIN_DLT_POINTS:
        drop = " and remove the [homography] table" if homography_table else ""
        options.append(f"set [pbvs] pose = 'pnp'{drop} (a pose from the known 3D points)")
    if options:
        return " or ".join(options)
    needs = f"plane = 'virtual' needs at least {VIRTUAL_PLANE_POINTS} points"
    if scheme == "pbvs":
        needs += f", pbvs.pose = 'pnp' {MIN_DLT_POINTS}"
    return f"move the points onto one plane ({needs}; the target has {n})"


def _virtual_triple(X: Array) -> str:
    """Three target points spanning a large triangle that is seen from the desired camera
    (``X (N, 3)`` in its frame), as ``[i, j, k]``; ``[i, j, k]`` when that triangle is not."""
    c = X - X.mean(axis=0)
    i = int(np.argmax(np.einsum("ij,ij->i", c, c)))
    d = X - X[i]
    j = int(np.argmax(np.einsum("ij,ij->i", d, d)))
    k = int(np.argmax(np.linalg.norm(np.cross(X[j] - X[i], d), axis=1)))
    triple = [i, j, k]
    if len(set(triple)) < 3 or rays_on_great_circle(X[triple]):
        return "[i, j, k] (three target points)"
    return str(sorted(triple))


def _check_virtual_plane(X: Array, points: list[int], control_point: object) -> None:
    """Refuse virtual-plane points on one great circle of the desired sphere, or a control
    point whose ray does not meet their plane in front of the desired camera."""
    if rays_on_great_circle(X[list(points)]):
        raise ScenarioError(
            f"homography.virtual_points: points {points} are collinear on the desired sphere (their "
            "plane passes through the desired camera centre): choose three others"
        )
    normal = np.linalg.solve(X[list(points)], np.ones(3))  # the plane n·X = 1 through the three
    if isinstance(control_point, int) and not normal @ X[control_point] > 0:
        raise ScenarioError(
            f"homography.control_point: the ray of point {control_point} does not meet the virtual plane in "
            "front of the desired camera (Benhimane–Malis' control point must lie on the plane)"
        )
