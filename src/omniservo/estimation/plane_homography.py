"""Which plane's homography a scheme servos on, and its estimate per trial with the reasons it fails.

``plane = "planar"``: the target is a plane; H from every visible point pair
(:func:`~omniservo.estimation.homography.estimate_homography`, or RANSAC). ``plane = "virtual"``:
any target; H of the plane through three of its points, from the essential matrix of ≥ 8 pairs
(:func:`~omniservo.estimation.essential.virtual_plane_homography`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from omniservo.estimation.essential import EssentialStatus, virtual_plane_homography
from omniservo.estimation.homography import estimate_homography
from omniservo.estimation.ransac import ransac_homography_batch
from omniservo.status import is_valid

Array = NDArray[np.float64]


@dataclass(frozen=True)
class PlaneHomography:
    """The homography a scheme uses: of the target plane, or of the virtual plane through the
    target points ``virtual_points = (i, j, k)``; RANSAC options apply to the planar case
    (threshold in radians on the sphere)."""

    plane: Literal["planar", "virtual"] = "planar"
    virtual_points: tuple[int, int, int] | None = None
    ransac: bool = False
    ransac_threshold: float = 0.5 * np.pi / 180.0
    ransac_confidence: float = 0.999
    refine: bool = True
    ransac_seed: int = 0

    def __post_init__(self) -> None:
        if self.plane == "virtual":
            vp = self.virtual_points
            if vp is None or len(vp) != 3 or len(set(vp)) != 3:
                raise ValueError(f"virtual_points: expected 3 distinct point indices, got {vp}")
            if self.ransac:
                raise ValueError("ransac: the virtual-plane homography has no RANSAC variant")

    def on_plane(self, n: int) -> NDArray[np.bool_]:
        """``(n,)``: the target points that lie on the plane (all for a planar target)."""
        if self.plane == "planar":
            return np.ones(n, dtype=bool)
        assert self.virtual_points is not None
        mask = np.zeros(n, dtype=bool)
        mask[list(self.virtual_points)] = True
        return mask

    def estimate(
        self, rays: Array, ref_rays: Array, visible: NDArray[np.bool_]
    ) -> tuple[Array, NDArray[np.bool_], str | list[str]]:
        """``H (B, 3, 3)`` (``R + t n*ᵀ``, middle singular value 1) from the current rays
        ``(B, N, 3)``, the reference rays ``(N, 3)`` and the mask ``(B, N)``; the trials whose
        estimate is not to be used ``(B,)`` and why (``""`` when none, else one sentence per
        trial)."""
        message: Callable[[int], str]
        if self.plane == "virtual":
            assert self.virtual_points is not None
            est = virtual_plane_homography(rays, ref_rays, self.virtual_points, mask=visible)
            H, bad, message = est.H, est.status != EssentialStatus.OK, est.message
        elif self.ransac:
            fit = ransac_homography_batch(
                rays,
                ref_rays,
                threshold=self.ransac_threshold,
                confidence=self.ransac_confidence,
                mask=visible,
                seeds=np.full(rays.shape[0], self.ransac_seed),
            )
            H, bad, message = fit.H, ~is_valid(fit.status), fit.message
        else:
            e = estimate_homography(rays, ref_rays, mask=visible, refine=self.refine)
            H, bad, message = e.H, ~is_valid(e.status), e.message
        why: str | list[str] = [message(b) if bad[b] else "" for b in range(len(bad))] if bad.any() else ""
        return H, bad, why


def plane_of_points(points: Array) -> tuple[Array, float]:
    """The plane ``Nᵀ X = d`` best fitting ``points: (N, 3)`` (metres, a camera frame; least
    squares through their centroid): the unit normal ``N (3,)`` oriented away from the origin
    (``d > 0``) and the distance ``d`` (metres) of the origin (the camera centre) from it."""
    P = np.asarray(points, dtype=float)
    c = P.mean(axis=0)
    _, _, Vt = np.linalg.svd(P - c)
    N = Vt[2]
    d = float(N @ c)
    if d < 0:
        N, d = -N, -d
    return N, d
