"""Tahri–Araujo–Chaumette's translation features on the sphere: invariants to rotations built from
pairs and triangles of points (cos α, d, 1/d, weighted 1/d, 1/√Δ) and their interaction matrices.

Every function works on unit viewing rays ``s: (..., N, 3)`` (camera frame, any central camera)
and, for the interaction matrices, the ranges ``rho: (..., N)`` (metres, ρ = ‖X‖). Leading batch
axes broadcast; float64 throughout. Nothing here raises or returns NaN for degenerate geometry:
the features come with a validity mask and whatever is not valid is returned as zeros. The
rotation vector of the same paper is in :mod:`omniservo.features.rotation_vector`.

Conventions (DESIGN §4). The twist ``[v, ω]`` is the camera's, in the current camera frame, and a
ray moves as ``ṡ = ((s sᵀ − I)/ρ) v + [s]× ω`` (Tahri eq. 74, whose printed form lost the 1/ρ
and the cross-product bracket).

**Translation invariants (Sec. 3.2).** For every pair i < j (:func:`pair_indices`):
``cos_alpha = sᵢᵀ sⱼ``, ``d = ‖sᵢ − sⱼ‖`` (= √(2 − 2 cos α), eq. 37, computed as a chord to keep
its relative precision for close points), ``inv_d = 1/d`` and ``weighted_inv_d = wᵢⱼ/d`` with
``wᵢⱼ = 1/‖J_{s*ᵢⱼ/p*}‖`` (eq. 51–52, :func:`pair_weights`); for every triangle i < j < k
(:func:`triangle_indices`) ``area = 1/√Δ`` with Δ the area of the planar triangle of the three
points on the sphere, ``Δ = ½ ‖(sⱼ − sᵢ) × (s_k − sᵢ)‖`` (eq. 36). Each is a function of the
rays' mutual angles only, so its rotational interaction columns are exactly zero and are
returned as such. Entries whose derivative is undefined (``d ≤ PAIR_TOL`` for the distance
features, ``Δ ≤ AREA_TOL``, an undefined weight, a non-finite ray or a non-positive range) are
invalid (:func:`translation_valid`) and zero.

Every pair or triangle of every trial is evaluated at each iteration of a simulation, so the
values, the interaction rows and the validity come from one compiled loop (Numba) over the
flattened batch (:func:`translation_invariants`), like the camera's projection: NumPy temporaries
for M = N(N−1)(N−2)/6 triangles per trial made that memory-bound.
"""

from __future__ import annotations

import math
from functools import lru_cache
from itertools import combinations
from typing import Literal, NamedTuple, Protocol

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from omniservo._batch import batch_kernel, chunk_range

Array = NDArray[np.float64]
TranslationKind = Literal["cos_alpha", "d", "inv_d", "weighted_inv_d", "area"]
TRANSLATION_KINDS: tuple[TranslationKind, ...] = ("cos_alpha", "d", "inv_d", "weighted_inv_d", "area")

PAIR_TOL = 1e-8
"""A pair is invalid for ``d``, ``inv_d`` and ``weighted_inv_d`` where its chord ``d`` is at most this."""
AREA_TOL = 1e-16
"""A triangle is invalid for ``area`` where Δ is at most this (edges of ~1e-8)."""
WEIGHT_TOL = 1e-9
"""A weight is undefined where ``‖J_{s*ᵢⱼ/p*}‖ d³`` is at most this fraction of ``‖J_i‖ + ‖J_j‖``
(the two rays are antipodal: 1/d is then stationary and eq. 51 vanishes)."""


class LiftingCamera(Protocol):
    """What :func:`pair_weights` needs of a camera (e.g. :class:`~omniservo.cameras.UnifiedCamera`)."""

    def lift(self, uv: ArrayLike) -> Array:
        """Unit rays ``(..., N, 3)`` of pixels ``(..., N, 2)``."""
        ...

    def jacobian_lift(self, uv: ArrayLike) -> Array:
        """``dXs/d(uv): (..., N, 3, 2)`` per pixel."""
        ...


def _rays(s: ArrayLike, name: str = "s") -> Array:
    s = np.asarray(s, dtype=float)
    if s.ndim < 2 or s.shape[-1] != 3:
        raise ValueError(f"{name}: expected rays of shape (..., N, 3), got {s.shape}")
    return s


# ----------------------------------------------------------------------------- pairs and triangles
@lru_cache(maxsize=64)
def _pairs(n: int) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    i, j = np.triu_indices(n, 1)
    i.flags.writeable = False
    j.flags.writeable = False
    return i, j


@lru_cache(maxsize=64)
def _triangles(n: int) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.intp]]:
    t = np.array(list(combinations(range(n), 3)), dtype=np.intp).reshape(-1, 3)
    out = (t[:, 0].copy(), t[:, 1].copy(), t[:, 2].copy())
    for a in out:
        a.flags.writeable = False
    return out


def pair_indices(n: int) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """Indices ``(i, j)`` of the ``M = N(N−1)/2`` pairs i < j, in row-major (lexicographic) order."""
    return _pairs(int(n))


def triangle_indices(n: int) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.intp]]:
    """Indices ``(i, j, k)`` of the ``M = N(N−1)(N−2)/6`` triangles i < j < k, lexicographic."""
    return _triangles(int(n))


def feature_count(kind: TranslationKind, n: int) -> int:
    """M, the number of features of ``kind`` for N points."""
    _check_kind(kind)
    return len(triangle_indices(n)[0]) if kind == "area" else len(pair_indices(n)[0])


def _check_kind(kind: str) -> None:
    if kind not in TRANSLATION_KINDS:
        raise ValueError(f"kind: expected one of {', '.join(TRANSLATION_KINDS)}, got {kind!r}")


def pair_weights(camera: LiftingCamera, uv_star: ArrayLike) -> Array:
    """Weights ``wᵢⱼ = 1/‖J_{s*ᵢⱼ/p*}‖: (..., M)`` (pixels) of ``weighted_inv_d`` (eq. 46–52).

    ``uv_star: (..., N, 2)`` are the desired pixels; the rays ``s* = camera.lift(uv*)`` and the
    lift Jacobians ``Jᵢ = camera.jacobian_lift(uv*ᵢ)`` (3×2, per pixel: eq. 47–49, any ξ) give
    the row ``J_{s*ᵢⱼ/p*} = [s*ⱼᵀ Jᵢ, s*ᵢᵀ Jⱼ]/d*³`` (1×4) of eq. (51) — the derivative of 1/d*ᵢⱼ
    with respect to the four pixel coordinates. For a single row the spectral and Frobenius norms
    coincide (its Euclidean norm), so the choice of matrix norm does not arise. The weight is 0
    (and ``weighted_inv_d`` invalid) where a pixel does not lift, ``d* ≤ PAIR_TOL`` or the row
    vanishes (antipodal rays, :data:`WEIGHT_TOL`).
    """
    uv = np.asarray(uv_star, dtype=float)
    if uv.ndim < 2 or uv.shape[-1] != 2:
        raise ValueError(f"uv_star: expected pixels of shape (..., N, 2), got {uv.shape}")
    S = np.asarray(camera.lift(uv), dtype=float)
    J = np.asarray(camera.jacobian_lift(uv), dtype=float)
    ok_pt = np.isfinite(S).all(-1) & np.isfinite(J).all(axis=(-2, -1))
    S = np.where(ok_pt[..., None], S, 0.0)
    J = np.where(ok_pt[..., None, None], J, 0.0)
    i, j = pair_indices(uv.shape[-2])
    si, sj = S[..., i, :], S[..., j, :]
    gi = (sj[..., None, :] @ J[..., i, :, :])[..., 0, :]  # s*ⱼᵀ Jᵢ: (..., M, 2)
    gj = (si[..., None, :] @ J[..., j, :, :])[..., 0, :]
    row = np.sqrt((gi * gi).sum(-1) + (gj * gj).sum(-1))  # ‖J_{s*ᵢⱼ/p*}‖ d*³
    d = np.linalg.norm(si - sj, axis=-1)
    scale = np.linalg.norm(J[..., i, :, :], axis=(-2, -1)) + np.linalg.norm(J[..., j, :, :], axis=(-2, -1))
    ok = ok_pt[..., i] & ok_pt[..., j] & (d > PAIR_TOL) & (row > WEIGHT_TOL * scale)
    return np.where(ok, d**3 / np.where(ok, row, 1.0), 0.0)


# ----------------------------------------------------------------------------- features
class TranslationInvariants(NamedTuple):
    """The features of one kind, their interaction matrix and validity, from one kernel pass.

    ``s: (..., M)`` the features (:func:`translation_features`, which do not depend on the ranges:
    zero only where the feature itself is undefined); ``L: (..., M, 6)`` their interaction matrix
    (:func:`translation_interaction`, columns v, ω); ``valid: (..., M)`` the entries whose feature
    and interaction row are both defined (:func:`translation_valid` with the ranges: a range that
    is not positive and finite invalidates the rows of its point). ``L`` is zero where ``valid``
    is false.
    """

    s: Array
    L: Array
    valid: NDArray[np.bool_]


_KIND_CODE = {"cos_alpha": 0, "d": 1, "inv_d": 2, "weighted_inv_d": 3}


@numba.njit(cache=True, inline="always")
def _finite3(x: float, y: float, z: float) -> bool:  # pragma: no cover - compiled
    return math.isfinite(x) and math.isfinite(y) and math.isfinite(z)


@numba.njit(cache=True, inline="always")
def _usable_range(r: float, use_rho: bool) -> bool:  # pragma: no cover - compiled
    return (not use_rho) or (math.isfinite(r) and r > 0.0)


@batch_kernel
def _pairs_kernel(
    s: Array,
    rho: Array,
    w: Array,
    pi: NDArray[np.intp],
    pj: NDArray[np.intp],
    kind: int,
    use_rho: bool,
    pair_tol: float,
    value: Array,
    L: Array,
    valid: NDArray[np.bool_],
    nchunks: int,
) -> None:  # pragma: no cover - compiled
    for chunk in numba.prange(nchunks):
        for b in chunk_range(chunk, nchunks, s.shape[0]):
            for m in range(pi.shape[0]):
                i, j = pi[m], pj[m]
                ax, ay, az = s[b, i, 0], s[b, i, 1], s[b, i, 2]
                bx, by, bz = s[b, j, 0], s[b, j, 1], s[b, j, 2]
                ri, rj = rho[b, i], rho[b, j]
                value[b, m] = 0.0
                valid[b, m] = False
                for k in range(6):
                    L[b, m, k] = 0.0
                if not (_finite3(ax, ay, az) and _finite3(bx, by, bz)):
                    continue
                c = ax * bx + ay * by + az * bz
                dx, dy, dz = ax - bx, ay - by, az - bz
                d = math.sqrt(dx * dx + dy * dy + dz * dz)
                if kind == 0:
                    f, fac = c, 1.0
                elif not d > pair_tol:
                    continue
                elif kind == 1:
                    f, fac = d, -1.0 / d
                elif kind == 2:
                    f, fac = 1.0 / d, 1.0 / (d * d * d)
                else:
                    wt = w[b, m]
                    if not (math.isfinite(wt) and wt > 0.0):
                        continue
                    f, fac = wt / d, wt / (d * d * d)
                value[b, m] = f
                if not (_usable_range(ri, use_rho) and _usable_range(rj, use_rho)):
                    continue
                valid[b, m] = True
                # L_c = (c/ρᵢ − 1/ρⱼ) sᵢᵀ + (c/ρⱼ − 1/ρᵢ) sⱼᵀ, scaled by d(f)/d(cos α)
                iri, irj = 1.0 / ri, 1.0 / rj
                gi, gj = fac * (c * iri - irj), fac * (c * irj - iri)
                L[b, m, 0] = gi * ax + gj * bx
                L[b, m, 1] = gi * ay + gj * by
                L[b, m, 2] = gi * az + gj * bz


@numba.njit(cache=True, inline="always")
def _area_vertex(
    px: float,
    py: float,
    pz: float,
    ux: float,
    uy: float,
    uz: float,
    nx: float,
    ny: float,
    nz: float,
    ir: float,
) -> tuple[float, float, float]:  # pragma: no cover - compiled
    """``((gᵀp) p − g)/ρ_p`` with ``g = ½ u × n̂`` (``u`` the opposite edge, see the docstring)."""
    gx, gy, gz = 0.5 * (uy * nz - uz * ny), 0.5 * (uz * nx - ux * nz), 0.5 * (ux * ny - uy * nx)
    gp = gx * px + gy * py + gz * pz
    return (gp * px - gx) * ir, (gp * py - gy) * ir, (gp * pz - gz) * ir


@batch_kernel
def _triangles_kernel(
    s: Array,
    rho: Array,
    ti: NDArray[np.intp],
    tj: NDArray[np.intp],
    tk: NDArray[np.intp],
    use_rho: bool,
    area_tol: float,
    value: Array,
    L: Array,
    valid: NDArray[np.bool_],
    nchunks: int,
) -> None:  # pragma: no cover - compiled
    for chunk in numba.prange(nchunks):
        for b in chunk_range(chunk, nchunks, s.shape[0]):
            for m in range(ti.shape[0]):
                i, j, k = ti[m], tj[m], tk[m]
                ax, ay, az = s[b, i, 0], s[b, i, 1], s[b, i, 2]
                bx, by, bz = s[b, j, 0], s[b, j, 1], s[b, j, 2]
                cx, cy, cz = s[b, k, 0], s[b, k, 1], s[b, k, 2]
                value[b, m] = 0.0
                valid[b, m] = False
                for q in range(6):
                    L[b, m, q] = 0.0
                if not (_finite3(ax, ay, az) and _finite3(bx, by, bz) and _finite3(cx, cy, cz)):
                    continue
                e1x, e1y, e1z = bx - ax, by - ay, bz - az
                e2x, e2y, e2z = cx - ax, cy - ay, cz - az
                nx, ny, nz = e1y * e2z - e1z * e2y, e1z * e2x - e1x * e2z, e1x * e2y - e1y * e2x
                nn = math.sqrt(nx * nx + ny * ny + nz * nz)
                area = 0.5 * nn
                if not area > area_tol:
                    continue
                value[b, m] = 1.0 / math.sqrt(area)
                ri, rj, rk = rho[b, i], rho[b, j], rho[b, k]
                if not (
                    _usable_range(ri, use_rho) and _usable_range(rj, use_rho) and _usable_range(rk, use_rho)
                ):
                    continue
                valid[b, m] = True
                nx, ny, nz = nx / nn, ny / nn, nz / nn
                fa = _area_vertex(ax, ay, az, bx - cx, by - cy, bz - cz, nx, ny, nz, 1.0 / ri)
                fb = _area_vertex(bx, by, bz, cx - ax, cy - ay, cz - az, nx, ny, nz, 1.0 / rj)
                fc = _area_vertex(cx, cy, cz, ax - bx, ay - by, az - bz, nx, ny, nz, 1.0 / rk)
                fac = -0.5 / (area * math.sqrt(area))
                L[b, m, 0] = fac * (fa[0] + fb[0] + fc[0])
                L[b, m, 1] = fac * (fa[1] + fb[1] + fc[1])
                L[b, m, 2] = fac * (fa[2] + fb[2] + fc[2])


def _weights(camera: LiftingCamera | None, uv_star: ArrayLike | None, weights: ArrayLike | None) -> Array:
    if weights is not None:
        return np.asarray(weights, dtype=float)
    if camera is None or uv_star is None:
        raise ValueError("weighted_inv_d: give `weights`, or `camera` and the desired pixels `uv_star`")
    return pair_weights(camera, uv_star)


def _evaluate(
    kind: TranslationKind,
    s: ArrayLike,
    rho: ArrayLike | None,
    camera: LiftingCamera | None,
    uv_star: ArrayLike | None,
    weights: ArrayLike | None,
) -> TranslationInvariants:
    """The one kernel pass of :func:`translation_invariants`. The features do not depend on the
    ranges; without ``rho`` the ranges are 1 and ``valid`` is the features' validity alone."""
    _check_kind(kind)
    S = _rays(s)
    N = S.shape[-2]
    M = feature_count(kind, N)
    shapes = [S.shape[:-2]]
    if rho is not None:
        rho = np.asarray(rho, dtype=float)
        rho = np.full(N, float(rho)) if rho.ndim == 0 else rho
        shapes.append(rho.shape[:-1])
    w = None
    if kind == "weighted_inv_d":
        w = _weights(camera, uv_star, weights)
        shapes.append(w.shape[:-1] if w.ndim else ())
    batch = np.broadcast_shapes(*shapes)
    B = math.prod(batch)

    def flat(x: Array, tail: tuple[int, ...]) -> Array:
        return np.ascontiguousarray(np.broadcast_to(x, batch + tail), dtype=float).reshape((B, *tail))

    S_flat = flat(S, (N, 3))
    rho_flat = flat(rho, (N,)) if rho is not None else np.ones((B, N))
    value, L, valid = np.empty((B, M)), np.empty((B, M, 6)), np.empty((B, M), dtype=bool)
    if kind == "area":
        ti, tj, tk = triangle_indices(N)
        _triangles_kernel(S_flat, rho_flat, ti, tj, tk, rho is not None, AREA_TOL, value, L, valid)
    else:
        pi, pj = pair_indices(N)
        w_flat = flat(w, (M,)) if w is not None else np.ones((B, M))
        code = _KIND_CODE[kind]
        _pairs_kernel(S_flat, rho_flat, w_flat, pi, pj, code, rho is not None, PAIR_TOL, value, L, valid)
    return TranslationInvariants(
        value.reshape(batch + (M,)), L.reshape(batch + (M, 6)), valid.reshape(batch + (M,))
    )


def translation_features(
    kind: TranslationKind,
    s: ArrayLike,
    *,
    camera: LiftingCamera | None = None,
    uv_star: ArrayLike | None = None,
    weights: ArrayLike | None = None,
) -> Array:
    """Rotation invariants ``(..., M)`` of the rays ``s: (..., N, 3)`` (Sec. 3.2).

    ``kind``: ``cos_alpha`` = sᵢᵀsⱼ, ``d`` = ‖sᵢ − sⱼ‖ (eq. 37), ``inv_d`` = 1/d,
    ``weighted_inv_d`` = wᵢⱼ/d (eq. 52; ``weights`` from :func:`pair_weights`, or ``camera`` and
    the desired pixels ``uv_star`` to compute them) over the pairs of :func:`pair_indices`; and
    ``area`` = 1/√Δ over the triangles of :func:`triangle_indices`, Δ = ½‖(sⱼ − sᵢ) × (s_k − sᵢ)‖
    the area of the planar triangle with the three points on the unit sphere as vertices (eq. 36).
    Dimensionless (``weighted_inv_d``: pixels). Invalid entries (:func:`translation_valid`) are 0.
    """
    return _evaluate(kind, s, None, camera, uv_star, weights).s


def translation_valid(
    kind: TranslationKind,
    s: ArrayLike,
    rho: ArrayLike | None = None,
    *,
    camera: LiftingCamera | None = None,
    uv_star: ArrayLike | None = None,
    weights: ArrayLike | None = None,
) -> NDArray[np.bool_]:
    """Mask ``(..., M)`` of the features (and interaction rows, if ``rho`` is given) that are defined.

    Invalid: a non-finite ray; for ``d``, ``inv_d``, ``weighted_inv_d`` a chord ``d ≤ PAIR_TOL``
    (coincident points: 1/d and the derivative of d are undefined); for ``weighted_inv_d`` an
    undefined weight; for ``area`` ``Δ ≤ AREA_TOL`` (two vertices coincide — three distinct points
    of a sphere are never collinear); with ``rho``, a range that is not positive and finite.
    """
    return _evaluate(kind, s, rho, camera, uv_star, weights).valid


def translation_interaction(
    kind: TranslationKind,
    s: ArrayLike,
    rho: ArrayLike,
    *,
    camera: LiftingCamera | None = None,
    uv_star: ArrayLike | None = None,
    weights: ArrayLike | None = None,
) -> Array:
    """Interaction matrix ``(..., M, 6)`` of :func:`translation_features` (columns v, ω).

    ``rho: (..., N)`` are the ranges (metres). The ω columns are exactly zero: each invariant is
    a function of the rays' mutual angles, which a rotation of the camera (ṡᵢ = [sᵢ]× ω, the same
    infinitesimal rotation of every ray) leaves unchanged. The v columns, from
    ``ṡᵢ = ((sᵢsᵢᵀ − I)/ρᵢ) v``:

    - ``cos_alpha`` (eq. 39–41): ``L_c = (c/ρᵢ − 1/ρⱼ) sᵢᵀ + (c/ρⱼ − 1/ρᵢ) sⱼᵀ``, c = cos αᵢⱼ;
    - ``d``: ``−L_c/d``; ``inv_d``: ``L_c/d³``; ``weighted_inv_d``: ``wᵢⱼ L_c/d³`` (eq. 52, the
      weight being a constant of the desired pose);
    - ``area`` (derived here). With ``n = (sⱼ − sᵢ) × (s_k − sᵢ) = sᵢ×sⱼ + sⱼ×s_k + s_k×sᵢ`` and
      ``Δ = ½‖n‖``, ``dΔ = ½ n̂ᵀ dn``; the terms of n holding sᵢ are ``sᵢ × (sⱼ − s_k)``, and
      ``n̂ᵀ(dsᵢ × (sⱼ − s_k)) = dsᵢᵀ((sⱼ − s_k) × n̂)``, so ``∂Δ/∂sᵢ = ½ (sⱼ − s_k) × n̂`` and
      cyclically (``½ (s_k − sᵢ) × n̂`` for sⱼ, ``½ (sᵢ − sⱼ) × n̂`` for s_k). Hence
      ``L_Δ = Σ_p ((g_pᵀ s_p) s_p − g_p)ᵀ/ρ_p`` with ``g_p = ∂Δ/∂s_p``, and for ``s_Δ = Δ^(−1/2)``
      ``L = −½ Δ^(−3/2) L_Δ``.

    Invalid rows (:func:`translation_valid` with ``rho``) are zero.
    """
    return _evaluate(kind, s, rho, camera, uv_star, weights).L


def translation_invariants(
    kind: TranslationKind,
    rays: ArrayLike,
    rho: ArrayLike,
    weights: ArrayLike | None = None,
    *,
    camera: LiftingCamera | None = None,
    uv_star: ArrayLike | None = None,
) -> TranslationInvariants:
    """:func:`translation_features`, :func:`translation_interaction` and :func:`translation_valid`
    (with the ranges) of the rays ``rays: (..., N, 3)`` at once, from one kernel pass.

    ``rho: (..., N)`` the ranges (metres); ``weights: (..., M)`` (``weighted_inv_d`` only, from
    :func:`pair_weights`, or ``camera`` and the desired pixels ``uv_star`` to compute them). Each
    field equals the result of its own function (``valid`` that of ``translation_valid(kind, rays,
    rho)``), bit for bit, over the batch shape common to ``rays``, ``rho`` and ``weights``.
    """
    return _evaluate(kind, rays, rho, camera, uv_star, weights)
