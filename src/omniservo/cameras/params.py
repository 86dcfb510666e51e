"""The layout of a unified camera's parameter vector, as the compiled helpers read it
(:attr:`omniservo.cameras.unified.UnifiedCamera.params`): the intrinsics, ξ, the bounds of the
valid region on the sphere (``MINZ``, ``COSMAX``), the image size (``inf``: unbounded), the
largest ``‖m‖`` of a liftable pixel (``RMAX``, the model's radius and the distortion's fold),
OpenCV's ``k1, k2, p1, p2``, ``DIST`` (1.0 when any of them is non-zero; 0.0 keeps the
distortion-free path) and the distortion's fold radius ``RDIST``."""

(FX, FY, CX, CY, SKEW, XI, MINZ, COSMAX, WIDTH, HEIGHT, RMAX, K1, K2, P1, P2, DIST, RDIST) = range(17)
