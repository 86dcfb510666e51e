"""Built-in scenarios (and variants over laws, depths, features and noise) give the outcomes
pinned in ``tests/data/pinned_outcomes.json`` — recorded before the core was restructured:
refactoring the sensor, plant and scheme boundaries must not change a result.

What is pinned is what is stable across machines. Round-off differs between CPUs (SIMD widths
and fused multiply–adds in Numba's kernels, NumPy's and OpenBLAS's dispatch, OpenCV's SIMD
paths), so every case pins its stop reasons and iteration counts exactly and its final poses to
a tolerance that depends on how the case reacts to a perturbation:

- a run closed through rendered images (``[imaging]``) measures its pose through a detector's
  sub-pixel corners, and a CPU's round-off in the renderer moves a corner by far less than the
  image's own sensor noise does: the final pose is pinned to three standard deviations of what
  one frame's detector noise does to the pose (:func:`_image_tolerance`, computed in the test
  from the detections of several noise draws and the projection's Jacobian);
- any other run is pinned to ``STABLE`` (1e-12) times the amplification of a perturbation that
  the test measures by starting it again from a start moved by ``PROBE``
  (:func:`_tolerances`): a run that converges contracts a perturbation and keeps 1e-12; a run
  that drifts away (``ibvs-sphere-parabolic|depth`` with a wrong constant depth ends 8 m away,
  losing its features) or creeps along a valley amplifies it: by 4·10⁴ over that single run,
  by up to 10⁸ over a trial of its batch.

``test_pinned_outcomes_hold_off_this_cpu`` runs the cases again in a process whose compiled
code and libraries take other instruction sets, so that the suite is known to pass on a machine
whose round-off is not this one's.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import omniservo
from omniservo.geometry import camera_points, matrix_to_pose, pose_to_matrix
from omniservo.imaging.detect import detect
from omniservo.scenarios.build import build_imaging_sensor, initial_matrix
from omniservo.scenarios.loader import load_scenario
from omniservo.scenarios.schema import Scenario
from tests.helpers import central_difference

CASES = json.loads((Path(__file__).parent / "data" / "pinned_outcomes.json").read_text())

STABLE = 1e-12
"""Final-pose tolerance (m, rad) of a run that contracts perturbations."""

PROBE = 1e-9
"""Size of the start perturbation (m, rad) that measures a run's amplification: well above
round-off (so the measured growth is not itself round-off) and small enough to stay in the
linear regime over the run."""

FRAMES = 8
"""Noise draws of the final frame from which a detector's corner noise is estimated."""


def _image_tolerance(sc: Scenario, pose: np.ndarray) -> np.ndarray:
    """Three standard deviations ``(6,)`` of the pose vector ``[t, θu]`` that one frame's detector
    noise causes at ``pose``: corner noise σ (px, pooled over corners and axes, from
    :data:`FRAMES` noise draws of the frame at ``pose``), propagated through the pseudo-inverse
    of d(pixels)/d(pose) (central differences of the camera's projection of the pattern)."""
    sensor = build_imaging_sensor(sc)
    T = pose_to_matrix(pose)
    pixels = np.array(
        [detect(sensor.image(T, k), sensor.camera, sensor.target).pixels for k in range(FRAMES)]
    )
    assert np.isfinite(pixels).all(), "the pattern must be detected in every frame at the final pose"
    sigma = float(np.sqrt(np.mean(np.var(pixels, axis=0, ddof=1))))

    def project(p: np.ndarray) -> np.ndarray:
        X = camera_points(pose_to_matrix(p)[None], sensor.points_w)[0]
        return sensor.camera.project(X).ravel()

    J = central_difference(project, np.asarray(pose, dtype=float), 1e-7)
    spread = np.sqrt((np.linalg.pinv(J) ** 2).sum(axis=1))
    return np.maximum(3.0 * sigma * spread, STABLE)


def _tolerances(sc: Scenario, starts: np.ndarray, pinned: np.ndarray, ids: np.ndarray | None) -> np.ndarray:
    """Final-pose tolerances ``(B, 1)`` of the trials that start at ``starts (B, 6)`` and were
    pinned at ``pinned (B, 6)``: ``STABLE`` times each trial's amplification of a perturbation
    (at least 1). The batch is run again from ``starts`` moved by :data:`PROBE` on every
    coordinate; a trial's amplification is its final pose's largest change over ``PROBE``."""
    moved = omniservo.simulate(sc, starts + PROBE, trial_ids=ids)
    growth = np.max(np.abs(moved.final_pose - pinned), axis=1, keepdims=True) / PROBE
    return STABLE * np.maximum(growth, 1.0)


@pytest.mark.slow
@pytest.mark.parametrize("key", sorted(CASES))
def test_outcomes_unchanged(key: str) -> None:
    case = CASES[key]
    sc = load_scenario(case["name"], case["overrides"])
    r = omniservo.simulate(sc)
    single = case["single"]
    assert r.stop_reason[0] == single["stop_reason"]
    assert r.iterations[0] == single["iterations"]
    pinned = np.array([single["final_pose"]])
    if sc.imaging is not None and sc.imaging.enabled:
        tolerance: np.ndarray = _image_tolerance(sc, pinned[0])[None]
    else:
        start = matrix_to_pose(initial_matrix(sc).reshape(1, 4, 4))
        tolerance = _tolerances(sc, start, pinned, None)
    np.testing.assert_array_less(np.abs(r.final_pose - pinned), np.broadcast_to(tolerance, pinned.shape))
    if np.all(tolerance == STABLE):  # ‖e‖ is as sensitive as the pose: pinned where the pose is
        last = r.error_norm[0, r.iterations[0] - 1]
        assert last == pytest.approx(single["error_norm_last"], rel=1e-9, abs=1e-14)
    if "batch" not in case:  # the loops through rendered images run one trial
        return
    starts, ids = np.array(case["batch_initial"]), _ids(case)
    rb = omniservo.simulate(sc, starts, trial_ids=ids)
    assert rb.stop_reason.tolist() == case["batch"]["stop_reason"]
    assert rb.iterations.tolist() == case["batch"]["iterations"]
    pinned = np.array(case["batch"]["final_pose"])
    tolerance = _tolerances(sc, starts, pinned, ids)
    np.testing.assert_array_less(np.abs(rb.final_pose - pinned), np.broadcast_to(tolerance, pinned.shape))


def _ids(case: dict) -> np.ndarray:
    """The noise streams the batch was recorded with (built-ins: 100…, variants: 7…)."""
    n = len(case["batch_initial"])
    return np.arange(n) + (100 if not case["overrides"] else 7)


# Another CPU's round-off, on this one: Numba's kernels compiled for a generic x86-64 (no AVX, no
# FMA), NumPy's and OpenCV's dispatch held to older instruction sets, OpenBLAS's kernels those of
# another core. The kernels compile again for that target, in a cache folder of the test's own.
OFF_CPU = {
    "NUMBA_CPU_NAME": "generic",
    "NUMBA_CPU_FEATURES": "",
    "NPY_DISABLE_CPU_FEATURES": "X86_V3",
    "OPENCV_CPU_DISABLE": "AVX,AVX2,FP16",
    "OPENBLAS_CORETYPE": "Prescott",
}


@pytest.mark.slow
def test_pinned_outcomes_hold_off_this_cpu(tmp_path: Path) -> None:
    if os.environ.get("OMNISERVO_OFF_CPU"):
        pytest.skip("already the off-CPU run")
    env = {key: value for key, value in os.environ.items() if not key.startswith("NUMBA_")}
    env.update(OFF_CPU, OMNISERVO_OFF_CPU="1", NUMBA_CACHE_DIR=str(tmp_path / "kernels"))
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "pytest",
            "-q",
            "-p",
            "no:cacheprovider",
            __file__,
            "-k",
            "outcomes_unchanged",
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=3600,
        check=False,
        cwd=Path(__file__).parent.parent,
    )
    assert done.returncode == 0, done.stdout[-4000:] + done.stderr[-2000:]
