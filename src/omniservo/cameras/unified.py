"""Unified central camera model (Geyer–Daniilidis / Mei convention), batch-first.

A point ``X = (X, Y, Z)`` in the camera frame projects to the normalised point
``m = (X / (Z + ξ‖X‖), Y / (Z + ξ‖X‖))`` (Tahri eq. 1) and to pixels ``p = K m`` with
``K = [[fx, skew, cx], [0, fy, cy], [0, 0, 1]]``. Lifting inverts it onto the unit sphere
(Tahri eq. 2): with ``r² = x² + y²``, ``γ = (ξ + √(1 + (1 − ξ²) r²)) / (1 + r²)`` and
``Xs = (γx, γy, γ − ξ)``.

ξ = 0 is a perspective camera, ξ = 1 a parabolic mirror, 0 < ξ < 1 hyperbolic or elliptic
mirrors and ξ > 1 fisheye lenses. Benhimane–Malis write the same model with the sphere's
z axis flipped; :meth:`UnifiedCamera.from_mirror` converts their Table I into this one.

Visibility (:meth:`UnifiedCamera.visible`) is the conjunction of
- the model's one-to-one region on the sphere: ``z_s > −min(ξ, 1/ξ)`` (``Z > 0`` for ξ = 0);
  for ξ > 1 the map folds at ``z_s = −1/ξ``, the image circle of radius ``1/√(ξ² − 1)``;
- the optional field-of-view cone ``angle(Xs, +z) ≤ max_angle_deg`` (a mirror's rim, a lens);
- the image bounds ``0 ≤ u < width``, ``0 ≤ v < height`` when they are given.

Projection and lifting run for every point, trial and iteration of a simulation, so each is
one compiled loop (Numba) over the flattened batch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import Literal

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from omniservo._batch import batch_kernel, chunk_range

Array = NDArray[np.float64]
MirrorKind = Literal["parabolic", "hyperbolic", "elliptic"]


# Camera parameters passed to the kernels, in this order.
_FX, _FY, _CX, _CY, _SKEW, _XI, _MINZ, _COSMAX, _W, _H, _RMAX = range(11)


@numba.njit(cache=True, inline="always")
def in_image_one(u: float, v: float, prm: Array) -> bool:
    """Whether pixel ``(u, v)`` lies in ``[0, width) × [0, height)``, an unbounded side (``inf``)
    accepting any finite value (compiled helper)."""  # pragma: no cover
    inside_u = (0.0 <= u < prm[_W]) if prm[_W] < math.inf else math.isfinite(u)
    inside_v = (0.0 <= v < prm[_H]) if prm[_H] < math.inf else math.isfinite(v)
    return inside_u and inside_v


@numba.njit(cache=True, inline="always")
def project_one(x: float, y: float, z: float, prm: Array) -> tuple[bool, float, float, float, float, bool]:
    """One point through the model: ``(valid, mx, my, u, v, visible)`` (compiled helper).

    ``valid``: inside the one-to-one region and the field-of-view cone; ``visible``: also
    inside the image. Invalid points give NaN coordinates.
    """  # pragma: no cover - compiled
    rho = math.sqrt(x * x + y * y + z * z)
    if not (rho > 0.0 and z > prm[_MINZ] * rho and z >= prm[_COSMAX] * rho):
        return False, np.nan, np.nan, np.nan, np.nan, False
    den = z + prm[_XI] * rho
    mx, my = x / den, y / den
    u = prm[_FX] * mx + prm[_SKEW] * my + prm[_CX]
    v = prm[_FY] * my + prm[_CY]
    return True, mx, my, u, v, in_image_one(u, v, prm)


@numba.njit(cache=True, inline="always")
def lift_one(u: float, v: float, prm: Array) -> tuple[float, float, float, float, float, bool]:
    """One pixel onto the sphere: ``(mx, my, Xs_x, Xs_y, Xs_z, liftable)`` (compiled helper)."""
    xi = prm[_XI]
    y = (v - prm[_CY]) / prm[_FY]
    x = (u - prm[_CX] - prm[_SKEW] * y) / prm[_FX]
    r2 = x * x + y * y
    disc = 1.0 + (1.0 - xi * xi) * r2
    ok = math.sqrt(r2) < prm[_RMAX]  # False for NaN
    if not disc >= 0.0:
        return x, y, np.nan, np.nan, np.nan, False
    gamma = (xi + math.sqrt(disc)) / (1.0 + r2)
    return x, y, gamma * x, gamma * y, gamma - xi, ok


@batch_kernel
def _project_kernel(
    X: Array, prm: Array, m: Array, uv: Array, vis: Array, nchunks: int
) -> None:  # pragma: no cover
    for chunk in numba.prange(nchunks):
        for k in chunk_range(chunk, nchunks, X.shape[0]):
            _, m[k, 0], m[k, 1], uv[k, 0], uv[k, 1], vis[k] = project_one(X[k, 0], X[k, 1], X[k, 2], prm)


@batch_kernel
def _lift_kernel(
    uv: Array, prm: Array, m: Array, Xs: Array, ok: Array, nchunks: int
) -> None:  # pragma: no cover
    for chunk in numba.prange(nchunks):
        for k in chunk_range(chunk, nchunks, uv.shape[0]):
            m[k, 0], m[k, 1], Xs[k, 0], Xs[k, 1], Xs[k, 2], ok[k] = lift_one(uv[k, 0], uv[k, 1], prm)


def _finite(name: str, value: float) -> None:
    if not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{name}: expected a finite number, got {value!r}")


@dataclass(frozen=True)
class UnifiedCamera:
    """A central camera of the unified model.

    Parameters are pixels (``fx``, ``fy``, ``cx``, ``cy``, ``skew``), the dimensionless
    mirror/lens parameter ``xi`` ≥ 0, the image size in pixels (``None``: unbounded) and an
    optional field-of-view limit ``max_angle_deg`` measured from the optical axis (+z).
    """

    fx: float
    fy: float
    cx: float
    cy: float
    xi: float = 0.0
    skew: float = 0.0
    width: int | None = None
    height: int | None = None
    max_angle_deg: float | None = None

    def __post_init__(self) -> None:
        for name in ("fx", "fy", "cx", "cy", "xi", "skew"):
            _finite(name, getattr(self, name))
        if self.fx <= 0 or self.fy <= 0:
            raise ValueError(f"fx, fy: expected positive focal lengths in pixels, got {self.fx}, {self.fy}")
        if self.xi < 0:
            raise ValueError(f"xi: expected xi >= 0, got {self.xi}")
        for name in ("width", "height"):
            value = getattr(self, name)
            if value is not None and (not isinstance(value, int) or isinstance(value, bool) or value <= 0):
                raise ValueError(f"{name}: expected a positive integer number of pixels, got {value!r}")
        if self.max_angle_deg is not None:
            _finite("max_angle_deg", self.max_angle_deg)
            if not 0.0 < self.max_angle_deg <= 180.0:
                raise ValueError(f"max_angle_deg: expected a value in (0, 180], got {self.max_angle_deg}")

    # ----------------------------------------------------------------- constructors
    @classmethod
    def perspective(cls, fx: float, fy: float, cx: float, cy: float, **kw: object) -> UnifiedCamera:
        """A pinhole camera (ξ = 0)."""
        return cls(fx, fy, cx, cy, xi=0.0, **kw)  # type: ignore[arg-type]

    @classmethod
    def fisheye(cls, fx: float, fy: float, cx: float, cy: float, xi: float, **kw: object) -> UnifiedCamera:
        """A fisheye lens in the unified model (ξ > 1, Tahri Sec. 4.0.2)."""
        if not xi > 1.0:
            raise ValueError(f"xi: a fisheye needs xi > 1, got {xi}")
        return cls(fx, fy, cx, cy, xi=xi, **kw)  # type: ignore[arg-type]

    @classmethod
    def from_mirror(
        cls,
        mirror: MirrorKind,
        p: float,
        f: float,
        cx: float,
        cy: float,
        d: float | None = None,
        aspect: float = 1.0,
        skew: float = 0.0,
        **kw: object,
    ) -> UnifiedCamera:
        """A catadioptric camera from the mirror's physical parameters (Benhimane–Malis Table I).

        ``p`` (metres) is the mirror parameter (semi-latus rectum / 2), ``d`` (metres) the
        distance between the foci (hyperbolic, elliptic; not used for a parabola, whose
        camera is orthographic). ``f`` is the camera's focal length in pixels (for a parabola
        its magnification in pixels per metre), ``aspect`` the ratio r of eq. (4) and ``skew``
        the dimensionless s of eq. (4). Table I gives ξ and η; K has ``fx = f|η|``,
        ``fy = f|η| r``, ``skew = −f|η| s`` (the image flip below negates the skew term).

        Frame: the model's camera frame has its origin at the mirror's inner focus (the
        single viewpoint) and its z axis along the mirror frame's −z, from the mirror towards
        the real camera: Table I's mirror frame, in which the real camera looks up +z,
        rotated by π about x (parabolic, hyperbolic) or about y (elliptic, whose light
        crosses the focus before it reflects, flipping the image once more). The sign of η
        and the mirror's image flip are absorbed in that rotation: the model's pixels equal
        the real camera's with the v axis reversed about ``cy``.

        Field of view: a hyperbolic mirror reflects only the lines of sight that meet its
        sheet, those within ``arccos(−2a/d)`` of the model's z axis; that cone is applied
        (or ``max_angle_deg``, if narrower).
        """
        _finite("p", p)
        if p <= 0:
            raise ValueError(f"p: expected a positive mirror parameter in metres, got {p}")
        if mirror == "parabolic":
            xi, eta = 1.0, 2.0 * p
        elif mirror in ("hyperbolic", "elliptic"):
            if d is None:
                raise ValueError(f"d: the {mirror} mirror needs d, the distance between its foci (m)")
            _finite("d", d)
            if d <= 0:
                raise ValueError(f"d: expected a positive distance in metres, got {d}")
            root = math.sqrt(d * d + 4.0 * p * p)
            xi, eta = d / root, 2.0 * p / root
            if mirror == "hyperbolic":
                two_a = root - 2.0 * p  # Table I: a = (√(d² + 4p²) − 2p)/2
                cone = math.degrees(math.acos(-two_a / d))
                given = kw.get("max_angle_deg")
                kw["max_angle_deg"] = cone if given is None else min(float(given), cone)  # type: ignore[arg-type]
        else:
            raise ValueError(f"mirror: expected 'parabolic', 'hyperbolic' or 'elliptic', got {mirror!r}")
        focal = f * eta
        return cls(focal, focal * aspect, cx, cy, xi=xi, skew=-focal * skew, **kw)  # type: ignore[arg-type]

    # ----------------------------------------------------------------- intrinsics
    @cached_property
    def K(self) -> Array:
        """The 3×3 intrinsic matrix (pixels)."""
        return np.array([[self.fx, self.skew, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @cached_property
    def K_inv(self) -> Array:
        """Inverse of :attr:`K`."""
        return np.linalg.inv(self.K)

    @property
    def min_z_s(self) -> float:
        """Lower bound of the one-to-one region on the sphere: visible rays have ``z_s >`` this."""
        if self.xi == 0.0:
            return 0.0
        return -min(self.xi, 1.0 / self.xi)

    @property
    def max_image_radius(self) -> float:
        """Radius of the valid region in the normalised plane (``inf`` if unbounded).

        The image radius of a ray at angle φ from the axis is ``sin φ/(cos φ + ξ)``: it grows
        with φ up to the fold ``cos φ = −1/ξ`` for ξ > 1 (radius ``1/√(ξ² − 1)``) and without
        bound towards ``cos φ = −ξ`` for ξ ≤ 1; the ``max_angle_deg`` cone may cut it earlier.
        """
        fold = math.inf if self.xi <= 1.0 else 1.0 / math.sqrt(self.xi**2 - 1.0)
        if self.max_angle_deg is None or self.max_angle_deg >= 180.0:
            return fold
        a = math.radians(self.max_angle_deg)
        if self.xi > 1.0 and math.cos(a) <= -1.0 / self.xi:
            return fold
        denom = math.cos(a) + self.xi
        return math.sin(a) / denom if denom > 0 else math.inf

    # ----------------------------------------------------------------- projection
    def to_pixels(self, m: ArrayLike) -> Array:
        """Pixels ``(..., 2)`` of normalised points ``m: (..., 2)`` (``p = K m``)."""
        m = np.asarray(m, dtype=float)
        u = self.fx * m[..., 0] + self.skew * m[..., 1] + self.cx
        v = self.fy * m[..., 1] + self.cy
        return np.stack([u, v], -1)

    def normalize(self, uv: ArrayLike) -> Array:
        """Normalised points ``m = K⁻¹ p: (..., 2)`` of pixels ``uv: (..., 2)``."""
        uv = np.asarray(uv, dtype=float)
        y = (uv[..., 1] - self.cy) / self.fy
        x = (uv[..., 0] - self.cx - self.skew * y) / self.fx
        return np.stack([x, y], -1)

    @cached_property
    def params(self) -> Array:
        """The parameter vector of the compiled helpers :func:`project_one`, :func:`lift_one`."""
        cos_max = -2.0 if self.max_angle_deg is None else math.cos(math.radians(self.max_angle_deg))
        return np.array(
            [
                self.fx,
                self.fy,
                self.cx,
                self.cy,
                self.skew,
                self.xi,
                self.min_z_s,
                cos_max,
                math.inf if self.width is None else float(self.width),
                math.inf if self.height is None else float(self.height),
                self.max_image_radius,
            ]
        )

    @cached_property
    def _params_normalized(self) -> Array:
        """Kernel parameters with ``K = I``: the lift of normalised points."""
        prm = self.params.copy()
        prm[[_FX, _FY, _CX, _CY, _SKEW]] = [1.0, 1.0, 0.0, 0.0, 0.0]
        return prm

    def _project(self, X: ArrayLike) -> tuple[Array, Array, NDArray[np.bool_]]:
        X = np.asarray(X, dtype=float)
        flat = np.ascontiguousarray(X.reshape(-1, 3))
        m = np.empty((flat.shape[0], 2))
        uv = np.empty((flat.shape[0], 2))
        vis = np.empty(flat.shape[0], dtype=bool)
        _project_kernel(flat, self.params, m, uv, vis)
        shape = X.shape[:-1]
        return m.reshape(shape + (2,)), uv.reshape(shape + (2,)), vis.reshape(shape)

    def project_normalized(self, X: ArrayLike) -> Array:
        """Normalised points ``m: (..., N, 2)`` of camera-frame points ``X: (..., N, 3)`` (metres).

        Outside the model's one-to-one region (and the ``max_angle_deg`` cone) the result is
        NaN; :meth:`visible` is the mask.
        """
        return self._project(X)[0]

    def project(self, X: ArrayLike) -> Array:
        """Pixels ``uv: (..., N, 2)`` of camera-frame points ``X: (..., N, 3)`` (metres).

        Points outside the model's one-to-one region give NaN; :meth:`visible` is the mask.
        """
        return self._project(X)[1]

    def project_visible(self, X: ArrayLike) -> tuple[Array, NDArray[np.bool_]]:
        """Pixels ``(..., N, 2)`` and the visibility mask ``(..., N)`` in one pass."""
        _, uv, vis = self._project(X)
        return uv, vis

    def in_image(self, uv: ArrayLike) -> NDArray[np.bool_]:
        """Mask ``(..., N)`` of pixels inside ``[0, width) × [0, height)`` (all true if unbounded)."""
        uv = np.asarray(uv, dtype=float)
        ok = np.isfinite(uv).all(axis=-1)
        if self.width is not None:
            ok &= (uv[..., 0] >= 0.0) & (uv[..., 0] < self.width)
        if self.height is not None:
            ok &= (uv[..., 1] >= 0.0) & (uv[..., 1] < self.height)
        return ok

    def visible(self, X: ArrayLike) -> NDArray[np.bool_]:
        """Visibility mask ``(..., N)`` of camera-frame points ``X: (..., N, 3)``."""
        return self._project(X)[2]

    # ----------------------------------------------------------------- lifting
    def _lift(self, uv: ArrayLike, normalized: bool = False) -> tuple[Array, Array, NDArray[np.bool_]]:
        uv = np.asarray(uv, dtype=float)
        flat = np.ascontiguousarray(uv.reshape(-1, 2))
        m = np.empty((flat.shape[0], 2))
        Xs = np.empty((flat.shape[0], 3))
        ok = np.empty(flat.shape[0], dtype=bool)
        _lift_kernel(flat, self._params_normalized if normalized else self.params, m, Xs, ok)
        shape = uv.shape[:-1]
        return m.reshape(shape + (2,)), Xs.reshape(shape + (3,)), ok.reshape(shape)

    def lift_normalized(self, m: ArrayLike) -> Array:
        """Unit vectors ``Xs: (..., N, 3)`` on the sphere of normalised points ``m: (..., N, 2)``.

        Points outside the image circle of a fisheye (ξ > 1) have no preimage: NaN, see
        :meth:`liftable`.
        """
        return self._lift(m, normalized=True)[1]

    def lift(self, uv: ArrayLike) -> Array:
        """Unit viewing rays ``Xs: (..., N, 3)`` (camera frame) of pixels ``uv: (..., N, 2)``."""
        return self._lift(uv)[1]

    def lift_measured(self, uv: ArrayLike) -> tuple[Array, Array, NDArray[np.bool_]]:
        """Normalised points ``(..., N, 2)``, rays ``(..., N, 3)`` and the :meth:`liftable`
        mask ``(..., N)`` of pixels ``uv: (..., N, 2)``, in one pass."""
        return self._lift(uv)

    def liftable(self, uv: ArrayLike) -> NDArray[np.bool_]:
        """Mask ``(..., N)`` of pixels that lift into the model's one-to-one region."""
        return self._lift(uv)[2]

    # ----------------------------------------------------------------- Jacobians
    def jacobian_normalized(self, X: ArrayLike) -> Array:
        """``dm/dX: (..., N, 2, 3)`` of the normalised projection at ``X: (..., N, 3)``."""
        X = np.asarray(X, dtype=float)
        rho = np.linalg.norm(X, axis=-1)
        den = X[..., 2] + self.xi * rho
        inv = 1.0 / den
        # d(den)/dX = ξ X/ρ + e_z
        dden = self.xi * X / rho[..., None]
        dden[..., 2] += 1.0
        mx = X[..., 0] * inv
        my = X[..., 1] * inv
        J = np.zeros(X.shape[:-1] + (2, 3))
        J[..., 0, :] = -(mx * inv)[..., None] * dden
        J[..., 1, :] = -(my * inv)[..., None] * dden
        J[..., 0, 0] += inv
        J[..., 1, 1] += inv
        return J

    def jacobian_project(self, X: ArrayLike) -> Array:
        """``d(uv)/dX: (..., N, 2, 3)`` (pixels per metre) at camera-frame points ``X``."""
        Jm = self.jacobian_normalized(X)
        out = np.empty_like(Jm)
        out[..., 0, :] = self.fx * Jm[..., 0, :] + self.skew * Jm[..., 1, :]
        out[..., 1, :] = self.fy * Jm[..., 1, :]
        return out

    def jacobian_lift_normalized(self, m: ArrayLike) -> Array:
        """``dXs/dm: (..., N, 3, 2)`` — the non-zero block of Tahri eq. (47)–(48).

        NaN where ``m`` has no preimage (outside a fisheye's image circle).
        """
        m = np.asarray(m, dtype=float)
        x, y = m[..., 0], m[..., 1]
        r2 = x * x + y * y
        disc = 1.0 + (1.0 - self.xi**2) * r2
        root = np.sqrt(np.where(disc >= 0.0, disc, np.nan))
        gamma = (self.xi + root) / (1.0 + r2)
        k = ((1.0 - self.xi**2) / root - 2.0 * gamma) / (1.0 + r2)
        gx, gy = k * x, k * y  # ∂γ/∂x, ∂γ/∂y (eq. 48)
        J = np.empty(m.shape[:-1] + (3, 2))
        J[..., 0, 0] = gamma + x * gx
        J[..., 0, 1] = x * gy
        J[..., 1, 0] = y * gx
        J[..., 1, 1] = gamma + y * gy
        J[..., 2, 0] = gx
        J[..., 2, 1] = gy
        return J

    def jacobian_lift(self, uv: ArrayLike) -> Array:
        """``dXs/d(uv): (..., N, 3, 2)`` (per pixel) — Tahri eq. (49): ``J_{Ps/m} K⁻¹``."""
        Jm = self.jacobian_lift_normalized(self.normalize(uv))
        Kinv = self.K_inv[:2, :2]
        return Jm @ Kinv

    # ----------------------------------------------------------------- drawing aids
    def border(self, samples: int = 361) -> Array | None:
        """Pixels ``(samples, 2)`` of the boundary of the valid region, or None if unbounded."""
        r = self.max_image_radius
        if not math.isfinite(r):
            return None
        a = np.linspace(0.0, 2.0 * math.pi, samples)
        return self.to_pixels(np.stack([r * np.cos(a), r * np.sin(a)], -1))
