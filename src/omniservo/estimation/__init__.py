"""Estimation from viewing rays: homographies between two views of a plane (DLT on the sphere,
refinement, RANSAC), with their :class:`~omniservo.status.Status` words; the essential matrix and
the homography of a virtual plane (:mod:`~omniservo.estimation.essential`); the decomposition of
a homography (:mod:`~omniservo.estimation.decompose`); the pose of a known target from its rays
(:mod:`~omniservo.estimation.pose_from_rays`)."""

from omniservo.estimation.decompose import Decomposition, decompose_homography
from omniservo.estimation.essential import (
    EssentialEstimate,
    VirtualPlaneEstimate,
    estimate_essential,
    virtual_plane_homography,
)
from omniservo.estimation.homography import HomographyEstimate, estimate_homography, normalize_homography
from omniservo.estimation.pose_from_rays import PoseEstimate, pose_from_rays
from omniservo.estimation.ransac import RansacResult, ransac_homography, ransac_homography_batch
from omniservo.status import Status, is_valid, status_message

__all__ = [
    "Decomposition",
    "EssentialEstimate",
    "HomographyEstimate",
    "PoseEstimate",
    "RansacResult",
    "Status",
    "VirtualPlaneEstimate",
    "decompose_homography",
    "estimate_essential",
    "estimate_homography",
    "is_valid",
    "normalize_homography",
    "pose_from_rays",
    "ransac_homography",
    "ransac_homography_batch",
    "status_message",
    "virtual_plane_homography",
]
