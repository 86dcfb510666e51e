"""The parts of a fused iteration every scheme on one central camera shares (compiled helpers,
inlined into each scheme's kernel): the path update, the observation with pixel noise, the
reordering of swapped matches, and the close of an iteration — stop test, record, path
statistics and the free flyer's integration. Each reproduces one step of the per-operation
loop (:func:`omniservo.sim.simulator.run`) with the helpers that step's batch kernel uses."""

from __future__ import annotations

from typing import Any

import numba
import numpy as np
from numpy.typing import NDArray

from omniservo.cameras.edge import edge_margin_one
from omniservo.cameras.projection import in_image_one, lift_one, project_one
from omniservo.geometry import in_frame_one, integrate_one, log_so3_one
from omniservo.noise import normals_one
from omniservo.sim.outcomes import iteration_one, step_length_one
from omniservo.sim.stop import CONVERGED, DIVERGED, FEATURES_LOST, RUNNING, classify_one

NON_FINITE_POSE = -1  # the loop's code: the next pose is not finite (the simulator's, too)

# The settings every fused kernel reads at the front of its integer and real setting arrays;
# a scheme's own settings follow (from LOOP_INTS and LOOP_REALS on).
(RECORD, RECORD_ERRORS, NOISY) = range(3)
(DT, RATIO, STOP, SIGMA) = range(4)
LOOP_INTS, LOOP_REALS = 3, 4


def loop_settings(settings: Any) -> tuple[list[int], list[float]]:
    """The front of the setting arrays for a loop's :class:`~omniservo.sim.simulator.SimSettings`
    (the record flags are set per call)."""
    noise = settings.noise
    return [0, 0, int(noise.pixel > 0.0)], [
        settings.dt,
        settings.diverge_ratio,
        settings.stop_error,
        noise.pixel,
    ]


_NO_RECORD = (np.empty((0, 0, 6)), np.empty((0, 0, 6)), np.empty((0, 0)), np.empty((0, 0, 0)))


def record_settings(
    cfg_i: NDArray[np.int64], rec: tuple[Any, ...] | None, record_errors: bool
) -> tuple[NDArray[np.int64], tuple[Any, ...]]:
    """A copy of the integer settings with the record flags of one call, and the record's
    arrays (empty ones for an outcome-only call)."""
    out = cfg_i.copy()
    out[RECORD] = rec is not None
    out[RECORD_ERRORS] = rec is not None and record_errors
    return out, _NO_RECORD if rec is None else rec


@numba.njit(cache=True, inline="always")
def path_one(k, again, b, prev, Tb, st_length, st_turn):  # pragma: no cover - compiled
    """Trial ``b`` is at ``Tb (4, 4)`` at the start of iteration ``k``: the step from ``prev``
    added to its path (PathStats.moved), unless the iteration runs ``again``; ``prev ← Tb``."""
    if k > 0 and not again:
        dl, da = step_length_one(prev, Tb)
        st_length[b] += dl
        st_turn[b] += da
    for i in range(4):
        for c in range(4):
            prev[i, c] = Tb[i, c]


@numba.njit(cache=True, inline="always")
def observe_one(
    T, b, P, prm, noisy, seed, trial, k, sigma, u01, z, pm, ps, prho, pmar, pvis
):  # pragma: no cover
    """UnifiedCamera.observe of the points ``P (N, 3)`` from pose ``T[b]``: normalised points
    ``pm (N, 2)``, rays ``ps (N, 3)``, ranges ``prho (N,)``, edge margins ``pmar (N,)`` and
    visibility ``pvis (N,)``, with ``sigma`` pixels of noise (trial ``trial``, iteration ``k``)
    when ``noisy``."""
    if noisy:
        normals_one(seed, trial, k, u01, z)
    for n in range(P.shape[0]):
        px, py, pz = in_frame_one(T, b, P, n)
        prho[n] = np.sqrt(px * px + py * py + pz * pz)
        tx, ty, pu, pv, _, seen = project_one(px, py, pz, prm)
        pmar[n] = edge_margin_one(tx, ty, pu, pv, prm) if seen else np.nan
        if noisy:
            pu += sigma * z[2 * n]
            pv += sigma * z[2 * n + 1]
            seen = seen and in_image_one(pu, pv, prm)
        pm[n, 0], pm[n, 1], ps[n, 0], ps[n, 1], ps[n, 2], ok = lift_one(pu, pv, prm)
        pvis[n] = seen and ok


@numba.njit(cache=True, inline="always")
def gather_one(order, prho, pmar, pvis, frho, fmar, fvis):  # pragma: no cover - compiled
    """Feature ``j`` is measured point ``order[j]`` (Observation.take): its range, edge margin
    and visibility into ``frho``, ``fmar``, ``fvis`` ``(N,)``; returns whether every feature is
    seen."""
    seen_all = True
    for j in range(order.shape[0]):
        n = order[j]
        frho[j] = prho[n]
        fmar[j] = pmar[n]
        fvis[j] = pvis[n]
        seen_all = seen_all and pvis[n]
    return seen_all


@numba.njit(cache=True, inline="always")
def lift_pixels_one(px, prm, pm, ps, vis):  # pragma: no cover - compiled
    """The step API's measured pixels ``px (N, 2)`` (NaN where unseen) lifted into ``pm (N, 2)``,
    ``ps (N, 3)``, with the usable mask ``vis (N,)`` (finite, in the image, liftable: Servo's
    check); returns whether every point is usable."""
    usable = True
    for n in range(px.shape[0]):
        u, v = px[n, 0], px[n, 1]
        finite = np.isfinite(u) and np.isfinite(v)
        pm[n, 0], pm[n, 1], ps[n, 0], ps[n, 1], ps[n, 2], ok = lift_one(
            u if finite else -1e9, v if finite else -1e9, prm
        )
        vis[n] = finite and in_image_one(u, v, prm) and ok
        usable = usable and vis[n]
    return usable


@numba.njit(cache=True, inline="always")
def step_stop_one(e, tw, degenerate, e0, first, cfg_f):  # pragma: no cover - compiled
    """‖e‖ and the stop code of one step of the step API (classify), ‖e₀‖ in ``e0 (1,)`` (set
    when ``first``)."""
    en = norm_one(e)
    if first:
        e0[0] = en
    finite = True
    for c in range(6):
        finite = finite and np.isfinite(tw[c])
    return en, classify_one(True, degenerate, en, finite, e0[0], cfg_f[RATIO], cfg_f[STOP])


@numba.njit(cache=True, inline="always")
def norm_one(e):  # pragma: no cover - compiled
    """‖e‖, summed in the order of :func:`~omniservo.sim.stop.classify`."""
    s2 = 0.0
    for i in range(e.shape[0]):
        s2 += e[i] * e[i]
    return np.sqrt(s2)


@numba.njit(cache=True, inline="always")
def close_one(
    k, b, seen_all, degenerate, e, tw, frho, fmar, fvis, Tb, E, Tn, cfg_i, cfg_f,
    code, kstop, iters, e0c, vis_stop, kfrom,
    st_e0, st_last, st_ratio, st_ring, st_near, st_peak, st_lost, rec,
):  # fmt: skip  # pragma: no cover - compiled
    """The end of iteration ``k`` of trial ``b`` with the error ``e (M,)`` and twist ``tw (6,)``:
    the stop (classify), the record (``rec``: poses, twists, ‖e‖, errors) and path statistics of
    a recorded row, the integration ``Tb ← Tb · exp(tw dt)`` of a running one (``E``, ``Tn``
    scratch). Returns whether the trial stopped (its code, iteration and, for a lost feature,
    visibility are then set). (Under 30 arguments: Python passes more as one tuple, and Numba
    does not inline such a call.)"""
    dt, ratio, stop_error = cfg_f[DT], cfg_f[RATIO], cfg_f[STOP]
    en = norm_one(e)
    if k == 0:
        e0c[b] = en
    finite = True
    for c in range(6):
        finite = finite and np.isfinite(tw[c])
    why = classify_one(seen_all, degenerate, en, finite, e0c[b], ratio, stop_error)
    if why in (RUNNING, DIVERGED, CONVERGED):
        if cfg_i[RECORD]:
            rec_pose, rec_tw, rec_en, rec_err = rec
            for c in range(3):
                rec_pose[k, b, c] = Tb[c, 3]
            log_so3_one(Tb, rec_pose[k, b], 3)
            for c in range(6):
                rec_tw[k, b, c] = tw[c]
            rec_en[k, b] = en
            if cfg_i[RECORD_ERRORS]:
                for i in range(e.shape[0]):
                    rec_err[k, b, i] = e[i]
        iteration_one(k, b, en, tw, frho, fmar, fvis, st_e0, st_last, st_ratio, st_ring, st_near, st_peak)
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
    if why == RUNNING:
        return False
    code[b] = why
    kstop[b] = k
    if why == FEATURES_LOST:
        st_lost[b] = k
        for j in range(fvis.shape[0]):
            vis_stop[b, j] = fvis[j]
    return True
