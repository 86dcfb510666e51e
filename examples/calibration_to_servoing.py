"""From calibration to servoing: calibrate a camera from checkerboard views, write its
``[camera]`` table, and servo with the calibrated camera.

The views here are the corners of a board seen by a "true" omnidirectional camera (ξ = 0.9,
with distortion) plus 0.2 px of noise, standing in for the corners
``omniservo.imaging.calibrate.calibrate`` finds in real images. Usage: ``python3
examples/calibration_to_servoing.py [OUT_DIR]``; writes ``camera.toml`` and ``scenario.toml``.
"""

from __future__ import annotations

import sys
import tomllib
from pathlib import Path

import numpy as np

import omniservo
from omniservo.geometry import exp_so3
from omniservo.imaging.calibrate import board_points, calibrate_from_corners
from omniservo.imaging.camera_file import write_camera_toml
from omniservo.scenarios.loader import to_toml, validate

TRUE = omniservo.UnifiedCamera(280.0, 281.0, 320.0, 240.0, xi=0.9, k1=-0.1, k2=0.02, width=640, height=480)
ROWS, COLS, SQUARE = 6, 9, 0.04


def views(n: int, seed: int = 0) -> list[np.ndarray]:
    """Corner pixels ``(ROWS·COLS, 2)`` of ``n`` board poses that the true camera sees whole."""
    rng = np.random.default_rng(seed)
    obj = board_points(ROWS, COLS, SQUARE)
    obj = obj - obj.mean(0)
    out: list[np.ndarray] = []
    while len(out) < n:
        R = exp_so3(rng.uniform(-0.5, 0.5, 3))
        t = np.array([*rng.uniform(-0.15, 0.15, 2), rng.uniform(0.25, 0.45)])
        uv, seen = TRUE.project_visible(obj @ R.T + t)
        if seen.all():
            out.append(uv + rng.normal(0.0, 0.2, uv.shape))
    return out


def main(out: Path, small: bool = False) -> omniservo.SimResult:
    corners = views(8 if small else 20)
    calib = calibrate_from_corners(corners, ROWS, COLS, SQUARE, (640, 480))
    out.mkdir(parents=True, exist_ok=True)
    write_camera_toml(
        out / "camera.toml", calib.camera, ["calibrated by examples/calibration_to_servoing.py"]
    )
    xi, rms = calib.camera.xi, calib.rms
    print(f"calibrated: xi {xi:.3f} (true {TRUE.xi}), RMS {rms:.3f} px over {calib.n_views} views")
    camera = tomllib.loads((out / "camera.toml").read_text(encoding="utf-8"))["camera"]
    data = {
        "name": "calibrated-cell",
        "scheme": "ibvs-sphere",
        "camera": camera,
        "target": {"points": [[-0.2, -0.2, 1.0], [0.2, -0.2, 1.0], [0.2, 0.2, 1.0], [-0.2, 0.2, 1.0]]},
        "initial": {"t": [0.05, -0.05, -0.1], "thetau_deg": [3.0, -4.0, 15.0]},
        "control": {"gain": 0.6},
        "simulation": {"iterations": 800, "stop_error": 1e-7},
    }
    sc = validate(data, "calibrated-cell (Python)")
    (out / "scenario.toml").write_text(to_toml(sc), encoding="utf-8")
    result = omniservo.simulate(sc)
    error = result.final_translation_error_m[0]
    print(f"servoing with the calibrated camera: {result.stop_reason[0]}, {error:.2e} m")
    return result


if __name__ == "__main__":
    main(Path(sys.argv[1] if len(sys.argv) > 1 else "runs/calibration-to-servoing"))
