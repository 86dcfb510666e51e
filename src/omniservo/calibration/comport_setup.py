"""Comport et al. 2011's set-up in simulation: their non-overlapping stereo rig calibrated by robot
motion, then servoed with the calibrated rig, and how the calibration error moves the final pose.

**Set-up.** The rig of the built-in ``comport-nonoverlapping-stereo`` (two pinhole cameras, 600
px focal, 640 × 480, 0.2 m apart on the rig's z axis, looking in opposite directions) is bolted
to a Panda's ``panda_hand_tcp`` frame with its rig frame on the flange frame, so the true
``eMc_k`` are the built-in's ``rMc_k`` and a calibrated rig stands for the built-in's directly.
With the hand pointing down, camera 0 looks down at its checkerboard on the table
(:data:`TABLE_TARGET`), camera 1 up at its own on the ceiling (:data:`CEILING_TARGET`); no
board is seen by both. For each camera the robot makes its planned motions around that
camera's board (:func:`omniservo.calibration.motions.simulate_hand_eye`: views on a cap of the
sphere around the board, tilts and rolls about several axes, joint positions by inverse
kinematics); the board is rendered (:mod:`omniservo.imaging.render`), detected, Gaussian noise
of ``noise_px`` pixels is added to every corner coordinate, and the board's pose is estimated
from the rays. Each camera is then calibrated on its own (:mod:`.rig_by_motion`), as in the
paper (Sec. IV-B), and the rig is servoed with the estimated rig as the law's model while the
true rig forms the images (:mod:`.rig_model`). The arm's body is not modelled as an occluder.

:func:`main` runs the noise sweep and writes the table of ``docs/rig-calibration.md``
(``python -m omniservo.calibration.comport_setup --out FILE``).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from omniservo.atomic import atomic_write_text
from omniservo.calibration.motions import HandEyeDataset, simulate_hand_eye
from omniservo.calibration.rig_by_motion import CameraViews, RigCalibration, calibrate_rig, camera_errors
from omniservo.calibration.rig_model import (
    first_order_bound,
    first_order_pose_error,
    pose_error_sensitivity,
    scenario_rig,
    simulate_with_model,
)
from omniservo.cameras.rig import CameraRig
from omniservo.geometry import pose_to_matrix
from omniservo.imaging.targets import PlanarTarget, checkerboard
from omniservo.robots.models import Arm, load_arm
from omniservo.scenarios.loader import load_scenario
from omniservo.scenarios.schema import Scenario

Array = NDArray[np.float64]

SCENARIO = "comport-nonoverlapping-stereo"
"""The built-in whose rig is calibrated and then servoed."""
TABLE_TARGET = pose_to_matrix([0.5, 0.04, 0.01, np.pi, 0.0, 0.0])
"""``bMo`` of camera 0's board: on the table, printed side up (metres, Panda base frame)."""
CEILING_TARGET = pose_to_matrix([0.5, -0.04, 1.05, 0.0, 0.0, 0.0])
"""``bMo`` of camera 1's board: on a ceiling 1.05 m above the base, printed side down."""
VIEWS = 15
"""Planned motions per camera."""
DISTANCE = 0.42
"""Distance from a camera to its board's centre in the planned views (metres)."""
NOISES = (0.0, 0.25, 0.5, 1.0, 2.0)
"""The corner noise levels of the sweep (pixels, σ per coordinate)."""
SEEDS = 4
"""Seeds per noise level in the sweep."""


def board() -> PlanarTarget:
    """Each camera's board: a checkerboard of 5 × 8 inner corners, 25 mm squares."""
    return checkerboard(5, 8, 0.025)


def rig_views(
    noise_px: float,
    seed: int,
    *,
    n_views: int = VIEWS,
    images: bool = True,
    arm: Arm | None = None,
    scenario: Scenario | None = None,
) -> tuple[list[CameraViews], CameraRig, list[HandEyeDataset]]:
    """Simulate every camera's calibration views (module docstring): the views of each camera
    (for :func:`~omniservo.calibration.rig_by_motion.calibrate_rig`), the true rig (rig frame =
    flange) and the simulated data sets. ``noise_px``: σ of the corner noise (pixels);
    ``images``: render and detect the board (else project its corners exactly); camera ``k``'s
    motions and noise are seeded by ``2 · seed + k``."""
    arm = load_arm("panda") if arm is None else arm
    scenario = load_scenario(SCENARIO) if scenario is None else scenario
    rig = scenario_rig(scenario)
    views, data = [], []
    for k, (camera, bMo) in enumerate(zip(rig.cameras, (TABLE_TARGET, CEILING_TARGET), strict=True)):
        d = simulate_hand_eye(
            camera,
            board(),
            mode="eye_in_hand",
            n_views=n_views,
            distance=DISTANCE,
            X=rig.rMc[k],
            target_pose=bMo,
            noise_px=noise_px,
            images=images,
            seed=2 * seed + k,
            arm=arm,
        )
        ok = d.views.ok
        views.append(
            CameraViews(
                camera,
                d.bMe[ok],
                d.views.cMo[ok],
                d.views.rays[ok],
                d.target.corners_o,
                name="looking down" if k == 0 else "looking up",
            )
        )
        data.append(d)
    return views, rig, data


@dataclass(frozen=True)
class Trial:
    """One calibration and the servo run with its result, for ``noise_px`` and ``seed``.

    Per camera: ``position_error_mm`` and ``rotation_error_deg`` of the estimated ``eMc_k``;
    the servo run with the estimated rig: its ``stop_reason``, the final pose error of the true
    rig (flange) to the desired pose, ``final_translation_mm`` and ``final_rotation_deg``, and
    the first-order prediction of it, ``predicted_translation_mm``, ``predicted_rotation_deg``,
    and the first-order bound from the cameras' errors alone, ``bound_translation_mm``,
    ``bound_rotation_deg`` (:func:`~omniservo.calibration.rig_model.first_order_bound`)."""

    noise_px: float
    seed: int
    position_error_mm: list[float]
    rotation_error_deg: list[float]
    stop_reason: str
    final_translation_mm: float
    final_rotation_deg: float
    predicted_translation_mm: float
    predicted_rotation_deg: float
    bound_translation_mm: float
    bound_rotation_deg: float


def trial(
    noise_px: float,
    seed: int,
    *,
    n_views: int = VIEWS,
    images: bool = True,
    arm: Arm | None = None,
    sensitivity: Array | None = None,
) -> tuple[Trial, RigCalibration]:
    """Calibrate the rig from simulated views (:func:`rig_views`) and servo the built-in with
    the estimated rig: the :class:`Trial` and the calibration. ``sensitivity``: the built-in's
    :func:`~omniservo.calibration.rig_model.pose_error_sensitivity` (computed when not given)."""
    scenario = load_scenario(SCENARIO)
    S = pose_error_sensitivity(scenario) if sensitivity is None else sensitivity
    views, true, _ = rig_views(noise_px, seed, n_views=n_views, images=images, arm=arm, scenario=scenario)
    calibration = calibrate_rig(views)
    pos, rot = camera_errors(calibration.rig, true.rMc)
    result = simulate_with_model(scenario, calibration.rig)
    predicted = first_order_pose_error(scenario, calibration.rig)
    bound_t, bound_r = first_order_bound(S, pos, np.radians(rot))
    row = Trial(
        noise_px=float(noise_px),
        seed=int(seed),
        position_error_mm=[float(x) for x in 1e3 * pos],
        rotation_error_deg=[float(x) for x in rot],
        stop_reason=str(result.stop_reason[0]),
        final_translation_mm=float(1e3 * result.final_translation_error_m[0]),
        final_rotation_deg=float(result.final_rotation_error_deg[0]),
        predicted_translation_mm=float(1e3 * np.linalg.norm(predicted[:3])),
        predicted_rotation_deg=float(np.degrees(np.linalg.norm(predicted[3:]))),
        bound_translation_mm=1e3 * bound_t,
        bound_rotation_deg=float(np.degrees(bound_r)),
    )
    return row, calibration


def sweep(
    noises: Sequence[float] = NOISES,
    seeds: int = SEEDS,
    *,
    n_views: int = VIEWS,
    images: bool = True,
) -> list[Trial]:
    """:func:`trial` for every noise level (pixels) and seeds ``0 … seeds − 1``."""
    arm = load_arm("panda")
    S = pose_error_sensitivity(load_scenario(SCENARIO))
    return [
        trial(s, seed, n_views=n_views, images=images, arm=arm, sensitivity=S)[0]
        for s in noises
        for seed in range(seeds)
    ]


def _cell(values: Sequence[float], scale: float = 1.0, digits: int = 3) -> str:
    v = scale * np.asarray(values, dtype=float)
    spread = float(v.std(ddof=1)) if v.size > 1 else 0.0
    return f"{v.mean():.{digits}g} ± {spread:.{digits - 1}g}" if v.size else "n/a"


def markdown_table(trials: Sequence[Trial], sensitivity: Array | None = None) -> str:
    """The sweep as a Markdown table: per noise level, mean ± standard deviation over the seeds
    of each camera's position (mm) and rotation (deg) error, of the final pose error of the
    servo run with the estimated rig and of its first-order bound, the seed count and the stop
    reasons; then a line on how far the measured final errors are from their first-order
    prediction, and with the built-in's ``sensitivity`` (``S (6, 12)``,
    :func:`~omniservo.calibration.rig_model.pose_error_sensitivity`) the gains of the bound."""
    head = (
        "| corner noise (px) | seeds | camera 0 position (mm) | camera 0 rotation (°) "
        "| camera 1 position (mm) | camera 1 rotation (°) | final translation (mm) "
        "| final rotation (°) | bound, translation (mm) | bound, rotation (°) | stop |\n"
        "|---|---|---|---|---|---|---|---|---|---|---|\n"
    )
    lines = []
    for s in sorted({t.noise_px for t in trials}):
        rows = [t for t in trials if t.noise_px == s]
        stops = sorted({t.stop_reason.replace("_", " ") for t in rows})
        cells = [
            [t.position_error_mm[0] for t in rows],
            [t.rotation_error_deg[0] for t in rows],
            [t.position_error_mm[1] for t in rows],
            [t.rotation_error_deg[1] for t in rows],
            [t.final_translation_mm for t in rows],
            [t.final_rotation_deg for t in rows],
            [t.bound_translation_mm for t in rows],
            [t.bound_rotation_deg for t in rows],
        ]
        lines.append(
            f"| {s:g} | {len(rows)} | " + " | ".join(_cell(c) for c in cells) + f" | {', '.join(stops)} |"
        )
    gaps = [
        abs(t.final_translation_mm - t.predicted_translation_mm) / t.predicted_translation_mm
        for t in trials
        if t.predicted_translation_mm > 1e-3  # above the converged runs' round-off
    ]
    note = ""
    if gaps:
        note = (
            f"\nThe measured final translation is its first-order prediction to {100 * max(gaps):.2g}% "
            f"(largest relative gap over the {len(gaps)} runs whose prediction exceeds 1 µm).\n"
        )
    if sensitivity is not None:
        S = np.asarray(sensitivity, dtype=float)
        gains = []
        for k in range(S.shape[1] // 6):
            blocks = [
                np.linalg.norm(S[r, 6 * k + c : 6 * k + c + 3], 2)
                for r in (slice(0, 3), slice(3, 6))
                for c in (0, 3)
            ]
            gains.append(
                f"camera {k}: {blocks[0]:.2f} mm/mm and {blocks[1]:.2f} mm/mrad → translation, "
                f"{np.degrees(blocks[2]) / 1e3:.3g}°/mm and {blocks[3]:.2f}°/° → rotation"
            )
        note += (
            "\nFirst-order gains of the bound (spectral norms of the blocks of the sensitivity, a "
            "camera's centre error and its rotation error to the final pose error): "
            + "; ".join(gains)
            + ".\n"
        )
    return head + "\n".join(lines) + "\n" + note


BEGIN = "<!-- comport_setup table: begin -->"
END = "<!-- comport_setup table: end -->"
"""The markers between which ``--page`` writes the table into a documentation page."""


def replace_table(page: str, table: str) -> str:
    """``page`` (Markdown text) with the text between :data:`BEGIN` and :data:`END` replaced by
    ``table``; ``ValueError`` when the page lacks the markers."""
    i, j = page.find(BEGIN), page.find(END)
    if i < 0 or j < i:
        raise ValueError(f"the page has no {BEGIN} … {END} block")
    return page[: i + len(BEGIN)] + "\n" + table + page[j:]


def main(argv: Sequence[str] | None = None) -> int:
    """Run the sweep and print (or with ``--out`` write) its Markdown table; ``--page`` writes
    it between the markers of a documentation page; ``--json`` also keeps every trial."""
    parser = argparse.ArgumentParser(
        prog="python -m omniservo.calibration.comport_setup",
        description="Calibrate Comport's non-overlapping stereo rig by Panda motions, then servo with it.",
    )
    parser.add_argument(
        "--noise", type=float, nargs="+", default=list(NOISES), help="corner noise levels (px)"
    )
    parser.add_argument("--seeds", type=int, default=SEEDS, help="seeds per noise level")
    parser.add_argument("--views", type=int, default=VIEWS, help="planned motions per camera")
    parser.add_argument("--projected", action="store_true", help="project the corners instead of rendering")
    parser.add_argument("--out", type=Path, help="write the Markdown table here")
    parser.add_argument("--page", type=Path, help="write the table into this page, between its markers")
    parser.add_argument("--json", type=Path, help="write every trial here (JSON)")
    args = parser.parse_args(argv)
    trials = sweep(args.noise, args.seeds, n_views=args.views, images=not args.projected)
    table = markdown_table(trials, pose_error_sensitivity(load_scenario(SCENARIO)))
    if args.page is not None:
        try:
            atomic_write_text(args.page, replace_table(args.page.read_text(encoding="utf-8"), table))
        except (OSError, ValueError) as exc:
            parser.error(f"--page {args.page}: {exc}")
    if args.out is not None:
        atomic_write_text(args.out, table)
    elif args.page is None:
        sys.stdout.write(table)
    if args.json is not None:
        atomic_write_text(args.json, json.dumps([asdict(t) for t in trials], indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
