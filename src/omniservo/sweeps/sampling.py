"""Initial poses of a sweep, drawn relative to the desired pose from a counter-based stream.

Draw ``a`` of trial ``i`` is a pure function of ``(seed, i, a)``: trial ``i`` starts from the
same pose however the sweep is chunked or distributed. A draw is a displacement ``dM`` of the
desired sensor frame, ``wMc₀ = wMc* · dM``: its translation has a distance ``d`` (m, uniform
in ``translation_m``) along a direction uniform on the sphere, its rotation an angle ``θ``
(uniform in ``rotation_deg``) about an axis uniform on the sphere; a grid fixes ``(d, θ)`` per
cell instead. ``require_visible`` redraws (``a = 1, 2, …``) the trials from which some target
feature is not visible, and counts the rejected draws.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from omniservo.errors import ScenarioError
from omniservo.geometry import exp_so3, matrix_to_pose
from omniservo.noise import _mix
from omniservo.scenarios.build import build_camera, desired_matrix, target_points
from omniservo.scenarios.schema import Scenario
from omniservo.scenarios.sweep_schema import SweepCfg

Array = NDArray[np.float64]
Visibility = Callable[[Array], NDArray[np.bool_]]
"""``visible(wMs: (B, 4, 4)) → (B,)``: whether every target feature is seen from each pose."""

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_SALT = np.uint64(0x5BD1E9955BD1E995)  # keeps the pose stream apart from the noise stream
UNIFORMS_PER_DRAW = 6  # distance, direction (2), angle, axis (2)


@dataclass(frozen=True)
class InitialPoses:
    """The initial poses of ``B`` trials: ``poses (B, 6)`` pose vectors ``[t (m), θu (rad)]``
    in the world frame, their ``translation_m (B,)`` distance and ``rotation_deg (B,)`` angle
    from the desired pose, ``rejected (B,)`` the draws refused before each one, and for a
    ``[robot]`` the ``joints (B, n)`` (rad) whose forward kinematics the poses are
    (:mod:`omniservo.sweeps.joint_sampling`; None for a free camera)."""

    poses: Array
    translation_m: Array
    rotation_deg: Array
    rejected: NDArray[np.int64]
    joints: Array | None = None


def uniforms(seed: int, trials: NDArray[np.int64], draw: NDArray[np.int64], count: int) -> Array:
    """Uniforms in (0, 1), ``(B, count)``, for trials ``trials: (B,)`` at draws ``draw: (B,)``
    (SplitMix64 finaliser on a counter, as :mod:`omniservo.noise`, with its own salt)."""
    with np.errstate(over="ignore"):
        key = _mix(np.asarray(np.uint64(seed) * _GOLDEN + _SALT))
        key = _mix(key + np.asarray(trials, dtype=np.uint64) * _GOLDEN)
        key = _mix(key ^ ((np.asarray(draw, dtype=np.uint64) + np.uint64(1)) * _M1))
        ctr = (np.arange(count, dtype=np.uint64) + np.uint64(1)) * _GOLDEN
        bits = _mix(key[:, None] + ctr[None, :])
    return ((bits >> np.uint64(11)).astype(np.float64) + 0.5) * (1.0 / 9007199254740992.0)


def _sphere(u: Array, v: Array) -> Array:
    """Unit vectors ``(B, 3)`` uniform on the sphere from two uniforms ``(B,)`` each
    (Archimedes: ``z`` uniform in [−1, 1], azimuth uniform)."""
    z = 2.0 * u - 1.0
    r = np.sqrt(np.maximum(1.0 - z * z, 0.0))
    phi = 2.0 * np.pi * v
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=-1)


def cell_values(cfg: SweepCfg, trials: NDArray[np.int64]) -> tuple[Array, Array] | None:
    """The grid's distance (m) and angle (deg) of each trial ``(B,)`` (None without a grid):
    trial ``i`` is in cell ``i // per_cell``, cells in translation-major order."""
    if cfg.grid is None:
        return None
    g = cfg.grid
    cell = trials // g.per_cell
    d = np.asarray(g.translation_m, dtype=float)[cell // len(g.rotation_deg)]
    a = np.asarray(g.rotation_deg, dtype=float)[cell % len(g.rotation_deg)]
    return d, a


def displacements(
    cfg: SweepCfg, trials: NDArray[np.int64], draw: NDArray[np.int64]
) -> tuple[Array, Array, Array]:
    """Draw ``draw`` of trials ``trials``: the displacements ``dM (B, 4, 4)`` of the desired
    frame, their distances (m) and angles (deg), ``(B,)`` each."""
    u = uniforms(cfg.seed, trials, draw, UNIFORMS_PER_DRAW)
    fixed = cell_values(cfg, trials)
    if fixed is not None:
        d, a = fixed
    else:
        t_lo, t_hi = cfg.translation_m or (0.0, 0.0)
        r_lo, r_hi = cfg.rotation_deg or (0.0, 0.0)
        d = t_lo + (t_hi - t_lo) * u[:, 0]
        a = r_lo + (r_hi - r_lo) * u[:, 3]
    dM = np.zeros((len(trials), 4, 4))
    dM[:, :3, :3] = exp_so3(_sphere(u[:, 4], u[:, 5]) * np.radians(a)[:, None])
    dM[:, :3, 3] = _sphere(u[:, 1], u[:, 2]) * d[:, None]
    dM[:, 3, 3] = 1.0
    return dM, d, a


def sample(
    cfg: SweepCfg, wMsd: Array, trials: NDArray[np.int64], visible: Visibility | None = None
) -> InitialPoses:
    """The initial poses of trials ``trials: (B,)`` around the desired pose ``wMsd: (4, 4)``.

    With ``visible`` (``require_visible``), a trial whose pose fails it is drawn again, at most
    ``cfg.max_draws`` times; raises :class:`ScenarioError` naming the first trial that found
    no acceptable pose.
    """
    trials = np.asarray(trials, dtype=np.int64)
    B = len(trials)
    draw = np.zeros(B, dtype=np.int64)
    wMs = np.empty((B, 4, 4))
    dist = np.empty(B)
    angle = np.empty(B)
    todo = np.arange(B)
    while True:
        dM, d, a = displacements(cfg, trials[todo], draw[todo])
        wMs[todo] = wMsd @ dM
        dist[todo], angle[todo] = d, a
        if visible is None or not todo.size:
            break
        todo = todo[~visible(wMs[todo])]
        if not todo.size:
            break
        draw[todo] += 1
        if (draw[todo] >= cfg.max_draws).any():
            first = int(trials[todo[draw[todo] >= cfg.max_draws][0]])
            raise ScenarioError(
                f"sweep.require_visible: trial {first} found no pose with every feature visible in "
                f"{cfg.max_draws} draws (sweep.max_draws); narrow sweep.translation_m or rotation_deg"
            )
    return InitialPoses(matrix_to_pose(wMs), dist, angle, draw)


def visibility(scenario: Scenario) -> Visibility:
    """The ``require_visible`` test of a scenario: every feature seen at the desired pose is
    also visible (in front of its camera, within its field of view) from the pose."""
    sensor = build_camera(scenario.camera)
    points = target_points(scenario.target)
    features = sensor.features(desired_matrix(scenario), points)

    def visible(wMs: Array) -> NDArray[np.bool_]:
        return np.asarray(sensor.observe(wMs, points, features).visible.all(axis=1))

    return visible


def initial_poses(scenario: Scenario, trials: NDArray[np.int64]) -> InitialPoses:
    """The initial poses of trials ``trials: (B,)`` of the scenario's ``[sweep]`` table."""
    cfg = scenario.sweep
    if cfg is None:
        raise ScenarioError(f"{scenario.name}: sweep: the scenario has no [sweep] table")
    if scenario.robot is not None:
        raise ScenarioError(
            f"{scenario.name}: sweep: a [robot] sweep starts from joint configurations "
            "(omniservo.sweeps.joint_sampling.starts)"
        )
    check = visibility(scenario) if cfg.require_visible else None
    return sample(cfg, desired_matrix(scenario), trials, check)
