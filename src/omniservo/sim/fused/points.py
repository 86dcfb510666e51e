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
from typing import Any

import numba
import numpy as np
from numpy.typing import NDArray

from omniservo._batch import batch_kernel, chunk_range
from omniservo.cameras.unified import UnifiedCamera, in_image_one, lift_one, project_one
from omniservo.control import AdaptiveGain, ConstantGain, PseudoInverseLaw, saturate_one
from omniservo.features.points import ImagePoints, SpherePoints, image_point_rows_one, sphere_point_rows_one
from omniservo.geometry import in_frame_one, integrate_one, log_so3_one
from omniservo.linalg import lstsq, normal_solve_one
from omniservo.noise import normals_one
from omniservo.sim.fused import PENDING
from omniservo.sim.outcomes import iteration_one, step_length_one
from omniservo.sim.stop import CONVERGED, DIVERGED, FEATURES_LOST, RUNNING, classify_one

Array = NDArray[np.float64]

NON_FINITE_POSE = -1  # the loop's code: the next pose is not finite (the simulator's, too)

# integer settings, in this order
(_KIND, _DEPTH, _INTERACTION, _ADAPTIVE, _EQUILIBRATE, _SATURATE, _NOISY, _RECORD, _RECORD_ERRORS) = range(9)
# real settings, in this order
(_XI, _RCOND, _G0, _GINF, _GSLOPE, _INV_LIN, _INV_ANG, _DT, _STOP, _RATIO, _SIGMA) = range(11)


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
    for i in range(e.shape[0]):  # select_interaction
        for c in range(6):
            if cfg_i[_INTERACTION] == 0:
                A[i, c] = Lc[i, c]
            elif cfg_i[_INTERACTION] == 1:
                A[i, c] = L_ref[i, c]
            else:
                A[i, c] = 0.5 * (Lc[i, c] + L_ref[i, c])


@numba.njit(cache=True, inline="always")
def _gain(e, cfg_i, cfg_f):  # pragma: no cover - compiled
    """λ for the error ``e`` (ConstantGain, or AdaptiveGain at ‖e‖∞)."""
    if not cfg_i[_ADAPTIVE]:
        return cfg_f[_G0]
    emax = 0.0
    for i in range(e.shape[0]):
        emax = max(emax, abs(e[i]))
    span = cfg_f[_G0] - cfg_f[_GINF]
    return span * math.exp(-cfg_f[_GSLOPE] * emax / span) + cfg_f[_GINF]


@numba.njit(cache=True, inline="always")
def _twist(x, lam, cfg_i, cfg_f, tw):  # pragma: no cover - compiled
    """``tw = −λ x``, saturated (PseudoInverseLaw.solve)."""
    for c in range(6):
        tw[c] = x[c] * -lam
    if cfg_i[_SATURATE]:
        saturate_one(tw, cfg_f[_INV_LIN], cfg_f[_INV_ANG])


@numba.njit(cache=True, inline="always")
def _norm(e):  # pragma: no cover - compiled
    """‖e‖, summed in the order of :func:`~omniservo.sim.stop.classify`."""
    s2 = 0.0
    for i in range(e.shape[0]):
        s2 += e[i] * e[i]
    return np.sqrt(s2)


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
    usable = True
    for n in range(N):
        u, v = px[n, 0], px[n, 1]
        finite = np.isfinite(u) and np.isfinite(v)
        pm[n, 0], pm[n, 1], ps[n, 0], ps[n, 1], ps[n, 2], ok = lift_one(
            u if finite else -1e9, v if finite else -1e9, prm
        )
        vis[n] = finite and in_image_one(u, v, prm) and ok
        usable = usable and vis[n]
    if not usable:
        return -2, np.nan, RUNNING
    Lc = np.empty((M, 6))
    A = np.empty((M, 6))
    _error_and_matrix(pm, ps, order, depth, s_ref, L_ref, cfg_i, cfg_f[_XI], e, Lc, A)
    lam = _gain(e, cfg_i, cfg_f)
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
    _twist(x, lam, cfg_i, cfg_f, tw)
    en = _norm(e)
    if first:
        e0[0] = en
    finite = True
    for c in range(6):
        finite = finite and np.isfinite(tw[c])
    return rank, en, classify_one(True, rank != nused, en, finite, e0[0], cfg_f[_RATIO], cfg_f[_STOP])


@batch_kernel
def _run_kernel(
    T, ids, code, kstop, iters, e0c, vis_stop, kfrom, resume, x_given, rank_given, pend_A, pend_e,
    st_e0, st_last, st_ratio, st_ring, st_range, st_length, st_turn, st_peak, st_prev, st_lost,
    P, prm, order, s_ref, L_ref, rho_ref, use, seed, cfg_i, cfg_f, k1,
    rec_pose, rec_tw, rec_en, rec_err, nchunks,
):  # fmt: skip  # pragma: no cover - compiled
    """Iterations ``kfrom[b] … k1−1`` of every trial still running (``code[b] == RUNNING``), in
    place. A system the normal equations cannot certify pauses its trial (``PENDING``, its
    ``L̂`` and ``e`` in ``pend_A[b]``, ``pend_e[b]``); with ``resume[b]`` the iteration
    ``kfrom[b]`` runs again with the solution ``x_given[b]`` of rank ``rank_given[b]``."""
    N = P.shape[0]
    image = cfg_i[_KIND] == 0
    rows = 2 if image else 3
    M = rows * N
    nused = 0
    for i in range(6):
        nused += use[i]
    xi, rcond = cfg_f[_XI], cfg_f[_RCOND]
    dt, stop_error, ratio, sigma = cfg_f[_DT], cfg_f[_STOP], cfg_f[_RATIO], cfg_f[_SIGMA]
    for chunk in numba.prange(nchunks):
        pm = np.empty((N, 2))
        ps = np.empty((N, 3))
        prho = np.empty(N)
        pvis = np.empty(N, dtype=np.bool_)
        frho = np.empty(N)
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
                if k > 0 and not again:
                    dl, da = step_length_one(prev, Tb)
                    st_length[b] += dl
                    st_turn[b] += da
                for i in range(4):
                    for c in range(4):
                        prev[i, c] = Tb[i, c]
                # observe (UnifiedCamera.observe)
                if cfg_i[_NOISY]:
                    normals_one(seed, ids[b], k, u01, z)
                for n in range(N):
                    px, py, pz = in_frame_one(T, b, P, n)
                    prho[n] = np.sqrt(px * px + py * py + pz * pz)
                    _, _, pu, pv, _, seen = project_one(px, py, pz, prm)
                    if cfg_i[_NOISY]:
                        pu += sigma * z[2 * n]
                        pv += sigma * z[2 * n + 1]
                        seen = seen and in_image_one(pu, pv, prm)
                    pm[n, 0], pm[n, 1], ps[n, 0], ps[n, 1], ps[n, 2], ok = lift_one(pu, pv, prm)
                    pvis[n] = seen and ok
                # the features (swapped matches reorder them), their error and interaction matrix
                seen_all = True
                for j in range(N):
                    n = order[j]
                    frho[j] = prho[n]
                    fvis[j] = pvis[n]
                    seen_all = seen_all and pvis[n]
                    depth[j] = prho[n] if cfg_i[_DEPTH] == 0 else rho_ref[j]
                _error_and_matrix(pm, ps, order, depth, s_ref, L_ref, cfg_i, xi, e, Lc, A)
                lam = _gain(e, cfg_i, cfg_f)
                if again:
                    resume[b] = 0
                    rank = rank_given[b]
                    for c in range(6):
                        x[c] = x_given[b, c]
                else:
                    _, rank = normal_solve_one(A, e, use, nused, rcond, G, C, Ci, g, y, x)
                if rank < 0:  # lstsq decides (its SVD, from Python): pause here
                    for i in range(M):
                        pend_e[b, i] = e[i]
                        for c in range(6):
                            pend_A[b, i, c] = A[i, c]
                    code[b] = PENDING
                    kfrom[b] = k
                    break
                _twist(x, lam, cfg_i, cfg_f, tw)
                en = _norm(e)  # the stop (classify)
                if k == 0:
                    e0c[b] = en
                finite = True
                for c in range(6):
                    finite = finite and np.isfinite(tw[c])
                why = classify_one(seen_all, rank != nused, en, finite, e0c[b], ratio, stop_error)
                if why in (RUNNING, DIVERGED, CONVERGED):
                    if cfg_i[_RECORD]:
                        for c in range(3):
                            rec_pose[k, b, c] = Tb[c, 3]
                        log_so3_one(Tb, rec_pose[k, b], 3)
                        for c in range(6):
                            rec_tw[k, b, c] = tw[c]
                        rec_en[k, b] = en
                        if cfg_i[_RECORD_ERRORS]:
                            for i in range(M):
                                rec_err[k, b, i] = e[i]
                    iteration_one(
                        k, b, en, tw, frho, fvis, False,
                        st_e0, st_last, st_ratio, st_ring, st_range, st_peak,
                    )  # fmt: skip
                    iters[b] = k + 1
                if why == RUNNING:  # the plant (FreeFlyer.apply)
                    integrate_one(Tb, tw, dt, E, Tn)
                    for i in range(3):
                        for c in range(4):
                            if not np.isfinite(Tn[i, c]):
                                why = NON_FINITE_POSE
                    if why == RUNNING:
                        for i in range(3):
                            for c in range(4):
                                Tb[i, c] = Tn[i, c]
                kfrom[b] = k + 1
                if why != RUNNING:
                    code[b] = why
                    kstop[b] = k
                    if why == FEATURES_LOST:
                        st_lost[b] = k
                        for j in range(N):
                            vis_stop[b, j] = fvis[j]
                    break


@dataclass(frozen=True)
class FusedPoints:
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
    degenerate_why: str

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

    def run(self, T: Array, ids: NDArray[np.uint64], state: tuple[Any, ...], k1: int,
            rec: tuple[Array, Array, Array, Array] | None, record_errors: bool) -> None:  # fmt: skip
        """Each running trial from its next iteration up to ``k1`` (poses ``T (B, 4, 4)`` and the
        state updated in place)."""
        cfg_i = self.cfg_i.copy()
        cfg_i[_RECORD] = rec is not None
        cfg_i[_RECORD_ERRORS] = rec is not None and record_errors
        if rec is None:
            rec = (np.empty((0, 0, 6)), np.empty((0, 0, 6)), np.empty((0, 0)), np.empty((0, 0, 0)))
        _run_kernel(
            T, ids, *state, self.P, self.prm, self.order, self.s_ref, self.L_ref, self.rho_ref,
            self.use, self.seed, cfg_i, self.cfg_f, k1, *rec,
        )  # fmt: skip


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
    assert isinstance(sensor, UnifiedCamera) and isinstance(scheme, FeatureScheme)
    feature, law = scheme.feature, scheme.law
    gain = law.gain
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
    noise = settings.noise
    if isinstance(gain, AdaptiveGain):
        g0, ginf, slope = gain.lambda0, gain.lambda_inf, gain.slope0
    else:
        g0, ginf, slope = gain.value, 0.0, 0.0
    cfg_i = np.array(
        [
            0 if image else 1,
            0 if scheme.depth == "true" else 1,
            {"current": 0, "desired": 1, "mean": 2}[law.interaction],
            int(isinstance(gain, AdaptiveGain)),
            int(law.equilibrate),
            int(law.max_linear is not None or law.max_angular is not None),
            int(noise.pixel > 0.0),
            0,
            0,
        ],
        dtype=np.int64,
    )
    cfg_f = np.array(
        [
            float(feature.camera.xi) if isinstance(feature, ImagePoints) else 0.0,
            law.rcond,
            g0,
            ginf,
            slope,
            0.0 if law.max_linear is None else 1.0 / law.max_linear,
            0.0 if law.max_angular is None else 1.0 / law.max_angular,
            settings.dt,
            settings.stop_error,
            settings.diverge_ratio,
            noise.pixel,
        ]
    )
    return FusedPoints(
        P,
        np.ascontiguousarray(sensor.params),
        np.arange(N, dtype=np.int64) if order is None else np.ascontiguousarray(order, dtype=np.int64),
        s_ref,
        L_ref,
        rho_ref,
        np.asarray(law.dof, dtype=np.int64),
        np.uint64(noise.seed),
        cfg_i,
        cfg_f,
        _RANK_DEFICIENT,
    )
