"""The plant boundary: the loop runs any plant, and a pseudo-inverse step carries the task a plant
with its own coordinates needs (``q̇ = −(L̂ J)⁺ λ e``) without knowing the feature."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from omniservo.geometry import exp_se3, integrate, inverse, matrix_to_pose, pose_to_matrix, twist_transform
from omniservo.linalg import lstsq
from omniservo.scenarios.build import (
    build_camera,
    build_scheme,
    build_settings,
    desired_matrix,
    initial_matrix,
    target_points,
)
from omniservo.scenarios.loader import load_scenario
from omniservo.schemes import Step
from omniservo.sim.plant import FreeFlyer
from omniservo.sim.simulator import run


@dataclass(frozen=True)
class MountedBody:
    """A free-flying body carrying the sensor at ``bMs``; its state is the body's pose vector
    ``[t, θu]`` (B, 6). It ignores the step's twist and solves the step's task in its own
    coordinates: with ``J = ˢV_b`` (body twist → sensor twist), ``v_b = −(L̂ J)⁺ λ e``."""

    bMs: np.ndarray

    def sensor_pose(self, state: np.ndarray) -> np.ndarray:
        return pose_to_matrix(state) @ self.bMs

    def apply(self, state: np.ndarray, step: Step, dt: float) -> np.ndarray:
        task = step.task
        assert task is not None, "a pseudo-inverse scheme gives its task"
        J = twist_transform(inverse(self.bMs))  # sVb
        LJ = task.jacobian @ J
        v_b, _, _ = lstsq(LJ, task.error, 1e-6)
        v_b = -np.asarray(task.gain).reshape(-1, 1) * v_b
        return matrix_to_pose(integrate(pose_to_matrix(state), v_b, dt))


@pytest.mark.parametrize(
    "name", ["ibvs-perspective", "ibvs-sphere-parabolic", "comport-nonoverlapping-stereo"]
)
def test_a_plant_solving_the_task_in_its_own_coordinates_moves_the_sensor_as_the_free_flyer(
    name: str,
) -> None:
    sc = load_scenario(name, ["simulation.iterations=60"])
    sensor, scheme, settings = (
        build_camera(sc.camera),
        build_scheme(sc, build_camera(sc.camera)),
        build_settings(sc),
    )
    P, wMsd, wMs0 = target_points(sc.target), desired_matrix(sc), initial_matrix(sc)
    free = run(sensor, scheme, P, wMsd, wMs0[None], settings, plant=FreeFlyer())
    bMs = exp_se3([0.05, -0.02, 0.1, 0.2, -0.1, 0.3])  # the sensor 10 cm in front of the body, turned
    body0 = matrix_to_pose(wMs0 @ inverse(bMs))[None]
    mounted = run(sensor, scheme, P, wMsd, body0, settings, plant=MountedBody(bMs))
    assert mounted.stop_reason.tolist() == free.stop_reason.tolist()
    assert mounted.iterations.tolist() == free.iterations.tolist()
    # the recorded poses are the sensor's (the plant's sensor_pose), whatever the plant's state
    np.testing.assert_allclose(mounted.poses, free.poses, atol=1e-9)
    np.testing.assert_allclose(mounted.final_pose, free.final_pose, atol=1e-9)


def test_twist_producing_laws_give_no_task() -> None:
    sc = load_scenario("benhimane-parabolic", ["simulation.iterations=3"])
    camera = build_camera(sc.camera)
    scheme = build_scheme(sc, camera)
    P = target_points(sc.target)
    ref = scheme.reference(camera.observe(desired_matrix(sc)[None], P))
    step = scheme.step(camera.observe(initial_matrix(sc)[None], P), ref)
    assert step.task is None and np.isfinite(step.twist).all()
