"""The Python entry point: simulate a scenario, once or as a batch of initial poses."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from omniservo.errors import ScenarioError, SetupError
from omniservo.geometry import pose_to_matrix
from omniservo.scenarios.build import (
    build_camera,
    build_imaging_sensor,
    build_scheme,
    build_settings,
    desired_matrix,
    initial_matrix,
    target_points,
)
from omniservo.scenarios.loader import load_scenario
from omniservo.scenarios.schema import Scenario
from omniservo.sim.simulator import SimResult, run


def simulate(
    scenario: Scenario | str,
    initial: ArrayLike | None = None,
    *,
    record_errors: bool | None = None,
    trial_ids: ArrayLike | None = None,
    progress: Any = None,
    frame_sink: Any = None,
) -> SimResult:
    """Run a scenario (a :class:`Scenario` or a built-in name / TOML path).

    ``initial`` is an optional ``(B, 6)`` array of initial camera pose vectors
    ``[t (m), θu (rad)]`` in the world frame; it turns the run into a batch of ``B`` trials
    (default: the scenario's ``[initial]`` pose, ``B = 1``). The result always has a leading
    batch axis. ``record_errors`` keeps the error components ``(B, K, M)`` (default: only for
    ``B ≤ 64``, to bound memory on sweeps). ``trial_ids: (B,)`` name the trials' noise
    streams (default ``0…B−1``): pass ``[1234]`` to rerun trial 1234 of a sweep alone.
    ``progress(k, running)`` is called once per iteration. A scenario with ``[imaging]
    enabled = true`` renders and measures every frame (one trial only); ``frame_sink(k, image,
    measurement, desired_pixels)`` then receives the frames (e.g.
    :class:`omniservo.imaging.video.RunVideo`).
    """
    if isinstance(scenario, str):
        scenario = load_scenario(scenario)
    camera = build_camera(scenario.camera)
    scheme = build_scheme(scenario, camera)
    points = target_points(scenario.target)
    wMcd = desired_matrix(scenario)
    if initial is None:
        wMc0 = initial_matrix(scenario)[None]
    else:
        init = np.asarray(initial, dtype=float)
        if init.ndim == 1:
            init = init[None]
        if init.ndim != 2 or init.shape[1] != 6 or not np.isfinite(init).all():
            raise ScenarioError(
                f"initial: expected a finite (B, 6) array of pose vectors, got shape {init.shape}"
            )
        wMc0 = pose_to_matrix(init)
    if record_errors is None:
        record_errors = wMc0.shape[0] <= 64
    try:
        ids = None if trial_ids is None else np.asarray(trial_ids, dtype=np.int64).reshape(-1)
        if ids is not None and ids.shape != (wMc0.shape[0],):
            raise ScenarioError(f"trial_ids: expected {wMc0.shape[0]} ids, got {ids.size}")
        settings = build_settings(scenario)
        sensor = camera
        if scenario.imaging is not None and scenario.imaging.enabled:
            sensor = build_imaging_sensor(scenario, frame_sink)
            if wMc0.shape[0] != 1:
                raise ScenarioError(f"{scenario.name}: a run from images simulates one trial at a time")
        return run(sensor, scheme, points, wMcd, wMc0, settings, record_errors, ids, progress)
    except SetupError as exc:
        raise ScenarioError(f"{scenario.name}: {exc}") from None
