"""A finished run as a recording for the Rerun viewer (``omniservo run … --rerun FILE.rrd``).

The recording is written from the results, after the loop (never inside it), on one timeline
``iteration`` (row ``k`` of the trajectory, period ``dt``):

- ``world/target``: the target points (world frame, metres; static);
- ``world/desired``: the desired sensor pose (static);
- ``world/sensor``: the sensor (camera or rig) pose ``wMs`` at each iteration; its
  sub-cameras ``world/sensor/camera_<i>`` at their mounts ``rMc``; ``world/path``: the whole
  path of the sensor's origin (static);
- ``world/rays``: the viewing rays, from each (sub-)camera centre to each target point it
  measures, at each iteration;
- ``image/camera_<i>/current`` and ``…/desired``: the measured (noise-free) and desired pixels
  of each image-forming camera, with ``…/bounds`` the image rectangle;
- ``plots/error_norm`` (‖e‖), ``plots/twist/<vx…wz>`` (m/s, rad/s, sensor frame) and
  ``plots/pose_error/<tx…tz>`` (m), ``plots/pose_error/rotation_deg``: time series.

:func:`record_run` needs the optional ``rerun-sdk`` package (the ``viewer`` extra).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from omniservo.cameras.sensor import Sensor
from omniservo.errors import OmniservoError
from omniservo.geometry import compose, inverse, pose_to_matrix, rotation_angle
from omniservo.sim.simulator import SimResult

Array = NDArray[np.float64]
__all__ = ["TIMELINE", "record_run"]

TIMELINE = "iteration"
"""The recording's one timeline: the iteration ``k`` of each row."""

TWIST_NAMES = ("vx", "vy", "vz", "wx", "wy", "wz")


def record_run(path: Path, sensor: Sensor, points_w: Array, result: SimResult, name: str, b: int = 0) -> Path:
    """Write trial ``b`` of ``result`` (a run of ``sensor`` on ``points_w: (N, 3)``, world
    metres) to the Rerun recording ``path`` (``.rrd``), named ``name``; the file is written
    under a temporary name and renamed when complete. Raises
    :class:`~omniservo.errors.OmniservoError` when ``rerun-sdk`` is not installed."""
    try:
        import rerun as rr
    except ImportError:
        raise OmniservoError(
            "--rerun: the Rerun recording needs rerun-sdk (pip install 'omniservo[viewer]')"
        ) from None
    path = Path(path)
    n = int(result.iterations[b])
    poses = pose_to_matrix(result.poses[b, :n])  # (K, 4, 4) wMs
    wMsd = pose_to_matrix(result.desired_pose)
    features = sensor.features(wMsd, points_w)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    rec = rr.RecordingStream(application_id="omniservo", recording_id=f"{name}-{os.getpid()}")
    try:
        rec.save(str(tmp))
        _static(rr, rec, sensor, points_w, wMsd, features)
        if n:
            obs = sensor.observe(poses, points_w, features)
            _series(rr, rec, result, b, n, poses, wMsd)
            path_line = rr.LineStrips3D([poses[:, :3, 3]], colors=[20, 20, 20])
            rec.log("world/path", path_line, static=True)
            _frames(rr, rec, sensor, points_w, poses, obs)
        rec.flush()
        rec.disconnect()
        os.replace(tmp, path)
    except OSError as exc:
        raise OmniservoError(f"{path}: cannot write the recording ({exc.strerror or exc})") from None
    except RuntimeError as exc:  # the SDK's own file errors
        raise OmniservoError(f"{path}: cannot write the recording ({exc})") from None
    finally:
        tmp.unlink(missing_ok=True)
    return path


def _transform(rr: Any, M: Array) -> Any:
    return rr.Transform3D(translation=M[:3, 3], mat3x3=M[:3, :3])


def _static(rr: Any, rec: Any, sensor: Sensor, points_w: Array, wMsd: Array, features: Any) -> None:
    rec.log("world/target", rr.Points3D(points_w, radii=0.01, colors=[255, 140, 0]), static=True)
    rec.log("world/desired", _transform(rr, wMsd), static=True)
    rec.log("world/desired", rr.TransformAxes3D(axis_length=0.1), static=True)
    for i, cam in enumerate(sensor.cameras):
        rec.log(f"world/sensor/camera_{i}", _transform(rr, sensor.rMc[i]), static=True)
        rec.log(f"world/sensor/camera_{i}", rr.TransformAxes3D(axis_length=0.06), static=True)
        if cam.width and cam.height:
            w, h = float(cam.width), float(cam.height)
            box = [[0.0, 0.0], [w, 0.0], [w, h], [0.0, h], [0.0, 0.0]]
            rec.log(f"image/camera_{i}/bounds", rr.LineStrips2D([box], colors=[120, 120, 120]), static=True)
        mine = features.camera_index == i
        rMc = sensor.rMc[i]
        X = (points_w[features.point_index[mine]] - (wMsd @ rMc)[:3, 3]) @ (wMsd @ rMc)[:3, :3]
        rec.log(
            f"image/camera_{i}/desired",
            rr.Points2D(cam.project(X), radii=3.0, colors=[40, 90, 255]),
            static=True,
        )


def _series(rr: Any, rec: Any, result: SimResult, b: int, n: int, poses: Array, wMsd: Array) -> None:
    ks = np.arange(n)
    index = [rr.TimeColumn(TIMELINE, sequence=ks)]
    rr.send_columns(
        "plots/error_norm", index, rr.Scalars.columns(scalars=result.error_norm[b, :n]), recording=rec
    )
    for j, axis in enumerate(TWIST_NAMES):
        column = rr.Scalars.columns(scalars=result.twists[b, :n, j])
        rr.send_columns(f"plots/twist/{axis}", index, column, recording=rec)
    sdMs = compose(inverse(wMsd)[None], poses)
    for j, axis in enumerate(("tx", "ty", "tz")):
        rr.send_columns(
            f"plots/pose_error/{axis}", index, rr.Scalars.columns(scalars=sdMs[:, j, 3]), recording=rec
        )
    angle = np.degrees(rotation_angle(sdMs[:, :3, :3]))
    rr.send_columns("plots/pose_error/rotation_deg", index, rr.Scalars.columns(scalars=angle), recording=rec)


def _frames(rr: Any, rec: Any, sensor: Sensor, points_w: Array, poses: Array, obs: Any) -> None:
    centres = compose(poses[:, None], sensor.rMc[None])[..., :3, 3] if sensor.cameras else None
    for k in range(poses.shape[0]):
        rec.set_time(TIMELINE, sequence=k)
        rec.log("world/sensor", _transform(rr, poses[k]))
        seen = obs.visible[k]
        ends = points_w[obs.point_index[seen]]
        if centres is not None:
            starts = centres[k, obs.camera_index[seen]]
        else:  # a ray camera: the lines pass through its centres (sensor frame)
            starts = (poses[k, :3, :3] @ obs.centres[seen].T).T + poses[k, :3, 3]
        rec.log("world/rays", rr.LineStrips3D(np.stack([starts, ends], 1), radii=0.002, colors=[0, 170, 90]))
        for i, _cam in enumerate(sensor.cameras):
            mine = obs.camera_index == i
            uv = obs.pixels[k, mine & seen]
            rec.log(f"image/camera_{i}/current", rr.Points2D(uv, radii=2.5, colors=[0, 170, 90]))
