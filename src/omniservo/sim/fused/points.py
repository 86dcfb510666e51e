"""The fused run of point-feature IBVS: a central camera, normalised image points or points on
the sphere, the pseudo-inverse law, the free-flying camera.

One compiled loop per trial does what the per-operation loop (:func:`omniservo.sim.simulator.run`)
does with a dozen batch calls per iteration: observe the target (:func:`project_one`, the pixel
noise of :func:`~omniservo.noise.normals_one`, :func:`lift_one`), reorder swapped matches,
evaluate the feature and its interaction matrix (Tahri eq. 1 and 74), solve
``v = −λ L̂⁺ e`` (:func:`~omniservo.linalg.normal_solve_one`, with the same SVD path where the
normal equations are not certified), saturate, classify the stop, update the path statistics
and integrate ``wMc ← wMc · exp(v dt)``. Every step calls the same compiled helper as the
per-operation functions, so the two loops agree to round-off; ``tests/sim/test_fused.py`` holds
them to 1e-12 per iteration.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, cast

import numba
import numpy as np
from numpy.typing import NDArray

from omniservo._batch import chunk_range, run_kernel
from omniservo.cameras.unified import UnifiedCamera
from omniservo.control import AdaptiveGain, ConstantGain, PseudoInverseLaw, saturate_one
from omniservo.features.points import ImagePoints, SpherePoints, image_point_rows_one, sphere_point_rows_one
from omniservo.linalg import lstsq, normal_solve_one
from omniservo.sim.fused.central import (
    LOOP_INTS,
    LOOP_REALS,
    NOISY,
    SIGMA,
    close_one,
    gather_one,
    lift_pixels_one,
    loop_settings,
    observe_one,
    path_one,
    record_settings,
    step_stop_one,
)
from omniservo.sim.fused.contract import PENDING
from omniservo.sim.stop import RUNNING

Array = NDArray[np.float64]


# integer settings, in this order
(_KIND, _DEPTH, _INTERACTION, _ADAPTIVE, _EQUILIBRATE, _SATURATE) = range(LOOP_INTS, LOOP_INTS + 6)
# real settings, in this order
(_XI, _RCOND, _G0, _GINF, _GSLOPE, _INV_LIN, _INV_ANG) = range(LOOP_REALS, LOOP_REALS + 7)


@numba.njit(cache=True, inline="always")
def _error_and_matrix(pm, ps, order, depth, s_ref, L_ref, cfg_i, xi, e, Lc, A):  # pragma: no cover
    """The error ``e (M,)`` and the law's matrix ``A (M, 6)`` (``L(s, ρ)``, ``L*`` or their mean)
    of feature ``j`` = measured point ``order[j]`` (normalised points ``pm (N, 2)``, rays
    ``ps (N, 3)``), with the ranges ``depth (N,)`` in feature order (FeatureScheme.step)."""
    N = order.shape[0]
    image = cfg_i[_KIND] == 0
    current = cfg_i[_INTERACTION] != 1
    for j in range(N):
        n = order[j]
        if image:
            e[2 * j] = pm[n, 0] - s_ref[2 * j]
            e[2 * j + 1] = pm[n, 1] - s_ref[2 * j + 1]
            if current:
                image_point_rows_one(
                    pm[n, 0], pm[n, 1], ps[n, 0], ps[n, 1], ps[n, 2], depth[j], xi, Lc, 2 * j
                )
        else:
            for c in range(3):
                e[3 * j + c] = ps[n, c] - s_ref[3 * j + c]
            if current:
                sphere_point_rows_one(ps[n, 0], ps[n, 1], ps[n, 2], depth[j], Lc, 3 * j)
    select_one(Lc, L_ref, cfg_i, A)


@numba.njit(cache=True, inline="always")
def select_one(Lc, L_ref, cfg_i, A):  # pragma: no cover - compiled
    """``A = L(s, ρ)``, ``L*`` or their mean (control.select_interaction), all ``(M, 6)``."""
    for i in range(A.shape[0]):
        for c in range(6):
            if cfg_i[_INTERACTION] == 0:
                A[i, c] = Lc[i, c]
            elif cfg_i[_INTERACTION] == 1:
                A[i, c] = L_ref[i, c]
            else:
                A[i, c] = 0.5 * (Lc[i, c] + L_ref[i, c])


@numba.njit(cache=True, inline="always")
def gain_one(e, cfg_i, cfg_f):  # pragma: no cover - compiled
    """λ for the error ``e`` (ConstantGain, or AdaptiveGain at ‖e‖∞)."""
    if not cfg_i[_ADAPTIVE]:
        return cfg_f[_G0]
    emax = 0.0
    for i in range(e.shape[0]):
        emax = max(emax, abs(e[i]))
    span = cfg_f[_G0] - cfg_f[_GINF]
    return span * math.exp(-cfg_f[_GSLOPE] * emax / span) + cfg_f[_GINF]


@numba.njit(cache=True, inline="always")
def twist_one(x, lam, cfg_i, cfg_f, tw):  # pragma: no cover - compiled
    """``tw = −λ x``, saturated (PseudoInverseLaw.solve)."""
    for c in range(6):
        tw[c] = x[c] * -lam
    if cfg_i[_SATURATE]:
        saturate_one(tw, cfg_f[_INV_LIN], cfg_f[_INV_ANG])


@numba.njit(cache=True, nogil=True, error_model="numpy")
def step_kernel(px, prm, depth, s_ref, L_ref, use, cfg_i, cfg_f, e0, first, vis, e, tw):  # pragma: no cover
    """One step of the step API from measured pixels ``px (N, 2)``: the usable mask ``vis (N,)``
    (finite, in the image, liftable), then — when all are — the error ``e (M,)``, the twist
    ``tw (6,)``, ‖e‖ and the stop code (‖e₀‖ in ``e0 (1,)``, set when ``first``). Returns
    ``(rank, ‖e‖, code)``; rank −1 (nothing classified) where the normal equations cannot
    certify the system, and −2 where a point is not usable."""
    N = px.shape[0]
    M = e.shape[0]
    pm = np.empty((N, 2))
    ps = np.empty((N, 3))
    order = np.arange(N)
    if not lift_pixels_one(px, prm, pm, ps, vis):
        return -2, np.nan, RUNNING
    Lc = np.empty((M, 6))
    A = np.empty((M, 6))
    _error_and_matrix(pm, ps, order, depth, s_ref, L_ref, cfg_i, cfg_f[_XI], e, Lc, A)
    lam = gain_one(e, cfg_i, cfg_f)
    nused = 0
    for i in range(6):
        nused += use[i]
    x = np.empty(6)
    _, rank = normal_solve_one(
        A, e, use, nused, cfg_f[_RCOND], np.empty((6, 6)), np.empty((6, 6)), np.empty((6, 6)), np.empty(6),
        np.empty(6), x,
    )  # fmt: skip
    if rank < 0:
        return -1, np.nan, RUNNING
    twist_one(x, lam, cfg_i, cfg_f, tw)
    en, code = step_stop_one(e, tw, rank != nused, e0, first, cfg_f)
    return rank, en, code


@numba.njit(cache=True, inline="always")
def solve_one(b, again, A, e, use, nused, rcond, G, C, Ci, g, y, x, work):  # pragma: no cover - compiled
    """The law's solve ``A x = e`` of trial ``b`` (:func:`~omniservo.linalg.normal_solve_one`,
    scratch ``G``, ``C``, ``Ci``, ``g``, ``y``), or — when its iteration runs ``again`` — the
    solution Python gave; ``work`` is ``(resume, x_given, rank_given, pend_A, pend_e)``.
    Returns the rank; −1 where only the SVD decides, the system then kept in ``pend_A[b]``,
    ``pend_e[b]`` for Python."""
    resume, x_given, rank_given, pend_A, pend_e = work
    if again:
        resume[b] = 0
        for c in range(6):
            x[c] = x_given[b, c]
        return rank_given[b]
    _, rank = normal_solve_one(A, e, use, nused, rcond, G, C, Ci, g, y, x)
    if rank < 0:
        for i in range(e.shape[0]):
            pend_e[b, i] = e[i]
            for c in range(6):
                pend_A[b, i, c] = A[i, c]
    return rank


@run_kernel
def _run_kernel(
    T, ids, code, kstop, iters, e0c, vis_stop, detail, kfrom, resume, x_given, rank_given, pend_A, pend_e,
    st_e0, st_last, st_ratio, st_ring, st_near, st_length, st_turn, st_peak, st_prev, st_lost,
    P, prm, order, s_ref, L_ref, rho_ref, use, seed, cfg_i, cfg_f, k1,
    rec_pose, rec_tw, rec_en, rec_err, nchunks,
):  # fmt: skip  # pragma: no cover - compiled
    """Iterations ``kfrom[b] … k1−1`` of every trial still running (``code[b] == RUNNING``), in
    place. A system the normal equations cannot certify pauses its trial (``PENDING``, its
    ``L̂`` and ``e`` in ``pend_A[b]``, ``pend_e[b]``); with ``resume[b]`` the iteration
    ``kfrom[b]`` runs again with the solution ``x_given[b]`` of rank ``rank_given[b]``.
    (``detail``: unused, this scheme has one degenerate stop.)"""
    N = P.shape[0]
    M = (2 if cfg_i[_KIND] == 0 else 3) * N
    nused = 0
    for i in range(6):
        nused += use[i]
    xi, rcond, sigma = cfg_f[_XI], cfg_f[_RCOND], cfg_f[SIGMA]
    rec = (rec_pose, rec_tw, rec_en, rec_err)
    work = (resume, x_given, rank_given, pend_A, pend_e)
    for chunk in numba.prange(nchunks):
        pm = np.empty((N, 2))
        ps = np.empty((N, 3))
        prho = np.empty(N)
        pmar = np.empty(N)
        pvis = np.empty(N, dtype=np.bool_)
        frho = np.empty(N)
        fmar = np.empty(N)
        depth = np.empty(N)
        fvis = np.empty(N, dtype=np.bool_)
        e = np.empty(M)
        Lc = np.empty((M, 6))
        A = np.empty((M, 6))
        x = np.empty(6)
        tw = np.empty(6)
        G = np.empty((6, 6))
        C = np.empty((6, 6))
        Ci = np.empty((6, 6))
        g = np.empty(6)
        y = np.empty(6)
        E = np.empty((3, 4))
        Tn = np.empty((4, 4))
        z = np.empty(2 * N)
        u01 = np.empty(2 * N + 1)
        for b in chunk_range(chunk, nchunks, T.shape[0]):
            if code[b] != RUNNING:
                continue
            Tb = T[b]
            prev = st_prev[b]
            for k in range(kfrom[b], k1):
                again = resume[b] != 0
                path_one(k, again, b, prev, Tb, st_length, st_turn)
                observe_one(
                    T, b, P, prm, cfg_i[NOISY] != 0, seed, ids[b], k, sigma, u01, z, pm, ps, prho, pmar, pvis
                )
                seen_all = gather_one(order, prho, pmar, pvis, frho, fmar, fvis)
                for j in range(N):
                    depth[j] = frho[j] if cfg_i[_DEPTH] == 0 else rho_ref[j]
                _error_and_matrix(pm, ps, order, depth, s_ref, L_ref, cfg_i, xi, e, Lc, A)
                lam = gain_one(e, cfg_i, cfg_f)
                rank = solve_one(b, again, A, e, use, nused, rcond, G, C, Ci, g, y, x, work)
                if rank < 0:  # lstsq decides (its SVD, from Python): pause here
                    code[b] = PENDING
                    kfrom[b] = k
                    break
                twist_one(x, lam, cfg_i, cfg_f, tw)
                if close_one(
                    k, b, seen_all, rank != nused, e, tw, frho, fmar, fvis, Tb, E, Tn, cfg_i, cfg_f,
                    code, kstop, iters, e0c, vis_stop, kfrom,
                    st_e0, st_last, st_ratio, st_ring, st_near, st_peak, st_lost, rec,
                ):  # fmt: skip
                    break


class PseudoInverseWork:
    """The per-run work of a fused loop with the pseudo-inverse law (point IBVS, Plücker rays):
    the systems paused for :func:`~omniservo.linalg.lstsq` and their solutions."""

    s_ref: Array
    use: NDArray[np.int64]
    cfg_i: NDArray[np.int64]
    cfg_f: Array

    @property
    def rows(self) -> int:
        """The error's length ``M``."""
        return int(self.s_ref.shape[0])

    def buffers(self, B: int) -> tuple[Any, ...]:
        """The per-run work arrays of ``B`` trials: resume flags, given solutions and ranks, the
        pending systems ``(B, M, 6)`` and ``(B, M)``."""
        M = self.rows
        return (np.zeros(B, dtype=np.int8), np.zeros((B, 6)), np.zeros(B, dtype=np.int64),
                np.zeros((B, M, 6)), np.zeros((B, M)))  # fmt: skip

    def solve(self, work: tuple[Any, ...], rows: NDArray[np.int64]) -> None:
        """The pending systems of trials ``rows``, solved by :func:`~omniservo.linalg.lstsq` as the
        per-operation law solves them; their trials resume with the solutions."""
        resume, x_given, rank_given, pend_A, pend_e = work
        cols = None if self.use.all() else self.use.astype(bool)
        x, rank, _ = lstsq(pend_A[rows], pend_e[rows], float(self.cfg_f[_RCOND]), columns=cols,
                           equilibrate=bool(self.cfg_i[_EQUILIBRATE]))  # fmt: skip
        x_given[rows] = x
        rank_given[rows] = rank
        resume[rows] = 1


@dataclass(frozen=True)
class FusedPoints(PseudoInverseWork):
    """A point-IBVS run bound for the fused loop: the target ``P (N, 3)`` (world, metres), the
    camera's kernel parameters, the reference ``s* (M,)``, ``L* (M, 6)`` and ranges ``(N,)``,
    and the law's and loop's settings."""

    P: Array
    prm: Array
    order: NDArray[np.int64]
    s_ref: Array
    L_ref: Array
    rho_ref: Array
    use: NDArray[np.int64]
    seed: np.uint64
    cfg_i: NDArray[np.int64]
    cfg_f: Array
    degenerate_sentence: str

    def degenerate_why(self, detail: int) -> str:
        """The sentence of a degenerate stop (one for this scheme: a rank-deficient ``L̂``)."""
        return self.degenerate_sentence

    def step(
        self, pixels: Array, e0: Array, first: bool
    ) -> tuple[bool, float, int, int, NDArray[np.bool_], Array]:
        """One step of the step API from pixels ``(N, 2)`` (:func:`step_kernel`; ‖e₀‖ in ``e0 (1,)``):
        ``(done, ‖e‖, stop code, detail, visible (N,), twist (6,))``; not done where the scheme's own
        step must decide."""
        visible, e, twist = np.empty(pixels.shape[0], dtype=bool), np.empty(self.rows), np.empty(6)
        rank, en, code = step_kernel(
            np.ascontiguousarray(pixels, dtype=np.float64), self.prm, self.rho_ref, self.s_ref, self.L_ref,
            self.use, self.cfg_i, self.cfg_f, e0, first, visible, e, twist,
        )  # fmt: skip
        return rank >= 0, float(en), int(code), 0, visible, twist

    def run(self, T: Array, ids: NDArray[np.uint64], state: tuple[Any, ...], k1: int,
            rec: tuple[Array, Array, Array, Array] | None, record_errors: bool) -> None:  # fmt: skip
        """Each running trial from its next iteration up to ``k1`` (poses ``T (B, 4, 4)`` and the
        state updated in place)."""
        cfg_i, rec = record_settings(self.cfg_i, rec, record_errors)
        _run_kernel(
            T, ids, *state, self.P, self.prm, self.order, self.s_ref, self.L_ref, self.rho_ref,
            self.use, self.seed, cfg_i, self.cfg_f, k1, *rec,
        )  # fmt: skip


def law_settings(
    settings: Any, law: PseudoInverseLaw, kind: int, true_depth: bool
) -> tuple[NDArray[np.int64], Array]:
    """The setting arrays of a loop with the pseudo-inverse law ``law`` (this module's layout,
    which the Plücker loop shares): the loop's own, the feature ``kind``, whether the ranges
    are the true ones, the interaction choice, the gain, the equilibration and the saturation."""
    gain = law.gain
    if isinstance(gain, AdaptiveGain):
        g0, ginf, slope = gain.lambda0, gain.lambda_inf, gain.slope0
    else:
        g0, ginf, slope = gain.value, 0.0, 0.0
    loop_i, loop_f = loop_settings(settings)
    cfg_i = np.array(
        loop_i
        + [
            kind,
            0 if true_depth else 1,
            {"current": 0, "desired": 1, "mean": 2}[law.interaction],
            int(isinstance(gain, AdaptiveGain)),
            int(law.equilibrate),
            int(law.max_linear is not None or law.max_angular is not None),
        ],
        dtype=np.int64,
    )
    cfg_f = np.array(
        loop_f
        + [
            0.0,
            law.rcond,
            g0,
            ginf,
            slope,
            0.0 if law.max_linear is None else 1.0 / law.max_linear,
            0.0 if law.max_angular is None else 1.0 / law.max_angular,
        ]
    )
    return cfg_i, cfg_f


def applies(sensor: object, scheme: object) -> bool:
    """Whether this loop runs ``scheme`` on ``sensor``: one central camera, image or sphere points
    with the pseudo-inverse law and a constant or adaptive gain (exact types: a subclass may
    change what the loop reproduces)."""
    from omniservo.schemes import FeatureScheme

    if type(sensor) is not UnifiedCamera or type(scheme) is not FeatureScheme:
        return False
    assert isinstance(scheme, FeatureScheme)
    return (
        type(scheme.feature) in (ImagePoints, SpherePoints)
        and type(scheme.law) is PseudoInverseLaw
        and type(scheme.law.gain) in (ConstantGain, AdaptiveGain)
    )


def bind(
    sensor: object, scheme: object, ref: Any, points_w: Array, order: NDArray[np.int64] | None, settings: Any
) -> FusedPoints | None:
    """The fused run of ``scheme`` on ``sensor`` (``ref`` its reference, ``settings`` the loop's
    :class:`~omniservo.sim.simulator.SimSettings`), or None where this loop does not apply
    (another sensor, feature, law or gain: the per-operation loop runs those)."""
    from omniservo.schemes import _RANK_DEFICIENT, FeatureScheme

    if not applies(sensor, scheme):
        return None
    assert isinstance(scheme, FeatureScheme)
    camera = cast(UnifiedCamera, sensor)  # applies() checked its exact type
    feature, law = scheme.feature, scheme.law
    P = np.ascontiguousarray(points_w, dtype=np.float64)
    N = P.shape[0]
    image = isinstance(feature, ImagePoints)
    M = (2 if image else 3) * N
    s_ref = np.ascontiguousarray(np.asarray(ref.s, dtype=np.float64).reshape(M))
    L_ref = (
        np.zeros((M, 6))
        if ref.L is None
        else np.ascontiguousarray(np.asarray(ref.L, dtype=np.float64).reshape(M, 6))
    )
    rho_ref = np.ascontiguousarray(np.asarray(ref.rho, dtype=np.float64).reshape(N))
    cfg_i, cfg_f = law_settings(settings, law, 0 if image else 1, scheme.depth == "true")
    if isinstance(feature, ImagePoints):
        cfg_f[_XI] = feature.camera.xi
    return FusedPoints(
        P,
        np.ascontiguousarray(camera.params),
        np.arange(N, dtype=np.int64) if order is None else np.ascontiguousarray(order, dtype=np.int64),
        s_ref,
        L_ref,
        rho_ref,
        np.asarray(law.dof, dtype=np.int64),
        np.uint64(settings.noise.seed),
        cfg_i,
        cfg_f,
        _RANK_DEFICIENT,
    )
