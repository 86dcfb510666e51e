"""The fused run of Benhimane–Malis homography servoing on one central camera: H estimated on
the sphere from the current and reference rays, the task function of eq. (11), the law of
eq. (16), the free-flying camera.

One compiled loop per trial does what the per-operation loop does with one batch call per
operation: observe (:func:`~omniservo.sim.fused.central.observe_one`), reorder swapped matches,
estimate H with the compiled pass of :mod:`omniservo.estimation.homography_fast`
(:func:`~omniservo.estimation.homography_fast.fast_one`), form ``e = [H Xs* − Xs*; vex(H − Hᵀ)]``
and ``v = [λ_ν e_ν; λ_ω e_ω]``, saturate, then the shared close of the iteration. Where that
pass cannot certify its estimate — fewer than four points, rays near a great circle, noisy
rays — the trial pauses and Python runs the reference estimator on its rays, as the
per-operation scheme does; the trial then resumes with that H. ``tests/sim/test_fused.py``
holds the two loops to 1e-12 per iteration.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, cast

import numba
import numpy as np
from numpy.typing import NDArray

from omniservo._batch import chunk_range, run_kernel
from omniservo.cameras.unified import UnifiedCamera
from omniservo.control import HomographyLaw, saturate_one
from omniservo.estimation.homography import OK_MESSAGE, estimate_homography
from omniservo.estimation.homography_fast import fast_one, fast_scratch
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
from omniservo.status import INVALID, status_message

Array = NDArray[np.float64]

ITERATIONS = 5  # the refinement steps of the scheme's estimator (its default)
(_SATURATE,) = range(LOOP_INTS, LOOP_INTS + 1)
(_LV, _LW, _INV_LIN, _INV_ANG) = range(LOOP_REALS, LOOP_REALS + 4)


@numba.njit(cache=True, inline="always")
def _task_and_twist(H, control, cfg_i, cfg_f, e, tw):  # pragma: no cover - compiled
    """Eq. (11) ``e = [H Xs* − Xs*; vex(H − Hᵀ)]`` (features.homography.task_function) and the
    law of eq. (16) ``tw = [λ_ν e_ν; λ_ω e_ω]``, saturated (HomographyLaw.twist)."""
    for i in range(3):
        e[i] = (H[i, 0] * control[0] + H[i, 1] * control[1] + H[i, 2] * control[2]) - control[i]
    e[3] = 0.5 * ((H[2, 1] - H[1, 2]) - (H[1, 2] - H[2, 1]))
    e[4] = 0.5 * ((H[0, 2] - H[2, 0]) - (H[2, 0] - H[0, 2]))
    e[5] = 0.5 * ((H[1, 0] - H[0, 1]) - (H[0, 1] - H[1, 0]))
    for c in range(3):
        tw[c] = cfg_f[_LV] * e[c]
        tw[3 + c] = cfg_f[_LW] * e[3 + c]
    if cfg_i[_SATURATE]:
        saturate_one(tw, cfg_f[_INV_LIN], cfg_f[_INV_ANG])


@run_kernel
def _run_kernel(
    T, ids, code, kstop, iters, e0c, vis_stop, detail, kfrom, resume, H_given, status_given, pend_rays,
    pend_mask, st_e0, st_last, st_ratio, st_ring, st_near, st_length, st_turn, st_peak, st_prev, st_lost,
    P, prm, order, Xr, control, seed, cfg_i, cfg_f, k1, rec_pose, rec_tw, rec_en, rec_err, nchunks,
):  # fmt: skip  # pragma: no cover - compiled
    """Iterations ``kfrom[b] … k1−1`` of every trial still running, in place. An estimate the
    compiled pass cannot certify pauses its trial (``PENDING``, its rays and mask in
    ``pend_rays[b]``, ``pend_mask[b]``); with ``resume[b]`` iteration ``kfrom[b]`` runs again
    with ``H_given[b]`` and its status ``status_given[b]``. ``detail[b]``: the status word of a
    degenerate stop."""
    N = P.shape[0]
    sigma = cfg_f[SIGMA]
    rec = (rec_pose, rec_tw, rec_en, rec_err)
    for chunk in numba.prange(nchunks):
        pm = np.empty((N, 2))
        ps = np.empty((N, 3))
        prho = np.empty(N)
        pmar = np.empty(N)
        pvis = np.empty(N, dtype=np.bool_)
        frho = np.empty(N)
        fmar = np.empty(N)
        fvis = np.empty(N, dtype=np.bool_)
        fs = np.empty((N, 3))
        H = np.empty((3, 3))
        e = np.empty(6)
        tw = np.empty(6)
        x, xr, w, G, C, g, h, hn, z9, P3 = fast_scratch(N)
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
                status = 0
                if seen_all:  # else the stop is features_lost, whatever H is
                    for j in range(N):
                        for c in range(3):
                            fs[j, c] = ps[order[j], c]
                    if again:
                        resume[b] = 0
                        status = status_given[b]
                        for i in range(3):
                            for c in range(3):
                                H[i, c] = H_given[b, i, c]
                    else:
                        ok, status = fast_one(fs, Xr, fvis, ITERATIONS, x, xr, w, G, C, g, h, hn, z9, P3, H)
                        if not ok:  # the reference estimator decides (from Python): pause here
                            for j in range(N):
                                pend_mask[b, j] = fvis[j]
                                for c in range(3):
                                    pend_rays[b, j, c] = fs[j, c]
                            code[b] = PENDING
                            kfrom[b] = k
                            break
                    _task_and_twist(H, control, cfg_i, cfg_f, e, tw)
                else:
                    e[:] = 0.0
                    tw[:] = 0.0
                degenerate = (status & INVALID) != 0
                if close_one(
                    k, b, seen_all, degenerate, e, tw, frho, fmar, fvis, Tb, E, Tn, cfg_i, cfg_f,
                    code, kstop, iters, e0c, vis_stop, kfrom,
                    st_e0, st_last, st_ratio, st_ring, st_near, st_peak, st_lost, rec,
                ):  # fmt: skip
                    detail[b] = status
                    break


@numba.njit(cache=True, nogil=True, error_model="numpy")
def step_kernel(px, prm, Xr, control, cfg_i, cfg_f, e0, first, vis, e, tw):  # pragma: no cover
    """One step of the step API from measured pixels ``px (N, 2)``: the usable mask ``vis (N,)``
    (finite, in the image, liftable), then — when all are — ``e (6,)``, ``tw (6,)``, ‖e‖ and the
    stop code (‖e₀‖ in ``e0 (1,)``, set when ``first``). Returns ``(certified, ‖e‖, code,
    status)``; not certified where a point is not usable or the reference estimator must
    decide (nothing is classified then)."""
    N = px.shape[0]
    fs = np.empty((N, 3))
    if not lift_pixels_one(px, prm, np.empty((N, 2)), fs, vis):
        return False, np.nan, RUNNING, 0
    H = np.empty((3, 3))
    x, xr, w, G, C, g, h, hn, z, P3 = fast_scratch(N)
    ok, status = fast_one(fs, Xr, vis, ITERATIONS, x, xr, w, G, C, g, h, hn, z, P3, H)
    if not ok:
        return False, np.nan, RUNNING, 0
    _task_and_twist(H, control, cfg_i, cfg_f, e, tw)
    en, code = step_stop_one(e, tw, (status & INVALID) != 0, e0, first, cfg_f)
    return True, en, code, status


@dataclass(frozen=True)
class FusedHomography:
    """A homography run bound for the fused loop: the target ``P (N, 3)`` (world, metres), the
    camera's kernel parameters, the reference rays ``Xr (N, 3)`` and control point ``(3,)``,
    and the law's and loop's settings."""

    P: Array
    prm: Array
    order: NDArray[np.int64]
    Xr: Array
    control: Array
    seed: np.uint64
    cfg_i: NDArray[np.int64]
    cfg_f: Array

    rows = 6

    def degenerate_why(self, detail: int) -> str:
        """The sentence of the estimate's status word ``detail``."""
        return status_message(detail, OK_MESSAGE)

    def step(
        self, pixels: Array, e0: Array, first: bool
    ) -> tuple[bool, float, int, int, NDArray[np.bool_], Array]:
        """One step of the step API from pixels ``(N, 2)`` (:func:`step_kernel`; ‖e₀‖ in ``e0 (1,)``):
        ``(done, ‖e‖, stop code, status word, visible (N,), twist (6,))``; not done where the
        scheme's own step must decide."""
        visible, e, twist = np.empty(pixels.shape[0], dtype=bool), np.empty(6), np.empty(6)
        ok, en, code, status = step_kernel(
            np.ascontiguousarray(pixels, dtype=np.float64), self.prm, self.Xr, self.control, self.cfg_i,
            self.cfg_f, e0, first, visible, e, twist,
        )  # fmt: skip
        return bool(ok), float(en), int(code), int(status), visible, twist

    def buffers(self, B: int) -> tuple[Any, ...]:
        """The per-run work arrays of ``B`` trials: resume flags, given H and status, the pending
        rays ``(B, N, 3)`` and masks ``(B, N)``."""
        N = self.P.shape[0]
        return (np.zeros(B, dtype=np.int8), np.zeros((B, 3, 3)), np.zeros(B, dtype=np.int64),
                np.zeros((B, N, 3)), np.zeros((B, N), dtype=bool))  # fmt: skip

    def solve(self, work: tuple[Any, ...], rows: NDArray[np.int64]) -> None:
        """The pending estimates of trials ``rows`` by the reference estimator, as the scheme's
        compiled pass hands them over; their trials resume with them."""
        resume, H_given, status_given, pend_rays, pend_mask = work
        est = estimate_homography(
            pend_rays[rows], self.Xr, mask=pend_mask[rows], refine=True, iterations=ITERATIONS
        )
        H_given[rows] = est.H
        status_given[rows] = est.status
        resume[rows] = 1

    def run(self, T: Array, ids: NDArray[np.uint64], state: tuple[Any, ...], k1: int,
            rec: tuple[Array, Array, Array, Array] | None, record_errors: bool) -> None:  # fmt: skip
        """Each running trial from its next iteration up to ``k1`` (in place)."""
        cfg_i, rec = record_settings(self.cfg_i, rec, record_errors)
        _run_kernel(
            T, ids, *state, self.P, self.prm, self.order, self.Xr, self.control, self.seed, cfg_i,
            self.cfg_f, k1, *rec,
        )  # fmt: skip


def applies(sensor: object, scheme: object) -> bool:
    """Whether this loop runs ``scheme`` on ``sensor``: one central camera, the planar
    homography estimated without RANSAC and refined, Benhimane–Malis' law (exact types)."""
    from omniservo.schemes import HomographyScheme

    if type(sensor) is not UnifiedCamera or type(scheme) is not HomographyScheme:
        return False
    assert isinstance(scheme, HomographyScheme)
    return (
        scheme.plane == "planar" and not scheme.ransac and scheme.refine and type(scheme.law) is HomographyLaw
    )


def bind(
    sensor: object, scheme: object, ref: Any, points_w: Array, order: NDArray[np.int64] | None, settings: Any
) -> FusedHomography | None:
    """The fused run of ``scheme`` on ``sensor`` (``ref`` its reference), or None where this loop
    does not apply."""
    if not applies(sensor, scheme):
        return None
    from omniservo.schemes import HomographyScheme

    assert isinstance(scheme, HomographyScheme)
    camera = cast(UnifiedCamera, sensor)  # applies() checked its exact type
    law = scheme.law
    P = np.ascontiguousarray(points_w, dtype=np.float64)
    N = P.shape[0]
    loop_i, loop_f = loop_settings(settings)
    cfg_i = np.array(
        loop_i + [int(law.max_linear is not None or law.max_angular is not None)], dtype=np.int64
    )
    cfg_f = np.array(
        loop_f
        + [
            law.lambda_v,
            law.lambda_w,
            0.0 if law.max_linear is None else 1.0 / law.max_linear,
            0.0 if law.max_angular is None else 1.0 / law.max_angular,
        ]
    )
    return FusedHomography(
        P,
        np.ascontiguousarray(camera.params),
        np.arange(N, dtype=np.int64) if order is None else np.ascontiguousarray(order, dtype=np.int64),
        np.ascontiguousarray(np.asarray(ref.rays, dtype=np.float64)),
        np.ascontiguousarray(np.asarray(ref.control, dtype=np.float64)),
        np.uint64(settings.noise.seed),
        cfg_i,
        cfg_f,
    )
