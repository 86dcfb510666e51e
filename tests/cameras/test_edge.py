"""The margin of a projected point to the edge of the image (``omniservo.cameras.edge``).

Independent truths: hand-worked pixels, and the brute-force nearest distance to the image
rectangle and to the valid region's boundary drawn densely by ``UnifiedCamera.border`` — equal
to the margin for a circular rim (``fx = fy``, no skew, no distortion), never above it
otherwise (the margin measures along the point's radial line, one point of the boundary).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from omniservo.cameras.edge import edge_margin
from omniservo.cameras.unified import UnifiedCamera

SAMPLES = 100_001
"""Border samples: their spacing keeps the brute-force distance within 1e-3 px of the curve's."""


def _nearest(camera: UnifiedCamera, uv: np.ndarray) -> float:
    """The brute-force distance of pixel ``uv (2,)`` to the image rectangle and the valid
    region's boundary."""
    d = math.inf
    if camera.width is not None:
        d = min(d, uv[0], camera.width - uv[0])
    if camera.height is not None:
        d = min(d, uv[1], camera.height - uv[1])
    border = camera.border(SAMPLES)
    if border is not None:
        d = min(d, float(np.linalg.norm(border - uv, axis=-1).min()))
    return d


def test_hand_worked_margins() -> None:
    """A paracatadioptric camera (fx = fy = 200 px, principal point (320, 200), 640 × 400) cut at
    100° from its axis: the rim is the circle of radius 200 · sin 100°/(cos 100° + 1) = 238.4 px,
    beyond the image's top and bottom (200 px away) but inside its sides (320 px)."""
    cam = UnifiedCamera(fx=200, fy=200, cx=320, cy=200, xi=1.0, width=640, height=400, max_angle_deg=100)
    rim = 200 * math.sin(math.radians(100)) / (math.cos(math.radians(100)) + 1)
    X = np.array([[0.0, 0.0, 1.0], [0.5, 0.0, 1.0], [0.0, -1.0, 0.2], [0.0, 0.0, -1.0]])
    uv = cam.project(X)
    got = edge_margin(cam, X)
    assert got[0] == pytest.approx(200.0, abs=1e-9)  # the centre: the top and bottom are nearer
    assert got[1] == pytest.approx(320 + rim - uv[1, 0], abs=1e-9)  # along +u, the rim comes first
    assert got[2] == pytest.approx(uv[2, 1], abs=1e-9)  # up: v = 0 comes before the rim
    assert uv[2, 1] < rim - (200 - uv[2, 1])
    assert math.isnan(got[3])  # behind the mirror: not seen
    # a perspective camera without an image size has no edge
    free = UnifiedCamera.perspective(500, 500, 320, 240)
    assert edge_margin(free, X[:2]).tolist() == [math.inf, math.inf]
    sized = UnifiedCamera.perspective(500, 500, 320, 240, width=640, height=480)
    assert edge_margin(sized, [[0.1, 0.3, 1.0]]).tolist() == [pytest.approx(480 - 390.0)]  # (370, 390)


def _direction(draw: st.DrawFn) -> np.ndarray:
    theta = draw(st.floats(0.0, math.radians(175)))
    phi = draw(st.floats(0.0, 2 * math.pi))
    return np.array([math.sin(theta) * math.cos(phi), math.sin(theta) * math.sin(phi), math.cos(theta)])


@st.composite
def circular(draw: st.DrawFn) -> tuple[UnifiedCamera, np.ndarray]:
    f = draw(st.floats(100.0, 400.0))
    xi = draw(st.floats(0.0, 2.5))
    cone = draw(st.one_of(st.none(), st.floats(40.0, 170.0)))
    cam = UnifiedCamera(fx=f, fy=f, cx=400.0, cy=300.0, xi=xi, width=800, height=600, max_angle_deg=cone)
    return cam, _direction(draw)


@st.composite
def general(draw: st.DrawFn) -> tuple[UnifiedCamera, np.ndarray]:
    cam = UnifiedCamera(
        fx=draw(st.floats(150.0, 400.0)),
        fy=draw(st.floats(150.0, 400.0)),
        cx=draw(st.floats(300.0, 500.0)),
        cy=draw(st.floats(200.0, 400.0)),
        skew=draw(st.floats(-5.0, 5.0)),
        xi=draw(st.floats(0.5, 2.5)),
        width=800,
        height=600,
        max_angle_deg=draw(st.floats(60.0, 170.0)),
        k1=draw(st.floats(-0.2, 0.2)),
        k2=draw(st.floats(-0.05, 0.05)),
        p1=draw(st.floats(-0.01, 0.01)),
        p2=draw(st.floats(-0.01, 0.01)),
    )
    return cam, _direction(draw)


@settings(max_examples=40, deadline=None)
@given(circular())
def test_a_circular_rim_gives_the_nearest_distance(case: tuple[UnifiedCamera, np.ndarray]) -> None:
    cam, X = case
    assume(bool(cam.visible(X[None])[0]))
    uv = cam.project(X[None])[0]
    got = float(edge_margin(cam, X[None])[0])
    assert got >= 0.0
    assert got == pytest.approx(_nearest(cam, uv), abs=1e-3)


@settings(max_examples=40, deadline=None)
@given(general())
def test_any_rim_gives_a_distance_to_a_point_of_the_boundary(case: tuple[UnifiedCamera, np.ndarray]) -> None:
    cam, X = case
    assume(bool(cam.visible(X[None])[0]))
    uv = cam.project(X[None])[0]
    got = float(edge_margin(cam, X[None])[0])
    assert got >= _nearest(cam, uv) - 1e-3
    rect = min(uv[0], 800 - uv[0], uv[1], 600 - uv[1])
    assert got <= rect + 1e-12
    # the rim's share is the distance to the pixel of the boundary circle's point on the
    # point's radial line (the distortion included)
    m = cam.project_normalized(X[None])[0]
    r = float(np.linalg.norm(m))
    if r > 1e-9 and got < rect:
        b = cam.to_pixels(m * cam.valid_radius / r)
        assert float(np.linalg.norm(b - uv)) == pytest.approx(got, rel=1e-12, abs=1e-9)
