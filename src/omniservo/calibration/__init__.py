"""Calibration of a camera against a robot: hand-eye calibration (``AX = XB``) for any camera of
the unified model, target poses from images, planned motions and a simulated data set."""

from omniservo.calibration.hand_eye import (
    DEFAULT_METHOD,
    METHODS,
    HandEyeError,
    HandEyeResult,
    HandEyeWarning,
    calibrate_hand_eye,
    check_motions,
)
from omniservo.calibration.motions import HandEyeDataset, planned_views, simulate_hand_eye
from omniservo.calibration.views import TargetViews, detect_views, poses_from_pixels

__all__ = [
    "DEFAULT_METHOD",
    "METHODS",
    "HandEyeDataset",
    "HandEyeError",
    "HandEyeResult",
    "HandEyeWarning",
    "TargetViews",
    "calibrate_hand_eye",
    "check_motions",
    "detect_views",
    "planned_views",
    "poses_from_pixels",
    "simulate_hand_eye",
]
