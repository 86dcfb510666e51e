"""Robot arms from their URDF through Pinocchio: the arms of ``example-robot-data`` by name,
any URDF by path.

An :class:`Arm` is the serial chain from the robot's root to one effector frame with its
joint position and velocity limits (from the URDF); its forward kinematics and effector-frame
Jacobian ``ᵉJₑ`` (Pinocchio's ``LOCAL``) are Pinocchio's, evaluated row by row for a batch
(a batched product of exponentials in NumPy was measured slower than these calls for a batch
of 2,000 Panda configurations). Joints off that chain (a gripper's
fingers, another arm) are locked at their neutral position with Pinocchio's
``buildReducedModel``. ``example-robot-data`` ships no Python module (its wheel installs the
URDFs under the ``cmeel.prefix`` tree); the files are located through the installed
distribution's metadata.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from omniservo.errors import OmniservoError
from omniservo.native_output import native_output_captured
from omniservo.scenarios.limits import MAX_COORDINATE_M, MAX_SPEED

Array = NDArray[np.float64]

EXTRA_HINT = "pip install 'omniservo[robots]'"
"""How to install what the robot models need."""

ARMS: dict[str, tuple[str, str]] = {
    "panda": ("panda_description/urdf/panda.urdf", "panda_hand_tcp"),
    "ur3": ("ur_description/urdf/ur3_robot.urdf", "tool0"),
    "ur5": ("ur_description/urdf/ur5_robot.urdf", "tool0"),
    "ur10": ("ur_description/urdf/ur10_robot.urdf", "tool0"),
    "xarm7": ("xarm_description/urdf/xarm7.urdf", "link_eef"),
}
"""The arms offered by name: their URDF in ``example-robot-data`` and default effector frame."""

MAX_JOINT_POSITION = MAX_COORDINATE_M
"""The largest ``abs(lower)`` and ``abs(upper)`` of any joint's limits (rad or m): the range of
scenario coordinates."""
MAX_JOINT_VELOCITY = MAX_SPEED
"""Every joint's velocity limit (rad/s or m/s), the range of scenario speeds."""

_ROBOTS_DIR = "cmeel.prefix/share/example-robot-data/robots"


class RobotError(OmniservoError, ValueError):
    """A robot model cannot be built (unknown name or frame, missing file, missing extra)."""


def _pinocchio() -> Any:
    try:
        import pinocchio
    except ImportError:
        raise RobotError(f"robot: the robot models need Pinocchio: {EXTRA_HINT}") from None
    return pinocchio


def robots_directory() -> Path:
    """The folder of ``example-robot-data``'s robot descriptions (``RobotError`` without it)."""
    try:
        dist = metadata.distribution("example-robot-data")
    except metadata.PackageNotFoundError:
        raise RobotError(f"robot.model: the arms by name need example-robot-data: {EXTRA_HINT}") from None
    root = Path(str(dist.locate_file(_ROBOTS_DIR)))
    if not root.is_dir():
        raise RobotError(
            f"example-robot-data is installed but {root} is missing: reinstall it ({EXTRA_HINT})"
        )
    return root


@dataclass(frozen=True, eq=False)
class Arm:
    """A serial arm from its base frame b to its effector frame e.

    ``joint_names (n,)``; ``lower``, ``upper (n,)`` position limits (rad or m); ``velocity
    (n,)`` velocity limits (rad/s or m/s); ``model`` the (reduced) Pinocchio model whose
    joints are exactly the chain's, revolute or prismatic, in order; ``effector_id`` the
    effector's frame index in it."""

    name: str
    effector: str
    joint_names: tuple[str, ...]
    lower: Array
    upper: Array
    velocity: Array
    model: Any
    effector_id: int

    @property
    def dof(self) -> int:
        """The number of joints ``n`` (equal to the number of joint velocities)."""
        return int(self.model.nq)

    @property
    def velocity_dof(self) -> int:
        """The number of commanded velocities (``n`` for an arm)."""
        return int(self.model.nv)

    def forward(self, q: ArrayLike) -> Array:
        """``bMe: (B, 4, 4)`` for configurations ``q: (B, n)``."""
        pin = _pinocchio()
        q = np.atleast_2d(np.asarray(q, dtype=float))
        data, frame = self.model.createData(), self.model.frames[self.effector_id]
        out = np.empty((q.shape[0], 4, 4))
        for b in range(q.shape[0]):
            pin.forwardKinematics(self.model, data, q[b])
            out[b] = data.oMi[frame.parentJoint].homogeneous @ frame.placement.homogeneous
        return out

    def forward_and_jacobian(self, q: ArrayLike) -> tuple[Array, Array]:
        """``bMe: (B, 4, 4)`` and ``ᵉJₑ: (B, 6, n)``: the effector twist ``[v, ω]`` in the
        effector frame (m/s, rad/s) per unit joint velocity (Pinocchio's ``LOCAL`` frame
        Jacobian), for configurations ``q: (B, n)``."""
        pin = _pinocchio()
        q = np.atleast_2d(np.asarray(q, dtype=float))
        data, frame = self.model.createData(), self.model.frames[self.effector_id]
        M = np.empty((q.shape[0], 4, 4))
        J = np.empty((q.shape[0], 6, self.velocity_dof))
        place = frame.placement.homogeneous
        for b in range(q.shape[0]):
            pin.computeJointJacobians(self.model, data, q[b])  # also the joints' placements oMi
            J[b] = pin.getFrameJacobian(self.model, data, self.effector_id, pin.LOCAL)
            M[b] = data.oMi[frame.parentJoint].homogeneous @ place
        return M, J

    def integrate(self, q: Array, dq: Array, dt: float) -> Array:
        """``q ⊕ dq·dt: (B, n)`` (Pinocchio's ``integrate``, which for revolute and prismatic
        joints is the sum ``q + dq·dt``; checked against it in the tests)."""
        return q + dq * dt

    def link_points(self, q: ArrayLike) -> Array:
        """The base, each joint's origin and the effector ``(B, n + 2, 3)`` in the base frame
        (m), for drawing the arm as a stick figure."""
        pin = _pinocchio()
        q = np.atleast_2d(np.asarray(q, dtype=float))
        data = self.model.createData()
        out = np.zeros((q.shape[0], self.dof + 2, 3))
        for b in range(q.shape[0]):
            pin.forwardKinematics(self.model, data, q[b])
            for j in range(1, self.model.njoints):
                out[b, j] = data.oMi[j].translation
        out[:, -1] = self.forward(q)[:, :3, 3]
        return out


def load_arm(name: str, effector: str | None = None) -> Arm:
    """An arm of ``example-robot-data`` by ``name`` (a key of :data:`ARMS`), with the
    ``effector`` frame (default: the model's tool frame)."""
    if name not in ARMS:
        raise RobotError(f"robot.model: unknown model {name!r}; expected one of {', '.join(sorted(ARMS))}")
    relative, default = ARMS[name]
    path = robots_directory() / relative
    return load_urdf(path, default if effector is None else effector, name)


def load_urdf(path: str | Path, effector: str, name: str | None = None) -> Arm:
    """The arm of the URDF file at ``path`` up to the frame ``effector``.

    Joints that do not move that frame are locked at their neutral position. ``RobotError``
    names the problem: a missing or unreadable file, an unknown frame, a joint that is not
    revolute or prismatic."""
    pin = _pinocchio()
    path = Path(path)
    key = "robot.urdf" if name is None else "robot.model"
    if not path.is_file():
        raise RobotError(f"{key}: no URDF file at {path}")
    try:
        with native_output_captured() as printed:  # urdfdom prints its parse errors itself
            full = pin.buildModelFromUrdf(str(path))
    except (RuntimeError, ValueError) as exc:
        why = printed.lines()[0].removeprefix("Error:") if printed.lines() else str(exc)
        raise RobotError(f"{key}: cannot read the URDF {path}: {' '.join(why.split())[:160]}") from None
    if not full.existFrame(effector):
        frames = [f.name for f in full.frames if f.name != "universe"][-6:]
        raise RobotError(
            f"robot.end_effector: no frame {effector!r} in {path.name} (its last frames: {', '.join(frames)})"
        )
    support = set(int(j) for j in full.supports[full.frames[full.getFrameId(effector)].parentJoint])
    locked = [j for j in range(1, full.njoints) if j not in support]
    model = pin.buildReducedModel(full, locked, pin.neutral(full)) if locked else full
    fid = model.getFrameId(effector)
    if model.njoints < 2:
        raise RobotError(f"robot.end_effector: frame {effector!r} is not moved by any joint")
    for j in range(1, model.njoints):
        joint = model.joints[j]
        if joint.nq != 1 or joint.nv != 1 or not _one_axis(joint, model.nq):
            raise RobotError(
                f"{key}: joint {model.names[j]!r} ({joint.shortname()}) is not a revolute or prismatic joint "
                "with one position coordinate (the only kinds supported)"
            )
    lower = np.asarray(model.lowerPositionLimit, dtype=float)
    upper = np.asarray(model.upperPositionLimit, dtype=float)
    vel = np.asarray(model.velocityLimit, dtype=float)
    if not (np.isfinite(lower).all() and np.isfinite(upper).all() and (lower < upper).all()):
        raise RobotError(f"{key}: the URDF {path.name} does not give finite position limits for every joint")
    if not (np.isfinite(vel).all() and (vel > 0).all()):
        raise RobotError(
            f"{key}: the URDF {path.name} does not give a positive velocity limit for every joint"
        )
    # beyond the stated ranges, spans and steps between limits overflow to inf
    for what, values, bound in (
        ("position", np.concatenate([lower, upper]), MAX_JOINT_POSITION),
        ("velocity", vel, MAX_JOINT_VELOCITY),
    ):
        if not (np.abs(values) <= bound).all():
            j = int(np.flatnonzero(np.abs(values) > bound)[0]) % (model.njoints - 1)
            raise RobotError(
                f"{key}: the URDF {path.name} gives joint {model.names[j + 1]!r} a {what} limit beyond "
                f"±{bound:g} (rad or m{'' if what == 'position' else ' per s'})"
            )
    names = tuple(str(model.names[j]) for j in range(1, model.njoints))
    return Arm(name or path.stem, effector, names, lower, upper, vel, model, fid)


def _one_axis(joint: Any, nq: int) -> bool:
    """Whether a one-DOF joint's motion is a pure rotation or a pure translation (its motion
    subspace ``S`` has a zero linear or a zero angular part), so that ``q ⊕ v = q + v``."""
    data = joint.createData()
    joint.calc(data, np.zeros(nq))
    S = np.asarray(data.S, dtype=float).reshape(6)
    return bool(np.linalg.norm(S[:3]) < 1e-12 or np.linalg.norm(S[3:]) < 1e-12)
