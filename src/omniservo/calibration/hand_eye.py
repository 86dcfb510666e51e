"""Hand-eye calibration for any central camera: ``AX = XB`` by OpenCV, then a joint refinement
of X and the target's pose on the angular residuals of the target's rays.

**Problem.** ``N`` views give the flange poses ``bMe_i`` (robot base → end effector, metres)
and the target's pose in the camera ``cMo_i``. Two set-ups:

- ``"eye_in_hand"``: the camera rides on the flange, the target is fixed in the base. The
  unknowns are ``X = eMc`` and the target pose ``bMo``: ``bMe_i · eMc · cMo_i = bMo`` for every i.
- ``"eye_to_hand"``: the camera is fixed in the base, the target rides on the flange. The
  unknowns are ``X = bMc`` and ``eMo``: ``eMb_i · bMc · cMo_i = eMo`` with ``eMb_i = bMe_i⁻¹``.

Both are ``F_i X C_i = T`` (``F_i`` the flange side, ``C_i = cMo_i``, ``T`` the constant target
pose). Two views i, j give ``A X = X B`` with ``A = F_j⁻¹ F_i`` and ``B = C_j C_i⁻¹`` (Tsai and
Lenz 1989, eq. 1; Park and Martin 1994, eq. 1).

**Initial solution.** ``cv2.calibrateHandEye`` with one of :data:`METHODS` (Tsai–Lenz, Park–
Martin, Horaud–Dornaika, Andreff et al., Daniilidis' dual quaternions). Eye-to-hand is solved as
the *inverted* eye-in-hand problem: ``cv2.calibrateHandEye`` is given ``eMb_i`` in place of
``bMe_i``, and its "camera to gripper" result is then ``bMc`` — because that offers all five
methods of OpenCV with one code path, whereas ``cv2.calibrateRobotWorldHandEye`` offers only
two (Shah, Li) and solves the larger ``AX = ZB`` problem for no gain here. The target pose is the
chordal mean of ``F_i X C_i`` (rotations: nearest rotation to their sum; translations: mean).

**Refinement** (when the measured rays are given). ``scipy.optimize.least_squares`` over the 12
parameters of ``X ← X·exp(δx)`` and ``T ← T·exp(δt)`` minimises, over every view i and every
seen target point ``P_k`` (frame o), the angle between the measured unit ray ``x_ik`` (camera
frame, the lifted pixel) and the predicted ray ``ŷ_ik = unit(C_i(X, T) P_k)`` with
``C_i(X, T) = X⁻¹ F_i⁻¹ T``. Each point contributes the 3-vector ``θ_ik · (x_ik × ŷ_ik)/‖x_ik ×
ŷ_ik‖`` whose norm is the angle ``θ_ik = atan2(‖x × ŷ‖, x · ŷ)`` (radians): the cost is the sum
of squared angles, the same for a pinhole or a fisheye beyond 90°.

**Degenerate motions** (checked on the flange poses before solving, :func:`check_motions`):
fewer than :data:`MIN_VIEWS` views; the largest rotation between two flange poses below
:data:`MIN_ROTATION_DEG` (pure translations, or rotations too small) — :class:`HandEyeError`;
below :data:`WEAK_ROTATION_DEG` — a :class:`HandEyeWarning`. The rotation axes of the relative
flange motions (those of at least :data:`MIN_ROTATION_DEG`) all within
:data:`MIN_AXIS_SPREAD_DEG` of one axis: the rotation about it and the translation along it are
not determined — :class:`HandEyeError`; within :data:`WEAK_AXIS_SPREAD_DEG` — a warning.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from omniservo.cameras.unified import UnifiedCamera
from omniservo.errors import OmniservoError
from omniservo.geometry import exp_se3, inverse, is_rigid, rotation_angle, vex

Array = NDArray[np.float64]
Mode = Literal["eye_in_hand", "eye_to_hand"]

METHODS = ("TSAI", "PARK", "HORAUD", "ANDREFF", "DANIILIDIS")
"""The methods of ``cv2.calibrateHandEye`` offered for the initial solution."""
DEFAULT_METHOD = "HORAUD"
"""The initial method used by default: the most accurate measured (docs/hand-eye.md) — over 48
simulated sets of 20 views at 0.5 px noise, mean errors 0.167° and 1.54 mm, Park–Martin a hair
behind, Tsai 0.182°, Andreff 3.2 mm; after the refinement on the rays every method gives the
same X."""
MODES = ("eye_in_hand", "eye_to_hand")
MIN_VIEWS = 3
"""The fewest views a hand-eye calibration is computed from (two independent motions)."""
MIN_ROTATION_DEG = 0.5
"""Below this largest relative rotation between two flange poses (degrees) the motions are
refused (pure translations, or rotations too small to determine X's rotation)."""
WEAK_ROTATION_DEG = 5.0
"""Below this largest relative rotation (degrees) the calibration is computed with a warning."""
MIN_AXIS_SPREAD_DEG = 0.5
"""Relative rotation axes all within this angle (degrees) of one axis are refused (one axis)."""
WEAK_AXIS_SPREAD_DEG = 5.0
"""Relative rotation axes all within this angle (degrees) of one axis give a warning."""
DISAGREEMENT_DEG = 5.0
"""A pair whose flange and target rotation angles differ by more than this (degrees) is
inconsistent (rotation angles are invariant under ``A = X B X⁻¹``): a warning names it. A
single view's pose of a small board through a wide-angle lens is off by up to about 1.5° at
0.5 px noise; a wrong view order, mode or unit gives tens of degrees."""


class HandEyeError(OmniservoError, ValueError):
    """Hand-eye inputs that cannot give a pose: bad shapes, too few views, degenerate motions."""


class HandEyeWarning(UserWarning):
    """A hand-eye calibration that was computed from weak motions (small or nearly one-axis
    rotations) or inconsistent poses."""


@dataclass(frozen=True)
class HandEyeResult:
    """Result of :func:`calibrate_hand_eye` for ``N`` views.

    ``X (4, 4)``: ``eMc`` (eye-in-hand) or ``bMc`` (eye-to-hand), metres; ``target (4, 4)``:
    ``bMo`` or ``eMo``; ``initial (4, 4)``: X from OpenCV before the refinement; ``mode``;
    ``method``: the OpenCV method, with ``"+rays"`` when refined on the rays;
    ``view_rotation_deg``, ``view_translation_m (N,)``: discrepancy between each measured
    ``cMo_i`` and the one the solution predicts; ``view_rms_deg (N,)``: RMS angle of each view's
    ray residuals (degrees; NaN without rays or for a view without seen point);
    ``view_rms_px (N,)``: the same in pixels (NaN without a camera); ``pairs (N − 1, 2)``: the
    consecutive view pairs ``(i, i + 1)``; ``pair_rotation_deg``, ``pair_translation_m (N − 1,)``:
    the consistency of ``AX = XB`` per pair, the angle of ``(AX)⁻¹(XB)`` and the distance between
    the translations of ``AX`` and ``XB``; ``warnings``: one line each.
    """

    X: Array
    target: Array
    initial: Array
    mode: Mode
    method: str
    view_rotation_deg: Array
    view_translation_m: Array
    view_rms_deg: Array
    view_rms_px: Array
    pairs: NDArray[np.int64]
    pair_rotation_deg: Array
    pair_translation_m: Array
    warnings: tuple[str, ...]

    @property
    def x_name(self) -> str:
        """``"eMc"`` or ``"bMc"``: what :attr:`X` is."""
        return "eMc" if self.mode == "eye_in_hand" else "bMc"

    @property
    def target_name(self) -> str:
        """``"bMo"`` or ``"eMo"``: what :attr:`target` is."""
        return "bMo" if self.mode == "eye_in_hand" else "eMo"


# ----------------------------------------------------------------------------- inputs
def _poses(name: str, value: ArrayLike, n: int | None = None) -> Array:
    M = np.asarray(value, dtype=float)
    if M.ndim != 3 or M.shape[1:] != (4, 4):
        raise HandEyeError(f"{name}: expected poses (N, 4, 4), got shape {M.shape}")
    if n is not None and M.shape[0] != n:
        raise HandEyeError(f"{name}: expected {n} poses (one per view), got {M.shape[0]}")
    bad = np.flatnonzero(~(np.isfinite(M).all(axis=(1, 2)) & is_rigid(np.nan_to_num(M))))
    if bad.size:
        raise HandEyeError(f"{name}: view {int(bad[0])} is not a finite rigid transform")
    return M


def _flange(bMe: Array, mode: str) -> Array:
    """The flange side ``F_i`` of ``F_i X C_i = T``: ``bMe`` or ``eMb``."""
    if mode not in MODES:
        raise HandEyeError(f"mode: expected one of {', '.join(MODES)}, got {mode!r}")
    return bMe if mode == "eye_in_hand" else inverse(bMe)


def _axis_spread_deg(R: Array) -> float:
    """Largest angle (degrees) between the rotation axes of ``R (M, 3, 3)`` and their principal
    axis (signs ignored)."""
    u = vex(R)
    u = u / np.linalg.norm(u, axis=-1, keepdims=True)
    _, V = np.linalg.eigh(u.T @ u)
    a = V[:, -1]
    return float(np.degrees(np.arccos(np.clip(np.abs(u @ a), 0.0, 1.0))).max())


def check_motions(bMe: ArrayLike, mode: Mode = "eye_in_hand") -> tuple[str, ...]:
    """Check that the flange poses ``bMe (N, 4, 4)`` determine a hand-eye calibration.

    Raises :class:`HandEyeError` for fewer than :data:`MIN_VIEWS` views, pure translations or
    rotations too small (largest relative rotation below :data:`MIN_ROTATION_DEG`), and
    rotations about one axis (every relative rotation axis within :data:`MIN_AXIS_SPREAD_DEG`
    of one); returns the warnings (one line each) of the weak-but-solvable cases (module
    docstring). Rotation axes are compared as ``A_ij = F_j⁻¹ F_i`` gives them, in the flange
    frame (eye-in-hand) or the base frame (eye-to-hand), where ``AX = XB`` relates them.
    """
    M = _poses("bMe", bMe)
    n = M.shape[0]
    if n < MIN_VIEWS:
        raise HandEyeError(f"bMe: hand-eye calibration needs at least {MIN_VIEWS} views, got {n}")
    F = _flange(M, mode)
    i, j = np.triu_indices(n, 1)
    RA = np.swapaxes(F[j, :3, :3], -1, -2) @ F[i, :3, :3]
    angle = np.degrees(rotation_angle(RA))
    largest = float(angle.max())
    if largest < MIN_ROTATION_DEG:
        what = "pure translations" if largest < 1e-6 else "rotations too small"
        raise HandEyeError(
            f"bMe: degenerate motions ({what}): the largest rotation between two flange poses is "
            f"{largest:.3g}°, hand-eye calibration needs rotations of at least {MIN_ROTATION_DEG}° "
            "about two different axes"
        )
    notes: list[str] = []
    if largest < WEAK_ROTATION_DEG:
        notes.append(
            f"weak motions: the largest rotation between two flange poses is {largest:.3g}° "
            f"(below {WEAK_ROTATION_DEG}°): X's rotation is poorly determined"
        )
    spread = _axis_spread_deg(RA[angle >= MIN_ROTATION_DEG])
    if spread < MIN_AXIS_SPREAD_DEG:
        raise HandEyeError(
            f"bMe: degenerate motions (one rotation axis): every relative rotation of the flange is "
            f"about one axis (within {spread:.3g}°); rotate about at least two different axes "
            f"(more than {MIN_AXIS_SPREAD_DEG}° apart)"
        )
    if spread < WEAK_AXIS_SPREAD_DEG:
        notes.append(
            f"weak motions: the relative rotation axes are all within {spread:.3g}° of one axis "
            f"(below {WEAK_AXIS_SPREAD_DEG}°): the rotation about it is poorly determined"
        )
    return tuple(notes)


# ----------------------------------------------------------------------------- solution
def _nearest_rotation(M: Array) -> Array:
    U, _, Vt = np.linalg.svd(M)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt)) or 1.0])
    return U @ D @ Vt


def _mean_pose(T: Array) -> Array:
    """Chordal mean of rigid transforms ``T (N, 4, 4)``."""
    out = np.eye(4)
    out[:3, :3] = _nearest_rotation(T[:, :3, :3].sum(0))
    out[:3, 3] = T[:, :3, 3].mean(0)
    return out


def _opencv(F: Array, C: Array, method: str) -> Array:
    import cv2

    flag = getattr(cv2, f"CALIB_HAND_EYE_{method}")
    try:
        R, t = cv2.calibrateHandEye(
            list(F[:, :3, :3]), list(F[:, :3, 3:4]), list(C[:, :3, :3]), list(C[:, :3, 3:4]), method=flag
        )
    except cv2.error as exc:
        why = " ".join(str(exc).split()).split(") ", 1)[-1][:160]
        raise HandEyeError(f"method: OpenCV's {method} found no solution for these motions ({why})") from None
    X = np.eye(4)
    X[:3, :3] = _nearest_rotation(np.asarray(R, dtype=float))
    X[:3, 3] = np.asarray(t, dtype=float).ravel()
    if not np.isfinite(X).all():
        raise HandEyeError(f"method: OpenCV's {method} gave no finite solution for these motions")
    return X


def _predicted(F: Array, X: Array, T: Array) -> Array:
    """``C_i = X⁻¹ F_i⁻¹ T``: ``(N, 4, 4)``."""
    return inverse(X)[None] @ inverse(F) @ T[None]


def _seen(rays: Array) -> NDArray[np.bool_]:
    """Mask ``(N, K)`` of the finite rays of ``rays (N, K, 3)``."""
    return np.asarray(np.isfinite(rays).all(axis=-1), dtype=bool)


def ray_residuals(cMo: Array, rays: Array, points: Array) -> Array:
    """Per-point residual 3-vectors ``(N, K, 3)`` whose norm is the angle (radians) between the
    measured unit ``rays (N, K, 3)`` (camera frame; NaN rows: unseen, residual 0) and the
    predicted rays of ``points (K, 3)`` (frame o) by ``cMo (N, 4, 4)`` (module docstring)."""
    Y = points[None] @ np.swapaxes(cMo[:, :3, :3], -1, -2) + cMo[:, None, :3, 3]
    y = Y / np.linalg.norm(Y, axis=-1, keepdims=True)
    seen = _seen(rays)
    x = np.where(seen[..., None], rays, y)
    c = np.cross(x, y)
    s = np.linalg.norm(c, axis=-1)
    theta = np.arctan2(s, np.sum(x * y, axis=-1))
    scale = np.where(s > 1e-300, theta / np.where(s > 1e-300, s, 1.0), 1.0)
    return np.where(seen[..., None], c * scale[..., None], 0.0)


def _refine(F: Array, X0: Array, T0: Array, rays: Array, points: Array) -> tuple[Array, Array]:
    from scipy.optimize import least_squares

    def model(p: Array) -> tuple[Array, Array]:
        E = exp_se3(np.stack([p[:6], p[6:]]))
        return X0 @ E[0], T0 @ E[1]

    def fun(p: Array) -> Array:
        X, T = model(p)
        return ray_residuals(_predicted(F, X, T), rays, points).ravel()

    sol = least_squares(fun, np.zeros(12), method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=2000)
    if not np.isfinite(sol.x).all():
        raise HandEyeError("rays: the refinement did not converge to a finite pose")
    return model(sol.x)


def _check_rays(rays: ArrayLike, points: ArrayLike, n: int) -> tuple[Array, Array]:
    P = np.asarray(points, dtype=float)
    if P.ndim != 2 or P.shape[1] != 3 or not np.isfinite(P).all():
        raise HandEyeError(f"points: expected finite target points (K, 3), got shape {P.shape}")
    x = np.array(rays, dtype=float)
    if x.shape != (n, P.shape[0], 3):
        raise HandEyeError(f"rays: expected ({n}, {P.shape[0]}, 3) rays (views, points), got shape {x.shape}")
    norm = np.linalg.norm(x, axis=-1)
    seen = np.isfinite(x).all(-1) & (norm > 0)
    x[~seen] = np.nan
    x[seen] /= norm[seen][:, None]
    few = np.flatnonzero(seen.sum(1) < 3)
    if few.size:
        raise HandEyeError(f"rays: view {int(few[0])} has fewer than 3 seen points")
    return x, P


def calibrate_hand_eye(
    bMe: ArrayLike,
    cMo: ArrayLike,
    *,
    mode: Mode = "eye_in_hand",
    method: str = DEFAULT_METHOD,
    rays: ArrayLike | None = None,
    points: ArrayLike | None = None,
    camera: UnifiedCamera | None = None,
) -> HandEyeResult:
    """Hand-eye calibration from flange poses ``bMe (N, 4, 4)`` and target poses in the camera
    ``cMo (N, 4, 4)`` (metres), for ``mode`` ``"eye_in_hand"`` (X = ``eMc``, target ``bMo``) or
    ``"eye_to_hand"`` (X = ``bMc``, target ``eMo``); method and equations in the module
    docstring.

    ``method``: one of :data:`METHODS` for OpenCV's initial solution. ``rays (N, K, 3)``: the
    measured unit rays of the target's ``points (K, 3)`` (frame o, metres) in each view, NaN
    where unseen; with both, X and the target pose are refined jointly on the angular ray
    residuals. ``camera``: also give the residuals in pixels. Raises :class:`HandEyeError` on
    bad inputs and degenerate motions; weak motions and inconsistent pairs emit a
    :class:`HandEyeWarning` (also listed in the result).
    """
    M = _poses("bMe", bMe)
    n = M.shape[0]
    C = _poses("cMo", cMo, n)
    key = str(method).upper()
    if key not in METHODS:
        raise HandEyeError(f"method: expected one of {', '.join(METHODS)}, got {method!r}")
    notes = list(check_motions(M, mode))
    F = _flange(M, mode)
    X0 = _opencv(F, C, key)
    T0 = _mean_pose(F @ X0[None] @ C)
    X, T, name = X0, T0, key
    x: Array | None = None
    if (rays is None) != (points is None):
        raise HandEyeError("rays, points: give both (the refinement needs the rays and the target points)")
    if rays is not None and points is not None:
        x, P = _check_rays(rays, points, n)
        X, T = _refine(F, X0, T0, x, P)
        name = f"{key}+rays"
    pred = _predicted(F, X, T)
    D = inverse(pred) @ C
    view_rot = np.degrees(rotation_angle(D[:, :3, :3]))
    view_tr = np.linalg.norm(C[:, :3, 3] - pred[:, :3, 3], axis=-1)
    rms_deg = np.full(n, np.nan)
    rms_px = np.full(n, np.nan)
    if x is not None:
        r = np.linalg.norm(ray_residuals(pred, x, P), axis=-1)
        seen = _seen(x)
        rms_deg = np.degrees(np.sqrt((r**2).sum(1) / seen.sum(1)))
        if camera is not None:
            Y = P[None] @ np.swapaxes(pred[:, :3, :3], -1, -2) + pred[:, None, :3, 3]
            d = np.linalg.norm(camera.project(Y) - camera.project(np.where(seen[..., None], x, Y)), axis=-1)
            d = np.where(seen, d, 0.0)
            rms_px = np.sqrt((d**2).sum(1) / seen.sum(1))
    pairs = np.stack([np.arange(n - 1), np.arange(1, n)], -1).astype(np.int64)
    A = inverse(F[1:]) @ F[:-1]
    B = C[1:] @ inverse(C[:-1])
    AX, XB = A @ X[None], X[None] @ B
    pair_rot = np.degrees(rotation_angle((inverse(AX) @ XB)[:, :3, :3]))
    pair_tr = np.linalg.norm(AX[:, :3, 3] - XB[:, :3, 3], axis=-1)
    gap = np.abs(np.degrees(rotation_angle(A[:, :3, :3]) - rotation_angle(B[:, :3, :3])))
    bad = np.flatnonzero(gap > DISAGREEMENT_DEG)
    if bad.size:
        k = int(bad[np.argmax(gap[bad])])
        notes.append(
            f"inconsistent poses: in {bad.size} of {n - 1} view pairs the flange and the target rotate "
            f"by different angles (worst: views {k} and {k + 1}, {gap[k]:.3g}° apart): check the order "
            "of the views, the units and the mode"
        )
    for line in notes:
        warnings.warn(line, HandEyeWarning, stacklevel=2)
    return HandEyeResult(
        X=X,
        target=T,
        initial=X0,
        mode=mode,
        method=name,
        view_rotation_deg=view_rot,
        view_translation_m=view_tr,
        view_rms_deg=rms_deg,
        view_rms_px=rms_px,
        pairs=pairs,
        pair_rotation_deg=pair_rot,
        pair_translation_m=pair_tr,
        warnings=tuple(notes),
    )
