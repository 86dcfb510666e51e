"""Camera models: anything that turns 3D points into pixels and pixels into viewing rays."""

from omniservo.cameras.unified import UnifiedCamera

__all__ = ["UnifiedCamera"]
