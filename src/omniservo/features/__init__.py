"""Visual features: a feature gives its value ``s`` and its interaction matrix ``L``."""

from omniservo.features.points import ImagePoints, SpherePoints

__all__ = ["ImagePoints", "SpherePoints"]
