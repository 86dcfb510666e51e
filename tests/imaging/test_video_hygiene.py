"""A video file FFmpeg cannot open: one error naming the file (with the demuxer's own reason),
nothing printed by FFmpeg on the process's descriptors."""

from __future__ import annotations

from pathlib import Path

import pytest

from omniservo.imaging.video import VideoError, iter_frames

# an MP4 header with no movie box: FFmpeg's demuxer prints "moov atom not found" itself
TRUNCATED_MP4 = b"\x00\x00\x00\x20ftypisom\x00\x00\x02\x00isomiso2avc1mp41"


def test_truncated_mp4_is_one_error_and_nothing_else(
    tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    video = tmp_path / "clip.mp4"
    video.write_bytes(TRUNCATED_MP4)
    capfd.readouterr()
    with pytest.raises(VideoError) as exc:
        next(iter_frames(video))
    native = capfd.readouterr()
    assert str(exc.value) == f"{video}: not a video OpenCV can read (moov atom not found)"
    assert native.out == "" and native.err == "", (native.out, native.err)
