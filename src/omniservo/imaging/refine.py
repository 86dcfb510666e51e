"""Sub-pixel refinement of detected or tracked corners in the raw image (any central camera).

**Marker corners** (:func:`refine_quads`). A marker's side is a straight segment in space, so
its image lies on a great circle of the viewing sphere. For each side, edge points are
measured on intensity profiles across the side's predicted image, reaching half a module into
the black border and the white surround (the edge is where the profile's integral puts it, in
a window re-centred on it: unbiased for any symmetric blur and any sub-pixel phase); they are
lifted to rays (``camera.lift``), a plane through the centre is fitted to them, and each
corner is the intersection ray of its two sides' planes, projected back (``camera.project``).
Detection runs two passes, tracking one per frame.

**Checkerboard corners** (:func:`refine_saddles`) are saddle points, located without bias by
``cv2.cornerSubPix``.

Pixels follow OpenCV's convention (pixel centres at integer coordinates), the one of
:meth:`UnifiedCamera.project`.
"""

from __future__ import annotations

import cv2
import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from omniservo.cameras.unified import UnifiedCamera

Array = NDArray[np.float64]
_SUBPIX = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 40, 1e-3)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _edge_offsets(img, p, n, reach, P, min_contrast):  # pragma: no cover - compiled
    """Sub-pixel edge offsets along profiles across dark-to-light edges.

    ``img (h, w) uint8``; profile k runs from ``p[k] (2,)`` (pixels) along the unit normal
    ``n[k]`` (dark → light), sampled bilinearly at ``P`` points over a window
    ``[c − r, c + r]``, ``r = reach[k]``, re-centred on the current estimate ``c`` (start 0).
    With the window normalised by its end levels (dark 0, light 1) the edge is at
    ``e = c + r − ∫ f`` (trapezoid rule): exact for a step under any symmetric blur and for the
    box average over pixels whatever the edge's sub-pixel phase (the 50 % crossing of the
    interpolated profile is off by up to 0.08 px on sharp edges), once the window is centred
    on the edge, hence the iterations. Returns ``delta (N,)`` and ``valid (N,)`` (inside the
    image, contrast at least ``min_contrast`` grey levels, the window crossing its mid level,
    converged within ``|e| < r``).
    """
    N = p.shape[0]
    h, w = img.shape
    delta = np.zeros(N)
    valid = np.zeros(N, dtype=np.bool_)
    f = np.empty(P)
    for k in range(N):
        r = reach[k]
        step = 2.0 * r / (P - 1)
        c = 0.0
        ok = False
        for _ in range(5):
            ok = False
            inside = True
            for j in range(P):
                t = c - r + j * step
                x = p[k, 0] + t * n[k, 0]
                y = p[k, 1] + t * n[k, 1]
                if not (x >= 0.0 and y >= 0.0 and x <= w - 1.0 and y <= h - 1.0):
                    inside = False
                    break
                x0 = min(int(x), w - 2)
                y0 = min(int(y), h - 2)
                fx = x - x0
                fy = y - y0
                top = img[y0, x0] * (1.0 - fx) + img[y0, x0 + 1] * fx
                bot = img[y0 + 1, x0] * (1.0 - fx) + img[y0 + 1, x0 + 1] * fx
                f[j] = top * (1.0 - fy) + bot * fy
            if not inside:
                break
            lo = (f[0] + f[1]) / 2.0
            hi = (f[P - 1] + f[P - 2]) / 2.0
            if not hi - lo >= min_contrast:
                break
            mid = 0.5 * (lo + hi)
            crosses = False
            area = 0.0
            for j in range(P - 1):
                if f[j] < mid <= f[j + 1]:
                    crosses = True
                area += 0.5 * (f[j] + f[j + 1] - 2.0 * lo) * step
            e = c + r - area / (hi - lo)
            if not (crosses and abs(e) < r):
                break
            ok = True
            moved = abs(e - c)
            c = e
            if moved < 1e-3:
                break
        if ok:
            delta[k] = c
            valid[k] = True
    return delta, valid


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _plane_normals(rays, valid):  # pragma: no cover - compiled
    """Unit normals ``(M, 3)`` of the planes through the origin that best fit the valid rays
    ``rays (M, S, 3)`` (``valid (M, S)``): least squares, then once more without the rays
    farther than 3 robust σ. The normal is the smallest eigenvector of ``C = Σ r rᵀ``, taken
    as the largest column of ``adj(C)`` and sharpened by one product with ``adj(C)`` (for rays
    near a plane ``adj(C) ≈ λ₂λ₃ n nᵀ``). Zero normal where fewer than 3 rays are valid."""
    M, S = valid.shape
    out = np.zeros((M, 3))
    res = np.empty(S)
    use = np.empty(S, dtype=np.bool_)
    for m in range(M):
        for s in range(S):
            use[s] = valid[m, s]
        for _ in range(2):
            c = np.zeros((3, 3))
            cnt = 0
            for s in range(S):
                if use[s]:
                    cnt += 1
                    for i in range(3):
                        for j in range(3):
                            c[i, j] += rays[m, s, i] * rays[m, s, j]
            if cnt < 3:
                break
            a = np.empty((3, 3))  # adjugate columns: cross products of the rows
            for col in range(3):
                r1 = c[(col + 1) % 3]
                r2 = c[(col + 2) % 3]
                a[0, col] = r1[1] * r2[2] - r1[2] * r2[1]
                a[1, col] = r1[2] * r2[0] - r1[0] * r2[2]
                a[2, col] = r1[0] * r2[1] - r1[1] * r2[0]
            best, bn = 0, -1.0
            for col in range(3):
                nn = a[0, col] ** 2 + a[1, col] ** 2 + a[2, col] ** 2
                if nn > bn:
                    best, bn = col, nn
            v = a[:, best].copy()
            v = a @ v
            nv = np.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2)
            if not nv > 0.0:
                break
            v /= nv
            out[m] = v
            k = 0
            for s in range(S):
                if valid[m, s]:
                    res[k] = abs(rays[m, s, 0] * v[0] + rays[m, s, 1] * v[1] + rays[m, s, 2] * v[2])
                    k += 1
            med = np.median(res[:k])
            for s in range(S):
                r = abs(rays[m, s, 0] * v[0] + rays[m, s, 1] * v[1] + rays[m, s, 2] * v[2])
                use[s] = valid[m, s] and r <= 3.0 * 1.4826 * med + 1e-12
    return out


def refine_quads(
    image: NDArray[np.uint8], camera: UnifiedCamera, quads: ArrayLike, modules: int, passes: int = 2
) -> tuple[Array, NDArray[np.bool_]]:
    """Sub-pixel corners of dark quadrilaterals on a light surround (marker borders).

    ``quads (T, 4, 2)``: approximate raw pixels of each marker's corners in order around it;
    ``modules``: modules (bit cells) across a marker, its one-module black border included,
    which sets how far each side's profiles reach: half a module of that side, so that they
    stay inside the border and the white surround. Returns the refined ``(T, 4, 2)`` and a
    mask ``(T,)`` of the markers whose refinement succeeded (the others keep their input).
    Method: module docstring.
    """
    Q = np.array(quads, dtype=float)
    T = Q.shape[0]
    ok_all = np.zeros(T, dtype=bool)
    if T == 0:
        return Q, ok_all
    S = 16
    for _ in range(passes):
        rays = camera.lift(Q)  # (T, 4, 3)
        a, b = rays, np.roll(rays, -1, axis=1)
        chord = np.linalg.norm(np.roll(Q, -1, axis=1) - Q, axis=-1)  # (T, 4) pixels
        reach = np.clip(0.5 * chord / modules, 1.0, 4.0)  # (T, 4)
        reach_s = np.repeat(reach.ravel(), S)
        s0 = np.minimum(1.5 / np.maximum(chord, 1e-9), 0.25)
        s = s0[..., None] + (1.0 - 2.0 * s0[..., None]) * np.linspace(0.0, 1.0, S)  # (T, 4, S)
        # Points of the side's great circle (linear interpolation of the end rays is on it).
        arc = (
            np.stack([s - 0.01, s, s + 0.01], -1)[..., None] * (b - a)[:, :, None, None, :]
            + a[:, :, None, None, :]
        )
        puv = camera.project(arc)  # (T, 4, S, 3, 2)
        p = puv[..., 1, :]
        tng = puv[..., 2, :] - puv[..., 0, :]
        n = np.stack([tng[..., 1], -tng[..., 0]], -1)
        with np.errstate(invalid="ignore", divide="ignore"):  # degenerate sides: NaN, masked below
            n /= np.linalg.norm(n, axis=-1, keepdims=True)
        n *= np.sign(((p - Q.mean(1)[:, None, None, :]) * n).sum(-1, keepdims=True))  # outward, to the white
        flat_p = np.ascontiguousarray(np.nan_to_num(p, nan=-1e9).reshape(-1, 2))
        flat_n = np.ascontiguousarray(np.nan_to_num(n, nan=0.0).reshape(-1, 2))
        delta, valid = _edge_offsets(image, flat_p, flat_n, reach_s, 21, 20.0)
        edge = flat_p + delta[:, None] * flat_n
        er = camera.lift(edge).reshape(T * 4, S, 3)
        valid = valid.reshape(T * 4, S) & np.isfinite(er).all(-1)
        normals = _plane_normals(np.nan_to_num(er), valid).reshape(T, 4, 3)
        corner = np.cross(np.roll(normals, 1, axis=1), normals)  # corner k: sides k−1 and k
        corner *= np.sign((corner * rays).sum(-1, keepdims=True))
        newQ = camera.project(corner)
        enough = (valid.reshape(T, 4, S).sum(-1) >= 5).all(-1)
        moved = np.linalg.norm(newQ - Q, axis=-1).max(-1)
        good = enough & np.isfinite(newQ).all((-1, -2)) & (moved < np.maximum(2.0, reach.max(-1)))
        Q = np.where(good[:, None, None], newQ, Q)
        ok_all = good
    return Q, ok_all


def refine_saddles(image: NDArray[np.uint8], corners: Array) -> Array:
    """Saddle-point refinement (``cv2.cornerSubPix``) of checkerboard corners ``(N, 2)`` (any
    subset of a board's corners, N ≥ 2) with a window of about a third of the square size,
    taken as the median distance from each corner to its nearest neighbour; corners that would
    move by more than the window keep their input."""
    d = np.linalg.norm(corners[:, None, :] - corners[None, :, :], axis=-1)
    np.fill_diagonal(d, np.inf)
    half = int(np.clip(round(0.3 * float(np.median(d.min(1)))), 2, 10))
    pts = corners.astype(np.float32).reshape(-1, 1, 2).copy()
    out = cv2.cornerSubPix(image, pts, (half, half), (-1, -1), _SUBPIX).reshape(-1, 2).astype(float)
    moved = np.linalg.norm(out - corners, axis=-1)
    return np.where((moved < half)[:, None], out, corners)
