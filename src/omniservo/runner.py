"""The Python entry point: simulate a scenario, once or as a batch of initial poses."""

from __future__ import annotations

from pathlib import PurePath
from typing import Any, Literal, overload

import numpy as np
from numpy.typing import ArrayLike, NDArray

from omniservo.cameras.sensor import Sensor
from omniservo.errors import ScenarioError, SetupError
from omniservo.geometry import pose_to_matrix
from omniservo.scenarios import limits
from omniservo.scenarios.build import (
    build_camera,
    build_imaging_sensor,
    build_scheme,
    build_settings,
    declared_points,
    desired_matrix,
    initial_matrix,
    target_points,
)
from omniservo.scenarios.loader import load_scenario
from omniservo.scenarios.schema import InvariantsCfg, Scenario
from omniservo.sim.fused import fused_loop_applies
from omniservo.sim.outcomes import Outcomes
from omniservo.sim.simulator import Record, SimResult, run


@overload
def simulate(
    scenario: Scenario | str,
    initial: ArrayLike | None = ...,
    *,
    record_errors: bool | None = ...,
    trial_ids: ArrayLike | None = ...,
    progress: Any = ...,
    frame_sink: Any = ...,
    record: Literal["full"] = ...,
) -> SimResult: ...


@overload
def simulate(
    scenario: Scenario | str,
    initial: ArrayLike | None = ...,
    *,
    record_errors: bool | None = ...,
    trial_ids: ArrayLike | None = ...,
    progress: Any = ...,
    frame_sink: Any = ...,
    record: Literal["final"],
) -> Outcomes: ...


def simulate(
    scenario: Scenario | str,
    initial: ArrayLike | None = None,
    *,
    record_errors: bool | None = None,
    trial_ids: ArrayLike | None = None,
    progress: Any = None,
    frame_sink: Any = None,
    record: Record = "full",
) -> SimResult | Outcomes:
    """Run a scenario (a :class:`Scenario` or a built-in name / TOML path).

    ``initial`` is an optional ``(B, 6)`` array of initial camera pose vectors
    ``[t (m), θu (rad)]`` in the world frame (with a ``[robot]``: ``(B, n)`` joint
    configurations, and the result is a :class:`~omniservo.robots.run.RobotResult`); it turns
    the run into a batch of ``B`` trials
    (default: the scenario's ``[initial]`` pose, ``B = 1``). The result always has a leading
    batch axis. ``record_errors`` keeps the error components ``(B, K, M)`` (default: only for
    ``B ≤ 64``, to bound memory on sweeps). ``trial_ids: (B,)`` name the trials' noise
    streams (default ``0…B−1``): pass ``[1234]`` to rerun trial 1234 of a sweep alone.
    ``progress(k, running)`` is called once per iteration. A scenario with ``[imaging]
    enabled = true`` renders and measures every frame (one trial only); ``frame_sink(k, image,
    measurement, desired_pixels)`` then receives the frames (e.g.
    :class:`omniservo.imaging.video.RunVideo`). ``record = "final"`` keeps only the
    :class:`~omniservo.sim.outcomes.Outcomes` of each trial (stop, final pose, path
    statistics) in memory O(B) — what a sweep stores; the outcomes equal those of the default
    ``record = "full"`` trial by trial. Such a batch is never refused for memory: beyond what
    one pass admits within the working-memory budget (:func:`max_batch`) it runs in
    consecutive chunks of that size (``progress`` is then called by each chunk in turn, from
    iteration 0), with the same outcomes. A full record of a batch beyond the budget is refused
    before anything is allocated.
    """
    if record not in ("full", "final"):
        raise ScenarioError(f"record: expected 'full' or 'final', got {limits.quote(record)}")
    if isinstance(scenario, (str, PurePath)):
        scenario = load_scenario(scenario)
    if not isinstance(scenario, Scenario):
        raise TypeError(
            "scenario: expected a Scenario (from load_scenario), a built-in name or a TOML path, "
            f"got {type(scenario).__name__}"
        )
    for name, hook in (("progress", progress), ("frame_sink", frame_sink)):
        if hook is not None and not callable(hook):
            raise TypeError(f"{name}: expected a callable or None, got {type(hook).__name__}")
    if scenario.robot is not None:
        from omniservo.robots.models import RobotError
        from omniservo.robots.run import joint_rows, simulate_robot

        if scenario.imaging is not None and scenario.imaging.enabled:
            raise ScenarioError(f"{scenario.name}: [imaging] runs drive a free-flying camera, not a [robot]")
        q0 = scenario.robot.q0_deg if scenario.robot.q0_deg is not None else scenario.robot.q0
        try:  # q0 has one value per joint (checked on loading)
            B = 1 if initial is None else joint_rows(initial, None if q0 is None else len(q0)).shape[0]
        except RobotError as exc:
            raise ScenarioError(f"{scenario.name}: {exc}") from None
        keep = B <= 64 if record_errors is None else record_errors
        ids = None if trial_ids is None else _trial_ids(trial_ids, B)
        result = simulate_robot(scenario, initial, record_errors=keep, trial_ids=ids, progress=progress)
        # the robot plant keeps its joints per trial: its outcome-only run is the full run's outcomes
        return result.outcomes if record == "final" else result
    translation = (scenario.invariants or InvariantsCfg()).translation_feature
    n_points = declared_points(scenario.target)
    init = None if initial is None else _initial_poses(initial)
    B = 1 if init is None else init.shape[0]
    camera, scheme, fusable = _batch_parts(scenario)
    fused = record == "final" and fusable
    most = limits.max_batch(scenario.scheme, n_points, translation, fused)
    if record == "final" and most < B <= limits.MAX_TRIALS:
        assert init is not None  # B > 1
        return _in_chunks(scenario, init, most, trial_ids, progress)
    limits.check_batch(scenario.scheme, n_points, B, translation, fused, fusable)  # before any allocation
    ids = None if trial_ids is None else _trial_ids(trial_ids, B)
    points = target_points(scenario.target)
    wMcd = desired_matrix(scenario)
    wMc0 = initial_matrix(scenario)[None] if init is None else pose_to_matrix(init)
    if init is None:
        _check_start(scenario, camera, points, wMcd, wMc0)
    if record == "final":
        record_errors = False
    elif record_errors is None:
        rows = limits.feature_rows(scenario.scheme, n_points, translation)
        size = B * scenario.simulation.iterations * rows * 8
        record_errors = B <= 64 and size <= limits.RECORD_ERRORS_BUDGET_BYTES
    try:
        settings = build_settings(scenario)
        sensor = camera
        if scenario.imaging is not None and scenario.imaging.enabled:
            sensor = build_imaging_sensor(scenario, frame_sink)
            if wMc0.shape[0] != 1:
                raise ScenarioError(f"{scenario.name}: a run from images simulates one trial at a time")
        return run(sensor, scheme, points, wMcd, wMc0, settings, record_errors, ids, progress, record=record)
    except SetupError as exc:
        raise ScenarioError(f"{scenario.name}: {exc}") from None


def _in_chunks(
    scenario: Scenario, init: NDArray[np.float64], most: int, trial_ids: ArrayLike | None, progress: Any
) -> Outcomes:
    """The outcomes of an outcome-only batch of ``init: (B, 6)`` poses too large for the working
    memory budget in one piece: consecutive chunks of ``most`` trials, each with its own trials'
    noise streams (``trial_ids``, default ``0…B−1``), joined in order — trial by trial what one
    call over the whole batch gives (the trials of a batch are independent)."""
    B = init.shape[0]
    ids = np.arange(B, dtype=np.int64) if trial_ids is None else _trial_ids(trial_ids, B)
    parts = [
        simulate(
            scenario, init[lo : lo + most], trial_ids=ids[lo : lo + most], progress=progress, record="final"
        )
        for lo in range(0, B, most)
    ]
    return Outcomes.concat(parts)


def _batch_parts(scenario: Scenario) -> tuple[Sensor, Any, bool]:
    """The camera and scheme a free-camera run of ``scenario`` uses, and whether its batches run
    in a fused loop when only their outcomes are kept."""
    camera = build_camera(scenario.camera)
    scheme = build_scheme(scenario, camera)
    if scenario.control.smooth_start > 0:
        from omniservo.smoothing import SmoothStart

        scheme = SmoothStart(scheme, scenario.control.smooth_start, scenario.simulation.dt)
    imaging = scenario.imaging is not None and scenario.imaging.enabled
    return camera, scheme, not imaging and fused_loop_applies(camera, scheme)


def max_batch(scenario: Scenario, record: Record = "full") -> int:
    """The most trials of a free-camera ``scenario`` that one call of :func:`simulate` with
    ``record`` admits (the batch limits of :mod:`omniservo.scenarios.limits`)."""
    translation = (scenario.invariants or InvariantsCfg()).translation_feature
    fused = record == "final" and _batch_parts(scenario)[2]
    return limits.max_batch(scenario.scheme, declared_points(scenario.target), translation, fused)


def build_sensor(scenario: Scenario | str | PurePath) -> Sensor:
    """The camera object of a scenario (a :class:`Scenario`, a built-in name or a TOML path):
    a :class:`~omniservo.cameras.unified.UnifiedCamera`, a
    :class:`~omniservo.cameras.rig.CameraRig` or a
    :class:`~omniservo.cameras.generalised.GeneralisedCamera`, as the simulation builds it from
    ``[camera]`` (a mirror's ``f`` and ``p``, ``d`` turned into ``fx``, ``fy`` and ξ)."""
    if isinstance(scenario, (str, PurePath)):
        scenario = load_scenario(str(scenario))
    if not isinstance(scenario, Scenario):
        raise TypeError(
            "scenario: expected a Scenario (from load_scenario), a built-in name or a TOML path, "
            f"got {type(scenario).__name__}"
        )
    return build_camera(scenario.camera)


def _check_start(scenario: Scenario, camera: Sensor, points: Any, wMcd: Any, wMc0: Any) -> None:
    """Refuse a scenario whose own initial pose ``wMc0: (1, 4, 4)`` does not see every feature of
    its desired pose ``wMcd: (4, 4)`` (noise-free), naming the features, as the desired pose's
    check does: such a run could only stop at once as ``features_lost``. A rig's features are
    its (point, camera) pairs. Checked before the loop; a desired pose that does not see the
    target is left to the loop's own check (its message comes first)."""
    try:
        features = camera.features(wMcd, points)
    except SetupError:
        return  # the desired pose's own problem: the loop reports it
    if not camera.observe(wMcd[None], points, features).visible.all():
        return
    seen = camera.observe(wMc0, points, features).visible[0]
    if not seen.all():
        raise ScenarioError(
            f"{scenario.name}: initial pose: {features.names(seen)} are not visible from it "
            "(move [initial] so that the camera sees the target)"
        )


def _initial_poses(initial: ArrayLike) -> NDArray[np.float64]:
    """``initial`` as a ``(B, 6)`` array of pose vectors within the stated ranges."""
    try:
        init = np.asarray(initial, dtype=float)
    except (TypeError, ValueError):
        raise ScenarioError(
            f"initial: expected a (B, 6) array of pose vectors [t (m), θu (rad)], got {limits.quote(initial)}"
        ) from None
    if init.ndim == 1:
        init = init[None]
    if init.ndim != 2 or init.shape[1] != 6 or init.shape[0] == 0 or not np.isfinite(init).all():
        raise ScenarioError(
            f"initial: expected a finite (B, 6) array of pose vectors, got shape {init.shape}"
        )
    if not (np.abs(init[:, :3]) <= limits.MAX_COORDINATE_M).all():
        raise ScenarioError(
            f"initial: translations must lie within ±{limits.MAX_COORDINATE_M:g} m (the stated range)"
        )
    if not (np.abs(init[:, 3:]) <= limits.MAX_ROTATION).all():
        raise ScenarioError(f"initial: θu components must lie within ±{limits.MAX_ROTATION:g} rad")
    return init


def _trial_ids(trial_ids: ArrayLike, B: int) -> NDArray[np.int64]:
    """``trial_ids`` as ``B`` integers; non-integral or out-of-range values are refused."""
    try:
        raw = np.asarray(trial_ids).reshape(-1)
    except (TypeError, ValueError):
        raise ScenarioError(f"trial_ids: expected {B} integers, got {limits.quote(trial_ids)}") from None
    if raw.dtype.kind == "b" or raw.dtype.kind not in "iuf":
        raise ScenarioError(f"trial_ids: expected {B} integers, got {limits.quote(trial_ids)}")
    if raw.dtype.kind == "f" and not (np.isfinite(raw).all() and (raw == np.round(raw)).all()):
        raise ScenarioError(f"trial_ids: expected integers, got {limits.quote(raw.tolist())}")
    if raw.size and (raw.min() < 0 or raw.max() >= 2.0**63):
        raise ScenarioError("trial_ids: expected non-negative integers (noise stream numbers)")
    if raw.shape != (B,):
        raise ScenarioError(f"trial_ids: expected {B} ids, got {raw.size}")
    return raw.astype(np.int64)
