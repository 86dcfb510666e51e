"""How large a checkerboard can be: bounds checked before any corner array is allocated.

A board of ``rows × cols`` inner corners has ``(rows + 1) × (cols + 1)`` squares, and OpenCV's
detectors find no square of under :data:`MIN_SQUARE_PX` pixels a side, so a board that could
appear in an image of ``width × height`` pixels has at most ``width · height /
MIN_SQUARE_PX²`` squares, whatever its tilt or the camera's distortion. Without that bound a
mistyped ``--rows 100000 --cols 100000`` would allocate the board's 10^10 corners (75 GiB).
"""

from __future__ import annotations

from omniservo.imaging.camera_file import CalibrationError
from omniservo.imaging.image_files import MAX_IMAGE_PIXELS

__all__ = ["MIN_SQUARE_PX", "check_board", "check_board_fits"]

MIN_SQUARE_PX = 4
"""Smallest side (pixels) of a checkerboard square that the detectors can find."""


def _squares(rows: int, cols: int) -> int:
    return (rows + 1) * (cols + 1)


def check_board(rows: int, cols: int) -> None:
    """Raise :class:`CalibrationError` for a board of ``rows × cols`` inner corners that fits in
    no image :mod:`~omniservo.imaging.image_files` reads (of at most ``MAX_IMAGE_PIXELS``)."""
    most = MAX_IMAGE_PIXELS // MIN_SQUARE_PX**2
    if _squares(rows, cols) > most:
        raise CalibrationError(
            f"rows x cols: a {rows} x {cols} checkerboard has {_squares(rows, cols):,} squares, "
            f"more than fit in any image read ({most:,} squares of {MIN_SQUARE_PX} px in "
            f"{MAX_IMAGE_PIXELS:,} pixels); rows and cols count the INNER corners"
        )


def check_board_fits(rows: int, cols: int, width: int, height: int, label: str) -> None:
    """Raise :class:`CalibrationError` naming ``label`` (the image) when a board of ``rows ×
    cols`` inner corners cannot appear in an image of ``width × height`` pixels."""
    most = (width * height) // MIN_SQUARE_PX**2
    if _squares(rows, cols) > most:
        raise CalibrationError(
            f"{label}: a {rows} x {cols} checkerboard ({rows + 1} x {cols + 1} squares) cannot "
            f"appear in a {width}x{height} image (at most {most:,} squares of {MIN_SQUARE_PX} px); "
            "rows and cols count the INNER corners"
        )
