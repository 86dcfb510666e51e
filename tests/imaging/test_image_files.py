"""Image and video paths that are not plain image files: FIFOs and oversized images.

A FIFO blocks OpenCV's reader in compiled code, beyond any signal: every check here runs the
reader in a thread (or a process) with a deadline, and a FIFO still waited on is released by
opening its other end, so that a failing test ends instead of hanging.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

import omniservo
from omniservo.imaging.image_files import MAX_IMAGE_PIXELS, ImageFileError, read_gray_file
from omniservo.imaging.replay import open_frames, read_reference
from omniservo.imaging.video import VideoError, iter_frames

pytestmark = pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs FIFOs (POSIX)")


def _release(fifo: Path) -> None:
    """Open the writing end of ``fifo`` and close it: a reader blocked on it sees end of file."""
    with contextlib.suppress(OSError):  # no reader waiting
        os.close(os.open(fifo, os.O_WRONLY | os.O_NONBLOCK))


def _within(seconds: float, fifo: Path, call: object) -> object:
    """``call()`` run in a thread; fails if it is still running after ``seconds``."""
    result: list[object] = []

    def work() -> None:
        try:
            result.append(call())  # type: ignore[operator]
        except Exception as exc:  # the outcome under test
            result.append(exc)

    thread = threading.Thread(target=work, daemon=True)
    thread.start()
    thread.join(seconds)
    blocked = thread.is_alive()
    while thread.is_alive():
        _release(fifo)
        thread.join(0.2)
    assert not blocked, f"still reading {fifo.name} after {seconds} s (blocked on the FIFO)"
    return result[0]


def test_a_fifo_is_refused_as_a_video_without_blocking(tmp_path: Path) -> None:
    fifo = tmp_path / "camera.mp4"
    os.mkfifo(fifo)
    outcome = _within(10.0, fifo, lambda: open_frames(fifo))
    assert isinstance(outcome, VideoError)
    assert str(outcome).startswith(f"{fifo}: not a regular file (a FIFO")


def test_a_fifo_among_the_images_of_a_directory_is_an_unreadable_frame(tmp_path: Path) -> None:
    cv2.imwrite(str(tmp_path / "f0.png"), np.full((20, 30), 99, np.uint8))
    os.mkfifo(tmp_path / "f1.png")
    frames = _within(10.0, tmp_path / "f1.png", lambda: list(iter_frames(tmp_path)))
    assert isinstance(frames, list)
    (i0, img0, _), (i1, img1, why) = frames
    assert (i0, i1) == (0, 1) and img0 is not None and img0.shape == (20, 30) and img1 is None
    assert why.startswith("f1.png: not a regular file (a FIFO")
    outcome = _within(10.0, tmp_path / "f1.png", lambda: read_reference(tmp_path / "f1.png"))
    assert isinstance(outcome, ImageFileError) and "FIFO" in str(outcome)


def test_track_on_a_fifo_exits_at_once_with_one_line(tmp_path: Path) -> None:
    fifo = tmp_path / "live.mp4"
    os.mkfifo(fifo)
    cmd = [sys.executable, "-m", "omniservo", "track", str(fifo), "--scenario", "ibvs-perspective-images"]
    env = {**os.environ, "PYTHONPATH": str(Path(omniservo.__file__).parents[1])}  # the sources under test
    proc = subprocess.Popen(cmd + ["-o", str(tmp_path / "out")], cwd=tmp_path, env=env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)  # fmt: skip
    start = time.monotonic()
    try:
        _, err = proc.communicate(timeout=300)
    except subprocess.TimeoutExpired:
        proc.kill()  # SIGINT and SIGTERM do not reach a reader blocked in the FIFO's open
        proc.communicate()
        pytest.fail(f"track still blocked on the FIFO after {time.monotonic() - start:.0f} s")
    assert proc.returncode == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "not a regular file (a FIFO" in lines[0]
    assert not (tmp_path / "out").exists()


def test_an_oversized_image_is_refused_from_its_header(tmp_path: Path) -> None:
    from PIL import Image

    side = int(MAX_IMAGE_PIXELS**0.5) + 1  # just over the limit, as a 1-bit PNG of a few kB
    path = tmp_path / "huge.png"
    Image.new("1", (side, side)).save(path)
    assert path.stat().st_size < 100_000
    start = time.perf_counter()
    with pytest.raises(ImageFileError, match=rf"{side}x{side} pixels, over the limit"):
        read_gray_file(path)
    assert time.perf_counter() - start < 1.0  # refused before decoding (decoding takes seconds)
    ((_, image, why),) = iter_frames(tmp_path)
    assert image is None and why.startswith("huge.png: image of")
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), np.arange(12, dtype=np.uint8).reshape(3, 4))
    np.testing.assert_array_equal(read_gray_file(small), np.arange(12).reshape(3, 4))


def test_a_video_of_oversized_frames_is_refused_before_reading_a_frame(tmp_path: Path, monkeypatch) -> None:
    from omniservo.imaging.video import VideoRecorder

    with VideoRecorder(tmp_path / "v.avi", fps=10, codec="FFV1") as rec:
        for k in range(3):
            rec.write(np.full((48, 64), 50 * k, np.uint8))
    assert len(list(iter_frames(tmp_path / "v.avi"))) == 3
    monkeypatch.setattr("omniservo.imaging.image_files.MAX_IMAGE_PIXELS", 64 * 48 - 1)
    with pytest.raises(VideoError, match=r"v\.avi: image of 64x48 pixels, over the limit of 3,071 pixels"):
        next(iter_frames(tmp_path / "v.avi"))
