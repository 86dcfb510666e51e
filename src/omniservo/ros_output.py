"""The commands of a run or a replay as ROS 2 messages in an MCAP file (``--commands-out FILE.mcap``).

One message per frame (``omniservo track``) or per iteration (``omniservo run``) on each
topic, stamped with the frame's stamp (a bag's ``header.stamp``; a video's frame index over
its rate; a simulation's iteration × ``[simulation] dt``):

- ``geometry_msgs/msg/TwistStamped`` on ``/omniservo/twist``: the camera twist ``[v, ω]``
  (m/s, rad/s) in the current camera frame (``header.frame_id = "camera"``), zero where the
  servo did not run;
- with a ``[robot]`` carrying the camera (eye-in-hand, ``eMc`` its ``mount``): the same motion
  as the end-effector twist ``eVc · [v, ω]`` on ``/omniservo/twist_ee`` (``frame_id`` the
  robot's end-effector frame);
- a robot run: ``sensor_msgs/msg/JointState`` on ``/omniservo/joint_velocity``, the joint
  names of the arm model, its joint positions and the commanded joint velocities (rad or m,
  rad/s or m/s).

The file is a rosbag2 MCAP file (profile ``ros2``, the message definitions embedded), as
``ros2 bag record`` writes: ``ros2 bag play``, ``ros2 bag info`` and Foxglove read it. It is
written by ``rosbags`` (the ``ros`` extra) into a temporary folder beside its destination and
renamed into place, so a failed write never leaves a truncated file under its name.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import tempfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from omniservo.atomic import OutputError
from omniservo.errors import OmniservoError
from omniservo.geometry import twist_transform
from omniservo.ros_types import Stamp, missing_extra, typestore

if TYPE_CHECKING:
    from omniservo.scenarios.schema import Scenario
    from omniservo.sim.simulator import SimResult

Array = NDArray[np.float64]

TWIST = "geometry_msgs/msg/TwistStamped"
JOINT_STATE = "sensor_msgs/msg/JointState"
_NAME = re.compile(r"^/(?:[A-Za-z_][A-Za-z0-9_]*/)*[A-Za-z_][A-Za-z0-9_]*$")


@dataclass(frozen=True)
class CommandTopics:
    """The topics of the commands: ``twist`` (camera twist), ``twist_ee`` (end-effector twist)
    and ``joints`` (joint state with velocities); absolute ROS 2 names."""

    twist: str = "/omniservo/twist"
    twist_ee: str = "/omniservo/twist_ee"
    joints: str = "/omniservo/joint_velocity"

    def __post_init__(self) -> None:
        options = {
            "--twist-topic": self.twist,
            "--twist-ee-topic": self.twist_ee,
            "--joints-topic": self.joints,
        }
        for option, name in options.items():
            if not isinstance(name, str) or not _NAME.match(name):
                raise OmniservoError(
                    f"{option}: expected an absolute ROS 2 topic name such as /omniservo/twist "
                    f"(letters, digits and _, tokens not starting with a digit), got {name!r}"
                )
        if len(set(options.values())) != 3:
            raise OmniservoError(
                "--twist-topic, --twist-ee-topic, --joints-topic: expected three different topics, "
                f"got {', '.join(options.values())}"
            )


@dataclass
class CommandLog:
    """The commands of a run or a replay, one entry per frame, kept until :meth:`write`.

    ``eVc (6, 6)``: the twist transform from the camera to the end-effector (None: no
    end-effector twist); ``joint_names`` the robot's joints (None: no joint state);
    ``camera_frame`` and ``effector_frame`` the ``frame_id`` of the twists.
    """

    eVc: Array | None = None
    joint_names: tuple[str, ...] | None = None
    camera_frame: str = "camera"
    effector_frame: str = "end_effector"
    stamps: list[Stamp] = field(default_factory=list)
    twists: list[Array] = field(default_factory=list)
    joints: list[tuple[Array, Array]] = field(default_factory=list)

    def __call__(self, _index: int, stamp: Stamp, twist: Array) -> None:
        """Record one frame's camera twist ``(6,)`` (a :data:`~omniservo.imaging.replay.TwistSink`)."""
        self.add(stamp, twist)

    def add(
        self, stamp: Stamp, twist: ArrayLike, q: ArrayLike | None = None, dq: ArrayLike | None = None
    ) -> None:
        """Record the camera twist ``(6,)`` at ``stamp``; a robot's joints ``q (n,)`` and joint
        velocities ``dq (n,)`` with it."""
        self.stamps.append(stamp)
        self.twists.append(np.asarray(twist, dtype=float).reshape(6))
        if q is not None and dq is not None:
            self.joints.append((np.asarray(q, dtype=float), np.asarray(dq, dtype=float)))

    def __len__(self) -> int:
        return len(self.stamps)

    def write(self, path: Path, topics: CommandTopics = CommandTopics()) -> Path:
        """Write the messages (module docstring) to the MCAP file ``path``, atomically; the
        path. Raises :class:`~omniservo.atomic.OutputError` naming the path when it cannot."""
        store = typestore()
        try:
            from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
        except ImportError:
            raise missing_extra("--commands-out", "rosbags") from None
        path = Path(path)
        try:
            folder = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
        except OSError as exc:
            raise OutputError(f"{path}: cannot write here ({exc.strerror or exc})") from None
        try:
            bag = folder / path.stem
            with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
                self._write_messages(writer, store, topics)
            os.replace(bag / f"{bag.name}.mcap", path)
        except (OSError, WriterError) as exc:
            raise OutputError(f"{path}: cannot write the commands ({exc})") from None
        finally:
            shutil.rmtree(folder, ignore_errors=True)
        return path

    def _write_messages(self, writer: Any, store: Any, topics: CommandTopics) -> None:
        T = store.types
        header = T["std_msgs/msg/Header"]
        time = T["builtin_interfaces/msg/Time"]
        vector = T["geometry_msgs/msg/Vector3"]
        twist_msg, stamped = T["geometry_msgs/msg/Twist"], T[TWIST]
        cam = writer.add_connection(topics.twist, TWIST, typestore=store)
        ee = None if self.eVc is None else writer.add_connection(topics.twist_ee, TWIST, typestore=store)
        js = None
        if self.joint_names is not None and self.joints:
            js = writer.add_connection(topics.joints, JOINT_STATE, typestore=store)

        def twist_message(stamp: Stamp, frame: str, v: Array) -> bytes:
            msg = stamped(
                header=header(stamp=time(sec=stamp.sec, nanosec=stamp.nanosec), frame_id=frame),
                twist=twist_msg(
                    linear=vector(x=float(v[0]), y=float(v[1]), z=float(v[2])),
                    angular=vector(x=float(v[3]), y=float(v[4]), z=float(v[5])),
                ),
            )
            return bytes(store.serialize_cdr(msg, TWIST))

        for k, (stamp, v) in enumerate(zip(self.stamps, self.twists, strict=True)):
            if stamp.ns < 0:
                raise OutputError(f"stamp {stamp.text()}: a bag's times cannot be before 1970")
            writer.write(cam, stamp.ns, twist_message(stamp, self.camera_frame, v))
            if ee is not None and self.eVc is not None:
                writer.write(ee, stamp.ns, twist_message(stamp, self.effector_frame, self.eVc @ v))
            if js is not None and self.joint_names is not None and k < len(self.joints):
                q, dq = self.joints[k]
                msg = T[JOINT_STATE](
                    header=header(stamp=time(sec=stamp.sec, nanosec=stamp.nanosec), frame_id=""),
                    name=list(self.joint_names),
                    position=q.astype(np.float64),
                    velocity=dq.astype(np.float64),
                    effort=np.empty(0, np.float64),
                )
                writer.write(js, stamp.ns, bytes(store.serialize_cdr(msg, JOINT_STATE)))


def robot_mount(scenario: Scenario) -> tuple[Array | None, str]:
    """``eMc (4, 4)`` of an eye-in-hand ``[robot]`` (its ``mount``; identity when not given)
    and the name of its end-effector frame; ``(None, "")`` without a robot carrying the camera."""
    cfg = scenario.robot
    if cfg is None or cfg.configuration != "eye-in-hand" or cfg.model == "unicycle":
        return None, ""
    from omniservo.geometry import pose_to_matrix
    from omniservo.scenarios.build import pose_vector

    eMc = np.eye(4) if cfg.mount is None else pose_to_matrix(pose_vector(cfg.mount))
    return eMc, cfg.end_effector or "end_effector"


def replay_log(scenario: Scenario) -> CommandLog:
    """An empty log for ``omniservo track`` with ``scenario``: the end-effector twist when a
    robot carries the camera (a replay measures no joints: no joint state)."""
    eMc, effector = robot_mount(scenario)
    if eMc is None:
        return CommandLog()
    return CommandLog(eVc=twist_transform(eMc), effector_frame=effector)


def run_log(scenario: Scenario, result: SimResult) -> CommandLog:
    """The commands of the first trial of a simulated run: its camera twists at ``k · dt``,
    and, for a robot run, the end-effector twists and the joint states (module docstring)."""
    n = int(result.iterations[0])
    dt = scenario.simulation.dt
    log = replay_log(scenario)
    from omniservo.robots.run import RobotResult

    joints: Sequence[tuple[Array, Array]] = ()
    if isinstance(result, RobotResult) and result.joints is not None and result.joint_velocities is not None:
        from omniservo.robots.run import prepare

        robot = prepare(scenario)[0]
        if robot.velocity_dof == robot.dof:  # an arm (a mobile base has no joint velocities)
            log.joint_names = tuple(robot.joint_names)
            joints = list(zip(result.joints[0, :n], result.joint_velocities[0, :n], strict=True))
    for k in range(n):
        q, dq = joints[k] if joints else (None, None)
        log.add(Stamp.from_seconds(k * dt), result.twists[0, k], q, dq)
    return log


def commands_target(path: Path | None, out_dir: Path, force: bool) -> Path | None:
    """Check ``--commands-out`` before any work: None without the option or when ``path`` is
    :data:`~omniservo.output_names.COMMANDS` in the output folder ``out_dir`` (it is then staged
    with the other outputs), else ``path`` checked as every file an option names
    (:func:`omniservo.outpaths.check_output_file`). Raises :class:`OutputError` or, without
    the ``ros`` extra, :class:`~omniservo.ros_types.RosExtraError`."""
    if path is None:
        return None
    from omniservo.outpaths import check_output_file
    from omniservo.output_names import COMMANDS

    typestore()  # a missing extra is said before any work
    return check_output_file(path, "--commands-out", ".mcap", out_dir, COMMANDS, force)


def _destination(target: Path | None, stage: Path) -> Path:
    from omniservo.output_names import COMMANDS

    return stage / COMMANDS if target is None else target


@contextlib.contextmanager
def replay_commands(
    option: Path | None, target: Path | None, stage: Path, scenario: Scenario, topics: CommandTopics
) -> Iterator[CommandLog | None]:
    """The log a replay fills (None without ``--commands-out``, given as ``option``), written
    when the replay ends — also when it ends with an error, so that the commands of the
    frames read are kept — to ``target`` (:func:`commands_target`) or into ``stage``."""
    log = replay_log(scenario) if option is not None else None
    try:
        yield log
    finally:
        if log is not None:
            log.write(_destination(target, stage), topics)


def write_run_commands(
    option: Path | None,
    target: Path | None,
    stage: Path,
    scenario: Scenario,
    result: SimResult,
    topics: CommandTopics,
) -> None:
    """Write the commands of a simulated run (:func:`run_log`) when ``--commands-out`` was
    given as ``option``: to ``target`` (:func:`commands_target`) or into ``stage``."""
    if option is not None:
        run_log(scenario, result).write(_destination(target, stage), topics)
