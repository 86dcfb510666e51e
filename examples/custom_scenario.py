"""A scenario built in Python (no TOML file): a fisheye camera servoing onto six points.

Usage: ``python3 examples/custom_scenario.py [OUT_DIR]``. Writes ``scenario.toml`` (the
resolved scenario, readable by ``omniservo run``) and prints the outcome.
"""

from __future__ import annotations

import sys
from pathlib import Path

import omniservo
from omniservo.scenarios.loader import to_toml, validate


def main(out: Path, small: bool = False) -> omniservo.SimResult:
    data = {
        "name": "my-fisheye",
        "description": "sphere-point IBVS with a xi = 1.5 fisheye",
        "scheme": "ibvs-sphere",
        "camera": {"model": "unified", "fx": 300.0, "fy": 300.0, "cx": 320.0, "cy": 240.0, "xi": 1.5,
                   "width": 640, "height": 480},
        "target": {"points": [[-0.3, -0.2, 1.0], [0.3, -0.2, 1.0], [0.3, 0.2, 1.0], [-0.3, 0.2, 1.0],
                              [0.0, 0.0, 1.2], [0.1, -0.1, 0.8]]},
        "desired": {"t": [0.0, 0.0, 0.0]},
        "initial": {"t": [0.1, -0.05, -0.2], "thetau_deg": [5.0, -5.0, 20.0]},
        "control": {"gain": 0.8, "max_linear": 0.5, "max_angular_deg": 45.0},
        "simulation": {"dt": 0.04, "iterations": 600, "stop_error": 1e-6},
    }  # fmt: skip
    sc = validate(data, "my-fisheye (Python)")  # the same checks as a file: one clear line on error
    out.mkdir(parents=True, exist_ok=True)
    (out / "scenario.toml").write_text(to_toml(sc), encoding="utf-8")
    result = omniservo.simulate(sc)
    t_err, r_err = result.final_translation_error_m[0], result.final_rotation_error_deg[0]
    n = result.iterations[0]
    print(f"{sc.name}: {result.stop_reason[0]} after {n} iterations, {t_err:.2e} m, {r_err:.2e} deg")
    return result


if __name__ == "__main__":
    main(Path(sys.argv[1] if len(sys.argv) > 1 else "runs/custom-scenario"))
