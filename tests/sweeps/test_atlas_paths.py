"""The atlas's task-space ratios: hand-worked rows, and real runs where the triangle
inequality bounds them (a path is never shorter than the straight line home)."""

from __future__ import annotations

import numpy as np

import omniservo
from omniservo.geometry import exp_so3, matrix_to_pose, pose_to_matrix
from omniservo.sim.outcomes import Outcomes
from omniservo.sweeps.atlas_paths import MIN_ROTATION_DEG, MIN_TRANSLATION_M, path_quality_figure, path_ratios
from omniservo.sweeps.summary import Results


def _res(t: np.ndarray, r: np.ndarray, length: np.ndarray | None, turn: np.ndarray | None) -> Results:
    n = len(t)
    return Results(
        ["a"],
        np.array(["a"] * n),
        t,
        r,
        np.ones(n, dtype=bool),
        np.array(["converged"] * n),
        np.full(n, 10, dtype=np.int64),
        np.zeros(n, dtype=np.int64),
        path_length_m=length,
        path_rotation_deg=turn,
    )


def test_the_ratios_of_hand_worked_rows() -> None:
    t = np.array([0.1, 0.2, 0.5 * MIN_TRANSLATION_M, 0.3])
    r = np.array([10.0, 0.5 * MIN_ROTATION_DEG, 40.0, 90.0])
    length, turn = path_ratios(
        _res(t, r, np.array([0.3, 0.2, 0.1, 0.45]), np.array([10.0, 5.0, 60.0, 180.0]))
    )
    np.testing.assert_allclose(length, [3.0, 1.0, np.nan, 1.5])
    np.testing.assert_allclose(turn, [1.0, np.nan, 1.5, 2.0])
    # a sweep folder written without the path columns: no ratios, and the figure still draws
    length, turn = path_ratios(_res(t, r, None, None))
    assert np.isnan(length).all() and np.isnan(turn).all()
    path_quality_figure(_res(t, r, None, None), ["a"])


def test_the_edge_margin_panel_shows_the_converged_trials() -> None:
    """The third panel: the converged trials' closest approach, its median dot at their median
    (the failed trial's 0.5 px and the NaN of an unbounded image left out); a sweep without the
    column says so instead."""
    t = np.full(5, 0.2)
    r = np.full(5, 30.0)
    res = _res(t, r, np.full(5, 0.3), np.full(5, 40.0))
    converged = np.array([True, True, True, False, True])
    margin = np.array([12.0, 40.0, 25.0, 0.5, np.nan])
    res = Results(
        res.labels, res.variant, t, r, converged, np.where(converged, "converged", "features_lost"),
        res.iterations, res.rejected, path_length_m=res.path_length_m,
        path_rotation_deg=res.path_rotation_deg, min_edge_margin_px=margin,
    )  # fmt: skip
    panel = path_quality_figure(res, ["a"]).axes[2]
    dots = [line for line in panel.lines if line.get_marker() == "o"]
    assert len(dots) == 1 and float(dots[0].get_ydata()[0]) == 25.0
    assert any("n = 3" in text.get_text() for text in panel.texts)
    empty = path_quality_figure(_res(t, r, None, None), ["a"]).axes[2]
    assert any("no edge margins" in text.get_text() for text in empty.texts)


def test_real_paths_are_never_shorter_than_the_straight_line() -> None:
    """IBVS on the sphere from random starts: every converged trial's ratios are at least 1
    (path length ≥ the distance between its ends, rotation travelled ≥ the geodesic angle), up
    to the small final error, and a start 1 cm away by a pure translation comes home almost
    straight."""
    sc = omniservo.load_scenario("ibvs-sphere-parabolic")
    wMcd = pose_to_matrix(np.asarray(omniservo.simulate(sc, record="final").desired_pose))
    rng = np.random.default_rng(5)
    B = 24
    dM = np.tile(np.eye(4), (B, 1, 1))
    dM[:, :3, :3] = exp_so3(rng.normal(0, 0.4, (B, 3)))
    dM[:, :3, 3] = rng.normal(0, 0.1, (B, 3))
    dM[0, :3, :3] = np.eye(3)
    dM[0, :3, 3] = [0.01, 0.0, 0.0]
    initial = matrix_to_pose(wMcd[None] @ dM)
    o = omniservo.simulate(sc, initial, record="final")
    assert isinstance(o, Outcomes) and o.converged.all()
    cols = o.columns()
    t = np.linalg.norm(dM[:, :3, 3], axis=-1)
    r = np.degrees(np.linalg.norm(matrix_to_pose(dM)[:, 3:], axis=-1))
    r[0] = 0.0
    res = _res(t, r, cols["path_length_m"].astype(float), cols["path_rotation_deg"].astype(float))
    length, turn = path_ratios(res)
    # path ≥ |start − end| ≥ |start − goal| − |end − goal| (the converged end is not exactly home)
    assert np.all(length >= 1.0 - o.final_translation_error_m / t - 1e-12), length
    assert np.all(turn[1:] >= 1.0 - o.final_rotation_error_deg[1:] / r[1:] - 1e-12), turn
    assert np.median(length) > 1.0  # the test can tell a ratio from its inverse
    assert np.isnan(turn[0])  # no rotation: no ratio
    assert length[0] < 1.05, length[0]
