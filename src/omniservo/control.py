"""Control laws: gains, the choice of interaction matrix, saturation, and every law of the
library — the pseudo-inverse law (with the known drift of Comport eq. 29), Benhimane–Malis'
law (eq. 16) and Tahri's decoupled law (eq. 53–54).

A law turns a feature's error ``e: (B, M)`` and interaction matrices ``L: (B, M, 6)`` into a
sensor twist ``(B, 6)`` ``[vx, vy, vz, ωx, ωy, ωz]`` (m/s, rad/s, current sensor frame).
Nothing here knows which feature produced ``e`` and ``L``, nor which plant applies the twist;
a pseudo-inverse law also returns the :class:`Task` it solved, so that a plant with joints
can solve the same task in its own coordinates.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, NamedTuple

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from omniservo._batch import batch_kernel, chunk_range
from omniservo.linalg import lstsq

Array = NDArray[np.float64]
InteractionKind = Literal["current", "desired", "mean"]


@dataclass(frozen=True)
class ConstantGain:
    """A constant gain λ > 0 (1/s)."""

    value: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.value) and self.value > 0):
            raise ValueError(f"gain: expected a positive finite number, got {self.value}")

    def __call__(self, x: ArrayLike) -> Array:
        """λ for error magnitudes ``x: (B,)`` → ``(B,)``."""
        return np.full(np.shape(x), self.value)

    def for_error(self, e: Array) -> float:
        """λ for errors ``e: (B, M)``: the constant."""
        return self.value


@dataclass(frozen=True)
class AdaptiveGain:
    """ViSP's adaptive gain ``λ(x) = (λ₀ − λ∞) exp(−λ′₀ x / (λ₀ − λ∞)) + λ∞``.

    ``x`` is the error's infinity norm ‖e‖∞; λ(0) = λ₀ (near convergence, fast), λ(∞) = λ∞
    (far away, gentle) and λ′₀ is the slope at 0.
    """

    lambda0: float
    lambda_inf: float
    slope0: float

    def __post_init__(self) -> None:
        for name in ("lambda0", "lambda_inf", "slope0"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"gain.{name}: expected a positive finite number, got {v}")
        if not self.lambda0 > self.lambda_inf:
            raise ValueError(
                f"gain.lambda0: expected lambda0 > lambda_inf, got {self.lambda0} <= {self.lambda_inf}"
            )

    def __call__(self, x: ArrayLike) -> Array:
        """λ for error magnitudes ``x: (B,)`` → ``(B,)``."""
        span = self.lambda0 - self.lambda_inf
        return span * np.exp(-self.slope0 * np.asarray(x, dtype=float) / span) + self.lambda_inf

    def for_error(self, e: Array) -> Array:
        """λ ``(B, 1)`` for errors ``e: (B, M)``, evaluated at ‖e‖∞."""
        return self(np.max(np.abs(e), axis=-1))[..., None]


Gain = ConstantGain | AdaptiveGain


@numba.njit(cache=True, inline="always")
def saturate_one(tw: Array, inv_lin: float, inv_ang: float) -> None:  # pragma: no cover - compiled
    """:func:`saturate` of one twist ``tw: (6,)`` in place, with the inverse limits (0:
    unlimited) (compiled helper)."""
    r = 1.0
    for i in range(6):
        r = max(r, abs(tw[i]) * (inv_lin if i < 3 else inv_ang))
    if r > 1.0:
        for i in range(6):
            tw[i] /= r


@batch_kernel
def _saturate_kernel(tw: Array, inv_lin: float, inv_ang: float, nchunks: int) -> None:  # pragma: no cover
    for chunk in numba.prange(nchunks):
        for k in chunk_range(chunk, nchunks, tw.shape[0]):
            saturate_one(tw[k], inv_lin, inv_ang)


def saturate(twist: ArrayLike, max_linear: float | None, max_angular: float | None) -> Array:
    """Scale each twist ``(..., 6)`` so no component exceeds its limit, keeping its direction.

    ``max_linear`` bounds ``|vx|, |vy|, |vz|`` (m/s), ``max_angular`` bounds ``|ωx|, |ωy|, |ωz|``
    (rad/s); the whole twist is divided by the largest ratio ``|component| / limit`` above 1,
    as ViSP's ``vpRobot::saturateVelocities`` does. ``None`` means unlimited. Returns a
    new array.
    """
    for name, limit in (("max_linear", max_linear), ("max_angular", max_angular)):
        if limit is not None and not limit > 0:
            raise ValueError(f"{name}: expected a positive limit or None, got {limit}")
    twist = np.array(twist, dtype=float)
    if max_linear is None and max_angular is None:
        return twist
    inv_lin = 0.0 if max_linear is None else 1.0 / max_linear
    inv_ang = 0.0 if max_angular is None else 1.0 / max_angular
    flat = twist.reshape(-1, 6)
    _saturate_kernel(flat, inv_lin, inv_ang)
    return twist


def select_interaction(kind: InteractionKind, L_current: Array | None, L_desired: Array | None) -> Array:
    """``L̂`` = ``L(s, Z)`` (current), ``L(s*, Z*)`` (desired) or their mean (Malis' choice)."""
    if kind == "current":
        assert L_current is not None
        return L_current
    if kind == "desired":
        assert L_desired is not None
        return L_desired
    assert L_current is not None and L_desired is not None
    return 0.5 * (L_current + L_desired)


class Task(NamedTuple):
    """What a pseudo-inverse law solved, for a plant that solves it in its own coordinates
    (a named tuple: built once per iteration).

    The law gave ``v = −L̂⁺ (λ e + B)`` on the sensor twist; a plant with a Jacobian ``J`` from
    its coordinates to that twist (e.g. ``ᶜVₑ ᵉJₑ`` of an arm) forms ``q̇ = −(L̂ J)⁺ (λ e + B)``
    and a null-space projector from ``L̂ J``, without knowing the feature.

    ``error (B, M)`` the task error ``e``; ``jacobian (B, M, 6)`` ``L̂`` (sensor frame, the
    columns of every DOF, controlled or not); ``gain`` λ, a number or ``(B, 1)`` (1/s);
    ``bias (B, M)`` the known drift ``B`` of the error, or None; ``dof`` the controlled DOF.
    """

    error: Array
    jacobian: Array
    gain: float | Array
    bias: Array | None
    dof: tuple[bool, bool, bool, bool, bool, bool]


class LawOutput(NamedTuple):
    """A law's command for ``B`` trials: ``twist (B, 6)``, ``full_rank (B,)`` (False where the
    matrix it inverts is rank-deficient on the controlled DOF) and the ``task`` it solved (None
    for laws that produce the twist directly)."""

    twist: Array
    full_rank: NDArray[np.bool_]
    task: Task | None


@dataclass(frozen=True)
class PseudoInverseLaw:
    """The classical law ``v = −λ L̂⁺ e`` (Chaumette–Hutchinson), with options.

    ``dof`` selects the controlled degrees of freedom (1 = controlled) in the order
    ``vx, vy, vz, ωx, ωy, ωz``: the uncontrolled columns of ``L̂`` are dropped and those twist
    components are zero. ``rcond`` is the relative singular-value threshold of the
    pseudo-inverse; a rank below the number of controlled DOF is reported as degenerate.
    With ``equilibrate`` (the default) a matrix that falls under ``rcond`` is judged again
    with its rows and columns scaled to unit norm (:func:`omniservo.linalg.equilibrated_rank`):
    a rank does not depend on the rows' scales, a relative threshold does, and rows that
    differ in scale by 10⁶ (a Plücker ray whose point nears its line's ``P⊥``) otherwise
    report a full-rank matrix as singular. Where it has full rank the twist is the plain
    least-squares one.
    """

    gain: Gain = ConstantGain(0.5)
    interaction: InteractionKind = "current"
    dof: tuple[bool, bool, bool, bool, bool, bool] = (True,) * 6
    rcond: float = 1e-6
    max_linear: float | None = None
    max_angular: float | None = None
    equilibrate: bool = True

    def __post_init__(self) -> None:
        if len(self.dof) != 6 or not any(self.dof):
            raise ValueError(f"dof: expected 6 flags with at least one set, got {self.dof}")
        if not 0.0 < self.rcond < 1.0:
            raise ValueError(f"rcond: expected a value in (0, 1), got {self.rcond}")
        saturate(np.zeros(6), self.max_linear, self.max_angular)  # validates the limits

    @property
    def needs_current(self) -> bool:
        """Whether the law uses ``L(s, Z)``."""
        return self.interaction in ("current", "mean")

    @property
    def needs_desired(self) -> bool:
        """Whether the law uses ``L(s*, Z*)``."""
        return self.interaction in ("desired", "mean")

    def twist(
        self, e: Array, L_current: Array | None, L_desired: Array | None, bias: Array | None = None
    ) -> tuple[Array, NDArray[np.bool_]]:
        """Twist ``(B, 6)`` from the error ``e: (B, M)`` and interaction matrices ``(B, M, 6)``.

        With a known drift ``bias: (B, M)`` of the error (``ė = L v + B``, Comport eq. 29) the
        law compensates it: ``v = −L̂⁺ (λ e + B)``. Returns ``(twist, full_rank)`` where
        ``full_rank: (B,)`` is False where ``L̂`` restricted to the controlled DOF is
        rank-deficient under ``rcond`` (the twist is then the minimum-norm one, but the
        geometry is degenerate).
        """
        out = self.solve(e, L_current, L_desired, bias)
        return out.twist, out.full_rank

    def solve(
        self, e: Array, L_current: Array | None, L_desired: Array | None, bias: Array | None = None
    ) -> LawOutput:
        """:meth:`twist` with the :class:`Task` it solved."""
        L = select_interaction(self.interaction, L_current, L_desired)
        lam = self.gain.for_error(e)
        rhs = e if bias is None else e + bias / lam
        cols = None if all(self.dof) else np.asarray(self.dof)
        v, rank, _ = lstsq(L, rhs, self.rcond, columns=cols, equilibrate=self.equilibrate)
        v *= -lam
        task = Task(e, L, lam, bias, self.dof)
        return LawOutput(saturate(v, self.max_linear, self.max_angular), rank == sum(self.dof), task)


@dataclass(frozen=True)
class HomographyLaw:
    """Benhimane–Malis law, eq. (16), in this library's twist convention:
    ``v = λ_ν e_ν``, ``ω = λ_ω e_ω`` (the paper's ``−`` belongs to its opposite velocity
    sign, see :mod:`omniservo.features.homography`). Gains in 1/s, then saturation."""

    lambda_v: float = 1.0
    lambda_w: float = 1.0
    max_linear: float | None = None
    max_angular: float | None = None

    def __post_init__(self) -> None:
        for name in ("lambda_v", "lambda_w"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name}: expected a positive finite gain, got {v}")
        saturate(np.zeros(6), self.max_linear, self.max_angular)  # validates the limits

    def twist(self, e: Array) -> Array:
        """Twist ``(B, 6)`` from the task function ``e: (B, 6)``."""
        v = np.empty_like(e)
        v[..., :3] = self.lambda_v * e[..., :3]
        v[..., 3:] = self.lambda_w * e[..., 3:]
        return saturate(v, self.max_linear, self.max_angular)


@dataclass(frozen=True)
class DecoupledLaw:
    """Tahri et al. 2013's decoupled law, eq. (53–54) with the corrected sign:
    ``v = −λ L_v⁺ (s_t − s_t*)`` and ``ω = ζ_nv v − λ θu``.

    ``L_v`` is the translational block of the translation invariants' interaction matrix (their
    rotational block is zero); since ``d(θu)/dt = L_ω (ω − ζ_nv v)`` and ``L_ω θu = θu``, the
    rotation law gives ``d(θu)/dt = −λ θu`` exactly (eq. 54 as printed has the opposite sign of
    ``ζ_nv v``, which does not match eq. 29/53). ``dof`` zeroes the uncontrolled components (and
    drops the uncontrolled translation columns of ``L_v``); ``rcond`` is the pseudo-inverse's
    relative threshold; the twist is then saturated.
    """

    gain: Gain = ConstantGain(0.5)
    dof: tuple[bool, bool, bool, bool, bool, bool] = (True,) * 6
    rcond: float = 1e-6
    max_linear: float | None = None
    max_angular: float | None = None

    @property
    def controls_rotation(self) -> bool:
        """Whether any rotation is controlled (then the law needs ``ζ_nv``)."""
        return any(self.dof[3:])

    def twist(
        self, e_t: Array, L_v: Array, thetau: Array, zeta_v: Array | None
    ) -> tuple[Array, NDArray[np.bool_]]:
        """Twist ``(B, 6)`` from the translation error ``e_t: (B, M)``, its interaction block
        ``L_v: (B, M, 3)`` (m⁻¹·…), the rotation vector ``thetau: (B, 3)`` (rad) and
        ``zeta_v: (B, 3, 3)`` (needed when a rotation is controlled). The gain is evaluated at
        the whole error ``(e_t, θu)``. Returns ``(twist, full_rank)``, ``full_rank: (B,)``
        False where ``L_v`` is rank-deficient on the controlled translations."""
        lam = self.gain.for_error(np.concatenate([e_t, thetau], axis=-1))
        sel_v = np.asarray(self.dof[:3], dtype=bool)
        twist = np.zeros(e_t.shape[:-1] + (6,))
        full_rank = np.ones(e_t.shape[0], dtype=bool)
        if sel_v.any():
            x, rank, _ = lstsq(L_v, e_t, self.rcond, columns=None if sel_v.all() else sel_v)
            twist[:, :3] = -lam * x
            full_rank = rank == int(sel_v.sum())
        if self.controls_rotation:
            assert zeta_v is not None, "zeta_v: the rotation law needs ζ_nv"
            w = np.einsum("bij,bj->bi", zeta_v, twist[:, :3]) - lam * thetau
            twist[:, 3:] = np.where(np.asarray(self.dof[3:], dtype=bool), w, 0.0)
        return saturate(twist, self.max_linear, self.max_angular), full_rank


def smooth_start(command: Array, initial: Array, mu: float, t: float) -> Array:
    """A command ``(B, k)`` that starts from zero: ``u(t) − e^(−μt) u(0)``.

    For the pseudo-inverse law, ``u = −λ L̂⁺ e``, this is ViSP's
    ``vpServo::computeControlLaw(t)``, ``v = −λ L̂⁺ e + λ e^(−μt) L̂⁺(0) e(0)``; the same
    subtraction is its equivalent for laws that give the twist directly (Benhimane–Malis,
    Tahri) and for a task's rate target in joint space. ``initial (B, k)`` is each trial's first
    command, ``mu`` (1/s) how fast the correction fades, ``t`` (s) the time since the start.
    """
    return command - math.exp(-mu * t) * initial
