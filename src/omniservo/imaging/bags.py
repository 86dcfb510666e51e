"""Camera frames from a ROS 2 bag (rosbag2): ``sensor_msgs/msg/Image`` or ``CompressedImage`` messages.

:func:`open_bag` reads the image topic of a bag — an MCAP file, an SQLite ``.db3`` file, or
a bag directory with its ``metadata.yaml`` (MCAP or SQLite storage) — and yields its frames
as :data:`StampedFrame`: the frame's index, the grey image, a one-line description and the
message's ``header.stamp``, in the bag's order. Raw images in ``mono8``, ``bgr8``, ``rgb8``,
``bgra8``, ``rgba8`` or ``mono16`` (its high byte) are converted to grey exactly as OpenCV's
``cvtColor`` does; compressed ones in JPEG or PNG are decoded by ``cv2.imdecode``.

Bags are opened and their messages decoded by ``rosbags``. A recording that stopped before
its recorder closed it (a crash, a full disk, a file cut short in a copy) is an MCAP file
without its summary and footer, which rosbags refuses outright; its messages up to the cut
are then read by the ``mcap`` package's record-by-record reader, made for such files: the
frames before the cut are yielded, then :class:`BagError` says where the bag ends (nothing
read is lost). Both are the optional dependencies of the ``ros`` extra.

Every problem is one :class:`BagError` line naming the file, the topic and what was
expected: a missing or foreign file, a missing topic (with the image topics that exist), a
topic of another type, an unsupported encoding. A single frame whose data cannot be
decoded (a corrupt JPEG, a size that does not match its data) is yielded as unreadable
(None and the reason), as an unreadable image of a directory is.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import cv2
import numpy as np
from numpy.typing import NDArray

from omniservo.errors import OmniservoError
from omniservo.imaging.image_files import file_problem, too_large
from omniservo.imaging.video import Frame
from omniservo.ros_types import Stamp, missing_extra, typestore

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
IMAGE_TYPES = (IMAGE, COMPRESSED)
"""The message types read as camera frames."""

ENCODINGS = {"mono8": 1, "8UC1": 1, "bgr8": 3, "rgb8": 3, "bgra8": 4, "rgba8": 4, "mono16": 1}
"""The raw ``Image`` encodings read, with their number of channels (``mono16``: 2 bytes)."""

_TO_GREY = {
    "bgr8": cv2.COLOR_BGR2GRAY,
    "rgb8": cv2.COLOR_RGB2GRAY,
    "bgra8": cv2.COLOR_BGRA2GRAY,
    "rgba8": cv2.COLOR_RGBA2GRAY,
}
_MCAP_MAGIC = b"\x89MCAP0\r\n"

StampedFrame = tuple[int, NDArray[np.uint8] | None, str, Stamp]
"""One frame of a bag: 0-based index, grey image ``(H, W) uint8`` (None: unreadable),
description (its stamp, or why it is unreadable), ``header.stamp``."""


class BagError(OmniservoError, OSError):
    """A bag, or its image topic, that cannot be read; the message names the file and the topic."""


class _UnreadableError(Exception):
    """One frame's data cannot be decoded (the frame is reported, the replay goes on)."""


@dataclass(frozen=True)
class BagTopic:
    """A topic of a bag: its ``name``, message type ``msgtype`` and number of messages ``count``."""

    name: str
    msgtype: str
    count: int

    def label(self) -> str:
        return f"{self.name} ({self.msgtype}, {self.count} messages)"


@dataclass
class _Source:
    """An opened bag: its topics, and ``messages(topic)`` yielding the raw CDR data of a
    topic's messages in order (raising :class:`BagError` where the bag ends early)."""

    topics: list[BagTopic]
    messages: Callable[[str], Iterator[bytes]]
    close: Callable[[], None]


def open_bag(path: str | Path, topic: str | None = None) -> Iterator[StampedFrame]:
    """The frames of the image topic ``topic`` of the bag at ``path`` (module docstring); with
    ``topic=None`` the bag's only image topic. The bag is opened, the topic checked and its
    first frame decoded before this returns, so that a bad bag fails here, before any output
    exists. Raises :class:`BagError` (one line naming the file, the topic and what was
    expected), or :class:`~omniservo.ros_types.RosExtraError` without the ``ros`` extra."""
    p = Path(path)
    source = _open_source(p)
    try:
        name, msgtype = _choose_topic(p, source.topics, topic)
        frames = _frames(p, source, name, msgtype)
        first = next(frames, None)
    except BaseException:
        source.close()
        raise
    if first is None:
        source.close()
        raise BagError(f"{p}: topic {name}: no message could be read")
    return itertools.chain([first], frames)


def track_frames(
    video: Path | None, bag: Path | None, topic: str | None
) -> Iterator[Frame] | Iterator[StampedFrame]:
    """The frames ``omniservo track`` reads: of the video file or image directory ``video``
    (:func:`~omniservo.imaging.replay.open_frames`), or of the image ``topic`` of ``bag``
    (:func:`open_bag`); exactly one of them. Raises :class:`OmniservoError` naming the
    argument or the file."""
    if (video is None) == (bag is None):
        both = ", not both" if video is not None else ""
        raise OmniservoError(f"track: give a video (or a directory of images) or --bag FILE{both}")
    if bag is None:
        if topic is not None:
            raise OmniservoError("--topic: names a topic of the --bag; a video has none")
        from omniservo.imaging.replay import open_frames

        assert video is not None
        return open_frames(video)
    return open_bag(bag, topic)


# ------------------------------------------------------------------------ opening
def _open_source(p: Path) -> _Source:
    if not p.exists():
        raise BagError(f"{p}: no such file or directory")
    if p.is_dir():
        if not (p / "metadata.yaml").is_file():
            raise BagError(f"{p}: not a rosbag2 bag directory (no metadata.yaml in it)")
    else:
        problem = file_problem(p)  # never open a FIFO: its reader would block
        if problem is not None:
            raise BagError(f"{p}: {problem}")
        if p.suffix not in (".mcap", ".db3"):
            raise BagError(
                f"{p}: not a ROS 2 bag: expected an MCAP (.mcap) or SQLite (.db3) file, "
                "or a bag directory with a metadata.yaml"
            )
        if p.suffix == ".mcap" and _head(p) != _MCAP_MAGIC:
            raise BagError(f"{p}: not an MCAP file (it does not start with the MCAP magic bytes)")
    try:
        from rosbags.rosbag2 import Reader, ReaderError
    except ImportError:
        raise missing_extra("--bag", "rosbags") from None
    try:
        reader = Reader(p)
        reader.open()
    except (ReaderError, OSError) as exc:
        text = str(exc)
        storage = _mcap_storage(p)
        if storage is not None and ("end magic" in text or "footer" in text or "summary" in text):
            return _salvage(p, storage)
        if "malformed" in text:
            raise BagError(f"{p}: a damaged SQLite database (cut short?): the bag cannot be read") from None
        if "not a database" in text:
            raise BagError(f"{p}: not an SQLite bag (the file is not a database)") from None
        raise BagError(f"{p}: cannot read the bag ({_clean(text)})") from None
    topics = [BagTopic(name, info.msgtype or "?", info.msgcount) for name, info in reader.topics.items()]

    def messages(name: str) -> Iterator[bytes]:
        connections = [c for c in reader.connections if c.topic == name]
        try:
            for _, _, raw in reader.messages(connections=connections):
                yield raw
        except Exception as exc:  # rosbags' or its storage layer's error on a damaged file
            raise BagError(
                f"{p}: topic {name}: the bag cannot be read further ({_clean(str(exc))})"
            ) from None

    closed: list[bool] = []

    def close() -> None:
        if not closed:
            closed.append(True)
            reader.close()

    return _Source(topics, messages, close)


def _head(p: Path) -> bytes:
    try:
        with p.open("rb") as fh:
            return fh.read(len(_MCAP_MAGIC))
    except OSError as exc:
        raise BagError(f"{p}: cannot be read ({exc.strerror or exc})") from None


def _mcap_storage(p: Path) -> Path | None:
    """The MCAP file holding the messages of the bag ``p`` (the file, or a directory's only
    ``.mcap``), or None."""
    if p.is_file():
        return p if p.suffix == ".mcap" else None
    files = sorted(p.glob("*.mcap"))
    return files[0] if len(files) == 1 else None


def _clean(text: str) -> str:
    return " ".join(text.split()).rstrip(".")


def _salvage(p: Path, storage: Path) -> _Source:
    """The messages of an MCAP file that ends early, read record by record up to the cut."""
    try:
        from mcap.records import Channel, Message, Schema
        from mcap.stream_reader import StreamReader
    except ImportError:
        raise missing_extra("--bag (an MCAP file that ends early)", "mcap") from None

    def records() -> Iterator[object]:
        """The file's records, then one ``Exception`` where reading stopped (None at a clean end)."""
        with storage.open("rb") as fh:
            try:
                yield from StreamReader(fh, skip_magic=False).records
                yield None
            except Exception as exc:  # the cut: a record or a chunk ends before its length
                yield exc

    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}  # id → (topic, message type)
    counts: dict[int, int] = {}
    for rec in records():
        if isinstance(rec, Schema):
            schemas[rec.id] = rec.name
        elif isinstance(rec, Channel):
            channels[rec.id] = (rec.topic, schemas.get(rec.schema_id, "?"))
        elif isinstance(rec, Message):
            counts[rec.channel_id] = counts.get(rec.channel_id, 0) + 1
    topics = [BagTopic(t, m, counts.get(i, 0)) for i, (t, m) in channels.items()]
    if not counts:
        raise BagError(
            f"{p}: the bag ends early, before any message it holds could be read (cut short, or its "
            "recorder did not close it: no MCAP summary and footer)"
        )

    def messages(name: str) -> Iterator[bytes]:
        ids = {i for i, (t, _) in channels.items() if t == name}
        n = 0
        for rec in records():
            if isinstance(rec, Message) and rec.channel_id in ids:
                n += 1
                yield rec.data
            elif rec is None:
                return
            elif isinstance(rec, Exception):
                raise BagError(
                    f"{p}: topic {name}: the bag ends early after {n} messages (cut short, or its "
                    "recorder did not close it: no MCAP summary and footer); the frames before were read"
                )

    return _Source(topics, messages, lambda: None)


def _choose_topic(p: Path, topics: list[BagTopic], topic: str | None) -> tuple[str, str]:
    """The topic to read, and its message type; or the one-line error listing the image topics."""
    images = [t for t in topics if t.msgtype in IMAGE_TYPES]
    # the image topics, with the short name of their type (Image, CompressedImage)
    listed = ", ".join(f"{t.name} ({t.msgtype.rsplit('/', 1)[-1]}, {t.count} messages)" for t in images)
    expected = f"{IMAGE} or {COMPRESSED}"
    if topic is None:
        if not images:
            others = ", ".join(t.label() for t in topics) or "none"
            raise BagError(f"{p}: no topic of {expected} messages; topics: {others}")
        if len(images) > 1:
            raise BagError(f"{p}: choose the image topic with --topic; {len(images)} image topics: {listed}")
        return images[0].name, images[0].msgtype
    found = [t for t in topics if t.name == topic]
    if not found:
        raise BagError(
            f"{p}: no topic {topic}; image topics: {listed or 'none'} (expected a topic of {expected})"
        )
    if found[0].msgtype not in IMAGE_TYPES:
        raise BagError(f"{p}: topic {topic} holds {found[0].msgtype} messages, expected {expected}")
    if found[0].count == 0:
        raise BagError(f"{p}: topic {topic} has no messages")
    return topic, found[0].msgtype


# ------------------------------------------------------------------------ decoding
def _frames(p: Path, source: _Source, topic: str, msgtype: str) -> Iterator[StampedFrame]:
    store = typestore()
    decode = _raw_image if msgtype == IMAGE else _compressed_image
    try:
        for i, raw in enumerate(source.messages(topic)):
            try:
                msg = cast(Any, store.deserialize_cdr(raw, msgtype))
            except Exception as exc:  # damaged data: rosbags' deserialiser raises what it meets
                raise BagError(
                    f"{p}: topic {topic}: message {i} cannot be decoded as {msgtype} ({type(exc).__name__})"
                ) from None
            stamp = Stamp(int(msg.header.stamp.sec), int(msg.header.stamp.nanosec))
            try:
                image = decode(p, topic, msg)
            except _UnreadableError as exc:
                yield i, None, f"stamp {stamp.text()}: {exc}", stamp
                continue
            yield i, image, f"stamp {stamp.text()}", stamp
    finally:
        source.close()


def _raw_image(p: Path, topic: str, msg: Any) -> NDArray[np.uint8]:
    """A ``sensor_msgs/msg/Image`` as a grey image ``(height, width) uint8``."""
    encoding = str(msg.encoding)
    if encoding not in ENCODINGS:
        raise BagError(
            f"{p}: topic {topic}: image encoding {encoding!r} is not supported "
            f"(expected {', '.join(ENCODINGS)})"
        )
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    channels, depth = ENCODINGS[encoding], 2 if encoding == "mono16" else 1
    if h <= 0 or w <= 0:
        raise _UnreadableError(f"an image of {w}x{h} pixels")
    if (problem := too_large(w, h)) is not None:
        raise _UnreadableError(problem)
    row = w * channels * depth
    data = np.asarray(msg.data, dtype=np.uint8)
    if step < row or data.size < step * h:
        raise _UnreadableError(
            f"{encoding} {w}x{h} image with step {step} and {data.size} bytes of data "
            f"(expected step >= {row} and step x height bytes)"
        )
    rows = data[: step * h].reshape(h, step)[:, :row]
    if depth == 2:
        order = ">u2" if msg.is_bigendian else "<u2"
        pixels = cast(NDArray[np.uint16], np.ascontiguousarray(rows).view(order))
        return (pixels >> 8).astype(np.uint8)  # the high byte of each 16-bit pixel
    if channels == 1:
        return np.ascontiguousarray(rows)
    image = np.ascontiguousarray(rows).reshape(h, w, channels)
    return cast(NDArray[np.uint8], cv2.cvtColor(image, _TO_GREY[encoding]))


def _compressed_image(p: Path, topic: str, msg: Any) -> NDArray[np.uint8]:
    """A ``sensor_msgs/msg/CompressedImage`` (JPEG or PNG) as a grey image ``(H, W) uint8``."""
    fmt = str(msg.format)
    kind = fmt.lower()
    if "compresseddepth" in kind or not any(k in kind for k in ("jpeg", "jpg", "png")):
        raise BagError(
            f"{p}: topic {topic}: compressed format {fmt!r} is not supported (expected jpeg or png)"
        )
    data = np.asarray(msg.data, dtype=np.uint8)
    image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if image is None:
        raise _UnreadableError(f"{len(data)} bytes that OpenCV cannot decode as {fmt}")
    if image.dtype == np.uint16:  # a 16-bit PNG: its high byte, as for mono16
        image = (cast(NDArray[np.uint16], image) >> 8).astype(np.uint8)
    if image.ndim == 3:
        code = cv2.COLOR_BGRA2GRAY if image.shape[2] == 4 else cv2.COLOR_BGR2GRAY
        image = cv2.cvtColor(image, code)
    return cast(NDArray[np.uint8], image)
