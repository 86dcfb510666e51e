"""Helpers shared by the tests: finite differences, the motion of a camera, random cameras."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from hypothesis import strategies as st

from omniservo.cameras.unified import UnifiedCamera
from omniservo.geometry import exp_se3, inverse, transform_points

MOTION_STEP = 1e-5
"""Default time step (s) of :func:`central_difference_along_motion`: its truncation error ~h² and
its round-off ~eps/h both stay ≪ 1e-6 relative."""

XIS = st.one_of(st.just(0.0), st.just(1.0), st.floats(0.0, 3.0))
"""ξ of :func:`cameras` by default: perspective, parabolic and any ξ in [0, 3]."""


# ----------------------------------------------------------------------------- finite differences
def central_difference(fun: Callable[[np.ndarray], np.ndarray], x: np.ndarray, h: float) -> np.ndarray:
    """d fun / d x for fun: (n,) → (m,), by central differences with step h (per coordinate).

    Returns the Jacobian ``(m, n)``.
    """
    cols = []
    for i in range(x.size):
        e = np.zeros_like(x)
        e[i] = h
        cols.append((fun(x + e) - fun(x - e)) / (2.0 * h))
    return np.stack(cols, -1)


def moved(X: np.ndarray, twist: np.ndarray, h: float) -> np.ndarray:
    """Camera-frame coordinates of static points after the camera moved by exp(twist·h).

    ``X`` is ``(..., N, 3)`` or a single point ``(3,)`` (metres, camera frame before the
    motion); the result has the shape of ``X``. ``twist`` is ``(6,)`` ``[v, ω]`` (m/s, rad/s)
    in the camera frame, ``h`` the duration (s).
    """
    X = np.asarray(X, dtype=float)
    cMc_new = inverse(exp_se3(twist * h))
    if X.ndim == 1:
        return transform_points(cMc_new, X[None])[0]
    return transform_points(cMc_new, X)


def central_difference_along_motion(
    feature: Callable[[np.ndarray], np.ndarray],
    X: np.ndarray,
    twist: np.ndarray,
    h: float = MOTION_STEP,
    *,
    through: Callable[[np.ndarray], np.ndarray] | None = None,
) -> np.ndarray:
    """Rate of ``feature`` as the camera moves with ``twist``, by central differences in time.

    ``(f(moved(X, twist, h)) − f(moved(X, twist, −h))) / 2h`` with ``X: (N, 3)`` static points
    in the camera frame; ``through`` (e.g. the points' unit rays) is applied to the moved
    points before ``feature``. For a feature with interaction matrix ``L`` this is ``L twist``.
    """

    def at(t: float) -> np.ndarray:
        Y = moved(X, twist, t)
        return feature(Y if through is None else through(Y))

    return (at(h) - at(-h)) / (2.0 * h)


# ----------------------------------------------------------------------------- strategies
@st.composite
def cameras(
    draw: st.DrawFn,
    xi: float | st.SearchStrategy[float] | None = None,
    *,
    focal: tuple[float, float] = (50.0, 2000.0),
    cx: tuple[float, float] = (-500.0, 1500.0),
    cy: tuple[float, float] = (-500.0, 1500.0),
    skew: float = 20.0,
    **options: Any,
) -> UnifiedCamera:
    """Random unified cameras without distortion (unless ``options`` give one).

    ``fx`` and ``fy`` are drawn in ``focal``, the principal point in ``cx × cy`` (pixels), the
    skew in ``[−skew, skew]``; ``xi`` is a fixed ξ, a strategy for ξ, or ``None`` for
    :data:`XIS`. ``options`` are passed on to :class:`UnifiedCamera`.
    """
    xi = XIS if xi is None else xi
    return UnifiedCamera(
        fx=draw(st.floats(*focal)),
        fy=draw(st.floats(*focal)),
        cx=draw(st.floats(*cx)),
        cy=draw(st.floats(*cy)),
        xi=draw(xi) if isinstance(xi, st.SearchStrategy) else xi,
        skew=draw(st.floats(-skew, skew)),
        **options,
    )
