"""The figures of a run (DESIGN §6). Plotting reads results; it never runs inside the loop."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import hsv_to_rgb
from matplotlib.figure import Figure
from matplotlib.transforms import Bbox
from numpy.typing import NDArray

from omniservo.atomic import atomic_write
from omniservo.cameras.sensor import Sensor
from omniservo.cameras.unified import UnifiedCamera
from omniservo.geometry import camera_points, compose, inverse, matrix_to_pose, pose_to_matrix
from omniservo.output_names import FIGURE_FORMATS
from omniservo.sim.simulator import SimResult

Array = NDArray[np.float64]


def point_colours(n: int) -> list[tuple[float, float, float, float]]:
    """``n`` distinguishable colours for ``n`` points: matplotlib's ``tab10`` up to 10 points,
    ``tab20`` up to 20, then ``n`` hues spaced evenly, neighbours differing in saturation and
    brightness too (no two points share a colour)."""
    if n <= 10:
        return [plt.get_cmap("tab10")(i) for i in range(n)]
    if n <= 20:
        return [plt.get_cmap("tab20")(i) for i in range(n)]
    hsv = np.stack(
        [np.arange(n) / n, np.where(np.arange(n) % 2, 0.6, 0.95), np.where(np.arange(n) % 3, 0.85, 0.6)], 1
    )
    return [(float(r), float(g), float(b), 1.0) for r, g, b in hsv_to_rgb(hsv)]


def _draw_border(ax: plt.Axes, camera: UnifiedCamera, label: str | None) -> None:
    """The camera's valid-region boundary (mirror rim, fisheye circle), labelled only when
    some of it lies inside the image (else it is outside the axes and not drawn)."""
    border = camera.border()
    if border is None:
        return
    if camera.width and camera.height:
        inside = (
            (border[:, 0] >= 0)
            & (border[:, 0] <= camera.width)
            & (border[:, 1] >= 0)
            & (border[:, 1] <= camera.height)
        )
        if not inside.any():
            return
    ax.plot(border[:, 0], border[:, 1], color="0.55", lw=1, ls="--", label=label)


def image_trajectories(camera: UnifiedCamera, points_w: Array, result: SimResult, b: int = 0) -> Figure:
    """Trajectories of the target points in the image, with the desired points and the
    boundary of the camera's valid region (mirror rim, fisheye circle) where it has one."""
    n = int(result.iterations[b])
    poses = np.concatenate([result.poses[b, :n], result.final_pose[b : b + 1]])
    uv = camera.project(camera_points(pose_to_matrix(poses), points_w))  # (K+1, N, 2)
    uv_d = camera.project(camera_points(pose_to_matrix(result.desired_pose)[None], points_w))[0]
    fig, ax = plt.subplots(figsize=(6.4, 5.2), constrained_layout=True)
    if camera.width and camera.height:
        ax.add_patch(plt.Rectangle((0, 0), camera.width, camera.height, fill=False, color="0.4", lw=1))
    _draw_border(ax, camera, "valid region")
    for i, colour in enumerate(point_colours(uv.shape[1])):
        line = ax.plot(uv[:, i, 0], uv[:, i, 1], lw=1.2, color=colour)[0]
        ax.plot(uv[0, i, 0], uv[0, i, 1], "o", color=line.get_color(), ms=5)
        ax.plot(uv_d[i, 0], uv_d[i, 1], "x", color=line.get_color(), ms=9, mew=2)
    ax.plot([], [], "ko", ms=5, label="initial")
    ax.plot([], [], "kx", ms=9, mew=2, label="desired")
    ax.set_xlabel("u (px)")
    ax.set_ylabel("v (px)")
    if camera.width and camera.height:
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlim(-0.02 * camera.width, 1.02 * camera.width)
        ax.set_ylim(1.02 * camera.height, -0.02 * camera.height)
    else:
        ax.set_aspect("equal", adjustable="datalim")
        ax.invert_yaxis()
    ax.legend(loc="best", fontsize=8)
    ax.set_title("Points in the image")
    return fig


def outcome_title(result: SimResult, b: int = 0, outcome: str | None = None) -> str:
    """What a run's error figure says of its end: ``outcome`` (``"converged"``, ``"settled"``,
    ``"not converged"``: the run's verdict, :class:`~omniservo.settle.Verdict`) and the
    iterations run, with the stop reason when the run did not converge. Without ``outcome``,
    the loop's stop reason."""
    n = int(result.iterations[b])
    stop = str(result.stop_reason[b])
    if outcome is None or outcome == stop:
        return f"{stop}, {n} iterations"
    if outcome == "not converged":
        return f"not converged: {stop}, {n} iterations"
    return f"{outcome}, {n} iterations"


def error_curves(result: SimResult, b: int = 0, outcome: str | None = None) -> Figure:
    """‖e‖ on a log scale, and the error components when they were recorded. A noisy ‖e‖ (one
    that is not monotone) is drawn light, with its running median over
    :func:`median_window` rows on top: a run at a noise floor shows its level and trend
    rather than a band. The title gives ``outcome`` (see :func:`outcome_title`)."""
    n = int(result.iterations[b])
    t = result.time[:n]
    has_e = result.errors is not None
    fig, axes = plt.subplots(
        2 if has_e else 1,
        1,
        figsize=(6.4, 6.0 if has_e else 3.4),
        sharex=True,
        constrained_layout=True,
        squeeze=False,
    )
    ax = axes[0, 0]
    en = result.error_norm[b, :n]
    w = median_window(n)
    if n > 2 and w > 1 and not (np.all(np.diff(en) <= 0) or np.all(np.diff(en) >= 0)):
        ax.semilogy(t, en, color="0.7", lw=0.8, label="‖e‖")
        ax.semilogy(t, running_median(en, w), color="k", lw=1.4, label=f"running median ({w} iterations)")
        ax.legend(loc="best", fontsize=8)
    else:
        ax.semilogy(t, en, color="k")
    ax.set_ylabel("‖e‖")
    ax.grid(True, which="both", alpha=0.3)
    ax.set_title(f"Task error ({outcome_title(result, b, outcome)})")
    if has_e:
        assert result.errors is not None
        ax2 = axes[1, 0]
        ax2.plot(t, result.errors[b, :n], lw=1)
        ax2.set_ylabel("error components")
        ax2.grid(True, alpha=0.3)
    axes[-1, 0].set_xlabel("time (s)")
    return fig


def median_window(n: int) -> int:
    """The window of the running median of a run of ``n`` rows: an odd number near ``n / 50``
    (at least 1, at most 51)."""
    return int(min(51, max(1, (n // 50) | 1)))


def running_median(x: Array, w: int) -> Array:
    """The centred running median of ``x: (n,)`` over ``w`` (odd) samples; near the ends the
    window shrinks symmetrically (to the end sample itself). A monotone ``x`` is returned
    unchanged."""
    x = np.asarray(x, dtype=float)
    h = w // 2
    half = np.minimum(h, np.minimum(np.arange(x.size), x.size - 1 - np.arange(x.size)))
    return np.array([np.median(x[i - j : i + j + 1]) for i, j in enumerate(half.tolist())])


def _six_curves(t: Array, y: Array, names: tuple[str, str], ylabels: tuple[str, str], title: str) -> Figure:
    """Two stacked panels of three curves: ``y[:, :3]`` and ``y[:, 3:]`` over ``t``."""
    fig, axes = plt.subplots(2, 1, figsize=(6.4, 5.4), sharex=True, constrained_layout=True)
    for panel, (ax, prefix, ylabel) in enumerate(zip(axes, names, ylabels, strict=True)):
        for i, axis in enumerate("xyz"):
            ax.plot(t, y[:, 3 * panel + i], label=f"{prefix}{axis}")
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=8, ncol=3)
    axes[1].set_xlabel("time (s)")
    axes[0].set_title(title)
    return fig


def twist_curves(result: SimResult, b: int = 0) -> Figure:
    """The commanded twist: translational (m/s) and rotational (rad/s) velocities."""
    n = int(result.iterations[b])
    return _six_curves(
        result.time[:n],
        result.twists[b, :n],
        ("v", "ω"),
        ("v (m/s)", "ω (rad/s)"),
        "Camera twist (camera frame)",
    )


def pose_errors(result: SimResult, b: int = 0) -> Figure:
    """Translation (m) and rotation (deg, θu) of the current camera in the desired frame,
    ``c*Mc``, over time — the curves of Benhimane–Malis Figs. 3c–d and 4c–d."""
    n = int(result.iterations[b])
    cdMc = compose(inverse(pose_to_matrix(result.desired_pose))[None], pose_to_matrix(result.poses[b, :n]))
    err = matrix_to_pose(cdMc)
    err[:, 3:] = np.degrees(err[:, 3:])
    return _six_curves(
        result.time[:n],
        err,
        ("t", "θu"),
        ("translation error (m)", "rotation error θu (deg)"),
        "Pose of the camera in the desired frame",
    )


def _draw_frame(ax: plt.Axes, M: Array, size: float, alpha: float = 1.0) -> None:
    o = M[:3, 3]
    for i, color in enumerate(("r", "g", "b")):
        tip = o + size * M[:3, i]
        ax.plot(*np.stack([o, tip], 1), color=color, alpha=alpha, lw=1.5)


_DRAWABLE_M = 1e12  # matplotlib's 3D axes overflow on margins of limits near the float range


def camera_path(
    points_w: Array,
    result: SimResult,
    b: int = 0,
    mounts: Array | None = None,
    sticks: list[Array] | None = None,
) -> Figure:
    """The camera's (or rig's) 3D path in the world frame, with its frames at start, desired
    and end; with ``mounts (K, 4, 4)`` (a rig's camera poses in the rig frame) the cameras are
    drawn as their own frames, linked to the rig's origin; ``sticks``: a robot's stick figures
    ``(P, 3)`` (world frame, m) at the start and the end, drawn as polylines."""
    rig = mounts is not None and len(mounts) > 0
    n = int(result.iterations[b])
    poses = np.concatenate([result.poses[b, :n], result.final_pose[b : b + 1]])
    fig = plt.figure(figsize=(6.4, 5.6), constrained_layout=True)
    ax = fig.add_subplot(projection="3d")
    what = "rig origin" if rig else "camera centre"
    ax.plot(poses[:, 0], poses[:, 1], poses[:, 2], color="k", lw=2.0 if rig else 1.2, label=what)
    # points beyond what the axes can scale (|coordinate| > _DRAWABLE_M) are left out
    drawn = points_w[(np.abs(points_w) <= _DRAWABLE_M).all(axis=1)]
    ax.scatter(*drawn.T, color="tab:orange", s=18 if len(points_w) < 200 else 2, label="target points")
    # a cube around everything drawn, computed in halves so that no coordinate overflows
    for i, stick in enumerate(sticks or []):
        ax.plot(*stick.T, "-o", color="tab:purple", alpha=0.35 if i == 0 else 0.9, lw=2.0, ms=3,
                label="robot (start, end)" if i == 1 else None)  # fmt: skip
        drawn = np.concatenate([drawn, stick])
    allp = np.concatenate([poses[:, :3], drawn])
    allp = allp[(np.abs(allp) <= _DRAWABLE_M).all(axis=1)]
    if allp.size == 0:
        allp = np.zeros((1, 3))
    hi, lo = 0.5 * allp.max(0), 0.5 * allp.min(0)
    mid, half = hi + lo, max(float((hi - lo).max()), 5e-4)
    size = 0.24 * half
    if rig:
        assert mounts is not None
        for k, wMc in enumerate(np.moveaxis(compose(pose_to_matrix(poses)[:, None], mounts[None]), 1, 0)):
            ax.plot(
                *wMc[:, :3, 3].T, color="tab:purple", lw=0.8, alpha=0.7, label="cameras" if k == 0 else None
            )
    frames = (
        (pose_to_matrix(poses[0]), 1.0, 1.0, "start"),
        (pose_to_matrix(result.desired_pose), 1.0, 0.4, "desired"),
        (pose_to_matrix(poses[-1]), 0.6, 1.0, "final"),
    )
    for M, scale, alpha, _name in frames:
        _draw_frame(ax, M, size * scale, alpha)
        if mounts is not None:
            for wMc in compose(M[None], mounts):
                ax.plot(*np.stack([M[:3, 3], wMc[:3, 3]], 1), color="0.5", lw=0.8, alpha=alpha)
                _draw_frame(ax, wMc, 0.5 * size * scale, alpha)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_xlim(mid[0] - half, mid[0] + half)
    ax.set_ylim(mid[1] - half, mid[1] + half)
    ax.set_zlim(mid[2] - half, mid[2] + half)
    for axis, colour in zip("xyz", ("r", "g", "b"), strict=True):
        ax.plot([], [], color=colour, lw=1.5, label=f"frame {axis} axis")
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title(f"{'Rig' if rig else 'Camera'} path (world frame): start, desired and final frames")
    _label_frames(fig, ax, [(M[:3, 3], name) for M, _s, _a, name in frames])
    return fig


_LABEL_GAP_PT = 2.0  # between two stacked labels, and from a label to its frame's origin
_SAME_PLACE = 0.01
"""Frames closer than this fraction of the 3D axes' side are at one place (one label)."""


def _label_frames(fig: Figure, ax: Any, anchors: list[tuple[Array, str]]) -> None:
    """Name the frames at their origins ``anchors: [(p (3,) world, m), name]`` without any two
    names overlapping: frames at one place (within :data:`_SAME_PLACE` of the axes' side: a
    converged run's final and desired frames) get one label, ``"desired, final"``; a label
    that would overlap another (frames apart, drawn near each other) is moved down below it.
    Placed in the axes' 2D coordinates, from the projection of the laid-out figure. ``ax``:
    the figure's 3D axes."""
    from mpl_toolkits.mplot3d import proj3d  # type: ignore[import-untyped]

    fig.canvas.draw()  # the layout and the 3D projection the file will have
    renderer = fig.canvas.get_renderer()  # type: ignore[attr-defined]
    gap = _LABEL_GAP_PT * fig.dpi / 72.0
    side = float(np.diff(ax.get_xlim3d())[0])
    spots: list[tuple[Array, list[str]]] = []
    for p, name in anchors:
        near = next((spot for spot in spots if np.linalg.norm(spot[0] - p) < _SAME_PLACE * side), None)
        if near is None:
            spots.append((np.asarray(p, dtype=float), [name]))
        else:
            near[1].append(name)
    to_axes = ax.transAxes.inverted()
    placed: list[Bbox] = []
    for p, names in spots:
        x, y, _ = proj3d.proj_transform(p[0], p[1], p[2], ax.get_proj())
        at = np.asarray(ax.transData.transform((float(x), float(y))), dtype=float) + gap
        label = ", ".join(names)
        text = ax.text2D(*to_axes.transform(at), label, fontsize=8, color="0.2", transform=ax.transAxes)
        box = text.get_window_extent(renderer)
        while any(box.overlaps(other) for other in placed):
            at = at - (0.0, box.height + gap)
            text.set_position(to_axes.transform(at))
            box = text.get_window_extent(renderer)
        placed.append(box)


def rig_images(rig: Sensor, points_w: Array, result: SimResult, b: int = 0) -> Figure:
    """Each camera's image of a sensor with several (a rig): its features' trajectories,
    initial (o) and desired (x) positions, as in Comport et al. Fig. 6."""
    n = int(result.iterations[b])
    poses = pose_to_matrix(np.concatenate([result.poses[b, :n], result.final_pose[b : b + 1]]))
    wMrd = pose_to_matrix(result.desired_pose)
    feats = rig.features(wMrd, points_w)
    K = len(rig.cameras)
    fig, axes = plt.subplots(1, K, figsize=(4.2 * K, 4.0), constrained_layout=True, squeeze=False)
    for k, (cam, ax) in enumerate(zip(rig.cameras, axes[0], strict=True)):
        idx = feats.point_index[feats.camera_index == k]
        P = points_w[idx]
        uv = cam.project(camera_points(compose(poses, rig.rMc[k]), P))
        uv_d = cam.project(camera_points(compose(wMrd, rig.rMc[k])[None], P))[0]
        if cam.width and cam.height:
            ax.add_patch(plt.Rectangle((0, 0), cam.width, cam.height, fill=False, color="0.4", lw=1))
            ax.set_xlim(-0.02 * cam.width, 1.02 * cam.width)
            ax.set_ylim(1.02 * cam.height, -0.02 * cam.height)
        else:
            ax.invert_yaxis()
        _draw_border(ax, cam, None)
        for i, colour in enumerate(point_colours(len(idx))):
            line = ax.plot(uv[:, i, 0], uv[:, i, 1], lw=1.2, color=colour)[0]
            ax.plot(uv[0, i, 0], uv[0, i, 1], "o", color=line.get_color(), ms=5)
            ax.plot(uv_d[i, 0], uv_d[i, 1], "x", color=line.get_color(), ms=9, mew=2)
        ax.set_aspect("equal", adjustable="box")
        ax.set_title(f"camera {k} (ξ = {cam.xi:g}): o initial, x desired", fontsize=9)
        ax.set_xlabel("u (px)")
    axes[0, 0].set_ylabel("v (px)")
    return fig


def ray_error_curves(result: SimResult, b: int = 0, outcome: str | None = None) -> Figure:
    """‖e‖ of the Plücker task per ray family — directions q̂, moments q′ — and stacked
    (Comport et al. Fig. 4, 7b). Needs the recorded error ``(q̂…, q′…)`` of both families.
    The title gives ``outcome`` (see :func:`outcome_title`)."""
    assert result.errors is not None
    n = int(result.iterations[b])
    t = result.time[:n]
    e = result.errors[b, :n]
    half = e.shape[1] // 2
    fig, ax = plt.subplots(figsize=(6.4, 3.8), constrained_layout=True)
    # the stacked norm, wide and light underneath: the q̂ curve that often runs along it stays visible
    ax.semilogy(
        t,
        result.error_norm[b, :n],
        color="tab:blue",
        lw=3.5,
        alpha=0.35,
        zorder=1,
        label="L = (q̂, q′) stacked",
    )
    ax.semilogy(
        t, np.linalg.norm(e[:, :half], axis=1), color="tab:red", lw=1.2, zorder=3, label="q̂ (directions)"
    )
    ax.semilogy(
        t,
        np.linalg.norm(e[:, half:], axis=1),
        color="goldenrod",
        lw=1.2,
        ls="--",
        zorder=2,
        label="q′ (moments)",
    )
    ax.set_xlabel("time (s)")
    ax.set_ylabel("‖e‖")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title(f"Plücker task error ({outcome_title(result, b, outcome)})")
    return fig


def save(fig: Figure, path: Path) -> Path:
    """Save a figure atomically in the format of ``path``'s suffix (``.png`` at 110 dpi,
    ``.pdf``, ``.svg``: vector output for papers) and close it."""
    fmt = Path(path).suffix.lstrip(".").lower() or "png"
    atomic_write(path, lambda fh: fig.savefig(fh, format=fmt, dpi=110))
    plt.close(fig)
    return path


def write_figures(
    out: Path,
    sensor: Sensor,
    points_w: Array,
    result: SimResult,
    ray_families: bool = False,
    fmt: str = "png",
    outcome: str | None = None,
) -> list[Path]:
    """All figures of a single run, as files of format ``fmt`` (``png``, ``pdf`` or ``svg``)
    in ``out``. ``ray_families``: the error is a Plücker task with both families (directions
    then moments), plotted per family too. ``outcome``: the run's verdict (``"converged"``,
    ``"settled"``, ``"not converged"``), named in the error figures' titles.

    A central camera gets one image panel; a sensor whose features are rays of sub-cameras (a
    rig) one panel per camera and its cameras drawn in the 3D path; a sensor without images
    (a ray camera) no image."""
    if fmt not in FIGURE_FORMATS:
        raise ValueError(f"fmt: expected one of {', '.join(FIGURE_FORMATS)}, got {fmt!r}")
    out = Path(out)
    rays = sensor.features(pose_to_matrix(result.desired_pose), points_w).kind == "rays"
    cameras = sensor.cameras
    written = []
    if rays and cameras:
        written.append(save(rig_images(sensor, points_w, result), out / f"image.{fmt}"))
    elif len(cameras) == 1:
        written.append(save(image_trajectories(cameras[0], points_w, result), out / f"image.{fmt}"))
    written.append(save(error_curves(result, outcome=outcome), out / f"error.{fmt}"))
    if ray_families and result.errors is not None:
        written.append(save(ray_error_curves(result, outcome=outcome), out / f"ray_error.{fmt}"))
    written += [
        save(twist_curves(result), out / f"twist.{fmt}"),
        save(pose_errors(result), out / f"pose_error.{fmt}"),
    ]
    sticks = None
    from omniservo.robots.run import RobotResult

    if isinstance(result, RobotResult) and result.joints is not None:  # its joints, its stick figure
        from omniservo.robots.outputs import joints_figure, stick_figures

        sticks = stick_figures(result)
        written.append(save(joints_figure(result), out / f"joints.{fmt}"))
    mounts = sensor.rMc if rays else None
    written.append(save(camera_path(points_w, result, mounts=mounts, sticks=sticks), out / f"path3d.{fmt}"))
    return written
