"""Finite or refused (issue 16, findings 5 and 8): a trial whose pose becomes non-finite stops
as diverged at its last finite pose, the fold analysis copes with any finite distortion, the
3D path copes with far targets, and implausible twists are reported."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from omniservo.cameras.distortion import fold_radius
from omniservo.runner import simulate
from omniservo.scenarios.build import (
    build_camera,
    build_scheme,
    build_settings,
    desired_matrix,
    initial_matrix,
    target_points,
)
from omniservo.scenarios.loader import load_scenario
from omniservo.sim.simulator import run


def test_a_pose_made_non_finite_reports_diverged_at_the_last_finite_pose() -> None:
    sc = load_scenario("ibvs-sphere-parabolic")
    camera = build_camera(sc.camera)
    settings = replace(build_settings(sc), dt=1e300)  # only reachable through the loop's API
    r = run(camera, build_scheme(sc, camera), target_points(sc.target), desired_matrix(sc),
            initial_matrix(sc)[None], settings)  # fmt: skip
    assert r.stop_reason[0] == "diverged" and "non-finite" in r.messages[0]
    assert np.isfinite(r.final_pose).all()
    np.testing.assert_allclose(r.final_pose[0], r.poses[0, r.iterations[0] - 1])
    n = r.iterations[0]
    for a in (r.poses[0, :n], r.twists[0, :n], r.error_norm[0, :n], r.final_translation_error_m):
        assert np.isfinite(a).all()
    json.dumps(r.final_pose.tolist(), allow_nan=False)


@pytest.mark.parametrize("D", [(0, 0, 0, -1e308), (1e308, -1e308, 1e308, -1e308), (0, -1.7e308, 0, 0)])
def test_fold_analysis_copes_with_extreme_coefficients(D: tuple[float, float, float, float]) -> None:
    radius = fold_radius(D)
    assert radius >= 0 and (math.isinf(radius) or radius < 1e-70)


def test_fold_analysis_unchanged_on_ordinary_lenses() -> None:
    assert fold_radius((-0.2, 0.0, 0.0, 0.0)) == pytest.approx(math.sqrt(1 / 0.6), rel=1e-12)


def test_camera_path_copes_with_far_targets(tmp_path) -> None:  # type: ignore[no-untyped-def]
    import matplotlib

    matplotlib.use("Agg")
    from omniservo.plots import camera_path, save

    r = simulate("ibvs-perspective", record_errors=False)
    far = np.array([[1e6, 0, 0], [0, -1e6, 0], [1e300, 0, -1e308]])
    save(camera_path(far, r), tmp_path / "path.png")


def test_implausible_twists_are_warned_and_plausible_ones_are_not() -> None:
    fast = simulate(load_scenario("ibvs-sphere-parabolic", ["simulation.dt=1e3"]))
    assert "warning: commanded twists up to" in fast.messages[0]
    assert "control.max_linear" in fast.messages[0]
    assert "warning" not in simulate("ibvs-perspective").messages[0]
