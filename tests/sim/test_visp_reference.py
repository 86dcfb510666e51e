"""The classical 4-point IBVS follows ViSP's own trajectory to round-off.

``tests/data/visp_ibvs4_dump.txt`` is the output of ``ibvs4 1 150 dump`` (ViSP 3.5.0, see
``shared/bench/visp``): per iteration k, ``cMo`` as (t, θu), the twist and ‖e‖². The world
frame of the scenario is the target's, so ``wMc = cMo⁻¹``.
"""

from pathlib import Path

import numpy as np

from omniservo import load_scenario, simulate
from omniservo.geometry import inverse, matrix_to_pose, pose_to_matrix

DATA = Path(__file__).resolve().parents[1] / "data"


def test_trajectory_matches_visp_dump() -> None:
    dump = np.loadtxt(DATA / "visp_ibvs4_dump.txt")
    assert dump.shape == (150, 14)
    result = simulate(load_scenario(DATA / "visp_ibvs4.toml"))
    assert result.iterations[0] == 150
    assert result.stop_reason[0] == "max_iterations"
    poses = matrix_to_pose(inverse(pose_to_matrix(dump[:, 1:7])))
    np.testing.assert_allclose(result.poses[0], poses, rtol=0, atol=1e-9)
    np.testing.assert_allclose(result.twists[0], dump[:, 7:13], rtol=0, atol=1e-9)
    np.testing.assert_allclose(result.error_norm[0], np.sqrt(dump[:, 13]), rtol=0, atol=1e-9)


def test_builtin_perspective_scenario_is_the_visp_setting() -> None:
    """Same loop as the dump, run to convergence: its first 150 rows are ViSP's."""
    dump = np.loadtxt(DATA / "visp_ibvs4_dump.txt")
    result = simulate("ibvs-perspective")
    assert result.converged[0]
    np.testing.assert_allclose(result.twists[0, :150], dump[:, 7:13], rtol=0, atol=1e-9)
