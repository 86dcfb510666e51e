"""Joint velocities as a quadratic program with hard joint limits (through ``qpsolvers``).

Per trial, ``q̇`` minimises ``½‖A q̇ − b‖² + ½ ε‖q̇ − q̇₂‖²`` — the task's rate error (``A = L̂ ᶜVₑ
ᵉJₑ``, ``b = −(λe + B)`` for a feature task, or ``A = ᶜVₑ ᵉJₑ``, ``b`` the sensor twist for a
twist-producing law), regularised towards a secondary motion ``q̇₂`` (zero or the rest
posture's) — subject to the bounds

``max(−q̇_max, (q_min + m − q)/Δt) ≤ q̇ ≤ min(q̇_max, (q_max − m − q)/Δt)``,

so that after the period Δt every joint is at least the margin ``m`` inside its range and
within its velocity limit. The solver is quadprog, measured with the others on 7-joint problems
by ``benchmarks/bench_robots.py``: quadprog and DAQP are the two fast ones (quadprog 66 and
38 µs per problem, DAQP 142 and 41 µs, in two runs on a shared machine; DAQP was ahead by
34 against 39 µs in a third, smaller test), ProxQP is 3–5× and OSQP (sparse: it converts the
dense matrices) 20–35× slower than quadprog. :func:`solve` calls quadprog itself, with the
box bounds as the inequalities ``qpsolvers`` builds for it (``[−I, I]ᵀ q̇ ≥ [−ub, lb]``, in
that order, so the solutions are the same to the bit): ``qpsolvers``' conversions cost twice
the solve (about 60 against 20 µs per 7-joint problem), which dominated a sweep's QP variant.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

SOLVER = "quadprog"
"""The ``qpsolvers`` back end (chosen by measurement, module docstring)."""


def velocity_bounds(
    q: Array, lower: Array, upper: Array, vmax: Array, dt: float, margin: float
) -> tuple[Array, Array]:
    """``(lb, ub): (B, n)`` joint-velocity bounds (rad/s) keeping ``q + q̇ Δt`` within
    ``[lower + margin, upper − margin]`` and ``|q̇| ≤ vmax``. A joint already inside its margin
    is pulled back at most at its velocity limit."""
    lb = np.maximum(-vmax, (lower + margin - q) / dt)
    ub = np.minimum(vmax, (upper - margin - q) / dt)
    lb = np.minimum(lb, vmax)
    ub = np.maximum(ub, -vmax)
    return lb, np.maximum(ub, lb)


def solve(
    A: Array, b: Array, lb: Array, ub: Array, prior: Array, eps: float = 1e-4
) -> tuple[Array, NDArray[np.bool_]]:
    """``q̇: (B, n)`` for ``A: (B, M, n)``, ``b: (B, M)``, bounds ``(B, n)`` and the secondary
    motion ``prior: (B, n)``; and ``(B,)`` True where the solver found a solution (elsewhere
    ``q̇`` is NaN: the plant stops the trial)."""
    import quadprog

    B, _, n = A.shape
    out = np.full((B, n), np.nan)
    ok = np.zeros(B, dtype=bool)
    H = np.einsum("bmi,bmj->bij", A, A) + eps * np.eye(n)
    g = -np.einsum("bmi,bm->bi", A, b) - eps * prior
    C = np.hstack([-np.eye(n), np.eye(n)])  # (n, 2n): −q̇ ≥ −ub, q̇ ≥ lb
    h = np.concatenate([-ub, lb], axis=1)  # (B, 2n)
    finite = np.isfinite(H).all(axis=(1, 2)) & np.isfinite(g).all(axis=1)
    for k in np.flatnonzero(finite).tolist():
        try:
            x = quadprog.solve_qp(H[k], -g[k], C, h[k], 0)[0]
        except ValueError:  # "constraints are inconsistent, no solution", or H not positive definite
            continue
        if np.isfinite(x).all():
            out[k] = np.clip(x, lb[k], ub[k])  # the solver's tolerance, not a change of solution
            ok[k] = True
    return out, ok
