"""The rough edges of the figures (issue 26): what a figure says of its run, text that does not
overlap, curves that do not hide each other, comparisons across schemes."""

import json
from pathlib import Path

import numpy as np
import pytest
from matplotlib.figure import Figure
from typer.testing import CliRunner

from omniservo.cli import app

runner = CliRunner()


def _titles(monkeypatch: pytest.MonkeyPatch) -> dict[str, list[str]]:
    """The axes titles of every figure saved from now on, by file name."""
    import omniservo.plots as plots

    seen: dict[str, list[str]] = {}
    original = plots.save

    def save(fig: Figure, path: Path) -> Path:
        seen[Path(path).name] = [ax.get_title() for ax in fig.axes]
        return original(fig, path)

    monkeypatch.setattr(plots, "save", save)
    return seen


# ------------------------------------------------------------ 12. error.png names the outcome


def test_a_settled_run_says_settled(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    titles = _titles(monkeypatch)
    out = tmp_path / "settled"
    # noise-free with stop_error = 0: the loop runs to its last iteration, ‖e‖ falls far below 1e-9 × ‖e₀‖
    r = runner.invoke(
        app,
        ["run", "ibvs-perspective", "--out", str(out), "--set", "simulation.stop_error=0"]
        + ["--set", "simulation.iterations=1500"],
    )
    assert r.exit_code == 0, r.output
    result = json.loads((out / "result.json").read_text())
    assert result["outcome"] == "settled" and result["stop_reason"] == "max_iterations"
    title = titles["error.png"][0]
    assert "settled" in title and "max_iterations" not in title and "1500 iterations" in title


def test_the_error_title_names_the_stop_of_a_run_that_did_not_converge() -> None:
    from omniservo.plots import outcome_title

    result = _synthetic(stop="features_lost", n=12)
    assert outcome_title(result, outcome="not converged") == "not converged: features_lost, 12 iterations"
    assert outcome_title(result, outcome="converged") == "converged, 12 iterations"
    assert outcome_title(result) == "features_lost, 12 iterations"  # no verdict: the loop's stop


def _synthetic(stop: str = "converged", n: int = 20, start: tuple[float, ...] = (0.3, -0.2, 0.1)) -> object:
    """A one-trial record of ``n`` rows going straight from ``start`` (translation, m; the
    rotation 20° about z) to the identity, the desired pose, and stopping there."""
    from omniservo.sim.outcomes import Outcomes
    from omniservo.sim.simulator import SimResult

    s = np.linspace(1.0, 0.0, n)[:, None]
    poses = np.concatenate([s * np.array(start), s * np.array([0.0, 0.0, np.radians(20.0)])], 1)[None]
    one = np.ones(1)
    outcomes = Outcomes(
        converged=np.array([stop == "converged"]),
        stop_reason=np.array([stop]),
        iterations=np.array([n]),
        final_pose=poses[:, -1],
        final_translation_error_m=0 * one,
        final_rotation_error_deg=0 * one,
        messages=[stop],
        dt=1.0,
        desired_pose=np.zeros(6),
        window=10,
        initial_error_norm=one,
        final_error_norm=1e-6 * one,
        max_error_ratio=one,
        window_error_mean=1e-6 * one,
        window_error_max=1e-6 * one,
        min_range_m=one,
        path_length_m=np.linalg.norm(start) * one,
        path_rotation_deg=20.0 * one,
        lost_iteration=-one.astype(np.int64),
        peak_linear_speed=one,
        peak_angular_speed=one,
    )
    twists = np.zeros((1, n, 6))
    error_norm = np.geomspace(1.0, 1e-6, n)[None]
    return SimResult(poses, twists, error_norm, None, outcomes)


# --------------------------------------------------------- 5. path3d: labels that do not overlap


def _text_boxes(fig: Figure) -> dict[str, object]:
    """The drawn boxes (display pixels) of the texts of a figure's first axes, by text."""
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()  # type: ignore[attr-defined]
    return {t.get_text(): t.get_window_extent(renderer) for t in fig.axes[0].texts}


# matplotlib's default view of 3D axes looks along -(cos 30° cos -60°, cos 30° sin -60°, sin 30°)
ALONG_THE_VIEW = tuple(0.3 * np.array([np.cos(np.pi / 6) * 0.5, -np.cos(np.pi / 6) * np.sqrt(0.75), 0.5]))


@pytest.mark.parametrize(
    ("start", "labels"),
    [((0.3, -0.2, 0.1), 2), ((0.0, 0.0, 0.0), 1), (ALONG_THE_VIEW, 2)],
    ids=["translated", "pure rotation", "start drawn over the goal"],
)
def test_path3d_frame_labels_do_not_overlap(start: tuple[float, ...], labels: int) -> None:
    from omniservo.plots import camera_path

    points = np.array([[0.1, 0.1, 1.0], [-0.1, 0.1, 1.0], [-0.1, -0.1, 1.0], [0.1, -0.1, 1.0]])
    fig = camera_path(points, _synthetic(start=start))  # converged: final = desired
    boxes = _text_boxes(fig)
    names = [name for text in boxes for name in text.split(", ")]
    assert sorted(names) == ["desired", "final", "start"]
    for i, (a, box) in enumerate(boxes.items()):
        for b, other in list(boxes.items())[i + 1 :]:
            assert not box.overlaps(other), (a, b)  # type: ignore[attr-defined]
    assert len(boxes) == labels  # one label for the frames at one place


def test_path3d_says_which_colour_is_which_axis() -> None:
    from matplotlib.colors import to_rgb

    from omniservo.plots import camera_path

    fig = camera_path(np.array([[0.0, 0.0, 1.0]]), _synthetic())
    ax = fig.axes[0]
    assert "x r" not in ax.get_title()
    legend = {
        t.get_text(): h
        for t, h in zip(ax.get_legend().get_texts(), ax.get_legend().legend_handles, strict=True)
    }
    for axis, colour in zip("xyz", ("r", "g", "b"), strict=True):
        assert to_rgb(legend[f"frame {axis} axis"].get_color()) == to_rgb(colour)  # type: ignore[union-attr]

