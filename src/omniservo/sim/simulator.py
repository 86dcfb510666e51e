"""The lock-step batch servo loop (DESIGN §1–2).

``B`` trials run together: at each iteration the still-running trials observe the target,
their scheme computes a twist, and the plant integrates it exactly over one period,
``wMc ← wMc · exp_se3(twist · dt)`` (ViSP's ``vpSimulatorCamera``). Each trial stops on its
own, for one of the reasons of :data:`STOP_REASONS`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from omniservo.cameras.unified import UnifiedCamera
from omniservo.errors import SetupError
from omniservo.geometry import compose, integrate, inverse, log_so3, matrix_to_pose, rotation_angle
from omniservo.observation import observe
from omniservo.schemes import Scheme
from omniservo.sim.noise import gaussian
from omniservo.sim.stop import CONVERGED, DIVERGED, REASON, RUNNING, classify

Array = NDArray[np.float64]
STOP_REASONS = ("converged", "max_iterations", "features_lost", "degenerate", "diverged")


@dataclass(frozen=True)
class SimSettings:
    """Loop settings: period ``dt`` (s), at most ``iterations``, stop when ‖e‖ < ``stop_error``
    (0: never), Gaussian pixel noise ``noise_px`` (σ, pixels) from ``seed``, and divergence
    when ‖e‖ exceeds ``diverge_ratio`` times its initial value."""

    dt: float = 0.04
    iterations: int = 500
    stop_error: float = 1e-6
    noise_px: float = 0.0
    seed: int = 0
    diverge_ratio: float = 1e3


@dataclass(frozen=True)
class SimResult:
    """The outcome of ``B`` trials; time series have ``K`` = the longest trial's iterations.

    Row ``k`` of a trial holds the pose ``wMc`` at the start of iteration ``k`` (pose vector
    ``[t, θu]``), the twist computed there and ‖e‖ there. Rows at and beyond
    ``iterations[b]`` are NaN: trial ``b`` had stopped. ``final_pose`` is the pose at which it
    stopped; the final errors compare it with the desired pose (metres, degrees).
    """

    poses: Array  # (B, K, 6)
    twists: Array  # (B, K, 6)
    error_norm: Array  # (B, K)
    errors: Array | None  # (B, K, M) when recorded
    converged: NDArray[np.bool_]  # (B,)
    stop_reason: NDArray[np.str_]  # (B,)
    iterations: NDArray[np.int64]  # (B,)
    final_pose: Array  # (B, 6)
    final_translation_error_m: Array  # (B,)
    final_rotation_error_deg: Array  # (B,)
    messages: list[str]
    dt: float
    desired_pose: Array  # (6,)
    extras: dict[str, Any] = field(default_factory=dict)

    @property
    def time(self) -> Array:
        """Time of each row ``(K,)`` in seconds."""
        return np.arange(self.poses.shape[1]) * self.dt

    def trial(self, b: int) -> SimResult:
        """Trial ``b`` alone, trimmed to its own iterations (a batch of one)."""
        n = int(self.iterations[b])
        sl = slice(b, b + 1)
        return SimResult(
            self.poses[sl, :n],
            self.twists[sl, :n],
            self.error_norm[sl, :n],
            None if self.errors is None else self.errors[sl, :n],
            self.converged[sl],
            self.stop_reason[sl],
            self.iterations[sl],
            self.final_pose[sl],
            self.final_translation_error_m[sl],
            self.final_rotation_error_deg[sl],
            [self.messages[b]],
            self.dt,
            self.desired_pose,
            self.extras,
        )


def run(
    camera: UnifiedCamera,
    scheme: Scheme,
    points_w: Array,
    wMcd: Array,
    wMc0: Array,
    settings: SimSettings,
    record_errors: bool = True,
    trial_ids: NDArray[np.int64] | None = None,
    progress: Any = None,
) -> SimResult:
    """Servo ``B`` cameras from ``wMc0: (B, 4, 4)`` towards ``wMcd: (4, 4)``.

    ``points_w: (N, 3)`` are the target points (world frame, metres). ``trial_ids: (B,)``
    name the trials for the noise stream (default ``0…B−1``). ``progress``, if given, is called
    as ``progress(k, running)`` once per iteration. Raises
    :class:`~omniservo.errors.SetupError` when the target is
    not fully visible from the desired pose.
    """
    B = wMc0.shape[0]
    K = settings.iterations
    ids = np.arange(B) if trial_ids is None else np.asarray(trial_ids)
    ref_obs = observe(camera, wMcd[None], points_w)
    if not ref_obs.visible.all():
        hidden = np.flatnonzero(~ref_obs.visible[0]).tolist()
        raise SetupError(f"desired pose: target points {hidden} are not visible from it")
    ref = scheme.reference(ref_obs)

    # Time-major records: row k of every trial is one contiguous block.
    Rt = np.full((K, B, 3, 4), np.nan)
    twists = np.full((K, B, 6), np.nan)
    err_norm = np.full((K, B), np.nan)
    errors: Array | None = None
    e0 = np.full(B, np.nan)
    reason = np.full(B, "max_iterations", dtype=object)
    messages = [""] * B
    iters = np.zeros(B, dtype=np.int64)
    active = np.ones(B, dtype=bool)
    n_active = B
    wMc = np.array(wMc0, dtype=float, copy=True)
    N = points_w.shape[0]

    everyone = np.arange(B)
    for k in range(K):
        if n_active == 0:
            break
        if progress is not None:
            progress(k, n_active)
        idx = everyone if n_active == B else np.flatnonzero(active)
        T = wMc if n_active == B else wMc[idx]
        noise = None
        if settings.noise_px > 0.0:
            noise = settings.noise_px * gaussian(settings.seed, ids[idx], k, (N, 2))
        obs = observe(camera, T, points_w, noise)
        step = scheme.step(obs, ref)
        e0k = e0 if n_active == B else e0[idx]
        en, code = classify(
            obs.visible,
            step.degenerate,
            step.error,
            step.twist,
            e0k,
            settings.diverge_ratio,
            settings.stop_error,
            k == 0,
        )
        if k == 0:
            e0 = e0k
        recorded = (code == RUNNING) | (code == DIVERGED) | (code == CONVERGED)
        if errors is None and record_errors:
            errors = np.full((K, B, step.error.shape[-1]), np.nan)
        all_recorded = bool(recorded.all())
        rows = idx if all_recorded else idx[recorded]
        pick = slice(None) if all_recorded else recorded
        Rt[k, rows] = T[pick, :3, :]
        twists[k, rows] = step.twist[pick]
        err_norm[k, rows] = en[pick]
        if errors is not None:
            errors[k, rows] = step.error[pick]
        iters[rows] = k + 1
        running = code == RUNNING
        if running.all():
            if n_active == B:
                wMc = integrate(wMc, step.twist, settings.dt)
            else:
                wMc[idx] = integrate(T, step.twist, settings.dt)
            continue
        for c in np.unique(code[~running]):
            mask = code == c
            why = REASON[int(c)]
            texts = _messages(why, k, obs.visible, mask, step.why, settings)
            for b, text in zip(idx[mask], texts, strict=True):
                reason[b] = why
                messages[b] = text
        active[idx[~running]] = False
        n_active = int(active.sum())
        if running.any():
            wMc[idx[running]] = integrate(T[running], step.twist[running], settings.dt)

    for b in np.flatnonzero(active):
        messages[b] = f"not converged after {K} iterations (stop_error {settings.stop_error:g})"
    kmax = int(iters.max()) if B else 0
    Rt = Rt[:kmax].transpose(1, 0, 2, 3)
    poses = np.concatenate([Rt[..., 3], log_so3(Rt[..., :3])], axis=-1)
    cdMc = compose(inverse(wMcd)[None], wMc)
    return SimResult(
        poses=poses,
        twists=np.ascontiguousarray(twists[:kmax].transpose(1, 0, 2)),
        error_norm=np.ascontiguousarray(err_norm[:kmax].T),
        errors=None if errors is None else np.ascontiguousarray(errors[:kmax].transpose(1, 0, 2)),
        converged=reason == "converged",
        stop_reason=reason.astype(str),
        iterations=iters,
        final_pose=matrix_to_pose(wMc),
        final_translation_error_m=np.linalg.norm(cdMc[:, :3, 3], axis=-1),
        final_rotation_error_deg=np.degrees(rotation_angle(cdMc[:, :3, :3])),
        messages=messages,
        dt=settings.dt,
        desired_pose=matrix_to_pose(wMcd),
    )


def _messages(
    why: str,
    k: int,
    visible: NDArray[np.bool_],
    mask: NDArray[np.bool_],
    scheme_why: str | list[str],
    settings: SimSettings,
) -> list[str]:
    """One message per trial of ``mask``."""
    rows = np.flatnonzero(mask)
    if why == "features_lost":
        return [
            f"target points {np.flatnonzero(~visible[r]).tolist()} left the camera's view at iteration {k}"
            for r in rows
        ]
    if why == "degenerate":
        reasons = [scheme_why] * len(rows) if isinstance(scheme_why, str) else [scheme_why[r] for r in rows]
        return [f"degenerate geometry at iteration {k}: {text}" for text in reasons]
    if why == "diverged":
        return [
            f"diverged at iteration {k}: the error grew past {settings.diverge_ratio:g}× its initial value "
            "or became non-finite"
        ] * len(rows)
    return [f"converged at iteration {k} (‖e‖ < {settings.stop_error:g})"] * len(rows)
