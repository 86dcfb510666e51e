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
        min_edge_margin_px=7.5 * one,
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


# ------------------------------------- 6. compare: pose errors, visible curves, format, labels


def _run(label: str, scheme: str, **kw: object) -> object:
    from omniservo.compare import Run

    return Run(label, "synthetic", scheme, _synthetic(**kw))  # type: ignore[arg-type]


def test_compare_figure_has_pose_error_panels_across_schemes() -> None:
    from omniservo.compare import figure

    fig = figure([_run("points", "ibvs-points"), _run("moments", "invariants", start=(0.0, 0.4, 0.0))])
    by_label = {ax.get_ylabel(): ax for ax in fig.axes}
    assert {"translation error (m)", "rotation error (deg)", "‖v‖ (m/s)", "‖ω‖ (rad/s)"} <= set(by_label)
    # two schemes: ‖e‖ drawn relative to its start, and said so
    assert "‖e‖ / ‖e₀‖" in by_label
    first = by_label["‖e‖ / ‖e₀‖"].get_lines()[0].get_ydata()
    np.testing.assert_allclose(first, np.geomspace(1.0, 1e-6, 20))
    # the synthetic paths go straight to the goal: the pose errors fall linearly from the start's
    s = np.linspace(1.0, 0.0, 20)
    t0, t1 = by_label["translation error (m)"].get_lines()
    np.testing.assert_allclose(t0.get_ydata(), s * np.linalg.norm([0.3, -0.2, 0.1]), atol=1e-12)
    np.testing.assert_allclose(t1.get_ydata(), s * 0.4, atol=1e-12)
    np.testing.assert_allclose(
        by_label["rotation error (deg)"].get_lines()[0].get_ydata(), s * 20.0, atol=1e-9
    )
    same = figure([_run("a", "ibvs-points"), _run("b", "ibvs-points")])
    assert "‖e‖" in {ax.get_ylabel() for ax in same.axes}  # one scheme: ‖e‖ as it is


def test_coinciding_compare_curves_stay_visible() -> None:
    from matplotlib.colors import to_rgb

    from omniservo.compare import figure

    fig = figure([_run("a", "ibvs-points"), _run("b", "ibvs-points")])  # the same curves twice
    fig.canvas.draw()
    rgb = np.asarray(fig.canvas.buffer_rgba())[..., :3].astype(float) / 255  # type: ignore[attr-defined]
    for colour in ("C0", "C1"):
        near = np.abs(rgb - np.array(to_rgb(colour))).max(axis=-1) < 0.05
        assert near.sum() > 500, colour  # drawn pixels of that run's colour, in every panel


def test_compare_path_ratio() -> None:
    from omniservo.compare import COLUMNS, metrics

    row = metrics(_run("a", "ibvs-points"))  # type: ignore[arg-type]
    assert {"path_length_m", "path_ratio"} <= set(COLUMNS)
    assert row["path_length_m"] == pytest.approx(np.linalg.norm([0.3, -0.2, 0.1]))
    assert row["path_ratio"] == pytest.approx(1.0)  # a straight path
    rotation = metrics(_run("r", "ibvs-points", start=(0.0, 0.0, 0.0)))  # type: ignore[arg-type]
    assert np.isnan(rotation["path_ratio"])  # type: ignore[arg-type]
    assert row["min_edge_margin_px"] == 7.5  # the outcome's
    assert "min_edge_margin_px" in COLUMNS


def test_compare_format_and_labels(tmp_path: Path) -> None:
    out = tmp_path / "cmp"
    base = ["compare", "ibvs-perspective", "--set", "simulation.iterations=20"]
    variants = ["--variant", "control.gain=0.5", "--variant", "control.gain=1.0"]
    r = runner.invoke(
        app, [*base, *variants, "--format", "svg", "--label", "slow", "--label", "fast"] + ["--out", str(out)]
    )
    assert r.exit_code == 0, r.output
    assert (out / "compare.svg").read_bytes().startswith(b"<?xml") and not (out / "compare.png").exists()
    rows = (out / "compare.csv").read_text().splitlines()
    assert "path_ratio" in rows[0] and [row.split(",")[0] for row in rows[1:]] == ["slow", "fast"]
    assert "path m" in r.stdout and "path ratio" in r.stdout and "compare.svg" in r.stdout
    r = runner.invoke(app, [*base, *variants, "--label", "one", "--out", str(tmp_path / "bad")])
    assert r.exit_code == 2 and len(r.stderr.strip().splitlines()) == 1
    assert "--label: expected 2 labels" in r.stderr
    r = runner.invoke(app, [*base, "--format", "jpeg", "--out", str(tmp_path / "bad")])
    assert r.exit_code == 2 and "--format: expected one of png, pdf, svg" in r.stderr


def test_atlas_format_and_labels(tmp_path: Path) -> None:
    from omniservo.errors import OmniservoError
    from omniservo.output_names import ATLAS_FIGURES
    from omniservo.sweeps.atlas import write_atlas
    from tests.sweeps.test_atlas import _results

    _, paths = write_atlas(tmp_path, _results(), {}, "pdf", ["Alpha", "Beta"])
    assert sorted(p.name for p in paths) == sorted(
        [*(f"{name}.pdf" for name in ATLAS_FIGURES), "summary.csv", "atlas.html"]
    )
    assert all(p.read_bytes().startswith(b"%PDF") for p in paths if p.suffix == ".pdf")
    assert not list(tmp_path.glob("*.png"))
    assert "<td class=name>Alpha</td>" in (tmp_path / "atlas.html").read_text(encoding="utf-8")
    from omniservo.sweeps.atlas import variant_names
    from omniservo.sweeps.atlas_shares import share_curves_figure

    res = variant_names(_results(), ["Alpha", "Beta"])
    names = [res.name(label) for label in res.labels]
    fig = share_curves_figure(res, res.rotation_deg, np.array([0.0, 10.0, 20.0, 30.0]), "deg", names)
    assert [ax.get_title() for ax in fig.axes] == ["Alpha", "Beta"]
    with pytest.raises(OmniservoError, match="--label: expected 2 labels"):
        write_atlas(tmp_path, _results(), {}, "png", ["Alpha"])
    with pytest.raises(OmniservoError, match="--label: the name 'A' is given to two variants"):
        write_atlas(tmp_path, _results(), {}, "png", ["A", "A"])


def test_atlas_command_format_and_labels(tmp_path: Path) -> None:
    sweep = tmp_path / "sweep"
    args = ["sweep", "ibvs-perspective", "--out", str(sweep), "--workers", "0", "--quiet"]
    args += ["--variant", "", "--variant", "control.gain=1.5", "--set", "simulation.iterations=50"]
    args += ["--set", "sweep.grid={translation_m=[0.05], rotation_deg=[5], per_cell=2}"]
    r = runner.invoke(app, args)
    assert r.exit_code == 0, r.output
    atlas = tmp_path / "atlas"
    r = runner.invoke(
        app,
        ["atlas", str(sweep), "--out", str(atlas), "--format", "svg"]
        + ["--label", "slow", "--label", "fast"],
    )
    assert r.exit_code == 0, r.output
    from omniservo.output_names import ATLAS_FIGURES

    assert sorted(p.name for p in atlas.iterdir()) == sorted(
        [*(f"{name}.svg" for name in ATLAS_FIGURES), "summary.csv", "atlas.html"]
    )
    r = runner.invoke(app, ["atlas", str(sweep), "--out", str(tmp_path / "bad"), "--label", "one"])
    assert r.exit_code == 2 and "--label: expected 2 labels" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
