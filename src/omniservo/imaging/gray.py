"""An image as the detectors read it: a contiguous 8-bit grayscale array of the camera's size,
and the error raised for an image or an option that cannot be used for measuring."""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from omniservo.cameras.unified import UnifiedCamera
from omniservo.errors import OmniservoError

__all__ = ["TrackError", "as_gray"]


class TrackError(OmniservoError, ValueError):
    """An image or an option cannot be used for measuring (wrong size, unsupported target)."""


def as_gray(image: ArrayLike, camera: UnifiedCamera | None = None) -> NDArray[np.uint8]:
    """``image`` as a contiguous ``uint8 (h, w)`` array: 3- or 4-channel images (BGR, BGRA) are
    converted, other dtypes are rejected; with a sized ``camera``, the size must match."""
    img = np.asarray(image)
    if img.dtype != np.uint8:
        raise TrackError(f"image: expected 8-bit pixels (uint8), got {img.dtype}")
    if img.ndim == 3 and img.shape[2] in (3, 4):
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY if img.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    elif img.ndim == 3 and img.shape[2] == 1:
        img = img[..., 0]
    if img.ndim != 2 or min(img.shape) == 0:
        raise TrackError(f"image: expected a non-empty grayscale or colour image, got shape {img.shape}")
    if camera is not None and camera.width is not None and camera.height is not None:
        rows, cols = camera.height, camera.width
        if img.shape != (rows, cols):
            raise TrackError(
                f"image: expected {rows}x{cols} pixels (rows x columns) for this camera, "
                f"got {img.shape[0]}x{img.shape[1]}"
            )
    return np.ascontiguousarray(img)
