"""The lock-step batch servo loop (DESIGN §1–2).

The batch loop: the per-operation driver, the choice of the fused one
(:mod:`omniservo.sim.fused_driver`) and the outcomes both return; its settings are in
:mod:`omniservo.sim.settings`, its full record in :mod:`omniservo.sim.records`.

``B`` trials run together: at each iteration the still-running trials observe the target
through their :class:`~omniservo.cameras.sensor.Sensor`, their scheme computes a step, and
the :class:`~omniservo.sim.plant.Plant` executes it over one period (by default the
free-flying sensor, ``wMs ← wMs · exp_se3(twist · dt)`` as ViSP's ``vpSimulatorCamera``). Each
trial stops on its own, for one of the reasons of :data:`STOP_REASONS`. Nothing here knows which
sensor, feature, law or plant it runs.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal, overload

import numpy as np
from numpy.typing import NDArray

from omniservo.cameras.sensor import Sensor
from omniservo.errors import SetupError
from omniservo.geometry import compose, inverse, matrix_to_pose, rotation_angle
from omniservo.observation import FeatureSet
from omniservo.schemes import Scheme
from omniservo.sim.fused import bind_fused
from omniservo.sim.fused.central import NON_FINITE_POSE
from omniservo.sim.fused_driver import loop_fused
from omniservo.sim.outcomes import Outcomes, PathStats
from omniservo.sim.plant import FreeFlyer, Plant
from omniservo.sim.records import Records
from omniservo.sim.settings import SimSettings
from omniservo.sim.stop import (
    CONVERGED,
    DIVERGED,
    PLAUSIBLE_ANGULAR,
    PLAUSIBLE_LINEAR,
    RUNNING,
    classify,
    stop_message,
    trial_message,
)
from omniservo.status import STOP_REASONS, StopReason

Array = NDArray[np.float64]
__all__ = ["STOP_REASONS", "Outcomes", "SimResult", "SimSettings", "run"]


@dataclass(frozen=True)
class SimResult:
    """The full record of ``B`` trials; time series have ``K`` = the longest trial's iterations.

    Row ``k`` of a trial holds the pose ``wMc`` at the start of iteration ``k`` (pose vector
    ``[t, θu]``), the twist computed there and ‖e‖ there. Rows at and beyond
    ``iterations[b]`` are NaN: trial ``b`` had stopped. ``outcomes`` holds what an
    outcome-only run keeps (:class:`~omniservo.sim.outcomes.Outcomes`: the stop, the final
    pose and the path statistics); its main fields are also attributes of the result
    (``converged``, ``stop_reason``, ``iterations``, ``final_pose``, the final errors in metres
    and degrees, ``messages``, ``dt``, ``desired_pose``).
    """

    poses: Array  # (B, K, 6)
    twists: Array  # (B, K, 6)
    error_norm: Array  # (B, K)
    errors: Array | None  # (B, K, M) when recorded
    outcomes: Outcomes

    # the outcome fields, as attributes of the full record too
    @property
    def converged(self) -> NDArray[np.bool_]:
        return self.outcomes.converged

    @property
    def stop_reason(self) -> NDArray[np.str_]:
        return self.outcomes.stop_reason

    @property
    def iterations(self) -> NDArray[np.int64]:
        return self.outcomes.iterations

    @property
    def final_pose(self) -> Array:
        return self.outcomes.final_pose

    @property
    def final_translation_error_m(self) -> Array:
        return self.outcomes.final_translation_error_m

    @property
    def final_rotation_error_deg(self) -> Array:
        return self.outcomes.final_rotation_error_deg

    @property
    def messages(self) -> list[str]:
        return self.outcomes.messages

    @property
    def dt(self) -> float:
        return self.outcomes.dt

    @property
    def desired_pose(self) -> Array:
        return self.outcomes.desired_pose

    @property
    def time(self) -> Array:
        """Time of each row ``(K,)`` in seconds."""
        return np.arange(self.poses.shape[1], dtype=np.float64) * self.dt

    def trial(self, b: int) -> SimResult:
        """Trial ``b`` alone, trimmed to its own iterations (a batch of one)."""
        n = int(self.iterations[b])
        sl = slice(b, b + 1)
        return SimResult(
            self.poses[sl, :n],
            self.twists[sl, :n],
            self.error_norm[sl, :n],
            None if self.errors is None else self.errors[sl, :n],
            self.outcomes.trial(b),
        )


Record = Literal["full", "final"]


@overload
def run(
    sensor: Sensor,
    scheme: Scheme,
    points_w: Array,
    wMsd: Array,
    start: Array,
    settings: SimSettings,
    record_errors: bool = ...,
    trial_ids: NDArray[np.int64] | None = ...,
    progress: Any = ...,
    plant: Plant | None = ...,
    record: Literal["full"] = ...,
) -> SimResult: ...


@overload
def run(
    sensor: Sensor,
    scheme: Scheme,
    points_w: Array,
    wMsd: Array,
    start: Array,
    settings: SimSettings,
    record_errors: bool = ...,
    trial_ids: NDArray[np.int64] | None = ...,
    progress: Any = ...,
    plant: Plant | None = ...,
    *,
    record: Literal["final"],
) -> Outcomes: ...


@overload
def run(
    sensor: Sensor,
    scheme: Scheme,
    points_w: Array,
    wMsd: Array,
    start: Array,
    settings: SimSettings,
    record_errors: bool = ...,
    trial_ids: NDArray[np.int64] | None = ...,
    progress: Any = ...,
    plant: Plant | None = ...,
    record: Record = ...,
) -> SimResult | Outcomes: ...


def run(
    sensor: Sensor,
    scheme: Scheme,
    points_w: Array,
    wMsd: Array,
    start: Array,
    settings: SimSettings,
    record_errors: bool = True,
    trial_ids: NDArray[np.int64] | None = None,
    progress: Any = None,
    plant: Plant | None = None,
    record: Record = "full",
) -> SimResult | Outcomes:
    """Servo ``B`` trials from the plant states ``start: (B, …)`` towards the sensor pose
    ``wMsd: (4, 4)``.

    ``sensor`` measures ``points_w: (N, 3)`` (the target, world frame, metres); its features are
    those it measures at the desired pose. ``plant`` carries the sensor and executes each step
    (default :class:`~omniservo.sim.plant.FreeFlyer`, whose states are the sensor poses
    ``wMs: (B, 4, 4)``). ``trial_ids: (B,)`` name the trials for the noise stream (default
    ``0…B−1``). ``progress``, if given, is called as ``progress(k, running)`` once per
    iteration. ``record = "full"`` returns the :class:`SimResult` with every trial's
    trajectory; ``"final"`` returns only the :class:`~omniservo.sim.outcomes.Outcomes`, in
    memory O(B) whatever the number of iterations — the same outcomes, trial by trial. Raises
    :class:`~omniservo.errors.SetupError` when the target is not fully visible from the desired
    pose.
    """
    if record not in ("full", "final"):
        raise ValueError(f"record: expected 'full' or 'final', got {record!r}")
    plant = FreeFlyer() if plant is None else plant
    start = np.asarray(start, dtype=float)
    B = start.shape[0]
    ids = np.arange(B) if trial_ids is None else np.asarray(trial_ids)
    features = sensor.features(wMsd, points_w)
    _check_seen(features, points_w)
    ref_obs = sensor.observe(wMsd[None], points_w, features)
    if not ref_obs.visible.all():
        raise SetupError(f"desired pose: {features.names(ref_obs.visible[0])} are not visible from it")
    ref = scheme.reference(ref_obs)

    rec = Records(B, settings.iterations) if record == "full" else None
    stats = PathStats(B, settings.window)
    order = settings.match_order(features.count)
    fused = (
        bind_fused(sensor, scheme, plant, ref, points_w, order, settings, features)
        if settings.fused
        else None
    )
    if fused is not None:
        final, alive, reason, messages, iters = loop_fused(
            fused, start, ids, settings, features, stats, rec, record_errors, progress
        )
    else:
        final, alive, reason, messages, iters = _loop(
            sensor, scheme, points_w, ref, start, ids, settings, features, order, stats, rec, record_errors,
            progress, plant,
        )  # fmt: skip
    return _finish(final, alive, reason, messages, iters, stats, rec, plant, wMsd, settings)


def _loop(
    sensor: Sensor,
    scheme: Scheme,
    points_w: Array,
    ref: Any,
    start: Array,
    ids: NDArray[np.int64],
    settings: SimSettings,
    features: FeatureSet,
    order: NDArray[np.int64] | None,
    stats: PathStats,
    rec: Records | None,
    record_errors: bool,
    progress: Any,
    plant: Plant,
) -> tuple[Array, NDArray[np.int64], NDArray[np.object_], list[str], NDArray[np.int64]]:
    """The per-operation loop: each iteration one batch call per operation, over the trials
    still running. Returns the final states, the trials that ran out of iterations, the stop
    reasons, the messages and the iterations run."""
    B, K = start.shape[0], settings.iterations
    reason = np.full(B, StopReason.MAX_ITERATIONS.label, dtype=object)
    messages = [""] * B
    iters = np.zeros(B, dtype=np.int64)
    final = np.array(start, dtype=float, copy=True)  # each trial's state when it stopped
    # The state of the running trials only, compacted whenever some stop: the hot loop then
    # works on contiguous arrays; ``alive`` maps its rows to trial indices.
    alive = np.arange(B)
    bounds = (settings.stop_error, settings.diverge_ratio)  # of the stop messages
    X = final.copy()
    e0 = np.full(B, np.nan)

    for k in range(K):
        if alive.size == 0:
            break
        if progress is not None:
            progress(k, alive.size)
        T = plant.sensor_pose(X)
        if k == 0:
            stats.start(T)
        else:
            stats.moved(alive, T)
        obs = sensor.observe(T, points_w, features, settings.noise, ids[alive], k)
        if order is not None:
            obs = obs.take(order)
        # a scheme that keeps per-trial state (smooth start) is told which trials (batch indices)
        # and when
        trial_aware = getattr(scheme, "step_trials", None)
        step = scheme.step(obs, ref) if trial_aware is None else trial_aware(obs, ref, alive, k)
        en, code = classify(
            obs.visible,
            step.degenerate,
            step.error,
            step.twist,
            e0,
            settings.diverge_ratio,
            settings.stop_error,
            k == 0,
        )
        recorded = (code == RUNNING) | (code == DIVERGED) | (code == CONVERGED)
        if recorded.all():
            rows, rT, rtwist, ren, rerror = alive, T, step.twist, en, step.error
            rvisible, rrho, rmargin = obs.visible, obs.rho, obs.margin
        else:
            rows, rT, rtwist, ren = alive[recorded], T[recorded], step.twist[recorded], en[recorded]
            rerror, rvisible, rrho = step.error[recorded], obs.visible[recorded], obs.rho[recorded]
            rmargin = None if obs.margin is None else obs.margin[recorded]
        if rec is not None:
            rec.write(k, rows, rT, rtwist, ren, rerror if record_errors else None)
        stats.iteration(k, rows, ren, rtwist, rrho, rvisible, rmargin)
        iters[rows] = k + 1
        running = code == RUNNING
        # every row moves (the plant's rows are independent), the stopped ones are dropped: no
        # copy of the step's arrays for the rows still running
        moved = plant.apply(X, step, settings.dt)
        bad = running & ~np.isfinite(moved.reshape(moved.shape[0], -1)).all(axis=1)
        if bad.any():
            code[bad] = NON_FINITE_POSE  # stopped here, at its last finite state
            running = running & ~bad
        if running.all():
            X = moved
            continue
        for c in np.unique(code[~running]):
            rows = np.flatnonzero(code == c)
            if c == NON_FINITE_POSE:
                reason[alive[rows]] = StopReason.DIVERGED.label
                for b in alive[rows].tolist():
                    messages[b] = (
                        f"diverged at iteration {k}: the step made the pose non-finite "
                        "(the final pose is the last finite one)"
                    )
                continue
            why = StopReason(int(c))
            reason[alive[rows]] = why.label
            if why is StopReason.FEATURES_LOST:
                stats.lost_at(k, alive[rows])
            if why is StopReason.FEATURES_LOST or (
                why is StopReason.DEGENERATE and not isinstance(step.why, str)
            ):
                for r in rows.tolist():  # a sentence per trial: what it lost, or why
                    messages[alive[r]] = trial_message(
                        why,
                        k,
                        r,
                        obs.visible,
                        step.why,
                        *bounds,
                        features,
                    )
            else:
                text = trial_message(
                    why,
                    k,
                    int(rows[0]),
                    obs.visible,
                    step.why,
                    *bounds,
                    features,
                )
                for b in alive[rows].tolist():
                    messages[b] = text
        final[alive[~running]] = X[~running]
        X = moved[running]
        alive, e0 = alive[running], e0[running]

    final[alive] = X
    return final, alive, reason, messages, iters


def _finish(
    final: Array,
    alive: NDArray[np.int64],
    reason: NDArray[np.object_],
    messages: list[str],
    iters: NDArray[np.int64],
    stats: PathStats,
    rec: Records | None,
    plant: Plant,
    wMsd: Array,
    settings: SimSettings,
) -> SimResult | Outcomes:
    """The outcomes (and with a record the :class:`SimResult`) of a finished loop."""
    text = stop_message(StopReason.MAX_ITERATIONS, settings.iterations, stop_error=settings.stop_error)
    for b in alive.tolist():
        messages[b] = text
    final_pose = plant.sensor_pose(final)
    if alive.size:  # the last period of the trials that ran out of iterations
        stats.moved(alive, final_pose[alive])
    peak = stats.peak
    for b in np.flatnonzero((peak[:, 0] > PLAUSIBLE_LINEAR) | (peak[:, 1] > PLAUSIBLE_ANGULAR)).tolist():
        messages[b] += (
            f"; warning: commanded twists up to {peak[b, 0]:.3g} m/s and {peak[b, 1]:.3g} rad/s, beyond "
            f"what a robot executes ({PLAUSIBLE_LINEAR:g} m/s, {PLAUSIBLE_ANGULAR:g} rad/s): set "
            "control.max_linear and max_angular"
        )
    sdMs = compose(inverse(wMsd)[None], final_pose)
    window_mean, window_max = stats.window_stats()
    near_m, margin_px = stats.nearest()
    outcomes = Outcomes(
        converged=reason == "converged",
        stop_reason=reason.astype(str),
        iterations=iters,
        final_pose=matrix_to_pose(final_pose),
        final_translation_error_m=np.linalg.norm(sdMs[:, :3, 3], axis=-1),
        final_rotation_error_deg=np.degrees(rotation_angle(sdMs[:, :3, :3])),
        messages=messages,
        dt=settings.dt,
        desired_pose=matrix_to_pose(wMsd),
        window=stats.window,
        initial_error_norm=stats.e0,
        final_error_norm=stats.last,
        max_error_ratio=stats.ratio,
        window_error_mean=window_mean,
        window_error_max=window_max,
        window_error_first=stats.window_first(iters),
        min_range_m=near_m,
        min_edge_margin_px=margin_px,
        path_length_m=stats.length,
        path_rotation_deg=stats.turn,
        lost_iteration=stats.lost,
        peak_linear_speed=peak[:, 0].copy(),
        peak_angular_speed=peak[:, 1].copy(),
    )
    if rec is None:
        return outcomes
    poses, twists, err_norm, errors = rec.trial_major(iters)
    return SimResult(poses=poses, twists=twists, error_norm=err_norm, errors=errors, outcomes=outcomes)


def _check_seen(features: FeatureSet, points_w: Array) -> None:
    """Every target point must be measured by some sub-camera at the desired pose."""
    unseen = np.setdiff1d(np.arange(np.asarray(points_w).shape[0]), features.point_index)
    if unseen.size:
        raise SetupError(f"desired pose: target points {unseen.tolist()} are seen by no camera of the rig")
