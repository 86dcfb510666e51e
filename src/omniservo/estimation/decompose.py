"""Decomposition of a homography between two spheres into rotation, scaled translation and normal.

With ``cMc* = (R, t)`` and the plane ``Nᵀ X* = d*`` of the reference frame (unit normal ``N``,
distance ``d* > 0``), ``H = R + (t/d*) Nᵀ`` (Benhimane–Malis eq. 10 with ``n* = N/d*``;
Malis–Chaumette–Boudet 1999 eq. 5). Given H up to scale, this module returns ``R``, the scaled
translation ``t/d*`` and ``N``.

**Method** (the SVD method of Faugeras and Zhang, in the eigenvector form of Ma, Soatto,
Košecká and Sastry, *An Invitation to 3-D Vision*, Sec. 5.3.3). H is scaled to middle singular
value 1 (:func:`~omniservo.estimation.homography.normalize_homography`). With the eigenvalues
``σ₁² ≥ 1 ≥ σ₃²`` of ``HᵀH`` and their eigenvectors ``v₁, v₂, v₃``, the two unit vectors

    u± = (√(1 − σ₃²) v₁ ± √(σ₁² − 1) v₃) / √(σ₁² − σ₃²)

keep their length under H (as ``v₂`` does), so with ``U± = [v₂, u±, v₂ × u±]`` and
``W± = [H v₂, H u±, H v₂ × H u±]``: ``R = W± U±ᵀ``, ``N = v₂ × u±``, ``t/d* = (H − R) N``, and the
same rotation with ``(−N, −t/d*)``: four candidates.

**Choice among the candidates** (this module's rule, used by the 2½D and PBVS schemes):

1. *The side of the plane*: its points are in front of it in the reference view,
   ``Nᵀ Xs*ᵢ > 0`` (``n*ᵀ X* = 1`` with ``ρ* > 0``); the sign of each pair is the one for which
   the sum of the plane points' reference rays has ``Nᵀ Σ Xs*ᵢ > 0``. Two candidates remain.
2. *Visibility of every point*: in the reference view ``Nᵀ Xs*ᵢ > 0`` and in the current one
   ``(R N)ᵀ Xsᵢ > 0`` (the plane's normal there is ``R N`` and ``(R n*)ᵀ X = det H > 0`` on the
   plane). The candidates with the fewest violations are kept; this often removes the wrong one
   when the rays span a wide field, which an omnidirectional camera makes common. (Counting
   rather than requiring none keeps the choice defined near the goal under noise, where ``t``
   is at the noise level and the normal of either candidate is arbitrary, while their rotations
   agree to the noise level.)
3. *The desired normal*: of those, the one whose ``N`` is closest to a known normal ``n_hint``
   of the plane at the desired pose (2½D servoing assumes such a rough estimate; the schemes
   take it from the target geometry at the desired pose).

``AMBIGUOUS`` where two kept candidates with rotations more than :data:`DISTINCT_ANGLE` apart are
equally close to the hint (angles to it within :data:`AMBIGUITY_TOL`), or no hint is given;
``NOT_VISIBLE`` where every candidate puts more than half of the plane's points behind one of
the cameras (the data are not the views of a plane in front of both). Where
``σ₁² − σ₃² ≤ ROTATION_TOL`` the views are related by a pure rotation: ``R`` is the nearest
rotation to H, ``t = 0`` and ``N`` the hint (any plane fits).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np
from numpy.typing import ArrayLike, NDArray

from omniservo.geometry import rotation_angle

Array = NDArray[np.float64]

ROTATION_TOL = 1e-12
"""``σ₁² − σ₃²`` of the normalised H at or below which it is a pure rotation."""
AMBIGUITY_TOL = 1e-3
"""Two candidates are equally close to the hint when their normals' angles to it differ by less (rad)."""
DISTINCT_ANGLE = 1e-2
"""Two candidates count as one solution when their rotations are closer (rad): then either may
be taken (near the goal under noise they differ by the noise level)."""


class DecompositionStatus(IntEnum):
    """Why a decomposition is not to be used (one code per trial)."""

    OK = 0
    NOT_VISIBLE = 1
    AMBIGUOUS = 2


_MESSAGES = {
    DecompositionStatus.OK: "The homography was decomposed.",
    DecompositionStatus.NOT_VISIBLE: (
        "No decomposition of the homography puts the plane's points in front of both cameras"
    ),
    DecompositionStatus.AMBIGUOUS: (
        "The homography decomposition is ambiguous: two solutions with different rotations fit the "
        "visibility of the points and are equally close to the desired normal"
    ),
}


@dataclass(frozen=True)
class Decomposition:
    """The chosen solution per trial (flattened batch ``B``): ``R (B, 3, 3)`` = cRc*,
    ``t_scaled (B, 3)`` = ``t/d*`` (dimensionless), ``normal (B, 3)`` = unit ``N`` in the
    reference frame, ``status (B,)`` (:class:`DecompositionStatus`), ``candidates (B,)`` how many
    were kept by the visibility tests. Where the status is not OK, ``R = I`` and ``t_scaled = 0``."""

    R: Array
    t_scaled: Array
    normal: Array
    status: NDArray[np.int8]
    candidates: NDArray[np.int64]

    def message(self, b: int) -> str:
        """A sentence for trial ``b``'s status."""
        return _MESSAGES[DecompositionStatus(int(self.status[b]))] + "."


def homography_candidates(H: ArrayLike) -> tuple[Array, Array, Array, NDArray[np.bool_]]:
    """The four solutions of ``H: (B, 3, 3)`` (any scale, ``det H > 0``): rotations
    ``(B, 4, 3, 3)``, scaled translations ``(B, 4, 3)``, unit normals ``(B, 4, 3)`` and the
    pure-rotation flags ``(B,)`` (where set the four candidates are the nearest rotation to H
    with ``t = 0`` and a zero normal)."""
    Hm: Array = np.asarray(H, dtype=float)
    lam, V = np.linalg.eigh(np.swapaxes(Hm, -1, -2) @ Hm)  # ascending: σ₃², σ₂², σ₁²
    mid = np.where(lam[:, 1] > 0, lam[:, 1], 1.0)  # a rank-≤1 H has no decomposition: kept finite
    Hm = Hm / np.sqrt(mid)[:, None, None]
    lam = lam / mid[:, None]
    s3, s1 = np.minimum(lam[:, 0], 1.0), np.maximum(lam[:, 2], 1.0)
    rot = (s1 - s3) <= ROTATION_TOL
    v1, v2, v3 = V[:, :, 2], V[:, :, 1], V[:, :, 0]
    den = np.sqrt(np.where(rot, 1.0, s1 - s3))[:, None]
    a, b = np.sqrt(1.0 - s3)[:, None], np.sqrt(s1 - 1.0)[:, None]
    Rs, ts, ns = [], [], []
    for sign in (1.0, -1.0):
        u = (a * v1 + sign * b * v3) / den
        U = np.stack([v2, u, np.cross(v2, u)], axis=-1)
        Hv2, Hu = np.einsum("bij,bj->bi", Hm, v2), np.einsum("bij,bj->bi", Hm, u)
        W = np.stack([Hv2, Hu, np.cross(Hv2, Hu)], axis=-1)
        R = W @ np.swapaxes(U, -1, -2)
        N = np.cross(v2, u)
        t = np.einsum("bij,bj->bi", Hm - R, N)
        Rs += [R, R]
        ts += [t, -t]
        ns += [N, -N]
    R4, t4, n4 = np.stack(Rs, 1), np.stack(ts, 1), np.stack(ns, 1)
    if rot.any():
        Uh, _, Vt = np.linalg.svd(Hm[rot])
        D = np.ones((Uh.shape[0], 3))
        D[:, 2] = np.where(np.linalg.det(Uh @ Vt) < 0, -1.0, 1.0)
        Rr = np.einsum("bij,bj,bjk->bik", Uh, D, Vt)
        R4[rot] = Rr[:, None]
        t4[rot] = 0.0
        n4[rot] = 0.0
    return R4, t4, n4, rot


def decompose_homography(
    H: ArrayLike,
    Xs: ArrayLike,
    Xs_ref: ArrayLike,
    on_plane: ArrayLike,
    n_hint: ArrayLike | None = None,
) -> Decomposition:
    """Decompose ``H: (B, 3, 3)`` (``det H > 0``; any scale) and choose one solution by the rule
    of the module docstring.

    ``Xs: (B, N, 3)`` current rays, ``Xs_ref: (N, 3)`` or ``(B, N, 3)`` reference rays,
    ``on_plane: (B, N)`` or ``(N,)`` the usable points that lie on the plane (only they enter
    the visibility tests), ``n_hint: (3,)`` or ``(B, 3)`` the desired unit normal (reference
    frame) or None.
    """
    H = np.asarray(H, dtype=float)
    B = H.shape[0]
    x = np.asarray(Xs, dtype=float)
    xr = np.broadcast_to(np.asarray(Xs_ref, dtype=float), x.shape)
    mask = np.broadcast_to(np.asarray(on_plane, dtype=bool), x.shape[:-1])
    R4, t4, n4, rot = homography_candidates(H)
    ref_side = np.einsum("bkj,bnj->bkn", n4, xr)
    cur_side = np.einsum("bkij,bkj,bni->bkn", R4, n4, x)
    xbar = np.einsum("bn,bnj->bj", mask.astype(float), xr)
    facing = np.einsum("bkj,bj->bk", n4, xbar) > 0
    violations = (((ref_side <= 0) | (cur_side <= 0)) & mask[:, None, :]).sum(-1)
    eligible = facing & (2 * violations <= mask.sum(1)[:, None])
    fewest = violations == np.where(eligible, violations, np.iinfo(np.int64).max).min(1, keepdims=True)
    visible = (eligible & fewest) | rot[:, None]
    count = visible.sum(1)
    if n_hint is None:
        score = np.where(visible, 0.0, -np.inf)
        hint = np.zeros((B, 3))
    else:
        hint = np.broadcast_to(np.asarray(n_hint, dtype=float), (B, 3))
        hint = hint / np.maximum(np.linalg.norm(hint, axis=-1, keepdims=True), 1e-300)
        cos = np.clip(np.einsum("bkj,bj->bk", n4, hint), -1.0, 1.0)
        score = np.where(visible, -np.arccos(cos), -np.inf)  # minus the angle to the hint
    order = np.argsort(-score, axis=1, kind="stable")
    best, second = order[:, 0], order[:, 1]
    rows = np.arange(B)
    s_best, s_second = score[rows, best], score[rows, second]
    distinct = rotation_angle(np.swapaxes(R4[rows, best], -1, -2) @ R4[rows, second]) > DISTINCT_ANGLE
    two = np.isfinite(s_second)
    gap = s_best - np.where(two, s_second, 0.0)
    close = two & ((gap <= AMBIGUITY_TOL) if n_hint is not None else True)
    ambiguous = close & distinct & ~rot
    status = np.zeros(B, dtype=np.int8)
    status[ambiguous] = DecompositionStatus.AMBIGUOUS
    status[count == 0] = DecompositionStatus.NOT_VISIBLE
    R = R4[rows, best].copy()
    t = t4[rows, best].copy()
    normal = np.where(rot[:, None], hint, n4[rows, best])
    bad = status != DecompositionStatus.OK
    R[bad] = np.eye(3)
    t[bad] = 0.0
    return Decomposition(R, t, normal, status, count.astype(np.int64))
