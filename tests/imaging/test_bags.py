"""ROS 2 bags in (``track --bag``) and commands out (``--commands-out``).

The truth of the round trip is the simulated run itself: the frames ``omniservo run`` renders
for ``ibvs-perspective-images`` are written into bags by rosbags' own writer (lossless:
``mono8`` Image messages, or PNG CompressedImage messages), replayed through ``track --bag``,
and the twists must be the simulation's, bit for bit, with the bag's stamps to the
nanosecond. The commands file is read back by rosbags' reader (what ROS 2 tools read).
"""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from typer.testing import CliRunner

from omniservo.cli import app
from omniservo.geometry import pose_to_matrix, twist_transform
from omniservo.imaging.bags import BagError, open_bag
from omniservo.ros_types import Stamp, typestore
from omniservo.runner import simulate
from omniservo.scenarios.loader import load_scenario

rosbag2 = pytest.importorskip("rosbags.rosbag2")

runner = CliRunner()
TWIST = ["vx", "vy", "vz", "wx", "wy", "wz"]
SCENARIO = "ibvs-perspective-images"
TOPIC = "/camera/image_raw"
N = 30
T0 = 1_700_000_000_123_456_789  # ns: the stamps' origin, not a whole number of anything


def stamp_ns(k: int) -> int:
    return T0 + k * 100_000_000 + k % 3  # 0.1 s apart, plus a few ns: exact stamps are seen


class Frames:
    """A frame sink keeping the rendered frames and the reference image."""

    def __init__(self) -> None:
        self.frames: list[np.ndarray] = []
        self.ref: np.ndarray | None = None

    def reference(self, image: np.ndarray) -> None:
        self.ref = image.copy()

    def __call__(self, k: int, image: np.ndarray, measurement: object, desired: object) -> None:
        self.frames.append(image.copy())


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> tuple[list[np.ndarray], np.ndarray, Path]:
    """The rendered frames of a simulated run, its twists ``(N, 6)`` and its reference image."""
    sink = Frames()
    result = simulate(load_scenario(SCENARIO, [f"simulation.iterations={N}"]), frame_sink=sink)
    assert int(result.iterations[0]) == N == len(sink.frames)
    ref = tmp_path_factory.mktemp("ref") / "reference.png"
    assert sink.ref is not None and cv2.imwrite(str(ref), sink.ref)
    return sink.frames, result.twists[0, :N].copy(), ref


def image_message(image: np.ndarray, k: int, encoding: str = "mono8", step: int | None = None) -> object:
    T = typestore().types
    h, w = image.shape[:2]
    row = image.reshape(h, -1).view(np.uint8)
    step = row.shape[1] if step is None else step
    data = np.zeros((h, step), np.uint8)
    data[:, : row.shape[1]] = row
    return T["sensor_msgs/msg/Image"](
        header=_header(k),
        height=h,
        width=w,
        encoding=encoding,
        is_bigendian=int(image.dtype.byteorder == ">"),
        step=step,
        data=data.ravel(),
    )


def png_message(image: np.ndarray, k: int, fmt: str = "png") -> object:
    ok, png = cv2.imencode(".png", image)
    assert ok
    return typestore().types["sensor_msgs/msg/CompressedImage"](
        header=_header(k), format=fmt, data=png.ravel()
    )


def zero_twist() -> object:
    T = typestore().types
    zero = T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
    return T["geometry_msgs/msg/Twist"](linear=zero, angular=zero)


def _header(k: int) -> object:
    T = typestore().types
    ns = stamp_ns(k)
    stamp = T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
    return T["std_msgs/msg/Header"](stamp=stamp, frame_id="camera_optical")


def write_bag(folder: Path, topics: dict[str, list[object]], storage: str = "mcap") -> Path:
    """A rosbag2 folder written by rosbags with ``topics`` (name → messages, the k-th stamped
    ``stamp_ns(k)``); returns the folder."""
    plugin = rosbag2.StoragePlugin.MCAP if storage == "mcap" else rosbag2.StoragePlugin.SQLITE3
    store = typestore()
    with rosbag2.Writer(folder, version=9, storage_plugin=plugin) as writer:
        for name, messages in topics.items():
            conn = writer.add_connection(name, messages[0].__msgtype__, typestore=store)
            for k, msg in enumerate(messages):
                writer.write(conn, stamp_ns(k), store.serialize_cdr(msg, conn.msgtype))
    return folder


def read_commands(path: Path) -> dict[str, list[tuple[int, object]]]:
    """Every message of the file by topic, as (log time, message), with rosbags' reader."""
    store = typestore()
    out: dict[str, list[tuple[int, object]]] = {}
    with rosbag2.Reader(path) as reader:
        for conn, t, raw in reader.messages():
            out.setdefault(conn.topic, []).append((t, store.deserialize_cdr(raw, conn.msgtype)))
    return out


def twists_of(messages: list[tuple[int, object]]) -> np.ndarray:
    return np.array(
        [[m.twist.linear.x, m.twist.linear.y, m.twist.linear.z, m.twist.angular.x, m.twist.angular.y,
          m.twist.angular.z] for _, m in messages]
    )  # fmt: skip


def track(bag: Path, out: Path, *extra: str) -> object:
    args = ["track", "--bag", str(bag), "--scenario", SCENARIO, "--out", str(out), "-q", *extra]
    return runner.invoke(app, args)


def error_lines(output: str) -> list[str]:
    return [line for line in output.splitlines() if line.startswith("error:")]


# --------------------------------------------------------------------------- the round trip
@pytest.mark.parametrize("case", ["mcap-file", "sqlite-folder", "mcap-folder-png"])
def test_a_bag_of_the_rendered_frames_replays_the_simulated_twists_exactly(case, recorded, tmp_path):
    frames, twists, ref = recorded
    storage = "sqlite" if case.startswith("sqlite") else "mcap"
    make = png_message if case.endswith("png") else image_message
    bag = write_bag(tmp_path / "bag", {TOPIC: [make(f, k) for k, f in enumerate(frames)]}, storage)
    source = bag / "bag.mcap" if case == "mcap-file" else bag
    cmd = tmp_path / "commands.mcap"
    res = track(
        source, tmp_path / "trk", "--topic", TOPIC, "--reference", str(ref), "--commands-out", str(cmd)
    )
    assert res.exit_code == 0, res.output
    rows = list(csv.DictReader((tmp_path / "trk" / "twists.csv").open()))
    assert len(rows) == N and {r["state"] for r in rows} == {"running"}
    replayed = np.array([[float(r[k]) for k in TWIST] for r in rows])
    assert np.array_equal(replayed, twists)  # bit for bit
    assert [r["stamp"] for r in rows] == [
        f"{stamp_ns(k) // 10**9}.{stamp_ns(k) % 10**9:09d}" for k in range(N)
    ]
    # the commands, read back by rosbags: the same twists, stamped with the frames' stamps
    out = read_commands(cmd)
    assert set(out) == {"/omniservo/twist"}  # no robot: no end-effector twist, no joints
    msgs = out["/omniservo/twist"]
    assert np.array_equal(twists_of(msgs), twists)
    assert [t for t, _ in msgs] == [stamp_ns(k) for k in range(N)]
    assert [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _, m in msgs] == [
        stamp_ns(k) for k in range(N)
    ]


def test_the_only_image_topic_is_found_and_commands_can_be_staged_in_the_folder(recorded, tmp_path):
    frames, twists, ref = recorded
    cmd_vel = [zero_twist() for _ in range(3)]
    bag = write_bag(
        tmp_path / "bag",
        {TOPIC: [image_message(f, k) for k, f in enumerate(frames[:5])], "/cmd_vel": cmd_vel},
    )
    out = tmp_path / "trk"
    res = track(bag, out, "--reference", str(ref), "--commands-out", str(out / "commands.mcap"),
                "--twist-topic", "/robot/camera_twist")  # fmt: skip
    assert res.exit_code == 0, res.output
    msgs = read_commands(out / "commands.mcap")["/robot/camera_twist"]
    assert np.array_equal(twists_of(msgs), twists[:5])
    res = track(bag, tmp_path / "t2", "--commands-out", str(tmp_path / "c.mcap"), "--twist-topic", "no slash")
    assert res.exit_code == 2 and "--twist-topic" in res.output and not (tmp_path / "t2").exists()


def test_an_mcap_file_of_another_writer_with_zstd_chunks_replays_the_same(recorded, tmp_path):
    """The mcap package's own ROS 2 writer (its CDR encoder, zstd-compressed chunks by default,
    as ``ros2 bag record`` and Foxglove write MCAP): the same twists; cut short, the frames
    before the cut."""
    mcap_ros2 = pytest.importorskip("mcap_ros2.writer")
    frames, twists, ref = recorded
    path = tmp_path / "other.mcap"
    msgdef, _ = typestore().generate_msgdef("sensor_msgs/msg/Image", ros_version=2)
    with path.open("wb") as fh:
        writer = mcap_ros2.Writer(fh, chunk_size=400_000)
        schema = writer.register_msgdef("sensor_msgs/msg/Image", msgdef)
        for k, f in enumerate(frames):
            ns = stamp_ns(k)
            header = {"stamp": {"sec": ns // 10**9, "nanosec": ns % 10**9}, "frame_id": "camera_optical"}
            msg = {"header": header, "height": 480, "width": 640, "encoding": "mono8", "is_bigendian": 0,
                   "step": 640, "data": f.tobytes()}  # fmt: skip
            writer.write_message(TOPIC, schema, msg, log_time=ns)
        writer.finish()
    res = track(path, tmp_path / "trk", "--reference", str(ref))
    assert res.exit_code == 0, res.output
    rows = list(csv.DictReader((tmp_path / "trk" / "twists.csv").open()))
    assert np.array_equal(np.array([[float(r[k]) for k in TWIST] for r in rows]), twists)
    whole = path.read_bytes()
    (tmp_path / "cut.mcap").write_bytes(whole[: len(whole) * 2 // 3])
    got = []
    with pytest.raises(BagError, match="ends early"):
        for i, image, _, stamp in open_bag(tmp_path / "cut.mcap"):
            assert image is not None and stamp.ns == stamp_ns(i)
            np.testing.assert_array_equal(image, frames[i])
            got.append(i)
    assert 0 < len(got) < N and got == list(range(len(got)))


# --------------------------------------------------------------------------- bad bags
def test_a_bag_cut_short_keeps_the_frames_before_the_cut_then_fails_in_one_line(recorded, tmp_path):
    frames, twists, ref = recorded
    bag = write_bag(tmp_path / "bag", {TOPIC: [image_message(f, k) for k, f in enumerate(frames)]})
    whole = (bag / "bag.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(whole[: len(whole) // 2])
    cmd = tmp_path / "commands.mcap"
    res = track(cut, tmp_path / "trk", "--reference", str(ref), "--commands-out", str(cmd))
    assert res.exit_code == 2, res.output
    (line,) = error_lines(res.output)
    assert "cut.mcap" in line and TOPIC in line and "ends early" in line and "partial results kept" in line
    rows = list(csv.DictReader((tmp_path / "trk" / "partial" / "twists.csv").open()))
    n = len(rows)
    assert 0 < n < N  # the frames before the cut, none after
    assert np.array_equal(np.array([[float(r[k]) for k in TWIST] for r in rows]), twists[:n])
    assert np.array_equal(twists_of(read_commands(cmd)["/omniservo/twist"]), twists[:n])  # nothing lost
    (tmp_path / "head.mcap").write_bytes(whole[:1000])  # cut before its first message
    res = track(tmp_path / "head.mcap", tmp_path / "t1")
    assert res.exit_code == 2 and "before any message" in error_lines(res.output)[0]
    # an SQLite bag cut short cannot be opened at all: one line, nothing written
    sql = write_bag(
        tmp_path / "sql", {TOPIC: [image_message(f, k) for k, f in enumerate(frames[:4])]}, "sqlite"
    )
    data = (sql / "sql.db3").read_bytes()
    (tmp_path / "cut.db3").write_bytes(data[: len(data) // 2])
    res = track(tmp_path / "cut.db3", tmp_path / "t2")
    assert res.exit_code == 2 and len(error_lines(res.output)) == 1 and "cut.db3" in res.output
    assert not (tmp_path / "t2").exists()


def test_foreign_files_missing_and_wrong_topics_and_encodings_are_one_line_errors(recorded, tmp_path):
    frames, _, _ = recorded
    (tmp_path / "notes.mcap").write_text("not a bag\n")
    _, png = cv2.imencode(".png", frames[0])
    (tmp_path / "frame.png").write_bytes(png.tobytes())
    (tmp_path / "frame.mcap").write_bytes(png.tobytes())
    (tmp_path / "empty").mkdir()
    bag = write_bag(
        tmp_path / "bag",
        {
            TOPIC: [image_message(frames[0], 0)],
            "/cmd_vel": [zero_twist()],
            "/yuv": [image_message(np.zeros((480, 1280), np.uint8), 0, encoding="yuv422")],
            "/depth": [png_message(frames[0], 0, fmt="16UC1; compressedDepth")],
        },
    )
    cases = [
        (tmp_path / "notes.mcap", [], ["notes.mcap", "not an MCAP file"]),
        (tmp_path / "frame.mcap", [], ["frame.mcap", "not an MCAP file"]),
        (tmp_path / "frame.png", [], ["frame.png", "expected an MCAP (.mcap) or SQLite (.db3) file"]),
        (tmp_path / "missing.mcap", [], ["missing.mcap", "no such file"]),
        (tmp_path / "empty", [], ["empty", "no metadata.yaml"]),
        (bag, [], ["bag", "--topic", "3 image topics", TOPIC, "/yuv (Image, 1 messages)", "/depth (Compr"]),
        (bag, ["--topic", "/nope"], ["no topic /nope", f"{TOPIC} (Image, 1 messages)", "expected a topic"]),
        (
            bag,
            ["--topic", "/cmd_vel"],
            ["/cmd_vel", "geometry_msgs/msg/Twist", "expected sensor_msgs/msg/Image"],
        ),
        (bag, ["--topic", "/yuv"], ["/yuv", "'yuv422' is not supported", "expected mono8"]),
        (bag, ["--topic", "/depth"], ["/depth", "compressedDepth", "expected jpeg or png"]),
    ]
    for i, (path, extra, expected) in enumerate(cases):
        out = tmp_path / f"o{i}"
        res = track(path, out, *extra)
        assert res.exit_code == 2, (path, extra, res.output)
        (line,) = error_lines(res.output)
        assert "Traceback" not in res.output
        for text in expected:
            assert text in line, (text, line)
        assert not out.exists()  # refused before any output
    res = runner.invoke(app, ["track", str(tmp_path / "v.mp4"), "--bag", str(bag), "--scenario", SCENARIO])
    assert res.exit_code == 2 and "not both" in res.output


# --------------------------------------------------------------------------- decoding
def test_raw_and_compressed_encodings_decode_to_opencvs_grey(tmp_path):
    rng = np.random.default_rng(3)
    bgr = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
    bgra = rng.integers(0, 256, (48, 64, 4), dtype=np.uint8)
    deep = rng.integers(0, 65536, (48, 64), dtype=np.uint16)
    grey = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
    truth = {
        "/bgr8": (image_message(bgr, 0, "bgr8", step=64 * 3 + 8), grey),  # padded rows
        "/rgb8": (image_message(bgr[..., ::-1].copy(), 0, "rgb8"), grey),
        "/bgra8": (image_message(bgra, 0, "bgra8"), cv2.cvtColor(bgra, cv2.COLOR_BGRA2GRAY)),
        "/rgba8": (image_message(bgra, 0, "rgba8"), cv2.cvtColor(bgra, cv2.COLOR_RGBA2GRAY)),
        "/mono16le": (image_message(deep.astype("<u2"), 0, "mono16"), (deep >> 8).astype(np.uint8)),
        "/mono16be": (image_message(deep.astype(">u2"), 0, "mono16"), (deep >> 8).astype(np.uint8)),
        "/png-colour": (png_message(bgr, 0), grey),
        "/png16": (png_message(deep, 0, "mono16; png compressed mono16"), (deep >> 8).astype(np.uint8)),
    }
    bag = write_bag(tmp_path / "bag", {name: [msg] for name, (msg, _) in truth.items()})
    for name, (_, expected) in truth.items():
        ((i, image, what, stamp),) = list(open_bag(bag, name))
        assert i == 0 and stamp == Stamp.from_ns(stamp_ns(0)) and what == f"stamp {stamp.text()}"
        assert image is not None and image.dtype == np.uint8
        np.testing.assert_array_equal(image, expected, err_msg=name)
    # a corrupt frame is reported and skipped, the next one decodes
    T = typestore().types
    broken = T["sensor_msgs/msg/CompressedImage"](
        header=_header(1), format="jpeg", data=np.arange(50, dtype=np.uint8)
    )
    short = image_message(grey, 2)
    short.data = short.data[:100]
    bag2 = write_bag(
        tmp_path / "bag2", {"/c": [png_message(grey, 0), broken, png_message(grey, 2)], "/short": [short]}
    )
    got = list(open_bag(bag2, "/c"))
    assert [g[1] is None for g in got] == [False, True, False] and "cannot decode as jpeg" in got[1][2]
    ((_, image, what, _),) = list(open_bag(bag2, "/short"))
    assert image is None and "100 bytes of data" in what
    with pytest.raises(BagError, match="no topic /x"):
        open_bag(bag2, "/x")


@given(st.integers(min_value=-(2**62), max_value=2**62))
def test_stamps_are_exact_nanoseconds(ns: int) -> None:
    s = Stamp.from_ns(ns)
    assert 0 <= s.nanosec < 10**9 and s.ns == ns
    from decimal import Decimal

    assert Decimal(s.text()) * 10**9 == ns


# --------------------------------------------------------------------------- run --commands-out
def test_run_writes_its_twists_stamped_by_iteration(tmp_path):
    cmd = tmp_path / "run.mcap"
    out = tmp_path / "run"
    res = runner.invoke(app, ["run", "ibvs-perspective", "-o", str(out), "-q", "--no-plots",
                              "-s", "simulation.iterations=20", "--commands-out", str(cmd)])  # fmt: skip
    assert res.exit_code == 3, res.output
    rows = list(csv.DictReader((out / "trajectory.csv").open()))
    msgs = read_commands(cmd)["/omniservo/twist"]
    assert np.array_equal(twists_of(msgs), np.array([[float(r[k]) for k in TWIST] for r in rows]))
    dt = load_scenario("ibvs-perspective").simulation.dt
    assert [t for t, _ in msgs] == [round(k * dt * 1e9) for k in range(20)]


def test_a_robot_run_writes_the_end_effector_twist_and_the_joint_velocities(tmp_path):
    pytest.importorskip("pinocchio")
    name = "robot-panda-joint-limits"
    mount = ["robot.mount.t=[0.0, 0.02, 0.1]", "robot.mount.thetau=[0.0, 0.0, 0.7853981633974483]"]
    sets = ["simulation.iterations=4", *mount]
    cmd = tmp_path / "robot.mcap"
    args = ["run", name, "-o", str(tmp_path / "r"), "-q", "--no-plots", "--commands-out", str(cmd)]
    res = runner.invoke(app, [*args, *(a for s in sets for a in ("-s", s))])
    assert res.exit_code in (0, 3), res.output
    truth = simulate(load_scenario(name, sets))
    n = int(truth.iterations[0])
    out = read_commands(cmd)
    assert set(out) == {"/omniservo/twist", "/omniservo/twist_ee", "/omniservo/joint_velocity"}
    twist = twists_of(out["/omniservo/twist"])
    assert np.array_equal(twist, truth.twists[0, :n])
    eMc = pose_to_matrix([0.0, 0.02, 0.1, 0.0, 0.0, np.pi / 4])
    np.testing.assert_allclose(
        twists_of(out["/omniservo/twist_ee"]), twist @ twist_transform(eMc).T, atol=1e-15
    )
    joints = [m for _, m in out["/omniservo/joint_velocity"]]
    assert all(list(m.name) == [f"panda_joint{j}" for j in range(1, 8)] for m in joints)
    assert np.array_equal(np.array([m.velocity for m in joints]), truth.joint_velocities[0, :n])
    assert np.array_equal(np.array([m.position for m in joints]), truth.joints[0, :n])


def test_omniservo_imports_without_the_ros_extra_and_says_which_to_install(tmp_path):
    (tmp_path / "x.mcap").write_bytes(b"\x89MCAP0\r\n" + b"\0" * 64)
    code = (
        "import sys; sys.modules['rosbags'] = None; sys.modules['mcap'] = None\n"
        "import omniservo, omniservo.imaging.bags, omniservo.ros_output\n"
        "from omniservo.cli import main\n"
        f"sys.argv = ['omniservo', 'track', '--bag', {str(tmp_path / 'x.mcap')!r},"
        f" '--scenario', {SCENARIO!r}]\n"
        "main()\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path)
    assert res.returncode == 2, res.stderr
    assert "omniservo[ros]" in res.stderr and "rosbags" in res.stderr and "Traceback" not in res.stderr
