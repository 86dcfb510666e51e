"""Simulated hand-eye data sets shared by the calibration tests (rendering and detecting them
takes a few seconds each, so each is built once per session)."""

from __future__ import annotations

from functools import cache

import pytest

from omniservo.cameras.unified import UnifiedCamera
from omniservo.imaging.targets import PlanarTarget, checkerboard

pytest.importorskip("pinocchio")
pytest.importorskip("cv2")

CAMERAS = {
    "fisheye": UnifiedCamera.fisheye(600.0, 600.0, 320.0, 240.0, 1.2, width=640, height=480),
    "paracatadioptric": UnifiedCamera(500.0, 500.0, 320.0, 240.0, xi=1.0, width=640, height=480),
    "perspective": UnifiedCamera.perspective(600.0, 600.0, 320.0, 240.0, width=640, height=480),
}
"""The cameras of the tests: a fisheye (ξ = 1.2 > 1), a paracatadioptric camera (ξ = 1)."""
N_VIEWS = 20
NOISE_PX = 0.5
SEED = 3


@cache
def board() -> PlanarTarget:
    """The 6 × 9 checkerboard of 3 cm squares of the tests."""
    return checkerboard(6, 9, 0.03)


@cache
def dataset(camera: str, mode: str, images: bool = True, noise_px: float = NOISE_PX, seed: int = SEED):
    """The simulated data set of ``camera`` (a key of :data:`CAMERAS`) in ``mode``."""
    from omniservo.calibration.motions import simulate_hand_eye

    return simulate_hand_eye(
        CAMERAS[camera], board(), mode=mode, n_views=N_VIEWS, images=images, noise_px=noise_px, seed=seed
    )
