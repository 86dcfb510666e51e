"""Planned robot motions for hand-eye calibration and a simulated data set on a Panda arm.

**Planned views.** :func:`planned_views` places the camera on a cap of the sphere of radius
``distance`` around the target's centre, on the printed side (``z_o < 0``), looking at the
centre: tilts from the target's normal spread over ``tilt_deg``, azimuths around it, and a roll
about the optical axis of up to ± ``roll_deg`` — so the relative rotations are about several
axes, as a hand-eye calibration needs (Tsai and Lenz 1989, Sec. IV; Comport et al. 2011,
Sec. V). The flange poses follow from the set-up: eye-in-hand ``bMe = bMo · oMc · eMc⁻¹``,
eye-to-hand ``bMe = bMc · oMc⁻¹ · eMo⁻¹``; joint positions from them by damped least-squares
inverse kinematics through Pinocchio (:func:`inverse_kinematics`), within the joint limits.
A view whose pose is out of reach or where a target corner is outside the image is replaced
by the next candidate of the seeded sequence. Collisions are not checked.

**Simulated data set** (:func:`simulate_hand_eye`). From the joint positions, ``bMe`` is the
forward kinematics; the target is rendered through the camera
(:func:`omniservo.imaging.render.render`) and detected, or — with ``images=False`` — its
corners are projected; seeded Gaussian noise of ``noise_px`` pixels (per coordinate) is added to
the measured corners; the poses ``cMo`` are estimated from the lifted rays
(:mod:`omniservo.calibration.views`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from omniservo.calibration.hand_eye import HandEyeError, Mode
from omniservo.calibration.views import TargetViews, detect_views, poses_from_pixels
from omniservo.cameras.unified import UnifiedCamera
from omniservo.geometry import exp_so3, inverse, log_se3, pose_to_matrix
from omniservo.imaging.targets import PlanarTarget
from omniservo.robots.models import Arm, load_arm

Array = NDArray[np.float64]

PANDA_READY = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
"""The Panda's usual ready configuration (rad): the flange above the table, pointing down."""
EYE_IN_HAND_EMC = pose_to_matrix([0.055, -0.035, -0.06, 0.04, -0.06, 1.62])
"""The true camera pose on the Panda's ``panda_hand_tcp`` frame in the simulated data set."""
EYE_IN_HAND_BMO = pose_to_matrix([0.5, 0.04, 0.01, np.pi, 0.0, 0.0])
"""The true pose of the target lying on the table (printed side up) in the base frame."""
EYE_TO_HAND_BMC = np.eye(4)
"""The true pose of the fixed camera in the base frame (set below: at 1.15 m, looking back)."""
EYE_TO_HAND_BMC[:3, :3] = exp_so3([0.0, -np.pi / 2, 0.0]) @ exp_so3([0.0, 0.0, -np.pi / 2 + 0.05])
EYE_TO_HAND_BMC[:3, 3] = [1.1, 0.03, 0.42]
EYE_TO_HAND_EMO = pose_to_matrix([0.012, -0.018, 0.03, np.pi - 0.05, 0.04, 0.03])
"""The true pose of the target held by the hand, printed side facing along the flange's z."""
IK_TOLERANCE = 1e-12
"""The largest IK residual (the norm of ``log(bMe(q)⁻¹ bMe*)``) accepted as reached."""
IK_STALL = 30
"""IK iterations without a 10% decrease of the residual after which a pose counts as out of reach."""


def _look_at(position: Array, target: Array, roll: float) -> Array:
    """``oMc``: a camera at ``position`` whose optical axis points at ``target``, rolled."""
    z = target - position
    z /= np.linalg.norm(z)
    ref = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = ref - z * (ref @ z)
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z], -1) @ exp_so3([0.0, 0.0, roll])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, position
    return T


def planned_views(
    n: int,
    distance: float,
    *,
    tilt_deg: tuple[float, float] = (12.0, 38.0),
    roll_deg: float = 40.0,
    offaxis_deg: float = 20.0,
    depth_range: tuple[float, float] = (0.8, 1.3),
    seed: int = 0,
) -> Array:
    """``n`` camera poses ``oMc (n, 4, 4)`` in the target frame (metres), looking at the
    target's centre from about ``distance`` metres on its printed side (module docstring).

    Tilts from the target's normal are spread over ``tilt_deg`` (degrees), azimuths by the
    golden angle; rolls are drawn uniformly in ± ``roll_deg``, the distance in ``distance ·
    depth_range`` and the optical axis is then turned away from the centre by up to ±
    ``offaxis_deg`` about the camera's x and y axes (seeded). The spread of distances and of
    off-axis directions matters: views that all look at the target's centre from one distance
    leave a rotation of X about that point nearly undetermined (each view's pose is weakest
    there), which was measured to cost 0.1–0.25° at 0.5 px noise."""
    rng = np.random.default_rng(seed)
    k = np.arange(n)
    lo, hi = np.radians(tilt_deg)
    tilt = lo + (hi - lo) * ((k * 0.618034) % 1.0)
    azimuth = k * np.radians(137.50776)
    roll = np.radians(rng.uniform(-roll_deg, roll_deg, n))
    depth = distance * rng.uniform(depth_range[0], depth_range[1], n)
    turn = np.radians(rng.uniform(-offaxis_deg, offaxis_deg, (n, 2)))
    out = np.empty((n, 4, 4))
    for i in range(n):
        st, ct = np.sin(tilt[i]), np.cos(tilt[i])
        d = np.array([st * np.cos(azimuth[i]), st * np.sin(azimuth[i]), -ct])
        out[i] = _look_at(depth[i] * d, np.zeros(3), roll[i])
        out[i, :3, :3] = out[i, :3, :3] @ exp_so3([turn[i, 0], turn[i, 1], 0.0])
    return out


def inverse_kinematics(arm: Arm, bMe: ArrayLike, q0: ArrayLike, iterations: int = 200) -> Array | None:
    """Joint positions ``q (n,)`` (rad) with ``arm.forward(q) = bMe (4, 4)``, by damped least
    squares on the effector-frame twist ``log(bMe(q)⁻¹ bMe)`` from ``q0 (n,)``, kept inside the
    joint limits; ``None`` when the pose is not reached to :data:`IK_TOLERANCE` (or the residual
    stalls for :data:`IK_STALL` iterations)."""
    goal = np.asarray(bMe, dtype=float)
    q = np.clip(np.asarray(q0, dtype=float).copy(), arm.lower, arm.upper)
    best, since = np.inf, 0
    for _ in range(iterations):
        M, J = arm.forward_and_jacobian(q)
        err = log_se3(inverse(M[0]) @ goal)
        size = float(np.linalg.norm(err))
        if size < IK_TOLERANCE:
            return q
        best, since = (size, 0) if size < 0.9 * best else (best, since + 1)
        if since > IK_STALL:  # against a joint limit or out of reach: no progress
            return None
        Jq = J[0]
        damping = 1e-6 + min(1e-2, size**2)
        dq = Jq.T @ np.linalg.solve(Jq @ Jq.T + damping * np.eye(6), err)
        q = np.clip(q + dq, arm.lower, arm.upper)
    return None


@dataclass(frozen=True, eq=False)
class HandEyeDataset:
    """A simulated hand-eye data set of ``N`` views (module docstring).

    ``mode``; ``camera``; ``target`` (its ``corners_o (K, 3)`` are the points); ``q (N, n)``
    joint positions (rad); ``bMe (N, 4, 4)`` flange poses (forward kinematics of q); ``X_true``
    (``eMc`` or ``bMc``) and ``target_true`` (``bMo`` or ``eMo``); ``cMo_true (N, 4, 4)``;
    ``views``: the measured pixels, rays and estimated ``cMo`` (:class:`TargetViews`);
    ``images``: the rendered images (empty with ``images=False``).
    """

    mode: Mode
    camera: UnifiedCamera
    target: PlanarTarget
    q: Array
    bMe: Array
    X_true: Array
    target_true: Array
    cMo_true: Array
    views: TargetViews
    images: tuple[NDArray[np.uint8], ...]


def _all_in_image(camera: UnifiedCamera, cMo: Array, points: Array, margin: float) -> bool:
    Y = points @ cMo[:3, :3].T + cMo[:3, 3]
    uv, ok = camera.project_visible(Y)
    if not ok.all():
        return False
    w = camera.width if camera.width is not None else np.inf
    h = camera.height if camera.height is not None else np.inf
    inside = (
        (uv[:, 0] >= margin)
        & (uv[:, 0] <= w - 1 - margin)
        & (uv[:, 1] >= margin)
        & (uv[:, 1] <= h - 1 - margin)
    )
    return bool(inside.all() and camera.liftable(uv).all())


def simulate_hand_eye(
    camera: UnifiedCamera,
    target: PlanarTarget,
    *,
    mode: Mode = "eye_in_hand",
    n_views: int = 20,
    distance: float = 0.42,
    X: ArrayLike | None = None,
    target_pose: ArrayLike | None = None,
    noise_px: float = 0.5,
    images: bool = True,
    seed: int = 0,
    arm: Arm | None = None,
) -> HandEyeDataset:
    """A simulated hand-eye data set on a Panda (``arm``, default ``load_arm("panda")``).

    ``camera`` sees ``target`` from ``n_views`` planned views at ``distance`` metres
    (:func:`planned_views`); ``X`` the true ``eMc`` (eye-in-hand, default
    :data:`EYE_IN_HAND_EMC`) or ``bMc`` (eye-to-hand, default :data:`EYE_TO_HAND_BMC`);
    ``target_pose`` the true ``bMo`` (default :data:`EYE_IN_HAND_BMO`) or ``eMo`` (default
    :data:`EYE_TO_HAND_EMO`); ``noise_px``: standard deviation (pixels) of the Gaussian noise
    added to each measured corner coordinate; ``images``: render and detect (else project);
    ``seed`` seeds the views and the noise. Raises :class:`HandEyeError` when fewer than
    ``n_views`` reachable views are found among ``20 · n_views`` candidates."""
    if arm is None:
        arm = load_arm("panda")
    eye_in_hand = mode == "eye_in_hand"
    Xt = np.asarray(X if X is not None else EYE_IN_HAND_EMC if eye_in_hand else EYE_TO_HAND_BMC, dtype=float)
    Tt = np.asarray(
        target_pose if target_pose is not None else EYE_IN_HAND_BMO if eye_in_hand else EYE_TO_HAND_EMO,
        dtype=float,
    )
    P = target.corners_o
    candidates = planned_views(20 * n_views, distance, seed=seed)
    qs: list[Array] = []
    q_prev = PANDA_READY.copy()
    for oMc in candidates:
        if len(qs) == n_views:
            break
        if not _all_in_image(camera, inverse(oMc), P, margin=8.0):
            continue
        goal = Tt @ oMc @ inverse(Xt) if eye_in_hand else Xt @ inverse(oMc) @ inverse(Tt)
        q = inverse_kinematics(arm, goal, q_prev)
        if q is None:
            q = inverse_kinematics(arm, goal, PANDA_READY)
        if q is None:
            continue
        qs.append(q)
        q_prev = q
    if len(qs) < n_views:
        raise HandEyeError(
            f"n_views: only {len(qs)} of {n_views} planned views are reachable and in the image"
        )
    q_all = np.stack(qs)
    bMe = arm.forward(q_all)
    cMo = inverse(Xt)[None] @ inverse(bMe) @ Tt[None] if eye_in_hand else inverse(Xt)[None] @ bMe @ Tt[None]
    rng = np.random.default_rng(seed + 1)
    rendered: list[NDArray[np.uint8]] = []
    if images:
        from omniservo.imaging.render import render

        for i in range(n_views):
            if eye_in_hand:
                rendered.append(render(camera, bMe[i] @ Xt, target.with_pose(Tt), background=90))
            else:
                rendered.append(render(camera, Xt, target.with_pose(bMe[i] @ Tt), background=90))
        measured = detect_views(rendered, camera, target)
        pixels, notes = measured.pixels, [m.split(";")[0] for m in measured.messages]
    else:
        notes = None
        pixels = camera.project(P[None] @ np.swapaxes(cMo[:, :3, :3], -1, -2) + cMo[:, None, :3, 3])
    if noise_px > 0:
        pixels = pixels + rng.normal(0.0, noise_px, pixels.shape)
    views = poses_from_pixels(camera, P, pixels, notes)
    return HandEyeDataset(mode, camera, target, q_all, bMe, Xt, Tt, cMo, views, tuple(rendered))
