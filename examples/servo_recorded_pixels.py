"""The ``Servo`` step API on recorded pixels: one measurement in, one twist out.

The "recording" here is a simulated run's pixels (the target projected from its recorded
poses, with 0.3 px noise), as a camera driver would hand them over; ``Servo`` computes the
twist for each, as it would on a robot. Usage: ``python3 examples/servo_recorded_pixels.py
[OUT_DIR]``; writes ``twists.csv``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

import omniservo
from omniservo.geometry import camera_points, pose_to_matrix
from omniservo.scenarios.build import target_points


def main(out: Path, small: bool = False, noise_px: float = 0.3) -> np.ndarray:
    # depth = "desired": the law uses the desired pose's ranges, as a robot without depth does
    overrides = [f"simulation.iterations={60 if small else 400}", 'control.depth="desired"']
    sc = omniservo.load_scenario("ibvs-perspective", overrides)
    run = omniservo.simulate(sc)  # stands in for a recording: the poses the camera went through
    camera = omniservo.build_sensor(sc)
    points = target_points(sc.target)
    rng = np.random.default_rng(1)
    servo = omniservo.Servo(sc)  # default reference: the target seen from the desired pose
    twists = []
    for pose in run.poses[0, : int(run.iterations[0])]:
        pixels = camera.project(camera_points(pose_to_matrix(pose)[None], points))[0]  # (K, 2)
        step = servo.step(pixels + rng.normal(0.0, noise_px, pixels.shape))
        twists.append(step.twist)
        if step.state != "running":
            break
    twists_array = np.array(twists)
    out.mkdir(parents=True, exist_ok=True)
    np.savetxt(out / "twists.csv", twists_array, delimiter=",", header="vx,vy,vz,wx,wy,wz", comments="")
    print(f"{len(twists)} steps; first twist {np.round(twists_array[0], 4)}")
    return twists_array


if __name__ == "__main__":
    main(Path(sys.argv[1] if len(sys.argv) > 1 else "runs/servo-pixels"))
