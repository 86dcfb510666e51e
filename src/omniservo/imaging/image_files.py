"""Opening image and video files safely: regular files only, and a bounded size known before decoding.

Two things a path given on the command line can do to a reader, and what this module does
about them:

- a FIFO (named pipe), a socket or a device blocks OpenCV's reader in its ``open`` until some
  writer appears, inside compiled code where neither SIGINT nor SIGTERM can interrupt it:
  :func:`file_problem` tells them apart from regular files by ``stat`` alone, without opening;
- a small compressed file can hold a huge image (a 0.9 MB PNG of 30000 × 30000 pixels takes a
  minute to decode, then fails for memory): :func:`image_size` reads the image's size from its
  header (Pillow's lazy open decodes no pixel), and :func:`read_gray_file` refuses images of
  more than :data:`MAX_IMAGE_PIXELS` pixels before decoding them.

Files Pillow cannot identify (formats only OpenCV reads) are left to ``cv2.imread``, which
applies its own limit (``OPENCV_IO_MAX_IMAGE_PIXELS``, 2^30 pixels by default).
"""

from __future__ import annotations

import stat
import warnings
from pathlib import Path
from typing import cast

import cv2
import numpy as np
from numpy.typing import NDArray

from omniservo.errors import OmniservoError

__all__ = [
    "MAX_IMAGE_PIXELS",
    "ImageFileError",
    "file_problem",
    "image_size",
    "read_gray_file",
    "too_large",
]

MAX_IMAGE_PIXELS = 100_000_000
"""Largest image read (pixels, width × height): ten times an 8K frame, far above any camera a
servo loop runs on, and about 100 MB once decoded to grey."""


class ImageFileError(OmniservoError, OSError):
    """An image or video file that cannot be read; the message names the path."""

    def __init__(self, path: Path, reason: str) -> None:
        super().__init__(f"{path}: {reason}")
        self.path = path
        self.reason = reason


def file_problem(path: Path) -> str | None:
    """Why ``path`` cannot be read as an image or video file, or None for a regular file (a
    symbolic link is followed). Never opens the file: opening a FIFO blocks."""
    try:
        mode = path.stat().st_mode
    except FileNotFoundError:
        return "no such file"
    except OSError as exc:
        return f"cannot be examined ({exc.strerror or exc})"
    if stat.S_ISREG(mode):
        return None
    if stat.S_ISDIR(mode):
        return "a directory, not a file"
    kind = "a FIFO (named pipe)" if stat.S_ISFIFO(mode) else "a socket" if stat.S_ISSOCK(mode) else "a device"
    return f"not a regular file ({kind}); save the images or the video to a file first"


def too_large(width: int, height: int) -> str | None:
    """The reason an image of ``width × height`` pixels is refused, or None when it is not."""
    if width * height <= MAX_IMAGE_PIXELS:
        return None
    return f"image of {width}x{height} pixels, over the limit of {MAX_IMAGE_PIXELS:,} pixels"


def image_size(path: Path) -> tuple[int, int] | None:
    """``(width, height)`` of the image file at ``path`` read from its header, without decoding
    its pixels; None when Pillow does not recognise the file. Raises :class:`ImageFileError`
    for an image so large that Pillow refuses to open it."""
    from PIL import Image, UnidentifiedImageError

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)
            with Image.open(path) as im:
                width, height = im.size
    except Image.DecompressionBombError:
        raise ImageFileError(path, f"image larger than the limit of {MAX_IMAGE_PIXELS:,} pixels") from None
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError):
        return None  # not an image Pillow knows (SyntaxError: how Pillow reports some bad headers)
    return int(width), int(height)


def read_gray_file(path: str | Path) -> NDArray[np.uint8]:
    """The image file at ``path`` in grey ``(height, width) uint8``.

    Raises :class:`ImageFileError` (its ``reason`` without the path) for a path that is not a
    regular file (:func:`file_problem`), an image of more than :data:`MAX_IMAGE_PIXELS` pixels
    (refused from its header, before decoding) or a file OpenCV cannot read.
    """
    path = Path(path)
    problem = file_problem(path)
    if problem is not None:
        raise ImageFileError(path, problem)
    size = image_size(path)
    if size is not None and (problem := too_large(*size)) is not None:
        raise ImageFileError(path, problem)
    try:
        image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    except cv2.error:
        image = None
    if image is None or image.size == 0:
        raise ImageFileError(path, "not an image OpenCV can read")
    return cast(NDArray[np.uint8], image)  # IMREAD_GRAYSCALE reads 8 bits; the stubs cannot say so
