"""The closed loop through images: render a frame, measure the pattern in it, lift the pixels.

:class:`ImagingSensor` stands where the simulator's ideal projection stands: at each
iteration it renders what the camera sees of the target (:mod:`omniservo.imaging.render`),
measures the target's feature points in that image (:class:`~omniservo.imaging.track.Tracker`:
detection, KLT, re-detection, outlier rejection) and returns an
:class:`~omniservo.observation.Observation` built from the *measured* pixels. The reference
is measured the same way, in the image rendered at the desired pose, as a user would take a
reference image. Ranges ``rho`` remain the true ones (simulation only; schemes that need no
depth ignore them).

A frame sink (e.g. :class:`~omniservo.imaging.video.VideoRecorder`) receives every frame
with its measurement; the sensor never draws or writes anything itself.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from omniservo.cameras.edge import edge_margin
from omniservo.cameras.unified import UnifiedCamera
from omniservo.errors import SetupError
from omniservo.geometry import camera_points
from omniservo.imaging.detect import detect
from omniservo.imaging.reference_check import index_ranges, size_note
from omniservo.imaging.render import Renderer
from omniservo.imaging.targets import PlanarTarget
from omniservo.imaging.track import Measurement, Tracker
from omniservo.noise import Noise
from omniservo.observation import FeatureSet, Observation

Array = NDArray[np.float64]
FrameSink = Callable[[int, NDArray[np.uint8], Measurement, Array], None]


@dataclass(frozen=True)
class ImagingSettings:
    """Rendering and measurement options (the ``[imaging]`` table): ``supersample`` samples
    per pixel side, sensor noise ``noise_std`` (grey levels) and blur ``blur_sigma`` (pixels),
    ``redetect_every`` (frames; 0: only when tracks are lost), ``hide_target_from``: the frame
    from which the target is occluded (None: never), and ``seed`` of the sensor noise (frame
    ``k`` uses ``seed · 1000003 + k + 1``)."""

    supersample: int = 2
    noise_std: float = 0.0
    blur_sigma: float = 0.0
    redetect_every: int = 0
    hide_target_from: int | None = None
    seed: int = 0


def observation_from_pixels(
    camera: UnifiedCamera, pixels: Array, visible: NDArray[np.bool_], rho: Array
) -> Observation:
    """A one-trial :class:`Observation` from measured pixels ``(K, 2)`` (NaN where unseen),
    their mask ``visible (K,)`` and ranges ``rho (K,)`` (metres). Unseen points keep their NaN
    pixels but get a placeholder ray and normalised point, so ``rays`` and ``m`` hold no NaN;
    the mask stops the run or excludes them."""
    m, rays, ok = camera.lift_measured(np.where(visible[:, None], pixels, [camera.cx, camera.cy]))
    vis = visible & ok
    rays = np.where(vis[:, None], rays, np.array([0.0, 0.0, 1.0]))
    m = np.where(vis[:, None], m, 0.0)
    return Observation.central(pixels[None], m[None], rays[None], rho[None], vis[None])


class ImagingSensor:
    """Render-and-measure observations of a :class:`PlanarTarget` for one trial.

    Implements :class:`~omniservo.cameras.sensor.Sensor` (one central camera; its features are
    the pattern's points). ``frame_sink(k, image, measurement, desired_pixels)`` is called for
    every frame of the run; ``frame_sink.reference(image)``, if the sink has it, once with the
    reference image, and ``frame_sink.reference_failed(image, pixels, found, truth, note)``
    instead when the reference misses points (the detections, the true projections and a
    note on the pattern's apparent size, for inspection).
    """

    def __init__(
        self,
        camera: UnifiedCamera,
        target: PlanarTarget,
        settings: ImagingSettings,
        frame_sink: FrameSink | None = None,
    ) -> None:
        self.camera, self.target, self.settings = camera, target, settings
        self.points_w = target.corners_w()
        self.count = target.n_points
        self.renderer = Renderer(camera, settings.supersample)
        self.tracker = Tracker(camera, target, redetect_every=settings.redetect_every)
        self.frame_sink = frame_sink
        self.reference_pixels = np.full((self.count, 2), np.nan)

    def image(self, wMc: Array, k: int) -> NDArray[np.uint8]:
        """The rendered frame ``(height, width) uint8`` at pose ``wMc (4, 4)``, iteration ``k``."""
        s = self.settings
        hidden = s.hide_target_from is not None and k >= s.hide_target_from
        return self.renderer.render(
            wMc,
            [] if hidden else [self.target],
            noise_std=s.noise_std,
            blur_sigma=s.blur_sigma,
            seed=None if s.noise_std == 0 else s.seed * 1_000_003 + k + 1,
        )

    @property
    def cameras(self) -> tuple[UnifiedCamera, ...]:
        """The one camera that takes the images."""
        return (self.camera,)

    @property
    def rMc(self) -> Array:
        """The camera is the sensor frame."""
        return np.eye(4)[None]

    def features(self, wMs: ArrayLike, points_w: ArrayLike) -> FeatureSet:
        """The pattern's points, in its order (``points_w`` are the same points)."""
        return FeatureSet.points(
            self.count,
            "pattern points",
            "are not measured in the image (occluded, out of view, not detected)",
        )

    def observe(
        self,
        wMs: ArrayLike,
        points_w: ArrayLike | None = None,
        features: FeatureSet | None = None,
        noise: Noise | None = None,
        trials: NDArray[np.int64] | None = None,
        k: int = 0,
    ) -> Observation:
        """Render the frame of iteration ``k`` at the pose ``wMs (1, 4, 4)`` and measure the
        pattern in it; ``trials=None`` is the reference (the desired pose: detection only, no
        tracking). The image's own sensor noise and blur come from :class:`ImagingSettings`;
        ``noise`` (pixel noise on ideal projections) does not apply to measured images."""
        T = np.asarray(wMs, dtype=float)
        if T.shape[0] != 1:
            raise SetupError("imaging: a run from images simulates one trial at a time")
        X = camera_points(T, self.points_w)  # (1, N, 3), the true points in the camera frame
        rho = np.linalg.norm(X[0], axis=-1)
        if trials is None:
            img = self.image(T[0], -1)
            det = detect(img, self.camera, self.target)
            if not det.found.all():
                missing = index_ranges(np.flatnonzero(~det.found).tolist())
                truth = self.camera.project(X[0])
                truth[~self.camera.in_image(truth)] = np.nan
                note = size_note(self.target, truth)
                if self.frame_sink is not None and hasattr(self.frame_sink, "reference_failed"):
                    self.frame_sink.reference_failed(img, det.pixels, det.found, truth, note)
                raise SetupError(
                    f"desired pose: {det.n_found}/{det.found.size} of the pattern's points found in the "
                    f"reference image (missing {missing}); {note}"
                )
            self.reference_pixels = det.pixels
            if self.frame_sink is not None and hasattr(self.frame_sink, "reference"):
                self.frame_sink.reference(img)
            return observation_from_pixels(self.camera, det.pixels, det.found, rho)
        img = self.image(T[0], k)
        meas = self.tracker.update(img)
        if self.frame_sink is not None:
            self.frame_sink(k, img, meas, self.reference_pixels)
        obs = observation_from_pixels(self.camera, meas.pixels, meas.visible, rho)
        return obs._replace(margin=edge_margin(self.camera, X))
