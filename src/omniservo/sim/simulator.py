"""The lock-step batch servo loop (DESIGN §1–2).

``B`` trials run together: at each iteration the still-running trials observe the target,
their scheme computes a twist, and the plant integrates it exactly over one period,
``wMc ← wMc · exp_se3(twist · dt)`` (ViSP's ``vpSimulatorCamera``). Each trial stops on its
own, for one of the reasons of :data:`STOP_REASONS`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from omniservo.cameras.generalised import GeneralisedCamera
from omniservo.cameras.rig import CameraRig, FeatureSet
from omniservo.cameras.unified import UnifiedCamera
from omniservo.errors import SetupError
from omniservo.geometry import compose, integrate, inverse, matrix_to_pose, rotation_angle
from omniservo.observation import Observation, observe
from omniservo.schemes import Scheme
from omniservo.sim.noise import gaussian
from omniservo.sim.stop import CONVERGED, DIVERGED, REASON, RUNNING, classify

Array = NDArray[np.float64]
STOP_REASONS = ("converged", "max_iterations", "features_lost", "degenerate", "diverged")


@dataclass(frozen=True)
class SimSettings:
    """Loop settings: period ``dt`` (s), at most ``iterations``, stop when ‖e‖ < ``stop_error``
    (0: never), Gaussian pixel noise ``noise_px`` (σ, pixels) from ``seed``, and divergence
    when ‖e‖ exceeds ``diverge_ratio`` times its initial value; ``swapped_matches`` are pairs of
    points whose current measurements are exchanged (matching errors, i.e. outliers).
    Generalised cameras (rigs, ray cameras) also take Gaussian noise on the measured lines:
    ``noise_direction`` (σ, added to the unit direction, then renormalised) and
    ``noise_moment`` (σ in metres, added to the moment), independently (Comport Fig. 4)."""

    dt: float = 0.04
    iterations: int = 500
    stop_error: float = 1e-6
    noise_px: float = 0.0
    seed: int = 0
    diverge_ratio: float = 1e3
    swapped_matches: tuple[tuple[int, int], ...] = ()
    noise_direction: float = 0.0
    noise_moment: float = 0.0

    def match_order(self, n: int) -> NDArray[np.int64] | None:
        """The wrong association of measurements to points that ``swapped_matches`` injects:
        the measurement of point ``j`` is reported as point ``i``'s and vice versa."""
        if not self.swapped_matches:
            return None
        order = np.arange(n)
        for i, j in self.swapped_matches:
            order[i], order[j] = order[j], order[i]
        return order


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
        )


Sensor = UnifiedCamera | CameraRig | GeneralisedCamera


class _Sensor:
    """One interface over central cameras (features = target points) and generalised cameras
    (features = the (point, camera) pairs visible at the desired pose)."""

    def __init__(self, camera: Sensor, points_w: Array, wMcd: Array, settings: SimSettings) -> None:
        self.camera, self.points_w, self.settings = camera, points_w, settings
        self.features: FeatureSet | None = None
        if not isinstance(camera, UnifiedCamera):
            self.features = camera.features(wMcd, points_w)
            unseen = np.setdiff1d(np.arange(points_w.shape[0]), self.features.point_index)
            if unseen.size:
                raise SetupError(
                    f"desired pose: target points {unseen.tolist()} are seen by no camera of the rig"
                )
        self.count = points_w.shape[0] if self.features is None else self.features.point_index.size

    def observe(self, T: Array, ids: NDArray[np.int64] | None, k: int) -> Observation:
        """The observation from poses ``T: (B, 4, 4)``; noise for trials ``ids`` at iteration
        ``k`` (``ids=None``: noise-free)."""
        s = self.settings
        if self.features is None:
            noise = None
            if ids is not None and s.noise_px > 0.0:
                noise = s.noise_px * gaussian(s.seed, ids, k, (self.count, 2))
            return observe(self.camera, T, self.points_w, noise)
        noisy = ids is not None and (s.noise_px > 0.0 or s.noise_direction > 0.0 or s.noise_moment > 0.0)
        z = gaussian(s.seed, ids, k, (self.count, 8)) if noisy else None
        return self.camera.observe(
            T, self.points_w, self.features, z, s.noise_px, s.noise_direction, s.noise_moment
        )

    def names(self, visible: NDArray[np.bool_]) -> str:
        """The features one trial does not see, named for a message."""
        hidden = np.flatnonzero(~visible).tolist()
        if self.features is None:
            return f"target points {hidden}"
        return "rays of " + ", ".join(self.features.label(j) for j in hidden)

    def lost(self, visible: NDArray[np.bool_]) -> str:
        """What happened to the features one trial no longer sees (a clause)."""
        return f"{self.names(visible)} left the camera's view"


def run(
    camera: Sensor,
    scheme: Scheme,
    points_w: Array,
    wMcd: Array,
    wMc0: Array,
    settings: SimSettings,
    record_errors: bool = True,
    trial_ids: NDArray[np.int64] | None = None,
    progress: Any = None,
    sensor: Any = None,
) -> SimResult:
    """Servo ``B`` cameras from ``wMc0: (B, 4, 4)`` towards ``wMcd: (4, 4)``.

        ``points_w: (N, 3)`` are the target points (world frame, metres). ``trial_ids: (B,)``
        name the trials for the noise stream (default ``0…B−1``). ``progress``, if given, is called
        as ``progress(k, running)`` once per iteration. ``sensor`` replaces the ideal projection
        of ``points_w`` (e.g. :class:`omniservo.imaging.loop.ImagingSensor`): an object with
        ``count``, ``observe(T, ids, k)`` (``ids=None``: the reference) and ``lost(visible)`` (a clause
    saying what happened to the unseen features). Raises
        :class:`~omniservo.errors.SetupError` when the target is
        not fully visible from the desired pose.
    """
    B = wMc0.shape[0]
    K = settings.iterations
    ids = np.arange(B) if trial_ids is None else np.asarray(trial_ids)
    if sensor is None:
        sensor = _Sensor(camera, points_w, wMcd, settings)
    ref_obs = sensor.observe(wMcd[None], None, 0)
    if not ref_obs.visible.all():
        raise SetupError(f"desired pose: {sensor.names(ref_obs.visible[0])} are not visible from it")
    ref = scheme.reference(ref_obs)

    N = sensor.count
    rec = _Records(B, K)
    reason = np.full(B, "max_iterations", dtype=object)
    messages = [""] * B
    iters = np.zeros(B, dtype=np.int64)
    final = np.array(wMc0, dtype=float, copy=True)  # each trial's pose when it stopped
    # The state of the running trials only, compacted whenever some stop: the hot loop then
    # works on contiguous arrays; ``alive`` maps its rows to trial indices.
    alive = np.arange(B)
    T = final.copy()
    e0 = np.full(B, np.nan)
    order = settings.match_order(N)

    for k in range(K):
        if alive.size == 0:
            break
        if progress is not None:
            progress(k, alive.size)
        obs = sensor.observe(T, ids[alive], k)
        if order is not None:
            obs = obs.take(order)
        step = scheme.step(obs, ref)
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
            rec.write(k, alive, T, step.twist, en, step.error if record_errors else None)
            iters[alive] = k + 1
        else:
            rows = alive[recorded]
            rec.write(
                k,
                rows,
                T[recorded],
                step.twist[recorded],
                en[recorded],
                step.error[recorded] if record_errors else None,
            )
            iters[rows] = k + 1
        running = code == RUNNING
        if running.all():
            T = integrate(T, step.twist, settings.dt)
            continue
        for c in np.unique(code[~running]):
            mask = code == c
            why = REASON[int(c)]
            texts = _messages(why, k, obs.visible, mask, step.why, settings, sensor)
            for b, text in zip(alive[mask], texts, strict=True):
                reason[b] = why
                messages[b] = text
        final[alive[~running]] = T[~running]
        T = integrate(T[running], step.twist[running], settings.dt)
        alive, e0 = alive[running], e0[running]

    final[alive] = T
    for b in alive:
        messages[b] = f"not converged after {K} iterations (stop_error {settings.stop_error:g})"
    cdMc = compose(inverse(wMcd)[None], final)
    poses, twists, err_norm, errors = rec.trial_major(iters)
    return SimResult(
        poses=poses,
        twists=twists,
        error_norm=err_norm,
        errors=errors,
        converged=reason == "converged",
        stop_reason=reason.astype(str),
        iterations=iters,
        final_pose=matrix_to_pose(final),
        final_translation_error_m=np.linalg.norm(cdMc[:, :3, 3], axis=-1),
        final_rotation_error_deg=np.degrees(rotation_angle(cdMc[:, :3, :3])),
        messages=messages,
        dt=settings.dt,
        desired_pose=matrix_to_pose(wMcd),
    )


class _Records:
    """Time-major records ``(capacity, B, …)`` — iteration k of every trial is one block, so the
    loop writes contiguous memory — grown by doubling, so memory follows the iterations
    actually run rather than the limit. The results are trial-major views of them; entries a
    trial did not reach are set to NaN once, at the end."""

    def __init__(self, B: int, K: int) -> None:
        self.B, self.K = B, K
        self.size = 0
        self.arrays: dict[str, Array] = {}

    def _grow(self, k: int, shapes: dict[str, tuple[int, ...]]) -> None:
        new = min(self.K, max(2 * self.size, 64, k + 1))
        for name, tail in shapes.items():
            grown = np.empty((new, self.B) + tail)
            old = self.arrays.get(name)
            if old is not None:
                grown[: self.size] = old[: self.size]
            self.arrays[name] = grown
        self.size = new

    def write(
        self, k: int, rows: NDArray[np.int64], T: Array, twist: Array, en: Array, error: Array | None
    ) -> None:
        if k >= self.size or (error is not None and "errors" not in self.arrays):
            shapes = {"poses": (6,), "twists": (6,), "err": ()}
            if error is not None:
                shapes["errors"] = (error.shape[-1],)
            self._grow(k, shapes)
        a = self.arrays
        a["poses"][k, rows] = matrix_to_pose(T)
        a["twists"][k, rows] = twist
        a["err"][k, rows] = en
        if error is not None:
            a["errors"][k, rows] = error

    def trial_major(self, iters: NDArray[np.int64]) -> tuple[Array, Array, Array, Array | None]:
        """``(B, kmax, …)`` poses, twists, ‖e‖ and error components (or None), NaN past each
        trial's last iteration."""
        kmax = int(iters.max()) if self.B else 0
        unreached = np.arange(kmax)[None, :] >= iters[:, None]
        out = {}
        for name in ("poses", "twists", "err", "errors"):
            a = self.arrays.get(name)
            if a is None:
                if name == "errors":
                    continue
                a = np.empty((0, self.B) + ((6,) if name != "err" else ()))
            a = np.swapaxes(a[:kmax], 0, 1)
            a[unreached[:, : a.shape[1]]] = np.nan
            out[name] = a
        return out["poses"], out["twists"], out["err"], out.get("errors")


def _messages(
    why: str,
    k: int,
    visible: NDArray[np.bool_],
    mask: NDArray[np.bool_],
    scheme_why: str | list[str],
    settings: SimSettings,
    sensor: Any,
) -> list[str]:
    """One message per trial of ``mask``."""
    rows = np.flatnonzero(mask)
    if why == "features_lost":
        return [f"{sensor.lost(visible[r])} at iteration {k}" for r in rows]
    if why == "degenerate":
        reasons = [scheme_why] * len(rows) if isinstance(scheme_why, str) else [scheme_why[r] for r in rows]
        return [f"degenerate geometry at iteration {k}: {text}" for text in reasons]
    if why == "diverged":
        return [
            f"diverged at iteration {k}: the error grew past {settings.diverge_ratio:g}× its initial value "
            "or became non-finite"
        ] * len(rows)
    return [f"converged at iteration {k} (‖e‖ < {settings.stop_error:g})"] * len(rows)
