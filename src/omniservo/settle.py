"""Judging a run that ran to its last iteration: did it settle at its noise floor?

The loop stops a trial as ``converged`` when ‖e‖ falls below ``stop_error``. A run with
measurement noise never gets there when ``stop_error`` lies below what the noise alone makes of
‖e‖ at the goal, and a run with ``stop_error = 0`` never stops by design (the Tahri et al. 2013
comparisons run a fixed number of iterations). Such a run is judged *settled* from the
statistics the loop keeps of its final window (:class:`~omniservo.sim.outcomes.Outcomes`:
``window_error_mean``, the mean ‖e‖ over the last ``window`` iterations):

- with noise (pixel noise, noise on the Plücker lines, swapped matches, or measurements from
  rendered images), it is settled when ``window_error_mean ≤ SETTLE_FACTOR × floor``, where
  ``floor`` is the mean ‖e‖ of :data:`FLOOR_DRAWS` noisy measurements taken *at the desired
  pose* (:func:`noise_floor`): the level the noise alone gives ‖e‖ when the pose is exact;
- without noise and with ``stop_error = 0``, it is settled when ``window_error_mean ≤
  RESIDUAL_RATIO × initial_error_norm``: ‖e‖ fell by nine orders of magnitude.

A noise-free run with ``stop_error > 0`` keeps the loop's own verdict, and a trial stopped for
another reason (``features_lost``, ``degenerate``, ``diverged``) is never settled. The loop's
stop decisions are not changed: only the verdict (``converged or settled``, the command line's
exit code and ``result.json``) is. The floor is a property of the scheme, the sensor and the
noise at the goal; a noisy run stuck far from the goal has ‖e‖ well above it (its pose error
adds to the noise), but a local minimum whose ‖e‖ happens to be within twice the floor cannot
be told from the goal by ‖e‖ alone.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from omniservo.cameras.sensor import Sensor
from omniservo.scenarios.build import (
    build_camera,
    build_imaging_sensor,
    build_scheme,
    build_settings,
    desired_matrix,
    target_points,
)
from omniservo.scenarios.schema import Scenario
from omniservo.schemes import Scheme
from omniservo.sim.outcomes import Outcomes
from omniservo.sim.simulator import SimSettings

Array = NDArray[np.float64]
__all__ = ["FLOOR_DRAWS", "RESIDUAL_RATIO", "SETTLE_FACTOR", "Verdict", "judge", "noise_floor"]

SETTLE_FACTOR = 2.0
"""A noisy run is settled when its final-window mean ‖e‖ is at most this times the noise floor."""

RESIDUAL_RATIO = 1e-9
"""A noise-free run with ``stop_error = 0`` is settled when its final-window mean ‖e‖ is at most
this times its initial ‖e‖."""

FLOOR_DRAWS = 32
"""Noisy measurements at the desired pose averaged into the noise floor (8 for rendered images)."""

IMAGE_FLOOR_DRAWS = 8


@dataclass(frozen=True)
class Verdict:
    """The verdict on ``B`` trials (arrays ``(B,)``): ``converged`` (the loop stopped them below
    ``stop_error``), ``settled`` (ran to the end and meet the settle criterion), ``ok`` (either
    one), with the criterion's inputs: ``floor`` (mean ‖e‖ from noise alone at the goal; 0 for
    a noise-free run), ``window`` and ``window_error_mean`` (the final-window mean ‖e‖), and
    ``criterion``, a sentence saying which rule applied (empty when none did)."""

    converged: NDArray[np.bool_]
    settled: NDArray[np.bool_]
    floor: float
    window: int
    window_error_mean: Array
    criterion: str

    @property
    def ok(self) -> NDArray[np.bool_]:
        """Converged or settled, per trial."""
        return self.converged | self.settled

    def outcome(self, b: int = 0) -> str:
        """``"converged"``, ``"settled"`` or ``"not converged"`` for trial ``b``."""
        return "converged" if self.converged[b] else "settled" if self.settled[b] else "not converged"

    def note(self, b: int = 0) -> str:
        """A clause for trial ``b``'s message when it settled (empty otherwise)."""
        if not self.settled[b]:
            return ""
        return f"settled: {self.criterion} (mean ‖e‖ {self.window_error_mean[b]:.3g})"


def is_noisy(scenario: Scenario) -> bool:
    """Whether the scenario's measurements are noisy: pixel or line noise, swapped matches, or
    measurements taken in rendered images."""
    s = scenario.simulation
    imaging = scenario.imaging is not None and scenario.imaging.enabled
    return imaging or s.noise_px > 0 or s.noise_direction > 0 or s.noise_moment > 0 or bool(s.swapped_matches)


def noise_floor(
    sensor: Sensor,
    scheme: Scheme,
    points_w: Array,
    wMsd: Array,
    settings: SimSettings,
    draws: int = FLOOR_DRAWS,
    first_frame: int = 0,
) -> float:
    """The mean ‖e‖ that measurement noise alone gives at the desired pose ``wMsd: (4, 4)``:
    ``draws`` noisy observations of ``points_w: (N, 3)`` (world, metres) from ``wMsd``, with the
    run's noise model and swapped matches, each compared with the noise-free reference (the
    scheme's task error; its units). The draws use noise streams no trial uses (trial ids from
    2⁴⁰). A rendered-image sensor measures one frame per draw (frames ``first_frame …``, whose
    sensor noise differs); its reference is its own reference image. Draws the scheme finds
    degenerate are left out; NaN when all are."""
    features = sensor.features(wMsd, points_w)
    ref = scheme.reference(sensor.observe(wMsd[None], points_w, features))
    order = settings.match_order(features.count)
    norms = []
    for i in range(draws):
        ids = np.array([2**40 + i], dtype=np.int64)
        obs = sensor.observe(wMsd[None], points_w, features, settings.noise, ids, first_frame + i)
        if order is not None:
            obs = obs.take(order)
        step = scheme.step(obs, ref)
        if not bool(np.asarray(step.degenerate).any()) and obs.visible.all():
            norms.append(float(np.linalg.norm(step.error[0])))
    return float(np.mean(norms)) if norms else float("nan")


def judge(scenario: Scenario, outcomes: Outcomes) -> Verdict:
    """The verdict on the trials of a run of ``scenario`` (see the module docstring)."""
    s = scenario.simulation
    converged = np.asarray(outcomes.converged, dtype=bool)
    ran_out = np.asarray(outcomes.stop_reason) == "max_iterations"
    mean = np.asarray(outcomes.window_error_mean, dtype=float)
    noisy = is_noisy(scenario)
    window = int(outcomes.window)
    if noisy and ran_out.any():
        floor = _floor(scenario, int(outcomes.iterations.max()))
        settled = ran_out & np.isfinite(mean) & (mean <= SETTLE_FACTOR * floor)
        criterion = (
            f"over the last {window} iterations ‖e‖ stays within {SETTLE_FACTOR:g}× its noise floor "
            f"({floor:.3g}, the mean ‖e‖ of noisy measurements at the desired pose)"
        )
    elif not noisy and s.stop_error == 0 and ran_out.any():
        floor = 0.0
        e0 = np.asarray(outcomes.initial_error_norm, dtype=float)
        settled = ran_out & np.isfinite(mean) & (mean <= RESIDUAL_RATIO * e0)
        criterion = f"over the last {window} iterations ‖e‖ is below {RESIDUAL_RATIO:g}× its initial value"
    else:
        floor = 0.0
        settled = np.zeros_like(converged)
        criterion = ""
    return Verdict(converged, settled, floor, window, mean, criterion)


def _floor(scenario: Scenario, frames_run: int) -> float:
    """:func:`noise_floor` of a scenario's own sensor, scheme and noise."""
    camera = build_camera(scenario.camera)
    scheme = build_scheme(scenario, camera)
    settings = build_settings(scenario)
    points, wMcd = target_points(scenario.target), desired_matrix(scenario)
    if scenario.imaging is not None and scenario.imaging.enabled:
        sensor = build_imaging_sensor(scenario)
        # frames after the run's own: their sensor noise is not any frame the run measured
        return noise_floor(sensor, scheme, points, wMcd, settings, IMAGE_FLOOR_DRAWS, frames_run + 1)
    return noise_floor(camera, scheme, points, wMcd, settings)
