"""Plücker viewing-ray features of generalised cameras (Comport, Mahony, Spindler 2011).

A feature is a viewing line in the rig frame, ``𝓛 = (q̂, q′)``: its unit direction and its
moment ``q′ = q̂ × A`` for any point ``A`` of the line (the ``q × P`` order of eq. 2's matrix,
eq. 3 and eq. 15). The task is ``e = 𝓛 − 𝓛*`` (eq. 12), all rays stacked, directions first:
``e = (q̂₀ … q̂_{F−1}, q′₀ … q′_{F−1}) − (…)*``.

**Interaction matrix, derived in this library's conventions.** The twist ``(v, ω)`` is the
rig's, in the rig frame, so a fixed world point moves in the rig frame as
``Ṗ = −v + [P]× ω``. For a line through a point ``A`` fixed on the rig, with range
``ρ = ‖P − A‖``, ``q̂ = (P − A)/ρ`` and ``P = A + ρ q̂``:

- ``dq̂/dt = π Ṗ / ρ = −π v / ρ + ([q̂]× + π [A]× / ρ) ω`` with ``π = I − q̂q̂ᵀ``
  (eq. 16–19), because ``π [q̂]× = [q̂]×``;
- ``dq′/dt = dq̂/dt × A = −[A]× dq̂/dt`` (eq. 21).

So ``L_q = [−π/ρ, [q̂]× + π[A]×/ρ]`` and ``L_q′ = −[A]× L_q``: the "known centre" case
(Sec. III-B.2–3) uses ``A = Pᶜ``, the camera centre. With ``A = 0`` it is the sphere-point
matrix (Tahri eq. 74), so a single camera at the rig origin gives sphere-point IBVS exactly.
Each ray constrains 2 DOF; three rays in general position reach rank 6.

**Generalised parametrisation** (Sec. III-B.4): the centre is not known; the line's point
nearest the rig origin, ``P⊥ = q′ × q̂``, takes its place. ``P⊥`` is not fixed on the rig —
it slides along the line as the line turns — so the kinematics gain a bias (eq. 29):
``d𝓛/dt = L(A = P⊥, ρ⊥) x + B`` with the signed range ``ρ⊥ = (P − P⊥)·q̂`` (``P`` may lie
behind ``P⊥``) and ``B = (−π Ṗ⊥/ρ⊥, [q̂]× Ṗ⊥ − [P⊥]× B_q)``, where ``B_q`` is the first half
of ``B``. Since ``P⊥ ⟂ q̂``, a moment block ``−[P⊥]× L_q`` has rank 1 here: with
``components = "moment"`` the generalised parametrisation needs at least six rays.

The paper's errata (eq. 2 vs its prose, 20, 22, 25, 27–29) are listed with their tests in
``docs/errata.md``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, NamedTuple

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from omniservo._batch import batch_kernel, chunk_range
from omniservo.features.feature import Evaluated
from omniservo.observation import Observation

Array = NDArray[np.float64]

MIN_DEPTH = 1e-9
"""Ranges along a line below this (metres) put the point at the line's anchor: ``L`` is unbounded."""
RANGE_FLOOR = 0.1
"""Default of :func:`model_ranges`: the generalised parametrisation's ranges are raised to this
fraction of the trial's median range."""
Components = Literal["both", "direction", "moment"]
Parametrisation = Literal["known-centre", "generalised"]


@numba.njit(cache=True, inline="always")
def ray_blocks_one(qx, qy, qz, ax, ay, az, rho, Lq, Lm):  # pragma: no cover - compiled
    """The blocks ``L_q``, ``L_q′`` ``(3, 6)`` of one line with unit direction ``q`` and anchor
    ``A`` at range ``rho`` (metres) (compiled helper of :func:`ray_blocks`)."""
    ir = 1.0 / rho
    # π[A]× = [A]× − q (qᵀ[A]×) and qᵀ[A]× = (q × A)ᵀ
    cx, cy, cz = qy * az - qz * ay, qz * ax - qx * az, qx * ay - qy * ax
    for i in range(3):
        qi = qx if i == 0 else (qy if i == 1 else qz)
        p0 = (1.0 if i == 0 else 0.0) - qi * qx
        p1 = (1.0 if i == 1 else 0.0) - qi * qy
        p2 = (1.0 if i == 2 else 0.0) - qi * qz
        Lq[i, 0], Lq[i, 1], Lq[i, 2] = -p0 * ir, -p1 * ir, -p2 * ir
        # row i of π[A]× (a) and of [q]× (s)
        a0 = (0.0, az, -ay)[i] - qi * cx
        a1 = (-az, 0.0, ax)[i] - qi * cy
        a2 = (ay, -ax, 0.0)[i] - qi * cz
        s0 = (0.0, qz, -qy)[i]
        s1 = (-qz, 0.0, qx)[i]
        s2 = (qy, -qx, 0.0)[i]
        Lq[i, 3], Lq[i, 4], Lq[i, 5] = s0 + a0 * ir, s1 + a1 * ir, s2 + a2 * ir
    # L_q′ = −[A]× L_q: each column l becomes l × A
    for c in range(6):
        lx, ly, lz = Lq[0, c], Lq[1, c], Lq[2, c]
        Lm[0, c] = ly * az - lz * ay
        Lm[1, c] = lz * ax - lx * az
        Lm[2, c] = lx * ay - ly * ax


@batch_kernel
def _ray_interaction_kernel(q: Array, A: Array, rho: Array, Lq: Array, Lm: Array, nchunks: int) -> None:
    for chunk in numba.prange(nchunks):  # pragma: no cover - compiled
        for k in chunk_range(chunk, nchunks, q.shape[0]):
            ray_blocks_one(q[k, 0], q[k, 1], q[k, 2], A[k, 0], A[k, 1], A[k, 2], rho[k], Lq[k], Lm[k])


def _flat(a: ArrayLike, tail: int) -> Array:
    return np.ascontiguousarray(np.asarray(a, dtype=float).reshape(-1, tail))


def ray_blocks(directions: ArrayLike, anchors: ArrayLike, depth: ArrayLike) -> tuple[Array, Array]:
    """Per-ray interaction blocks ``(L_q, L_q′)``, each ``(..., F, 3, 6)``.

    ``directions: (..., F, 3)`` unit directions q̂ (rig frame); ``anchors: (..., F, 3)`` the
    point ``A`` of each line the kinematics refer to (metres, rig frame: the centre ``Pᶜ`` or
    ``P⊥``); ``depth: (..., F)`` the range ``(P − A)·q̂`` of the point along the line (metres,
    signed; non-zero, or the blocks are infinite). See the module docstring.
    """
    q = np.asarray(directions, dtype=float)
    A = np.broadcast_to(np.asarray(anchors, dtype=float), q.shape)
    rho = np.broadcast_to(np.asarray(depth, dtype=float), q.shape[:-1])
    n = int(np.prod(q.shape[:-1]))
    Lq, Lm = np.empty((n, 3, 6)), np.empty((n, 3, 6))
    _ray_interaction_kernel(_flat(q, 3), _flat(A, 3), np.ascontiguousarray(rho.reshape(-1)), Lq, Lm)
    shape = q.shape[:-1] + (3, 6)
    return Lq.reshape(shape), Lm.reshape(shape)


def _select(direction: Array, moment: Array, components: Components, axis: int) -> Array:
    """The halves of a task quantity kept by ``components``, directions first along ``axis``."""
    if components == "direction":
        return direction
    if components == "moment":
        return moment
    return np.concatenate([direction, moment], axis=axis)


def stack(blocks: tuple[Array, Array], components: Components = "both") -> Array:
    """The stacked matrix ``(..., M, 6)`` of per-ray blocks ``(..., F, 3, k)``, directions first
    (``M = 6F`` for both components, ``3F`` for one)."""
    Lq, Lm = blocks
    flat = lambda L: L.reshape(L.shape[:-3] + (3 * L.shape[-3], L.shape[-1]))  # noqa: E731
    return _select(flat(Lq), flat(Lm), components, axis=-2)


def ray_interaction(
    directions: ArrayLike, anchors: ArrayLike, depth: ArrayLike, components: Components = "both"
) -> Array:
    """The stacked interaction matrix ``(..., M, 6)`` of ray features (eq. 19–21 derived in this
    library's conventions; shapes as in :func:`ray_blocks`)."""
    return stack(ray_blocks(directions, anchors, depth), components)


def closest_points(directions: ArrayLike, moments: ArrayLike) -> Array:
    """``P⊥ = q′ × q̂ (..., F, 3)``: the point nearest the rig origin of each line with unit
    ``directions`` and ``moments (..., F, 3)`` (metres; eq. 22 written for this library's
    moment order ``q′ = q̂ × P``)."""
    return np.cross(np.asarray(moments, dtype=float), np.asarray(directions, dtype=float))


def moments(directions: ArrayLike, points: ArrayLike) -> Array:
    """``q′ = q̂ × P (..., F, 3)`` of lines with unit ``directions (..., F, 3)`` through
    ``points (..., F, 3)`` (metres; eq. 3, 15)."""
    return np.cross(np.asarray(directions, dtype=float), np.asarray(points, dtype=float))


def model_ranges(depth: ArrayLike, floor: float = RANGE_FLOOR) -> Array:
    """The signed ranges ``(..., F)`` (metres) the generalised parametrisation's ``L`` and ``B``
    use for ranges ``depth: (..., F)`` from ``P⊥``: each ``|ρ⊥|`` raised to ``floor`` times
    the median ``|ρ⊥|`` of its trial (the last axis), the sign kept (``+`` for 0).

    ``P⊥`` stands in for the unknown centre ``Pᶜ`` (Sec. III-B.4). The true rate of ``q̂`` is
    ``π Ṗ / ‖P − Pᶜ‖``, bounded for a point the sensor sees; the model's ``π Ṗ / ρ⊥`` grows
    without bound when a point passes near its own line's ``P⊥`` (a point inside the sensor's
    hull, where ``‖P‖ ≈ ‖P⊥‖``), and its six rows then outweigh all other rays in ``L⁺``: from
    a 180° start of ``comport-generalised-sphere`` one ray reaches ``ρ⊥ = 9e-8 m`` with rows
    10⁷ times the others' and holds ‖e‖ at 47. A range that small is not the point's range
    from its centre, only a sign that the line's reference point is the wrong one, so the
    ray keeps a bounded weight instead. With ``floor = 0.1`` the same start converges
    (‖e‖ = 4.6e-9 after 300 iterations); the built-ins, whose ranges stay above a third of the
    median, are unchanged.
    """
    rho = np.asarray(depth, dtype=float)
    if not floor > 0 or rho.shape[-1] == 0:
        return rho
    low = floor * np.median(np.abs(rho), axis=-1, keepdims=True)
    return np.where(np.abs(rho) < low, np.where(rho < 0, -low, low), rho)


def ray_bias(
    directions: ArrayLike,
    anchors: ArrayLike,
    depth: ArrayLike,
    anchor_rate: ArrayLike,
    components: Components = "both",
) -> Array:
    """The bias ``B (..., M)`` (eq. 29, with the moment term it omits) of lines with unit
    ``directions (..., F, 3)`` whose reference points ``anchors (..., F, 3)`` (``P⊥``, metres)
    move at ``anchor_rate (..., F, 3)`` (m/s), all in the rig frame, ``depth (..., F)`` the
    signed ranges (metres): ``B_q = −π Ȧ/ρ``, ``B_q′ = [q̂]× Ȧ − [A]× B_q``."""
    q = np.asarray(directions, dtype=float)
    A = np.asarray(anchors, dtype=float)
    rate = np.asarray(anchor_rate, dtype=float)
    rho = np.asarray(depth, dtype=float)[..., None]
    Bq = -(rate - q * np.sum(q * rate, axis=-1, keepdims=True)) / rho
    Bm = np.cross(q, rate) + np.cross(Bq, A)
    flat = lambda B: B.reshape(B.shape[:-2] + (-1,))  # noqa: E731
    return _select(flat(Bq), flat(Bm), components, axis=-1)


@dataclass(frozen=True)
class PluckerRays:
    """The stacked Plücker features of a :class:`~omniservo.observation.Observation`
    (for measured lines of a real sensor, see :func:`omniservo.geometry.plucker_lines` and
    :meth:`Observation.from_lines <omniservo.observation.Observation.from_lines>`).

    ``parametrisation``: ``"known-centre"`` refers each line to its sub-camera's centre
    ``Pᶜ`` (Sec. III-B.2–3); ``"generalised"`` to its nearest point ``P⊥`` computed from the
    measured line itself, needing no calibration of the centres (Sec. III-B.4).
    ``components`` keeps both halves of ``𝓛`` or only ``q̂`` or ``q′``.
    """

    parametrisation: Parametrisation = "known-centre"
    components: Components = "both"
    name: str = "plucker rays"

    def value(self, obs: Observation) -> Array:
        """``s: (B, M)``: the measured directions then moments."""
        B = obs.directions.shape[0]
        return _select(obs.directions.reshape(B, -1), obs.moments.reshape(B, -1), self.components, axis=-1)

    def anchors(self, obs: Observation) -> Array:
        """The point ``A: (B, F, 3)`` each line's kinematics refer to (metres, rig frame)."""
        if self.parametrisation == "known-centre":
            return np.broadcast_to(obs.centres, obs.directions.shape)
        return closest_points(obs.directions, obs.moments)

    def depth(self, obs: Observation) -> Array:
        """True ranges ``(P − A)·q̂: (B, F)`` along each line (metres; simulation only): ``‖P − Pᶜ‖``
        for the known centre; signed for ``P⊥``, which a point may lie behind."""
        return self.lines(obs).depth

    def interaction(self, obs: Observation, depth: Array) -> Array:
        """``L: (B, M, 6)`` at the observed lines with ranges ``depth: (B, F)`` (metres)."""
        return ray_interaction(obs.directions, self.anchors(obs), depth, self.components)

    def lines(self, obs: Observation) -> RayGeometry:
        """The anchors and true ranges of the observed lines, the anchors computed once."""
        anchors = self.anchors(obs)
        if self.parametrisation == "known-centre":
            return RayGeometry(anchors, obs.rho)
        return RayGeometry(anchors, np.sum((obs.sensor_points() - anchors) * obs.directions, axis=-1))

    def evaluate(self, obs: Observation, rho: Array | None, anchors: Array | None = None) -> Evaluated:
        """``s``, and with ranges ``rho: (B, F)`` along the lines (metres) ``L`` at the
        ``anchors (B, F, 3)`` (default: computed) and its validity: ``L`` is unbounded for a
        point at its line's anchor (``|ρ| <`` :data:`MIN_DEPTH`)."""
        s = self.value(obs)
        if rho is None:
            return Evaluated(s, None, np.ones(s.shape[0], dtype=bool))
        A = self.anchors(obs) if anchors is None else anchors
        L = ray_interaction(obs.directions, A, rho, self.components)
        return Evaluated(s, L, ~np.any(np.abs(rho) < MIN_DEPTH, axis=-1))


class RayGeometry(NamedTuple):
    """Where each observed line's kinematics refer to: ``anchors (B, F, 3)`` (``Pᶜ`` or ``P⊥``,
    metres, sensor frame) and the true signed ranges ``depth (B, F)`` of the points along the
    lines from them (metres; simulation only)."""

    anchors: Array
    depth: Array
