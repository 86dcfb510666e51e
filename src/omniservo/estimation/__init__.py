"""Estimation from viewing rays: homographies between two views of a plane."""

from omniservo.estimation.homography import (
    COLLINEAR,
    ILL_CONDITIONED,
    NEGATIVE_DET,
    NO_CONSENSUS,
    OK,
    TOO_FEW_POINTS,
    HomographyEstimate,
    RansacResult,
    estimate_homography,
    normalize_homography,
    ransac_homography,
    ransac_homography_batch,
    status_message,
)

__all__ = [
    "COLLINEAR",
    "ILL_CONDITIONED",
    "NEGATIVE_DET",
    "NO_CONSENSUS",
    "OK",
    "TOO_FEW_POINTS",
    "HomographyEstimate",
    "RansacResult",
    "estimate_homography",
    "normalize_homography",
    "ransac_homography",
    "ransac_homography_batch",
    "status_message",
]
