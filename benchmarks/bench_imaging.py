"""Speed of the imaging layer per frame: rendering, detection, tracking, lifting and a law.

For each camera a short sequence of frames is rendered (the camera moving with a small
constant twist); then, per frame,

- *detect*: full detection (:func:`omniservo.imaging.detect.detect`, no prior) + lifting of
  the detected points + one sphere-point IBVS law ``v = −λ L*⁺ (s − s*)``;
- *track*: :meth:`Tracker.update` (KLT, refinement, outlier test, lifting) + the same law,
  timed over the frames that did not re-detect.

Rendering is timed separately (it is the simulator's cost, not the measurement's). Each mode
runs ``--rounds`` times over the sequence; the report gives the median over rounds of the
per-round median frame time, the best round, and the median over frames of each frame's best
time over the rounds (``*_frame_best``: on a shared machine a frame the scheduler pre-empts is
slow in one round, not in all, so this one measures the code rather than the load).
Everything runs on one thread (``cv2.setNumThreads(1)``; the compiled kernels are serial at
these sizes).

    python benchmarks/bench_imaging.py                       # writes benchmarks/results-imaging.json
    python benchmarks/bench_imaging.py --frames 60 --rounds 5 --json /tmp/imaging.json

Goals (measurement + lift + law; render reported apart): tracking frames at least 500 Hz;
blind re-detection (no prior) on the omnidirectional (parabolic) images at least 100 Hz at
640 × 480 and at least 60 Hz at 800 × 800, with the corner accuracy of the columns
``det err px`` / ``trk err px`` (median distance to the true projections) unchanged.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from omniservo.cameras.unified import UnifiedCamera
from omniservo.control import PseudoInverseLaw
from omniservo.features.points import sphere_points_interaction
from omniservo.geometry import exp_se3, pose_to_matrix
from omniservo.imaging.detect import detect
from omniservo.imaging.render import Renderer
from omniservo.imaging.targets import PlanarTarget, aruco_grid, plane_pose
from omniservo.imaging.track import Tracker

HERE = Path(__file__).resolve().parent
WALL = plane_pose([0.0, -1.0, 0.7], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0])  # benhimane-parabolic's wall


@dataclass(frozen=True)
class Setup:
    name: str
    camera: UnifiedCamera
    target: PlanarTarget
    wMc0: np.ndarray
    twist: np.ndarray  # per frame, camera frame


def setups() -> list[Setup]:
    persp = UnifiedCamera.perspective(800.0, 800.0, 320.0, 240.0, width=640, height=480)
    # A parabolic mirror imaged at 640 x 480: the 100° rim (r = f tan 50°) fits the height.
    par640 = UnifiedCamera.from_mirror(
        "parabolic", 0.05, 2000.0, 320.0, 240.0, width=640, height=480, max_angle_deg=100.0
    )
    par800 = UnifiedCamera.from_mirror(
        "parabolic", 0.05, 3300.0, 400.0, 400.0, width=800, height=800, max_angle_deg=100.0
    )
    tags = aruco_grid(3, 4, 0.04, 0.01)
    wall_tags = aruco_grid(2, 3, 0.3, 0.1, wMo=WALL)
    move = np.array([0.002, -0.001, 0.003, 0.003, -0.002, 0.008])
    return [
        Setup("perspective 640x480", persp, tags, pose_to_matrix([0.0, 0.0, -0.75, 0.0, 0.0, 0.0]), move),
        Setup("parabolic 640x480", par640, wall_tags, np.eye(4), 2.0 * move),
        Setup("parabolic 800x800 (scenario)", par800, wall_tags, np.eye(4), 2.0 * move),
    ]


def sphere_law(
    camera: UnifiedCamera, target: PlanarTarget, wMc: np.ndarray
) -> Callable[[np.ndarray], np.ndarray]:
    """A sphere-point IBVS law with the desired interaction, its desired features taken at
    ``wMc``: ``law(rays (K, 3)) -> twist (6,)`` (NaN rows are left out)."""
    X = target.corners_in(wMc)
    rho = np.linalg.norm(X, axis=-1)
    s_star = X / rho[:, None]
    L_star = sphere_points_interaction(s_star, rho).reshape(-1, 3, 6)
    law = PseudoInverseLaw(interaction="desired")

    def twist(rays: np.ndarray) -> np.ndarray:
        ok = np.isfinite(rays).all(-1)
        e = (rays[ok] - s_star[ok]).reshape(1, -1)
        L = L_star[ok].reshape(1, -1, 6)
        return law.twist(e, None, L)[0][0]

    return twist


def time_render(
    renderer: Renderer, poses: list[np.ndarray], target: PlanarTarget
) -> tuple[list, list[float]]:
    frames, ts = [], []
    for T in poses:
        t0 = time.perf_counter()
        frames.append(renderer.render(T, target, background=90))
        ts.append(time.perf_counter() - t0)
    return frames, ts


def round_detect(setup: Setup, frames, poses, law) -> tuple[list[float], list[float]]:
    """Per-frame times (s) and corner errors (px) of blind detection + lift + law."""
    ts, errs = [], []
    cam, tg = setup.camera, setup.target
    for img, T in zip(frames, poses, strict=True):
        t0 = time.perf_counter()
        det = detect(img, cam, tg)
        rays = np.full((tg.n_points, 3), np.nan)
        rays[det.found] = cam.lift(det.pixels[det.found])
        law(rays)
        ts.append(time.perf_counter() - t0)
        truth = cam.project(tg.corners_in(T))
        errs.extend(np.linalg.norm(det.pixels[det.found] - truth[det.found], axis=-1))
    return ts, errs


def round_track(setup: Setup, frames, poses, law) -> tuple[list[float], list[float], int]:
    """Times (s) of the tracked frames (NaN for the frames that re-detected, so the list is
    indexed by frame), corner errors (px) and the number of re-detections."""
    ts, errs, redetections = [], [], 0
    cam, tg = setup.camera, setup.target
    tracker = Tracker(cam, tg)
    for img, T in zip(frames, poses, strict=True):
        t0 = time.perf_counter()
        m = tracker.update(img)
        law(m.rays)
        dt = time.perf_counter() - t0
        if m.redetected:
            redetections += 1
        ts.append(math.nan if m.redetected else dt)
        truth = cam.project(tg.corners_in(T))
        errs.extend(np.linalg.norm(m.pixels[m.visible] - truth[m.visible], axis=-1))
    return ts, errs, redetections


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=60, help="frames per sequence")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--supersample", type=int, default=2)
    ap.add_argument("--json", type=Path, default=HERE / "results-imaging.json")
    args = ap.parse_args()
    cv2.setNumThreads(1)

    results = []
    header = (
        f"{'camera':30s} {'render ms':>9s} {'detect ms':>9s} {'det Hz':>7s} {'track ms':>8s} {'trk Hz':>7s} "
        f"{'r+det Hz':>8s} {'r+trk Hz':>8s} {'det err px':>10s} {'trk err px':>10s} "
        f"{'det best':>8s} {'trk best':>8s}"
    )
    print(header)
    print("-" * len(header))
    for setup in setups():
        renderer = Renderer(setup.camera, args.supersample)
        poses = [setup.wMc0]
        for _ in range(args.frames - 1):
            poses.append(poses[-1] @ exp_se3(setup.twist))
        law = sphere_law(setup.camera, setup.target, setup.wMc0)
        frames, _ = time_render(renderer, poses[:2], setup.target)  # compile, warm the caches
        round_detect(setup, frames, poses[:2], law)
        round_track(setup, frames, poses[:2], law)
        render_r, detect_r, track_r = [], [], []
        detect_f, track_f = [], []
        det_err: list[float] = []
        trk_err: list[float] = []
        redetections = 0
        for _ in range(args.rounds):
            frames, tr = time_render(renderer, poses, setup.target)
            render_r.append(statistics.median(tr))
            td, ed = round_detect(setup, frames, poses, law)
            detect_r.append(statistics.median(td))
            detect_f.append(td)
            tt, et, redetections = round_track(setup, frames, poses, law)
            track_r.append(statistics.median([t for t in tt if not math.isnan(t)]))
            track_f.append(tt)
            det_err, trk_err = ed, et
        render_ms = 1e3 * statistics.median(render_r)
        detect_ms = 1e3 * statistics.median(detect_r)
        track_ms = 1e3 * statistics.median(track_r)
        row = {
            "camera": setup.name,
            "image": [setup.camera.width, setup.camera.height],
            "points": setup.target.n_points,
            "render_ms": render_ms,
            "render_ms_best": 1e3 * min(render_r),
            "detect_lift_law_ms": detect_ms,
            "detect_lift_law_ms_best": 1e3 * min(detect_r),
            "detect_hz": 1e3 / detect_ms,
            "track_lift_law_ms": track_ms,
            "track_lift_law_ms_best": 1e3 * min(track_r),
            "track_hz": 1e3 / track_ms,
            "detect_lift_law_ms_frame_best": 1e3 * float(np.median(np.min(detect_f, axis=0))),
            "track_lift_law_ms_frame_best": 1e3 * float(np.nanmedian(np.min(track_f, axis=0))),
            "render_detect_hz": 1e3 / (render_ms + detect_ms),
            "render_track_hz": 1e3 / (render_ms + track_ms),
            "detect_error_px_median": float(np.median(det_err)),
            "detect_error_px_max": float(np.max(det_err)),
            "track_error_px_median": float(np.median(trk_err)),
            "track_error_px_max": float(np.max(trk_err)),
            "track_redetections": redetections,
        }
        results.append(row)
        print(
            f"{setup.name:30s} {render_ms:9.2f} {detect_ms:9.2f} {row['detect_hz']:7.1f} {track_ms:8.2f} "
            f"{row['track_hz']:7.1f} {row['render_detect_hz']:8.1f} {row['render_track_hz']:8.1f} "
            f"{row['detect_error_px_median']:10.3f} {row['track_error_px_median']:10.3f} "
            f"{row['detect_lift_law_ms_frame_best']:8.2f} {row['track_lift_law_ms_frame_best']:8.2f}",
            flush=True,
        )
    print(
        "goals (measurement + lift + law; render apart): tracking >= 500 Hz; blind re-detection on the "
        "parabolic images >= 100 Hz at 640x480, >= 60 Hz at 800x800; 'best': median over frames of "
        "each frame's best round (ms)"
    )
    summary = {
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor(),
            "python": platform.python_version(),
        },
        "settings": {
            "frames": args.frames,
            "rounds": args.rounds,
            "supersample": args.supersample,
            "threads": 1,
        },
        "results": results,
    }
    args.json.write_text(json.dumps(summary, indent=2) + "\n")
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
