"""The rig side of the step API: one measurement per camera of a rig in, the rig's observation out.

A :class:`~omniservo.servo.Servo` built on a rig scenario (``[camera] model = "rig"``) takes a
dict ``{camera: pixels or image}`` with one entry per camera of the rig, keyed by the camera's
index ``0 … C−1`` (or by its name, when the scenario names its cameras). :class:`RigMeasurements`
turns that dict into the one :class:`~omniservo.observation.Observation` the rig's scheme
(Plücker rays, or the stacked image / sphere points) steps on.

**Features.** As in the simulator, the features are the (point, camera) pairs the rig measures
at the desired pose (:meth:`omniservo.cameras.rig.CameraRig.features`), camera-major: camera
``k`` measures its target points ``points_of[k]`` (sorted), and its entry of the dict is their
pixels ``(K_k, 2)`` in that order — or ``(N, 2)``, one row per target point, of which its own
rows are taken. NaN marks a point not seen.

**Lines.** Each measured pixel is lifted by its camera (``Xs``) and carried to the rig frame as
the Plücker line the simulator's rig forms (Comport et al. 2011, eq. 5, 14–15): the unit
direction ``q̂ = rRc Xs`` and the moment ``q′ = q̂ × Pᶜ``, ``Pᶜ`` the camera's centre. A real rig
measures no range: the interaction matrices use the ranges ``ρ*`` of the desired pose (as the
single-camera servo does), and the points ``P = Pᶜ + ρ* q̂`` stand for the true ones.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Literal

import numpy as np
from numpy.typing import NDArray

from omniservo.cameras.sensor import Sensor
from omniservo.cameras.unified import UnifiedCamera
from omniservo.errors import OmniservoError, ScenarioError, SetupError
from omniservo.observation import FeatureSet, Observation
from omniservo.scenarios.build import build_pattern
from omniservo.scenarios.camera_schema import RigCameraCfg
from omniservo.scenarios.schema import Scenario

if TYPE_CHECKING:
    from omniservo.imaging.targets import PlanarTarget
    from omniservo.imaging.track import Tracker

Array = NDArray[np.float64]
Key = int | str
Mode = Literal["step", "reference_pixels", "reference_image"]
SHOWN = 10
"""Rays a message lists before it counts the rest."""


class RigMeasurements:
    """The cameras, features and trackers of a rig's servo (module docstring).

    ``rig`` is the scenario's :class:`~omniservo.cameras.rig.CameraRig` (through the
    :class:`~omniservo.cameras.sensor.Sensor` contract: its cameras, their poses ``rMc`` in the
    rig frame, its features and its observation), ``points_w (N, 3)`` the target (world, metres)
    and ``wMrd (4, 4)`` the desired rig pose. ``features`` are the rig's features at
    ``wMrd`` (``F`` of them), ``rho (F,)`` their ranges there (metres, from each camera's centre),
    ``desired`` the noise-free observation of the desired pose (the default reference), ``keys``
    the dict keys of the cameras (their names, or ``0 … C−1``). With a ``[target] pattern``, each
    camera with a width and height gets its own :class:`~omniservo.imaging.track.Tracker`
    (``tracker_options`` override its settings).
    """

    def __init__(
        self,
        scenario: Scenario,
        rig: Sensor,
        points_w: Array,
        wMrd: Array,
        tracker_options: dict[str, object] | None = None,
    ) -> None:
        self.rig, self.points_w = rig, points_w
        cfg = scenario.camera
        assert isinstance(cfg, RigCameraCfg)
        names = [getattr(member, "name", None) for member in cfg.cameras]
        self.named = all(isinstance(n, str) for n in names)
        self.keys: tuple[Key, ...] = tuple(names) if self.named else tuple(range(len(rig.cameras)))  # type: ignore[arg-type]
        try:
            self.features: FeatureSet = rig.features(wMrd, points_w)
        except SetupError as exc:
            raise ScenarioError(f"{scenario.name}: {exc}") from None
        unseen = np.setdiff1d(np.arange(points_w.shape[0]), self.features.point_index)
        if unseen.size:
            raise ScenarioError(
                f"{scenario.name}: desired pose: target points {capped(unseen.tolist())} are seen by no "
                "camera of the rig"
            )
        self.desired = rig.observe(wMrd[None], points_w, self.features)
        if not self.desired.visible.all():
            raise ScenarioError(
                f"{scenario.name}: desired pose: {self.names(self.desired.visible[0])} are not visible "
                "from it"
            )
        self.rho = self.desired.rho[0].copy()
        self.rows = [np.flatnonzero(self.features.camera_index == k) for k in range(len(rig.cameras))]
        self.points_of = [self.features.point_index[r] for r in self.rows]
        self.target = None if scenario.target.pattern is None else build_pattern(scenario.target.pattern)
        self.trackers: list[Tracker | None] = [None] * len(rig.cameras)
        sized = [cam.width is not None and cam.height is not None for cam in rig.cameras]
        if self.target is not None and any(sized):
            for k, cam in enumerate(rig.cameras):
                if sized[k]:
                    self.trackers[k] = scenario_tracker(scenario, cam, self.target, tracker_options)
        elif tracker_options:
            raise OmniservoError(
                "tracker_options: this scenario has no tracker (it needs a [target] pattern and the "
                "cameras' width and height)"
            )

    # ------------------------------------------------------------------ naming
    def label(self, k: int) -> str:
        """Camera ``k`` as a message names it: ``camera 1`` or ``camera 'left' (1)``."""
        return f"camera {self.keys[k]!r} ({k})" if self.named else f"camera {k}"

    def _key_list(self) -> str:
        return ", ".join(repr(key) for key in self.keys)

    def names(self, visible: NDArray[np.bool_]) -> str:
        """The features not in ``visible (F,)``, named for a message (at most :data:`SHOWN`)."""
        hidden = np.flatnonzero(~np.asarray(visible)).tolist()
        shown = [
            f"point {int(self.features.point_index[j])} in {self.label(int(self.features.camera_index[j]))}"
            for j in hidden[:SHOWN]
        ]
        more = f", ... ({len(hidden)} in all)" if len(hidden) > SHOWN else ""
        return "rays of " + ", ".join(shown) + more

    def per_camera(self, pixels: Array) -> dict[Key, Array]:
        """Feature pixels ``(F, 2)`` as ``{key: (K_k, 2)}``, the form :meth:`measure` takes."""
        return {key: pixels[self.rows[k]].copy() for k, key in enumerate(self.keys)}

    # ------------------------------------------------------------------ input
    def index(self, key: object, mode: Mode) -> int:
        """The camera index of a dict key: ``0 … C−1`` or a camera's name."""
        C = len(self.keys)
        if isinstance(key, (int, np.integer)) and not isinstance(key, (bool, np.bool_)) and 0 <= key < C:
            return int(key)
        if self.named and isinstance(key, str) and key in self.keys:
            return self.keys.index(key)
        raise OmniservoError(
            f"{mode}: unknown camera key {key!r}; the rig's cameras are "
            + (", ".join(f"{n!r} ({k})" for k, n in enumerate(self.keys)) if self.named else self._key_list())
        )

    def measure(self, measurement: object, mode: Mode = "step") -> tuple[Array, NDArray[np.bool_], str]:
        """The feature pixels ``(F, 2)``, their mask ``(F,)`` and a note on the measurement of a
        dict ``{camera: pixels or image}`` (module docstring); ``mode`` names the argument in
        errors and says what each entry may be: pixels or an image (``"step"``, images
        tracked), pixels only (``"reference_pixels"``), images only (``"reference_image"``,
        detected)."""
        if not isinstance(measurement, Mapping):
            got = type(measurement).__name__
            shape = getattr(measurement, "shape", None)
            raise OmniservoError(
                f"{mode}: a rig servo takes one measurement per camera, a dict {{{self._key_list()}: "
                f"{'an image' if mode == 'reference_image' else 'pixels (K_k, 2)'}}}, got "
                + (f"an array of shape {shape}" if shape is not None else got)
            )
        values: list[object] = [None] * len(self.keys)
        given = [False] * len(self.keys)
        for key, value in measurement.items():
            k = self.index(key, mode)
            if given[k]:
                raise OmniservoError(f"{mode}: {self.label(k)} given twice (by its name and by its index)")
            values[k], given[k] = value, True
        if not all(given):
            k = given.index(False)
            raise OmniservoError(
                f"{mode}: no measurement for {self.label(k)}; give one per camera of the rig "
                f"(keys {self._key_list()})"
            )
        F = self.features.count
        pixels, visible = np.full((F, 2), np.nan), np.zeros(F, dtype=bool)
        notes = []
        for k, value in enumerate(values):
            px, vis, note = self._camera(k, value, mode)
            pixels[self.rows[k]], visible[self.rows[k]] = px, vis
            if note:
                notes.append(f"{self.label(k)}: {note}")
        return pixels, visible, "; ".join(notes)

    def _camera(self, k: int, value: object, mode: Mode) -> tuple[Array, NDArray[np.bool_], str]:
        """One camera's pixels ``(K_k, 2)``, mask and note, from pixels or an image."""
        cam, pts = self.rig.cameras[k], self.points_of[k]
        K, N = pts.size, self.points_w.shape[0]
        where = f"{mode}: {self.label(k)}"
        data = value if isinstance(value, np.ndarray) else None
        shapes = ((K, 2), (N, 2))
        image = data is not None and data.shape not in shapes and looks_like_image(data, cam)
        if mode == "reference_image" and not image:
            raise OmniservoError(
                f"{where}: expected an image (height, width) uint8, got "
                + (f"shape {data.shape}" if data is not None else type(value).__name__)
            )
        if image:
            assert data is not None
            return self._image(k, data, where, mode == "reference_image")
        try:
            px = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            px = None
        if px is None or px.shape not in shapes:
            got = f"shape {px.shape}" if px is not None else type(value).__name__
            raise OmniservoError(
                f"{where}: expected pixels ({K}, 2) of its target points {capped(pts.tolist())}"
                + (f" (or ({N}, 2), one row per target point)" if N != K else "")
                + (" or an image" if mode == "step" else "")
                + f", got {got}"
            )
        if px.shape[0] != K:
            px = px[pts]
        return px, usable_pixels(cam, px), ""

    def _image(
        self, k: int, data: NDArray[np.generic], where: str, reference: bool
    ) -> tuple[Array, NDArray[np.bool_], str]:
        """Pixels, mask and note of one camera's image: tracked, or detected for a reference."""
        if data.dtype != np.uint8:
            raise OmniservoError(
                f"{where}: an array of shape {data.shape} looks like an image but has dtype {data.dtype}; "
                "images must be uint8 (0-255): convert it first, or give pixels"
            )
        if data.ndim == 3 and data.shape[2] not in (1, 3, 4):
            raise OmniservoError(
                f"{where}: an image needs 1 (gray), 3 (BGR) or 4 (BGRA) channels, got shape {data.shape}"
            )
        tracker = self.trackers[k]
        if tracker is None or self.target is None:
            raise OmniservoError(
                f"{where}: tracking images needs a [target] pattern and the camera's width and height; "
                "give pixels instead"
            )
        from omniservo.imaging.detect import TrackError, detect

        pts = self.points_of[k]
        cam = self.rig.cameras[k]
        try:
            if reference:
                det = detect(data, cam, self.target)
                missing = pts[~det.found[pts]]
                if missing.size:
                    raise OmniservoError(
                        f"{where}: its points {capped(missing.tolist())} not found ({det.message})"
                    )
                px = det.pixels[pts]
                return px, usable_pixels(cam, px), ""
            meas = tracker.update(data)
        except TrackError as exc:
            raise OmniservoError(f"{where}: {exc}") from None
        px = meas.pixels[pts]
        return px, meas.visible[pts] & usable_pixels(cam, px), meas.message

    def reference(self, pixels: object, image: object) -> tuple[Observation, dict[Key, Array]]:
        """The reference observation and its pixels per camera: measured in ``pixels`` or in
        ``image`` (dicts with one entry per camera, as :meth:`measure` takes; at most one of
        the two), else the rig's noise-free view of the desired pose."""
        if pixels is None and image is None:
            return self.desired, self.per_camera(self.desired.pixels[0])
        mode: Mode = "reference_pixels" if pixels is not None else "reference_image"
        px, usable, _ = self.measure(pixels if pixels is not None else image, mode)
        if not usable.all():
            raise OmniservoError(
                f"reference: the {self.names(usable)} have no reference pixel the camera can lift "
                "(missing, or outside the image or the valid region)"
            )
        return self.observation(px, usable), self.per_camera(px)

    # ------------------------------------------------------------------ output
    def observation(self, pixels: Array, visible: NDArray[np.bool_]) -> Observation:
        """The one-trial rig observation of feature pixels ``(F, 2)`` (NaN where unseen) and
        their mask ``(F,)``: lifted rays per camera, lines in the rig frame, the desired ranges
        (module docstring). Unseen features get a placeholder ray, so nothing is NaN but the
        pixels; the mask excludes them."""
        F = self.features.count
        m, rays, ok = np.zeros((F, 2)), np.tile([0.0, 0.0, 1.0], (F, 1)), visible.copy()
        for k, cam in enumerate(self.rig.cameras):
            r = self.rows[k]
            if r.size == 0:
                continue
            safe = np.where(visible[r][:, None], pixels[r], [cam.cx, cam.cy])
            mk, sk, lifted = cam.lift_measured(safe)
            m[r], rays[r], ok[r] = mk, sk, ok[r] & lifted
        vis = visible & ok
        rays = np.where(vis[:, None], rays, [0.0, 0.0, 1.0])
        m = np.where(vis[:, None], m, 0.0)
        fcam, fpt = self.features.camera_index, self.features.point_index
        q = np.einsum("fij,fj->fi", self.rig.rMc[fcam, :3, :3], rays)
        q /= np.linalg.norm(q, axis=-1, keepdims=True)
        C = np.ascontiguousarray(self.rig.rMc[fcam, :3, 3])  # the centres Pᶜ, rig frame
        moments = np.stack(  # q̂ × Pᶜ, written out (np.cross costs more than the rest here)
            [q[:, 1] * C[:, 2] - q[:, 2] * C[:, 1], q[:, 2] * C[:, 0] - q[:, 0] * C[:, 2],
             q[:, 0] * C[:, 1] - q[:, 1] * C[:, 0]], axis=-1,
        )  # fmt: skip
        points = C + self.rho[:, None] * q
        return Observation(
            pixels[None], m[None], rays[None], self.rho[None], vis[None], q[None], moments[None], C,
            points[None], fcam, fpt,
        )  # fmt: skip

    def reset(self) -> None:
        """Forget every camera's tracks."""
        for tracker in self.trackers:
            if tracker is not None:
                tracker.reset()


def scenario_tracker(
    scenario: Scenario, camera: UnifiedCamera, target: PlanarTarget, options: dict[str, object] | None
) -> Tracker:
    """The :class:`~omniservo.imaging.track.Tracker` of one camera of a scenario: its
    ``[imaging] redetect_every``, overridden by ``options`` (the tracker's keywords)."""
    from omniservo.imaging.track import Tracker

    settings: dict[str, object] = {}
    if scenario.imaging is not None:
        settings["redetect_every"] = scenario.imaging.redetect_every
    settings.update(options or {})
    try:
        return Tracker(camera, target, **settings)  # type: ignore[arg-type]
    except TypeError as exc:
        raise OmniservoError(f"tracker_options: {exc}") from None


def usable_pixels(camera: UnifiedCamera, pixels: Array) -> NDArray[np.bool_]:
    """Pixels ``(K, 2)`` that are finite, inside the image and liftable by ``camera``."""
    finite = np.isfinite(pixels)
    safe = np.where(finite, pixels, -1e9)  # outside any image
    return finite.all(-1) & camera.in_image(safe) & camera.liftable(safe)


def looks_like_image(data: NDArray[np.generic], camera: UnifiedCamera) -> bool:
    """Whether an array that is not pixels has the shape of an image of ``camera``: three
    axes, or two with more columns than a pixel array has (or the camera's size)."""
    if data.ndim == 3:
        return True
    return data.ndim == 2 and (data.shape[1] > 3 or data.shape == (camera.height, camera.width))


def capped(indices: list[int] | NDArray[np.bool_]) -> str:
    """A list of indices (or the indices where a mask is true) for a message: at most
    :data:`SHOWN` of them, then a count, so that a message stays one short line."""
    if isinstance(indices, np.ndarray):
        indices = np.flatnonzero(indices).tolist()
    if len(indices) <= SHOWN:
        return str(indices)
    return f"{str(indices[:SHOWN])[:-1]}, ... ({len(indices)} in all)]"
