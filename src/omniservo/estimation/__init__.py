"""Estimation from viewing rays: homographies between two views of a plane (DLT on the sphere,
refinement, RANSAC), with their :class:`~omniservo.status.Status` words."""

from omniservo.estimation.homography import HomographyEstimate, estimate_homography, normalize_homography
from omniservo.estimation.ransac import RansacResult, ransac_homography, ransac_homography_batch
from omniservo.status import Status, is_valid, status_message

__all__ = [
    "HomographyEstimate",
    "RansacResult",
    "Status",
    "estimate_homography",
    "is_valid",
    "normalize_homography",
    "ransac_homography",
    "ransac_homography_batch",
    "status_message",
]
