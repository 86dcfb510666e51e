"""The fused run of Plücker-ray servoing (Comport et al. 2011) on a camera rig: each sub-camera's
points as viewing lines in the rig frame, referred to the sub-cameras' known centres, the
pseudo-inverse law of eq. (10) on the rig's twist, the free-flying rig.

One compiled loop per trial does what the per-operation loop does with one batch call per
operation: observe through every sub-camera (the rig's observation kernel, pixel, direction and
moment noise included), reorder swapped matches, stack ``e = 𝓛 − 𝓛*`` (eq. 12) and the
interaction matrix of eq. (19–21) (:func:`~omniservo.features.rays.ray_blocks_one`), solve
``v = −λ L̂⁺ e`` (the pseudo-inverse law's helpers of :mod:`omniservo.sim.fused.points`, with
the same pause for the systems only the SVD decides), then the shared close of the iteration.
The generalised parametrisation (``P⊥`` anchors, the bias, the range floor) keeps the
per-operation loop. ``tests/sim/test_fused.py`` holds the two loops to 1e-12 per iteration.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, cast

import numba
import numpy as np
from numpy.typing import NDArray

from omniservo._batch import chunk_range, run_kernel
from omniservo.cameras.edge import edge_margin_one
from omniservo.cameras.projection import in_image_one, lift_one, project_one
from omniservo.cameras.rig import CameraRig, plucker_one
from omniservo.control import AdaptiveGain, ConstantGain, PseudoInverseLaw
from omniservo.features.rays import MIN_DEPTH, ray_blocks_one
from omniservo.geometry import in_frame_one, to_frame_one
from omniservo.noise import normals_one
from omniservo.sim.fused.central import NOISY, SIGMA, close_one, path_one, record_settings
from omniservo.sim.fused.contract import PENDING
from omniservo.sim.fused.points import (
    _DEPTH,
    _INTERACTION,
    _KIND,
    _RCOND,
    PseudoInverseWork,
    gain_one,
    law_settings,
    select_one,
    solve_one,
    twist_one,
)
from omniservo.sim.stop import RUNNING

Array = NDArray[np.float64]

COMPONENTS = {"both": 0, "direction": 1, "moment": 2}
# reals after the pseudo-inverse law's: the direction and moment noise (σ)
(_SIG_DIR, _SIG_MOM) = (-2, -1)


@numba.njit(cache=True, inline="always")
def _observe_rig_one(
    T, b, P, rMc, prm, fcam, fpt, C, noisy, sig_px, sig_dir, sig_mom, z3, prho, pmar, pvis, pdir, pmom
):  # pragma: no cover
    """CameraRig.observe of its features from rig pose ``T[b]`` (the rig kernel's steps): ranges
    ``prho (F,)``, edge margins ``pmar (F,)``, visibility ``pvis (F,)`` and the measured lines
    ``pdir``, ``pmom`` ``(1, F, 3)`` (rig frame), with the trial's standard normals
    ``z3 (1, F, 8)`` when ``noisy``."""
    for j in range(fcam.shape[0]):
        kc = fcam[j]
        xr, yr, zr = in_frame_one(T, b, P, fpt[j])
        x, y, z = to_frame_one(rMc, kc, xr, yr, zr)  # X_c = rRcᵀ (X_r − rtc)
        prho[j] = np.sqrt(x * x + y * y + z * z)
        p = prm[kc]
        tx, ty, u, v, _, seen = project_one(x, y, z, p)
        pmar[j] = edge_margin_one(tx, ty, u, v, p) if seen else np.nan
        if noisy and sig_px > 0.0:
            u += sig_px * z3[0, j, 0]
            v += sig_px * z3[0, j, 1]
            seen = seen and in_image_one(u, v, p)
        _, _, sx, sy, sz, ok = lift_one(u, v, p)
        pvis[j] = seen and ok
        qx = rMc[kc, 0, 0] * sx + rMc[kc, 0, 1] * sy + rMc[kc, 0, 2] * sz
        qy = rMc[kc, 1, 0] * sx + rMc[kc, 1, 1] * sy + rMc[kc, 1, 2] * sz
        qz = rMc[kc, 2, 0] * sx + rMc[kc, 2, 1] * sy + rMc[kc, 2, 2] * sz
        plucker_one(qx, qy, qz, C, j, z3, 0, sig_dir, sig_mom, pdir, pmom)  # σ 0 where not noisy


@run_kernel
def _run_kernel(
    T, ids, code, kstop, iters, e0c, vis_stop, detail, kfrom, resume, x_given, rank_given, pend_A, pend_e,
    st_e0, st_last, st_ratio, st_ring, st_near, st_length, st_turn, st_peak, st_prev, st_lost,
    P, rMc, prm, fcam, fpt, C, order, s_ref, L_ref, depth_ref, use, seed, cfg_i, cfg_f, k1,
    rec_pose, rec_tw, rec_en, rec_err, nchunks,
):  # fmt: skip  # pragma: no cover - compiled
    """Iterations ``kfrom[b] … k1−1`` of every trial still running, in place (the pause and
    resume of :mod:`omniservo.sim.fused.points`). ``detail[b]``: 1 where a degenerate stop had
    a point at its line's centre, 0 for a rank-deficient matrix."""
    F = fcam.shape[0]
    comp = cfg_i[_KIND]
    M = e_rows(comp, F)
    nused = 0
    for i in range(6):
        nused += use[i]
    rcond = cfg_f[_RCOND]
    noisy = cfg_i[NOISY] != 0
    sig_px, sig_dir, sig_mom = (
        cfg_f[SIGMA],
        cfg_f[cfg_f.shape[0] + _SIG_DIR],
        cfg_f[cfg_f.shape[0] + _SIG_MOM],
    )
    rec = (rec_pose, rec_tw, rec_en, rec_err)
    work = (resume, x_given, rank_given, pend_A, pend_e)
    for chunk in numba.prange(nchunks):
        prho = np.empty(F)
        pmar = np.empty(F)
        pvis = np.empty(F, dtype=np.bool_)
        pdir = np.empty((1, F, 3))
        pmom = np.empty((1, F, 3))
        frho = np.empty(F)
        fmar = np.empty(F)
        fvis = np.empty(F, dtype=np.bool_)
        e = np.empty(M)
        Lc = np.empty((M, 6))
        A = np.empty((M, 6))
        Lq = np.empty((3, 6))
        Lm = np.empty((3, 6))
        x = np.empty(6)
        tw = np.empty(6)
        G = np.empty((6, 6))
        Cf = np.empty((6, 6))
        Ci = np.empty((6, 6))
        g = np.empty(6)
        y = np.empty(6)
        E = np.empty((3, 4))
        Tn = np.empty((4, 4))
        z = np.empty(8 * F)
        z3 = z.reshape((1, F, 8))
        u01 = np.empty(8 * F + 1)
        for b in chunk_range(chunk, nchunks, T.shape[0]):
            if code[b] != RUNNING:
                continue
            Tb = T[b]
            prev = st_prev[b]
            for k in range(kfrom[b], k1):
                again = resume[b] != 0
                path_one(k, again, b, prev, Tb, st_length, st_turn)
                if noisy:
                    normals_one(seed, ids[b], k, u01, z)
                _observe_rig_one(
                    T,
                    b,
                    P,
                    rMc,
                    prm,
                    fcam,
                    fpt,
                    C,
                    noisy,
                    sig_px,
                    sig_dir,
                    sig_mom,
                    z3,
                    prho,
                    pmar,
                    pvis,
                    pdir,
                    pmom,
                )
                seen_all = True
                near = False
                for j in range(F):  # feature j is measured line order[j] (Observation.take)
                    n = order[j]
                    frho[j] = prho[n]
                    fmar[j] = pmar[n]
                    fvis[j] = pvis[n]
                    seen_all = seen_all and pvis[n]
                    for c in range(3):
                        q, mo = pdir[0, n, c], pmom[0, n, c]
                        if comp == 0:
                            e[3 * j + c] = q - s_ref[3 * j + c]
                            e[3 * F + 3 * j + c] = mo - s_ref[3 * F + 3 * j + c]
                        elif comp == 1:
                            e[3 * j + c] = q - s_ref[3 * j + c]
                        else:
                            e[3 * j + c] = mo - s_ref[3 * j + c]
                    r = prho[n] if cfg_i[_DEPTH] == 0 else depth_ref[j]
                    if abs(r) < MIN_DEPTH:  # P at its line's centre: the rate is unbounded
                        r = 1.0
                        near = True
                    if cfg_i[_INTERACTION] != 1:
                        ray_blocks_one(
                            pdir[0, n, 0], pdir[0, n, 1], pdir[0, n, 2], C[n, 0], C[n, 1], C[n, 2], r, Lq, Lm
                        )
                        for i in range(3):
                            for c in range(6):
                                if comp == 0:
                                    Lc[3 * j + i, c] = Lq[i, c]
                                    Lc[3 * F + 3 * j + i, c] = Lm[i, c]
                                elif comp == 1:
                                    Lc[3 * j + i, c] = Lq[i, c]
                                else:
                                    Lc[3 * j + i, c] = Lm[i, c]
                select_one(Lc, L_ref, cfg_i, A)
                lam = gain_one(e, cfg_i, cfg_f)
                rank = solve_one(b, again, A, e, use, nused, rcond, G, Cf, Ci, g, y, x, work)
                if rank < 0:  # lstsq decides (its SVD, from Python): pause here
                    code[b] = PENDING
                    kfrom[b] = k
                    break
                twist_one(x, lam, cfg_i, cfg_f, tw)
                if close_one(
                    k, b, seen_all, rank != nused or near, e, tw, frho, fmar, fvis, Tb, E, Tn, cfg_i, cfg_f,
                    code, kstop, iters, e0c, vis_stop, kfrom,
                    st_e0, st_last, st_ratio, st_ring, st_near, st_peak, st_lost, rec,
                ):  # fmt: skip
                    detail[b] = 1 if near else 0
                    break


@numba.njit(cache=True, inline="always")
def e_rows(comp, F):  # pragma: no cover - compiled
    """The error's length: 6 per line with both halves, 3 with one."""
    return 6 * F if comp == 0 else 3 * F


@dataclass(frozen=True)
class FusedPlucker(PseudoInverseWork):
    """A Plücker-ray run on a rig bound for the fused loop: the target, the rig's poses,
    kernel parameters and centres, the features (sub-camera and point per line), the reference
    ``s*``, ``L*`` and ranges, and the law's and loop's settings."""

    P: Array
    rMc: Array
    prm: Array
    fcam: NDArray[np.int64]
    fpt: NDArray[np.int64]
    C: Array
    order: NDArray[np.int64]
    s_ref: Array
    L_ref: Array
    depth_ref: Array
    use: NDArray[np.int64]
    seed: np.uint64
    cfg_i: NDArray[np.int64]
    cfg_f: Array
    rank_sentence: str
    anchor_sentence: str

    def degenerate_why(self, detail: int) -> str:
        """The sentence of a degenerate stop: a point at its line's centre, or the rank."""
        return self.anchor_sentence if detail else self.rank_sentence

    def step(
        self, pixels: Array, e0: Array, first: bool
    ) -> tuple[bool, float, int, int, NDArray[np.bool_], Array]:
        """The step API takes one camera, not a rig: never done here."""
        return False, float("nan"), 0, 0, np.zeros(0, dtype=bool), np.zeros(6)

    def run(self, T: Array, ids: NDArray[np.uint64], state: tuple[Any, ...], k1: int,
            rec: tuple[Array, Array, Array, Array] | None, record_errors: bool) -> None:  # fmt: skip
        """Each running trial from its next iteration up to ``k1`` (in place)."""
        cfg_i, rec = record_settings(self.cfg_i, rec, record_errors)
        _run_kernel(
            T, ids, *state, self.P, self.rMc, self.prm, self.fcam, self.fpt, self.C, self.order, self.s_ref,
            self.L_ref, self.depth_ref, self.use, self.seed, cfg_i, self.cfg_f, k1, *rec,
        )  # fmt: skip


def applies(sensor: object, scheme: object) -> bool:
    """Whether this loop runs ``scheme`` on ``sensor``: a camera rig, Plücker rays referred to
    the known centres, the pseudo-inverse law with a constant or adaptive gain (exact types)."""
    from omniservo.schemes import PluckerScheme

    if type(sensor) is not CameraRig or type(scheme) is not PluckerScheme:
        return False
    assert isinstance(scheme, PluckerScheme)
    return (
        scheme.feature.parametrisation == "known-centre"
        and type(scheme.law) is PseudoInverseLaw
        and type(scheme.law.gain) in (ConstantGain, AdaptiveGain)
    )


def bind(
    sensor: object, scheme: object, ref: Any, points_w: Array, order: NDArray[np.int64] | None, settings: Any,
    features: Any = None,
) -> FusedPlucker | None:  # fmt: skip
    """The fused run of ``scheme`` on the rig ``sensor`` (``ref`` its reference, ``features`` the
    rig's :class:`~omniservo.observation.FeatureSet`), or None where this loop does not apply."""
    if not applies(sensor, scheme) or features is None:
        return None
    from omniservo.schemes import _AT_ANCHOR, PluckerScheme, plucker_rank_message

    assert isinstance(scheme, PluckerScheme)
    rig = cast(CameraRig, sensor)
    law = scheme.law
    F = int(features.count)
    cfg_i, cfg_f = law_settings(settings, law, COMPONENTS[scheme.feature.components], scheme.depth == "true")
    cfg_f = np.concatenate([cfg_f, [settings.noise.direction, settings.noise.moment]])
    if settings.noise.on_lines:
        cfg_i[NOISY] = 1
    M = (6 if scheme.feature.components == "both" else 3) * F
    fcam = np.ascontiguousarray(features.camera_index, dtype=np.int64)
    return FusedPlucker(
        np.ascontiguousarray(points_w, dtype=np.float64),
        np.ascontiguousarray(rig.rMc, dtype=np.float64),
        np.ascontiguousarray(rig._prm),
        fcam,
        np.ascontiguousarray(features.point_index, dtype=np.int64),
        np.ascontiguousarray(rig.centres[fcam]),
        np.arange(F, dtype=np.int64) if order is None else np.ascontiguousarray(order, dtype=np.int64),
        np.ascontiguousarray(np.asarray(ref.s, dtype=np.float64).reshape(M)),
        np.zeros((M, 6))
        if ref.L is None
        else np.ascontiguousarray(np.asarray(ref.L, dtype=np.float64).reshape(M, 6)),
        np.ascontiguousarray(np.asarray(ref.depth, dtype=np.float64).reshape(F)),
        np.asarray(law.dof, dtype=np.int64),
        np.uint64(settings.noise.seed),
        cfg_i,
        cfg_f,
        plucker_rank_message(F, sum(law.dof)),
        _AT_ANCHOR,
    )
