"""Sub-pixel refinement of detected or tracked corners in the raw image (any central camera).

**Marker corners** (:func:`refine_quads`). A marker's side is a straight segment in space, so
its image lies on a great circle of the viewing sphere. For each side, edge points are
measured on intensity profiles across the side's predicted image, reaching half a module into
the black border and the white surround (the edge is where the profile's integral puts it, in
a window re-centred on it: unbiased for any symmetric blur and any sub-pixel phase); they are
lifted to rays (``camera.lift``), a plane through the centre is fitted to them, and each
corner is the intersection ray of its two sides' planes, projected back (``camera.project``).
Detection runs two passes, tracking one per frame. The whole refinement of a set of markers
is one compiled loop (:func:`_refine_quads_kernel`, through the camera model's own compiled
``project_one`` / ``lift_one``): it runs on every tracked frame.

**Checkerboard corners** (:func:`refine_saddles`) are saddle points, located without bias by
``cv2.cornerSubPix``.

Pixels follow OpenCV's convention (pixel centres at integer coordinates), the one of
:meth:`UnifiedCamera.project`.
"""

from __future__ import annotations

import math

import cv2
import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from omniservo.cameras.projection import lift_one, project_one
from omniservo.cameras.unified import UnifiedCamera

Array = NDArray[np.float64]
_SUBPIX = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 40, 1e-3)
_PROFILES = 16  # edge profiles per side
_STEPS = np.linspace(0.0, 1.0, _PROFILES)  # their positions along the side's inner part
_SAMPLES = 21  # samples per profile
_MIN_CONTRAST = 20.0  # grey levels between the dark and the light end of a profile
_MIN_EDGES = 5  # edge points a side needs for its plane


@numba.njit(cache=True, inline="always", error_model="numpy")
def _edge_offset(img, px, py, nx, ny, r, f, min_contrast):  # pragma: no cover - compiled
    """Sub-pixel offset ``(delta, valid)`` of a dark-to-light edge along one profile.

    ``img (h, w) uint8``; the profile runs from ``(px, py)`` (pixels) along the unit normal
    ``(nx, ny)`` (dark → light), sampled bilinearly at ``P = f.size`` points (``f``: scratch)
    over a window ``[c − r, c + r]`` re-centred on the current estimate ``c`` (start 0). With
    the window normalised by its end levels (dark 0, light 1) the edge is at
    ``e = c + r − ∫ f`` (trapezoid rule): exact for a step under any symmetric blur and for the
    box average over pixels whatever the edge's sub-pixel phase (the 50 % crossing of the
    interpolated profile is off by up to 0.08 px on sharp edges), once the window is centred
    on the edge, hence the iterations. ``valid``: inside the image, contrast at least
    ``min_contrast`` grey levels, the window crossing its mid level, converged within
    ``|e| < r``.
    """
    h, w = img.shape
    P = f.shape[0]
    step = 2.0 * r / (P - 1)
    c = 0.0
    ok = False
    for _ in range(5):
        ok = False
        # The samples lie on a segment, in order: inside the image if both ends are.
        t0, t1 = c - r, c - r + (P - 1) * step
        xa, ya, xb, yb = px + t0 * nx, py + t0 * ny, px + t1 * nx, py + t1 * ny
        if not (
            min(xa, xb) >= 0.0 and min(ya, yb) >= 0.0 and max(xa, xb) <= w - 1.0 and max(ya, yb) <= h - 1.0
        ):
            break
        for j in range(P):
            t = c - r + j * step
            x = px + t * nx
            y = py + t * ny
            x0 = min(int(x), w - 2)
            y0 = min(int(y), h - 2)
            fx = x - x0
            fy = y - y0
            top = img[y0, x0] * (1.0 - fx) + img[y0, x0 + 1] * fx
            bot = img[y0 + 1, x0] * (1.0 - fx) + img[y0 + 1, x0 + 1] * fx
            f[j] = top * (1.0 - fy) + bot * fy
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
    return (c, True) if ok else (0.0, False)


@numba.njit(cache=True, inline="always", error_model="numpy")
def _plane_normal(rays, valid, res, use, out):  # pragma: no cover - compiled
    """Unit normal ``out (3,)`` of the plane through the origin that best fits the valid rays
    ``rays (S, 3)`` (``valid (S,)``; ``res``, ``use``: scratch of S): least squares, then once
    more without the rays farther than 3 robust σ. The normal is the smallest eigenvector of
    ``C = Σ r rᵀ``, taken as the largest column of ``adj(C)`` and sharpened by one product
    with ``adj(C)`` (for rays near a plane ``adj(C) ≈ λ₂λ₃ n nᵀ``). Zero where fewer than 3
    rays are valid."""
    S = valid.shape[0]
    out[:] = 0.0
    for s in range(S):
        use[s] = valid[s]
    c = np.empty((3, 3))
    a = np.empty((3, 3))
    for _ in range(2):
        c[:] = 0.0
        cnt = 0
        for s in range(S):
            if use[s]:
                cnt += 1
                for i in range(3):
                    for j in range(3):
                        c[i, j] += rays[s, i] * rays[s, j]
        if cnt < 3:
            break
        for col in range(3):  # adjugate columns: cross products of the rows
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
        v = a @ a[:, best].copy()
        nv = np.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2)
        if not nv > 0.0:
            break
        v /= nv
        out[:] = v
        k = 0
        for s in range(S):
            if valid[s]:
                r = abs(rays[s, 0] * v[0] + rays[s, 1] * v[1] + rays[s, 2] * v[2])
                i = k  # insertion into the sorted res[:k]
                while i > 0 and res[i - 1] > r:
                    res[i] = res[i - 1]
                    i -= 1
                res[i] = r
                k += 1
        med = res[k // 2] if k % 2 else 0.5 * (res[k // 2 - 1] + res[k // 2])
        for s in range(S):
            r = abs(rays[s, 0] * v[0] + rays[s, 1] * v[1] + rays[s, 2] * v[2])
            use[s] = valid[s] and r <= 3.0 * 1.4826 * med + 1e-12


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _refine_quads_kernel(img, prm, Q, modules, passes, steps, out, good):  # pragma: no cover - compiled
    """``passes`` refinements of each marker ``Q[t] (4, 2)`` (raw pixels, corners in order
    around it) into ``out[t]``, with ``good[t]`` whether the last pass succeeded (else
    ``out[t]`` keeps the last accepted corners).

    Per side k (corner k to k + 1, their rays ``a``, ``b``): profiles at the points
    ``a + s (b − a)`` of the side's great circle, ``s`` spread by ``steps (S,)`` over the side
    less 1.5 px at each end, across the side's image (normal from the projections at
    ``s ± 0.01``, turned outwards, to the light surround), reaching ``clip(chord / (2 modules),
    1, 4)`` px; the edge points found are lifted and fitted by a plane; corner k is the
    intersection of the planes of sides k − 1 and k, projected. A pass is accepted when every
    side has at least ``_MIN_EDGES`` edge points and no corner moves by more than
    ``max(2, reach)`` px.
    """
    T = Q.shape[0]
    S = steps.shape[0]
    f = np.empty(_SAMPLES)
    rays = np.empty((4, 3))
    normals = np.empty((4, 3))
    edges = np.empty((S, 3))
    valid = np.empty(S, dtype=np.bool_)
    res = np.empty(S)
    use = np.empty(S, dtype=np.bool_)
    newq = np.empty((4, 2))
    arc = np.empty((3, 2))
    for t in range(T):
        q = Q[t].copy()
        ok_t = False
        for _ in range(passes):
            for k in range(4):
                _, _, rays[k, 0], rays[k, 1], rays[k, 2], _ = lift_one(q[k, 0], q[k, 1], prm)
            mx = 0.25 * (q[0, 0] + q[1, 0] + q[2, 0] + q[3, 0])
            my = 0.25 * (q[0, 1] + q[1, 1] + q[2, 1] + q[3, 1])
            enough = True
            reach_max = 0.0
            for k in range(4):
                k1 = (k + 1) % 4
                chord = math.sqrt((q[k1, 0] - q[k, 0]) ** 2 + (q[k1, 1] - q[k, 1]) ** 2)
                reach = min(max(0.5 * chord / modules, 1.0), 4.0)
                reach_max = max(reach_max, reach)
                s0 = min(1.5 / max(chord, 1e-9), 0.25)
                count = 0
                for j in range(S):
                    s = s0 + (1.0 - 2.0 * s0) * steps[j]
                    for i in range(3):
                        si = s + 0.01 * (i - 1)
                        x = si * (rays[k1, 0] - rays[k, 0]) + rays[k, 0]
                        y = si * (rays[k1, 1] - rays[k, 1]) + rays[k, 1]
                        z = si * (rays[k1, 2] - rays[k, 2]) + rays[k, 2]
                        _, _, arc[i, 0], arc[i, 1], _, _ = project_one(x, y, z, prm)
                    px, py = arc[1, 0], arc[1, 1]
                    nx, ny = arc[2, 1] - arc[0, 1], -(arc[2, 0] - arc[0, 0])
                    nn = math.sqrt(nx * nx + ny * ny)
                    nx, ny = nx / nn, ny / nn  # NaN for a degenerate side: no profile below
                    side = np.sign((px - mx) * nx + (py - my) * ny)  # outward, to the white
                    nx, ny = nx * side, ny * side
                    if not (math.isfinite(nx) and math.isfinite(ny)):
                        nx, ny = 0.0, 0.0
                    if not (math.isfinite(px) and math.isfinite(py)):
                        px, py = -1e9, -1e9
                    delta, ok = _edge_offset(img, px, py, nx, ny, reach, f, _MIN_CONTRAST)
                    _, _, ex, ey, ez, _ = lift_one(px + delta * nx, py + delta * ny, prm)
                    ok = ok and math.isfinite(ex) and math.isfinite(ey) and math.isfinite(ez)
                    valid[j] = ok
                    edges[j, 0], edges[j, 1], edges[j, 2] = (ex, ey, ez) if ok else (0.0, 0.0, 0.0)
                    count += ok
                _plane_normal(edges, valid, res, use, normals[k])
                enough = enough and count >= _MIN_EDGES
            moved = 0.0
            finite = True
            for k in range(4):
                m = normals[(k + 3) % 4]  # corner k: sides k − 1 and k
                n = normals[k]
                cx = m[1] * n[2] - m[2] * n[1]
                cy = m[2] * n[0] - m[0] * n[2]
                cz = m[0] * n[1] - m[1] * n[0]
                side = np.sign(cx * rays[k, 0] + cy * rays[k, 1] + cz * rays[k, 2])
                _, _, u, v, _, _ = project_one(cx * side, cy * side, cz * side, prm)
                newq[k, 0], newq[k, 1] = u, v
                finite = finite and math.isfinite(u) and math.isfinite(v)
                moved = max(moved, math.sqrt((u - q[k, 0]) ** 2 + (v - q[k, 1]) ** 2))
            ok_t = enough and finite and moved < max(2.0, reach_max)
            if ok_t:
                q[:] = newq
        out[t] = q
        good[t] = ok_t


def refine_quads(
    image: NDArray[np.uint8], camera: UnifiedCamera, quads: ArrayLike, modules: int, passes: int = 2
) -> tuple[Array, NDArray[np.bool_]]:
    """Sub-pixel corners of dark quadrilaterals on a light surround (marker borders).

    ``image (h, w) uint8``: the raw image; ``quads (T, 4, 2)``: approximate raw pixels of each
    marker's corners in order around it; ``modules``: modules (bit cells) across a marker, its
    one-module black border included, which sets how far each side's profiles reach: half a
    module of that side, so that they stay inside the border and the white surround. Returns
    the refined ``(T, 4, 2)`` and a mask ``(T,)`` of the markers whose last pass succeeded (the
    others keep their last accepted corners, the input if none). Method: module docstring.
    """
    Q = np.array(quads, dtype=float).reshape(-1, 4, 2)
    out = np.empty_like(Q)
    good = np.zeros(Q.shape[0], dtype=bool)
    if Q.shape[0]:
        img = np.ascontiguousarray(image, dtype=np.uint8)
        _refine_quads_kernel(img, camera.params, Q, float(modules), int(passes), _STEPS, out, good)
    return out, good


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
