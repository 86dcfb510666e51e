"""Unified central camera model (Geyer–Daniilidis / Mei convention), batch-first.

A point ``X = (X, Y, Z)`` in the camera frame projects to the normalised point
``m = (X / (Z + ξ‖X‖), Y / (Z + ξ‖X‖))`` (Tahri eq. 1) and to pixels ``p = K m`` with
``K = [[fx, skew, cx], [0, fy, cy], [0, 0, 1]]``. Lifting inverts it onto the unit sphere
(Tahri eq. 2): with ``r² = x² + y²``, ``γ = (ξ + √(1 + (1 − ξ²) r²)) / (1 + r²)`` and
``Xs = (γx, γy, γ − ξ)``.

ξ = 0 is a perspective camera, ξ = 1 a parabolic mirror, 0 < ξ < 1 hyperbolic or elliptic
mirrors and ξ > 1 fisheye lenses. Benhimane–Malis write the same model with the sphere's
z axis flipped; :meth:`UnifiedCamera.from_mirror` converts their Table I into this one
(:mod:`omniservo.cameras.mirrors`).

Lens distortion is OpenCV's ``cv2.omnidir`` (Mei's) radial–tangential model
(:mod:`omniservo.cameras.distortion`), applied between the model's normalised point ``m`` and
the pixels: ``p = K m_d``. Throughout the library "normalised points" ``m`` are the undistorted
model coordinates (the interaction matrices are written in them); only
:meth:`UnifiedCamera.to_pixels` and :meth:`UnifiedCamera.normalize` cross the distortion. A
polynomial distortion folds over once ``det(dm_d/dm)`` vanishes; the valid region is then also
limited to the disc ``‖m‖ < distortion_radius`` on which the map is one-to-one (a point beyond
it would land on the pixel of another ray).

Visibility (:meth:`UnifiedCamera.visible`) is the conjunction of

- the model's one-to-one region on the sphere: ``z_s > −min(ξ, 1/ξ)`` (``Z > 0`` for ξ = 0);
  for ξ > 1 the map folds at ``z_s = −1/ξ``, the image circle of radius ``1/√(ξ² − 1)``;
- the optional field-of-view cone ``angle(Xs, +z) ≤ max_angle_deg`` (a mirror's rim, a lens);
- with distortion, the disc ``‖m‖ < distortion_radius`` of the normalised plane;
- the image bounds ``0 ≤ u < width``, ``0 ≤ v < height`` when they are given.

Projection and lifting run for every point, trial and iteration of a simulation, so each is
one compiled loop (Numba) over the flattened batch.

Its compiled parts are in :mod:`omniservo.cameras.projection`, its Jacobians in
:mod:`omniservo.cameras.jacobians`, the distortion polynomial and the mirror presets in theirs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray

from omniservo.arrays import as_points
from omniservo.cameras import jacobians
from omniservo.cameras import params as layout
from omniservo.cameras.distortion import (
    distort_points,
    distortion_jacobian,
    fold_radius,
    undistort_points,
)
from omniservo.cameras.mirrors import MirrorKind, unified_from_mirror
from omniservo.cameras.projection import (
    lift_kernel,
    observe_kernel,
    project_kernel,
)
from omniservo.noise import Noise
from omniservo.observation import FeatureSet, Observation

Array = NDArray[np.float64]


def _finite(name: str, value: object) -> None:
    """Refuse ``value`` unless it is a finite real number (Python or NumPy; not a bool)."""
    if (
        isinstance(value, (bool, np.bool_))
        or not isinstance(value, (int, float, np.integer, np.floating))
        or not math.isfinite(value)
    ):
        raise ValueError(f"{name}: expected a finite number, got {value!r}")


_NO_NOISE = np.empty((0, 0, 2))

MAX_IMAGE_SIDE_PX = 1_000_000
"""Largest accepted ``width`` and ``height`` (pixels): beyond any sensor, and the size of a
rendered or tracked image stays allocatable."""


@dataclass(frozen=True)
class UnifiedCamera:
    """A central camera of the unified model.

    Parameters are pixels (``fx``, ``fy``, ``cx``, ``cy``, ``skew``), the dimensionless
    mirror/lens parameter ``xi`` ≥ 0, the image size in pixels (``None``: unbounded), an
    optional field-of-view limit ``max_angle_deg`` measured from the optical axis (+z) and the
    dimensionless distortion coefficients ``k1, k2`` (radial) and ``p1, p2`` (tangential) of
    ``cv2.omnidir`` (its ``D = (k1, k2, p1, p2)``; all zero: no distortion).

    A distortion may fold over inside the image (strong barrel distortion at the corners of
    a wide image): such coefficients are accepted, and the pixels beyond the fold's image are
    simply not liftable, as the corners outside a fisheye's image circle are.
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
    k1: float = 0.0
    k2: float = 0.0
    p1: float = 0.0
    p2: float = 0.0

    def __post_init__(self) -> None:
        for name in ("fx", "fy", "cx", "cy", "xi", "skew", "k1", "k2", "p1", "p2"):
            _finite(name, getattr(self, name))
        if self.fx <= 0 or self.fy <= 0:
            raise ValueError(f"fx, fy: expected positive focal lengths in pixels, got {self.fx}, {self.fy}")
        if self.xi < 0:
            raise ValueError(f"xi: expected xi >= 0, got {self.xi}")
        for name in ("width", "height"):
            value = getattr(self, name)
            if value is None:
                continue
            if (
                isinstance(value, (bool, np.bool_))
                or not isinstance(value, (int, np.integer))
                or not 0 < value <= MAX_IMAGE_SIDE_PX
            ):
                shown = repr(value) if len(repr(value)) <= 40 else repr(value)[:39] + "…"
                raise ValueError(
                    f"{name}: expected a positive integer number of pixels up to {MAX_IMAGE_SIDE_PX}, "
                    f"got {shown} ({type(value).__name__})"
                )
            if isinstance(value, np.integer):
                object.__setattr__(self, name, int(value))
        for name in ("fx", "fy", "cx", "cy", "xi", "skew", "max_angle_deg", "k1", "k2", "p1", "p2"):
            value = getattr(self, name)
            if isinstance(value, (np.integer, np.floating)):  # NumPy scalars stored as Python floats
                object.__setattr__(self, name, float(value))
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
        """A catadioptric camera from the mirror's physical parameters (Benhimane–Malis Table I,
        :func:`~omniservo.cameras.mirrors.unified_from_mirror`).

        ``p`` (metres) is the mirror parameter (semi-latus rectum / 2), ``d`` (metres) the
        distance between the foci (hyperbolic, elliptic; a parabola, whose camera is
        orthographic, has none: ``ValueError`` if given). ``f`` is the camera's focal length in
        pixels (for a parabola its magnification in pixels per metre), ``aspect`` the ratio r of
        eq. (4) and ``skew`` the dimensionless s of eq. (4). Table I gives ξ and η; K has
        ``fx = f|η|``, ``fy = f|η| r``, ``skew = −f|η| s`` (the image flip below negates the
        skew term).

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
        mm = unified_from_mirror(mirror, p, f, d=d, aspect=aspect, skew=skew)
        if mm.max_angle_deg is not None:
            given = kw.get("max_angle_deg")
            cone = mm.max_angle_deg
            kw["max_angle_deg"] = cone if given is None else min(float(given), cone)  # type: ignore[arg-type]
        return cls(mm.fx, mm.fy, cx, cy, xi=mm.xi, skew=mm.skew, **kw)  # type: ignore[arg-type]

    # ----------------------------------------------------------------- intrinsics
    @cached_property
    def K(self) -> Array:
        """The 3×3 intrinsic matrix (pixels)."""
        return np.array([[self.fx, self.skew, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @cached_property
    def K_inv(self) -> Array:
        """Inverse of :attr:`K`."""
        return np.asarray(np.linalg.inv(self.K), dtype=np.float64)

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

    @property
    def distortion(self) -> tuple[float, float, float, float]:
        """``(k1, k2, p1, p2)``, OpenCV's ``D`` of ``cv2.omnidir``."""
        return (float(self.k1), float(self.k2), float(self.p1), float(self.p2))

    @property
    def has_distortion(self) -> bool:
        """Whether any distortion coefficient is non-zero."""
        return any(c != 0.0 for c in self.distortion)

    @cached_property
    def distortion_radius(self) -> float:
        """Radius of the centred disc of the normalised plane on which the distortion is one-to-one.

        The largest ``R`` with ``det(dm_d/dm) > 0`` for every ``‖m‖ < R`` (``inf`` without
        distortion or when it never folds, e.g. ``k1, k2 ≥ 0`` and no tangential terms). For
        radial distortion alone it is the first positive root of ``1 + 3 k1 r² + 5 k2 r⁴``.
        """
        if not self.has_distortion:
            return math.inf
        return fold_radius(self.distortion)

    @property
    def valid_radius(self) -> float:
        """Radius of the valid region in the normalised plane: the smaller of
        :attr:`max_image_radius` and :attr:`distortion_radius` (``inf`` if unbounded)."""
        return min(self.max_image_radius, self.distortion_radius)

    # ----------------------------------------------------------------- projection
    def distort(self, m: ArrayLike) -> Array:
        """Distorted normalised points ``m_d: (..., 2)`` of undistorted ones ``m: (..., 2)``."""
        m = as_points("m", m, 2)
        if not self.has_distortion:
            return m.copy()
        return distort_points(m, self.distortion)

    def undistort(self, m_d: ArrayLike) -> Array:
        """Undistorted normalised points ``m: (..., 2)`` of distorted ones ``m_d: (..., 2)``.

        Damped Newton's method (compiled) inside the disc ``‖m‖ <`` :attr:`distortion_radius`
        on which the distortion is one-to-one; NaN where it does not converge (no preimage in
        that disc). A converged point may still lie outside a fisheye's image circle
        (:attr:`max_image_radius`): see :meth:`liftable`.
        """
        m_d = as_points("m_d", m_d, 2)
        if not self.has_distortion:
            return m_d.copy()
        return undistort_points(m_d, self.distortion, self.distortion_radius)

    def jacobian_distortion(self, m: ArrayLike) -> Array:
        """``dm_d/dm: (..., 2, 2)`` of the distortion at undistorted normalised points ``m: (..., 2)``."""
        return distortion_jacobian(as_points("m", m, 2), self.distortion)

    def to_pixels(self, m: ArrayLike) -> Array:
        """Pixels ``(..., 2)`` of (undistorted) normalised points ``m: (..., 2)``: ``p = K distort(m)``."""
        m = as_points("m", m, 2)
        if self.has_distortion:
            m = self.distort(m)
        u = self.fx * m[..., 0] + self.skew * m[..., 1] + self.cx
        v = self.fy * m[..., 1] + self.cy
        return np.stack([u, v], -1)

    def normalize(self, uv: ArrayLike) -> Array:
        """(Undistorted) normalised points ``m = undistort(K⁻¹ p): (..., 2)`` of pixels ``uv: (..., 2)``.

        With distortion, NaN where the undistortion does not converge (see :meth:`undistort`).
        """
        uv = as_points("uv", uv, 2)
        y = (uv[..., 1] - self.cy) / self.fy
        x = (uv[..., 0] - self.cx - self.skew * y) / self.fx
        m = np.stack([x, y], -1)
        return self.undistort(m) if self.has_distortion else m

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
                self.valid_radius,
                *self.distortion,
                1.0 if self.has_distortion else 0.0,
                self.distortion_radius,
            ]
        )

    @cached_property
    def _params_normalized(self) -> Array:
        """Kernel parameters with ``K = I`` and no distortion: the lift of normalised points
        (still limited to :attr:`valid_radius`)."""
        prm = self.params.copy()
        prm[[layout.FX, layout.FY, layout.CX, layout.CY, layout.SKEW]] = [1.0, 1.0, 0.0, 0.0, 0.0]
        prm[[layout.K1, layout.K2, layout.P1, layout.P2, layout.DIST]] = 0.0
        return prm

    def _project(self, X: ArrayLike) -> tuple[Array, Array, NDArray[np.bool_]]:
        X = as_points("X", X, 3)
        flat = np.ascontiguousarray(X.reshape(-1, 3))
        m = np.empty((flat.shape[0], 2))
        uv = np.empty((flat.shape[0], 2))
        vis = np.empty(flat.shape[0], dtype=bool)
        project_kernel(flat, self.params, m, uv, vis)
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
        uv = as_points("uv", uv, 2)
        ok = np.asarray(np.isfinite(uv).all(axis=-1))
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
        uv = as_points("m" if normalized else "uv", uv, 2)
        flat = np.ascontiguousarray(uv.reshape(-1, 2))
        m = np.empty((flat.shape[0], 2))
        Xs = np.empty((flat.shape[0], 3))
        ok = np.empty(flat.shape[0], dtype=bool)
        lift_kernel(flat, self._params_normalized if normalized else self.params, m, Xs, ok)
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
        """``dm/dX: (..., N, 2, 3)`` of the normalised projection at ``X: (..., N, 3)``
        (:func:`~omniservo.cameras.jacobians.jacobian_normalized`)."""
        return jacobians.jacobian_normalized(X, self.xi)

    def jacobian_project(self, X: ArrayLike) -> Array:
        """``d(uv)/dX: (..., N, 2, 3)`` (pixels per metre) at camera-frame points ``X``
        (:func:`~omniservo.cameras.jacobians.jacobian_project`)."""
        return jacobians.jacobian_project(X, self.xi, self.fx, self.fy, self.skew, self.distortion)

    def jacobian_lift_normalized(self, m: ArrayLike) -> Array:
        """``dXs/dm: (..., N, 3, 2)``, Tahri eq. (47)–(48)
        (:func:`~omniservo.cameras.jacobians.jacobian_lift_normalized`)."""
        return jacobians.jacobian_lift_normalized(m, self.xi)

    def jacobian_lift(self, uv: ArrayLike) -> Array:
        """``dXs/d(uv): (..., N, 3, 2)`` (per pixel), Tahri eq. (49)
        (:func:`~omniservo.cameras.jacobians.jacobian_lift`)."""
        return jacobians.jacobian_lift(self.normalize(uv), self.xi, self.K_inv, self.distortion)

    # ----------------------------------------------------------------- as a sensor
    @property
    def cameras(self) -> tuple[UnifiedCamera, ...]:
        """The camera itself: a central camera is a sensor of one camera
        (:class:`~omniservo.cameras.sensor.Sensor`)."""
        return (self,)

    @property
    def rMc(self) -> Array:
        """The camera frame is the sensor frame: ``(1, 4, 4)`` identity."""
        return np.eye(4)[None]

    def features(self, wMs: ArrayLike, points_w: ArrayLike) -> FeatureSet:
        """Every target point ``points_w: (N, 3)``, in order (whatever the pose ``wMs``)."""
        return FeatureSet.points(np.asarray(points_w).shape[0])

    def observe(
        self,
        wMs: ArrayLike,
        points_w: ArrayLike,
        features: FeatureSet | None = None,
        noise: Noise | None = None,
        trials: NDArray[np.int64] | None = None,
        k: int = 0,
    ) -> Observation:
        """Observe ``points_w: (N, 3)`` (world, metres) from camera poses ``wMs: (B, 4, 4)``
        (one compiled pass; :class:`~omniservo.cameras.sensor.Sensor`; the features are all the
        points).

        With ``noise`` and ``trials``, ``σ_pixel`` × a standard normal (drawn for ``trials`` at
        iteration ``k``) is added to each pixel. A point is visible when its true projection is
        valid and inside the image and, with noise, its measured pixel is still inside the
        image; in every case the measured pixel must lift to the sphere. Each point's
        ``margin`` is that of its true projection (:mod:`omniservo.cameras.edge`).
        """
        wMc = np.ascontiguousarray(as_points("wMs", wMs, 4))
        if wMc.ndim != 3 or wMc.shape[1] != 4:
            raise ValueError(f"wMs: expected camera poses of shape (B, 4, 4), got shape {wMc.shape}")
        P = np.ascontiguousarray(as_points("points_w", points_w, 3))
        if P.ndim != 2:
            raise ValueError(f"points_w: expected target points of shape (N, 3), got shape {P.shape}")
        B, N = wMc.shape[0], P.shape[0]
        uv, m, rays = np.empty((B, N, 2)), np.empty((B, N, 2)), np.empty((B, N, 3))
        rho, vis, margin = np.empty((B, N)), np.empty((B, N), dtype=bool), np.empty((B, N))
        nz = _NO_NOISE
        if noise is not None and trials is not None and noise.pixel > 0.0:
            nz = np.ascontiguousarray(noise.pixel * noise.normals(trials, k, (N, 2)))
        observe_kernel(wMc, P, self.params, nz, uv, m, rays, rho, vis, margin)
        return Observation.central(uv, m, rays, rho, vis, margin)

    # ----------------------------------------------------------------- drawing aids
    def border(self, samples: int = 361) -> Array | None:
        """Pixels ``(samples, 2)`` of the boundary of the valid region, or None if unbounded.

        The circle ``‖m‖ =`` :attr:`valid_radius` of the normalised plane through the
        distortion and K (with distortion the curve need not be a conic).
        """
        r = self.valid_radius
        if not math.isfinite(r):
            return None
        a = np.linspace(0.0, 2.0 * math.pi, samples)
        return self.to_pixels(np.stack([r * np.cos(a), r * np.sin(a)], -1))
